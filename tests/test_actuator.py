"""Declared actuators: the map predicts through a lag and a delay, so that the plant they describe keeps
the noise-free rows at every sample; C and Python agree; an undeclared actuator is reported; the fit
recovers a synthetic servo."""
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest

import roscom_opt as ro
from conftest import ARM_P0, ARM_Q0, ARM_X0, arm_set, needs_cc
from roscom_opt.actuator import ActuatorPlant
from roscom_opt.cli import main as cli_main
from roscom_opt.errors import InvalidParameterError, PlantMismatchWarning
from roscom_opt.system_file import load_system
from roscom_opt.verify import verify_system

DT = 0.01
ROOT = Path(__file__).resolve().parents[1]
DISC = ROOT / "examples" / "two_link_disc.py"
ACTUATORS = {"lag": (ro.FirstOrderLag(0.6), "velocity"), "delay": (ro.Delay(2), "velocity"),
             "lag+delay": (ro.FirstOrderLag([0.5, 0.7, 0.9]) + ro.Delay(1), "velocity"),
             "delay@acceleration": (ro.Delay(2), "acceleration")}


@pytest.mark.parametrize("make, message", [
    (lambda: ro.FirstOrderLag(0.0), "rate must be in (0, 1]"), (lambda: ro.FirstOrderLag(1.5), "(0, 1]"),
    (lambda: ro.FirstOrderLag(float("nan")), "FirstOrderLag rate"), (lambda: ro.FirstOrderLag([]), "rate"),
    (lambda: ro.Delay(-1), "non-negative integer"), (lambda: ro.Delay(1.5), "Delay steps"),
    (lambda: ro.Delay(True), "Delay steps"),
    (lambda: ro.FirstOrderLag(0.5) + ro.FirstOrderLag(0.5), "second-order"),
])
def test_bad_actuators_are_named(make, message):
    with pytest.raises(InvalidParameterError, match=message.replace("(", r"\(").replace(")", r"\)")):
        make()


def test_an_actuator_at_the_wrong_level_or_map_is_refused():
    m = arm_set().tighten(0.99, "cvar")
    with pytest.raises(InvalidParameterError, match="FirstOrderLag is a velocity-level actuator.*acceleration"):
        ro.SafetyLayer(m, DT, level="acceleration", actuator=ro.FirstOrderLag(0.5), compiled=False)
    with pytest.raises(InvalidParameterError, match="rate has 2 values, the layer has 3 joints"):
        ro.SafetyLayer(m, DT, actuator=ro.FirstOrderLag([0.5, 0.5]), compiled=False)
    with pytest.raises(InvalidParameterError, match="discretisation='discrete'"):
        ro.SafetyLayer(m, DT, actuator=ro.Delay(1), discretisation="euler", compiled=False)
    with pytest.raises(InvalidParameterError, match="actuator must be"):
        ro.SafetyLayer(m, DT, actuator=0.7, compiled=False)
    with pytest.raises(InvalidParameterError, match="mismatch_steps"):
        ro.SafetyLayer(m, DT, mismatch_steps=0, compiled=False)


def test_actuators_compose_in_either_order():
    assert ro.FirstOrderLag(0.7) + ro.Delay(1) == ro.Delay(1) + ro.FirstOrderLag(0.7)
    assert ro.Delay(1) + ro.Delay(2) == ro.Delay(3)
    assert repr(ro.Delay(2) + ro.FirstOrderLag(0.7)) == "FirstOrderLag(0.7) + Delay(2)"


def _rollout(actuator, level, compiled, steps=1200, declared=True, seed=0, tracking_margin=None):
    """The arm under the actuator's own plant, random actions: commands, and every sample's slack rows."""
    m = arm_set().tighten(0.99, "cvar")
    layer = ro.SafetyLayer(m, DT, level=level, velocity_limit=2.0, acceleration_limit=20.0, compiled=compiled,
                           actuator=actuator if declared else None, tracking_margin=tracking_margin)
    plant = ActuatorPlant(actuator, level, m.nq, DT)
    q, dq, x, dx = ARM_Q0.copy(), np.zeros(3), ARM_X0.copy(), np.array([0.1, -0.05])
    rng = np.random.default_rng(seed)
    layer.reset(q, dq, x, ARM_P0, dx)
    plant.reset(dq)
    rows = m.functions["constraint_rows"]
    commands, worst, closest = [], -np.inf, np.inf
    for _ in range(steps):
        u = layer.command(rng.uniform(-1, 1, layer.action_dim), q, dq, x, dx, ARM_P0)
        commands.append(u)
        q, dq = plant.step(q, dq, u)
        x = x + DT * dx
        e = np.asarray(rows(q, x, ARM_P0, m.offsets)).ravel()[m.slack_rows]
        worst, closest = max(worst, e.max()), min(closest, -e.max())
    return np.array(commands), worst, closest, layer


@pytest.mark.parametrize("case", list(ACTUATORS))
def test_under_the_declared_actuator_the_noise_free_rows_hold_at_every_sample(case):
    actuator, level = ACTUATORS[case]
    commands, worst, closest, layer = _rollout(actuator, level, compiled=False)
    assert closest < 2e-3  # the rows were reached
    assert worst <= 1e-6
    assert np.abs(commands).max() <= 2.0 + 1e-12 if level == "velocity" else True
    # the same plant undeclared: the layer says so (that the rows then pass their bounds under the worst-case
    # policy: test_a_system_file_declares_its_actuator)
    _, _, _, blind = _rollout(actuator, level, compiled=False, declared=False)
    assert blind.diagnostics["plant_mismatches"] > 0 and layer.diagnostics["plant_mismatches"] == 0


@needs_cc
@pytest.mark.parametrize("case", list(ACTUATORS))
def test_the_compiled_step_predicts_through_the_actuator_as_python_does(case):
    """Each layer in closed loop with its own plant, from the same start, with the same actions. At the
    acceleration level for fewer steps: whole rollouts there part on round-off where a slack lands on zero,
    with or without an actuator (issue 22 item 9)."""
    actuator, level = ACTUATORS[case]
    # The same system's library without the actuator, loaded first: the process's library cache must not
    # hand it to the layer with one (a delay sizes the pending commands, compiled in).
    ro.SafetyLayer(arm_set().tighten(0.99, "cvar"), DT, level=level, compiled=True)
    steps = 600 if level == "velocity" else 120
    python, _, _, _ = _rollout(actuator, level, compiled=False, steps=steps)
    c, worst, _, layer = _rollout(actuator, level, compiled=True, steps=steps)
    assert layer._c is not None
    np.testing.assert_allclose(c, python, rtol=0, atol=1e-9)
    assert worst <= 1e-6


@pytest.mark.parametrize("compiled", [False, pytest.param(True, marks=needs_cc)])
def test_an_undeclared_lag_warns_once_per_episode_and_is_counted(compiled):
    m = arm_set().tighten(0.99, "cvar")
    layer = ro.SafetyLayer(m, DT, velocity_limit=2.0, compiled=compiled)
    plant = ActuatorPlant(ro.FirstOrderLag(0.5), "velocity", m.nq, DT)
    rng = np.random.default_rng(1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(2):
            q, dq = ARM_Q0.copy(), np.zeros(3)
            layer.reset(q, dq, ARM_X0, ARM_P0)
            plant.reset(dq)
            for _ in range(100):
                u = layer.command(rng.uniform(-1, 1, layer.action_dim), q, dq, ARM_X0, None, ARM_P0)
                q, dq = plant.step(q, dq, u)
            if compiled:
                assert layer._c.diagnostics.status & ro.controller.WARN_PLANT_MISMATCH
    mismatch = [w for w in caught if issubclass(w.category, PlantMismatchWarning)]
    assert len(mismatch) == 2  # once per episode
    assert "no actuator (q+ = q + dt u) declared" in str(mismatch[0].message)
    assert layer.diagnostics["plant_mismatches"] > 50


@pytest.mark.parametrize("compiled", [False, pytest.param(True, marks=needs_cc)])
def test_a_redrawn_measurement_and_a_moving_obstacle_are_not_a_plant_mismatch(compiled):
    """The wall p is measured afresh each step (1 cm noise) and the obstacle x jumps off its extrapolation:
    the rows' innovations are centimetres, but the plant is exact, so nothing is flagged; the same stream
    through an undeclared lag still is (the test keeps its sensitivity)."""
    m = arm_set().tighten(0.99, "cvar")
    counts = {}
    for lag in (None, ro.FirstOrderLag(0.5)):
        layer = ro.SafetyLayer(m, DT, velocity_limit=2.0, compiled=compiled)
        plant = ActuatorPlant(lag, "velocity", m.nq, DT) if lag is not None else None
        rng = np.random.default_rng(2)
        q, dq = ARM_Q0.copy(), np.zeros(3)
        layer.reset(q, dq, ARM_X0, ARM_P0)
        if plant is not None:
            plant.reset(dq)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for _ in range(300):
                p = ARM_P0 + rng.normal(0.0, 0.01, 1)
                x = ARM_X0 + rng.normal(0.0, 0.01, 2)
                u = layer.command(rng.uniform(-1, 1, layer.action_dim), q, dq, x, np.zeros(2), p)
                q, dq = plant.step(q, dq, u) if plant is not None else (q + DT * u, u)
        counts[lag is None] = (layer.diagnostics["plant_mismatches"],
                               sum(issubclass(w.category, PlantMismatchWarning) for w in caught))
    assert counts[True] == (0, 0)
    assert counts[False][0] > 200 and counts[False][1] == 1


def test_fit_actuator_recovers_a_lag_and_a_delay_within_five_percent():
    rng = np.random.default_rng(0)
    steps, rate, delay = 3000, np.array([0.35, 0.8]), 3
    u = np.repeat(rng.uniform(-1, 1, (steps // 20, 2)), 20, axis=0)  # a staircase of commands
    plant = ActuatorPlant(ro.FirstOrderLag(rate) + ro.Delay(delay), "velocity", 2, DT)
    plant.reset(np.zeros(2))
    v = np.zeros((steps, 2))
    q, dq = np.zeros(2), np.zeros(2)
    for k in range(steps - 1):
        q, dq = plant.step(q, dq, u[k])
        v[k + 1] = dq + rng.normal(0, 1e-3, 2)  # measurement noise
    fit = ro.fit_actuator(u, v, DT)
    assert fit.delay == delay
    np.testing.assert_allclose(fit.rate, rate, rtol=0.05)
    assert fit.r_squared > 0.95
    np.testing.assert_allclose(fit.time_constant, -DT / np.log(1 - rate), rtol=0.1)
    assert fit.actuator == ro.Actuator(fit.rate, delay)
    with pytest.raises(InvalidParameterError, match="same shape"):
        ro.fit_actuator(u, v[:, :1], DT)
    with pytest.raises(InvalidParameterError, match="does not follow"):
        ro.fit_actuator(-u, v, DT)


def test_a_system_file_declares_its_actuator(tmp_path):
    """layer_options["actuator"]: the plant task simulates it, the layer predicts through it, verify keeps it."""
    path = tmp_path / "disc_lag.py"
    path.write_text(DISC.read_text().replace('"velocity_limit": 2.0}', '"velocity_limit": 2.0, '
                                             '"actuator": ro.FirstOrderLag(0.7) + ro.Delay(1)}'))
    system = load_system(path)
    declared = verify_system(system, policy="boundary", steps=1500, seed=0)[0]
    assert declared.kept and declared.worst_nominal_excess <= 1e-6
    system.plant = ro.FirstOrderLag(0.7) + ro.Delay(1)  # the same servo, the layer not told of it
    with pytest.warns(PlantMismatchWarning):
        blind = verify_system(system, policy="boundary", steps=1500, seed=0, actuator=None)[0]
    assert not blind.kept and "noise-free" in blind.reasons[-1]


def test_verify_passes_on_one_mismatch_warning_for_many_episodes():
    """The layer warns once an episode; verify's run of several episodes says it once and counts the steps."""
    system = load_system(DISC)
    system.plant = ro.FirstOrderLag(0.7)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = verify_system(system, policy="boundary", steps=400, seed=0, max_episode_steps=100)[0]
    assert len([w for w in caught if issubclass(w.category, PlantMismatchWarning)]) == 1
    assert report.plant_mismatch_steps > 300  # nearly every step of the 4 episodes, counted


@needs_cc
def test_a_controller_with_a_declared_actuator_builds_clean(tmp_path):
    path = tmp_path / "disc_delay.py"
    path.write_text(DISC.read_text().replace('"velocity_limit": 2.0}', '"velocity_limit": 2.0, '
                                             '"actuator": ro.FirstOrderLag(0.7) + ro.Delay(2)}'))
    folder = tmp_path / "disc"
    assert cli_main(["codegen", str(path), "--controller", str(folder), "--name", "disc"]) == 0
    header = (folder / "disc_controller.h").read_text()
    assert "#define DISC_DELAY 2" in header and "DISC_WARN_PLANT_MISMATCH 256" in header
    assert ".actuator_rate = {0.7, 0.7}" in (folder / "disc_params.c").read_text()
    run = subprocess.run(["make", "-s", "controller"], cwd=folder, capture_output=True, text=True)
    assert run.returncode == 0 and "warning" not in run.stderr, run.stderr


def test_verify_declares_an_actuator_from_the_command_line(tmp_path, capsys):
    """`roscom verify --lag --delay` tells the layer; here the plant is the file's exact one, so the layer that
    expects a late servo is told it was wrong, loudly."""
    args = ["verify", "--constraints", str(DISC), "--policy", "boundary", "--steps", "400", "--out", str(tmp_path)]
    with pytest.warns(PlantMismatchWarning, match=r"FirstOrderLag\(0.7\) \+ Delay\(1\)"):
        cli_main(args + ["--lag", "0.7", "--delay", "1"])
    assert "the plant departed from the layer's model on" in capsys.readouterr().out
    assert cli_main(args + ["--delay", "-1"]) == 2
    assert "Delay steps must be a non-negative integer, got -1" in capsys.readouterr().err
    assert cli_main(args + ["--lag", "fast"]) == 2
    assert "--lag must be a rate" in capsys.readouterr().err
