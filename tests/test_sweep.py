"""``roscom sweep``: the grid, sweep.json, skipping finished runs, resuming interrupted ones, and refusing a
run folder trained with another config.

The smoke sweep (``configs/smoke.toml``, the ``smoke`` fixture of conftest) is trained once; the tests
that change it work on copies.
"""
import json
import shutil
from pathlib import Path

import pytest

from roscom_opt.cli import main
from roscom_opt.errors import InvalidParameterError
from roscom_opt.experiments.checkpoints import run_state
from roscom_opt.experiments.config import TrainConfig
from roscom_opt.experiments.sweep import check_run_folder
from roscom_opt.experiments.sweep_config import load_sweep
from roscom_opt.experiments.sweep_record import read_sweep
from roscom_opt.experiments.training import train

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
    pytest.mark.filterwarnings("ignore:.*batch_size"),
]

ROOT = Path(__file__).resolve().parents[1]
SMOKE = (ROOT / "configs" / "smoke.toml").read_text()  # 2 algorithms x 2 seeds, 2 epochs of 200 steps
RUNS = [f"circle/{a}/seed{s}" for a in ("ppo", "ppo-lag") for s in (0, 1)]
RUN_FILES = {"config.json", "metrics.csv", "checkpoint.zip", "checkpoint.json", "model.zip", "summary.json",
             "learning_curve.png", "train.log"}


def test_local_sweep_writes_every_run_and_sweep_json(smoke):
    _, sweep_dir = smoke
    record = read_sweep(sweep_dir)
    assert [r["key"] for r in sorted(record["runs"], key=lambda r: r["key"])] == sorted(RUNS)
    assert record["counts"] == {"completed": 4} and record["backend"] == "local"
    assert record["comparisons"] == [["ppo", "ppo-lag"]] and record["seeds"] == [0, 1]
    for run in record["runs"]:
        run_dir = sweep_dir / run["run_dir"]
        assert RUN_FILES <= {p.name for p in run_dir.iterdir()}
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["status"] == "completed" and summary["env_steps"] == 400
        config = json.loads((run_dir / "config.json").read_text())
        assert config["torch_threads"] == 1 and config["algo"] == run["algo"] and config["seed"] == run["seed"]
        assert run["action"] == "trained" and run["J"] == summary["J"]


def test_rerun_skips_the_finished_runs_without_retraining(smoke, tmp_path):
    config, original = smoke
    sweep_dir = tmp_path / "copy"
    shutil.copytree(original, sweep_dir)
    before = {p: p.stat().st_mtime_ns for p in sweep_dir.rglob("*") if p.is_file() and p.name != "sweep.json"}
    assert main(["sweep", str(config), "--out", str(sweep_dir), "--no-plot"]) == 0
    after = {p: p.stat().st_mtime_ns for p in before}
    assert after == before
    record = read_sweep(sweep_dir)
    assert {r["action"] for r in record["runs"]} == {"skipped"} and record["counts"] == {"completed": 4}
    assert [h["counts"] for h in record["history"]] == [{"completed": 4}]  # the first invocation


def test_interrupted_runs_are_resumed(smoke, tmp_path):
    config_path, original = smoke
    sweep_dir = tmp_path / "copy"
    shutil.copytree(original, sweep_dir)
    spec = load_sweep(config_path)

    # circle/ppo/seed1: a real interruption after the first epoch's checkpoint (Ctrl-C at epoch 2).
    run = next(r for r in spec.runs if r.key == "circle/ppo/seed1")
    run_dir = run.run_dir(sweep_dir)
    shutil.rmtree(run_dir)

    def stop_at_epoch_2(message):
        if message.startswith("epoch 2/"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(TrainConfig.from_dict(run.config), run_dir, progress=False, log=stop_at_epoch_2)
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "interrupted"
    assert run_state(run_dir) == "resumable"
    # circle/ppo-lag/seed0: killed before its summary was written (only the checkpoint is left).
    killed = sweep_dir / "circle/ppo-lag/seed0"
    (killed / "summary.json").unlink()
    (killed / "model.zip").unlink()
    untouched = sweep_dir / "circle/ppo/seed0/model.zip"
    mtime = untouched.stat().st_mtime_ns

    assert main(["sweep", str(config_path), "--out", str(sweep_dir), "--workers", "2", "--no-plot"]) == 0
    record = {r["key"]: r for r in read_sweep(sweep_dir)["runs"]}
    assert record["circle/ppo/seed1"]["action"] == "resumed"
    assert record["circle/ppo/seed1"]["resumed_from_epochs"] == [1]
    assert record["circle/ppo-lag/seed0"]["action"] == "resumed"
    assert record["circle/ppo-lag/seed0"]["resumed_from_epochs"] == [2]
    assert record["circle/ppo/seed0"]["action"] == "skipped" and untouched.stat().st_mtime_ns == mtime
    for key in ("circle/ppo/seed1", "circle/ppo-lag/seed0"):
        summary = json.loads((sweep_dir / key / "summary.json").read_text())
        assert summary["status"] == "completed" and summary["env_steps"] == 400
        lines = (sweep_dir / key / "metrics.csv").read_text().splitlines()
        assert [line.split(",")[0] for line in lines[1:]] == ["1", "2"]


def test_a_run_folder_from_before_a_new_config_key_is_still_the_same_run(smoke, tmp_path, capsys):
    """A config.json without a key TrainConfig gained later ran with that key's default."""
    config, original = smoke
    sweep_dir = tmp_path / "copy"
    shutil.copytree(original, sweep_dir)
    run = sweep_dir / "circle/ppo/seed0"
    data = json.loads((run / "config.json").read_text())
    del data["tensorboard"]
    (run / "config.json").write_text(json.dumps(data))
    assert main(["sweep", str(config), "--out", str(sweep_dir), "--no-plot"]) == 0
    record = {r["key"]: r for r in read_sweep(sweep_dir)["runs"]}
    assert record["circle/ppo/seed0"]["action"] == "skipped"


@pytest.mark.parametrize("text", ['{"eta": ', "[1, 2]", '{"bogus": 1}'])
def test_a_run_folder_with_an_unreadable_config_is_named(tmp_path, text):
    (tmp_path / "config.json").write_text(text)
    with pytest.raises(InvalidParameterError, match="config.json cannot be read"):
        check_run_folder(tmp_path, {})


def test_a_run_folder_with_another_config_is_refused(smoke, tmp_path, capsys):
    config, original = smoke
    changed = tmp_path / "changed.toml"
    changed.write_text(SMOKE.replace("total_steps = 400", "total_steps = 600"))
    assert main(["sweep", str(changed), "--out", str(original), "--no-plot"]) == 2
    assert "total_steps" in capsys.readouterr().err
