"""Training end to end: smoke runs of every built-in algorithm, their run folders, interrupts, TensorBoard."""
import csv
import json
import math

import numpy as np
import pytest

from roscom_opt.errors import MissingDependencyError
from roscom_opt.experiments import EPOCH_COLUMNS, TrainConfig, load_run, train

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
]

SUMMARY_KEYS = ("J", "R", "c_avg", "c_max", "violation_rate", "episode_length", "env_steps", "wall_time_s")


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
