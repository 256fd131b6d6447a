"""The tightened manifold: rows, margins, and exact Jacobians checked against finite differences."""
import numpy as np
import pytest

import roscom_opt as ro
from conftest import ARM_P0, ARM_Q0, ARM_X0, arm_set, circle_set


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
