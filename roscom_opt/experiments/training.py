"""Train, evaluate and compare agents on the paper's tasks.

Two registries make the pieces pluggable by name:

- :data:`ENVIRONMENTS`: ``"circle"`` (``roscom/CircularMotion-v0``, Table I) and
  ``"air_hockey"`` (``roscom/AirHockeyHit-v0``, Table II; usable once
  ``roscom_envs.air_hockey`` exists).
- :data:`ALGORITHMS`: ``"roscom-ppo"`` (PPO in the tangent space of the
  CVaR/VaR-tightened manifold), ``"atacom-ppo"`` (PPO on the untightened
  manifold fed the noisy measurement) and ``"ppo"`` (PPO on the bare task).
  CMDP baselines (``cpo``, ``pcpo``, ``ppo-lag``) plug in through
  :func:`register_algorithm` with an :class:`AlgorithmSpec`: how to build the env
  the agent acts in, the model, and how to load a saved model.

The bare ``ppo`` baseline acts on the task's native action box (the circle's
accelerations in [-10, 10] m/s^2); it is wrapped in gymnasium's ``RescaleAction``
to [-1, 1] so that PPO's unit-variance Gaussian policy is well scaled, as the safe
wrappers' action spaces already are.

A run folder (default ``runs/<env>/<algo>/seed<k>/``) receives ``config.json``,
``metrics.csv`` (one row per epoch, flushed as it goes), ``model.zip`` (written
atomically), ``summary.json`` and ``learning_curve.png``.
"""
from __future__ import annotations

import importlib.util
import json
import math
import os
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from ..errors import InvalidParameterError
from .config import TrainConfig
from .metrics import EVAL_KEYS, EpochMetricsCallback, MetricsWriter, aggregate, evaluate_model, inequality_names

ARTIFACTS = ("model.zip", "metrics.csv", "summary.json", "config.json", "learning_curve.png", "evaluation.json")


# -- environments ---------------------------------------------------------------------

@dataclass(frozen=True)
class EnvSpec:
    """A task by short name: its gymnasium id, and which ``info["constraints"]`` entries count as
    violations (None: the task's inequality constraints, read from its ``constraint_set()``)."""

    name: str
    env_id: str
    violation_names: tuple[str, ...] | None = None
    description: str = ""


ENVIRONMENTS: dict[str, EnvSpec] = {
    "circle": EnvSpec("circle", "roscom/CircularMotion-v0", ("floor",),
                      "point mass on a noisy circle above a noisy floor (Table I)"),
    "air_hockey": EnvSpec("air_hockey", "roscom/AirHockeyHit-v0", None,
                          "hit the puck without touching the noisy table surface (Table II)"),
}


def make_task(config: TrainConfig) -> gym.Env:
    """The bare task of ``config.env`` (``gym.make`` of its id with ``config.env_kwargs``)."""
    spec = env_spec(config.env)
    import roscom_envs  # noqa: F401  (registers the ids)

    try:
        return gym.make(spec.env_id, **config.env_kwargs)
    except (ModuleNotFoundError, ImportError, AttributeError, gym.error.Error) as exc:
        raise InvalidParameterError(f"environment {config.env!r} ({spec.env_id}) cannot be built: {exc}") from exc


def env_spec(name: str) -> EnvSpec:
    try:
        return ENVIRONMENTS[name]
    except KeyError:
        raise InvalidParameterError(f"unknown env {name!r}; choose one of {sorted(ENVIRONMENTS)}") from None


# -- algorithms -------------------------------------------------------------------------

@dataclass(frozen=True)
class AlgorithmSpec:
    """How to run one algorithm.

    ``make_env(config)``: the single (non-vectorised) env the agent acts in, also used for evaluation.
    ``make_model(vec_env, config)``: an untrained model with SB3's ``learn``/``predict``/``save``.
    ``load_model(path, config)``: a saved model, with ``predict``.
    """

    name: str
    make_env: Callable[[TrainConfig], gym.Env]
    make_model: Callable[[Any, TrainConfig], Any]
    load_model: Callable[[Path, TrainConfig], Any]
    description: str = ""


ALGORITHMS: dict[str, AlgorithmSpec] = {}


def register_algorithm(spec: AlgorithmSpec, overwrite: bool = False) -> AlgorithmSpec:
    """Add an algorithm (e.g. ``cpo``, ``pcpo``, ``ppo-lag``) to :data:`ALGORITHMS` and the CLI."""
    if spec.name in ALGORITHMS and not overwrite:
        raise InvalidParameterError(f"algorithm {spec.name!r} is already registered")
    ALGORITHMS[spec.name] = spec
    return spec


def algorithm_spec(name: str) -> AlgorithmSpec:
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise InvalidParameterError(f"unknown algo {name!r}; choose one of {sorted(ALGORITHMS)}") from None


def make_safe_task(method: str) -> Callable[[TrainConfig], gym.Env]:
    """``make_safe_env`` around the task, with the config's eta, risk, noise and layer mode."""

    def build(config: TrainConfig) -> gym.Env:
        from ..wrappers import make_safe_env

        return make_safe_env(make_task(config), method=method, risk=config.risk, eta=config.eta,
                             noise=config.noise, mode=config.mode)

    return build


def make_bare_task(config: TrainConfig) -> gym.Env:
    """The task with its native action box rescaled to [-1, 1] (no safety layer)."""
    env = make_task(config)
    shape = env.action_space.shape
    return gym.wrappers.RescaleAction(env, np.full(shape, -1.0, np.float32), np.full(shape, 1.0, np.float32))


def ppo_kwargs(config: TrainConfig) -> dict[str, Any]:
    """SB3 ``PPO`` keyword arguments from the config (Tables I/II)."""
    import torch

    if config.actor_lr != config.critic_lr:
        raise InvalidParameterError(
            f"SB3 PPO trains actor and critic with one optimizer: actor_lr ({config.actor_lr}) and "
            f"critic_lr ({config.critic_lr}) must be equal")
    activation = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}[config.activation]
    return dict(
        learning_rate=config.actor_lr, n_steps=config.n_steps, batch_size=config.batch_size,
        n_epochs=config.ppo_epochs, gamma=config.gamma, gae_lambda=config.gae_lambda,
        clip_range=config.clip_range, seed=config.seed, device=config.device, verbose=0,
        policy_kwargs=dict(net_arch=dict(pi=list(config.net_arch), vf=list(config.net_arch)),
                           activation_fn=activation),
    )


def make_ppo(vec_env, config: TrainConfig):
    from stable_baselines3 import PPO

    with warnings.catch_warnings():
        # Tables I/II pair n_steps 500/3000 with batch size 64: the last mini-batch is short, by design.
        warnings.filterwarnings("ignore", message=".*truncated mini-batch.*")
        return PPO("MlpPolicy", vec_env, **ppo_kwargs(config))


def load_ppo(path: Path, config: TrainConfig):
    from stable_baselines3 import PPO

    return PPO.load(str(path), device=config.device)


register_algorithm(AlgorithmSpec("roscom-ppo", make_safe_task("roscom"), make_ppo, load_ppo,
                                 "PPO on the risk-tightened stochastic constraint manifold (ROSCOM)"))
register_algorithm(AlgorithmSpec("atacom-ppo", make_safe_task("atacom"), make_ppo, load_ppo,
                                 "PPO on the untightened manifold, fed the noisy measurement (ATACOM)"))
register_algorithm(AlgorithmSpec("ppo", make_bare_task, make_ppo, load_ppo,
                                 "PPO on the bare task, actions rescaled to [-1, 1] (no safety layer)"))


# -- runs ---------------------------------------------------------------------------------

def default_run_dir(config: TrainConfig, root: str | Path = "runs") -> Path:
    return Path(root) / config.env / config.algo / f"seed{config.seed}"


@dataclass
class TrainResult:
    run_dir: Path
    summary: dict[str, Any]
    rows: list[dict] = field(default_factory=list)
    model: Any = None


def progress_bar_available() -> bool:
    """SB3's progress bar needs both tqdm and rich."""
    return all(importlib.util.find_spec(m) is not None for m in ("tqdm", "rich"))


def _log_stdout(message: str) -> None:
    print(message, flush=True)


def train(config: TrainConfig, run_dir: str | Path | None = None, *, progress: bool | None = None,
          overwrite: bool = False, plot: bool = True, log: Callable[[str], None] | None = _log_stdout) -> TrainResult:
    """Train ``config.algo`` on ``config.env``; write the run folder; return the summary.

    ``progress``: SB3's progress bar (None: when tqdm and rich are importable). Each epoch also
    logs one line through ``log`` (None: silent). ``overwrite``: replace an existing run's files.
    An interrupt (Ctrl-C) keeps the rows written so far, saves the model reached and writes a
    summary with ``"status": "interrupted"`` before re-raising.
    """
    spec = env_spec(config.env)
    algo = algorithm_spec(config.algo)
    run_dir = Path(run_dir) if run_dir is not None else default_run_dir(config)
    existing = [name for name in ARTIFACTS if (run_dir / name).exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{run_dir} already holds a run ({', '.join(existing)}); "
                              f"pass overwrite=True (--overwrite) or choose another run folder")

    import torch
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    torch.set_num_threads(config.torch_threads)
    started = time.perf_counter()
    # Build everything before touching the run folder: a task that cannot be built leaves no trace.
    train_env = algo.make_env(config)
    violation_names = spec.violation_names if spec.violation_names is not None else inequality_names(train_env)
    vec_env = DummyVecEnv([lambda: Monitor(train_env)])
    model = algo.make_model(vec_env, config)
    run_dir.mkdir(parents=True, exist_ok=True)
    for name in existing:
        (run_dir / name).unlink()
    write_json(run_dir / "config.json", config.to_dict())
    if progress is None:
        progress = progress_bar_available()
    if log is not None:
        log(f"training {config.algo} on {config.env} (seed {config.seed}): {config.n_rollouts} epochs x "
            f"{config.n_steps} steps -> {run_dir}")

    status = "completed"
    with MetricsWriter(run_dir / "metrics.csv") as writer:
        callback = EpochMetricsCallback(writer, lambda: algo.make_env(config), config.gamma,
                                        config.epoch_eval_episodes, config.evaluation_seed, violation_names,
                                        config.n_rollouts, log=log)
        try:
            model.learn(total_timesteps=config.total_timesteps, callback=callback, progress_bar=bool(progress))
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        except Exception as exc:
            status = f"failed: {type(exc).__name__}: {exc}"
            raise
        finally:
            train_time = time.perf_counter() - started
            save_model_atomic(model, run_dir / "model.zip")
            vec_env.close()
            summary: dict[str, Any] = {
                "status": status, "env": config.env, "algo": config.algo, "seed": config.seed,
                "epochs": callback.epoch, "env_steps": int(model.num_timesteps), "train_time_s": train_time,
            }
            if status != "completed":
                summary["wall_time_s"] = train_time
                write_json(run_dir / "summary.json", summary)

    final = evaluate_config(model, config, config.eval_episodes, violation_names=violation_names)
    train_all = aggregate(callback.train_episodes)
    summary.update(final)
    summary.update({f"train_{k}": train_all[k] for k in ("c_avg", "c_max", "violation_rate", "R", "episodes")})
    summary["wall_time_s"] = time.perf_counter() - started
    summary["eval_seed"] = config.evaluation_seed
    summary["versions"] = _versions()
    write_json(run_dir / "summary.json", summary)
    if plot:
        from .plots import plot_runs

        plot_runs([run_dir], run_dir / "learning_curve.png", title=f"{config.algo} on {config.env}")
    if log is not None:
        log(format_summary(summary))
    return TrainResult(run_dir, summary, callback.rows, model)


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
    """``(config, model)`` of a finished run folder."""
    run_dir = Path(run_dir)
    for name in ("config.json", "model.zip"):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(f"{run_dir} is not a run folder: {name} is missing")
    config = TrainConfig.from_dict(json.loads((run_dir / "config.json").read_text()))
    return config, algorithm_spec(config.algo).load_model(run_dir / "model.zip", config)


def evaluate_run(run_dir: str | Path, episodes: int | None = None, seed: int | None = None,
                 write: bool = True) -> dict[str, Any]:
    """Load a run's model, evaluate it deterministically and write ``evaluation.json``.

    With the default episodes and seed this repeats the final evaluation of ``summary.json``.
    """
    run_dir = Path(run_dir)
    config, model = load_run(run_dir)
    import torch

    torch.set_num_threads(config.torch_threads)
    started = time.perf_counter()
    result = evaluate_config(model, config, episodes or config.eval_episodes, seed=seed)
    result = {"env": config.env, "algo": config.algo, "seed": config.seed,
              "eval_seed": config.evaluation_seed if seed is None else seed, **result,
              "wall_time_s": time.perf_counter() - started}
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


# -- demo -------------------------------------------------------------------------------

DEMO_ALGORITHMS = ("roscom-ppo", "atacom-ppo")
#: Steps per algorithm of ``roscom demo``: both trainings and evaluations together take about
#: 3-5 minutes on 2 CPU cores (see the README for the measured time).
DEMO_TOTAL_STEPS = 25_000


def run_demo(total_steps: int = DEMO_TOTAL_STEPS, run_root: str | Path = "runs/demo", seed: int = 0,
             progress: bool | None = None, log: Callable[[str], None] | None = _log_stdout) -> dict[str, Any]:
    """Train ROSCOM-PPO and ATACOM-PPO on the circle, evaluate both, draw ``comparison.png``."""
    run_root = Path(run_root)
    started = time.perf_counter()
    results = {}
    for name in DEMO_ALGORITHMS:
        config = TrainConfig.for_env("circle", algo=name, seed=seed, total_steps=total_steps)
        results[name] = train(config, run_root / name, progress=progress, overwrite=True, log=log).summary
    from .plots import plot_runs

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


# -- files ------------------------------------------------------------------------------

def save_model_atomic(model, path: str | Path) -> Path:
    """``model.save`` to a temporary file in the same folder, then ``os.replace`` onto ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}-", suffix=".zip")
    os.close(fd)
    try:
        model.save(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_json(path: str | Path, data: dict) -> Path:
    """Write JSON atomically; non-finite floats become null."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(_finite(data), f, indent=2, sort_keys=False)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _finite(value):
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _versions() -> dict[str, str]:
    import stable_baselines3
    import torch

    from .. import __version__

    return {"roscom_opt": __version__, "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__, "gymnasium": gym.__version__, "python": sys.version.split()[0]}


__all__ = [
    "ALGORITHMS", "ENVIRONMENTS", "AlgorithmSpec", "EnvSpec", "TrainResult", "DEMO_TOTAL_STEPS", "EVAL_KEYS",
    "algorithm_spec", "default_run_dir", "env_spec", "evaluate_config", "evaluate_run", "load_run", "make_task",
    "register_algorithm", "run_demo", "save_model_atomic", "train", "write_json",
]
