"""The tightened manifold: rows, margins, and exact Jacobians checked against finite differences."""
import shutil

import casadi as ca
import numpy as np
import pytest

import roscom_opt as ro
from conftest import ARM_P0, ARM_Q0, ARM_X0, arm_set, circle_set

needs_cc = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")


def _fd(fun, z, h=1e-6):
    """Central finite differences of a vector function."""
    f0 = np.atleast_1d(fun(z))
    J = np.zeros((f0.size, z.size))
    for j in range(z.size):
        e = np.zeros_like(z)
        e[j] = h
        J[:, j] = (np.atleast_1d(fun(z + e)) - np.atleast_1d(fun(z - e))) / (2 * h)
    return J


@pytest.mark.parametrize("slack", ["square", "exp"])
def test_jacobians_match_finite_differences(slack):
    m = arm_set().tighten(0.99, "cvar", slack=slack)
    rng = np.random.default_rng(3)
    c_fn, J_fn = m.functions["manifold_constraint"], m.functions["manifold_jacobian"]
    for _ in range(10):
        q = ARM_Q0 + rng.normal(0, 0.3, 3)
        s = rng.normal(0, 0.5 if slack == "square" else 0.1, m.n_slack)
        x = ARM_X0 + rng.normal(0, 0.1, 2)
        J_z, J_x = (np.array(v) for v in J_fn(q, s, x, ARM_P0, m.offsets))
        z = np.r_[q, s]
        fd_z = _fd(lambda z: np.array(c_fn(z[:3], z[3:], x, ARM_P0, m.offsets)).ravel(), z)
        fd_x = _fd(lambda xx: np.array(c_fn(q, s, xx, ARM_P0, m.offsets)).ravel(), x)
        np.testing.assert_allclose(J_z, fd_z, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(J_x, fd_x, rtol=1e-6, atol=1e-7)


def test_the_acceleration_drift_is_psis_rate_along_the_velocity():
    """The drift, forward over forward mode on the rows, is the rate of the viability rows psi along
    (dq, dx) with the velocity held: central finite differences of ``viability_rows``."""
    m = arm_set().tighten(0.99, "cvar")
    _, user, _ = m._build_rows()
    rng = np.random.default_rng(4)
    for _ in range(10):
        q, x = ARM_Q0 + rng.normal(0, 0.3, 3), ARM_X0 + rng.normal(0, 0.1, 2)
        dq, dx, s = rng.normal(0, 1.0, 3), rng.normal(0, 0.5, 2), rng.normal(0, 0.5, m.n_slack)
        drift = np.array(user.drift(q, s, x, ARM_P0, m.offsets, dq, dx, 10.0)).ravel()

        def psi(t):
            return np.array(m.functions["viability_rows"](q + t * dq, x + t * dx, ARM_P0, m.offsets, dq, dx,
                                                          10.0)).ravel()

        np.testing.assert_allclose(drift, _fd(lambda t: psi(t[0]), np.zeros(1))[:, 0], rtol=1e-6, atol=1e-6)


def test_rows_and_dimensions():
    m = arm_set().tighten(0.99, "var")
    assert m.row_labels() == ["tip_height:upper", "tip_height:lower", "wall", "obstacle", "joint0"]
    assert (m.nq, m.n_slack, m.n_equality, m.tangent_dim) == (3, 5, 0, 3)
    m = circle_set().tighten(0.99, "var")
    assert (m.n_rows, m.n_slack, m.tangent_dim) == (2, 1, 1)


def test_offsets_are_the_bounds():
    m = circle_set(std=0.05, mean=0.01).tighten(0.99, "var")
    # pure equality keeps the mean surface f = -mu; the inequality row is g - b
    assert m.offsets[0] == pytest.approx(-0.01)
    assert m.offsets[1] == pytest.approx(-0.01 - 0.05 * 2.326348, abs=1e-6)
    lo, hi = m.bounds["circle"]
    assert (lo, hi) == pytest.approx((-0.01 - 0.05 * 2.575829, -0.01 + 0.05 * 2.575829), abs=1e-6)


def test_atacom_ignores_noise():
    m = circle_set().tighten(0.99, "none")
    np.testing.assert_array_equal(m.offsets, [0.0, 0.0])


def test_new_noise_changes_numbers_not_graphs():
    m = circle_set().tighten(0.99, "cvar")
    fns = m.functions
    c_before = np.array(fns["manifold_constraint"]([0, -0.5], [0.0], [], [], m.offsets)).ravel()
    m.set_noise("floor", ro.Gaussian(0.0, 0.1))
    assert m.functions is fns
    c_after = np.array(fns["manifold_constraint"]([0, -0.5], [0.0], [], [], m.offsets)).ravel()
    assert c_after[1] - c_before[1] == pytest.approx(0.05 * 2.665214, abs=1e-6)


def test_slack_puts_state_on_manifold():
    m = arm_set().tighten(0.99, "cvar")
    s = m.slack_for(ARM_Q0, ARM_X0, ARM_P0)
    c = np.array(m.functions["manifold_constraint"](ARM_Q0, s, ARM_X0, ARM_P0, m.offsets)).ravel()
    np.testing.assert_allclose(c, 0.0, atol=1e-12)


def test_map_form_is_checked():
    with pytest.raises(ro.errors.InvalidParameterError, match="map_form"):
        ro.ConstraintManifold(circle_set(), map_form="loops")
    with pytest.raises(ro.errors.InvalidParameterError, match="map_form"):
        circle_set().tighten(0.99, map_form="loops")
    assert circle_set().tighten(0.99, map_form="compact").resolved_map_form == "compact"


def _states(m, q0, x0, p0, rng, n=4):
    """States near a feasible pose, on the manifold, with the basis of the previous step (as a layer has them)."""
    J_fn = m.functions["manifold_jacobian"]
    for _ in range(n):
        q = q0 + rng.normal(0, 0.05, m.nq)
        x = x0 + rng.normal(0, 0.02, m.nx)
        s = m.slack_for(q, x, p0) + rng.normal(0, 1e-3, m.n_slack)
        J = np.array(J_fn(q + rng.normal(0, 1e-3, m.nq), s, x, p0, m.offsets)[0])
        yield {"q": q, "s": s, "x": x, "p": p0, "r": m.offsets, "dq": rng.normal(0, 0.3, m.nq),
               "dx": rng.normal(0, 0.1, m.nx), "N_prev": ro.tangent.null_space_svd(J, m.tangent_dim),
               "alpha": rng.uniform(-1, 1, m.tangent_dim), "K_c": 10.0, "K_v": 20.0,
               "v_max": np.full(m.nq, 2.0), "v_lo": np.full(m.nq, -2.0), "v_hi": np.full(m.nq, 2.0), "a_max": np.full(m.nq, 20.0), "dt": 0.01,
               "predicted_prev": rng.normal(0, 1e-3, m.n_rows), "psi_prev": rng.normal(0, 1e-3, m.n_rows),
               "q_predicted_prev": q + rng.normal(0, 1e-3, m.nq)}


MAPS = ("velocity_map", "discrete_velocity_map", "acceleration_map", "discrete_acceleration_map",
        "discrete_acceleration_start")


def many_rows_set():
    """The 3-link arm with joint limits and tip bounds besides: 15 rows on 3 joints, so the compact form
    factors ``J J^T`` in its low-rank form (``compact.lowrank``), with equality-band, x and p rows among them."""
    cs = arm_set()
    q = cs.q
    angles = ca.cumsum(q)
    tip = ca.vertcat(ca.sum1(0.5 * ca.cos(angles)), ca.sum1(0.5 * ca.sin(angles)))
    for i in range(3):
        cs.add_inequality(f"upper{i}", q[i] - 2.5 - 0.1 * i)
        cs.add_inequality(f"lower{i}", -q[i] - 2.5)
    for axis in range(2):
        cs.add_inequality(f"tip_high{axis}", tip[axis] - 1.4, noise=ro.Gaussian(0.0, 0.01))
        cs.add_inequality(f"tip_low{axis}", -tip[axis] - 1.4)
    return cs


def _systems():
    from conftest import seven_joint_arm
    arm7, q7 = seven_joint_arm()
    return {"arm3": (arm_set(), ARM_Q0, ARM_X0, ARM_P0), "arm7": (arm7.constraint_set, q7, np.zeros(0), np.zeros(1)),
            "many3": (many_rows_set(), ARM_Q0, ARM_X0, ARM_P0)}


@pytest.mark.parametrize("system", ["arm3", "arm7", "many3"])
@pytest.mark.parametrize("slack", ["square", "exp"])
def test_compact_form_equals_unrolled_form(system, slack):
    """Same names, inputs and outputs, and the same numbers to round-off: both levels, both discretisations."""
    cs, q0, x0, p0 = _systems()[system]
    forms = {f: ro.ConstraintManifold(cs, 0.99, "cvar", slack=slack, map_form=f) for f in ("unrolled", "compact")}
    unrolled, compact = forms["unrolled"].functions, forms["compact"].functions
    assert list(unrolled) == list(compact)
    for name in unrolled:
        a, b = unrolled[name], compact[name]
        assert (a.name_in(), a.name_out()) == (b.name_in(), b.name_out()), name
        assert [a.size_in(i) for i in range(a.n_in())] == [b.size_in(i) for i in range(b.n_in())], name
        assert [a.size_out(i) for i in range(a.n_out())] == [b.size_out(i) for i in range(b.n_out())], name
    # The low-rank factor eliminates the rows with room first (compact._lowrank_factor), so its smallest pivot is
    # that order's (test_compact.py checks it against numpy): a held row's pivot then has more rows eliminated
    # before it, so it is never above the dense factor's smallest unless both are above the block's floor.
    pivot_order_differs = forms["compact"].n_rows > 3 * forms["compact"].nq
    assert pivot_order_differs == (system == "many3")
    rng = np.random.default_rng(7)
    for state in _states(forms["unrolled"], q0, x0, p0, rng):
        for name in MAPS + ("manifold_jacobian", "constraint_rows", "viability_rows", "manifold_constraint"):
            a, b = unrolled[name], compact[name]
            got_a, got_b = a.call({k: state[k] for k in a.name_in()}), b.call({k: state[k] for k in b.name_in()})
            for out in a.name_out():
                if out == "smallest_pivot" and pivot_order_differs:
                    floor = np.sqrt(ro.compact.BLOCK_THRESHOLD)
                    assert float(got_b[out]) <= float(got_a[out]) * (1 + 1e-12) or float(got_b[out]) >= floor
                    continue
                np.testing.assert_allclose(np.array(got_b[out]), np.array(got_a[out]), rtol=1e-10, atol=1e-10,
                                           err_msg=f"{name}:{out}")


def test_auto_form_is_unrolled_for_small_systems_and_compact_for_large():
    from _common import chain_manifold
    assert circle_set().tighten().resolved_map_form == "unrolled"
    assert arm_set().tighten().resolved_map_form == "unrolled"
    big, _ = chain_manifold(7, 40)
    assert big.resolved_map_form == "compact"
    assert ro.ConstraintManifold(big.constraint_set, map_form="unrolled").resolved_map_form == "unrolled"


@needs_cc
@pytest.mark.parametrize("system", ["arm3", "many3"])
def test_compact_form_compiled_equals_interpreted(system, tmp_path, monkeypatch):
    """The generated C, the hand-written kernels (roscom_opt/kernels.py) in it, against the interpreted Functions.

    ``many3`` runs the low-rank factor and solves in C, and (with the polar kernel's limit at 0) the polar kernel.
    """
    from roscom_opt import codegen, compact
    if system == "many3":
        monkeypatch.setattr(compact, "POLAR_UNROLLED_MAX", 0)
        compact._polar.cache_clear()
    cs, q0, x0, p0 = _systems()[system]
    m = ro.ConstraintManifold(cs, 0.99, "cvar", map_form="compact")
    compiled = codegen.compile_functions(m.functions, directory=tmp_path)
    compact._polar.cache_clear()
    source = (tmp_path / "roscom_manifold.c").read_text()
    assert ("rk_lowrank_factor" in source and "rk_polar" in source) == (system == "many3")
    rng = np.random.default_rng(3)
    for state in _states(m, q0, x0, p0, rng, n=3):
        for name in MAPS:
            fn = m.functions[name]
            args = {k: state[k] for k in fn.name_in()}
            expected, got = fn.call(args), compiled[name].call(args)
            for out in fn.name_out():
                np.testing.assert_allclose(np.array(got[out]), np.array(expected[out]), rtol=1e-12, atol=1e-12,
                                           err_msg=f"{name}:{out}")


@pytest.mark.parametrize("system", ["arm3", "arm7"])  # fewer rows than variables (reverse sweeps), more (forward)
def test_swept_jacobians_equal_the_symbolic_ones(system, monkeypatch):
    """A large Jacobian is derived in a loop of AD passes in the compact form; the numbers must not change."""
    from roscom_opt import manifold
    monkeypatch.setattr(manifold, "JACOBIAN_UNROLLED_MAX", 0)
    cs, q0, x0, p0 = _systems()[system]
    unrolled = ro.ConstraintManifold(cs, map_form="unrolled").functions
    swept = ro.ConstraintManifold(cs, map_form="compact").functions
    rng = np.random.default_rng(11)
    for state in _states(ro.ConstraintManifold(cs), q0, x0, p0, rng, n=3):
        for name in ("manifold_jacobian", "discrete_velocity_map", "acceleration_map"):
            a, b = unrolled[name], swept[name]
            got_a, got_b = a.call({k: state[k] for k in a.name_in()}), b.call({k: state[k] for k in b.name_in()})
            for out in a.name_out():
                np.testing.assert_allclose(np.array(got_b[out]), np.array(got_a[out]), rtol=1e-10, atol=1e-10,
                                           err_msg=f"{name}:{out}")


def test_a_manifold_copies_with_its_functions_and_noise():
    import copy
    import pickle

    m = arm_set().tighten(eta=0.99, risk="cvar")
    m.functions
    for twin in (pickle.loads(pickle.dumps(m)), copy.deepcopy(m)):
        np.testing.assert_array_equal(twin.offsets, m.offsets)
        assert twin.bounds == m.bounds and twin.row_labels() == m.row_labels()
        rows = twin.functions["constraint_rows"](ARM_Q0, ARM_X0, ARM_P0, twin.offsets)
        np.testing.assert_array_equal(np.asarray(rows), np.asarray(m.functions["constraint_rows"](
            ARM_Q0, ARM_X0, ARM_P0, m.offsets)))
        twin.set_noise("wall", ro.Gaussian(0.0, 0.05))  # a copy re-tightens apart from the original
        wall = m.row_labels().index("wall")
        assert twin.offsets[wall] != m.offsets[wall]


# ----- the per-process cache of built maps -----------------------------------------------------------

def _floor_set(height=0.5, tolerance=0.0, order=("circle", "floor"), ny=0, np_=0):
    """The circle system, with a knob for each thing the maps are built from."""
    import casadi as ca
    q = ca.SX.sym("q", 2)
    x, p = ca.SX.sym("x", ny), ca.SX.sym("p", np_)
    cs = ro.ConstraintSet(q, x=x if ny else None, p=p if np_ else None)
    rows = {"circle": lambda: cs.add_equality("circle", ca.sqrt(ca.sumsqr(q)) - 1.0, noise=ro.Gaussian(0, 0.05),
                                              tolerance=tolerance),
            "floor": lambda: cs.add_inequality("floor", -q[1] - height + (ca.sum1(x) + ca.sum1(p) if ny or np_ else 0),
                                               noise=ro.Gaussian(0, 0.05))}
    for name in order:
        rows[name]()
    return cs


def _map_values(m, q):
    """The velocity map's command and rows at ``q``, as numbers."""
    s = m.slack_for(q, np.zeros(m.nx), np.zeros(m.np))
    fn = m.functions["velocity_map"]
    out = fn(q=q, s=s, x=np.zeros(m.nx), p=np.zeros(m.np), r=m.offsets, dx=np.zeros(m.nx),
             N_prev=np.eye(m.nz, m.tangent_dim), alpha=np.full(m.tangent_dim, 0.3), K_c=10.0, v_max=np.full(m.nq, 2.0))
    return np.r_[np.array(out["u"]).ravel(), np.array(out["c"]).ravel()]


def test_a_second_manifold_of_the_same_system_shares_the_built_maps():
    first = _floor_set().tighten(0.99, "cvar")
    second = _floor_set().tighten(0.9, "var")  # new symbols, new eta and risk: numbers only
    assert first.build_key() == second.build_key()
    assert first.functions["velocity_map"] is second.functions["velocity_map"]
    assert first.functions is not second.functions  # each manifold has its own dict
    key = first.build_key()
    first.set_noise("floor", ro.Gaussian(0.0, 0.2))  # re-tightened: numbers only, the same key
    assert first.build_key() == key


@pytest.mark.parametrize("change", [
    dict(cset=dict(height=0.4)),                        # a constant inside an expression
    dict(cset=dict(tolerance=0.2)),                     # an equality band: two slack rows, not one row
    dict(cset=dict(order=("floor", "circle"))),         # the rows' order
    dict(cset=dict(ny=1)),                              # an x variable
    dict(cset=dict(np_=1)),                             # a parameter
    dict(manifold=dict(slack="exp")),
    dict(manifold=dict(slack_beta=5.0, slack="exp")),
    dict(manifold=dict(rank_tol=1e-3)),
    dict(manifold=dict(map_form="compact")),
])
def test_a_different_system_never_gets_anothers_maps(change):
    options = change.get("manifold", {})
    base = ro.ConstraintManifold(_floor_set(), 0.99, "cvar", **({"slack": "exp"} if "slack_beta" in options else {}))
    other = ro.ConstraintManifold(_floor_set(**change.get("cset", {})), 0.99, "cvar", **options)
    fresh = ro.ConstraintManifold(_floor_set(**change.get("cset", {})), 0.99, "cvar", **options)
    assert base.functions["velocity_map"] is not other.functions["velocity_map"]
    assert base.build_key() != other.build_key()
    # What the cache hands out computes what a fresh build computes.
    fresh._functions = fresh._build()
    q = np.array([0.6, 0.8])
    np.testing.assert_array_equal(_map_values(other, q), _map_values(fresh, q))
    if "cset" in change and "height" in change["cset"]:
        assert not np.allclose(_map_values(base, q), _map_values(other, q))


@pytest.mark.parametrize("limit", ["STEP_UNROLLED_MAX", "KERNEL_UNROLLED_MAX", "POLAR_UNROLLED_MAX",
                                   "LOWRANK_ROWS_PER_JOINT"])
def test_the_compact_forms_size_limits_are_keyed(limit, monkeypatch):
    """A limit that picks the compact form's code changes the Functions, so it must change the key."""
    from roscom_opt import compact
    m = _floor_set().tighten(0.99, "cvar", map_form="compact")
    key = m.build_key()
    monkeypatch.setattr(compact, limit, getattr(compact, limit) + 1)
    assert m.build_key() != key


def test_the_landing_threshold_is_keyed(monkeypatch):
    from roscom_opt import manifold
    m = _floor_set().tighten(0.99, "cvar")
    key = m.build_key()
    monkeypatch.setattr(manifold, "LANDED", 2 * manifold.LANDED)
    assert m.build_key() != key


def test_an_attribute_the_key_does_not_know_is_refused():
    m = _floor_set().tighten(0.99, "cvar")
    m.kernel_options = {"threads": 2}  # a new build input must be keyed, not ignored
    with pytest.raises(TypeError, match="kernel_options"):
        m.build_key()


# ----- the Functions built on first use -----------------------------------------------------------

_MAPS = {"velocity": "discrete_velocity_map", "acceleration": "discrete_acceleration_map"}


def _values(fn, m, q):
    """``fn``'s outputs at ``q`` (its slack, a unit basis, modest gains and limits), as numbers."""
    named = {"q": q, "s": m.slack_for(q), "r": m.offsets, "N_prev": np.eye(m.nz, m.tangent_dim), "K_c": 10.0,
             "K_v": 20.0, "dt": 0.01, "alpha": np.full(m.tangent_dim, 0.3), "dq": np.full(m.nq, 0.1),
             "v_max": np.full(m.nq, 2.0), "v_lo": np.full(m.nq, -2.0), "v_hi": np.full(m.nq, 2.0),
             "a_max": np.full(m.nq, 10.0), "predicted_prev": m.offsets, "q_predicted_prev": q}
    out = fn(**{name: named.get(name, np.zeros(fn.nnz_in(name))) for name in fn.name_in()})
    return {name: np.array(value) for name, value in out.items()}


@pytest.mark.parametrize("level, other", [("velocity", "acceleration"), ("acceleration", "velocity")])
def test_a_layer_builds_its_own_levels_map_only_and_the_other_on_first_use(level, other, monkeypatch):
    from collections import OrderedDict

    from roscom_opt import manifold
    monkeypatch.setattr(manifold, "_built_maps", OrderedDict())  # this test's builds start here
    m = _floor_set().tighten(0.99, "cvar")
    ro.SafetyLayer(m, 0.01, level=level)
    assert m.functions.built_groups == {"rows", _MAPS[level]}
    assert len(list(m.functions)) == len(manifold.FUNCTION_NAMES)  # listing the names builds nothing
    assert m.functions.built_groups == {"rows", _MAPS[level]}
    later = m.functions[_MAPS[other]]
    assert m.functions.built_groups == {"rows", _MAPS[level], _MAPS[other]}
    # A second manifold of the same system shares the group built later; it computes what a fresh build does.
    twin = _floor_set().tighten(0.9, "var")
    assert twin.functions[_MAPS[other]] is later
    fresh = _floor_set().tighten(0.99, "cvar")
    fresh._functions = fresh._build()
    q = np.array([0.6, 0.8])
    expected = _values(fresh.functions[_MAPS[other]], fresh, q)
    for name, value in _values(later, m, q).items():
        np.testing.assert_array_equal(value, expected[name], err_msg=name)
    assert fresh.functions.built_groups == {"rows", _MAPS[other]}
    with pytest.raises(KeyError, match="no manifold Function named 'velocity'"):
        m.functions["velocity"]
