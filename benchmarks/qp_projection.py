"""Solve time and accuracy of the QP projection, for every backend, on the QPs the layer poses.

The QPs are recorded from ``SafetyLayer(mode="qp")`` driven along a random-action trajectory
(velocity level; the 7-joint arm with its 15 inequality rows and the joint box, and the
circle): every call of ``ProjectionQP.solve`` with its data. The ones whose nominal command is
already feasible are answered without a solver (the same shortcut for every backend); the rest
are the measured set. Each is solved, in trajectory order (so that warm starts see what they
would see in the layer) and interleaved across backends, by:

- ``osqp``: the persistent, warm-started OSQP of ``ProjectionQP`` (eps 1e-9, polished);
- ``daqp``: ``ProjectionQP``'s persistent DAQP workspace, called directly, warm-started;
- ``qpsolvers:<name>`` for every installed qpsolvers backend, each call building a
  ``qpsolvers.Problem`` (the generic path; solver defaults);
- ``raw:daqp-model`` and ``raw:quadprog``: the bare solver calls without ``ProjectionQP``
  around them, to show what the wrapper costs.

Besides, ``compiled``: the compiled step's own solver (``NAME_project``'s dual active-set method, the
default of a compiled QP layer) on the same QPs, alone and timed in C around each solve, with no Python
call (``roscom_opt.controller.ProjectionHarness``; skipped without a C compiler).

Then each ``ProjectionQP`` backend runs alone over the whole trajectory (as the layer calls one
solver, with nobody else between its calls taking its caches): the speed the default is chosen
by and the target is read against.

Accuracy is the distance (max norm) to a certified reference: the active set of a quadprog
solution, re-solved as an equality-constrained projection and accepted only if it is primal
feasible and its multipliers are non-negative (a KKT certificate, to 1e-12); an uncertified
problem falls back to SLSQP at ftol 1e-15. The KKT residual of every answer is also given
(``roscom_opt.qp.kkt_residual``: stationarity over valid multipliers, by NNLS).

    python benchmarks/qp_projection.py [--steps 3000] [--quick] [--out results/benchmarks/qp_projection.json]
"""
from __future__ import annotations

import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

import roscom_opt as ro  # noqa: E402
from _common import arm_manifold, circle_manifold, fmt, parser, stats, write_json  # noqa: E402
from roscom_opt.controller import ProjectionHarness  # noqa: E402
from roscom_opt.errors import CompilerNotFoundError  # noqa: E402
from roscom_opt.qp import ProjectionQP, kkt_residual  # noqa: E402

TARGET_US, TARGET_ERROR = 30.0, 1e-6  # arm QP with the chosen default (BENCHMARKS.md)


def record(m, q0, p, steps, seed=1):
    """The QPs ``SafetyLayer(mode="qp")`` poses along a trajectory: (u_ref, A_eq, b_eq, A_in, b_in, lo, hi)."""
    # Interpreted, so that every QP passes through ProjectionQP.solve_step (the compiled step writes its rows
    # in C and calls the solver only where the reference does not stand): the same rows either way.
    layer = ro.SafetyLayer(m, 0.01, mode="qp", velocity_limit=1.5, compiled=False)
    problems = []
    solve_step = layer._qp.solve_step

    def spy(u_ref, A_eq, c_eq, A_in, c_in, lo, hi):
        # The layer passes each row's room from u_ref (A (u - u_ref) <= c); recorded as bounds on u.
        if A_eq is None:
            A_eq, c_eq = np.zeros((0, u_ref.size)), np.zeros(0)
        data = (u_ref, A_eq, c_eq + A_eq @ u_ref, A_in, c_in + A_in @ u_ref, lo, hi)
        problems.append(tuple(np.array(a, dtype=float, copy=True) for a in data))
        return solve_step(u_ref, A_eq, c_eq, A_in, c_in, lo, hi)

    layer._qp.solve_step = spy
    rng = np.random.default_rng(seed)
    q = q0.copy()
    layer.reset(q, None, None, p)
    for _ in range(steps):
        q += layer.dt * layer.command(rng.uniform(-1, 1, layer.action_dim), q, None, None, None, p)
    return problems, layer._qp.n_eq, layer._qp.n_in


def as_inequalities(u_ref, A_eq, b_eq, A_in, b_in, lo, hi):
    n = u_ref.size
    G = np.vstack([A_in, np.eye(n), -np.eye(n)])
    h = np.concatenate([b_in, hi, -lo])
    return G, h


def violation(x, A_eq, b_eq, A_in, b_in, lo, hi):
    return float(max(np.abs(A_eq @ x - b_eq).max(initial=0.0), (A_in @ x - b_in).max(initial=0.0),
                     (lo - x).max(initial=0.0), (x - hi).max(initial=0.0)))


def certified_reference(data, guess):
    """Projection by a KKT certificate on the active set of ``guess``; SLSQP at ftol 1e-15 if that fails."""
    u_ref, A_eq, b_eq, A_in, b_in, lo, hi = data
    G, h = as_inequalities(*data)
    for tol in (1e-9, 1e-7, 1e-5):
        active = np.flatnonzero(np.abs(G @ guess - h) <= tol)
        A = np.vstack([A_eq, G[active]])
        b = np.concatenate([b_eq, h[active]])
        # min ||x - u_ref||^2 s.t. A x = b: x = u_ref - A^T lam / 2, A A^T lam / 2 = A u_ref - b
        lam = np.linalg.lstsq(A @ A.T, A @ u_ref - b, rcond=None)[0] if A.size else np.zeros(0)
        x = u_ref - A.T @ lam
        mult = lam[A_eq.shape[0]:]
        if violation(x, *data[1:]) <= 1e-12 and (mult >= -1e-12).all():
            return x, "kkt"
    cons = [{"type": "ineq", "fun": lambda x: h - G @ x, "jac": lambda x: -G}]
    if A_eq.size:
        cons.append({"type": "eq", "fun": lambda x: A_eq @ x - b_eq, "jac": lambda x: A_eq})
    res = minimize(lambda x: np.sum((x - u_ref) ** 2), guess, jac=lambda x: 2 * (x - u_ref), constraints=cons,
                   method="SLSQP", options={"ftol": 1e-15, "maxiter": 1000})
    return res.x, "slsqp"


class RawDaqp:
    """The bare persistent DAQP workspace (what ProjectionQP's daqp backend wraps), for its overhead."""

    def __init__(self, n, n_eq, n_in):
        import daqp
        self.model, self.n, self.n_eq = daqp.Model(), n, n_eq
        self.bu, self.bl = np.empty(n + n_eq + n_in), np.empty(n + n_eq + n_in)
        self.sense = np.zeros(n + n_eq + n_in, dtype=np.intc)
        self.sense[n:n + n_eq] = 5
        self.A = np.empty((n_eq + n_in, n))
        self.ready = False

    def __call__(self, u_ref, A_eq, b_eq, A_in, b_in, lo, hi):
        n, ne = self.n, self.n_eq
        self.bu[:n], self.bl[:n] = hi, lo
        self.bu[n:n + ne], self.bl[n:n + ne] = b_eq, b_eq
        self.bu[n + ne:], self.bl[n + ne:] = b_in, -1e30
        self.A[:ne], self.A[ne:] = A_eq, A_in
        if not self.ready:
            self.model.setup(np.eye(n), -u_ref, self.A, self.bu, self.bl, self.sense)
            self.model.settings = {"primal_tol": 1e-9}
            self.ready = True
        else:
            self.model.update(f=-u_ref, A=self.A, bupper=self.bu, blower=self.bl)
        return self.model.solve()[0]


class RawQuadprog:
    """``quadprog.solve_qp`` called directly (G = I passed as its own inverse factor)."""

    def __init__(self, n, n_eq, n_in):
        self.n, self.n_eq = n, n_eq
        self.C = np.empty((n, n_eq + n_in + 2 * n))
        self.b = np.empty(n_eq + n_in + 2 * n)
        self.I = np.eye(n)

    def __call__(self, u_ref, A_eq, b_eq, A_in, b_in, lo, hi):
        import quadprog
        n, ne = self.n, self.n_eq
        ni = A_in.shape[0]
        self.C[:, :ne], self.b[:ne] = A_eq.T, b_eq
        self.C[:, ne:ne + ni], self.b[ne:ne + ni] = -A_in.T, -b_in
        self.C[:, ne + ni:ne + ni + n], self.b[ne + ni:ne + ni + n] = self.I, lo
        self.C[:, ne + ni + n:], self.b[ne + ni + n:] = -self.I, -hi
        return quadprog.solve_qp(self.I, u_ref, self.C, self.b, ne, True)[0]


def backends(n, n_eq, n_in):
    import qpsolvers
    out = {"osqp": ProjectionQP(n, n_eq, n_in, "osqp"), "daqp": ProjectionQP(n, n_eq, n_in, "daqp")}
    for name in qpsolvers.available_solvers:
        out[f"qpsolvers:{name}"] = ProjectionQP(n, n_eq, n_in, f"qpsolvers:{name}")
    raw = {}
    try:
        raw["raw:daqp-model"] = RawDaqp(n, n_eq, n_in)
    except (ImportError, AttributeError):
        pass
    try:
        import quadprog  # noqa: F401
        raw["raw:quadprog"] = RawQuadprog(n, n_eq, n_in)
    except ImportError:
        pass
    return out, raw


def solve_breakdown(data, n, n_eq, n_in, number=3000):
    """Median per-call cost (us) of each part of ``ProjectionQP.solve`` with the daqp backend, on one QP."""
    from _common import percall
    qp = ProjectionQP(n, n_eq, n_in, "daqp")
    qp.solve(*data)
    u_ref, A_eq, b_eq, A_in, b_in, lo, hi = data
    x = qp._x.copy()
    model = qp._daqp
    parts = {
        "solve (total)": lambda: qp.solve(*data),
        "copy data in (4 slices)": lambda: (qp._A.__setitem__(slice(n_eq, None), A_in), qp._lower.__setitem__(slice(0, n), lo),
                                            qp._upper.__setitem__(slice(0, n), hi),
                                            qp._upper.__setitem__(slice(n + n_eq, None), b_in)),
        "residual (once; twice per solve)": lambda: qp._residual(x),
        "daqp Model.update": lambda: model.update(A=qp._A, bupper=qp._upper, blower=qp._lower),
        "daqp Model.solve": model.solve,
        "finite check + copy out": lambda: (np.dot(x, x), qp._x.__setitem__(slice(None), x)),
    }
    return {k: percall(fn, number)["median_us"] for k, fn in parts.items()}


def as_projection(data):
    """``(A, lower, upper)`` of the projection of ``u_ref`` as bounds on ``d = u - u_ref``, the box first
    (``NAME_projection_rows``' layout)."""
    u_ref, A_eq, b_eq, A_in, b_in, lo, hi = data
    room_eq = b_eq - A_eq @ u_ref
    return (np.vstack([A_eq, A_in]), np.concatenate([lo - u_ref, room_eq, np.full(A_in.shape[0], -np.inf)]),
            np.concatenate([hi - u_ref, room_eq, b_in - A_in @ u_ref]))


def compiled_solver(m, needs, refs):
    """The compiled step's solver alone on ``needs``: its time in C (us), its error against ``refs``, its KKT
    residuals and failures; None without a C compiler."""
    with tempfile.TemporaryDirectory() as folder:
        try:
            harness = ProjectionHarness(m, folder)
        except CompilerNotFoundError:
            return None
        codes, ns, ds = harness.solve(as_projection(d) for d in needs)
    xs = [d[0] + dd for d, dd in zip(needs, ds)]
    errors = np.array([np.abs(x - ref).max() for x, ref in zip(xs, refs)])
    out = stats(ns / 1e3)
    out.update(max_error=float(errors.max(initial=0.0)), median_error=float(np.median(errors)),
               max_kkt_residual=float(max((kkt_residual(x, *d) for x, d in zip(xs, needs)), default=0.0)),
               failures=int(np.count_nonzero(codes)))
    return out


def run_system(name, m, q0, p, steps):
    problems, n_eq, n_in = record(m, q0, p, steps)
    n = m.nq
    needs = [d for d in problems if violation(d[0], *d[1:]) > 1e-9]
    wrapped, raw = backends(n, n_eq, n_in)
    # Reference solutions, from quadprog's active set (certified) or SLSQP.
    guesses = [RawQuadprog(n, n_eq, n_in)(*d) for d in needs]
    refs, kinds = zip(*[certified_reference(d, g) for d, g in zip(needs, guesses)]) if needs else ((), ())
    clock = time.perf_counter_ns
    names = list(wrapped) + list(raw)
    times = {k: np.empty(len(needs)) for k in names}
    errors = {k: np.empty(len(needs)) for k in names}
    kkt = {k: np.empty(len(needs)) for k in names}
    failures = {k: 0 for k in names}
    for i, data in enumerate(needs):
        for j in range(len(names)):
            k = names[(i + j) % len(names)]  # rotate who goes first (cache warmth)
            if k in wrapped:
                t0 = clock()
                res = wrapped[k].solve(*data)
                times[k][i] = clock() - t0
                x, ok = res.u, res.success
            else:
                t0 = clock()
                x = raw[k](*data)
                times[k][i] = clock() - t0
                ok = np.all(np.isfinite(x))
            failures[k] += int(not ok)
            errors[k][i] = np.abs(x - refs[i]).max()
            kkt[k][i] = kkt_residual(x, *data)
    # Each ProjectionQP backend alone over the whole trajectory, as the layer calls it (one solver, no
    # neighbour taking its caches): the QPs that need a solver, and all of them (feasible references
    # included, answered by the same shortcut for every backend).
    mask = np.array([violation(d[0], *d[1:]) > 1e-9 for d in problems], dtype=bool)
    alone, all_times = {}, {}
    for k in wrapped:
        qp = ProjectionQP(n, n_eq, n_in, k)
        t = np.empty(len(problems))
        for i, data in enumerate(problems):
            t0 = clock()
            qp.solve(*data)
            t[i] = clock() - t0
        t /= 1e3
        all_times[k] = stats(t)
        if mask.any():
            alone[k] = stats(t[mask])
    result = {"joints": n, "n_eq": n_eq, "n_in": n_in, "steps": steps, "qps": len(problems),
              "qps_needing_a_solver": len(needs),
              "reference": {"kkt_certified": int(sum(k == "kkt" for k in kinds)),
                            "slsqp": int(sum(k == "slsqp" for k in kinds))},
              "backends": {}, "alone": alone, "all_qps_through_projectionqp": all_times}
    if needs:
        result["daqp_breakdown_us"] = solve_breakdown(needs[len(needs) // 2], n, n_eq, n_in,
                                                      number=300 if steps <= 100 else 3000)
        compiled = compiled_solver(m, needs, refs)
        if compiled is not None:
            result["compiled"] = compiled
    for k in names:
        s = stats(times[k] / 1e3) if needs else {}
        s.update({"max_error": float(errors[k].max(initial=0.0)),
                  "median_error": float(np.median(errors[k])) if needs else 0.0,
                  "max_kkt_residual": float(kkt[k].max(initial=0.0)), "failures": failures[k]})
        result["backends"][k] = s
    return result


def choose_default(res) -> tuple[str, str]:
    """The fastest ProjectionQP backend among those that never failed and stay below 1e-6 error.

    Speed is the median of each backend alone over the solver-needing QPs (as the layer calls it);
    accuracy and failures come from the interleaved pass against the certified references.
    """
    ok = {k: v for k, v in res["backends"].items() if not k.startswith("raw:") and v["failures"] == 0
          and v["max_error"] < TARGET_ERROR}
    if not ok:
        return "osqp", "no backend met the accuracy bound; keeping the design's default"
    speed = {k: res["alone"].get(k, res["backends"][k]) for k in ok}
    best = min(ok, key=lambda k: speed[k]["median_us"])
    osqp, b = speed["osqp"], speed[best]
    return best, (f"{best}: median {b['median_us']:.1f} us, p99 {b['p99_us']:.1f} us alone, max error "
                  f"{ok[best]['max_error']:.1e}; osqp: median {osqp['median_us']:.1f} us, p99 {osqp['p99_us']:.1f} us, "
                  f"max error {res['backends']['osqp']['max_error']:.1e} ({osqp['median_us'] / b['median_us']:.1f}x)")


def main(argv=None):
    ap = parser(__doc__, 3000)
    args = ap.parse_args(argv)
    steps = 100 if args.quick else args.steps
    # qpsolvers converts dense matrices for OSQP on every call and says so; that cost is measured, not news.
    warnings.filterwarnings("ignore", message=".*Converted matrix.*")
    circle, qc = circle_manifold()
    arm, qa = arm_manifold()
    results = {}
    for name, m, q0, p in (("arm7", arm, qa, np.array([0.0])), ("circle", circle, qc, None)):
        res = run_system(name, m, q0, p, steps)
        results[name] = res
        print(f"--- {name}: {res['joints']} joints, {res['n_eq']} eq + {res['n_in']} ineq rows + box; "
              f"{res['qps_needing_a_solver']} of {res['qps']} QPs need a solver; reference: "
              f"{res['reference']['kkt_certified']} KKT-certified, {res['reference']['slsqp']} SLSQP ---")
        base = res["backends"]["osqp"].get("median_us")
        for k, s in res["backends"].items():
            if "median_us" not in s:
                continue
            print(fmt(k, s, f"x{s['median_us'] / base:5.2f} of osqp  max err {s['max_error']:.1e}  "
                            f"kkt {s['max_kkt_residual']:.1e}  failures {s['failures']}"))
        for k, s in res["alone"].items():
            print(fmt(f"alone, solver-needing QPs, {k}", s))
        for k, s in res["all_qps_through_projectionqp"].items():
            print(fmt(f"alone, all {res['qps']} QPs, {k}", s))
        if "compiled" in res:
            s = res["compiled"]
            print(fmt("compiled (NAME_project's solver, timed in C, alone)", s,
                      f"max err {s['max_error']:.1e}  kkt {s['max_kkt_residual']:.1e}  failures {s['failures']}"))
        if "daqp_breakdown_us" in res:
            print("ProjectionQP.solve with daqp, median per call (us): "
                  + ", ".join(f"{k} {v:.2f}" for k, v in res["daqp_breakdown_us"].items()))
    if results["arm7"]["qps_needing_a_solver"]:
        best, reason = choose_default(results["arm7"])
        b = results["arm7"]["alone"].get(best, results["arm7"]["backends"][best])
        results["recommendation"] = {"default": best, "reason": reason,
                                     "target_met": bool(b["median_us"] <= TARGET_US and
                                                        results["arm7"]["backends"][best]["max_error"] < TARGET_ERROR)}
        print(f"recommended default: {reason}")
    write_json("qp_projection", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
