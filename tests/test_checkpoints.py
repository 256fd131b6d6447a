"""Checkpoints: what an interrupted run folder holds, its state, and a damaged or missing checkpoint.zip
refused with an error naming the file. (Kills and SIGTERM mid-run are in test_resume.)"""
import json
import shutil

import pytest

from roscom_opt.cli import main
from roscom_opt.errors import CheckpointError
from roscom_opt.experiments.checkpoints import load_checkpoint, run_state
from roscom_opt.experiments.config import TrainConfig
from roscom_opt.experiments.training import read_run_config, resume, train

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
    pytest.mark.filterwarnings("ignore:.*batch_size"),
]


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """A bare-task PPO run stopped by Ctrl-C in its second epoch, so that checkpoint.zip holds epoch 1."""
    run_dir = tmp_path_factory.mktemp("checkpoints") / "run"

    def stop_at_epoch_2(message):
        if message.startswith("epoch 2/"):
            raise KeyboardInterrupt

    config = TrainConfig(algo="ppo", total_steps=600, n_steps=200, batch_size=50, ppo_epochs=1,
                         epoch_eval_episodes=0, eval_episodes=1)
    with pytest.raises(KeyboardInterrupt):
        train(config, run_dir, progress=False, log=stop_at_epoch_2, plot=False)
    return run_dir


def _copy(run_dir, tmp_path):
    return shutil.copytree(run_dir, tmp_path / run_dir.name)


def test_an_interrupted_run_holds_the_checkpoint_of_its_last_complete_epoch(interrupted):
    model, state = load_checkpoint(interrupted, read_run_config(interrupted))
    assert state["epoch"] == json.loads((interrupted / "checkpoint.json").read_text())["epoch"] == 1
    assert model.num_timesteps == state["env_steps"] == 200


def test_run_state_tells_completed_resumable_and_fresh_folders_apart(interrupted, tmp_path):
    assert run_state(interrupted) == "resumable"
    assert run_state(tmp_path) == "fresh"
    (tmp_path / "summary.json").write_text(json.dumps({"status": "completed"}))
    assert run_state(tmp_path) == "completed"


def test_a_truncated_checkpoint_is_a_checkpoint_error_naming_the_file(interrupted, tmp_path, capsys):
    run = _copy(interrupted, tmp_path)
    zip_path = run / "checkpoint.zip"
    zip_path.write_bytes(zip_path.read_bytes()[: zip_path.stat().st_size // 2])
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    with pytest.raises(CheckpointError, match="checkpoint.zip"):
        resume(run, log=None)
    assert main(["train", "--resume", str(run), "--no-progress"]) == 1
    assert "checkpoint.zip" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before  # nothing else touched


def test_a_run_folder_without_a_checkpoint_cannot_be_resumed(interrupted, tmp_path):
    run = _copy(interrupted, tmp_path)
    (run / "checkpoint.zip").unlink()
    with pytest.raises(CheckpointError, match="no checkpoint.zip"):
        resume(run, log=None)
    with pytest.raises(FileNotFoundError, match="config.json"):
        resume(tmp_path / "nowhere", log=None)
