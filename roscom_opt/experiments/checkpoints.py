"""Checkpoints: what a run folder keeps so that an interrupted run can continue.

After every epoch's PPO update training writes ``checkpoint.zip`` (the model, with the
resume state inside) and then ``checkpoint.json`` (which epoch that is), each atomically.
:func:`run_state` tells from a run folder whether it is completed, resumable or fresh.

Loading ``checkpoint.zip`` unpickles it, which executes code: :func:`load_checkpoint` loads
only the checkpoint of the run folder it is handed, never a path read out of a file.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from ..errors import CheckpointError
from .config import TrainConfig
from .files import save_model_atomic, write_json
from .metrics import EpochMetricsCallback
from .registry import algorithm_spec

CHECKPOINT = "checkpoint.zip"
CHECKPOINT_INFO = "checkpoint.json"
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


def run_state(run_dir: str | Path) -> str:
    """``"completed"`` (summary.json says so), ``"resumable"`` (a checkpoint to continue from) or
    ``"fresh"`` (nothing usable: train from the start)."""
    run_dir = Path(run_dir)
    try:
        status = json.loads((run_dir / "summary.json").read_text()).get("status")
    except (OSError, ValueError, AttributeError):
        status = None
    if status == "completed":
        return "completed"
    if (run_dir / CHECKPOINT).is_file() and (run_dir / "config.json").is_file():
        return "resumable"
    return "fresh"


__all__ = ["CHECKPOINT", "CHECKPOINT_INFO", "CheckpointCallback", "load_checkpoint", "run_state", "write_checkpoint"]
