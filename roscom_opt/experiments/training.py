"""Training an agent on one of the paper's tasks, into a run folder.

A run folder (default ``runs/<env>/<algo>/seed<k>/``) receives ``config.json``,
``metrics.csv`` (one row per epoch, fsync'd as it goes), ``checkpoint.zip`` and
``checkpoint.json`` (the model after every epoch's PPO update, replaced atomically;
:mod:`.checkpoints`), ``model.zip`` (written atomically), ``summary.json`` and
``learning_curve.png``. A run stopped by Ctrl-C, SIGTERM or a kill continues with
:func:`resume` (``roscom train --resume RUN_DIR``).

Loading ``checkpoint.zip`` unpickles it, which executes code: :func:`resume` loads only
from the run folder it is handed, never from a path read out of a file.
"""
from __future__ import annotations

import importlib.util
import json
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym

from ..errors import MissingDependencyError
from .checkpoints import CHECKPOINT, CHECKPOINT_INFO, CheckpointCallback, load_checkpoint
from .config import TrainConfig
from .evaluation import evaluate_config, format_summary
from .files import save_model_atomic, write_json
from .metrics import EpochMetricsCallback, MetricsWriter, aggregate, inequality_names
from .plots import plot_runs
from .provenance import PROVENANCE_FILE, append_segment, capture, now, summarise
from .registry import algorithm_spec, env_spec

ARTIFACTS = ("model.zip", "metrics.csv", "summary.json", "config.json", "learning_curve.png", "evaluation.json",
             CHECKPOINT, CHECKPOINT_INFO, PROVENANCE_FILE)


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


def log_stdout(message: str) -> None:
    print(message, flush=True)


def train(config: TrainConfig, run_dir: str | Path | None = None, *, progress: bool | None = None,
          overwrite: bool = False, plot: bool = True, log: Callable[[str], None] | None = log_stdout) -> TrainResult:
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
    segments = append_segment(run_dir, capture())
    if log is not None:
        log(f"training {config.algo} on {config.env} (seed {config.seed}): {config.n_rollouts} epochs x "
            f"{config.n_steps} steps -> {run_dir}")
    writer = MetricsWriter(run_dir / "metrics.csv")
    return _learn(config, run_dir, model, session, writer, None, segments, started, progress, plot, log)


def resume(run_dir: str | Path, *, progress: bool | None = None, plot: bool = True,
           log: Callable[[str], None] | None = log_stdout) -> TrainResult:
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
    segments = append_segment(run_dir, capture())
    if log is not None:
        log(f"resuming {config.algo} on {config.env} (seed {config.seed}) at epoch {state['epoch']}/"
            f"{config.n_rollouts} ({state['env_steps']} steps) -> {run_dir}")
    return _learn(config, run_dir, model, session, writer, (state, rows), segments, started, progress, plot, log)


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
           resumed: tuple[dict, list[dict]] | None, segments: list[dict], started: float, progress: bool | None,
           plot: bool, log: Callable[[str], None] | None) -> TrainResult:
    """``model.learn`` up to the config's total steps with the metrics and checkpoint callbacks, then
    the final evaluation, summary and plot; the interrupted or failed summary if it does not get there.
    ``segments``: the run's provenance records so far (:mod:`.provenance`), this start's last."""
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
                summary["provenance"] = summarise(segments, now())
                write_json(run_dir / "summary.json", summary)

        final = evaluate_config(model, config, config.eval_episodes, violation_names=session.violation_names)
    train_all = aggregate(callback.train_episodes)
    summary.update(final)
    summary.update({f"train_{k}": train_all[k] for k in ("c_avg", "c_max", "violation_rate", "R", "episodes")})
    summary["wall_time_s"] = previous_time + time.perf_counter() - started
    summary["eval_seed"] = config.evaluation_seed
    summary["provenance"] = summarise(segments, now())
    write_json(run_dir / "summary.json", summary)
    if plot:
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


def read_run_config(run_dir: str | Path) -> TrainConfig:
    """The :class:`TrainConfig` of a run folder's ``config.json``."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a run folder: config.json is missing")
    return TrainConfig.from_run_file(path)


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


__all__ = ["TrainResult", "TrainingInterrupted", "default_run_dir", "read_run_config", "resume", "tensorboard_logger",
           "train"]
