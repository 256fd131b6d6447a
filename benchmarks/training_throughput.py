"""SB3 PPO environment steps per second on the circle, with the safety wrapper and without.

The project's own training pieces (``roscom_opt.experiments.registry``): ``"ppo"`` (the bare task,
its actions rescaled to [-1, 1]) and ``"roscom-ppo"`` (``make_safe_env``: ROSCOM, CVaR, the
null-space layer), with Table I's PPO settings (``n_steps`` 500, batch 64, 10 epochs, a 32x32
MLP, one torch thread, CPU). Each run learns ``--steps`` environment steps; runs alternate bare,
wrapped, bare, wrapped ... ``--repeats`` times each. Reported per configuration (median over
repeats): steps per second of the whole ``learn`` call, and of the rollout phase alone
(collection, where the wrapper's cost lives; the PPO update is the same for both), with the
ratios wrapped / bare, both per wall-clock second and per CPU second of this process
(``time.process_time``). A run lasts seconds, and the load of a shared machine changes over
seconds, so the wall-clock ratio can swing either way; the CPU-time ratio does not count other
processes' time and is the one to read.

    python benchmarks/training_throughput.py [--steps 4000] [--repeats 3] [--quick]
"""
from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _common import parser, write_json  # noqa: E402


def one_run(algo: str, steps: int, n_steps: int, seed: int = 0) -> dict:
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from roscom_opt.experiments.config import TrainConfig
    from roscom_opt.experiments.registry import algorithm_spec

    config = TrainConfig.for_env("circle", algo=algo, seed=seed, n_steps=n_steps, total_steps=steps)
    torch.set_num_threads(config.torch_threads)
    spec = algorithm_spec(algo)
    env = spec.make_env(config)
    vec = DummyVecEnv([lambda: Monitor(env)])
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*truncated mini-batch.*")
        model = spec.make_model(vec, config)

    class Phases(BaseCallback):
        def __init__(self):
            super().__init__()
            self.rollout = self.rollout_cpu = 0.0
            self._t0 = self._c0 = None

        def _on_rollout_start(self):
            self._t0, self._c0 = time.perf_counter(), time.process_time()

        def _on_rollout_end(self):
            self.rollout += time.perf_counter() - self._t0
            self.rollout_cpu += time.process_time() - self._c0

        def _on_step(self):
            return True

    cb = Phases()
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps, callback=cb)
    total, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = int(model.num_timesteps)
    vec.close()
    return {"env_steps": n, "learn_s": total, "rollout_s": cb.rollout, "learn_cpu_s": cpu,
            "rollout_cpu_s": cb.rollout_cpu, "steps_per_s": n / total, "rollout_steps_per_s": n / cb.rollout,
            "steps_per_cpu_s": n / cpu, "rollout_steps_per_cpu_s": n / cb.rollout_cpu}


def main(argv=None):
    ap = parser(__doc__, 4000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--n-steps", type=int, default=500, help="PPO rollout length (Table I: 500)")
    args = ap.parse_args(argv)
    steps = 128 if args.quick else args.steps
    n_steps = 64 if args.quick else args.n_steps
    repeats = 1 if args.quick else args.repeats
    runs = {"ppo": [], "roscom-ppo": []}
    for r in range(repeats):
        for algo in runs:
            runs[algo].append(one_run(algo, steps, n_steps, seed=r))
            last = runs[algo][-1]
            print(f"  {algo:11s} repeat {r}: {last['steps_per_s']:7.0f} steps/s overall, "
                  f"{last['rollout_steps_per_s']:7.0f} steps/s in rollouts (wall); per CPU second: "
                  f"{last['steps_per_cpu_s']:7.0f} overall, {last['rollout_steps_per_cpu_s']:7.0f} in rollouts")
    results = {"env": "circle", "steps_per_run": steps, "n_steps": n_steps, "repeats": repeats, "runs": runs}
    keys = ("steps_per_s", "rollout_steps_per_s", "steps_per_cpu_s", "rollout_steps_per_cpu_s")
    for algo, rs in runs.items():
        results[algo] = {k: float(np.median([r[k] for r in rs])) for k in keys}
    w, b = results["roscom-ppo"], results["ppo"]
    results["ratio_wrapped_over_bare"] = w["steps_per_s"] / b["steps_per_s"]
    results["ratio_rollout_wrapped_over_bare"] = w["rollout_steps_per_s"] / b["rollout_steps_per_s"]
    results["ratio_cpu_wrapped_over_bare"] = w["steps_per_cpu_s"] / b["steps_per_cpu_s"]
    results["ratio_cpu_rollout_wrapped_over_bare"] = w["rollout_steps_per_cpu_s"] / b["rollout_steps_per_cpu_s"]
    print(f"PPO on the circle, {steps} steps x {repeats} (median): bare {b['steps_per_s']:.0f} steps/s, "
          f"wrapped {w['steps_per_s']:.0f} steps/s (wall), ratio {results['ratio_wrapped_over_bare']:.2f}, "
          f"rollouts only {results['ratio_rollout_wrapped_over_bare']:.2f}; per CPU second: bare "
          f"{b['steps_per_cpu_s']:.0f}, wrapped {w['steps_per_cpu_s']:.0f}, ratio {results['ratio_cpu_wrapped_over_bare']:.2f}, "
          f"rollouts only {results['ratio_cpu_rollout_wrapped_over_bare']:.2f}")
    write_json("training_throughput", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
