"""The tangent space of a constraint manifold, in CasADi symbols and in numpy.

Symbolic pieces (``*_sym``) are traced once into the manifold's Functions and
so reach the generated C: a Cholesky-based damped pseudo-inverse, the smooth
tangent basis (the previous basis projected onto the new null space and
re-orthonormalised by a Newton-Schulz polar iteration, which is the orthogonal
Procrustes alignment without an SVD), and the scaling of an action into the
command box. Numeric pieces are for set-up and recovery, not for every step:
an SVD null space and an exact Procrustes alignment.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

# Pivots below this are treated as zero: their column is dropped, as in a
# semi-definite Cholesky, so that a singular J J^T stays finite (instead of
# growing into inf and NaN) and the adaptive damping below can see it.
_PIVOT_FLOOR = 1e-24
POLAR_ITERATIONS = 4


def cholesky_sym(A: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Lower Cholesky factor of a symmetric positive semi-definite ``A`` and its smallest pivot."""
    m = A.size1()
    L = ca.SX.zeros(m, m)
    for j in range(m):
        d = A[j, j] - ca.sumsqr(L[j, :j]) if j else A[j, j]
        kept = d > _PIVOT_FLOOR
        L[j, j] = ca.sqrt(ca.fmax(d, _PIVOT_FLOOR))
        for i in range(j + 1, m):
            off = A[i, j] - ca.dot(L[i, :j], L[j, :j]) if j else A[i, j]
            L[i, j] = ca.if_else(kept, off / L[j, j], 0.0)
    pivots = ca.diag(L)
    smallest = pivots[0]
    for i in range(1, m):
        smallest = ca.fmin(smallest, pivots[i])
    return L, smallest


def cholesky_solve_sym(L: ca.SX, B: ca.SX) -> ca.SX:
    """Solve ``L L^T X = B`` by forward and back substitution (B may have several columns)."""
    m = L.size1()
    Y = [None] * m
    for i in range(m):
        acc = B[i, :]
        for k in range(i):
            acc = acc - L[i, k] * Y[k]
        Y[i] = acc / L[i, i]
    X = [None] * m
    for i in reversed(range(m)):
        acc = Y[i]
        for k in range(i + 1, m):
            acc = acc - L[k, i] * X[k]
        X[i] = acc / L[i, i]
    return ca.vertcat(*X)


class DampedPseudoInverse:
    """``J^+ = J^T (J J^T + lambda^2 I)^{-1}`` with damping only where ``J`` loses rank.

    ``lambda^2 = max(0, rank_tol^2 - d_min^2)``, ``d_min`` the smallest Cholesky
    pivot of ``J J^T``: a full-rank ``J`` gets the exact pseudo-inverse, a
    rank-deficient one a finite, continuous substitute. ``smallest_pivot`` is
    reported so that the caller can say that rank was lost.
    """

    def __init__(self, J: ca.SX, rank_tol: float, damping: ca.SX | None = None):
        self.J = J
        JJt = J @ J.T
        if damping is None:
            _, self.smallest_pivot = cholesky_sym(JJt)
            damping = ca.fmax(0.0, rank_tol ** 2 - self.smallest_pivot ** 2)
        self.damping = damping
        self._L, _ = cholesky_sym(JJt + damping * ca.SX.eye(J.size1()))

    def at(self, J: ca.SX) -> "DampedPseudoInverse":
        """The same construction for a nearby ``J`` (a predicted state), reusing this damping: one Cholesky."""
        return DampedPseudoInverse(J, 0.0, self.damping)

    def refactored(self, J: ca.SX, rank_tol: float, changed: ca.SX) -> "DampedPseudoInverse":
        """The pseudo-inverse of ``J``, which equals this one's ``J`` wherever ``changed`` is false.

        Where ``changed`` is set, ``J`` gets its own factor and damping, as the constructor gives them;
        elsewhere it keeps this factor and damping. At full rank the two are the same numbers, so the
        switch moves nothing there; it lets the compact form (:class:`~roscom_opt.compact.CompactPseudoInverse`)
        skip the factorisation, which SX, evaluating both sides, cannot.
        """
        fresh = DampedPseudoInverse(J, rank_tol)
        fresh.damping = ca.if_else(changed, fresh.damping, self.damping)
        fresh._L = ca.if_else(changed, fresh._L, self._L)
        return fresh

    def apply(self, B: ca.SX) -> ca.SX:
        """``J^+ B``."""
        return self.J.T @ cholesky_solve_sym(self._L, B)


def aligned_basis_sym(pinv: DampedPseudoInverse, N_prev: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Tangent basis closest to ``N_prev``: project, then take the polar factor.

    With ``P`` the projector onto the null space of ``J``, the orthogonal
    Procrustes solution ``argmin ||N R - N_prev||`` over orthonormal bases of
    that null space is the polar factor of ``P N_prev``. Newton-Schulz
    converges quadratically when consecutive bases are close (the normal case
    between control steps); the returned defect ``max|N^T N - I|`` tells the
    caller when they were not, so that it can re-initialise from an SVD.
    """
    X = N_prev - pinv.apply(pinv.J @ N_prev)
    k = X.size2()
    eye = ca.SX.eye(k)
    for _ in range(POLAR_ITERATIONS):
        X = 1.5 * X - 0.5 * X @ (X.T @ X)
    gram = X.T @ X - eye
    defect = ca.mmax(ca.fabs(gram)) if k else ca.SX(0.0)
    return X, defect


def box_share_sym(correction: ca.SX, tangent: ca.SX, lo: ca.SX, hi: ca.SX) -> ca.SX:
    """The largest ``beta`` in [0, 1] with ``lo <= correction + beta * tangent <= hi``.

    Error correction keeps priority over exploration: the action is scaled
    down, not the correction.
    """
    beta = ca.SX(1.0)
    for i in range(correction.numel()):
        t = tangent[i]
        room = ca.if_else(t > 0, (hi[i] - correction[i]) / t,
                          ca.if_else(t < 0, (lo[i] - correction[i]) / t, ca.inf))
        beta = ca.fmin(beta, room)
    return ca.fmax(beta, 0.0)


def null_space_svd(J: np.ndarray, dim: int) -> np.ndarray:
    """The ``dim`` right-singular vectors of ``J`` with the smallest singular values.

    For a full-rank ``J`` with ``dim = n - rank`` they span its null space;
    for a rank-deficient one they are the directions ``J`` moves least.
    """
    _, _, Vt = np.linalg.svd(J, full_matrices=True)
    return Vt[Vt.shape[0] - dim:].T.copy()


def procrustes_align(N_new: np.ndarray, N_prev: np.ndarray | None) -> np.ndarray:
    """Rotate the columns of ``N_new`` (within their span) to be closest to ``N_prev``."""
    if N_prev is None or N_prev.shape != N_new.shape or N_new.shape[1] == 0:
        return N_new
    U, _, Vt = np.linalg.svd(N_new.T @ N_prev)
    return N_new @ (U @ Vt)
