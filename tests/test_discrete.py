"""The discrete-time map: under the exact plant it meets the sampled target at every step the box allows.

Velocity level: every slack-free inequality row ends the step at or below
``max(0, (1 - K_c dt) e)`` and every equality row at ``(1 - K_c dt) e``.
Acceleration level (ZOH): the same for the inequalities, and equality rows
follow the discrete cascade ``psi_k = (1 - K_v dt) psi_{k-1}`` with
``psi_k = (e_{k+1} - (1 - K_c dt) e_k) / dt``. The paper's Euler map, on the
same rollouts, misses by orders of magnitude more: the check can fail.
"""
import importlib.util
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import roscom_opt as ro
from conftest import ARM_DX, ARM_P0, ARM_Q0, ARM_X0, arm_actions, arm_rollout, arm_set, needs_cc, seven_joint_arm
from roscom_opt.plant_task import integrate
from roscom_opt.system_file import load_system

DT, K_C, K_V = 0.01, 10.0, 20.0
STEPS = 1500


def _system(name):
    if name == "arm3":
        return arm_set().tighten(0.99, "cvar"), ARM_Q0, ARM_X0, ARM_DX, ARM_P0, 2.0, 20.0
    m, q0 = seven_joint_arm()
    return m, q0, np.zeros(0), np.zeros(0), np.zeros(1), 1.5, 10.0


def _misses(name, level, actions, discretisation, steps=STEPS, mode="nullspace"):
    """Worst miss of the sampled target over the steps whose box left room; also how close rows came."""
    m, q, x, dx, p, v_max, a_max = _system(name)
    layer = ro.SafetyLayer(m, DT, level=level, velocity_limit=v_max, acceleration_limit=a_max, K_c=K_C, K_v=K_V,
                           discretisation=discretisation, mode=mode)
    rng = np.random.default_rng(0)
    dq = np.zeros(m.nq)
    layer.reset(q, dq, x, p, dx)
    rows = m.functions["constraint_rows"]
    slack = np.array([row.has_slack for row in m.rows])
    e = np.array(rows(q, x, p, m.offsets)).ravel()
    psi = None
    worst, closest, free = 0.0, np.inf, 0
    for k in range(steps):
        u = layer.command(arm_actions(actions, k, layer.action_dim, rng), q, dq, x, dx, p)
        room = discretisation == "euler" or layer.diagnostics["predicted_excess"] == 0.0
        q, dq = integrate(level, q, dq, u, DT)
        x = x + DT * dx
        e_next = np.array(rows(q, x, p, m.offsets)).ravel()
        miss = np.max(e_next[slack] - np.maximum(0.0, (1 - K_C * DT) * e[slack]))
        if (~slack).any() and level == "velocity":
            miss = max(miss, np.max(np.abs(e_next - (1 - K_C * DT) * e)[~slack]))
        elif (~slack).any():
            psi_next = (e_next - (1 - K_C * DT) * e) / DT
            if psi is not None:
                miss = max(miss, DT * np.max(np.abs(psi_next - (1 - K_V * DT) * psi)[~slack]))
            psi = psi_next
        if room:
            free += 1
            worst = max(worst, miss)
        closest = min(closest, -np.max(e_next[slack]))
        e = e_next
    return worst, closest, free


@pytest.mark.parametrize("actions", ["random", "sinusoid"])
@pytest.mark.parametrize("level", ["velocity", "acceleration"])
@pytest.mark.parametrize("name", ["arm3", "arm7"])
def test_sampled_target_is_met_under_the_exact_plant(name, level, actions):
    worst, closest, free = _misses(name, level, actions, "discrete")
    assert free >= 0.95 * STEPS  # the box left room on nearly every step, so the claim is tested on them
    assert closest < 1e-3  # some row came within a millimetre of its bound (or past it where the box bound)
    assert worst <= 1e-6


@pytest.mark.parametrize("level", ["velocity", "acceleration"])
@pytest.mark.parametrize("name", ["arm3", "arm7"])
def test_qp_mode_meets_the_sampled_target_too(name, level):
    """QP rows at the prediction (velocity) or on the next velocity (acceleration) on top of the discrete map."""
    worst, _, free = _misses(name, level, "random", "discrete", mode="qp")
    assert free >= 0.95 * STEPS and worst <= 1e-6


@pytest.mark.parametrize("level", ["velocity", "acceleration"])
def test_the_euler_map_misses_the_same_target(level):
    worst, _, _ = _misses("arm3", level, "random", "euler")
    assert worst > 1e-4


def _roomy_arm():
    """The 3-link arm with two inequality rows only, both far from the arm's reachable tips."""
    q = ca.SX.sym("q", 3)
    angles = ca.cumsum(q)
    tip = ca.vertcat(ca.sum1(0.5 * ca.cos(angles)), ca.sum1(0.5 * ca.sin(angles)))
    cs = ro.ConstraintSet(q)
    cs.add_inequality("wall", tip[0] - 1.4, noise=ro.Gaussian(0.0, 0.01))
    cs.add_inequality("floor", -tip[1] - 1.4, noise=ro.Gaussian(0.0, 0.01))
    return cs.tighten(0.99, "cvar")


@pytest.mark.parametrize("level", ["velocity", "acceleration"])
def test_far_from_the_bounds_the_command_is_the_euler_command(level):
    """Rows with room to spare change the command only by their curvature over one step: under 1% here."""
    m = _roomy_arm()
    layers = [ro.SafetyLayer(m, DT, level=level, velocity_limit=1.0, acceleration_limit=10.0, discretisation=d)
              for d in ("discrete", "euler")]
    rows = m.functions["constraint_rows"]
    rng = np.random.default_rng(3)
    compared = 0
    while compared < 50:
        q, dq, alpha = rng.uniform(-2, 2, 3), rng.uniform(-0.5, 0.5, 3), rng.uniform(-1, 1, 3)
        if np.max(np.array(rows(q, [], [], m.offsets))) > -0.2:
            continue  # within 0.2 m of a bound: not far
        compared += 1
        for layer in layers:
            layer.reset(q, dq)
        new, old = (layer.command(alpha, q, dq) for layer in layers)
        assert np.max(np.abs(new - old)) <= 1e-2 * np.max(np.abs(old))


def test_predicted_excess_reports_a_binding_box():
    """An obstacle row pushed at 2 m/s against a 0.05 rad/s box: the step cannot keep it; the layer says so."""
    m = arm_set().tighten(0.99, "cvar")
    layer = ro.SafetyLayer(m, DT, velocity_limit=0.05)
    elbow = np.array([0.5 * np.cos(ARM_Q0[0]), 0.5 * np.sin(ARM_Q0[0])])
    x = elbow + np.array([0.17, 0.0])
    dx = np.array([-2.0, 0.0])
    layer.reset(ARM_Q0, None, x, ARM_P0, dx)
    layer.command(np.zeros(3), ARM_Q0, None, x, dx, ARM_P0)
    assert layer.diagnostics["predicted_excess"] > 1e-3


def _carry_over(compiled, interpreted):
    """The compiled step's carried state (slack, basis, cascade memory, prediction, tracking) into the
    interpreted layer: each step then starts from the same state. Over a rollout the two would part at
    a threshold (the basis defect's 1e-9, a slack landing on zero) that round-off of the two SVD
    fallbacks, LAPACK's and the C Jacobi's, puts on different sides."""
    c = compiled._c
    interpreted._s[:], interpreted._N_prev[:], interpreted._psi_prev[:] = compiled._s, compiled._N_prev, compiled._psi_prev
    interpreted._predicted[:] = c.view("predicted_prev")
    interpreted._q_predicted[:] = c.view("q_predicted_prev")
    interpreted._has_prediction = bool(c._head.has_prediction)
    t, u = interpreted.tracking, compiled.tracking
    if t is not None:
        t._sums[:], t.margin[:], t._count[:] = u._sums, u.margin, u._count


@pytest.mark.parametrize("level", ["velocity", "acceleration"])
@pytest.mark.parametrize("name", ["arm3", "arm7"])
def test_the_compiled_step_equals_the_interpreted_step(name, level):
    """The C step (templates/controller.c around the generated map) against the Python step around
    the interpreted map, from the same state at each of 300 steps: commands, slack, basis to 1e-9."""
    m, q, x, dx, p, v_max, a_max = _system(name)
    kwargs = dict(level=level, velocity_limit=v_max, acceleration_limit=a_max)
    compiled, interpreted = ro.SafetyLayer(m, DT, compiled=True, **kwargs), ro.SafetyLayer(m, DT, compiled=False,
                                                                                           **kwargs)
    assert compiled.compiled and compiled._c is not None
    dq = np.zeros(m.nq)
    for layer in (compiled, interpreted):
        layer.reset(q, dq, x, p, dx)
    np.testing.assert_allclose(compiled._N_prev, interpreted._N_prev, rtol=0, atol=1e-9)  # the same start basis
    rng = np.random.default_rng(5)
    resets = 0
    for _ in range(300):
        _carry_over(compiled, interpreted)
        alpha = rng.uniform(-1, 1, m.tangent_dim)
        a = compiled.command(alpha, q, dq, x, dx, p)
        b = interpreted.command(alpha, q, dq, x, dx, p)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
        np.testing.assert_allclose(compiled._s, interpreted._s, rtol=0, atol=1e-9)
        np.testing.assert_allclose(compiled._N_prev, interpreted._N_prev, rtol=0, atol=1e-9)
        resets = compiled.diagnostics["basis_resets"]
        q, dq = integrate(level, q, dq, a, DT)
        x = x + DT * dx
    assert compiled.diagnostics["steps"] == 300 and resets == interpreted.diagnostics["basis_resets"]


def test_a_runaway_slack_restarts_the_cascade_instead_of_failing():
    """A plant that stops following (blocked, or a state set anew) can drive the acceleration cascade's
    slack off: the layer restarts it at the current state, says so, and keeps a finite command."""
    m = arm_set().tighten(0.99, "cvar")
    layer = ro.SafetyLayer(m, DT, level="acceleration", velocity_limit=2.0, acceleration_limit=20.0)
    dq = np.zeros(3)
    layer.reset(ARM_Q0, dq, ARM_X0, ARM_P0)
    expected = layer.slack.copy()
    layer.slack[:] = 1e6  # what many steps of a plant that does not move leave behind
    with pytest.warns(RuntimeWarning, match="cascade's slack ran away"):
        u = layer.command(np.zeros(3), ARM_Q0, dq, ARM_X0, None, ARM_P0)
    assert layer.diagnostics["cascade_restarts"] == 1
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 20.0)
    assert np.max(np.abs(layer.slack - expected)) < 1.0  # back at the slack a reset gives, one step on


def _landing_rollout(level, steps, perturb):
    """A 3000-step rollout of the 3-link arm; at every landing event (acceleration level: a slack whose rate is
    replaced so that it does not cross zero; velocity level: a slack synchronised to the state's room, or one
    that crosses zero) the step is run again from a state moved by 1e-12, and the largest change of the
    command is returned, with the count."""
    m, q, x, dx, p, v_max, a_max = _system("arm3")
    layer = ro.SafetyLayer(m, DT, level=level, velocity_limit=v_max, acceleration_limit=a_max)
    rng = np.random.default_rng(2)
    dq = np.zeros(m.nq)
    layer.reset(q, dq, x, p, dx)
    worst, events = 0.0, 0
    for k in range(steps):
        alpha = arm_actions("random" if k % 1000 < 500 else "sinusoid", k, layer.action_dim, rng)
        s = layer.slack.copy()
        before = layer._snapshot()
        u = layer.command(alpha, q, dq, x, dx, p)
        after = layer._snapshot()
        s_next = layer.slack
        if level == "acceleration":
            # landed: the rate replaced by -s / dt, of which the slack takes the half step (s / 2)
            event = np.any((np.abs(s_next - 0.5 * s) <= 1e-12 * np.abs(s)) & (np.abs(s) > 1e-12))
        else:
            event = np.any(layer.outputs["s_sync"] != s) or np.any(s * s_next < 0.0)
        if event:
            events += 1
            direction = rng.standard_normal(m.nq)
            layer._restore(before)
            moved = layer.command(alpha, q + perturb * direction, dq + (perturb * direction if level ==
                                                                         "acceleration" else 0.0), x, dx, p)
            worst = max(worst, float(np.max(np.abs(moved - u))))
            layer._restore(after)
        q, dq = integrate(level, q, dq, u, DT)
        x = x + DT * dx
    return worst, events


@pytest.mark.parametrize("level", ["velocity", "acceleration"])
def test_a_landing_slack_moves_the_command_by_the_order_of_the_state_change(level):
    """The map is continuous where a slack lands (issue 22): 1e-12 of state moves the command by far less than
    1e-6 at every such event of a 3000-step rollout."""
    worst, events = _landing_rollout(level, 3000, 1e-12)
    assert events >= 20
    assert worst <= 1e-6


def _arm_rollout(level, compiled, steps, shift=0.0):
    return arm_rollout(_system("arm3")[0], level, compiled, steps, shift)


@needs_cc
def test_compiled_and_interpreted_rollouts_agree_over_ten_thousand_steps_at_the_velocity_level():
    np.testing.assert_allclose(_arm_rollout("velocity", True, 10_000), _arm_rollout("velocity", False, 10_000),
                               rtol=0, atol=1e-6)


@needs_cc
def test_at_the_acceleration_level_rollouts_part_smoothly_as_round_off_grows():
    """Issue 22 item 9. The acceleration-level loop of this arm amplifies any difference, e-folding every
    176-258 steps (scripts/rollout_sensitivity.py): the interpreted map against itself from a start moved by
    1e-13 parts as fast as the C map does from the same start, so no implementation that is not bit-identical
    agrees over 1e4 steps. What the map owes is no jump: both departures stay below 1e-6 for 2000 steps (2e-7
    and 6e-9 now). A landing slack left at +-1e-18 by round-off once split them by 0.95 rad/s^2 at step 114,
    from 3e-11 the step before (manifold.LANDED)."""
    steps = 2000
    interpreted = _arm_rollout("acceleration", False, steps)
    moved = _arm_rollout("acceleration", False, steps, shift=1e-13 * np.array([1.0, -1.0, 0.5]))
    compiled = _arm_rollout("acceleration", True, steps)
    assert np.abs(moved - interpreted).max() <= 1e-6
    assert np.abs(compiled - interpreted).max() <= 1e-6


def _velocity_rows_script():
    path = Path(__file__).resolve().parents[1] / "scripts" / "velocity_rows.py"
    spec = importlib.util.spec_from_file_location("velocity_rows", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("actions", ["sinusoid", "random"])
@pytest.mark.parametrize("a_max", [20.0, 200.0])
def test_velocity_rows_keep_the_line_where_the_velocity_limit_binds(a_max, actions, compiled):
    """Issue 22 item 8: examples/three_link_line.py at the acceleration level, 3000 steps under the exact plant.
    The velocity limits were a box that clipped the rows' correction, and the cascade's slack chattered (the line
    drifted 5.6 mm at 20 rad/s^2 and 8.3 cm at 200 under the smooth actions); now the line stays within 2 mm and
    every inequality, the joint speeds' included, within 5e-4 of its bound."""
    script = _velocity_rows_script()
    system = load_system(script.SYSTEM)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no cascade restart, no infeasible set
        r = script.rollout(system, "acceleration", a_max, actions, compiled)
    assert r["drift"] <= 2e-3
    assert r["excess"] <= 5e-4
    assert r["speeding"] <= 5e-4


def test_a_joint_held_at_its_velocity_row_moves_the_command_continuously():
    """Where a joint joins the velocity rows' active set the command is continuous: 1e-12 of state moves it
    by at most 1e-6 at every step of a rollout on which some joint's command sits on its velocity bound."""
    system = load_system(_velocity_rows_script().SYSTEM)
    m = system.manifold
    layer = system.layer(acceleration_limit=200.0)
    rng = np.random.default_rng(1)
    q, dq = system.q0.copy(), np.zeros(m.nq)
    layer.reset(q, dq)
    worst, held = 0.0, 0
    for k in range(600):
        alpha = arm_actions("sinusoid", k, layer.action_dim, rng)
        before = layer._snapshot()
        u = layer.command(alpha, q, dq)
        after = layer._snapshot()
        rate = min(layer.K_v, 1.0 / layer.dt)
        bound = np.minimum(layer.acceleration_limit, rate * (layer.velocity_limit - np.sign(u) * dq))
        if np.any(np.abs(np.abs(u) - bound) <= 1e-9 * bound):
            held += 1
            layer._restore(before)
            direction = rng.standard_normal(m.nq)
            moved = layer.command(alpha, q + 1e-12 * direction, dq + 1e-12 * direction)
            worst = max(worst, float(np.max(np.abs(moved - u))))
            layer._restore(after)
        q, dq = integrate("acceleration", q, dq, u, DT)
    assert held >= 20
    assert worst <= 1e-6
