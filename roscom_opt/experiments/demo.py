"""``roscom demo``: ROSCOM-PPO against ATACOM-PPO on the circle, trained, evaluated and plotted."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

from .config import TrainConfig
from .files import write_json
from .plots import plot_runs
from .training import log_stdout, train

DEMO_ALGORITHMS = ("roscom-ppo", "atacom-ppo")
#: Steps per algorithm of ``roscom demo``: both trainings and evaluations together take about
#: 3-5 minutes on 2 CPU cores (see the README for the measured time).
DEMO_TOTAL_STEPS = 25_000


def run_demo(total_steps: int = DEMO_TOTAL_STEPS, run_root: str | Path = "runs/demo", seed: int = 0,
             progress: bool | None = None, log: Callable[[str], None] | None = log_stdout) -> dict[str, Any]:
    """Train ROSCOM-PPO and ATACOM-PPO on the circle, evaluate both, draw ``comparison.png``."""
    run_root = Path(run_root)
    started = time.perf_counter()
    results = {}
    for name in DEMO_ALGORITHMS:
        config = TrainConfig.for_env("circle", algo=name, seed=seed, total_steps=total_steps)
        results[name] = train(config, run_root / name, progress=progress, overwrite=True, log=log).summary
    out = run_root / "comparison.png"
    plot_runs([run_root / name for name in DEMO_ALGORITHMS], out,
              title=f"ROSCOM-PPO vs ATACOM-PPO on the circle ({total_steps} steps, seed {seed})")
    comparison = {
        "total_steps": total_steps, "seed": seed, "wall_time_s": time.perf_counter() - started,
        "plot": str(out),
        "runs": {name: {k: s[k] for k in ("J", "R", "c_avg", "c_max", "violation_rate", "train_c_avg",
                                          "train_violation_rate", "env_steps", "wall_time_s")}
                 for name, s in results.items()},
    }
    write_json(run_root / "comparison.json", comparison)
    if log is not None:
        log(format_comparison(comparison))
    return comparison


def format_comparison(comparison: dict[str, Any]) -> str:
    cols = ("J", "c_avg", "c_max", "violation_rate", "train_c_avg", "wall_time_s")
    lines = [f"{'algo':<12}" + "".join(f"{c:>16}" for c in cols)]
    for name, s in comparison["runs"].items():
        lines.append(f"{name:<12}" + "".join(f"{s[c]:>16.4g}" for c in cols))
    lines.append(f"total {comparison['wall_time_s']:.1f}s; plot: {comparison['plot']}")
    return "\n".join(lines)


__all__ = ["DEMO_ALGORITHMS", "DEMO_TOTAL_STEPS", "format_comparison", "run_demo"]
