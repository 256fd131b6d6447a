"""The QP projection of a nominal command onto the linearised tightened set.

``min ||u - u_ref||^2  s.t.  A_eq u = b_eq,  A_in u <= b_in,  lo <= u <= hi``

The default backend is a persistent, warm-started OSQP problem whose
structure is set up once; each step only updates numbers. OSQP's default
tolerances (1e-3) move the answer by more than a typical safety margin, so
they are tightened here and the polished solution is checked against its own
residuals before it is trusted. Any other backend qpsolvers knows (daqp,
quadprog, proxqp, ...) can be named instead.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .errors import InvalidParameterError, QPSolverError


@dataclass
class QPResult:
    u: np.ndarray
    success: bool
    status: str
    residual: float


class ProjectionQP:
    """A fixed-size projection QP; ``solve`` writes into a preallocated solution."""

    def __init__(self, n: int, n_eq: int, n_in: int, solver: str = "osqp", tolerance: float = 1e-9,
                 max_iter: int = 20000):
        if tolerance <= 0 or not np.isfinite(tolerance):
            raise InvalidParameterError(f"QP tolerance must be finite and > 0, got {tolerance!r}")
        self.n, self.n_eq, self.n_in = n, n_eq, n_in
        self.m = n_eq + n_in
        self.solver = solver
        self.tolerance = float(tolerance)
        self._q = np.empty(n)
        self._l = np.empty(self.m + n)
        self._u = np.empty(self.m + n)
        self._A = np.empty((self.m, n))
        self._x = np.zeros(n)
        if solver == "osqp":
            self._setup_osqp(max_iter)
        else:
            import qpsolvers
            if solver not in qpsolvers.available_solvers:
                raise InvalidParameterError(
                    f"QP solver {solver!r} is not installed; available: {qpsolvers.available_solvers}")

    def _setup_osqp(self, max_iter: int) -> None:
        import osqp
        n, m = self.n, self.m
        # Dense rows for the linearised constraints, then the identity for the box.
        # CSC data for column j: the m dense entries, then the 1 of the box row.
        indices = np.concatenate([np.r_[np.arange(m), m + j] for j in range(n)]).astype(np.int64)
        indptr = np.arange(0, (m + 1) * (n + 1), m + 1, dtype=np.int64)
        self._Ax = np.ones(n * (m + 1))
        self._Ax_dense = self._Ax.reshape(n, m + 1)[:, :m]
        A = sp.csc_matrix((self._Ax.copy(), indices, indptr), shape=(m + n, n))
        self._osqp = osqp.OSQP()
        self._osqp.setup(sp.identity(n, format="csc"), np.zeros(n), A, -np.ones(m + n), np.ones(m + n),
                         verbose=False, eps_abs=self.tolerance, eps_rel=self.tolerance, polishing=True,
                         warm_starting=True, max_iter=max_iter, adaptive_rho=True)

    def solve(self, u_ref, A_eq, b_eq, A_in, b_in, lo, hi) -> QPResult:
        n_eq = self.n_eq
        np.negative(u_ref, out=self._q)
        self._A[:n_eq] = A_eq
        self._A[n_eq:] = A_in
        self._l[:n_eq] = b_eq
        self._u[:n_eq] = b_eq
        self._l[n_eq:self.m] = -np.inf
        self._u[n_eq:self.m] = b_in
        self._l[self.m:] = lo
        self._u[self.m:] = hi
        if self._residual(u_ref) <= self.tolerance:
            # A feasible reference is its own projection: exact, and no solver call.
            self._x[:] = u_ref
            return QPResult(self._x, True, "reference feasible", 0.0)
        if self.solver == "osqp":
            x, status = self._solve_osqp()
        else:
            x, status = self._solve_qpsolvers()
        if x is None or not np.all(np.isfinite(x)):
            return QPResult(self._x, False, status, np.inf)
        residual = self._residual(x)
        self._x[:] = x
        ok = residual <= 1e3 * self.tolerance + 1e-12
        return QPResult(self._x, ok, status if ok else f"{status} (residual {residual:.2e})", residual)

    def _residual(self, x) -> float:
        Ax = self._A @ x
        eq = np.abs(Ax[:self.n_eq] - self._l[:self.n_eq])
        ineq = np.maximum(Ax[self.n_eq:] - self._u[self.n_eq:self.m], 0.0)
        box = np.maximum(np.maximum(self._l[self.m:] - x, x - self._u[self.m:]), 0.0)
        return float(max(eq.max(initial=0.0), ineq.max(initial=0.0), box.max(initial=0.0)))

    def _solve_osqp(self):
        self._Ax_dense[...] = self._A.T
        self._osqp.update(q=self._q, l=self._l, u=self._u, Ax=self._Ax)
        res = self._osqp.solve(raise_error=False)
        status = res.info.status
        if res.info.status_val not in (1, 2):  # solved, solved inaccurate
            return None, status
        return res.x, status

    def _solve_qpsolvers(self):
        import qpsolvers
        n_eq, m = self.n_eq, self.m
        problem = qpsolvers.Problem(
            np.eye(self.n), self._q, self._A[n_eq:] if self.n_in else None, self._u[n_eq:m] if self.n_in else None,
            self._A[:n_eq] if n_eq else None, self._l[:n_eq] if n_eq else None, self._l[m:], self._u[m:])
        try:
            sol = qpsolvers.solve_problem(problem, solver=self.solver)
        except Exception as exc:  # backends raise their own types on bad problems
            raise QPSolverError(f"QP backend {self.solver!r} failed: {exc}") from exc
        return (sol.x if sol.found else None), ("solved" if sol.found else "not found")
