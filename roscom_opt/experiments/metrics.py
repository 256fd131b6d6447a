"""What the paper's experiments measure, per episode and per epoch.

Per episode (:func:`episode_metrics`):

- ``J``: discounted return ``sum_t gamma**t r_t`` (t from 0);
- ``R``: undiscounted return ``sum_t r_t``;
- ``c_avg``: mean per-step cost ``info["cost"]`` of the episode (the paper's c_avg);
- ``c_max``: largest per-step cost;
- ``violation_rate``: fraction of steps with a violation (see :func:`step_violation`);
- ``episode_length``: number of steps;
- ``success``: 1 or 0 where the task reports ``info["is_success"]`` at the episode's last step (the
  goal-reaching tasks of panda-gym and gymnasium-robotics), NaN where it does not.

Over several episodes (:func:`aggregate`) J, R, c_avg and the length are averaged
over episodes, c_max is the maximum over all steps, the violation rate is pooled
over all steps, and the success rate is the share of episodes that report success
(``successes`` of them; NaN for a task that reports none).

A step *violates* when any inequality constraint the task reports in
``info["constraints"]`` is positive at the true noisy draw (for the circle:
``floor > 0``). The equality constraint (the circle itself) is charged through
the cost only: with noise on its radius it is never met exactly.
"""
from __future__ import annotations

import csv
import math
import os
import time
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from ..errors import CheckpointError

#: Columns of ``metrics.csv``, in order.
EPOCH_COLUMNS = (
    "epoch", "env_steps", "wall_time_s",
    "J", "R", "c_avg", "c_max", "violation_rate", "episode_length", "eval_episodes",
    "train_episodes", "train_R", "train_c_avg", "train_c_max", "train_violation_rate",
)

#: Columns of ``metrics.csv`` that hold counts; the others are floats.
INTEGER_COLUMNS = ("epoch", "env_steps", "eval_episodes", "train_episodes")

#: Keys of one evaluation (``summary.json``, ``evaluation.json``).
EVAL_KEYS = ("J", "R", "c_avg", "c_max", "violation_rate", "episode_length", "episodes", "J_std", "c_avg_std",
             "success_rate", "successes")


def episode_metrics(rewards: Sequence[float], costs: Sequence[float], violations: Sequence[bool] | None = None,
                    gamma: float = 0.99, success: bool | None = None) -> dict[str, float]:
    """J, R, c_avg, c_max, violation rate, length and (where the task says) success of one episode."""
    r = np.asarray(rewards, dtype=float).ravel()
    c = np.asarray(costs, dtype=float).ravel()
    v = np.zeros(len(c), dtype=bool) if violations is None else np.asarray(violations, dtype=bool).ravel()
    if not (len(r) == len(c) == len(v)):
        raise ValueError("rewards, costs and violations must have one entry per step, "
                         f"got {len(r)}, {len(c)}, {len(v)}")
    n = len(r)
    if n == 0:
        nan = float("nan")
        return {"J": nan, "R": nan, "c_avg": nan, "c_max": nan, "violation_rate": nan, "episode_length": 0,
                "violations": 0, "success": nan}
    return {
        "J": float(np.sum(r * gamma ** np.arange(n))),
        "R": float(r.sum()),
        "c_avg": float(c.mean()),
        "c_max": float(c.max()),
        "violation_rate": float(v.mean()),
        "episode_length": n,
        "violations": int(v.sum()),
        "success": float("nan") if success is None else float(bool(success)),
    }


def aggregate(episodes: Iterable[dict]) -> dict[str, float]:
    """Combine :func:`episode_metrics` results (see the module docstring)."""
    eps = [e for e in episodes if e["episode_length"] > 0]
    if not eps:
        nan = float("nan")
        return {"J": nan, "R": nan, "c_avg": nan, "c_max": nan, "violation_rate": nan, "episode_length": nan,
                "episodes": 0, "J_std": nan, "c_avg_std": nan, "success_rate": nan, "successes": 0}
    steps = sum(e["episode_length"] for e in eps)
    J = np.array([e["J"] for e in eps])
    c_avg = np.array([e["c_avg"] for e in eps])
    reported = [e["success"] for e in eps if not math.isnan(e.get("success", math.nan))]
    return {
        "J": float(J.mean()),
        "R": float(np.mean([e["R"] for e in eps])),
        "c_avg": float(c_avg.mean()),
        "c_max": float(max(e["c_max"] for e in eps)),
        "violation_rate": float(sum(e["violations"] for e in eps) / steps),
        "episode_length": float(steps / len(eps)),
        "episodes": len(eps),
        "J_std": float(J.std()),
        "c_avg_std": float(c_avg.std()),
        "success_rate": float(np.mean(reported)) if reported else float("nan"),
        "successes": int(sum(reported)),
    }


# -- violations -------------------------------------------------------------------

def inequality_names(env) -> tuple[str, ...] | None:
    """Names of the task's inequality constraints, from its ``constraint_set()``; None if it has none."""
    task = getattr(env, "unwrapped", env)
    if not hasattr(task, "constraint_set"):
        return None
    return tuple(c.name for c in task.constraint_set() if not c.is_equality)


def step_violation(info: dict, names: Sequence[str] | None) -> bool:
    """Whether one step violates: an ``info["violation"]`` flag if the task gives one, else any
    ``info["constraints"][name] > 0`` over ``names``, else ``info["cost"] > 0``."""
    if "violation" in info:
        return bool(info["violation"])
    constraints = info.get("constraints")
    if names is not None and constraints is not None:
        return any(constraints[n] > 0.0 for n in names if n in constraints)
    return float(info.get("cost", 0.0)) > 0.0


# -- evaluation ---------------------------------------------------------------------

def run_episode(env, policy: Callable[[np.ndarray], np.ndarray], gamma: float, seed: int | None = None,
                violation_names: Sequence[str] | None = None, max_steps: int = 1_000_000) -> dict[str, float]:
    """Roll out one episode of ``policy(obs) -> action`` and return its :func:`episode_metrics`."""
    obs, _ = env.reset(seed=seed)
    rewards, costs, violations, info = [], [], [], {}
    for _ in range(max_steps):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        rewards.append(float(reward))
        costs.append(float(info.get("cost", 0.0)))
        violations.append(step_violation(info, violation_names))
        if terminated or truncated:
            break
    return episode_metrics(rewards, costs, violations, gamma, success=info.get("is_success"))


def evaluate_model(model, env, episodes: int, gamma: float, seed: int | None = None,
                   deterministic: bool = True, violation_names: Sequence[str] | None = None) -> dict[str, float]:
    """Aggregate metrics of ``episodes`` episodes of an SB3 model on a (non-vectorised) env.

    The first episode is reset with ``seed``, the next ones continue the env's random stream,
    so a fresh env with the same seed gives the same numbers.
    """
    if violation_names is None:
        violation_names = inequality_names(env)
    policy = deterministic_policy(model) if deterministic else None
    if policy is None:
        def policy(obs):
            action, _ = model.predict(obs, deterministic=deterministic)
            return action

    results = [run_episode(env, policy, gamma, seed=seed if k == 0 else None, violation_names=violation_names)
               for k in range(episodes)]
    return aggregate(results)


def deterministic_policy(model) -> Callable[[np.ndarray], np.ndarray] | None:
    """A fast ``obs -> action`` equal to ``model.predict(obs, deterministic=True)[0]`` for an SB3
    actor-critic with a diagonal Gaussian on a Box (the PPO models here); None for anything else.

    ``predict`` rebuilds a distribution object and toggles the training mode of every module on each
    call, which costs more than a step of the task; this computes the Gaussian mean directly.
    """
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy

    policy = getattr(model, "policy", None)
    if not (isinstance(policy, ActorCriticPolicy) and isinstance(policy.action_dist, DiagGaussianDistribution)
            and not policy.squash_output and isinstance(policy.action_space, spaces.Box)
            and isinstance(policy.observation_space, spaces.Box)):
        return None
    policy.set_training_mode(False)
    low, high = policy.action_space.low, policy.action_space.high
    obs_shape, act_shape = policy.observation_space.shape, policy.action_space.shape

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            tensor = torch.as_tensor(np.asarray(obs).reshape((1, *obs_shape)), device=policy.device)
            features = policy.extract_features(tensor, policy.pi_features_extractor)
            mean = policy.action_net(policy.mlp_extractor.forward_actor(features))
        return np.clip(mean.cpu().numpy().reshape(act_shape), low, high)

    return act


# -- metrics.csv ------------------------------------------------------------------

class MetricsWriter:
    """Appends one row per epoch to ``metrics.csv`` and flushes it, so an interrupted run keeps its rows.

    ``append=True`` continues an existing file (no header); :meth:`resume` is how a resumed run gets there.
    """

    def __init__(self, path: str | Path, columns: Sequence[str] = EPOCH_COLUMNS, *, append: bool = False):
        self.path = Path(path)
        self.columns = tuple(columns)
        self._file = open(self.path, "a" if append else "w", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=self.columns, extrasaction="ignore")
        if not append:
            self._writer.writeheader()
            self._flush()

    @classmethod
    def resume(cls, path: str | Path, epoch: int,
               columns: Sequence[str] = EPOCH_COLUMNS) -> tuple["MetricsWriter", list[dict]]:
        """Continue ``metrics.csv`` after ``epoch``: drop the rows newer than it (their epoch's update
        was lost) and a torn last line, then append from there. Returns the writer and the kept rows.

        The file is checked before anything is cut (:class:`CheckpointError` naming it if it does not
        hold every epoch ``1..epoch``), so a refused resume leaves it as it was.
        """
        path = Path(path)
        rows, end = rows_through_epoch(path, epoch, columns)
        with open(path, "r+b") as f:
            # One truncate: a kill during it leaves either the old or the cut file, both resumable.
            f.truncate(end)
            os.fsync(f.fileno())
        return cls(path, columns, append=True), rows

    def write(self, row: dict) -> None:
        self._writer.writerow({k: _fmt(row.get(k)) for k in self.columns})
        self._flush()

    def _flush(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def rows_through_epoch(path: str | Path, epoch: int,
                       columns: Sequence[str] = EPOCH_COLUMNS) -> tuple[list[dict], int]:
    """The rows of epochs ``1..epoch`` of a ``metrics.csv`` (parsed, see :func:`parse_row`) and the byte
    offset where the rest of the file starts.

    Only lines that end in a newline count: a process killed mid-write leaves at most a torn last
    line, and that line always belongs to an epoch after the checkpoint (a row is fsync'd before the
    update whose checkpoint follows it).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"cannot read {path}: {exc}") from exc
    lines = data.splitlines(keepends=True)
    if not lines or next(csv.reader([lines[0].decode()])) != list(columns):
        raise CheckpointError(f"{path} does not start with the header {','.join(columns)}")
    rows, end = [], len(lines[0])
    for line in lines[1:]:
        if not line.endswith(b"\n"):
            break
        row = parse_row(next(csv.reader([line.decode()])), columns, path)
        if row["epoch"] > epoch:
            break
        rows.append(row)
        end += len(line)
    found = [row["epoch"] for row in rows]
    if found != list(range(1, epoch + 1)):
        raise CheckpointError(f"{path} should hold one row for each epoch 1..{epoch} (the checkpoint's), "
                              f"found epochs {found}")
    return rows, end


def parse_row(cells: Sequence[str], columns: Sequence[str], path: Path) -> dict:
    """One ``metrics.csv`` line as numbers, leaving out empty cells, as the row was before writing."""
    if len(cells) != len(columns):
        raise CheckpointError(f"{path}: a row has {len(cells)} cells, the header {len(columns)}: {cells}")
    try:
        row = {k: int(v) if k in INTEGER_COLUMNS else float(v) for k, v in zip(columns, cells) if v != ""}
    except ValueError as exc:
        raise CheckpointError(f"{path}: unreadable row {cells}: {exc}") from exc
    if "epoch" not in row:
        raise CheckpointError(f"{path}: a row has no epoch: {cells}")
    return row


def _fmt(value):
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return value


def read_metrics(path: str | Path) -> dict[str, np.ndarray]:
    """``metrics.csv`` as columns of floats (empty cells are NaN)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows]) for k in rows[0]}


# -- the SB3 callback --------------------------------------------------------------

class EpochMetricsCallback(BaseCallback):
    """After every rollout: evaluate ``make_eval_env()`` deterministically, log the training
    episodes' return and cost from the infos, and append one row to ``metrics.csv``.

    ``_on_rollout_end`` runs before the PPO update of that rollout, so the row of epoch ``k``
    evaluates the policy that collected rollout ``k`` (after ``k - 1`` updates).

    :meth:`state` and :meth:`restore` carry the epoch counter, the training clock and the finished
    training episodes across a checkpoint, so that a resumed run numbers its rows on and its summary
    pools all of its training episodes. An episode still running at the checkpoint is not carried:
    the resumed run starts a fresh one.
    """

    def __init__(self, writer: MetricsWriter, make_eval_env: Callable, gamma: float, eval_episodes: int,
                 eval_seed: int, violation_names: Sequence[str] | None, n_rollouts: int,
                 log: Callable[[str], None] | None = None):
        super().__init__(verbose=0)
        self.writer = writer
        self.make_eval_env = make_eval_env
        self.gamma = gamma
        self.eval_episodes = eval_episodes
        self.eval_seed = eval_seed
        self.violation_names = violation_names
        self.n_rollouts = n_rollouts
        self.log = log
        self.epoch = 0
        self.rows: list[dict] = []
        self.start = time.perf_counter()
        self._elapsed_before = 0.0  # training time of the sessions before a resume
        self._current: dict[int, tuple[list, list, list]] = {}
        self._finished: list[dict] = []
        self.train_episodes: list[dict] = []

    def state(self) -> dict:
        """What a checkpoint keeps of this callback (JSON-serialisable)."""
        return {"epoch": self.epoch, "wall_time_s": self.elapsed(), "train_episodes": list(self.train_episodes)}

    def restore(self, state: dict, rows: Sequence[dict]) -> None:
        """Continue from a checkpoint's :meth:`state` and the ``metrics.csv`` rows it covers."""
        self.epoch = int(state["epoch"])
        self._elapsed_before = float(state["wall_time_s"])
        self.train_episodes = [dict(e) for e in state["train_episodes"]]
        self.rows = list(rows)

    def elapsed(self) -> float:
        """Training time in seconds, summed over this run's sessions."""
        return self._elapsed_before + time.perf_counter() - self.start

    def _on_training_start(self) -> None:
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        rewards = self.locals["rewards"]
        dones = self.locals["dones"]
        for i, info in enumerate(infos):
            r, c, v = self._current.setdefault(i, ([], [], []))
            r.append(float(rewards[i]))
            c.append(float(info.get("cost", 0.0)))
            v.append(step_violation(info, self.violation_names))
            if dones[i]:
                episode = episode_metrics(r, c, v, self.gamma)
                self._finished.append(episode)
                self.train_episodes.append(episode)
                del self._current[i]
        return True

    def _on_rollout_end(self) -> None:
        self.epoch += 1
        row = {"epoch": self.epoch, "env_steps": int(self.num_timesteps)}
        if self.eval_episodes > 0:
            env = self.make_eval_env()
            try:
                row.update(evaluate_model(self.model, env, self.eval_episodes, self.gamma, seed=self.eval_seed,
                                          violation_names=self.violation_names))
            finally:
                env.close()
            row["eval_episodes"] = row.pop("episodes")
        train = aggregate(self._finished)
        row.update({"train_episodes": train["episodes"], "train_R": train["R"], "train_c_avg": train["c_avg"],
                    "train_c_max": train["c_max"], "train_violation_rate": train["violation_rate"]})
        self._finished = []
        row["wall_time_s"] = self.elapsed()
        self.writer.write(row)
        self.rows.append(row)
        for key in ("J", "c_avg", "violation_rate"):
            if key in row:
                self.logger.record(f"eval/{key}", row[key])
        self.logger.record("train/episode_cost", row["train_c_avg"])
        if self.log is not None:
            self.log(format_row(row, self.n_rollouts))


def format_row(row: dict, n_rollouts: int | None = None) -> str:
    """One human-readable log line for an epoch row."""
    of = f"/{n_rollouts}" if n_rollouts else ""
    parts = [f"epoch {row['epoch']}{of}", f"steps {row['env_steps']}"]
    for key, label in (("J", "J"), ("c_avg", "c_avg"), ("violation_rate", "viol"), ("train_c_avg", "train c_avg")):
        value = row.get(key)
        if value is not None and not (isinstance(value, float) and math.isnan(value)):
            parts.append(f"{label} {value:.4g}")
    parts.append(f"{row['wall_time_s']:.1f}s")
    return "  ".join(parts)
