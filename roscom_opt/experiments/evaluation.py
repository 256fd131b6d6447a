"""Evaluating a trained policy: deterministic episodes on a fresh env, and a run folder's model.

Loading ``model.zip`` unpickles it, which executes code: :func:`load_run` loads only from the
run folder it is handed, never from a path read out of a file.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from .config import TrainConfig
from .files import write_json
from .metrics import evaluate_model
from .registry import algorithm_spec, env_spec
from .video import check_video_path, record_video


def evaluate_config(model, config: TrainConfig, episodes: int, seed: int | None = None,
                    violation_names=None) -> dict[str, Any]:
    """Deterministic evaluation on a fresh env seeded with ``seed`` (default: the config's eval seed).

    A fresh env means, with ``noise="online"``, a fresh noise estimator that starts from the declared
    prior: the evaluation does not inherit what the training env estimated.
    """
    env = algorithm_spec(config.algo).make_env(config)
    try:
        if violation_names is None:
            violation_names = env_spec(config.env).violation_names
        return evaluate_model(model, env, episodes, config.gamma,
                              seed=config.evaluation_seed if seed is None else seed,
                              violation_names=violation_names)
    finally:
        env.close()


def load_run(run_dir: str | Path):
    """``(config, model)`` of a finished run folder. Loading ``model.zip`` unpickles it, which
    executes code: only load run folders you trust."""
    run_dir = Path(run_dir)
    for name in ("config.json", "model.zip"):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(f"{run_dir} is not a run folder: {name} is missing")
    config = TrainConfig.from_run_file(run_dir / "config.json")
    return config, algorithm_spec(config.algo).load_model(run_dir / "model.zip", config)


def evaluate_run(run_dir: str | Path, episodes: int | None = None, seed: int | None = None,
                 write: bool = True, video: str | Path | None = None, video_episodes: int = 1) -> dict[str, Any]:
    """Load a run's model, evaluate it deterministically and write ``evaluation.json``.

    With the default episodes and seed this repeats the final evaluation of ``summary.json``.
    ``video`` (a ``.gif`` or ``.mp4`` path) also renders the first ``video_episodes`` of those
    episodes (:func:`~roscom_opt.experiments.video.record_video`).
    """
    run_dir = Path(run_dir)
    if video is not None:
        video = check_video_path(video)  # before the rollouts, not after them
    config, model = load_run(run_dir)
    import torch

    torch.set_num_threads(config.torch_threads)
    started = time.perf_counter()
    result = evaluate_config(model, config, episodes or config.eval_episodes, seed=seed)
    result = {"env": config.env, "algo": config.algo, "seed": config.seed,
              "eval_seed": config.evaluation_seed if seed is None else seed, **result,
              "wall_time_s": time.perf_counter() - started}
    if video is not None:
        result["video"] = str(record_video(model, config, video, video_episodes, seed=seed))
    if write:
        write_json(run_dir / "evaluation.json", result)
    return result


def format_summary(summary: dict[str, Any]) -> str:
    keys = ("J", "R", "c_avg", "c_max", "violation_rate", "episode_length", "train_c_avg", "env_steps", "wall_time_s")
    parts = []
    for key in keys:
        if key in summary:
            value = summary[key]
            parts.append(f"{key} {value:.4g}" if isinstance(value, float) else f"{key} {value}")
    head = f"{summary.get('algo', '?')} on {summary.get('env', '?')}: "
    return head + "  ".join(parts)


__all__ = ["evaluate_config", "evaluate_run", "format_summary", "load_run"]
