"""Tangent-space pieces: null-space bases, the damped pseudo-inverse, smooth alignment, box scaling."""
import casadi as ca
import numpy as np
import pytest

from roscom_opt.tangent import (DampedPseudoInverse, aligned_basis_sym, box_share_sym, null_space_svd,
                                procrustes_align)


def _functions(m, n, k, rank_tol=1e-4):
    J = ca.SX.sym("J", m, n)
    N_prev = ca.SX.sym("N", n, k)
    b = ca.SX.sym("b", m)
    pinv = DampedPseudoInverse(J, rank_tol)
    N, defect = aligned_basis_sym(pinv, N_prev)
    return ca.Function("f", [J, N_prev, b], [N, defect, pinv.apply(b), pinv.smallest_pivot])


def test_aligned_basis_spans_null_space_and_is_the_procrustes_solution():
    rng = np.random.default_rng(0)
    m, n = 4, 7
    f = _functions(m, n, n - m)
    J = rng.normal(size=(m, n))
    N_prev = null_space_svd(J, n - m)
    J2 = J + 1e-2 * rng.normal(size=(m, n))
    N, defect, _, _ = (np.array(v) for v in f(J2, N_prev, np.zeros(m)))
    np.testing.assert_allclose(J2 @ N, 0.0, atol=1e-12)
    np.testing.assert_allclose(N.T @ N, np.eye(n - m), atol=1e-10)
    assert defect.item() < 1e-10
    np.testing.assert_allclose(N, procrustes_align(null_space_svd(J2, n - m), N_prev), atol=1e-9)
    # the aligned basis is closer to the previous one than a fresh SVD basis may be
    assert np.linalg.norm(N - N_prev) <= np.linalg.norm(null_space_svd(J2, n - m) - N_prev) + 1e-12


def test_large_jump_is_reported_by_the_defect():
    rng = np.random.default_rng(1)
    f = _functions(2, 3, 1)
    J = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    N_prev = np.array([[1.0], [0], [0]])  # orthogonal to the new null space (e_z): nothing to project
    _, defect, _, _ = (np.array(v) for v in f(J, N_prev, np.zeros(2)))
    assert defect.item() > 1e-3


def test_pseudo_inverse_exact_at_full_rank_and_finite_at_rank_loss():
    rng = np.random.default_rng(2)
    f = _functions(3, 5, 2)
    J = rng.normal(size=(3, 5))
    b = rng.normal(size=3)
    _, _, x, pivot = (np.array(v) for v in f(J, null_space_svd(J, 2), b))
    np.testing.assert_allclose(x.ravel(), np.linalg.pinv(J) @ b, atol=1e-10)
    assert pivot.item() > 1e-4
    J[2] = J[1]  # two identical rows: J J^T is singular
    _, _, x, pivot = (np.array(v) for v in f(J, null_space_svd(J, 2), b))
    assert np.all(np.isfinite(x)) and pivot.item() < 1e-4


def test_box_share_keeps_correction_and_the_box():
    c, t, lo, hi = (ca.SX.sym(n, 2) for n in "ctlh")
    f = ca.Function("f", [c, t, lo, hi], [box_share_sym(c, t, lo, hi)])
    assert float(f([0.5, 0], [1.0, 0], [-1, -1], [1, 1])) == pytest.approx(0.5)
    assert float(f([0.0, 0], [0.1, -0.1], [-1, -1], [1, 1])) == pytest.approx(1.0)
    assert float(f([0.0, -0.9], [0.0, -1.0], [-1, -1], [1, 1])) == pytest.approx(0.1)
    assert float(f([2.0, 0], [1.0, 0], [-1, -1], [1, 1])) == 0.0
