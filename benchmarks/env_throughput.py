"""Environment steps per second, bare and behind the safety wrapper, on the circle and air hockey.

``bare``: ``gym.make(id)`` stepped with random native actions. ``wrapped``:
``roscom_opt.wrappers.make_safe_env(id)`` (ROSCOM, CVaR, the null-space layer) stepped with
random tangent actions. ``bare_replay``: a bare task with the same seed stepped with the command
the wrapper has just sent: the same trajectory, so the difference to ``wrapped`` is the
wrapper and its layer alone (random native actions drive the simulator elsewhere, e.g. into
contacts, at a different cost). The three are interleaved step by step, in rotating order, so
that load on a shared machine hits all alike; episode resets happen between timed steps and are
reported apart. Throughput is steps per second of stepping time (1e6 / mean step in us); the ratio
wrapped / bare is what the wrapper keeps of the bare task's speed. A task whose module is
missing (``roscom/AirHockeyHit-v0`` until ``envs/air_hockey.py`` exists) is skipped with a note.

    python benchmarks/env_throughput.py [--steps 10000] [--quick] [--envs roscom/CircularMotion-v0,roscom/AirHockeyHit-v0]
                                        [--polar-iterations 6 --out results/benchmarks/env_throughput_polar6.json]
"""
from __future__ import annotations

import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _common import fmt, parser, stats, write_json  # noqa: E402

ENVS = ("roscom/CircularMotion-v0", "roscom/AirHockeyHit-v0")
TARGET_RATIO = {"roscom/AirHockeyHit-v0": 0.8}


def build(env_id):
    import gymnasium as gym
    import roscom_envs  # noqa: F401  (registers the ids)
    from roscom_opt.wrappers import make_safe_env
    bare = gym.make(env_id)
    wrapped = make_safe_env(env_id)
    return bare, wrapped


def _instrument(layer):
    """Time every ``layer.command`` the wrapper makes, and note whether it re-initialised the basis."""
    clock = time.perf_counter_ns
    command = layer.command
    log = {"us": [], "reset": []}

    def timed(*args, **kwargs):
        before = layer.diagnostics["basis_resets"]
        t0 = clock()
        out = command(*args, **kwargs)
        log["us"].append((clock() - t0) / 1e3)
        log["reset"].append(layer.diagnostics["basis_resets"] != before)
        return out

    layer.command = timed  # an instance attribute: this process only
    return log


def _record_commands(wrapped):
    """Keep every command the wrapper sends to the task (to replay them on a bare copy)."""
    inner = wrapped.env
    step = inner.step
    sent = []

    def recording(action):
        sent.append(action)
        return step(action)

    inner.step = recording  # an instance attribute: this process only
    return sent


def measure(env_id, steps, seed=0):
    import gymnasium as gym
    bare, wrapped = build(env_id)
    replay = gym.make(env_id)
    layer_log = _instrument(wrapped.layer)
    sent = _record_commands(wrapped)
    envs = {"bare": bare, "wrapped": wrapped, "bare_replay": replay}
    times = {k: [] for k in envs}
    resets = {k: [] for k in envs}
    clock = time.perf_counter_ns
    for k, env in envs.items():
        env.reset(seed=seed)
        env.action_space.seed(seed)
    rng_actions = {k: [envs[k].action_space.sample() for _ in range(steps)] for k in ("bare", "wrapped")}
    # Step-level interleaving, rotating who goes first; the replay always right after the wrapped step
    # whose command it repeats.
    orders = (("bare", "wrapped", "bare_replay"), ("wrapped", "bare_replay", "bare"), ("wrapped", "bare", "bare_replay"))
    for i in range(steps):
        for k in orders[i % 3]:
            env = envs[k]
            a = sent[-1] if k == "bare_replay" else rng_actions[k][i]
            t0 = clock()
            _, _, terminated, truncated, _ = env.step(a)
            times[k].append(clock() - t0)
            if terminated or truncated:
                t0 = clock()
                env.reset()
                resets[k].append(clock() - t0)
    out = {}
    for k in envs:
        s = stats(np.array(times[k]) / 1e3)
        s["steps_per_s"] = 1e6 / s["mean_us"]
        s["resets"] = len(resets[k])
        s["reset_median_us"] = float(np.median(resets[k]) / 1e3) if resets[k] else None
        out[k] = s
    layer = wrapped.layer
    lt, lr = np.array(layer_log["us"]), np.array(layer_log["reset"], dtype=bool)
    wt = np.array(times["wrapped"]) / 1e3
    if lt.size == wt.size:  # every timed wrapped step made one command (resets make theirs untimed)
        out["layer_command"] = stats(lt)
        out["layer_command"]["share_of_wrapped_time"] = float(lt.sum() / wt.sum())
        out["basis_reset_steps"] = int(lr.sum())
        if lr.any():
            out["layer_command_with_reset"] = stats(lt[lr])
        if (~lr).any():
            out["layer_command_without_reset"] = stats(lt[~lr])
            out["wrapped_steps_without_reset"] = stats(wt[~lr])
            out["ratio_without_reset_steps"] = float(out["bare"]["mean_us"] / wt[~lr].mean())
        # Wrapped step less its layer.command less the bare task stepping the same commands, step by step.
        rt = np.array(times["bare_replay"]) / 1e3
        out["wrapper_overhead"] = stats(wt - lt - rt) if rt.size == wt.size else None
    out["ratio_wrapped_over_bare"] = out["wrapped"]["steps_per_s"] / out["bare"]["steps_per_s"]
    out["ratio_wrapped_over_bare_replay"] = out["wrapped"]["steps_per_s"] / out["bare_replay"]["steps_per_s"]
    out["ratio_median_step"] = out["bare"]["median_us"] / out["wrapped"]["median_us"]
    out["layer"] = {"level": layer.level, "joints": layer.nq, "rows": layer.manifold.n_rows,
                    "compiled": layer.compiled}
    out["map_after_task_step"] = cold_map(wrapped, 300 if steps > 400 else 50)
    for env in envs.values():
        env.close()
    return out


def cold_map(wrapped, steps):
    """The compiled step's time (one foreign call: the C controller's step, map included) right after a
    task step, caches taken by the simulator, and at once again from the same staged state."""
    layer = wrapped.layer
    clock = time.perf_counter_ns
    cold, warm = [], []
    ptr = layer._pointers
    for _ in range(steps):
        _, _, terminated, truncated, _ = wrapped.step(wrapped.action_space.sample())
        if terminated or truncated:
            wrapped.reset()
            continue
        args = (ptr["alpha"], ptr["q"], ptr["dq"], ptr["x"], ptr["dx"], ptr["p"], ptr["command"])
        t0 = clock()
        layer._c.step(*args)
        cold.append(clock() - t0)
        t0 = clock()
        layer._c.step(*args)
        warm.append(clock() - t0)
    return {"cold": stats(np.array(cold) / 1e3), "warm": stats(np.array(warm) / 1e3)}


def main(argv=None):
    ap = parser(__doc__, 10000)
    ap.add_argument("--envs", default=",".join(ENVS))
    ap.add_argument("--polar-iterations", type=int, default=None,
                    help="build the layer with this many Newton-Schulz iterations (an experiment, this process "
                         "only; default: the library's)")
    args = ap.parse_args(argv)
    steps = 400 if args.quick else args.steps
    results = {}
    if args.polar_iterations is not None:
        from roscom_opt import tangent
        tangent.POLAR_ITERATIONS = args.polar_iterations
        results["polar_iterations"] = args.polar_iterations
    for env_id in args.envs.split(","):
        try:
            res = measure(env_id, steps)
        except Exception as exc:  # a task still being written: report and go on
            results[env_id] = {"skipped": f"{type(exc).__name__}: {exc}"}
            print(f"--- {env_id}: skipped ({type(exc).__name__}: {exc})")
            if not isinstance(exc, (ModuleNotFoundError, ImportError)):
                traceback.print_exc()
            continue
        if env_id in TARGET_RATIO:
            res["target_ratio"] = TARGET_RATIO[env_id]
            res["target_met"] = bool(res["ratio_wrapped_over_bare"] >= TARGET_RATIO[env_id])
        results[env_id] = res
        print(f"--- {env_id}: {steps} steps each, interleaved; layer {res['layer']} ---")
        for k in ("bare", "wrapped", "bare_replay"):
            print(fmt(k, res[k], f"{res[k]['steps_per_s']:9.0f} steps/s"))
        print(f"wrapped / bare throughput: {res['ratio_wrapped_over_bare']:.2f} (random native actions); "
              f"{res['ratio_wrapped_over_bare_replay']:.2f} against the bare task replaying the wrapper's commands")
        if "layer_command" in res:
            lc = res["layer_command"]
            print(fmt("  layer.command inside wrapped", lc, f"{100 * lc['share_of_wrapped_time']:.0f} % of wrapped time"))
            print(f"  steps with an SVD basis reset: {res['basis_reset_steps']} of {res['wrapped']['n']}"
                  + (f"; layer.command median with reset {res['layer_command_with_reset']['median_us']:.0f} us, "
                     f"without {res['layer_command_without_reset']['median_us']:.0f} us"
                     if "layer_command_with_reset" in res and "layer_command_without_reset" in res else ""))
            if "ratio_without_reset_steps" in res:
                print(f"  throughput ratio counting only steps without a reset: {res['ratio_without_reset_steps']:.2f}")
            if res.get("wrapper_overhead"):
                print(fmt("  wrapper's own (wrapped-layer-replay)", res["wrapper_overhead"]))
        mc = res["map_after_task_step"]
        print(f"  compiled map right after a task step: median {mc['cold']['median_us']:.1f} us; at once again: "
              f"{mc['warm']['median_us']:.1f} us ({mc['cold']['median_us'] / mc['warm']['median_us']:.1f}x: the "
              f"simulator's step evicts the map's code and data)")
    write_json("env_throughput", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
