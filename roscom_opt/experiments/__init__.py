"""Experiments of the paper (Sec. V): training, evaluation metrics, learning curves.

- :class:`TrainConfig`: Table I (circle) / Table II (air hockey) hyper-parameters.
- :func:`train`, :func:`evaluate_run`, :func:`run_demo`: run folders under ``runs/``.
- :data:`ALGORITHMS` / :func:`register_algorithm`, :data:`ENVIRONMENTS`: pluggable by name.
- :func:`episode_metrics`, :func:`aggregate`: J, R, c_avg, c_max, violation rate.
- :func:`plot_runs`: learning-curve PNG.

The command line is ``roscom`` (:mod:`roscom_opt.cli`).
"""
from .config import TABLE_DEFAULTS, TrainConfig
from .metrics import EPOCH_COLUMNS, aggregate, episode_metrics, evaluate_model, read_metrics, step_violation
from .registry import ALGORITHMS, ENVIRONMENTS, AlgorithmSpec, EnvSpec, register_algorithm
from . import baselines  # noqa: F401  (registers ppo-lag, cpo, pcpo)
from .plots import plot_runs
from .training import TrainResult, train
from .evaluation import evaluate_run, load_run
from .demo import DEMO_TOTAL_STEPS, run_demo

__all__ = [
    "ALGORITHMS", "DEMO_TOTAL_STEPS", "ENVIRONMENTS", "EPOCH_COLUMNS", "TABLE_DEFAULTS", "AlgorithmSpec", "EnvSpec",
    "TrainConfig", "TrainResult", "aggregate", "episode_metrics", "evaluate_model", "evaluate_run", "load_run",
    "plot_runs", "read_metrics", "register_algorithm", "run_demo", "step_violation", "train",
]
