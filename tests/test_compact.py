"""The loop-form linear algebra against the unrolled one it replaces: same rules, round-off apart."""
import casadi as ca
import numpy as np
import pytest

from roscom_opt import compact
from roscom_opt.tangent import _PIVOT_FLOOR, DampedPseudoInverse, aligned_basis_sym, box_share_sym, null_space_svd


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


def _lowrank_pair(m, n, slack_rows, k, rank_tol=1e-4):
    """The pseudo-inverse of ``J = [U, E]`` (E: one slack entry on each listed row) unrolled and low-rank."""
    out = []
    for T, Pinv in ((ca.SX, DampedPseudoInverse), (ca.MX, lambda J, tol: compact.CompactPseudoInverse(J, tol, nq=n))):
        U, e = T.sym("U", m, n), T.sym("e", len(slack_rows))
        E = T(m, len(slack_rows))
        for j, row in enumerate(slack_rows):
            E[row, j] = e[j]
        J = ca.horzcat(U, E)
        nz = n + len(slack_rows)
        N_prev, b = T.sym("N", nz, k), T.sym("b", m)
        pinv = Pinv(J, rank_tol)
        at = pinv.at(J + ca.horzcat(0.01 * T.ones(m, n), T(m, len(slack_rows))))
        N, defect = (aligned_basis_sym if T is ca.SX else compact.aligned_basis)(pinv, N_prev)
        out.append(ca.Function("f", [U, e, N_prev, b],
                               [pinv.apply(b), pinv.smallest_pivot, pinv.damping, at.apply(b), N, defect]))
    return out


@pytest.mark.parametrize("m, n, zero", [(25, 3, 0), (25, 3, 1), (40, 7, 4)])
def test_lowrank_form_agrees_with_unrolled(m, n, zero):
    """``J J^T = U U^T + diag(e^2)`` factored row by row in ``m n^2``: the dense factor's pivots and solves.

    Two rows carry no slack (equality rows) and ``zero`` slacks are exactly zero (rows on their bound): at most
    ``n`` such rows, so ``J`` keeps its rank.
    """
    assert compact.lowrank(m, n)
    slack_rows = list(range(2, m))
    unrolled, lowrank = _lowrank_pair(m, n, slack_rows, n - 2)
    rng = np.random.default_rng(m + zero)
    for _ in range(3):
        U = rng.normal(size=(m, n))
        e = rng.uniform(0.2, 1.0, len(slack_rows))
        e[:zero] = 0.0
        J = np.hstack([U, np.zeros((m, len(slack_rows)))])
        J[slack_rows, n + np.arange(len(slack_rows))] = e
        args = [U, e, null_space_svd(J + 1e-3 * rng.normal(size=J.shape), J.shape[1] - m), rng.normal(size=m)]
        expected, got = [np.array(v) for v in unrolled(*args)], [np.array(v) for v in lowrank(*args)]
        for i, (a, b) in enumerate(zip(expected, got)):
            if i != 1:  # the smallest pivot is of the block-first order, below
                np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-10)
        d = np.zeros(m)
        d[slack_rows] = e ** 2
        assert got[1].item() == pytest.approx(_block_first_smallest_pivot(U, d), rel=1e-9)


def _block_first_smallest_pivot(U, d):
    """The low-rank factor's smallest pivot by its definition, from numpy's dense Cholesky: the block's rows
    (``d_j > BLOCK_THRESHOLD (1 + |u_j|^2)``) first, each counted at ``sqrt(d_j)``, then the held rows' pivots."""
    blocked = d > compact.BLOCK_THRESHOLD * (1.0 + np.sum(U * U, axis=1))
    order = np.r_[np.flatnonzero(blocked), np.flatnonzero(~blocked)]
    A = (U @ U.T + np.diag(d))[np.ix_(order, order)]
    pivots = np.diag(np.linalg.cholesky(A))[blocked.sum():]
    return min(np.sqrt(d[blocked]).min(initial=np.inf), pivots.min(initial=np.inf))


@pytest.mark.parametrize("project", [False, True])
def test_lowrank_kernel_definitions_as_chains_of_calls_equal_the_expressions(monkeypatch, project):
    """Above ``DEFINITION_UNROLLED_MAX`` a low-rank kernel's definition is a chain of MX calls of its row step: the
    same numbers as its SX expression, a column dropped at the pivot floor included."""
    m, n, k = 12, 3, 2
    built = {}
    for limit in (compact.DEFINITION_UNROLLED_MAX, 0):
        monkeypatch.setattr(compact, "DEFINITION_UNROLLED_MAX", limit)
        # Unwrapped: the cached kernels were built under the module's limit.
        built[limit] = (compact._lowrank_factor.__wrapped__(m, n), compact._lowrank_solve.__wrapped__(m, n, k, project))
    (factor, solve), (factor_chain, solve_chain) = built.values()
    assert factor.is_a("SXFunction") and solve.is_a("SXFunction")
    assert factor_chain.is_a("MXFunction") and solve_chain.is_a("MXFunction")
    rng = np.random.default_rng(3)
    UT = rng.normal(size=(n, m))
    d = rng.uniform(0.1, 1.0, m)
    UT[:, 5], d[5] = 0.0, 0.0  # a zero row, undamped: its pivot is at the floor
    F, smallest = factor(UT, d, 0.0)
    F_chain, smallest_chain = factor_chain(UT, d, 0.0)
    assert float(smallest) == np.sqrt(_PIVOT_FLOOR)
    np.testing.assert_allclose(np.array(F_chain), np.array(F), rtol=1e-14, atol=1e-15)
    assert float(smallest_chain) == float(smallest)
    rest = [rng.normal(size=(n, k)), rng.normal(size=(m, k))] if project else [rng.normal(size=(m, k))]
    for a, b in zip(solve(UT, F, *rest), solve_chain(UT, F, *rest)):
        np.testing.assert_allclose(np.array(b), np.array(a), rtol=1e-13, atol=1e-14)


def test_lowrank_form_agrees_where_rank_is_lost():
    """More rows on their bounds than joints: the factor drops columns at the floor and the damping switches on."""
    m, n = 20, 3
    slack_rows = list(range(m))
    unrolled, lowrank = _lowrank_pair(m, n, slack_rows, n)
    rng = np.random.default_rng(5)
    U = rng.normal(size=(m, n))
    e = rng.uniform(0.2, 1.0, m)
    e[:5] = 0.0  # five rows in three joints with no slack: J J^T loses rank
    J = np.hstack([U, np.diag(e)])
    args = [U, e, null_space_svd(J, n), rng.normal(size=m)]
    a, b = [np.array(v) for v in unrolled(*args)], [np.array(v) for v in lowrank(*args)]
    assert a[2].item() > 0 and b[2].item() > 0  # damped
    np.testing.assert_allclose(b[2], a[2], rtol=1e-12)  # the same damping: rank_tol^2 less a round-off pivot
    # The damped directions of J J^T have eigenvalues near rank_tol^2 = 1e-8: the two factorisations'
    # round-off, 1e-16 of J J^T there, comes out 1e8 larger in the solves.
    for x, y in zip(a, b):
        np.testing.assert_allclose(y, x, rtol=1e-5, atol=1e-7)
