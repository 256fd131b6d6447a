"""SafetyLayer: the command keeps the tightened constraints, at both levels and in both modes."""
import casadi as ca
import numpy as np
import pytest

import roscom_opt as ro
from conftest import ARM_P0, ARM_Q0, ARM_X0, CONFLICT_DX, arm_set, circle_set, conflict_obstacle
from roscom_opt.errors import (ActionError, CodegenError, InvalidParameterError, QPSolverError, StartOutsideError,
                               StartOutsideWarning, StateError)
from roscom_opt.tangent import null_space_svd

DT = 0.01


def _rollout(layer, m, q, steps, x=None, dx=None, p=None, seed=0, switch_every=300):
    """Integrate the layer's command under random actions; return the worst excess over each bound."""
    rng = np.random.default_rng(seed)
    dq = np.zeros(m.nq)
    x = np.zeros(m.nx) if x is None else x.copy()
    dx = np.zeros(m.nx) if dx is None else dx.copy()
    layer.reset(q, dq, x, p, dx)
    names = m.constraint_set.names
    upper = np.array([m.bounds[n][1] for n in names])
    lower = np.array([m.bounds[n][0] if m.constraint_set[n].is_equality else -np.inf for n in names])
    eq0 = np.array([m.constraint_set[n].is_equality and m.constraint_set[n].tolerance == 0 for n in names])
    targets = np.array([-(m.noise[n].moments()[0]) for n in names])
    worst_excess, worst_eq = -np.inf, 0.0
    values_fn = m.functions["constraint_values"]
    for i in range(steps):
        u = layer.command(rng.uniform(-1, 1, layer.action_dim), q, dq, x, dx, p)
        if layer.level == "velocity":
            q = q + DT * u
        else:
            q, dq = q + DT * dq + 0.5 * DT ** 2 * u, dq + DT * u
        x = x + DT * dx
        if switch_every and i % switch_every == switch_every - 1:
            dx = -dx
        v = np.array(values_fn(q, x, np.zeros(m.np) if p is None else p)).ravel()
        ineq = ~eq0
        worst_excess = max(worst_excess, np.max((v - upper)[ineq]), np.max((lower - v)[ineq]))
        if eq0.any():
            worst_eq = max(worst_eq, np.max(np.abs(v - targets)[eq0]))
    return worst_excess, worst_eq, layer.diagnostics


@pytest.mark.parametrize("level", ["velocity", "acceleration"])
def test_circle_ten_thousand_steps_keep_constraints(level):
    m = circle_set().tighten(0.99, "cvar")
    layer = ro.SafetyLayer(m, DT, level=level, velocity_limit=1.0, acceleration_limit=10.0)
    excess, eq_err, diag = _rollout(layer, m, np.array([-1.0, 0.0]), 10_000)
    assert np.isfinite(excess)
    # Euler steps along a curved manifold drift by O(|u|^2 dt^2) per step, which
    # error correction holds at O(|u|^2 dt / K_c): about 1e-3 here.
    assert eq_err < 2e-3 if level == "velocity" else eq_err < 6e-3
    assert excess <= 1e-3
    assert diag["steps"] == 10_000 and not diag["rank_deficient"]


@pytest.mark.parametrize("level,mode,tol", [("velocity", "nullspace", 2e-3), ("velocity", "qp", 1e-4),
                                            ("acceleration", "nullspace", 5e-3), ("acceleration", "qp", 5e-3)])
def test_arm_with_moving_obstacle_keeps_tightened_bounds(level, mode, tol):
    m = arm_set().tighten(0.99, "cvar")
    layer = ro.SafetyLayer(m, DT, level=level, mode=mode, velocity_limit=2.0, acceleration_limit=20.0)
    excess, _, diag = _rollout(layer, m, ARM_Q0, 10_000, ARM_X0, np.array([0.1, -0.05]), ARM_P0)
    assert excess <= tol, diag
    assert diag["qp_fallbacks"] == 0


def test_velocity_map_keeps_the_error_correction_term():
    """J_c [dq; ds] = -K_c c - J_x dx when no limit is active; N spans the null space of J_c."""
    m = arm_set().tighten(0.99, "cvar")
    f = m.functions["velocity_map"]
    J_fn = m.functions["manifold_jacobian"]
    rng = np.random.default_rng(4)
    s = m.slack_for(ARM_Q0, ARM_X0, ARM_P0) + 0.01
    J_z, J_x = (np.array(v) for v in J_fn(ARM_Q0, s, ARM_X0, ARM_P0, m.offsets))
    N0 = null_space_svd(J_z, m.tangent_dim)
    dx = np.array([0.3, -0.2])
    alpha = rng.normal(size=m.tangent_dim)
    out = f(q=ARM_Q0, s=s, x=ARM_X0, p=ARM_P0, r=m.offsets, dx=dx, N_prev=N0, alpha=alpha, K_c=7.0,
            v_max=np.full(3, np.inf))
    u, N, c = (np.array(out[k]).squeeze(-1) if k != "N" else np.array(out[k]) for k in ("u", "N", "c"))
    np.testing.assert_allclose(J_z @ N, 0.0, atol=1e-12)
    np.testing.assert_allclose(N.T @ N, np.eye(m.tangent_dim), atol=1e-10)
    np.testing.assert_allclose(J_z @ u, -7.0 * c - J_x @ dx, atol=1e-10)
    np.testing.assert_allclose(N.T @ u, alpha, atol=1e-10)


def test_compiled_and_interpreted_paths_agree():
    m = arm_set().tighten(0.99, "cvar")
    kwargs = dict(velocity_limit=2.0)
    a, b = ro.SafetyLayer(m, DT, compiled=True, **kwargs), ro.SafetyLayer(m, DT, compiled=False, **kwargs)
    assert a.compiled and not b.compiled
    for layer in (a, b):
        layer.reset(ARM_Q0, None, ARM_X0, ARM_P0)
    rng = np.random.default_rng(5)
    q = ARM_Q0.copy()
    for _ in range(50):
        alpha = rng.uniform(-1, 1, 3)
        ua = a.command(alpha, q, None, ARM_X0, None, ARM_P0)
        ub = b.command(alpha, q, None, ARM_X0, None, ARM_P0)
        np.testing.assert_allclose(ua, ub, atol=1e-12)
        q = q + DT * ua


def test_bad_actions_and_states_raise_typed_errors():
    m = circle_set().tighten(0.99, "cvar")
    layer = ro.SafetyLayer(m, DT, velocity_limit=1.0)
    with pytest.raises(StateError, match="reset"):
        layer.command([0.0], [-1.0, 0.0])
    layer.reset(np.array([-1.0, 0.0]))
    with pytest.raises(ActionError, match="1 elements"):
        layer.command([0.0, 0.0], [-1.0, 0.0])
    with pytest.raises(ActionError, match="NaN"):
        layer.command([np.nan], [-1.0, 0.0])
    with pytest.raises(StateError, match="q must have 2"):
        layer.command([0.0], [-1.0, 0.0, 0.0])
    with pytest.raises(StateError, match="q contains NaN"):
        layer.command([0.0], [np.inf, 0.0])
    with pytest.raises(StateError, match="dq contains NaN"):
        ro.SafetyLayer(m, DT, level="acceleration").reset(np.array([-1.0, 0.0]), np.array([np.nan, 0.0]))
    with pytest.raises(InvalidParameterError, match="level"):
        ro.SafetyLayer(m, DT, level="jerk")
    with pytest.raises(InvalidParameterError, match="dt"):
        ro.SafetyLayer(m, 0.0)
    acc = ro.SafetyLayer(m, DT, level="acceleration")
    with pytest.raises(StateError, match="dq is required"):
        acc.reset(np.array([-1.0, 0.0]))


def test_nan_measurement_is_named():
    m = arm_set().tighten(0.99, "cvar")
    layer = ro.SafetyLayer(m, DT, velocity_limit=1.0)
    layer.reset(ARM_Q0, None, ARM_X0, ARM_P0)
    with pytest.raises(StateError, match="p contains NaN"):
        layer.command(np.zeros(3), ARM_Q0, None, ARM_X0, None, np.array([np.nan]))
    with pytest.raises(StateError, match="x must have 2"):
        layer.command(np.zeros(3), ARM_Q0, None, np.zeros(3), None, ARM_P0)


def test_rank_deficient_jacobian_is_reported_not_nan():
    q = ca.SX.sym("q", 3)
    cs = ro.ConstraintSet(q)
    cs.add_equality("a", q[0] + q[1] - 1.0)
    cs.add_equality("b", 2.0 * q[0] + 2.0 * q[1] - 2.2)  # parallel to a, and in conflict with it
    m = cs.tighten(0.99, "none")
    layer = ro.SafetyLayer(m, DT, velocity_limit=1.0)
    qv = np.array([0.5, 0.5, 0.0])
    layer.reset(qv)
    for _ in range(100):
        u = layer.command([0.3], qv)
        assert np.all(np.isfinite(u))
        qv = qv + DT * u
    assert layer.diagnostics["rank_deficient"]
    assert layer.diagnostics["smallest_pivot"] < m.rank_tol


def test_reset_outside_constraints_is_reported_and_corrected():
    m = circle_set().tighten(0.99, "var")
    layer = ro.SafetyLayer(m, DT, velocity_limit=1.0)
    q = np.array([-0.6, -0.8])  # on the circle but below the tightened floor
    with pytest.warns(StartOutsideWarning, match=r"floor by 0\.41"):
        layer.reset(q)
    assert layer.diagnostics["start_violation"] > 0.15
    for _ in range(300):
        q = q + DT * layer.command([0.0], q)
    assert -q[1] - 0.5 <= m.bounds["floor"][1] + 1e-3


def test_strict_reset_outside_raises_naming_each_row():
    m = arm_set().tighten(0.99, "cvar")
    layer = ro.SafetyLayer(m, DT, velocity_limit=1.0)
    wall = np.array([1.0])  # the wall moved to x = 1.0: the tip at x = 0.8 is past its tightened bound
    p = wall - 0.25
    with pytest.raises(StartOutsideError, match="wall by") as info:
        layer.reset(ARM_Q0, None, ARM_X0, p, strict=True)
    assert set(info.value.excess) == {"wall"} and info.value.excess["wall"] > 0.0
    layer.reset(ARM_Q0, None, ARM_X0, ARM_P0, strict=True)  # inside: no error, no warning


def test_qp_matches_reference_projection_and_reports_status():
    from scipy.optimize import minimize
    m = arm_set().tighten(0.99, "cvar")
    # A slow inequality decay (gamma) makes the QP's rows stricter than the slack dynamics, so they bind.
    layer = ro.SafetyLayer(m, DT, mode="qp", velocity_limit=0.8, qp_gamma=0.5)
    layer.reset(ARM_Q0, None, ARM_X0, ARM_P0)
    rng = np.random.default_rng(6)
    checked = 0
    q = ARM_Q0.copy()
    for _ in range(200):
        u = layer.command(rng.uniform(-1, 1, 3), q, None, ARM_X0, None, ARM_P0)
        out = layer.outputs
        if layer.diagnostics["qp_status"] != "reference feasible":
            J_q = out["J_q"].reshape(3, m.n_rows).T
            u_ref = out["u"][:3]
            # The rows at the sampled prediction of u_ref: e(q + dt u) ~ e_next + dt J (u - u_ref) <= (1 - gamma dt) e.
            b = J_q @ u_ref + ((1 - layer.qp_gamma * DT) * out["g_rows"] - out["e_next"]) / DT
            ref = minimize(lambda v: np.sum((v - u_ref) ** 2), u_ref, jac=lambda v: 2 * (v - u_ref),
                           constraints=[{"type": "ineq", "fun": lambda v: b - J_q @ v, "jac": lambda v: -J_q}],
                           bounds=[(-0.8, 0.8)] * 3, method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
            np.testing.assert_allclose(u, ref.x, atol=1e-6)
            checked += 1
        q = q + DT * u
    assert checked > 5


def test_infeasible_qp_falls_back_or_raises():
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_equality("line", q[0] - 1.0)
    m = cs.tighten(0.99, "none")
    start = np.array([0.0, 0.0])  # far from the line: correction needs 10 rad/s, the box allows 0.1
    for fallback in ("nullspace", "stop"):
        layer = ro.SafetyLayer(m, DT, mode="qp", velocity_limit=0.1, qp_fallback=fallback, qp_gamma=10.0)
        layer.reset(start)
        u = layer.command([0.5], start)
        assert layer.diagnostics["qp_fallbacks"] == 1
        assert "infeasible" in layer.diagnostics["qp_status"]
        if fallback == "stop":
            np.testing.assert_array_equal(u, 0.0)
        else:
            assert np.all(np.abs(u) <= 0.1 + 1e-12)
    layer = ro.SafetyLayer(m, DT, mode="qp", velocity_limit=0.1, qp_fallback="raise")
    layer.reset(start)
    with pytest.raises(QPSolverError, match="infeasible"):
        layer.command([0.5], start)


@pytest.mark.parametrize("level", ["velocity", "acceleration"])
def test_qp_mode_runs_the_compiled_step_and_equals_the_interpreted_path(level, monkeypatch):
    """QP mode compiles no library of its own (the null-space step's, projected in Python), and from the
    same state it commands what the interpreted QP layer commands. At the acceleration level the QP's rows
    are the map's sampled bound, which its command meets wherever the box leaves room: an obstacle driven at
    the elbow faster than the box lets the arm give way makes it project."""
    from roscom_opt import codegen
    monkeypatch.setattr(codegen, "compile_functions", lambda *a, **k: pytest.fail("a second library"))
    m = arm_set().tighten(0.99, "cvar")
    kw = dict(level=level, mode="qp", velocity_limit=1.0, acceleration_limit=10.0, qp_gamma=0.5)
    compiled, interpreted = ro.SafetyLayer(m, DT, compiled=True, **kw), ro.SafetyLayer(m, DT, compiled=False, **kw)
    assert compiled.compiled and not interpreted.compiled
    q, dq = ARM_Q0.copy(), np.zeros(3)
    x, dx = ARM_X0.copy(), None
    if level == "acceleration":
        x, dx = conflict_obstacle(q), CONFLICT_DX
    for layer in (compiled, interpreted):
        layer.reset(q, dq, x, ARM_P0, dx)
    rng = np.random.default_rng(2)
    projected = resets = 0
    for _ in range(150):
        alpha = rng.uniform(-1, 1, 3)
        before = compiled.diagnostics["basis_resets"]
        u = compiled.command(alpha, q, dq, x, dx, ARM_P0)
        v = interpreted.command(alpha, q, dq, x, dx, ARM_P0)
        assert interpreted.diagnostics["basis_resets"] == compiled.diagnostics["basis_resets"]
        if compiled.diagnostics["basis_resets"] > before:
            # The basis was rebuilt: after lost rank the previous basis, projected, has lost rank too, and
            # its Procrustes rotation is not unique there, so the C step's Jacobi SVD and LAPACK's may pick
            # different ones (docs/architecture.md item 15). Both commands stay in the box.
            resets += 1
            limit = kw["acceleration_limit"] if level == "acceleration" else kw["velocity_limit"]
            assert max(np.abs(u).max(), np.abs(v).max()) <= limit + 1e-9
        else:
            np.testing.assert_allclose(u, v, rtol=1e-9, atol=1e-10)
        projected += compiled.diagnostics["qp_status"] != "reference feasible"
        interpreted.slack[:] = compiled.slack  # the same state next step (they part at thresholds otherwise)
        interpreted._N_prev[:] = compiled._N_prev
        interpreted._psi_prev[:] = compiled._psi_prev
        interpreted._predicted[:] = compiled._c_predicted
        interpreted._q_predicted[:] = compiled._c_q_predicted
        if level == "velocity":
            q = q + DT * u
        else:
            q, dq = q + DT * dq + 0.5 * DT ** 2 * u, dq + DT * u
            x = x + DT * dx
    assert projected > 5 and resets <= 10


def test_a_qp_failure_leaves_the_compiled_layer_as_it_was():
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_equality("line", q[0] - 1.0)
    layer = ro.SafetyLayer(cs.tighten(0.99, "none"), DT, mode="qp", velocity_limit=0.1, qp_fallback="raise",
                           compiled=True)
    start = np.array([0.0, 0.0])
    layer.reset(start)

    def state():
        """The workspace's carried part (options, diagnostics, carried state), the outputs, the Python-side view."""
        return (layer._c.memory[:layer._c._carried.size].copy(), *(v.copy() for v in layer.outputs.values()),
                layer.slack.copy(), layer._N_prev.copy(), layer.diagnostics["steps"])

    before = state()
    with pytest.raises(QPSolverError, match="infeasible"):
        layer.command([0.5], start)
    after = state()
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)


def test_a_carried_member_in_the_workspaces_scratch_is_refused(monkeypatch):
    """The checkpoint saves the workspace up to its scratch: a layout with carried state past that is an error."""
    from roscom_opt import controller
    m = circle_set().tighten(0.99, "cvar")
    options = ro.SafetyLayer(m, DT, compiled=True).step_options()
    step = controller.CompiledStep(m, "velocity", "discrete", options)
    assert 0 < step._carried.size < step.memory.size
    monkeypatch.setattr(controller, "_CARRIED_LAST", controller._CARRIED_LAST + ("J_z",))
    with pytest.raises(CodegenError, match="'J_z' lies in its scratch"):
        controller.CompiledStep(m, "velocity", "discrete", options)


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "interpreted"])
@pytest.mark.parametrize("level", ["velocity", "acceleration"])
def test_copies_of_a_layer_mid_episode_command_bit_identically(level, compiled):
    """pickle, cloudpickle and deepcopy of a layer (its manifold and constraint set with it): the copy rebinds
    its compiled step from the cache and carries the same slack, basis, cascade memory and tracking estimate."""
    import copy
    import pickle

    import cloudpickle

    m = arm_set().tighten(eta=0.99, risk="cvar")
    layer = ro.SafetyLayer(m, dt=0.01, level=level, velocity_limit=2.0, acceleration_limit=20.0, compiled=compiled)
    q, dq = ARM_Q0.copy(), np.zeros(3)
    layer.reset(q, dq, ARM_X0, ARM_P0)
    rng = np.random.default_rng(0)

    def step(alpha, q, dq, u):
        return (q + 0.01 * u, dq) if level == "velocity" else (q + 0.01 * dq + 0.5e-4 * u, dq + 0.01 * u)

    for _ in range(80):
        u = layer.command(rng.uniform(-1, 1, layer.action_dim), q + 1e-4 * rng.standard_normal(3), dq, ARM_X0, None,
                          ARM_P0)  # a plant that misses: the tracking estimate has something to carry
        q, dq = step(None, q, dq, u)
    copies = [pickle.loads(pickle.dumps(layer)), cloudpickle.loads(cloudpickle.dumps(layer)), copy.deepcopy(layer)]
    for c in copies:
        assert c.compiled == layer.compiled and c.manifold is not m
        assert c.manifold.constraint_set.names == m.constraint_set.names
        np.testing.assert_array_equal(c.tracking.margin, layer.tracking.margin)
    for _ in range(100):
        alpha = rng.uniform(-1, 1, layer.action_dim)
        u = layer.command(alpha, q, dq, ARM_X0, None, ARM_P0)
        for c in copies:
            np.testing.assert_array_equal(c.command(alpha, q, dq, ARM_X0, None, ARM_P0), u)
        q, dq = step(None, q, dq, u)
    assert copies[0].diagnostics["steps"] == layer.diagnostics["steps"]
