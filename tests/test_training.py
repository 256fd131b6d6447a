"""Experiments: config (Tables I/II), metrics on hand-made episodes, end-to-end training smoke runs."""
import csv
import json
import math

import numpy as np
import pytest

import roscom_envs  # noqa: F401  (registers the ids)
from roscom_opt.errors import InvalidParameterError, MissingDependencyError
from roscom_opt.experiments import (ALGORITHMS, EPOCH_COLUMNS, TrainConfig, aggregate, episode_metrics,
                                    evaluate_run, load_run, step_violation, train)
from roscom_opt.experiments.config import read_config_file
from roscom_opt.experiments.metrics import deterministic_policy, run_episode
from roscom_opt.experiments.training import make_bare_task, make_task, save_model_atomic

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
]

SUMMARY_KEYS = ("J", "R", "c_avg", "c_max", "violation_rate", "episode_length", "env_steps", "wall_time_s")


# -- config ---------------------------------------------------------------------------

def test_table_one_defaults_for_the_circle():
    c = TrainConfig.for_env("circle")
    assert (c.actor_lr, c.critic_lr, c.batch_size, c.gamma) == (3e-4, 3e-4, 64, 0.99)
    assert (c.n_steps, c.epochs, c.clip_range, c.net_arch, c.activation) == (500, 50, 0.1, [32, 32], "relu")
    assert c.eta == 0.99
    assert c.total_timesteps == 50 * 500
    assert TrainConfig() == c  # the plain dataclass defaults are Table I


def test_table_two_defaults_for_air_hockey_and_overrides():
    c = TrainConfig.for_env("air_hockey")
    assert (c.n_steps, c.epochs, c.net_arch) == (3000, 200, [64, 64])
    assert (c.actor_lr, c.batch_size, c.gamma, c.clip_range) == (3e-4, 64, 0.99, 0.1)
    c = TrainConfig.for_env("air_hockey", epochs=3, total_steps=7000)
    assert c.epochs == 3 and c.total_timesteps == 7000 and c.n_rollouts == 3


@pytest.mark.parametrize("data, key", [
    ({"learning_rate": 1e-3}, "learning_rate"),
    ({"batch_size": 64.0}, "batch_size"),
    ({"batch_size": True}, "batch_size"),
    ({"gamma": "0.99"}, "gamma"),
    ({"net_arch": [32, "32"]}, "net_arch"),
    ({"risk": 3}, "risk"),
    ({"total_steps": 1.5}, "total_steps"),
    ({"risk": "worst"}, "risk"),
    ({"gamma": 1.5}, "gamma"),
])
def test_bad_keys_and_types_name_the_key(data, key):
    with pytest.raises(InvalidParameterError, match=repr(key)):
        TrainConfig.from_dict(data)


def test_config_files_toml_and_json(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('[train]\nenv = "circle"\nalgo = "atacom-ppo"\nepochs = 3\nnet_arch = [16, 16]\neta = 0.9\n')
    c = TrainConfig.from_file(toml)
    assert (c.algo, c.epochs, c.net_arch, c.eta, c.n_steps) == ("atacom-ppo", 3, [16, 16], 0.9, 500)
    bad = tmp_path / "bad.toml"
    bad.write_text("epochs = 3\nhorizon = 500\n")
    with pytest.raises(InvalidParameterError, match="'horizon'"):
        TrainConfig.from_file(bad)
    js = tmp_path / "c.json"
    js.write_text(json.dumps(c.to_dict()))
    assert TrainConfig.from_file(js) == c
    assert read_config_file(js)["algo"] == "atacom-ppo"
    with pytest.raises(InvalidParameterError, match="eta"):
        TrainConfig.from_dict({**c.to_dict(), "eta": 1.0})


# -- metrics --------------------------------------------------------------------------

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


# -- environments and algorithms --------------------------------------------------------

def test_registry_and_bare_task_rescaled():
    assert {"roscom-ppo", "atacom-ppo", "ppo"} <= set(ALGORITHMS)
    c = TrainConfig(algo="ppo")
    bare = make_bare_task(c)
    assert np.allclose(bare.action_space.low, -1) and np.allclose(bare.action_space.high, 1)
    assert np.allclose(make_task(c).action_space.high, 10.0)  # native accelerations
    with pytest.raises(InvalidParameterError, match="unknown algo"):
        train(TrainConfig(algo="no-such-algo"), run_dir="unused", log=None)


# -- training end to end ------------------------------------------------------------------

@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for algo in ("roscom-ppo", "atacom-ppo", "ppo"):
        # n_steps 500 (Table I), two rollouts; fewer SGD passes and eval episodes keep it quick.
        config = TrainConfig.for_env("circle", algo=algo, seed=1, total_steps=1000, ppo_epochs=3,
                                     epoch_eval_episodes=1, eval_episodes=2)
        out[algo] = train(config, root / algo, progress=False, log=None, plot=(algo == "roscom-ppo"))
    return out


@pytest.mark.parametrize("algo", ["roscom-ppo", "atacom-ppo", "ppo"])
def test_training_writes_a_complete_run_folder(runs, algo):
    result = runs[algo]
    d = result.run_dir
    for name in ("model.zip", "metrics.csv", "summary.json", "config.json"):
        assert (d / name).is_file(), name
    assert not [p for p in d.iterdir() if p.name.startswith(".")]  # no temporary file left behind
    with open(d / "metrics.csv", newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    assert tuple(reader.fieldnames) == EPOCH_COLUMNS
    assert len(rows) == 2  # 1000 steps / n_steps 500
    assert [int(r["env_steps"]) for r in rows] == [500, 1000]
    for row in rows:
        for key in ("J", "R", "c_avg", "c_max", "violation_rate", "train_c_avg"):
            assert math.isfinite(float(row[key])), key
    summary = json.loads((d / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["algo"] == algo
    for key in SUMMARY_KEYS:
        assert isinstance(summary[key], (int, float)) and math.isfinite(summary[key]), key
    assert summary["env_steps"] == 1000 and summary["episode_length"] == 500
    assert summary["c_max"] >= summary["c_avg"] >= 0.0
    assert 0.0 <= summary["violation_rate"] <= 1.0
    assert json.loads((d / "config.json").read_text())["algo"] == algo


def test_learning_curve_png_is_written(runs):
    png = runs["roscom-ppo"].run_dir / "learning_curve.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("algo", ["roscom-ppo", "ppo"])
def test_saved_model_loads_predicts_and_reproduces_the_summary(runs, algo):
    d = runs[algo].run_dir
    config, model = load_run(d)
    obs = np.zeros(8, dtype=np.float32)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == ((1,) if algo != "ppo" else (2,))
    assert np.all(np.abs(action) <= 1.0)
    fast = deterministic_policy(model)
    rng = np.random.default_rng(0)
    for o in rng.normal(size=(20, 8)).astype(np.float32):
        assert np.array_equal(fast(o), model.predict(o, deterministic=True)[0])
    evaluation = evaluate_run(d)  # same episodes and seed as the final evaluation
    summary = json.loads((d / "summary.json").read_text())
    for key in ("J", "R", "c_avg", "c_max", "violation_rate"):
        assert evaluation[key] == pytest.approx(summary[key], rel=1e-9, abs=1e-12), key
    assert (d / "evaluation.json").is_file()


def test_safety_layer_keeps_cost_below_bare_ppo(runs):
    # The bare task with random initial policy leaves the circle; both safe wrappers stay near it.
    bare = runs["ppo"].summary["train_c_avg"]
    for algo in ("roscom-ppo", "atacom-ppo"):
        assert runs[algo].summary["train_c_avg"] < 0.2 * bare


def test_tensorboard_logs_every_epochs_metrics(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    config = TrainConfig.for_env("circle", algo="roscom-ppo", seed=4, total_steps=300, n_steps=100, batch_size=50,
                                 ppo_epochs=1, epoch_eval_episodes=1, eval_episodes=1, tensorboard=True,
                                 env_kwargs={"max_episode_steps": 50})
    result = train(config, tmp_path / "run", progress=False, log=None, plot=False)
    events = EventAccumulator(str(tmp_path / "run" / "tensorboard")).Reload()
    j = events.Scalars("eval/J")
    assert [e.step for e in j] == [100, 200, 300]
    np.testing.assert_allclose([e.value for e in j], [row["J"] for row in result.rows], rtol=1e-6)
    assert {"eval/c_avg", "eval/violation_rate", "train/episode_cost", "train/policy_gradient_loss"} <= \
        set(events.Tags()["scalars"])


def test_tensorboard_missing_is_named_before_the_run_folder_is_made(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "tensorboard", None)
    with pytest.raises(MissingDependencyError, match=r"roscom-opt\[tensorboard\]"):
        train(TrainConfig(algo="atacom-ppo", total_steps=10, tensorboard=True), tmp_path / "run", log=None)
    assert not (tmp_path / "run").exists()


def test_existing_run_folder_is_not_overwritten_silently(runs):
    d = runs["atacom-ppo"].run_dir
    with pytest.raises(FileExistsError, match="--overwrite"):
        train(TrainConfig(algo="atacom-ppo", total_steps=10), d, log=None)


def test_an_interrupted_run_keeps_its_rows_and_model(tmp_path):
    def log(line):
        if line.startswith("epoch 1/"):
            raise KeyboardInterrupt

    config = TrainConfig(algo="atacom-ppo", total_steps=1500, epoch_eval_episodes=0)
    with pytest.raises(KeyboardInterrupt):
        train(config, tmp_path, progress=False, log=log)
    with open(tmp_path / "metrics.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["epochs"] == 1
    load_run(tmp_path)


def test_atomic_model_save_leaves_no_temp_file_on_failure(tmp_path):
    class Broken:
        def save(self, path):
            open(path, "wb").write(b"partial")
            raise RuntimeError("disk full")

    target = tmp_path / "model.zip"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        save_model_atomic(Broken(), target)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["model.zip"]
