"""Where the velocity map's work goes: instruction counts by stage, and what fewer polar iterations buy.

The compiled map is straight-line code, so its instruction count is its profile: a stage's share
of the instructions is its share of the time (the C harness measures about 0.5 ns per instruction
for the arm, ``c_latency.py``). Stages, for the circle and the 7-joint arm:

- ``jacobian``: ``c`` and ``J_z, J_x`` (the ``manifold_jacobian`` Function);
- ``JJt``: the lower triangle of ``J J^T`` (shared by both factorisations);
- ``pivot``: the undamped Cholesky factorisation of ``J J^T``, used only for its smallest pivot;
- ``damped_cholesky``: the damped factorisation; ``correction_solve``: one solve with it (the
  correction ``-J^+ K_c c``); ``projection_P_N_prev``: ``N_prev - J^+ J N_prev``;
- ``polar/iter``: one Newton-Schulz iteration of the tangent basis (measured by building the map
  with ``roscom_opt.tangent.POLAR_ITERATIONS`` = 0..4, in this process only);
- the rest (projection ``J^+ J N_prev``, box scaling, defect) by difference.

It then drives the arm's layer (interpreted path) along the same random-action trajectory with
2, 3 and 4 polar iterations and counts SVD basis re-initialisations (defect > 1e-9): fewer
iterations are cheaper but must not trade that for resets. Last, the same count on
``roscom/AirHockeyHit-v0`` behind ``make_safe_env`` (random actions, interpreted layer) with 3, 4
and 6 iterations (skipped if the task cannot be built).

    python benchmarks/map_profile.py [--steps 2000] [--quick] [--out results/benchmarks/map_profile.json]
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

import roscom_opt as ro  # noqa: E402
from roscom_opt import tangent  # noqa: E402
from _common import arm_manifold, circle_manifold, parser, stats, write_json  # noqa: E402


STAGES = ("jacobian", "JJt", "pivot_cholesky", "damped_cholesky", "correction_solve", "projection_P_N_prev",
          "polar_total_4", "rest")


def stage_counts(m) -> dict:
    """Instructions of each stage, the pseudo-inverse's counted on free symbols with the map's sparsity.

    ``J`` is a free matrix with the sparsity of the map's own ``J_z`` (dense joint columns, a
    diagonal slack block), ``A`` one with the sparsity of ``J J^T``.
    """
    f = m.functions
    cs = m.constraint_set
    q, x, p = cs.q, cs.x, cs.p
    s, r = ca.SX.sym("s", m.n_slack), ca.SX.sym("r", m.n_rows)
    c = f["manifold_constraint"](q, s, x, p, r)  # inlined: the true expression, so the true sparsity
    J = ca.SX.sym("J", ca.jacobian(c, ca.vertcat(q, s)).sparsity())
    JJt = J @ J.T
    A = ca.SX.sym("A", JJt.sparsity())
    B = ca.SX.sym("B", m.n_rows)
    jac = f["manifold_jacobian"].n_instructions() + f["manifold_constraint"].n_instructions()
    jjt = ca.Function("jjt", [J], [ca.tril(JJt)]).n_instructions()
    _, smallest = tangent.cholesky_sym(A)
    pivot = ca.Function("pivot", [A], [smallest]).n_instructions()
    pinv = tangent.DampedPseudoInverse(J, m.rank_tol)
    damped = ca.Function("damped", [J], [pinv._L]).n_instructions()
    solve = ca.Function("solve", [J, B], [pinv.apply(B)]).n_instructions()
    N_prev = ca.SX.sym("N_prev", m.nz, m.tangent_dim)
    project = ca.Function("project", [J, N_prev], [N_prev - pinv.apply(J @ N_prev)]).n_instructions()
    return {"total": f["velocity_map"].n_instructions(), "jacobian": jac, "JJt": jjt, "pivot_cholesky": pivot,
            "damped_cholesky": damped - jjt - pivot, "correction_solve": solve - damped,
            "projection_P_N_prev": project - damped}


def with_polar(iterations, build):
    old = tangent.POLAR_ITERATIONS
    tangent.POLAR_ITERATIONS = iterations
    try:
        return build()
    finally:
        tangent.POLAR_ITERATIONS = old


def resets(m, q0, p, steps, seed=1):
    layer = ro.SafetyLayer(m, 0.01, compiled=False, velocity_limit=1.5)
    rng = np.random.default_rng(seed)
    q = q0.copy()
    layer.reset(q, None, None, p)
    defects, times = [], []
    clock = time.perf_counter_ns
    for _ in range(steps):
        a = rng.uniform(-1, 1, layer.action_dim)
        t0 = clock()
        u = layer.command(a, q, None, None, None, p)
        times.append(clock() - t0)
        defects.append(layer.outputs["basis_defect"][0])
        q += layer.dt * u
    d = np.array(defects)
    return {"basis_resets": layer.diagnostics["basis_resets"], "median_defect": float(np.median(d)),
            "max_defect": float(d.max()), "interpreted_command": stats(np.array(times) / 1e3)}


def airhockey_resets(iterations, steps, seed=0):
    """SVD basis re-initialisations of the air-hockey wrapper's layer over ``steps`` random-action steps."""
    import roscom_envs  # noqa: F401
    from roscom_opt.wrappers import make_safe_env

    def run():
        env = make_safe_env("roscom/AirHockeyHit-v0", compiled=False)
        env.reset(seed=seed)
        env.action_space.seed(seed)
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()
        layer = env.layer
        out = {"basis_resets": layer.diagnostics["basis_resets"], "steps": steps,
               "instructions": layer._functions["velocity_map"].n_instructions()}
        env.close()
        return out

    return with_polar(iterations, run)


def main(argv=None):
    ap = parser(__doc__, 2000)
    ap.add_argument("--airhockey-steps", type=int, default=600, help="0 skips the air-hockey reset count")
    args = ap.parse_args(argv)
    steps = 200 if args.quick else args.steps
    results = {}
    for name, build in (("circle", circle_manifold), ("arm7", arm_manifold)):
        m, q0 = build()
        counts = stage_counts(m)
        polar = [with_polar(i, lambda: build()[0].functions["velocity_map"].n_instructions()) for i in range(5)]
        per_iter = (polar[4] - polar[0]) / 4
        counts["polar_per_iteration"] = per_iter
        counts["polar_total_4"] = polar[4] - polar[0]
        counts["rest"] = counts["total"] - sum(counts[k] for k in STAGES if k != "rest")
        counts["instructions_by_polar_iterations"] = polar
        res = {"rows": m.n_rows, "joints": m.nq, "tangent_dim": m.tangent_dim, "nz": m.nz, "instructions": counts}
        print(f"--- {name}: {m.nq} joints, {m.n_rows} rows, nz {m.nz}, k {m.tangent_dim}: "
              f"velocity_map {counts['total']} instructions ---")
        for k in STAGES:
            print(f"  {k:28s} {counts[k]:8.0f}  ({100 * counts[k] / counts['total']:4.1f} %)")
        print(f"  polar iterations 0..4 -> instructions {polar}")
        if name == "arm7":
            p = np.array([0.0])
            res["polar_iterations"] = {}
            for it in (2, 3, 4):
                mm = with_polar(it, lambda: (lambda t: (t[0].functions, t[0])[1])(build()))
                r = resets(mm, q0, p, steps)
                r["instructions"] = mm.functions["velocity_map"].n_instructions()
                res["polar_iterations"][it] = r
                print(f"  {it} polar iterations: {r['instructions']} instructions, {r['basis_resets']} SVD resets in "
                      f"{steps} steps, defect median {r['median_defect']:.1e} max {r['max_defect']:.1e}")
        results[name] = res
    ah_steps = 0 if args.quick else args.airhockey_steps
    if ah_steps:
        try:
            results["air_hockey_resets"] = {it: airhockey_resets(it, ah_steps) for it in (3, 4, 6)}
        except Exception as exc:  # the task is someone else's and may be mid-edit
            results["air_hockey_resets"] = {"skipped": f"{type(exc).__name__}: {exc}"}
        for it, r in results["air_hockey_resets"].items():
            print(f"  air hockey, {it} polar iterations: {r}")
    write_json("map_profile", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
