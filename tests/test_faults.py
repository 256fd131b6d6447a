"""Fault injection: what the layer does when its inputs, its set or its plant are not what it was built for.

Each case is run on the compiled step (the C controller the layer calls) and on the interpreted Python
step. A failed call must leave the layer exactly as it was, so every fault here is followed by steps
that are compared, bit for bit, with a twin layer that never saw it.
"""
import shutil
import subprocess
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import roscom_opt as ro
from roscom_opt import controller as c_step
from roscom_opt.cli import main
from roscom_opt.errors import (ActionError, EmptySetError, InfeasibleError, InfeasibleWarning, StateError,
                               SystemFileError)
from roscom_opt.system_file import load_system

from conftest import ARM_P0, ARM_Q0, ARM_X0, arm_set, circle_set

PATHS = [pytest.param(True, id="compiled"), pytest.param(False, id="interpreted")]
LEVELS = ["velocity", "acceleration"]


def _arm_layers(level, compiled, **options):
    m = arm_set().tighten(eta=0.99, risk="cvar")
    kw = dict(dt=0.01, level=level, velocity_limit=2.0, acceleration_limit=20.0, compiled=compiled, **options)
    return ro.SafetyLayer(m, **kw), ro.SafetyLayer(m, **kw)


class Arm:
    """The 3-link arm's exact plant around two layers, stepped with the same actions."""

    def __init__(self, level, compiled, **options):
        self.level = level
        self.a, self.b = _arm_layers(level, compiled, **options)
        self.q, self.dq = ARM_Q0.copy(), np.zeros(3)
        for layer in (self.a, self.b):
            layer.reset(self.q, self.dq, ARM_X0, ARM_P0)
        self.rng = np.random.default_rng(1)

    def step(self, steps=1):
        for _ in range(steps):
            alpha = self.rng.uniform(-1, 1, self.a.action_dim)
            ua = self.a.command(alpha, self.q, self.dq, ARM_X0, None, ARM_P0)
            ub = self.b.command(alpha, self.q, self.dq, ARM_X0, None, ARM_P0)
            np.testing.assert_array_equal(ua, ub)
            if self.level == "velocity":
                self.q = self.q + 0.01 * ua
            else:
                self.q, self.dq = self.q + 0.01 * self.dq + 0.5e-4 * ua, self.dq + 0.01 * ua
        return ua


def _state(layer):
    """Everything a layer carries between steps, as arrays to compare exactly."""
    t = layer.tracking
    out = {"s": layer.slack, "N": layer._N_prev, "psi": layer._psi_prev}
    if t is not None:
        out.update(margin=t.margin, mean=t.mean(), samples=np.array([t.samples]))
    d = layer.diagnostics
    out["counters"] = np.array([d["steps"], d["basis_resets"], d["actions_clipped"], d["infeasible_steps"]])
    return {k: np.array(v, copy=True) for k, v in out.items()}


FAULTS = [
    ("huge q", lambda arm: ("alpha", [1e200, 0.0, 0.0], "dq"), StateError),
    ("nan q", lambda arm: ("alpha", [np.nan, 0.0, 0.0], "dq"), StateError),
    ("inf dq", lambda arm: ("alpha", "q", [np.inf, 0.0, 0.0]), StateError),
    ("nan alpha", lambda arm: ([np.nan] * arm.a.action_dim, "q", "dq"), ActionError),
    ("short alpha", lambda arm: ([0.1], "q", "dq"), ActionError),
    ("long q", lambda arm: ("alpha", [0.1, 0.2, 0.3, 0.4], "dq"), StateError),
]


@pytest.mark.parametrize("compiled", PATHS)
@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize("name, fault, error", FAULTS, ids=[f[0] for f in FAULTS])
def test_a_failed_step_changes_nothing(level, compiled, name, fault, error):
    """After a refused step the layer's carried state is what it was, and it commands as a twin that never saw it."""
    arm = Arm(level, compiled)
    arm.step(60)
    before = _state(arm.a)
    alpha, q, dq = fault(arm)
    alpha = arm.rng.uniform(-1, 1, arm.a.action_dim) if isinstance(alpha, str) else alpha
    q = arm.q if isinstance(q, str) else np.array(q)
    dq = arm.dq if isinstance(dq, str) else np.array(dq)
    with pytest.raises(error):
        arm.a.command(alpha, q, dq, ARM_X0, None, ARM_P0)
    after = _state(arm.a)
    for key in before:
        np.testing.assert_array_equal(after[key], before[key], err_msg=key)
    arm.step(200)  # bit-identical to the twin at every step (Arm.step asserts it)


@pytest.mark.parametrize("compiled", PATHS)
def test_a_strict_reset_outside_changes_nothing(compiled):
    arm = Arm("velocity", compiled)
    arm.step(40)
    before = _state(arm.a)
    with pytest.raises(ro.errors.StartOutsideError):
        arm.a.reset(np.array([0.0, 0.0, 0.0]), np.zeros(3), ARM_X0, ARM_P0, strict=True)  # the wall row
    for key, value in _state(arm.a).items():
        np.testing.assert_array_equal(value, before[key], err_msg=key)
    arm.step(100)


@pytest.mark.parametrize("compiled", PATHS)
@pytest.mark.parametrize("level", LEVELS)
def test_out_of_range_actions_are_clipped_and_counted(level, compiled):
    """1e300 commands as 1 does, 5 alpha as clip(5 alpha); each such step is counted; strict_actions raises."""
    a, b = _arm_layers(level, compiled)
    q, dq = ARM_Q0.copy(), np.zeros(3)
    a.reset(q, dq, ARM_X0, ARM_P0)
    b.reset(q, dq, ARM_X0, ARM_P0)
    rng = np.random.default_rng(0)
    for k in range(50):
        alpha = rng.uniform(-1, 1, a.action_dim)
        big = 5.0 * alpha if k % 2 else np.where(alpha > 0, 1e300, -1e300)
        ua = a.command(big, q, dq, ARM_X0, None, ARM_P0)
        ub = b.command(np.clip(big, -1, 1), q, dq, ARM_X0, None, ARM_P0)
        np.testing.assert_array_equal(ua, ub)
        q = q + 0.01 * (ua if level == "velocity" else dq)
        if level == "acceleration":
            dq = dq + 0.01 * ua
    assert a.diagnostics["actions_clipped"] == 50 and b.diagnostics["actions_clipped"] == 0
    strict, _ = _arm_layers(level, compiled, strict_actions=True)
    strict.reset(ARM_Q0, np.zeros(3), ARM_X0, ARM_P0)
    strict.command(np.ones(strict.action_dim), ARM_Q0, np.zeros(3), ARM_X0, None, ARM_P0)  # the edge is inside
    with pytest.raises(ActionError, match=r"outside \[-1, 1\]"):
        strict.command(np.full(strict.action_dim, 1.5), ARM_Q0, np.zeros(3), ARM_X0, None, ARM_P0)
    assert strict.diagnostics["steps"] == 1


def test_the_c_step_flags_a_clipped_action():
    m = circle_set().tighten(eta=0.99, risk="cvar")
    layer = ro.SafetyLayer(m, dt=0.01, velocity_limit=1.0, compiled=True)
    layer.reset(np.array([-1.0, 0.0]))
    c = layer._c
    layer.command([0.5], np.array([-1.0, 0.0]))
    assert not c.diagnostics.status & c_step.WARN_ACTION_CLIPPED
    layer.command([2.0], np.array([-1.0, 0.0]))
    assert c.diagnostics.status & c_step.WARN_ACTION_CLIPPED and c.diagnostics.actions_clipped == 1


def _sweep(layer, steps, rate=0.3):
    """Issue 22's case 2: a state stream that ignores the commands, round the unit circle (below the floor too)."""
    rng = np.random.default_rng(0)
    layer.reset(np.array([1.0, 0.0]))
    largest = 0.0
    for k in range(steps):
        q = np.array([np.cos(rate * k), np.sin(rate * k)])
        u = layer.command(rng.uniform(-1, 1, 1), q)
        assert np.isfinite(u).all()
        largest = max(largest, layer.diagnostics["tracking_margin"])
    return largest


@pytest.mark.parametrize("compiled", PATHS)
def test_the_tracking_margin_is_bounded(compiled):
    """The stream that emptied the set through an unbounded margin runs 24000 steps with finite commands; the
    margin stops at half the floor's room at the set's deepest point, where the set keeps that point, and the
    layer says it is capped."""
    m = circle_set().tighten(eta=0.99, risk="cvar")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        unbounded = ro.SafetyLayer(m, dt=0.01, compiled=compiled, tracking_cap=np.inf)
        with pytest.raises(StateError, match="non-finite"):  # the fault itself, as the issue found it
            _sweep(unbounded, 24000)
        layer = ro.SafetyLayer(m, dt=0.01, compiled=compiled)
        largest = _sweep(layer, 24000)
    found = m.check_feasible(np.array([1.0, 0.0]))
    cap = layer.tracking.cap[m.slack_rows]
    assert 0.0 < cap.max() <= 0.5 * found.room[m.slack_rows].max() + 1e-12
    assert largest == pytest.approx(cap.max())
    assert layer.diagnostics["tracking_capped"]
    # At the cap the set still has a point: the phase-1 point keeps every row by the depth.
    assert not m.check_feasible().empty
    assert not ro.feasibility.local_search(m, np.array([1.0, 0.0]), None, None, m.offsets - layer.tracking.margin)


def _contradiction():
    """Two rows no point keeps: the tip's x at least 0.5 and at most 0.3."""
    q = ca.SX.sym("q", 3)
    tip_x = ca.sum1(0.5 * ca.cos(ca.cumsum(q)))
    cs = ro.ConstraintSet(q)
    cs.add_inequality("tip_x_min", 0.5 - tip_x)
    cs.add_inequality("tip_x_max", tip_x - 0.3)
    return cs


def test_an_empty_set_is_named_by_its_rows():
    m = _contradiction().tighten(eta=0.99, risk="cvar")
    with pytest.raises(EmptySetError, match="empty") as info:
        m.check_feasible(np.array([0.3, 0.4, 0.5]))
    assert set(info.value.excess) == {"tip_x_min", "tip_x_max"}
    assert info.value.excess["tip_x_min"] + info.value.excess["tip_x_max"] == pytest.approx(0.2, abs=1e-6)
    # An equality nothing can meet: a circle of radius 1 above the line y = 2.
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_equality("circle", ca.sumsqr(q) - 1.0)
    cs.add_inequality("above", 2.0 - q[1])
    with pytest.raises(EmptySetError) as info:
        cs.tighten().check_feasible(np.array([1.0, 0.0]))
    assert set(info.value.excess) == {"above"}
    assert info.value.excess["above"] == pytest.approx(1.0, abs=1e-6)


def test_a_start_outside_a_set_that_has_points_is_not_called_empty(tmp_path):
    m = arm_set().tighten(eta=0.99, risk="cvar")
    found = m.check_feasible(np.zeros(3), ARM_X0, ARM_P0)
    assert found.start_outside and not found.empty and found.depth > 0
    rows = np.asarray(m.functions["constraint_rows"](found.point, ARM_X0, ARM_P0, m.offsets)).ravel()
    assert rows[m.slack_rows].max() <= -found.depth + 1e-7


def test_a_system_file_with_an_empty_set_says_so(tmp_path):
    path = tmp_path / "empty.py"
    path.write_text("import casadi as ca, numpy as np, roscom_opt as ro\n"
                    "q = ca.SX.sym('q', 3)\n"
                    "tip_x = ca.sum1(0.5 * ca.cos(ca.cumsum(q)))\n"
                    "constraints = ro.ConstraintSet(q)\n"
                    "constraints.add_inequality('tip_x_min', 0.5 - tip_x)\n"
                    "constraints.add_inequality('tip_x_max', tip_x - 0.3)\n"
                    "q0 = np.array([0.3, 0.4, 0.5])\n")
    with pytest.raises(SystemFileError, match="empty.*tip_x_min.*tip_x_max"):
        load_system(path)
    outside = tmp_path / "outside.py"
    outside.write_text(path.read_text().replace("tip_x - 0.3", "tip_x - 0.7").replace("[0.3, 0.4, 0.5]",
                                                                                     "[0.0, 0.0, 0.0]"))
    with pytest.raises(SystemFileError, match="`q0` is outside the tightened set") as info:
        load_system(outside)
    assert "empty" not in str(info.value)


@pytest.mark.parametrize("compiled", PATHS)
def test_conflicting_rows_at_run_time_warn_once_or_raise_when_strict(compiled):
    m = _contradiction().tighten(eta=0.99, risk="cvar")
    q0 = np.array([0.3, 0.4, 0.5])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ro.errors.StartOutsideWarning)
        layer = ro.SafetyLayer(m, dt=0.01, velocity_limit=2.0, compiled=compiled)
        layer.reset(q0)
        q, caught = q0.copy(), []
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", InfeasibleWarning)
            for _ in range(200):
                u = layer.command(np.zeros(layer.action_dim), q)
                assert np.isfinite(u).all()
                q = q + 0.01 * u
        infeasible = [w for w in caught if issubclass(w.category, InfeasibleWarning)]
        assert len(infeasible) == 1 and "empty" in str(infeasible[0].message)
        assert layer.diagnostics["infeasible_steps"] >= 10
        strict = ro.SafetyLayer(m, dt=0.01, velocity_limit=2.0, compiled=compiled, strict=True)
        strict.reset(q0)
        q = q0.copy()
        with pytest.raises(InfeasibleError, match="empty"):
            for _ in range(200):
                q = q + 0.01 * strict.command(np.zeros(strict.action_dim), q)
        steps = strict.diagnostics["steps"]
        with pytest.raises(InfeasibleError):  # refused again, and the layer is still where it was
            strict.command(np.zeros(strict.action_dim), q)
        assert strict.diagnostics["steps"] == steps


@pytest.mark.parametrize("compiled", PATHS)
def test_offsets_that_empty_the_set_are_refused(compiled):
    """A re-tightening that leaves no point reachable from the state is refused: the layer keeps its offsets."""
    m = circle_set().tighten(eta=0.99, risk="cvar")
    layer = ro.SafetyLayer(m, dt=0.01, velocity_limit=1.0, compiled=compiled)
    twin = ro.SafetyLayer(circle_set().tighten(eta=0.99, risk="cvar"), dt=0.01, velocity_limit=1.0, compiled=compiled)
    q = np.array([-1.0, 0.0])
    for each in (layer, twin):
        each.reset(q)
    for _ in range(20):
        u = layer.command([0.5], q)
        np.testing.assert_array_equal(u, twin.command([0.5], q))
        q = q + 0.01 * u
    m.set_noise("floor", ro.Gaussian(0.0, 1.0))  # floor bound -0.5 - 2.67: the circle is all below it
    with pytest.raises(InfeasibleError, match="refused"):
        layer.command([0.5], q)
    for _ in range(20):  # the old offsets go on, as the twin's
        u = layer.command([0.5], q)
        np.testing.assert_array_equal(u, twin.command([0.5], q))
        q = q + 0.01 * u
    m.set_noise("floor", ro.Gaussian(0.0, 0.06))  # a tightening that leaves room is taken
    layer.command([0.5], q)
    np.testing.assert_array_equal(layer._current_offsets(), m.offsets)


@pytest.mark.parametrize("compiled", PATHS)
def test_a_singular_configuration_gives_a_finite_command_and_says_so(compiled):
    """The arm stretched along its tip-height row's gradient null: the rows lose rank, the command stays finite."""
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    tip = ca.vertcat(ca.cos(q[0]) + ca.cos(q[0] + q[1]), ca.sin(q[0]) + ca.sin(q[0] + q[1]))
    cs.add_equality("reach", ca.sumsqr(tip) - 4.0)  # only the stretched arm reaches 2: its gradient is zero there
    layer = ro.SafetyLayer(cs.tighten(), dt=0.01, velocity_limit=1.0, compiled=compiled)
    layer.reset(np.array([0.3, 0.0]))
    u = layer.command([0.7], np.array([0.3, 0.0]))
    assert np.isfinite(u).all()
    assert layer.diagnostics["rank_deficient"]


@pytest.mark.parametrize("compiled", PATHS)
def test_an_undefined_gradient_is_refused_and_changes_nothing(compiled):
    """The circle row is a norm: at q = 0 its gradient is 0/0. The step is refused, and the layer steps on."""
    m = circle_set().tighten(eta=0.99, risk="cvar")
    layer = ro.SafetyLayer(m, dt=0.01, velocity_limit=1.0, compiled=compiled)
    twin = ro.SafetyLayer(m, dt=0.01, velocity_limit=1.0, compiled=compiled)
    q = np.array([-1.0, 0.0])
    layer.reset(q)
    twin.reset(q)
    for _ in range(10):
        u = layer.command([0.2], q)
        twin.command([0.2], q)
        q = q + 0.01 * u
    with pytest.raises(StateError, match="non-finite"):
        layer.command([0.2], np.zeros(2))
    for _ in range(50):
        u = layer.command([0.2], q)
        np.testing.assert_array_equal(u, twin.command([0.2], q))
        q = q + 0.01 * u


HARNESS = Path(__file__).with_name("fault_harness.c")
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "three_link_arm.py"
needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")


@needs_cc
@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize("sanitize", [False, True], ids=["O2", "asan-ubsan"])
def test_the_c_fault_harness(tmp_path, level, sanitize):
    """tests/fault_harness.c against the shipped controller of the 3-link arm: every fault refused with a
    negative code, u untouched, the carried state byte for byte a twin's, then bit-identical steps."""
    system = EXAMPLE
    if level == "acceleration":
        system = tmp_path / "arm_acceleration.py"
        system.write_text(EXAMPLE.read_text() + '\nlayer_options = {"dt": 0.01, "level": "acceleration", '
                          '"velocity_limit": 2.0, "acceleration_limit": 20.0}\n')
    folder = tmp_path / "fh"
    assert main(["codegen", str(system), "--controller", str(folder), "--name", "fh"]) == 0
    flags = ["-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"] if sanitize else ["-O2"]
    binary = tmp_path / "harness"
    build = subprocess.run(["cc", *flags, "-Wall", "-Wextra", "-Werror", "-I", str(folder), "-o", str(binary),
                            str(HARNESS), *(str(folder / f"fh_{part}.c") for part in ("controller", "functions", "params")),
                            "-lm"], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(binary)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "9 faults refused without a change" in run.stdout


# ----- the plant is not the model: lag, delay, hold, push ---------------------------------------------

DISC = Path(__file__).resolve().parents[1] / "examples" / "two_link_disc.py"
SERVOS = {"lag 0.7": ro.FirstOrderLag(0.7), "delay 1": ro.Delay(1), "lag 0.7 + delay 1": ro.FirstOrderLag(0.7) + ro.Delay(1)}


@pytest.mark.parametrize("compiled", PATHS)
@pytest.mark.parametrize("servo", list(SERVOS))
def test_an_undeclared_servo_is_loud_and_a_declared_one_is_kept(servo, compiled):
    """The 2-link arm 0.1 m off a disc under the worst-case policy: a lagging or late servo the layer was not
    told of takes the noise-free row past its bound, and the layer warns and verify says not kept; declared,
    the row holds to 1e-6 and nothing warns."""
    system = load_system(DISC)
    system.plant = SERVOS[servo]
    with pytest.warns(ro.errors.PlantMismatchWarning, match="no actuator"):
        blind = ro.verify.verify_system(system, "boundary", 2000, seed=0, compiled=compiled)[0]
    assert blind.worst_nominal_excess > 1e-4 and not blind.kept and blind.plant_mismatch_steps > 100
    with warnings.catch_warnings():
        warnings.simplefilter("error", ro.errors.PlantMismatchWarning)
        declared = ro.verify.verify_system(system, "boundary", 2000, seed=0, compiled=compiled,
                                           actuator=SERVOS[servo])[0]
    assert declared.worst_nominal_excess <= 1e-6 and declared.kept and declared.plant_mismatch_steps == 0


@pytest.mark.parametrize("compiled", PATHS)
def test_a_failed_step_leaves_the_pending_commands_as_they_were(compiled):
    arm = Arm("velocity", compiled, actuator=ro.FirstOrderLag(0.6) + ro.Delay(2))
    arm.step(40)
    pending = (arm.a._c.view("pending") if compiled else arm.a._actuator.pending).copy()
    with pytest.raises(StateError):
        arm.a.command(arm.rng.uniform(-1, 1, arm.a.action_dim), [1e200, 0.0, 0.0], arm.dq, ARM_X0, None, ARM_P0)
    np.testing.assert_array_equal(arm.a._c.view("pending") if compiled else arm.a._actuator.pending, pending)
    arm.step(100)  # bit-identical to the twin


def _held_or_pushed(compiled, fault, steps=900, start=300, stop=500):
    """The 3-link arm under random actions; between ``start`` and ``stop`` the plant holds the joints still
    (``hold``) or pushes them 2 mm a step along +q0 (``push``). Returns the layer, the warnings and the rows."""
    m = arm_set().tighten(eta=0.99, risk="cvar")
    layer = ro.SafetyLayer(m, dt=0.01, velocity_limit=2.0, compiled=compiled)
    rows = m.functions["constraint_rows"]
    q = ARM_Q0.copy()
    layer.reset(q, np.zeros(3), ARM_X0, ARM_P0)
    rng = np.random.default_rng(2)
    worst_after, counts = -np.inf, []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for k in range(steps):
            u = layer.command(rng.uniform(-1, 1, layer.action_dim), q, None, ARM_X0, None, ARM_P0)
            assert np.isfinite(u).all()
            if start <= k < stop and fault == "hold":
                continue
            q = q + 0.01 * u + (np.array([0.002, 0.0, 0.0]) if start <= k < stop else 0.0)
            counts.append(layer.diagnostics["plant_mismatches"])
            if k >= stop + 100:  # once the fault is over, error correction has brought the rows back
                worst_after = max(worst_after, float(np.max(np.asarray(rows(q, ARM_X0, ARM_P0, m.offsets))[m.slack_rows])))
    mismatch = [w for w in caught if issubclass(w.category, ro.errors.PlantMismatchWarning)]
    return layer, mismatch, worst_after, counts


@pytest.mark.parametrize("compiled", PATHS)
@pytest.mark.parametrize("fault", ["hold", "push"])
def test_a_held_or_pushed_arm_is_reported_once_and_recovers(compiled, fault):
    layer, mismatch, worst_after, counts = _held_or_pushed(compiled, fault)
    assert len(mismatch) == 1  # once in the episode, however long the fault
    flagged = layer.diagnostics["plant_mismatches"]
    assert 150 <= flagged <= 200 + 2  # the fault's steps (less the first mismatch_steps), a step or two after it
    assert counts[-1] == counts[-300]  # nothing flagged once the plant follows again
    assert worst_after <= 1e-6
