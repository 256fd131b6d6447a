"""The QP projection of a nominal command onto the linearised tightened set.

``min ||u - u_ref||^2  s.t.  A_eq u = b_eq,  A_in u <= b_in,  lo <= u <= hi``

Backends:

- ``"osqp"``: a persistent, warm-started OSQP problem whose structure is set up
  once; each step only updates numbers. OSQP's default tolerances (1e-3) move
  the answer by more than a typical safety margin, so they are tightened here
  and the polished solution is checked against its own residuals before it is
  trusted.
- ``"daqp"``: a persistent DAQP workspace (``daqp.Model``), called directly, not
  through qpsolvers: set up once on the first solve, then each step updates the
  numbers in place and the dual active-set method starts from the previous
  step's active set (a warm start). Exact up to round-off at these sizes, and
  about ten times faster than OSQP at 1e-9 on the 7-joint arm
  (``benchmarks/qp_projection.py``, ``BENCHMARKS.md``).
- any other backend qpsolvers knows (``"quadprog"``, ``"proxqp"``, ...), through
  ``qpsolvers.solve_problem``, which builds a problem per call;
  ``"qpsolvers:NAME"`` forces that path for any backend (``"qpsolvers:daqp"``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .errors import InvalidParameterError, QPSolverError

# DAQP's exit flags (https://darnstrom.github.io/daqp/parameters).
_DAQP_STATUS = {1: "solved", 2: "solved (soft constraints)", -1: "primal infeasible", -2: "cycling",
                -3: "unbounded", -4: "iteration limit", -5: "nonconvex", -6: "overdetermined initial active set"}
_DAQP_INF = 1e30
_QPSOLVERS_PREFIX = "qpsolvers:"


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
        self.max_iter = int(max_iter)
        self._q = np.empty(n)
        self._l = np.empty(self.m + n)
        self._u = np.empty(self.m + n)
        self._A = np.empty((self.m, n))
        self._x = np.zeros(n)
        # Every constraint as one inequality block G x <= h (equalities twice, the box as +-I), so
        # that the residual is one product and one max: [A_eq; -A_eq; A_in; I; -I].
        ne, m = n_eq, self.m
        self._G = np.zeros((2 * ne + n_in + 2 * n, n))
        self._G[2 * ne + n_in:2 * ne + n_in + n] = np.eye(n)
        self._G[2 * ne + n_in + n:] = -np.eye(n)
        self._h = np.empty(self._G.shape[0])
        self._Gx = np.empty(self._G.shape[0])
        self._backend = solver
        if solver == "osqp":
            self._setup_osqp(max_iter)
        elif solver == "daqp" and self._daqp_model_available():
            self._daqp = None  # set up on the first solve, with real data
            self._daqp_bu = np.empty(n + m)
            self._daqp_bl = np.empty(n + m)
            self._daqp_sense = np.zeros(n + m, dtype=np.intc)
            self._daqp_sense[n:n + n_eq] = 5  # equality rows
        else:
            import qpsolvers
            self._backend = "qpsolvers"
            name = solver[len(_QPSOLVERS_PREFIX):] if solver.startswith(_QPSOLVERS_PREFIX) else solver
            if name not in qpsolvers.available_solvers:
                raise InvalidParameterError(
                    f"QP solver {solver!r} is not installed; available: {qpsolvers.available_solvers}")
            self._qpsolvers_name = name

    @staticmethod
    def _daqp_model_available() -> bool:
        try:
            import daqp
        except ImportError:
            return False
        return hasattr(daqp, "Model")  # the persistent workspace (daqp >= 0.7); older: via qpsolvers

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
        n_eq, m, n = self.n_eq, self.m, self.n
        np.negative(u_ref, out=self._q)
        self._A[:n_eq] = A_eq
        self._A[n_eq:] = A_in
        self._l[:n_eq] = b_eq
        self._u[:n_eq] = b_eq
        self._l[n_eq:m] = -np.inf
        self._u[n_eq:m] = b_in
        self._l[m:] = lo
        self._u[m:] = hi
        G, h, k = self._G, self._h, 2 * n_eq + self.n_in
        G[:n_eq] = A_eq
        np.negative(A_eq, out=G[n_eq:2 * n_eq])
        G[2 * n_eq:k] = A_in
        h[:n_eq] = b_eq
        np.negative(b_eq, out=h[n_eq:2 * n_eq])
        h[2 * n_eq:k] = b_in
        h[k:k + n] = hi
        np.negative(lo, out=h[k + n:])
        if self._residual(u_ref) <= self.tolerance:
            # A feasible reference is its own projection: exact, and no solver call.
            self._x[:] = u_ref
            return QPResult(self._x, True, "reference feasible", 0.0)
        if self._backend == "osqp":
            x, status = self._solve_osqp()
        elif self._backend == "daqp":
            x, status = self._solve_daqp()
        else:
            x, status = self._solve_qpsolvers()
        if x is None or not np.all(np.isfinite(x)):
            return QPResult(self._x, False, status, np.inf)
        residual = self._residual(x)
        self._x[:] = x
        ok = residual <= 1e3 * self.tolerance + 1e-12
        return QPResult(self._x, ok, status if ok else f"{status} (residual {residual:.2e})", residual)

    def _residual(self, x) -> float:
        """The largest constraint violation of ``x`` (0 when feasible): ``max(G x - h, 0)``."""
        Gx = self._Gx
        if Gx.size == 0:
            return 0.0
        np.dot(self._G, x, out=Gx)
        Gx -= self._h
        return max(float(Gx.max()), 0.0)

    def _solve_osqp(self):
        self._Ax_dense[...] = self._A.T
        self._osqp.update(q=self._q, l=self._l, u=self._u, Ax=self._Ax)
        res = self._osqp.solve(raise_error=False)
        status = res.info.status
        if res.info.status_val not in (1, 2):  # solved, solved inaccurate
            return None, status
        return res.x, status

    def _solve_daqp(self):
        """One warm-started solve of the persistent DAQP workspace.

        DAQP orders simple bounds first: ``blower <= [u; A u] <= bupper``, the
        equality rows flagged in ``sense``. A failed solve discards the
        workspace, so that the next one starts cold rather than from its state.
        """
        n, m = self.n, self.m
        bu, bl = self._daqp_bu, self._daqp_bl
        bu[:n] = self._u[m:]
        bl[:n] = self._l[m:]
        bu[n:] = self._u[:m]
        bl[n:] = self._l[:m]
        np.clip(bu, -_DAQP_INF, _DAQP_INF, out=bu)
        np.clip(bl, -_DAQP_INF, _DAQP_INF, out=bl)
        if self._daqp is None:
            import daqp
            model = daqp.Model()
            flag, _ = model.setup(np.eye(n), self._q, self._A, bu, bl, self._daqp_sense)
            if flag < 0:
                return None, f"daqp setup failed ({_DAQP_STATUS.get(flag, flag)})"
            model.settings = {"primal_tol": self.tolerance, "iter_limit": self.max_iter}
            self._daqp = model
        else:
            # An empty A cannot be updated (daqp indexes its first row); a box-only QP has none.
            flag = self._daqp.update(f=self._q, A=self._A if m else None, bupper=bu, blower=bl)
            if flag < 0:
                self._daqp = None
                return None, f"daqp update failed ({_DAQP_STATUS.get(flag, flag)})"
        x, _, flag, _ = self._daqp.solve()
        status = _DAQP_STATUS.get(flag, f"daqp exit flag {flag}")
        if flag <= 0:
            self._daqp = None
            return None, status
        return x, status

    def _solve_qpsolvers(self):
        import qpsolvers
        n_eq, m = self.n_eq, self.m
        problem = qpsolvers.Problem(
            np.eye(self.n), self._q, self._A[n_eq:] if self.n_in else None, self._u[n_eq:m] if self.n_in else None,
            self._A[:n_eq] if n_eq else None, self._l[:n_eq] if n_eq else None, self._l[m:], self._u[m:])
        try:
            sol = qpsolvers.solve_problem(problem, solver=self._qpsolvers_name)
        except Exception as exc:  # backends raise their own types on bad problems
            raise QPSolverError(f"QP backend {self._qpsolvers_name!r} failed: {exc}") from exc
        return (sol.x if sol.found else None), ("solved" if sol.found else "not found")
