"""The loop-form linear algebra against the unrolled one it replaces: same rules, round-off apart."""
import casadi as ca
import numpy as np
import pytest

from roscom_opt import compact
from roscom_opt.tangent import DampedPseudoInverse, aligned_basis_sym, box_share_sym, null_space_svd


def _pair(m, n, k, rank_tol=1e-4):
    """The same outputs built unrolled (SX) and compact (MX)."""
    out = []
    for T, Pinv, basis, box in ((ca.SX, DampedPseudoInverse, aligned_basis_sym, box_share_sym),
                                (ca.MX, compact.CompactPseudoInverse, compact.aligned_basis, compact.box_share)):
        J, N_prev, b = T.sym("J", m, n), T.sym("N", n, k), T.sym("b", m)
        lo, hi = T.sym("lo", n), T.sym("hi", n)
        pinv = Pinv(J, rank_tol)
        N, defect = basis(pinv, N_prev)
        at = pinv.at(J + 0.01)
        correction = pinv.apply(b)
        out.append(ca.Function("f", [J, N_prev, b, lo, hi],
                               [N, defect, correction, pinv.smallest_pivot, pinv.damping, at.apply(b),
                                box(correction, (N @ ca.DM.ones(k))[:n] if k else T.zeros(n), lo, hi)]))
    return out


@pytest.mark.parametrize("m, n, k", [(1, 3, 2), (4, 7, 3), (15, 22, 7), (40, 47, 7)])
def test_forms_agree_at_full_rank(m, n, k):
    unrolled, loops = _pair(m, n, k)
    rng = np.random.default_rng(m)
    for _ in range(3):
        J = rng.normal(size=(m, n))
        args = [J, null_space_svd(J + 1e-2 * rng.normal(size=(m, n)), k), rng.normal(size=m),
                -rng.uniform(0.1, 1, n), rng.uniform(0.1, 1, n)]
        for a, b in zip(unrolled(*args), loops(*args)):
            np.testing.assert_allclose(np.array(b), np.array(a), rtol=1e-10, atol=1e-12)


def test_forms_agree_where_rank_is_lost():
    """Two equal rows: the undamped factor drops a column at the pivot floor and the damping switches on."""
    unrolled, loops = _pair(3, 6, 3)
    rng = np.random.default_rng(1)
    J = rng.normal(size=(3, 6))
    J[2] = J[1]
    args = [J, null_space_svd(J, 3), rng.normal(size=3), -np.ones(6), np.ones(6)]
    a, b = [np.array(v) for v in unrolled(*args)], [np.array(v) for v in loops(*args)]
    assert a[4].item() > 0  # damped
    for x, y in zip(a, b):
        np.testing.assert_allclose(y, x, rtol=1e-9, atol=1e-12)


def test_loop_form_steps_equal_unrolled_steps(monkeypatch):
    """Steps above STEP_UNROLLED_MAX are MX; the factor and the solves must not change with that."""
    rng = np.random.default_rng(2)
    A = rng.normal(size=(9, 9))
    A = A @ A.T + 9 * np.eye(9)
    B = rng.normal(size=(9, 4))
    results = []
    for limit in (10 ** 9, 0):
        monkeypatch.setattr(compact, "STEP_UNROLLED_MAX", limit)
        for fn in (compact._factor, compact._factor_step, compact._solve, compact._forward_step,
                   compact._backward_step):
            fn.cache_clear()
        L, pivot = compact._factor(9)(np.tril(A))
        results.append((np.array(L), float(pivot), np.array(compact._solve(9, 4)(L, B))))
    for fn in (compact._factor, compact._factor_step, compact._solve, compact._forward_step, compact._backward_step):
        fn.cache_clear()
    (L1, p1, X1), (L2, p2, X2) = results
    np.testing.assert_allclose(L2, L1, rtol=1e-13, atol=1e-14)
    assert p1 == pytest.approx(p2, rel=1e-13)
    np.testing.assert_allclose(X1, np.linalg.solve(A, B), rtol=1e-9)
    np.testing.assert_allclose(X2, X1, rtol=1e-12)
