"""Two per-epoch costs of training beside learning itself: building the evaluation env, and SB3 copying infos.

``EpochMetricsCallback`` builds a fresh env with its safety layer for every per-epoch evaluation,
and SB3's ``DummyVecEnv`` deep-copies every step's ``info``, which holds the wrapper's
``info["safety"]`` diagnostics. This measures both, so that the savings proposed for them can be
sized (BENCHMARKS.md section 7):

- ``build``: seconds to build each algorithm's env for a task and reset it, as the callback does,
  median over ``--repeats``;
- ``info_copy``: a random-action rollout of ``--steps`` steps through the safe env; per step, the
  wrapped step itself and ``copy.deepcopy`` of its info, whole and without ``info["safety"]``.

    python benchmarks/epoch_overheads.py [--steps 2000] [--repeats 5] [--envs air_hockey,circle] [--quick]
"""
from __future__ import annotations

import copy
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _common import fmt, parser, stats, write_json  # noqa: E402

ALGOS = ("roscom-ppo", "atacom-ppo", "cpo")


def build_times(env: str, repeats: int) -> dict:
    from roscom_opt.experiments.config import TrainConfig
    from roscom_opt.experiments.registry import algorithm_spec

    out = {}
    for algo in ALGOS:
        config = TrainConfig.for_env(env, algo=algo, seed=0)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            task = algorithm_spec(algo).make_env(config)
            task.reset(seed=config.evaluation_seed)
            times.append(time.perf_counter() - start)
            task.close()
        out[algo] = {"median_s": float(np.median(times)), "min_s": float(np.min(times)), "n": repeats}
    return out


def info_copy(env: str, steps: int, seed: int = 0) -> dict:
    from roscom_opt.experiments.config import TrainConfig
    from roscom_opt.experiments.registry import algorithm_spec

    config = TrainConfig.for_env(env, algo="roscom-ppo", seed=seed)
    task = algorithm_spec("roscom-ppo").make_env(config)
    task.action_space.seed(seed)
    task.reset(seed=seed)
    step_us, whole_us, bare_us = np.empty(steps), np.empty(steps), np.empty(steps)
    clock = time.perf_counter_ns
    try:
        for i in range(steps):
            action = task.action_space.sample()
            t0 = clock()
            _, _, terminated, truncated, info = task.step(action)
            t1 = clock()
            copy.deepcopy(info)
            t2 = clock()
            copy.deepcopy({k: v for k, v in info.items() if k != "safety"})
            t3 = clock()
            step_us[i], whole_us[i], bare_us[i] = (t1 - t0) / 1e3, (t2 - t1) / 1e3, (t3 - t2) / 1e3
            if terminated or truncated:
                task.reset()
    finally:
        task.close()
    step, whole, bare = stats(step_us), stats(whole_us), stats(bare_us)
    return {"wrapped_step": step, "deepcopy_info": whole, "deepcopy_info_without_safety": bare,
            "safety_share_of_step": float((np.mean(whole_us) - np.mean(bare_us)) / np.mean(step_us)),
            "copy_share_of_step": float(np.mean(whole_us) / np.mean(step_us))}


def main(argv=None):
    ap = parser(__doc__, 2000)
    ap.add_argument("--repeats", type=int, default=5, help="env builds per algorithm (default 5)")
    ap.add_argument("--envs", default="air_hockey,circle")
    args = ap.parse_args(argv)
    steps, repeats = (100, 2) if args.quick else (args.steps, args.repeats)
    results = {}
    for env in args.envs.split(","):
        res = {"build": build_times(env, repeats), "info_copy": info_copy(env, steps)}
        results[env] = res
        print(f"--- {env}: building the evaluation env and resetting it, median of {repeats} ---")
        for algo, b in res["build"].items():
            print(f"{algo:34s} {b['median_s']:.3f} s (min {b['min_s']:.3f} s)")
        c = res["info_copy"]
        print(f"--- {env}: {steps} random-action steps of roscom-ppo's env ---")
        print(fmt("wrapped step", c["wrapped_step"]))
        print(fmt("deepcopy(info)", c["deepcopy_info"]))
        print(fmt("deepcopy(info without safety)", c["deepcopy_info_without_safety"]))
        print(f"copying the info: {100 * c['copy_share_of_step']:.1f}% of a wrapped step (mean); its safety "
              f"diagnostics: {100 * c['safety_share_of_step']:.1f}%")
    write_json("epoch_overheads", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
