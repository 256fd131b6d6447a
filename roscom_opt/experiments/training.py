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
``metrics.csv`` (one row per epoch, fsync'd as it goes), ``checkpoint.zip`` and
``checkpoint.json`` (the model after every epoch's PPO update, replaced atomically),
``model.zip`` (written atomically), ``summary.json`` and ``learning_curve.png``.
A run stopped by Ctrl-C, SIGTERM or a kill continues with :func:`resume`
(``roscom train --resume RUN_DIR``).

Loading ``model.zip`` or ``checkpoint.zip`` unpickles it, which executes code:
:func:`load_run` and :func:`resume` load only from the run folder they are handed,
never from a path read out of a file.
"""
from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import sys
import tempfile
import threading
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from stable_baselines3.common.callbacks import BaseCallback

from ..errors import CheckpointError, InvalidParameterError, MissingDependencyError
from .config import TrainConfig
from .metrics import EVAL_KEYS, EpochMetricsCallback, MetricsWriter, aggregate, evaluate_model, inequality_names

CHECKPOINT = "checkpoint.zip"
CHECKPOINT_INFO = "checkpoint.json"
ARTIFACTS = ("model.zip", "metrics.csv", "summary.json", "config.json", "learning_curve.png", "evaluation.json",
             CHECKPOINT, CHECKPOINT_INFO)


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

    After every epoch's PPO update the model is checkpointed (``checkpoint.zip``, then
    ``checkpoint.json`` naming its epoch); :func:`resume` continues from there. An interrupt
    (Ctrl-C, or SIGTERM while ``train`` runs in the main thread) keeps the rows and the checkpoint
    written so far, saves the model reached to ``model.zip`` and writes a summary with
    ``"status": "interrupted"`` before re-raising (SIGTERM as :class:`TrainingInterrupted`).
    """
    env_spec(config.env)
    algo = algorithm_spec(config.algo)
    run_dir = Path(run_dir) if run_dir is not None else default_run_dir(config)
    existing = [name for name in ARTIFACTS if (run_dir / name).exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{run_dir} already holds a run ({', '.join(existing)}); "
                              f"pass overwrite=True (--overwrite) or choose another run folder")

    started = _start_clock(config)
    # Build everything before touching the run folder: a task that cannot be built leaves no trace.
    session = _open_session(config)
    model = algo.make_model(session.vec_env, config)
    run_dir.mkdir(parents=True, exist_ok=True)
    for name in existing:
        (run_dir / name).unlink()
    write_json(run_dir / "config.json", config.to_dict())
    if log is not None:
        log(f"training {config.algo} on {config.env} (seed {config.seed}): {config.n_rollouts} epochs x "
            f"{config.n_steps} steps -> {run_dir}")
    writer = MetricsWriter(run_dir / "metrics.csv")
    return _learn(config, run_dir, model, session, writer, None, started, progress, plot, log)


def resume(run_dir: str | Path, *, progress: bool | None = None, plot: bool = True,
           log: Callable[[str], None] | None = _log_stdout) -> TrainResult:
    """Continue the interrupted run of ``run_dir`` from its last checkpoint, up to its total steps.

    Reads ``config.json``, loads ``checkpoint.zip`` (the model after the last complete epoch and
    the epoch counter, training clock and finished training episodes of that moment), drops the
    ``metrics.csv`` rows newer than that epoch (their PPO update was lost), appends to it, and
    trains on with ``num_timesteps`` and the epoch counter continuing. The summary and plot are
    written as for a fresh run; ``summary["resumed_from_epochs"]`` lists where it was resumed.

    Not restored, so a resumed run is not bit-identical to an uninterrupted one: the environment's
    state (the episode running at the checkpoint is dropped, a fresh one starts), the random
    streams (reseeded with ``seed + epoch``, so resuming one checkpoint twice gives the same run),
    an online noise estimator's samples (``noise="online"`` starts from its prior again), and the
    work done after the checkpoint.

    Raises :class:`~roscom_opt.errors.CheckpointError` naming the file when ``checkpoint.zip`` is
    missing, corrupted or truncated, or ``metrics.csv`` does not hold the checkpoint's epochs;
    the folder is left unchanged then. ``FileExistsError`` if the run has already completed.

    Security: ``checkpoint.zip`` is unpickled by SB3, which executes code. Resume only run folders
    you trust; the file is always ``run_dir/checkpoint.zip`` of the folder passed here.
    """
    run_dir = Path(run_dir)
    config = read_run_config(run_dir)
    _refuse_completed(run_dir)
    started = _start_clock(config)
    model, state = load_checkpoint(run_dir, config)
    session = _open_session(config)
    model.set_env(session.vec_env)
    model.set_random_seed(config.seed + state["epoch"])
    # Last, once everything else has loaded: this cuts the rows the checkpoint does not cover.
    writer, rows = MetricsWriter.resume(run_dir / "metrics.csv", state["epoch"])
    if log is not None:
        log(f"resuming {config.algo} on {config.env} (seed {config.seed}) at epoch {state['epoch']}/"
            f"{config.n_rollouts} ({state['env_steps']} steps) -> {run_dir}")
    return _learn(config, run_dir, model, session, writer, (state, rows), started, progress, plot, log)


def _start_clock(config: TrainConfig) -> float:
    import torch

    torch.set_num_threads(config.torch_threads)
    return time.perf_counter()


@dataclass
class _Session:
    """What one training process builds: the env the agent acts in (vectorised for SB3) and the
    constraints whose violation its steps are judged by."""

    vec_env: Any
    violation_names: tuple[str, ...] | None


def _open_session(config: TrainConfig) -> _Session:
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    if config.tensorboard:
        _require_tensorboard()
    spec = env_spec(config.env)
    train_env = algorithm_spec(config.algo).make_env(config)
    names = spec.violation_names if spec.violation_names is not None else inequality_names(train_env)
    return _Session(DummyVecEnv([lambda: Monitor(train_env)]), names)


def _learn(config: TrainConfig, run_dir: Path, model, session: _Session, writer: MetricsWriter,
           resumed: tuple[dict, list[dict]] | None, started: float, progress: bool | None, plot: bool,
           log: Callable[[str], None] | None) -> TrainResult:
    """``model.learn`` up to the config's total steps with the metrics and checkpoint callbacks, then
    the final evaluation, summary and plot; the interrupted or failed summary if it does not get there."""
    algo = algorithm_spec(config.algo)
    callback = EpochMetricsCallback(writer, lambda: algo.make_env(config), config.gamma,
                                    config.epoch_eval_episodes, config.evaluation_seed, session.violation_names,
                                    config.n_rollouts, log=log)
    resumed_from: list[int] = []
    previous_time = 0.0  # seconds spent on this run before the checkpoint resumed from
    if resumed is not None:
        state, rows = resumed
        callback.restore(state, rows)
        resumed_from = [*state["resumed_from_epochs"], state["epoch"]]
        previous_time = state["wall_time_s"]
    checkpoints = CheckpointCallback(run_dir, callback, resumed_from)
    if config.tensorboard:
        model.set_logger(tensorboard_logger(run_dir))
    if progress is None:
        progress = progress_bar_available()

    status = "completed"
    with writer, _sigterm_as_interrupt():
        try:
            model.learn(total_timesteps=config.total_timesteps - model.num_timesteps,
                        callback=[callback, checkpoints], progress_bar=bool(progress),
                        reset_num_timesteps=resumed is None)
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        except Exception as exc:
            status = f"failed: {type(exc).__name__}: {exc}"
            raise
        finally:
            train_time = previous_time + time.perf_counter() - started
            save_model_atomic(model, run_dir / "model.zip")
            session.vec_env.close()
            summary: dict[str, Any] = {
                "status": status, "env": config.env, "algo": config.algo, "seed": config.seed,
                "epochs": callback.epoch, "env_steps": int(model.num_timesteps), "train_time_s": train_time,
                "resumed_from_epochs": resumed_from,
            }
            if status != "completed":
                summary["checkpoint_epoch"] = checkpoints.epoch
                summary["wall_time_s"] = train_time
                write_json(run_dir / "summary.json", summary)

        final = evaluate_config(model, config, config.eval_episodes, violation_names=session.violation_names)
    train_all = aggregate(callback.train_episodes)
    summary.update(final)
    summary.update({f"train_{k}": train_all[k] for k in ("c_avg", "c_max", "violation_rate", "R", "episodes")})
    summary["wall_time_s"] = previous_time + time.perf_counter() - started
    summary["eval_seed"] = config.evaluation_seed
    summary["versions"] = _versions()
    write_json(run_dir / "summary.json", summary)
    if plot:
        from .plots import plot_runs

        plot_runs([run_dir], run_dir / "learning_curve.png", title=f"{config.algo} on {config.env}")
    if log is not None:
        log(format_summary(summary))
    return TrainResult(run_dir, summary, callback.rows, model)


def tensorboard_logger(run_dir: Path):
    """SB3's logger writing TensorBoard event files to ``RUN/tensorboard/``: the epoch metrics
    (``eval/J``, ``eval/c_avg``, ...) beside SB3's own losses. A resumed run adds a new event file."""
    from stable_baselines3.common.logger import configure

    _require_tensorboard()
    return configure(str(run_dir / "tensorboard"), ["tensorboard"])


def _require_tensorboard() -> None:
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        raise MissingDependencyError("config key 'tensorboard' needs the tensorboard package: "
                                     "pip install 'roscom-opt[tensorboard]'") from None


# -- checkpoints ------------------------------------------------------------------------

_STATE_ATTRIBUTE = "_roscom_checkpoint"  # set on the model only while checkpoint.zip is written
_STATE_KEYS = {"epoch", "env_steps", "wall_time_s", "train_episodes", "resumed_from_epochs"}


class CheckpointCallback(BaseCallback):
    """After every PPO update, ``checkpoint.zip`` then ``checkpoint.json`` in the run folder.

    A rollout starts right after the previous rollout's update, so ``_on_rollout_start`` (past the
    first) and ``_on_training_end`` see the model of a complete epoch. The metrics callback's
    :meth:`~EpochMetricsCallback.state` travels inside the zip, so the model and the state it
    resumes with cannot come from different epochs; ``checkpoint.json`` only tells people and
    scripts which epoch the zip holds.
    """

    def __init__(self, run_dir: Path, metrics: EpochMetricsCallback, resumed_from_epochs: list[int]):
        super().__init__(verbose=0)
        self.run_dir = run_dir
        self.metrics = metrics
        self.resumed_from_epochs = resumed_from_epochs
        self.epoch = metrics.epoch  # of the checkpoint on disk (a resumed run starts from one)

    def _on_rollout_start(self) -> None:
        self._checkpoint()

    def _on_training_end(self) -> None:
        self._checkpoint()

    def _on_step(self) -> bool:
        return True

    def _checkpoint(self) -> None:
        if self.metrics.epoch == self.epoch:  # first rollout, or nothing new since the last checkpoint
            return
        state = {**self.metrics.state(), "env_steps": int(self.model.num_timesteps),
                 "resumed_from_epochs": self.resumed_from_epochs}
        write_checkpoint(self.model, self.run_dir, state)
        self.epoch = self.metrics.epoch


def write_checkpoint(model, run_dir: Path, state: dict) -> None:
    """``checkpoint.zip`` (the model with ``state`` inside), then ``checkpoint.json``, each atomically.

    A kill between the two leaves the zip one epoch ahead of the json; :func:`load_checkpoint`
    trusts the zip.
    """
    setattr(model, _STATE_ATTRIBUTE, state)
    try:
        save_model_atomic(model, run_dir / CHECKPOINT)
    finally:
        delattr(model, _STATE_ATTRIBUTE)
    write_json(run_dir / CHECKPOINT_INFO, {"file": CHECKPOINT, "epoch": state["epoch"],
                                           "env_steps": state["env_steps"], "wall_time_s": state["wall_time_s"]})


def load_checkpoint(run_dir: str | Path, config: TrainConfig) -> tuple[Any, dict]:
    """``(model, state)`` of ``run_dir/checkpoint.zip``; :class:`CheckpointError` naming the file if
    it is missing, unreadable, or not a checkpoint of this run.

    Loading unpickles the file, which executes code: only call this on run folders you trust.
    """
    run_dir = Path(run_dir)
    path = run_dir / CHECKPOINT
    if not path.is_file():
        raise CheckpointError(f"{run_dir} has no {CHECKPOINT} to resume from (a run writes one after its "
                              f"first epoch); train it afresh instead")
    try:
        model = algorithm_spec(config.algo).load_model(path, config)
    except Exception as exc:  # SB3 reports a damaged zip as any of several errors
        raise CheckpointError(f"{path} cannot be loaded, it is corrupted or truncated "
                              f"({type(exc).__name__}: {exc}); the run folder was left as it was") from exc
    state = model.__dict__.pop(_STATE_ATTRIBUTE, None)
    if not isinstance(state, dict) or not _STATE_KEYS <= state.keys():
        raise CheckpointError(f"{path} holds a model but no resume state: it was not written by roscom's train")
    if state["env_steps"] != model.num_timesteps:
        raise CheckpointError(f"{path} is inconsistent: its state says {state['env_steps']} env steps, "
                              f"its model {model.num_timesteps}")
    _check_info(run_dir / CHECKPOINT_INFO, state)
    return model, state


def _check_info(path: Path, state: dict) -> None:
    """``checkpoint.json`` is written after the zip, so it may lag one epoch but never lead."""
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        return  # killed between the first zip and its json: the zip is complete
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{path} cannot be read: {exc}") from exc
    if not isinstance(info, dict) or not isinstance(info.get("epoch"), int):
        raise CheckpointError(f"{path} does not name the epoch of {CHECKPOINT}: {info!r}")
    if info["epoch"] > state["epoch"]:
        raise CheckpointError(f"{path} says epoch {info['epoch']}, but {CHECKPOINT} holds the older epoch "
                              f"{state['epoch']}: one of them was replaced by hand")


def read_run_config(run_dir: str | Path) -> TrainConfig:
    """The :class:`TrainConfig` of a run folder's ``config.json``."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a run folder: config.json is missing")
    return TrainConfig.from_file(path)


def _refuse_completed(run_dir: Path) -> None:
    path = run_dir / "summary.json"
    try:
        status = json.loads(path.read_text()).get("status")
    except (OSError, ValueError, AttributeError):
        return  # no summary (killed) or an unreadable one: the checkpoint decides
    if status == "completed":
        raise FileExistsError(f"{run_dir} holds a completed run ({path}); there is nothing to resume")


# -- signals ----------------------------------------------------------------------------

class TrainingInterrupted(KeyboardInterrupt):
    """A termination signal (SIGTERM) stopping training the way Ctrl-C does; ``signum`` says which."""

    def __init__(self, signum: int):
        super().__init__(f"received {signal.Signals(signum).name}")
        self.signum = signum


@contextmanager
def _sigterm_as_interrupt():
    """While the block runs, SIGTERM (what schedulers and ``kill`` send) raises
    :class:`TrainingInterrupted`, so training stops as gracefully as on Ctrl-C; the previous handler
    is restored afterwards, and at once on the first SIGTERM, so that a second one acts as it would
    have without us (by default: end the process now)."""
    if threading.current_thread() is not threading.main_thread():
        yield  # Python lets only the main thread install signal handlers
        return
    previous = signal.getsignal(signal.SIGTERM)
    restore = signal.SIG_DFL if previous is None else previous  # None: installed outside Python

    def stop(signum, frame):
        signal.signal(signal.SIGTERM, restore)
        raise TrainingInterrupted(signum)

    signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, restore)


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
    config = TrainConfig.from_dict(json.loads((run_dir / "config.json").read_text()))
    return config, algorithm_spec(config.algo).load_model(run_dir / "model.zip", config)


def evaluate_run(run_dir: str | Path, episodes: int | None = None, seed: int | None = None,
                 write: bool = True, video: str | Path | None = None, video_episodes: int = 1) -> dict[str, Any]:
    """Load a run's model, evaluate it deterministically and write ``evaluation.json``.

    With the default episodes and seed this repeats the final evaluation of ``summary.json``.
    ``video`` (a ``.gif`` or ``.mp4`` path) also renders the first ``video_episodes`` of those
    episodes (:func:`~roscom_opt.experiments.video.record_video`).
    """
    from .video import check_video_path, record_video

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

_UMASK = os.umask(0)  # read once, at import: os.umask has no read-only form and is process-wide
os.umask(_UMASK)


@contextmanager
def atomic_target(path: Path, suffix: str):
    """A temporary file beside ``path``: on success it is synced and replaces ``path``; on failure it goes."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}-", suffix=suffix)
    os.close(fd)
    # mkstemp makes the file 0600; results are meant to be shared, so give it the umask's usual mode.
    os.chmod(tmp, 0o666 & ~_UMASK)
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_model_atomic(model, path: str | Path) -> Path:
    """``model.save`` to a temporary file in the same folder, then ``os.replace`` onto ``path``."""
    path = Path(path)
    with atomic_target(path, ".zip") as tmp:
        model.save(tmp)
    return path


def write_json(path: str | Path, data: dict) -> Path:
    """Write JSON atomically; non-finite floats become null."""
    path = Path(path)
    with atomic_target(path, ".json") as tmp:
        with open(tmp, "w") as f:
            json.dump(_finite(data), f, indent=2, sort_keys=False)
            f.write("\n")
    return path


def _fsync(path: str) -> None:
    """Put the file's bytes on disk before it replaces another: a crash then leaves old or new, not empty."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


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
    "ALGORITHMS", "CHECKPOINT", "CHECKPOINT_INFO", "ENVIRONMENTS", "AlgorithmSpec", "CheckpointCallback",
    "CheckpointError", "EnvSpec", "TrainResult", "TrainingInterrupted", "DEMO_TOTAL_STEPS", "EVAL_KEYS",
    "algorithm_spec", "default_run_dir", "env_spec", "evaluate_config", "evaluate_run", "load_checkpoint",
    "load_run", "make_task", "read_run_config", "register_algorithm", "resume", "run_demo", "save_model_atomic",
    "train", "write_checkpoint", "write_json",
]
