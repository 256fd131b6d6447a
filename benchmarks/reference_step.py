"""The ATACOM reference's step, re-implemented to be timed beside the layer (``layer_latency.py``).

The reference is PuzeLiu/rl_on_manifold at commit 7ebd412: ``atacom/atacom.py``
(``AtacomEnvWrapper.step`` and ``step_action_function``), ``atacom/constraints.py`` and
``atacom/utils/null_space_coordinate.py``. Its code is not copied here: this module does the same
per-step work, in the same numpy/scipy calls, in its own words.

The same as the reference, at the acceleration level:

- constraints are user objects, each with Python callables ``value(q)``, ``jacobian(q)`` and
  ``drift(q, dq) = dJ/dt dq`` and a viability gain ``K`` per row; a constraint's viability row is
  ``e + K J dq`` (equalities) or ``e + K J dq + s^2/2`` (inequalities, one slack per row);
- per step and constraint, ``jacobian`` is called three times (for ``diag(K) J``, for the drift
  ``J dq + K dJ/dt dq`` and for the row value), ``value`` and ``drift`` once each, and the rows
  are stacked into freshly allocated arrays, equalities first;
- ``J_c = [diag(K) J, 0; diag(K) J, diag(s)]``; its pseudo-inverse and null space come from one
  ``scipy.linalg.svd(full_matrices=True, check_finite=False)``, rank cut at
  ``max(sv) * eps * max(shape)``; the basis is the reduced row-echelon form of the first ``k``
  null-space columns (as column vectors, pivot tolerance 0.05);
- ``[ddq; ds] = -J_c^+ psi + B alpha - J_c^+ (K_c c)``, ``psi`` the drift rows, ``c`` the viability
  rows and ``K_c`` the reference's error-correction gain (its ``Kc``; the layer's ``K_v``);
- the action is clipped to ``[-1, 1]`` and scaled by the largest acceleration limit;
- the slack integrates the unclipped rate, ``s += dt ds``, and only then is ``ddq`` clipped to
  ``[max(-a_max, min(a_max, -K_q (dq + v_max))), max(-a_max, min(a_max, -K_q (dq - v_max)))]``;
  there is no box scaling of the tangent step;
- a reset sets ``s = sqrt(max(-2 (e + K J dq), 0))`` on the inequality rows.

Not the same:

- the user callables. The reference's are hand-written numpy (the circle) or pinocchio calls (the
  air-hockey arm); here :func:`manifold_constraints` makes them from the manifold's own rows,
  interpreted CasADi Functions triggered through ``Function.buffer()`` (about a microsecond of
  call overhead, the cost class of a small numpy or pinocchio call). ``via="call"`` uses
  ``Function.__call__`` instead, which converts every argument and costs tens of microseconds a
  call: the call path of this module's earlier version, kept to measure what it costs.
  ``layer_latency.py`` also times the circle with hand-written numpy callables;
- the rows are the tightened manifold's (``e = g - b``, toleranced equalities as two slack rows),
  not the reference's environments; the gains are the caller's;
- the reference has no uncontrolled variables: ``x`` and ``p`` only enter the rows, ``dx`` is refused;
- the reference has no velocity level. ``level="velocity"`` is its step reduced to first order
  (``c = [e; e + s^2/2]``, ``J_c = [J, 0; J, diag(s)]``, ``dq = -J_c^+ K_c c + B alpha``, the
  action scaled by the largest velocity limit, ``dq`` clipped to ``+-v_max``, the slack at the
  unclipped rate), so velocity-level speed-ups are against this analogue, not against code of
  the reference;
- not part of the step here: the environment's own work (the reference's conversion of ``ddq``
  to its simulator's action, logging).

The check against the reference's own code: ``python benchmarks/layer_latency.py
--reference-checkout DIR`` runs the reference's circle (its environment and gains, its code
unchanged, mushroom_rl replaced by stand-ins) interleaved with this step on the same rows, with
the manifold's Functions and with the reference's own numpy functions, and reports both costs
and the largest difference of the commands (BENCHMARKS.md).

Nothing here is used by the library: it exists to be measured.
"""
from __future__ import annotations

from typing import Callable, Mapping

import casadi as ca
import numpy as np
from scipy import linalg

from roscom_opt.fastcall import BoundFunction


def pinv_null(J: np.ndarray):
    """Moore-Penrose pseudo-inverse and null space of ``J`` from one full SVD, as the reference computes them."""
    U, sv, Vh = linalg.svd(J, full_matrices=True, check_finite=False)
    cut = np.amax(sv) * np.finfo(sv.dtype).eps * max(U.shape[0], Vh.shape[1])
    rank = np.sum(sv > cut)
    null = Vh[rank:, :].T.conj()
    left = U[:, :rank]
    left /= sv[:rank]
    # np.conjugate copies even a real array: a no-op here that the reference pays for every step.
    return np.transpose(np.conjugate(np.dot(left, Vh[:rank]))), null


def rref_columns(N: np.ndarray, tol: float = 0.05) -> np.ndarray:
    """Reduced row-echelon form of the column vectors of ``N`` (Gauss-Jordan with partial pivoting).

    A column whose largest remaining entry is at most ``tol`` is zeroed from the current row down,
    so that with the reference's 0.05 the basis may leave the null space by entries that small.
    """
    V = N.copy().T
    rows, cols = V.shape
    i = j = 0
    while i < rows and j < cols:
        k = i + np.argmax(np.abs(V[i:rows, j]))
        if abs(V[k, j]) <= tol:
            V[i:rows, j] = 0
            j += 1
            continue
        V[[i, k], j:cols] = V[[k, i], j:cols]
        pivot_row = V[i, j:cols] / V[i, j]
        V[:, j:cols] = V[:, j:cols] - np.outer(V[:, j], pivot_row)
        V[i, j:cols] = pivot_row
        i += 1
        j += 1
    return V.T


class UserConstraint:
    """One constraint as the reference's user gives it: its ``n`` rows' callables and a viability gain per row."""

    def __init__(self, name: str, n: int, value: Callable, jacobian: Callable, drift: Callable, K, has_slack: bool):
        self.name, self.n = name, int(n)
        self.value, self.jacobian, self.drift = value, jacobian, drift
        self.K = np.broadcast_to(np.asarray(K, dtype=float), (self.n,)).copy()
        self.has_slack = has_slack

    def viability(self, q, dq):
        return self.value(q) + self.K * (self.jacobian(q) @ dq)

    def scaled_jacobian(self, q):
        return np.diag(self.K) @ self.jacobian(q)

    def viability_drift(self, q, dq):
        return self.jacobian(q) @ dq + self.K * self.drift(q, dq)


def manifold_constraints(m, context: dict, K: float | Mapping[str, float] = 1.0,
                         via: str = "buffer") -> list[UserConstraint]:
    """The manifold's rows as the reference's user constraints, one per named constraint.

    The callables read ``x`` and ``p`` from ``context`` (arrays the caller keeps current) and the
    manifold's live row offsets. ``K``: one viability gain, or one per constraint name. ``via``:
    ``"buffer"`` triggers each Function through ``Function.buffer()``, ``"call"`` calls it through
    ``Function.__call__``.
    """
    if via not in ("buffer", "call"):
        raise ValueError(f"via must be 'buffer' or 'call', got {via!r}")
    cs = m.constraint_set
    q, x, p = cs.q, cs.x, cs.p
    dq = ca.SX.sym("dq", m.nq)
    r = ca.SX.sym("r", m.n_rows)
    inputs = {"q": np.zeros(m.nq), "dq": np.zeros(m.nq), "x": context["x"], "p": context["p"], "r": m.offsets}
    gains = K if isinstance(K, Mapping) else {c.name: K for c in cs}
    constraints = []
    for c in cs:
        rows = [i for i, row in enumerate(m.rows) if row.constraint == c.name]
        e = ca.vertcat(*[m.rows[i].sign * c.expr for i in rows]) - r[rows]
        J = ca.densify(ca.jacobian(e, q))
        b = ca.densify(ca.jacobian(J @ dq, q) @ dq)
        fns = (ca.Function(f"{c.name}_value", [q, x, p, r], [e], ["q", "x", "p", "r"], ["out"]),
               ca.Function(f"{c.name}_jacobian", [q, x, p], [J], ["q", "x", "p"], ["out"]),
               ca.Function(f"{c.name}_drift", [q, dq, x, p], [b], ["q", "dq", "x", "p"], ["out"]))
        value, jacobian, drift = _buffered(fns, inputs, len(rows), m.nq) if via == "buffer" else _called(fns, inputs)
        constraints.append(UserConstraint(c.name, len(rows), value, jacobian, drift, gains[c.name],
                                          m.rows[rows[0]].has_slack))
    return constraints


def _buffered(fns, inputs, n, nq):
    value_fn, jac_fn, drift_fn = (BoundFunction(fn, inputs) for fn in fns)
    q_in, dq_in = inputs["q"], inputs["dq"]
    value_out, jac_out, drift_out = value_fn.out["out"], jac_fn.out["out"], drift_fn.out["out"]

    def value(q):
        q_in[:] = q
        value_fn.trigger()
        return value_out.copy()

    def jacobian(q):
        q_in[:] = q
        jac_fn.trigger()
        return jac_out.reshape(nq, n).T.copy()  # CasADi stores column-major

    def drift(q, dq):
        q_in[:] = q
        dq_in[:] = dq
        drift_fn.trigger()
        return drift_out.copy()

    return value, jacobian, drift


def _called(fns, inputs):
    value_fn, jac_fn, drift_fn = fns
    x, p, r = inputs["x"], inputs["p"], inputs["r"]
    return (lambda q: value_fn(q, x, p, r).full().ravel(),
            lambda q: jac_fn(q, x, p).full(),
            lambda q, dq: drift_fn(q, dq, x, p).full().ravel())


def _stacked(group, n: int, piece, width: int | None = None) -> np.ndarray:
    """The pieces of a group's constraints stacked into a fresh array, as the reference's constraint sets do."""
    out = np.zeros(n if width is None else (n, width))
    i = 0
    for c in group:
        out[i:i + c.n] = piece(c)
        i += c.n
    return out


class ReferenceStep:
    """The reference's step on a manifold: the inputs of ``SafetyLayer.command`` in, the joint command out.

    ``K_c``: the reference's error-correction gain on its rows ``c`` (its ``Kc``: at the acceleration
    level the counterpart of the layer's ``K_v``, at the velocity level of its ``K_c``). ``K``: the
    viability gain of every row, or one per constraint name (acceleration level only). ``K_q``:
    the gain of the acceleration limit rule. ``constraints``: user constraints (default
    :func:`manifold_constraints` of the manifold, through ``via``); those with slack must come in
    the manifold's order, so that ``s`` is ordered as the layer's. ``last`` holds
    the pieces of the last step for a check: ``N`` (the SVD's null space), ``basis`` (its RREF) and
    ``tangent`` (``basis @ alpha``); :meth:`correction` is the rest of ``[ddq; ds]``.
    """

    def __init__(self, manifold, dt: float, level: str = "acceleration", K_c: float = 20.0,
                 K: float | Mapping[str, float] = 1.0, K_q: float = 10.0, velocity_limit=np.inf,
                 acceleration_limit=np.inf, constraints: list[UserConstraint] | None = None, via: str = "buffer"):
        m = manifold
        if level not in ("velocity", "acceleration"):
            raise ValueError(f"level must be 'velocity' or 'acceleration', got {level!r}")
        if m.n_slack and m.slack.kind != "square":
            raise ValueError("the reference's slack is s^2/2: the manifold needs slack='square'")
        self.m, self.dt, self.level = m, float(dt), level
        self.nq, self.k = m.nq, m.tangent_dim
        self.context = {"x": np.zeros(m.nx), "p": np.zeros(m.np)}
        if constraints is None:
            constraints = manifold_constraints(m, self.context, K, via)
        self.f = [c for c in constraints if not c.has_slack]
        self.g = [c for c in constraints if c.has_slack]
        self.n_f, self.n_g = sum(c.n for c in self.f), sum(c.n for c in self.g)
        self.K_c = np.ones(self.n_f + self.n_g) * K_c
        self.v_max = np.broadcast_to(np.asarray(velocity_limit, dtype=float), (m.nq,)).copy()
        self.a_max = np.broadcast_to(np.asarray(acceleration_limit, dtype=float), (m.nq,)).copy()
        self.K_q = np.ones(m.nq) * K_q
        limit = self.a_max if level == "acceleration" else self.v_max
        self.alpha_max = np.ones(self.k) * limit.max()
        self.action_low, self.action_high = -np.ones(self.k), np.ones(self.k)
        self.s = np.zeros(self.n_g)
        self.last: dict[str, np.ndarray] = {}

    def _set_context(self, x, p):
        if x is not None:
            self.context["x"][:] = x
        if p is not None:
            self.context["p"][:] = p

    def reset(self, q, dq=None, x=None, p=None, dx=None):
        self._set_context(x, p)
        if self.level == "acceleration":
            rows = _stacked(self.g, self.n_g, lambda c: c.viability(q, dq))
        else:
            rows = _stacked(self.g, self.n_g, lambda c: c.value(q))
        self.s = np.sqrt(np.maximum(-2 * rows, 0))

    def box(self, dq=None):
        """The command's limits at ``dq``: the reference's acceleration rule, or ``+-v_max``."""
        if self.level == "velocity":
            return -self.v_max, self.v_max
        hi = np.maximum(np.minimum(self.a_max, -self.K_q * (dq - self.v_max)), -self.a_max)
        lo = np.minimum(np.maximum(-self.a_max, -self.K_q * (dq + self.v_max)), self.a_max)
        return lo, hi

    def _system(self, q, s, dq):
        """``J_c`` and, at the acceleration level, the drift rows ``psi`` (None at the velocity level)."""
        nq, n_f, n_g = self.nq, self.n_f, self.n_g
        J_c = np.zeros((n_f + n_g, nq + n_g))
        if self.level == "velocity":
            if n_f:
                J_c[:n_f, :nq] = _stacked(self.f, n_f, lambda c: c.jacobian(q), nq)
            if n_g:
                J_c[n_f:, :nq] = _stacked(self.g, n_g, lambda c: c.jacobian(q), nq)
                J_c[n_f:, nq:] = np.diag(s)
            return J_c, None
        psi = np.zeros(n_f + n_g)
        if n_f:
            J_c[:n_f, :nq] = _stacked(self.f, n_f, lambda c: c.scaled_jacobian(q), nq)
            psi[:n_f] = _stacked(self.f, n_f, lambda c: c.viability_drift(q, dq))
        if n_g:
            J_c[n_f:, :nq] = _stacked(self.g, n_g, lambda c: c.scaled_jacobian(q), nq)
            J_c[n_f:, nq:] = np.diag(s)
            psi[n_f:] = _stacked(self.g, n_g, lambda c: c.viability_drift(q, dq))
        return J_c, psi

    def _rows(self, q, dq, s):
        """The rows ``c``: viability rows at the acceleration level, constraint rows at the velocity level."""
        n_f, n_g = self.n_f, self.n_g
        row = (lambda c: c.viability(q, dq)) if self.level == "acceleration" else (lambda c: c.value(q))
        c = np.zeros(n_f + n_g)
        if n_f:
            c[:n_f] = _stacked(self.f, n_f, row)
        if n_g:
            c[n_f:] = _stacked(self.g, n_g, row) + 1 / 2 * s ** 2
        return c

    def command(self, alpha, q, dq=None, x=None, dx=None, p=None) -> np.ndarray:
        if dx is not None:
            raise ValueError("the reference has no moving x: dx must be None")
        self._set_context(x, p)
        nq = self.nq
        alpha = np.clip(alpha, self.action_low, self.action_high)
        alpha = alpha * self.alpha_max
        J_c, psi = self._system(q, self.s, dq)
        J_inv, N = pinv_null(J_c)
        basis = rref_columns(N[:, :self.k])
        tangent = basis @ alpha
        # The reference copies the state before it evaluates c (for a prediction it makes only
        # when asked); the copies are part of its step.
        q_, s_ = q.copy(), self.s.copy()
        dq_ = dq.copy() if dq is not None else None
        error = -J_inv @ (self.K_c * self._rows(q_, dq_, s_))
        if psi is None:
            parts = (error,)
            u = tangent + error
        else:
            drift = -J_inv @ psi
            parts = (drift, error)
            u = drift + tangent + error
        self.s += u[nq:nq + self.n_g] * self.dt
        self.last = {"N": N, "basis": basis, "tangent": tangent, "parts": parts}
        lo, hi = self.box(dq)
        return np.clip(u[:nq], lo, hi)

    def correction(self) -> np.ndarray:
        """``[ddq; ds]`` of the last step without its tangent step (summed here, outside the timed step)."""
        return sum(self.last["parts"])
