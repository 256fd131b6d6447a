"""Metrics: J, R, c_avg, c_max, violation and success rates of hand-made episodes, and metrics.csv cut back for a resume."""
import numpy as np
import pytest

from roscom_opt.errors import CheckpointError
from roscom_opt.experiments import aggregate, episode_metrics, read_metrics, step_violation
from roscom_opt.experiments.metrics import MetricsWriter, run_episode


def test_episode_metrics_on_a_hand_made_episode():
    rewards = [1.0, 2.0, 3.0, 4.0]
    costs = [0.0, 0.5, 0.0, 1.5]
    violations = [False, True, False, True]
    m = episode_metrics(rewards, costs, violations, gamma=0.5)
    assert m["J"] == pytest.approx(1 + 0.5 * 2 + 0.25 * 3 + 0.125 * 4)  # 3.25
    assert m["R"] == pytest.approx(10.0)
    assert m["c_avg"] == pytest.approx(0.5)
    assert m["c_max"] == pytest.approx(1.5)
    assert m["violation_rate"] == pytest.approx(0.5)
    assert m["episode_length"] == 4


def test_aggregate_pools_steps_and_takes_the_max():
    a = episode_metrics([1.0, 1.0], [0.0, 2.0], [False, True], gamma=1.0)
    b = episode_metrics([3.0] * 4, [1.0] * 4, [False] * 4, gamma=1.0)
    m = aggregate([a, b])
    assert m["J"] == pytest.approx((2.0 + 12.0) / 2)
    assert m["R"] == pytest.approx(7.0)
    assert m["c_avg"] == pytest.approx((1.0 + 1.0) / 2)
    assert m["c_max"] == pytest.approx(2.0)
    assert m["violation_rate"] == pytest.approx(1 / 6)  # one violating step out of six
    assert m["episode_length"] == pytest.approx(3.0)
    assert m["episodes"] == 2


def test_step_violation_uses_the_inequality_constraints():
    info = {"cost": 0.3, "constraints": {"circle": 0.3, "floor": -0.1, "speed": 2.0}}
    assert not step_violation(info, ("floor",))
    assert step_violation({**info, "constraints": {"circle": 0.0, "floor": 1e-6}}, ("floor",))
    assert step_violation({"cost": 0.1}, None)  # no constraint report: any cost counts
    assert not step_violation({"cost": 1.0, "violation": False}, ("floor",))


class _ScriptedEnv:
    """Three steps with known rewards, costs and floor values."""

    unwrapped = None

    def __init__(self):
        self.t = 0

    def reset(self, seed=None):
        self.t = 0
        return np.zeros(1), {}

    def step(self, action):
        r, c, floor = [(1.0, 0.0, -1.0), (0.0, 0.2, 0.2), (2.0, 0.0, -0.5)][self.t]
        self.t += 1
        return np.zeros(1), r, False, self.t == 3, {"cost": c, "constraints": {"floor": floor}}


def test_run_episode_reads_rewards_and_costs_from_the_env():
    m = run_episode(_ScriptedEnv(), lambda obs: np.zeros(1), gamma=0.9, violation_names=("floor",))
    assert m["J"] == pytest.approx(1.0 + 0.0 + 0.81 * 2.0)
    assert (m["R"], m["c_max"], m["episode_length"]) == (pytest.approx(3.0), pytest.approx(0.2), 3)
    assert m["c_avg"] == pytest.approx(0.2 / 3)
    assert m["violation_rate"] == pytest.approx(1 / 3)


class _GoalEnv(_ScriptedEnv):
    """The scripted episode, reporting ``is_success`` as goal-reaching tasks do: reached on the odd episodes."""

    episodes = 0

    def reset(self, seed=None):
        _GoalEnv.episodes += 1
        return super().reset(seed)

    def step(self, action):
        obs, r, terminated, truncated, info = super().step(action)
        # only the last step's flag counts: an earlier True must not make the episode a success
        return obs, r, terminated, truncated, {**info, "is_success": (self.t < 3) == (_GoalEnv.episodes % 2 == 0)}


def test_success_is_the_last_steps_flag_and_its_rate_counts_only_reporting_episodes():
    _GoalEnv.episodes = 0
    env, policy = _GoalEnv(), (lambda obs: np.zeros(1))
    episodes = [run_episode(env, policy, gamma=0.9) for _ in range(3)]
    assert [e["success"] for e in episodes] == [1.0, 0.0, 1.0]
    silent = run_episode(_ScriptedEnv(), policy, gamma=0.9)
    assert np.isnan(silent["success"])
    m = aggregate(episodes + [silent])
    assert m["success_rate"] == pytest.approx(2 / 3) and m["successes"] == 2
    assert np.isnan(aggregate([silent])["success_rate"])


def test_metrics_resume_drops_newer_rows_and_a_torn_line(tmp_path):
    path = tmp_path / "metrics.csv"
    with MetricsWriter(path) as writer:
        for epoch in (1, 2, 3):
            writer.write({"epoch": epoch, "env_steps": 10 * epoch, "wall_time_s": 0.5})
    with open(path, "a") as f:
        f.write("4,40,0.")  # a row cut off by a kill
    writer, rows = MetricsWriter.resume(path, 2)
    with writer:
        writer.write({"epoch": 3, "env_steps": 30, "wall_time_s": 1.0})
    assert [r["epoch"] for r in rows] == [1, 2] and rows[1] == {"epoch": 2, "env_steps": 20, "wall_time_s": 0.5}
    assert list(read_metrics(path)["epoch"]) == [1, 2, 3]
    with pytest.raises(CheckpointError, match="metrics.csv"):
        MetricsWriter.resume(path, 5)  # rows of the checkpoint's epochs are missing
