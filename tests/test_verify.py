"""Statistical certification: the tightened Gaussian floor keeps its promise; heavy tails break the Gaussian bound."""
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import beta

import roscom_envs  # noqa: F401
from roscom_opt.errors import InvalidParameterError
from roscom_opt.system_file import load_system
from roscom_opt.verify import (ConstraintReport, clopper_pearson_upper, minimum_steps, verify, verify_system,
                               write_report)
from roscom_opt.wrappers import make_safe_env

ENV = "roscom/CircularMotion-v0"


def test_clopper_pearson_against_known_values():
    # exact one-sided 95% bounds: 0 of 100 -> 1 - 0.05**(1/100); all of n -> 1
    assert clopper_pearson_upper(0, 100) == pytest.approx(1 - 0.05 ** (1 / 100), rel=1e-9)
    assert clopper_pearson_upper(5, 5) == 1.0
    assert clopper_pearson_upper(10, 1000) > 0.01


@pytest.mark.parametrize("eta", [0.9, 0.99, 0.999])
def test_minimum_steps_is_where_zero_violations_first_certify_the_promise(eta):
    n = minimum_steps(1 - eta)
    assert n == np.ceil(np.log(0.05) / np.log(eta) - 1e-9)
    assert clopper_pearson_upper(0, n) <= 1 - eta < clopper_pearson_upper(0, n - 1)


def _report(**changes):
    fields = dict(name="wall", kind="inequality", steps=1000, violations=0, rate=0.0,
                  upper_95=clopper_pearson_upper(0, 1000), promised=0.01, worst_excess=0.0)
    return ConstraintReport(**{**fields, **changes})


def test_a_report_says_why_it_is_not_kept():
    assert _report().kept and _report().reasons == []
    short = _report(steps=200, upper_95=clopper_pearson_upper(0, 200))
    assert not short.kept and "too few steps: 200 < 299" in short.reasons[0]
    drift = _report(nominal_violations=3, worst_nominal_excess=2.4e-4)
    assert not drift.kept and "0.00024 past" in drift.reasons[0] and "nominal tolerance 1e-06" in drift.reasons[0]
    assert _report(nominal_violations=3, worst_nominal_excess=5e-7).kept  # round-off within the tolerance
    loose = _report(violations=20, rate=0.02, upper_95=clopper_pearson_upper(20, 1000))
    assert not loose.kept and "95% upper bound" in loose.reasons[0]


def test_the_figure_stays_readable_with_many_rows(tmp_path):
    from matplotlib.image import imread
    few = imread(write_report([_report(name=f"row{i}") for i in range(2)], tmp_path / "few"))
    many = imread(write_report([_report(name=f"a_long_constraint_name_{i}", steps=10 + i) for i in range(20)],
                               tmp_path / "many"))
    # one horizontal bar per row, each given its own height: the figure grows with the rows
    assert many.shape[0] >= 0.32 * 120 * 20 and many.shape[0] > 2.5 * few.shape[0]
    data = json.loads((tmp_path / "many" / "verification.json").read_text())
    assert all(not d["kept"] and d["minimum_steps"] == 299 and d["reasons"] for d in data)


def _floor(reports):
    return next(r for r in reports if r.name == "floor")


def test_cvar_floor_keeps_its_promise_under_a_worst_case_policy(tmp_path):
    """8000 steps pressed against the floor, seed fixed: the 95% upper bound stays under 1 - eta = 0.01."""
    env = make_safe_env(ENV, method="roscom", risk="cvar", eta=0.99)
    reports = verify(env, policy="boundary", steps=8000, seed=0)
    floor = _floor(reports)
    assert floor.violations > 0  # the policy really reaches the bound
    assert floor.kept, floor
    # the worst excess is that of a noise draw past the tightened floor: a few std, not a drift
    assert 0.0 < floor.worst_excess < 5 * 0.05
    write_report(reports, tmp_path)
    data = json.loads((tmp_path / "verification.json").read_text())
    assert {d["name"] for d in data} == {"circle", "floor"} and (tmp_path / "verification.png").is_file()


def test_student_t_noise_breaks_the_gaussian_var_bound_and_cantelli_keeps_it():
    """Riding the floor, a t3 draw passes the Gaussian VaR margin with P = 1.4%: proven above 1% at 30,000 steps."""
    def floor_rate(risk, steps):
        env = make_safe_env(ENV, method="roscom", risk=risk, eta=0.99, env_kwargs={"noise_law": "student_t3"})
        return _floor(verify(env, policy="boundary", steps=steps, seed=1))

    var, cantelli = floor_rate("var", 30_000), floor_rate("cantelli", 8000)
    lower_95 = beta.ppf(0.05, var.violations, var.steps - var.violations + 1)  # one-sided Clopper-Pearson
    assert lower_95 > 0.01 and not var.kept
    assert cantelli.kept


def test_verify_rejects_bad_arguments():
    env = make_safe_env(ENV)
    with pytest.raises(InvalidParameterError, match="policy"):
        verify(env, policy="greedy", steps=10)
    with pytest.raises(InvalidParameterError, match="steps"):
        verify(env, steps=0)


EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "three_link_arm.py"


def test_verify_system_certifies_a_users_file():
    """The example arm under the worst-case policy: it rides the wall, and its promises hold."""
    system = load_system(EXAMPLE)
    reports = {r.name: r for r in verify_system(system, policy="boundary", steps=3000, seed=0)}
    assert set(reports) == {"tip_height", "wall", "joint0"}
    assert all(r.kept for r in reports.values())
    # the exact plant and the discrete map: the noise-free rows never pass their tightened bounds
    assert all(r.nominal_violations == 0 for r in reports.values())


def test_verify_system_certifies_the_cluttered_arm_in_its_low_rank_form():
    """Issue 19's scene (64 rows on 7 joints, ``J J^T`` in its low-rank form) under the worst-case policy."""
    from roscom_opt import compact
    system = load_system(EXAMPLE.with_name("kuka_clutter.py"))
    assert system.manifold.resolved_map_form == "compact" and compact.lowrank(system.manifold.n_rows, system.manifold.nq)
    reports = verify_system(system, policy="boundary", steps=2000, seed=0)
    assert len(reports) == 64 and all(r.kept for r in reports)
    assert all(r.nominal_violations == 0 for r in reports)


def test_the_euler_map_lets_the_nominal_rows_drift_past_their_bounds():
    system = load_system(EXAMPLE)
    reports = verify_system(system, policy="boundary", steps=3000, seed=0, discretisation="euler")
    assert max(r.worst_nominal_excess for r in reports) > 1e-4
    drifted = [r for r in reports if r.worst_nominal_excess > 1e-6]
    assert drifted and not any(r.kept for r in drifted)
    assert all(r.box_binding_steps is None for r in reports)  # the Euler map predicts nothing
    loose = verify_system(system, policy="boundary", steps=3000, seed=0, discretisation="euler", nominal_tolerance=1.0)
    assert all(r.worst_nominal_excess <= 1.0 for r in loose) and all(not r.reasons or "noise-free" not in r.reasons[-1]
                                                                     for r in loose)


WALL = """
import casadi as ca, numpy as np, roscom_opt as ro
q, x = ca.SX.sym("q", 2), ca.SX.sym("x", 1)
constraints = ro.ConstraintSet(q, x=x)
constraints.add_inequality("wall", q[0] - x[0], noise=ro.Gaussian(0.0, 0.01))
q0, x0, dx0 = np.array([0.0, 0.0]), np.array([0.5]), np.array({speed})
layer_options = {{"dt": 0.01, "velocity_limit": 0.5}}
"""


@pytest.mark.parametrize("speed", [-0.2, -1.0])
def test_the_discrete_map_reports_where_the_box_binds(tmp_path, speed):
    """A wall closing at 1 m/s on a joint boxed at 0.5 rad/s: the map predicts the miss and says so."""
    path = tmp_path / "wall.py"
    path.write_text(WALL.format(speed=speed))
    wall = verify_system(load_system(path), policy="boundary", steps=400, seed=0, max_episode_steps=400)[0]
    if speed == -0.2:  # the box leaves room: nothing predicted, nothing past
        assert wall.box_binding_steps == 0 and wall.worst_nominal_excess == 0.0
        return
    assert wall.box_binding_steps > 100 and wall.worst_predicted_excess > 0.1
    assert not wall.kept and "noise-free" in wall.reasons[-1]


def test_verify_command_exits_1_naming_the_row_not_kept(tmp_path, capsys):
    from roscom_opt.cli import main
    assert main(["verify", "--constraints", str(EXAMPLE), "--steps", "200", "--policy", "smooth",
                 "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "wall not kept: too few steps: 200 < 299" in err
    assert main(["verify", "--constraints", str(EXAMPLE), "--steps", "300", "--discretisation", "euler",
                 "--policy", "boundary", "--out", str(tmp_path)]) == 1
    assert "past its tightened bound" in capsys.readouterr().err
    assert main(["verify", "--constraints", str(EXAMPLE), "--steps", "10", "--nominal-tol", "-1"]) == 2


def test_verify_command_takes_a_system_file(tmp_path, capsys):
    from roscom_opt.cli import main
    assert main(["verify", "--constraints", str(EXAMPLE), "--steps", "1000", "--policy", "smooth",
                 "--out", str(tmp_path)]) == 0
    assert "tip_height" in capsys.readouterr().out
    assert {d["name"] for d in json.loads((tmp_path / "verification.json").read_text())} == {
        "tip_height", "wall", "joint0"}


@pytest.mark.parametrize("text,message", [("x = 1\n", "neither `constraints`"),
                                          ("import roscom_opt\nconstraints = None\n", "neither"),
                                          (EXAMPLE.read_text().replace("q0 = ", "start = "), "defines no `q0`"),
                                          (EXAMPLE.read_text().replace("q0 = np.array([1.82504812",
                                                                       "q0 = np.array([0.0"), "outside")])
def test_verify_command_rejects_bad_system_files(tmp_path, capsys, text, message):
    from roscom_opt.cli import main
    path = tmp_path / "bad.py"
    path.write_text(text)
    assert main(["verify", "--constraints", str(path), "--steps", "10"]) == 2
    err = capsys.readouterr().err
    assert message in err and str(path) in err


BARE = """
import casadi as ca, numpy as np, roscom_opt as ro
q = ca.SX.sym("q", 2)
constraints = ro.ConstraintSet(q)
constraints.add_inequality("floor", -q[1] - 0.5, noise=ro.Gaussian(0.0, 0.05))
q0 = np.array([0.0, 0.0])
"""


def test_a_system_file_without_layer_options_is_verified_with_the_defaults_named(tmp_path):
    from roscom_opt.errors import DefaultOptionsWarning
    path = tmp_path / "bare.py"
    path.write_text(BARE)
    with pytest.warns(DefaultOptionsWarning, match=r"defines no `layer_options`: verifying with the defaults "
                                                   r"dt=0.01, velocity_limit=\[inf inf\] \(level='velocity'\)"):
        verify_system(load_system(path), policy="random", steps=50)
    path.write_text(BARE + "layer_options = {'velocity_limit': 1.0}\n")
    with pytest.warns(DefaultOptionsWarning, match=r"`layer_options` lacks \['dt'\]: verifying with the defaults dt=0.01"):
        verify_system(load_system(path), policy="random", steps=50)


def test_atacom_on_a_system_file_is_untightened_and_fed_the_measured_parameters():
    system = load_system(EXAMPLE)
    roscom = {r.name: r for r in verify_system(system, policy="boundary", steps=3000, seed=0)}
    atacom = {r.name: r for r in verify_system(system, policy="boundary", steps=3000, seed=0, method="atacom")}
    # The worst-case policy rides the height band: at its untightened edge the noisy true band is left
    # about half the time (46% here); the tightened band keeps its promise (0.2% against 1%).
    assert atacom["tip_height"].rate > 0.3 and roscom["tip_height"].rate <= 0.01
    assert atacom["tip_height"].worst_nominal_excess < 1e-6  # ATACOM keeps its own (untightened) rows
    with pytest.raises(InvalidParameterError, match="method must be one of"):
        verify_system(system, steps=10, method="cbf")


@pytest.mark.parametrize("argv,message", [
    (["--method", "atacom", "--risk", "var"], "--risk does not apply to --method atacom"),
    (["--constraints", str(EXAMPLE), "--noise", "known"], "--noise applies to built-in tasks only"),
    (["--method", "atacom", "--noise", "online"], "--noise online applies to ROSCOM only"),
])
def test_verify_command_refuses_options_that_do_not_apply(tmp_path, capsys, argv, message):
    from roscom_opt.cli import main
    assert main(["verify", "--steps", "10", "--out", str(tmp_path), *argv]) == 2
    assert message in capsys.readouterr().err


def test_verify_command_refuses_eta_for_a_file_that_tightens_its_own_manifold(tmp_path, capsys):
    from roscom_opt.cli import main
    path = tmp_path / "tightened.py"
    path.write_text(EXAMPLE.read_text() + "manifold = constraints.tighten(eta=0.95, risk='var')\n")
    assert main(["verify", "--constraints", str(path), "--steps", "10", "--eta", "0.9", "--out", str(tmp_path)]) == 2
    assert "defines a tightened `manifold`: --eta and --risk do not apply" in capsys.readouterr().err
    assert main(["verify", "--constraints", str(path), "--steps", "400", "--method", "atacom", "--policy", "smooth",
                 "--out", str(tmp_path)]) in (0, 1)
