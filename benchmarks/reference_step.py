"""A reference-style ATACOM step: numpy and scipy, recomputed from scratch every step.

This is the per-step numeric work written the way the ATACOM reference code
(PuzeLiu/rl_on_manifold: ``atacom/atacom.py``, ``atacom/utils/null_space_coordinate.py``)
does it, as the baseline that ``layer_latency.py`` times the layer against:

- ``c`` and its Jacobians come from Python calls of functions (here the manifold's own
  CasADi Functions, called through ``Function.__call__`` as a user of that style would);
- the pseudo-inverse and the null space come from one ``scipy.linalg.svd`` per step;
- the tangent basis is the reduced row-echelon form of the null space (columns as vectors,
  pivot tolerance 0.05, as the reference calls it), so it is unique for a given null space
  and needs no alignment with the previous step;
- the command is ``-J^+ (K_c c + J_x dx) + beta N alpha`` (velocity level) or
  ``-J^+ (K_v psi + d psi/dt|_{ddq=0}) + beta N alpha`` (acceleration level), with the same box
  scaling ``beta`` as the layer, so that the two compute the same command up to the basis.

Written from the reference's description, not copied from it. Nothing here is used by the
library: it exists to be measured.
"""
from __future__ import annotations

import casadi as ca
import numpy as np
from scipy import linalg


def pinv_and_null(J: np.ndarray, rcond: float | None = None):
    """Moore-Penrose pseudo-inverse and an orthonormal null-space basis from one full SVD."""
    U, sv, Vt = linalg.svd(J, full_matrices=True, check_finite=False)
    if rcond is None:
        rcond = np.finfo(float).eps * max(J.shape)
    rank = int(np.sum(sv > rcond * (sv.max() if sv.size else 0.0)))
    pinv = (Vt[:rank].T / sv[:rank]) @ U[:, :rank].T
    return pinv, Vt[rank:].T


def rref_columns(N: np.ndarray, tol: float = 0.05) -> np.ndarray:
    """Reduced row-echelon form of the basis ``N`` taken column-wise (Gauss-Jordan, partial pivoting)."""
    V = N.T.copy()
    rows, cols = V.shape
    i = j = 0
    while i < rows and j < cols:
        k = i + int(np.argmax(np.abs(V[i:, j])))
        if abs(V[k, j]) <= tol:
            V[i:, j] = 0.0
            j += 1
            continue
        if k != i:
            V[[i, k], j:] = V[[k, i], j:]
        pivot_row = V[i, j:] / V[i, j]
        V[:, j:] -= np.outer(V[:, j], pivot_row)
        V[i, j:] = pivot_row
        i += 1
        j += 1
    return V.T


def box_share(correction: np.ndarray, tangent: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Largest ``beta`` in [0, 1] with ``lo <= correction + beta * tangent <= hi`` (as the layer)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(tangent > 0, (hi - correction) / tangent,
                        np.where(tangent < 0, (lo - correction) / tangent, np.inf))
    return float(max(min(1.0, room.min(initial=np.inf)), 0.0))


class ReferenceStep:
    """The ATACOM step of :class:`roscom_opt.SafetyLayer`, recomputed every call in numpy/scipy.

    It keeps its own slack (integrated as the layer does), takes the same inputs as
    ``SafetyLayer.command`` and returns the joint command. ``last`` holds the pieces of the
    last step (``J_pinv``, ``N`` (orthonormal, from the SVD), ``basis`` (RREF), ``correction``,
    ``tangent``) so that a check can compare them with the layer's.
    """

    def __init__(self, manifold, dt: float, level: str = "velocity", K_c: float = 10.0, K_v: float = 20.0,
                 velocity_limit=np.inf, acceleration_limit=np.inf, action_scale: float = 1.0):
        m = manifold
        self.m, self.dt, self.level = m, float(dt), level
        self.nq, self.k = m.nq, m.tangent_dim
        self.K_c, self.K_v = float(K_c), float(K_v)
        self.v_max = np.broadcast_to(np.asarray(velocity_limit, float), (m.nq,)).copy()
        self.a_max = np.broadcast_to(np.asarray(acceleration_limit, float), (m.nq,)).copy()
        self.action_scale = float(action_scale)
        fns = m.functions
        # The user-level functions of the reference style: values and Jacobians, called from Python.
        self.c_fn = fns["manifold_constraint"]            # c(q, s, x, p, r)
        self.jac_fn = fns["manifold_jacobian"]            # J_z, J_x (q, s, x, p, r)
        self.rows_fn = fns["constraint_rows"]             # g - b (q, x, p, r)
        self.viability_fn = self._viability_function() if level == "acceleration" else None
        self.s = np.zeros(m.n_slack)
        self.last: dict[str, np.ndarray] = {}

    def _viability_function(self) -> ca.Function:
        """``psi`` and its drift ``d psi / d(q, x) [dq; dx]`` as one Function (the reference's ``b(q, dq)``)."""
        m = self.m
        cs = m.constraint_set
        q, x, p = cs.q, cs.x, cs.p
        s, r = ca.SX.sym("s", m.n_slack), ca.SX.sym("r", m.n_rows)
        dq, dx, K_c = ca.SX.sym("dq", m.nq), ca.SX.sym("dx", m.nx), ca.SX.sym("K_c")
        J_z, J_x = m.functions["manifold_jacobian"](q, s, x, p, r)
        g = m.functions["constraint_rows"](q, x, p, r)
        c = m.functions["manifold_constraint"](q, s, x, p, r)
        psi = J_z[:, :m.nq] @ dq + J_x @ dx + K_c * g + (c - g)
        drift = ca.jacobian(psi, ca.vertcat(q, x)) @ ca.vertcat(dq, dx)
        return ca.Function("viability", [q, s, x, p, r, dq, dx, K_c], [psi, drift])

    def reset(self, q, dq=None, x=None, p=None, dx=None):
        m = self.m
        q, x, p, dq, dx = self._state(q, dq, x, p, dx)
        if self.level == "velocity":
            rows = np.asarray(self.rows_fn(q, x, p, m.offsets)).ravel()
        else:
            J_z, J_x = self.jac_fn(q, np.zeros(m.n_slack), x, p, m.offsets)
            g = np.asarray(self.rows_fn(q, x, p, m.offsets)).ravel()
            rows = np.asarray(J_z)[:, :m.nq] @ dq + np.asarray(J_x) @ dx + self.K_c * g
        self.s = m.slack_from_rows(rows)

    def _state(self, q, dq, x, p, dx):
        m = self.m
        col = lambda v, n: np.zeros(n) if v is None else np.asarray(v, float).reshape(n)
        return col(q, m.nq), col(x, m.nx), col(p, m.np), col(dq, m.nq), col(dx, m.nx)

    def command(self, alpha, q, dq=None, x=None, dx=None, p=None) -> np.ndarray:
        m, nq = self.m, self.nq
        q, x, p, dq, dx = self._state(q, dq, x, p, dx)
        alpha = np.clip(np.asarray(alpha, float), -1.0, 1.0) * self.action_scale
        J_z, J_x = self.jac_fn(q, self.s, x, p, m.offsets)
        J_z, J_x = np.asarray(J_z), np.asarray(J_x)
        J_pinv, N = pinv_and_null(J_z)
        basis = rref_columns(N[:, :self.k])
        if self.level == "velocity":
            c = np.asarray(self.c_fn(q, self.s, x, p, m.offsets)).ravel()
            correction = -J_pinv @ (self.K_c * c + J_x @ dx)
            lo, hi = -self.v_max, self.v_max
        else:
            psi, drift = self.viability_fn(q, self.s, x, p, m.offsets, dq, dx, self.K_c)
            correction = -J_pinv @ (self.K_v * np.asarray(psi).ravel() + np.asarray(drift).ravel())
            lo = np.maximum(-self.a_max, (-self.v_max - dq) / self.dt)
            hi = np.minimum(self.a_max, (self.v_max - dq) / self.dt)
        tangent = basis @ alpha
        beta = box_share(correction[:nq], tangent[:nq], lo, hi)
        u = correction + beta * tangent
        self.s = self.s + self.dt * u[nq:]
        self.last = {"J_pinv": J_pinv, "N": N, "basis": basis, "correction": correction, "tangent": tangent,
                     "beta": beta}
        return np.clip(u[:nq], lo, hi)
