"""Whether a tightened set has a point, and how deep it is: a phase-1 NLP (CasADi ``nlpsol``, IPOPT).

For the rows ``e(q)`` of a :class:`~roscom_opt.manifold.ConstraintManifold` at given ``x`` and ``p``,

    minimise t   over (q, t)   subject to   e_i(q) <= t on every slack row,   e_j(q) = 0 on every equality row,

from several starts. Its value ``t*`` says three things at once. ``t* > 0``: no point keeps every row, and
the rows still positive at the best point are the ones that contradict each other (the set is empty,
which is another fault than a start outside it). ``t* <= 0``: the best point keeps every slack row with
``-t*`` to spare, so every row may be tightened by up to ``-t*`` at once and the set keeps a point; more
precisely each row by its own room there, which is at least that depth. The layer bounds each row's
tracking margin by half of its room at that point (``roscom_opt.tracking``). A set whose equality rows
cannot be met is found by a first stage that minimises their squares.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .errors import EmptySetError

TOLERANCE = 1e-7   # a best point missing a row by more than this: the set is empty
DEPTH_MAX = 1.0    # depths beyond this are not searched for: the set is deep enough for any margin
RANDOM_STARTS = 3  # starts besides q0 and zero, uniform in [-pi, pi] per joint (seeded)
_IPOPT = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
          "ipopt.max_iter": 300}


@dataclass(frozen=True)
class Feasibility:
    """The phase-1 result: the best point, the set's depth there, and what misses."""

    point: np.ndarray
    depth: float  # the room every slack row keeps at ``point`` at once (capped at DEPTH_MAX); < 0: empty
    excess: dict[str, float] = field(default_factory=dict)  # rows that stay positive at ``point``
    start_outside: dict[str, float] = field(default_factory=dict)  # rows the given start misses
    starts: int = 0  # how many starts the search ran from
    room: np.ndarray | None = None  # each row's room at ``point`` (-e on slack rows, >= depth; 0 on equalities)

    @property
    def empty(self) -> bool:
        return bool(self.excess)


def phase1(manifold, q0=None, x=None, p=None, random_starts: int = RANDOM_STARTS, seed: int = 0,
           offsets=None) -> Feasibility:
    """Search the tightened set of ``manifold`` (its ``offsets``, or those given) at ``x``, ``p``."""
    m = manifold
    x = np.zeros(m.nx) if x is None else np.asarray(x, dtype=float).reshape(m.nx)
    p = np.zeros(m.np) if p is None else np.asarray(p, dtype=float).reshape(m.np)
    r = m.offsets if offsets is None else np.asarray(offsets, dtype=float).reshape(m.n_rows)
    rows_fn = m.functions["constraint_rows"]
    # SX where the rows are (the unrolled form): IPOPT's derivatives are then one expanded graph.
    T = ca.SX if rows_fn.is_a("SXFunction") else ca.MX
    q = T.sym("q", m.nq)
    t = T.sym("t")
    e = rows_fn(q, x, p, r)
    slack = m.slack_rows.tolist()
    equal = [i for i in range(m.n_rows) if i not in set(slack)]
    starts = [np.zeros(m.nq)]
    if q0 is not None:
        starts.insert(0, np.asarray(q0, dtype=float).reshape(m.nq))
    rng = np.random.default_rng(seed)
    starts += [rng.uniform(-np.pi, np.pi, m.nq) for _ in range(random_starts)]

    values = ca.Function("rows", [q], [e])
    gradients = ca.Function("gradients", [q], [ca.jacobian(e, q)])
    # A start where a row's gradient is undefined (a norm at zero) would stall the solver there.
    starts = [s for s in starts if np.isfinite(np.asarray(gradients(s))).all()] or [starts[0]]
    if equal:
        on_surface = ca.nlpsol("surface", "ipopt", {"x": q, "f": ca.sumsqr(e[equal])}, _IPOPT)
    depth_nlp = ca.nlpsol("phase1", "ipopt", {"x": ca.vertcat(q, t), "f": t, "g": ca.vertcat(
        e[slack] - t if slack else T(0, 1), e[equal] if equal else T(0, 1))}, _IPOPT)
    lbg = np.concatenate([np.full(len(slack), -np.inf), np.zeros(len(equal))])
    ubg = np.zeros(len(slack) + len(equal))
    lbx = np.concatenate([np.full(m.nq, -np.inf), [-DEPTH_MAX]])
    best, best_score = starts[0], np.inf  # a start where the rows are not finite never scores
    for start in starts:
        point = start
        if equal:
            point = np.asarray(on_surface(x0=start)["x"]).ravel()
        t0 = float(np.max(np.asarray(values(point)).ravel()[slack], initial=-DEPTH_MAX))
        w = np.asarray(depth_nlp(x0=np.append(point, max(t0, -DEPTH_MAX)), lbx=lbx, lbg=lbg, ubg=ubg)["x"]).ravel()
        for candidate in (w[:m.nq], point):  # the solver's point, or the surface's where it failed
            score = _miss(np.asarray(values(candidate)).ravel(), slack, equal)
            if score < best_score:
                best, best_score = candidate, score
    e_best = np.asarray(values(best)).ravel()
    excess = {m.rows[i].label: float(abs(e_best[i]) if i in equal else e_best[i])
              for i in range(m.n_rows) if (abs(e_best[i]) if i in equal else e_best[i]) > TOLERANCE}
    depth = min(DEPTH_MAX, -float(np.max(e_best[slack], initial=-DEPTH_MAX))) if not excess else -best_score
    outside = {}
    if q0 is not None:
        e0 = np.asarray(values(np.asarray(q0, dtype=float).reshape(m.nq))).ravel()
        outside = {m.rows[i].label: float(e0[i]) for i in slack if e0[i] > TOLERANCE}
    room = np.zeros(m.n_rows)
    room[slack] = np.nan_to_num(-e_best[slack], nan=0.0)
    return Feasibility(best, depth, excess, outside, len(starts), room)


def _miss(e: np.ndarray, slack: list[int], equal: list[int]) -> float:
    """How badly a point misses the set: the worst equality residual, or else the worst slack row (< 0: inside)."""
    off = float(np.max(np.abs(e[equal]), initial=0.0))
    if off > TOLERANCE:
        return DEPTH_MAX + off  # any point on the surface beats one off it
    return float(np.max(e[slack], initial=-DEPTH_MAX))


def check(manifold, q0=None, x=None, p=None, **options) -> Feasibility:
    """:func:`phase1`, raising :class:`~roscom_opt.errors.EmptySetError` where the set has no point."""
    result = phase1(manifold, q0, x, p, **options)
    if result.empty:
        listed = ", ".join(f"{label} by {value:.3g}" for label, value in result.excess.items())
        raise EmptySetError(
            f"the tightened set is empty: no point keeps every row (phase-1 NLP from {result.starts} starts); at the best point found, q={np.round(result.point, 6).tolist()}, these rows still miss: "
            f"{listed}. The rows contradict each other (or their tightening leaves no room): loosen them or "
            f"their noise.", result.excess, result.point)
    return result


LOCAL_ITERATIONS, LOCAL_TOLERANCE, LOCAL_STALL = 50, 1e-9, 5  # templates/controller.c's PHASE1_*


def local_search(manifold, q, x, p, offsets) -> bool:
    """Whether a local phase 1 from ``q`` finds no point of the set under ``offsets`` (True: empty here).

    The interpreted twin of ``set_is_empty`` in ``templates/controller.c``, which ``NAME_set_offsets``
    runs before it takes new offsets: Gauss-Newton steps of ``q`` on the rows that miss (equality rows
    off target, slack rows past their bounds), least squares with singular values below the rank
    tolerance dropped; the set is empty here where the largest miss stalls above ``LOCAL_TOLERANCE``.
    """
    m = manifold
    fns = m.functions
    q = np.array(q, dtype=float)
    x = np.zeros(m.nx) if x is None else np.asarray(x, dtype=float).reshape(m.nx)
    p = np.zeros(m.np) if p is None else np.asarray(p, dtype=float).reshape(m.np)
    zeros = np.zeros(m.n_slack)
    best, stalled = np.inf, 0
    for _ in range(LOCAL_ITERATIONS + 1):
        e = np.asarray(fns["constraint_rows"](q, x, p, offsets)).ravel()
        e[m.slack_rows] = np.maximum(e[m.slack_rows], 0.0)
        worst = float(np.max(np.abs(e), initial=0.0))
        if worst <= LOCAL_TOLERANCE:
            return False
        stalled = stalled + 1 if worst > best * (1.0 - 1e-6) else 0
        if stalled >= LOCAL_STALL:
            return True
        best = min(best, worst)
        J = np.asarray(fns["manifold_jacobian"](q, zeros, x, p, offsets)[0])[:, :m.nq] * (e != 0.0)[:, None]
        U, S, Vt = np.linalg.svd(J, full_matrices=False)
        keep = S > m.rank_tol
        q -= Vt[keep].T @ ((U[:, keep].T @ e) / S[keep])
    return True
