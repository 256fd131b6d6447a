"""The QP projection of a nominal command onto the linearised tightened set.

``min ||u - u_ref||^2  s.t.  A_eq u = b_eq,  A_in u <= b_in,  lo <= u <= hi``

Backends:

- ``"osqp"``: a persistent, warm-started OSQP problem whose structure is set up
  once; each step only updates numbers. OSQP's default tolerances (1e-3) move
  the answer by more than a typical safety margin, so they are tightened here
  and the polished solution is checked against its own residuals before it is
  trusted.
- ``"daqp"``: a persistent DAQP workspace (``daqp.Model``), called directly, not
  through qpsolvers: set up on the first solve, then each step updates the
  numbers in place and the dual active-set method starts from the previous
  step's active set (a warm start). Exact up to round-off at these sizes, and
  several times faster than OSQP at 1e-9 on the 7-joint arm's QPs
  (``benchmarks/qp_projection.py``, ``BENCHMARKS.md``).
- any other backend qpsolvers knows (``"quadprog"``, ``"proxqp"``, ...), through
  ``qpsolvers.solve_problem``, which builds a problem per call;
  ``"qpsolvers:NAME"`` forces that path for any backend (``"qpsolvers:daqp"``).

Every backend solves for the step from the reference, ``d = u - u_ref``:
``min ||d||^2`` with the rows as bounds on it, ``A (u - u_ref) <= c`` (``c = b - A u_ref``), in one
preallocated two-sided layout, box first: ``lower <= [I; A_eq; A_in] d <= upper``, which is DAQP's
own and, with the identity block, OSQP's; the residual check reads the same buffers. In that form
a feasible reference is one whose bounds hold ``d = 0``, a test without a product, and a caller
that has the rows' room ``c`` already (the layer: the map's prediction) passes it to
:meth:`ProjectionQP.solve_step`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import nnls

from .errors import InvalidParameterError, QPSolverError, shown

# DAQP's exit flags (https://darnstrom.github.io/daqp/parameters).
_DAQP_STATUS = {1: "solved", 2: "solved (soft constraints)", -1: "primal infeasible", -2: "cycling",
                -3: "unbounded", -4: "iteration limit", -5: "nonconvex", -6: "overdetermined initial active set"}
_QPSOLVERS_PREFIX = "qpsolvers:"
_max_reduce = np.maximum.reduce  # NaN-propagating, without ndarray.max's Python wrapper
_min_reduce = np.minimum.reduce


REFERENCE_FEASIBLE = "reference feasible"  # the status of a QP whose reference is its own solution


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
            raise InvalidParameterError(f"QP tolerance must be finite and > 0, got {shown(tolerance)}")
        self.n, self.n_eq, self.n_in = n, n_eq, n_in
        self.m = n_eq + n_in
        self.solver = solver
        self.tolerance = float(tolerance)
        self.max_iter = int(max_iter)
        self._q = np.zeros(n)  # the objective's linear term in d: none, so set up once and never updated
        # lower <= D d <= upper, D = [I; A_eq; A_in]: the box first, then the rows.
        self._D = np.zeros((n + self.m, n))
        self._D[:n] = np.eye(n)
        self._A = self._D[n:]  # the rows, a C-contiguous view
        self._lower = np.empty(n + self.m)
        self._upper = np.empty(n + self.m)
        self._lower[n + n_eq:] = -np.inf
        self._Dd = np.empty(n + self.m)
        self._gap = np.empty(2 * (n + self.m))  # [D d - upper; lower - D d]
        self._gap_hi, self._gap_lo = self._gap[:n + self.m], self._gap[n + self.m:]
        self._x = np.zeros(n)
        self._backend = solver
        if solver == "osqp":
            self._setup_osqp(max_iter)
        elif solver == "daqp" and self._daqp_model_available():
            self._daqp = None  # set up on the first solve, with real data
            self._daqp_sense = np.zeros(n + self.m, dtype=np.intc)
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
        # Constraint matrix [I; A], CSC: column j holds the 1 of its box row j, then the m dense entries.
        indices = np.concatenate([np.r_[j, n + np.arange(m)] for j in range(n)]).astype(np.int64)
        indptr = np.arange(0, (m + 1) * (n + 1), m + 1, dtype=np.int64)
        self._Ax = np.ones(n * (m + 1))
        self._Ax_dense = self._Ax.reshape(n, m + 1)[:, 1:]
        A = sp.csc_matrix((self._Ax.copy(), indices, indptr), shape=(n + m, n))
        self._osqp = osqp.OSQP()
        self._osqp.setup(sp.identity(n, format="csc"), self._q, A, -np.ones(m + n), np.ones(m + n),
                         verbose=False, eps_abs=self.tolerance, eps_rel=self.tolerance, polishing=True,
                         warm_starting=True, max_iter=max_iter, adaptive_rho=True)

    def solve(self, u_ref, A_eq, b_eq, A_in, b_in, lo, hi) -> QPResult:
        """The projection of ``u_ref`` onto ``A_eq u = b_eq``, ``A_in u <= b_in``, ``lo <= u <= hi``."""
        c_eq = b_eq - A_eq @ u_ref if self.n_eq else None
        return self.solve_step(u_ref, A_eq, c_eq, A_in, b_in - A_in @ u_ref, lo, hi)

    def solve_step(self, u_ref, A_eq, c_eq, A_in, c_in, lo, hi) -> QPResult:
        """The same projection with the rows given as room from the reference: ``A_eq (u - u_ref) = c_eq``,
        ``A_in (u - u_ref) <= c_in`` (``A_eq`` and ``c_eq`` unread without equality rows)."""
        if self.fill(u_ref, A_eq, c_eq, A_in, c_in, lo, hi):
            self._x[:] = u_ref
            return QPResult(self._x, True, REFERENCE_FEASIBLE, 0.0)
        return self.solve_filled(u_ref)

    def fill(self, u_ref, A_eq, c_eq, A_in, c_in, lo, hi) -> bool:
        """Write :meth:`solve_step`'s data into :attr:`buffers`; True where ``d = 0`` holds every bound, so that
        the reference is its own projection (exact, and no solver call)."""
        # Every numpy call costs about a microsecond at these sizes, so the hot path makes few.
        n, ne = self.n, self.n_eq
        A, lower, upper = self._A, self._lower, self._upper
        A[ne:] = A_in
        np.subtract(lo, u_ref, out=lower[:n])
        np.subtract(hi, u_ref, out=upper[:n])
        upper[n + ne:] = c_in
        if ne:
            A[:ne] = A_eq
            lower[n:n + ne] = c_eq
            upper[n:n + ne] = c_eq
        return max(float(_max_reduce(lower)), -float(_min_reduce(upper))) <= self.tolerance

    @property
    def buffers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, lower, upper)``: the rows (``n_eq + n_in`` x ``n``, C order, equalities first) and the bounds
        (box first) that :meth:`solve_filled` reads; a caller that computes them (the compiled step's
        ``NAME_projection_rows``) writes them in place."""
        return self._A, self._lower, self._upper

    def solve_filled(self, u_ref) -> QPResult:
        """The projection of ``u_ref`` from the data already in :attr:`buffers`, with a solver call."""
        if self._backend == "daqp":
            d, status = self._solve_daqp()
        elif self._backend == "osqp":
            d, status = self._solve_osqp()
        else:
            d, status = self._solve_qpsolvers()
        # d . d is inf or NaN exactly when some entry is (one cheap call, and no 0 * inf warning in D d).
        if d is None or not math.isfinite(np.dot(d, d)):
            return QPResult(self._x, False, status, np.inf)
        residual = self._residual(d)
        np.add(u_ref, d, out=self._x)
        ok = residual <= 1e3 * self.tolerance + 1e-12
        return QPResult(self._x, ok, status if ok else f"{status} (residual {residual:.2e})", residual)

    def _residual(self, d) -> float:
        """The largest constraint violation of a finite step ``d`` (0 when feasible)."""
        Dd = self._Dd
        np.dot(self._D, d, out=Dd)
        np.subtract(Dd, self._upper, out=self._gap_hi)
        np.subtract(self._lower, Dd, out=self._gap_lo)
        return max(float(_max_reduce(self._gap)), 0.0) if self._gap.size else 0.0

    def _solve_osqp(self):
        self._Ax_dense[...] = self._A.T
        self._osqp.update(l=self._lower, u=self._upper, Ax=self._Ax)
        res = self._osqp.solve(raise_error=False)
        status = res.info.status
        if res.info.status_val not in (1, 2):  # solved, solved inaccurate
            return None, status
        return res.x, status

    def _solve_daqp(self):
        """One warm-started solve of the persistent DAQP workspace.

        DAQP's layout is this class's: ``blower <= [d; A d] <= bupper`` (infinite
        bounds are its "no bound"), the equality rows flagged in ``sense``. A failed
        solve discards the workspace, so that the next one starts cold rather than
        from that state.
        """
        if self._daqp is None:
            import daqp
            model = daqp.Model()
            flag, _ = model.setup(np.eye(self.n), self._q, self._A, self._upper, self._lower, self._daqp_sense)
            if flag < 0:
                return None, f"daqp setup failed ({_DAQP_STATUS.get(flag, flag)})"
            model.settings = {"primal_tol": self.tolerance, "iter_limit": self.max_iter}
            self._daqp = model
        else:
            # An empty A cannot be updated (daqp indexes its first row); a box-only QP has none.
            flag = self._daqp.update(A=self._A if self.m else None, bupper=self._upper,
                                     blower=self._lower)
            if flag < 0:
                self._daqp = None
                return None, f"daqp update failed ({_DAQP_STATUS.get(flag, flag)})"
        x, _, flag, _ = self._daqp.solve()
        if flag <= 0:
            self._daqp = None
            return None, _DAQP_STATUS.get(flag, f"daqp exit flag {flag}")
        return x, _DAQP_STATUS.get(flag, "solved")

    def _solve_qpsolvers(self):
        import qpsolvers
        n, ne = self.n, self.n_eq
        A, lower, upper = self._A, self._lower, self._upper
        problem = qpsolvers.Problem(
            np.eye(n), self._q, A[ne:] if self.n_in else None, upper[n + ne:] if self.n_in else None,
            A[:ne] if ne else None, lower[n:n + ne] if ne else None, lower[:n], upper[:n])
        try:
            sol = qpsolvers.solve_problem(problem, solver=self._qpsolvers_name)
        except Exception as exc:  # backends raise their own types on bad problems
            raise QPSolverError(f"QP backend {self._qpsolvers_name!r} failed: {exc}") from exc
        return (sol.x if sol.found else None), ("solved" if sol.found else "not found")


def kkt_residual(x, u_ref, A_eq, b_eq, A_in, b_in, lo, hi, active_tol: float = 1e-7) -> float:
    """Optimality certificate of a projection: the smallest stationarity residual over valid multipliers.

    ``2 (x - u_ref) + A_eq^T l + A_act^T m + (bound multipliers) = 0`` with ``m >= 0`` on the rows
    active at ``x``, solved by NNLS; zero (to round-off) exactly when ``x`` is the projection. It is
    independent of any QP solver, so it can judge them all.
    """
    cols = [A_eq.T, -A_eq.T, A_in[np.abs(A_in @ x - b_in) < active_tol].T]
    eye = np.eye(x.size)
    cols += [eye[:, np.abs(x - hi) < active_tol], -eye[:, np.abs(x - lo) < active_tol]]
    M = np.hstack(cols)
    grad = 2 * (x - u_ref)
    if M.shape[1] == 0:
        return float(np.linalg.norm(grad))
    return float(nnls(M, -grad)[1])
