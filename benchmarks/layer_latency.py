"""Per-step latency of SafetyLayer.command beside a reference-style ATACOM step: circle, 7-joint arm, air hockey.

For each system and command level, one loop drives the layer along a trajectory and, at every
state, times in turn (interleaved, so that load on a shared machine hits all alike):

- ``layer``: ``SafetyLayer.command`` on the compiled discrete-time map (the default);
- ``layer_euler``: the same with the paper's Euler map (``discretisation="euler"``): the ratio
  ``layer / layer_euler`` is what the discrete-time consistency costs;
- ``layer_interpreted``: the default on CasADi's interpreted Functions (``compiled=False``);
- ``reference``: :class:`reference_step.ReferenceStep`, the step written the way the ATACOM
  reference code does it (scipy SVD pseudo-inverse and null space, an RREF basis, values and
  Jacobians from Python calls of CasADi Functions);
- at the velocity level, the layer in ``mode="qp"`` with each QP backend named in ``--qp``.

The order of the calls rotates from step to step, so that none is always the first after the
untimed bookkeeping (and so the one with the coldest caches).

Then the layer and the reference each run alone along their own trajectory (same actions), the
figures the latency targets are about: interleaved, each call follows the others' work, which
evicts its caches.

The trajectory is the Euler layer's. It checks, at every step, that the reference computes the
same command as the Euler layer up to the choice of basis: the same null-space projector ``N N^T``, and the layer's command recomputed
from the reference's correction ``-J^+ (K_c c + J_x dx)`` with the layer's basis. It prints
median and p99 in microseconds and the ratios, a line-timing breakdown of ``command`` (what
the Python side costs around the compiled map), and writes all of it as JSON.

    python benchmarks/layer_latency.py [--steps 5000] [--quick] [--out results/benchmarks/layer_latency.json]
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import roscom_opt as ro  # noqa: E402
from _common import arm_manifold, circle_manifold, fmt, parser, percall, stats, write_json  # noqa: E402,F401
from reference_step import ReferenceStep, box_share  # noqa: E402

DT = 0.01
V_MAX, A_MAX = 1.5, 10.0
TARGETS_US = {"circle": 25.0, "arm7": 60.0, "air_hockey": 60.0}  # layer.command median (BENCHMARKS.md)
TARGET_SPEEDUP = 5.0
TARGET_DISCRETE_RATIO = 1.3  # discrete map / Euler map, layer.command medians


def air_hockey_manifold():
    """Air hockey's own manifold (15 rows on the iiwa), at the task's start, puck in place."""
    import gymnasium as gym
    import roscom_envs  # noqa: F401  (registers the task)
    env = gym.make("roscom/AirHockeyHit-v0")
    env.reset(seed=0)
    task = env.unwrapped
    state = task.manifold_state()
    m = task.constraint_set().tighten(0.99, "cvar")
    env.close()
    # The puck is x, but no row depends on it: the loop's x = 0 (no x passed) changes no command.
    return m, state["q"].copy(), state["p_nominal"].copy()


def systems():
    circle, qc = circle_manifold()
    arm, qa = arm_manifold()
    hockey, qh, ph = air_hockey_manifold()
    return {"circle": (circle, qc, None), "arm7": (arm, qa, np.array([0.0])), "air_hockey": (hockey, qh, ph)}


def make_layers(m, level, qp_solvers):
    kw = dict(level=level, velocity_limit=V_MAX)
    if level == "acceleration":
        kw["acceleration_limit"] = A_MAX
    layers = {"layer": ro.SafetyLayer(m, DT, **kw),
              "layer_euler": ro.SafetyLayer(m, DT, discretisation="euler", **kw),
              "layer_interpreted": ro.SafetyLayer(m, DT, compiled=False, **kw)}
    if level == "velocity":
        for solver in qp_solvers:
            layers[f"layer_qp_{solver}"] = ro.SafetyLayer(m, DT, mode="qp", qp_solver=solver, **kw)
    ref = ReferenceStep(m, DT, level, velocity_limit=V_MAX, acceleration_limit=A_MAX if level == "acceleration" else np.inf,
                        action_scale=float(layers["layer"].action_scale[0]))
    return layers, ref


def run_level(m, q0, p, level, steps, qp_solvers, seed=1):
    """One interleaved loop; returns per-implementation times (us) and the agreement figures."""
    import time
    layers, ref = make_layers(m, level, qp_solvers)
    main = layers["layer_euler"]
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps, main.action_dim))
    q, dq = q0.copy(), np.zeros(m.nq)
    dq_arg = dq if level == "acceleration" else None
    for layer in layers.values():
        layer.reset(q, dq_arg, None, p)
    ref.reset(q, dq_arg, None, p)
    calls = [(name, layer.command) for name, layer in layers.items()] + [("reference", ref.command)]
    names = [name for name, _ in calls]
    times = {name: np.empty(steps) for name in names}
    projector_err, command_err, correction_rel = np.empty(steps), np.empty(steps), np.empty(steps)
    qp_names = [name for name in layers if name.startswith("layer_qp_")]
    qp_disagreement = 0.0
    clock = time.perf_counter_ns
    nq, k, nz = m.nq, m.tangent_dim, m.nz
    lo_v, hi_v = -main.velocity_limit, main.velocity_limit
    for i in range(steps):
        a = actions[i]
        ref.s[:] = main.slack  # same (q, s) for both, so that the check compares like with like
        out = {}
        # Rotate who goes first: the first call after the untimed work below meets colder caches.
        for j in range(len(calls)):
            name, fn = calls[(i + j) % len(calls)]
            t0 = clock()
            out[name] = fn(a, q, dq_arg, None, None, p)
            times[name][i] = clock() - t0
        # --- agreement (untimed) ---
        N = main.outputs["N"].reshape(k, nz).T
        N_ref = ref.last["N"]
        projector_err[i] = np.abs(N @ N.T - N_ref @ N_ref.T).max()
        corr = ref.last["correction"]
        tangent = N @ (a * main.action_scale)
        if level == "velocity":
            lo, hi = lo_v, hi_v
        else:
            lo = np.maximum(-main.acceleration_limit, (-main.velocity_limit - dq) / DT)
            hi = np.minimum(main.acceleration_limit, (main.velocity_limit - dq) / DT)
        beta = box_share(corr[:nq], tangent[:nq], lo, hi)
        u_check = np.clip(corr[:nq] + beta * tangent[:nq], lo, hi)
        command_err[i] = np.abs(u_check - out["layer_euler"]).max()
        correction_rel[i] = np.abs(corr).max()
        for name in qp_names[1:]:  # every QP backend gives the same projected command
            qp_disagreement = max(qp_disagreement, float(np.abs(out[name] - out[qp_names[0]]).max()))
        # --- advance the state with the Euler layer's command (the one the reference is checked against) ---
        u = out["layer_euler"]
        if level == "velocity":
            q += DT * u
        else:
            q += DT * dq + 0.5 * DT * DT * u
            dq += DT * u
    result = {name: stats(t / 1e3) for name, t in times.items()}
    for name, layer in layers.items():
        result[name]["compiled"] = layer.compiled
        result[name]["basis_resets"] = layer.diagnostics["basis_resets"]
        if layer.mode == "qp":
            result[name]["qp_fallbacks"] = layer.diagnostics["qp_fallbacks"]
    check = {"max_projector_error": float(projector_err.max()),
             "max_command_error": float(command_err.max()),
             "max_correction_norm": float(correction_rel.max()),
             "max_qp_backend_disagreement": qp_disagreement,
             "agree": bool(projector_err.max() < 1e-8 and command_err.max() < 1e-8)}
    return result, check, layers


def alone(step, reset, q0, p, level, steps, action_dim, seed=1):
    """Per-step times (us) of one implementation on its own, along its own trajectory (same actions)."""
    import time
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps, action_dim))
    q, dq = q0.copy(), np.zeros(q0.size)
    dq_arg = dq if level == "acceleration" else None
    reset(q, dq_arg, None, p)
    clock = time.perf_counter_ns
    t = np.empty(steps)
    for i in range(steps):
        t0 = clock()
        u = step(actions[i], q, dq_arg, None, None, p)
        t[i] = clock() - t0
        if level == "velocity":
            q += DT * u
        else:
            q += DT * dq + 0.5 * DT * DT * u
            dq += DT * u
    return stats(t / 1e3)


def breakdown(layer, q, p, number=2000):
    """Median per-call cost of each line of ``command`` (microseconds), on a fixed state."""
    a = np.full(layer.action_dim, 0.1)
    dq = np.zeros(layer.nq) if layer.level == "acceleration" else None
    layer.command(a, q, dq, None, None, p)
    u = layer._u
    nq = layer.nq
    parts = {
        "command (total)": lambda: layer.command(a, q, dq, None, None, p),
        "map trigger (compiled C)": layer._map.trigger,
        "_copy_state": lambda: layer._copy_state(q, dq, None, None, p),
        "action checks + scaling": lambda: (np.multiply(np.asarray(a, dtype=float).reshape(layer.action_dim),
                                                        layer.action_scale, out=layer._alpha),
                                            np.isfinite(layer._alpha).all()),
        "finiteness of u": lambda: np.isfinite(u).all(),
        "diagnostics": lambda: layer.diagnostics.update(smallest_pivot=layer.outputs["smallest_pivot"][0],
                                                        rank_deficient=bool(layer.outputs["smallest_pivot"][0] < 1e-4)),
        "copy basis N": lambda: layer._N_prev.__setitem__(slice(None), layer.outputs["N"]),
        "slack update + copy out": lambda: (u[:nq].copy(), layer._s.__iadd__(layer.dt * u[nq:])),
    }
    return {name: percall(fn, number)["median_us"] for name, fn in parts.items()}


def profile(layer, q, p, steps=3000):
    """cProfile of ``steps`` commands: where the Python time goes, as text (top 12 by own time)."""
    import cProfile
    import io
    import pstats
    a = np.full(layer.action_dim, 0.1)
    dq = np.zeros(layer.nq) if layer.level == "acceleration" else None
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(steps):
        layer.command(a, q, dq, None, None, p)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(12)
    return s.getvalue()


def main(argv=None):
    ap = parser(__doc__, 5000)
    ap.add_argument("--levels", default="velocity,acceleration")
    ap.add_argument("--qp", default="osqp,daqp", help="QP backends for the layer in mode='qp' (velocity level)")
    ap.add_argument("--profile", action="store_true", help="print a cProfile of the arm's command")
    args = ap.parse_args(argv)
    steps = 200 if args.quick else args.steps
    qp_solvers = [s for s in args.qp.split(",") if s]
    results = {}
    for sysname, (m, q0, p) in systems().items():
        for level in args.levels.split(","):
            key = f"{sysname}/{level}"
            timing, check, layers = run_level(m, q0, p, level, steps, qp_solvers)
            speedup = timing["reference"]["median_us"] / timing["layer"]["median_us"]
            ratio = timing["layer"]["median_us"] / timing["layer_euler"]["median_us"]
            map_name = f"{level}_map"
            fns = m.functions
            entry = {"rows": m.n_rows, "joints": m.nq, "tangent_dim": m.tangent_dim, "steps": steps,
                     "timing": timing, "check": check, "speedup_vs_reference": speedup,
                     "speedup_vs_reference_p99": timing["reference"]["p99_us"] / timing["layer"]["p99_us"],
                     "discrete_over_euler": ratio, "discrete_target_met": bool(ratio <= TARGET_DISCRETE_RATIO),
                     "instructions": {"euler": fns[map_name].n_instructions(),
                                      "discrete": fns[f"discrete_{map_name}"].n_instructions()}}
            if level == "velocity":
                entry["target_median_us"] = TARGETS_US[sysname]
                entry["target_met"] = bool(timing["layer"]["median_us"] <= TARGETS_US[sysname]
                                           and speedup >= TARGET_SPEEDUP)
            # Each on its own (no neighbour evicting its caches): the figure the targets are about.
            main_layer = layers["layer"]
            timing["layer_alone"] = alone(main_layer.command, main_layer.reset, q0, p, level, steps, m.tangent_dim)
            ref = ReferenceStep(m, DT, level, velocity_limit=V_MAX,
                                acceleration_limit=A_MAX if level == "acceleration" else np.inf,
                                action_scale=float(main_layer.action_scale[0]))
            timing["reference_alone"] = alone(ref.command, ref.reset, q0, p, level, max(steps // 5, 50), m.tangent_dim)
            entry["speedup_alone"] = timing["reference_alone"]["median_us"] / timing["layer_alone"]["median_us"]
            if level == "velocity":
                entry["target_met_alone"] = bool(timing["layer_alone"]["median_us"] <= TARGETS_US[sysname]
                                                 and entry["speedup_alone"] >= TARGET_SPEEDUP)
            entry["breakdown_us"] = breakdown(layers["layer"], q0.copy(), p, number=200 if args.quick else 2000)
            results[key] = entry
            print(f"--- {key}: {m.nq} joints, {m.n_rows} rows, {steps} steps (interleaved) ---")
            base = timing["layer"]["median_us"]
            for name, s in timing.items():
                print(fmt(name, s, f"x{s['median_us'] / base:6.2f} of layer"))
            print(f"discrete / euler map: {ratio:.2f}x (median, target <= {TARGET_DISCRETE_RATIO}); instructions "
                  f"{entry['instructions']['discrete']} vs {entry['instructions']['euler']}")
            print(f"reference / layer: {speedup:.1f}x (median), {entry['speedup_vs_reference_p99']:.1f}x (p99) interleaved, "
                  f"{entry['speedup_alone']:.1f}x (median) each alone; "
                  f"agreement: projector {check['max_projector_error']:.1e}, command {check['max_command_error']:.1e}"
                  + (f", QP backends {check['max_qp_backend_disagreement']:.1e}" if level == "velocity" else ""))
            print("breakdown (median per call, us): " + ", ".join(f"{k} {v:.2f}" for k, v in entry["breakdown_us"].items()))
            if args.profile and sysname == "arm7":
                print(profile(layers["layer"], q0.copy(), p))
    write_json("layer_latency", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
