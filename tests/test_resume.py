"""Nothing lost: checkpoints after every epoch, a kill or SIGTERM mid-run, and ``roscom train --resume``.

The two training subprocesses start together (module fixture), so that their imports overlap.
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

import roscom_envs  # noqa: F401  (registers the ids)
from roscom_opt.cli import main
from roscom_opt.experiments import load_run, read_metrics
from roscom_opt.experiments.checkpoints import load_checkpoint
from roscom_opt.experiments.training import read_run_config, resume

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
]

TOTAL_STEPS, N_STEPS = 3000, 250
EPOCHS = TOTAL_STEPS // N_STEPS
STARTUP_TIMEOUT_S = 120  # imports and the first epochs on a loaded 2-core machine


def _launch(run_dir, total_steps, tmp):
    """``roscom train`` in a subprocess that imports this checkout (the test process's sys.path)."""
    config = tmp / f"{run_dir.name}.json"
    # No per-epoch evaluations and fewer SGD passes: they only slow the test down.
    config.write_text(json.dumps({"epoch_eval_episodes": 0, "ppo_epochs": 3}))
    argv = [sys.executable, "-m", "roscom_opt.cli", "train", "--env", "circle", "--algo", "roscom-ppo",
            "--total-steps", str(total_steps), "--n-steps", str(N_STEPS), "--eval-episodes", "1", "--no-progress",
            "--run-dir", str(run_dir), "--config", str(config)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    log = open(tmp / f"{run_dir.name}.log", "w")
    return subprocess.Popen(argv, env=env, cwd=tmp, stdout=log, stderr=subprocess.STDOUT), log


def _epoch(run_dir):
    try:
        return json.loads((run_dir / "checkpoint.json").read_text())["epoch"]
    except FileNotFoundError:
        return 0


def _signal_at_checkpoints(plan):
    """Send each process its signal as soon as its run has checkpointed the epoch given; one loop
    for all, so that no run trains on (or finishes) while another is being waited for."""
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    waiting = dict(plan)
    while waiting and time.monotonic() < deadline:
        for name, (proc, run_dir, epoch, signum) in list(waiting.items()):
            assert proc.poll() is None, f"{name} training exited with {proc.returncode} before epoch {epoch}"
            if _epoch(run_dir) >= epoch:
                proc.send_signal(signum)
                del waiting[name]
        time.sleep(0.02)
    assert not waiting, f"no checkpoint within {STARTUP_TIMEOUT_S} s from {sorted(waiting)}"


@pytest.fixture(scope="module")
def signalled(tmp_path_factory):
    """A run SIGKILLed after checkpoint 2 and one SIGTERMed after checkpoint 1: {name: (exit code, run dir)}."""
    tmp = tmp_path_factory.mktemp("resume")
    killed, terminated = tmp / "killed", tmp / "terminated"
    kill_proc, kill_log = _launch(killed, TOTAL_STEPS, tmp)
    term_proc, term_log = _launch(terminated, 100 * TOTAL_STEPS, tmp)  # still training when signalled
    try:
        _signal_at_checkpoints({"killed": (kill_proc, killed, 2, signal.SIGKILL),
                                "terminated": (term_proc, terminated, 1, signal.SIGTERM)})
        yield {"killed": (kill_proc.wait(60), killed), "terminated": (term_proc.wait(60), terminated)}
    finally:
        for proc, log in ((kill_proc, kill_log), (term_proc, term_log)):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            log.close()


@pytest.fixture(scope="module")
def killed(signalled):
    returncode, run_dir = signalled["killed"]
    assert returncode == -signal.SIGKILL
    return run_dir


def test_sigterm_stops_training_gracefully(signalled):
    returncode, run_dir = signalled["terminated"]
    assert returncode == 128 + signal.SIGTERM
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["checkpoint_epoch"] >= 1
    _, state = load_checkpoint(run_dir, read_run_config(run_dir))
    assert state["epoch"] == summary["checkpoint_epoch"]
    load_run(run_dir)  # and the model reached


def _copy(run_dir, tmp_path):
    return shutil.copytree(run_dir, tmp_path / run_dir.name)


def test_a_killed_run_leaves_its_checkpoint_and_rows_readable(killed):
    info = json.loads((killed / "checkpoint.json").read_text())
    config = read_run_config(killed)
    model, state = load_checkpoint(killed, config)
    assert state["epoch"] >= info["epoch"] >= 2  # the zip may be one epoch ahead of its json, never behind
    assert model.num_timesteps == state["env_steps"] == state["epoch"] * N_STEPS
    rows = read_metrics(killed / "metrics.csv")
    assert list(rows["epoch"][:state["epoch"]]) == list(range(1, state["epoch"] + 1))


def test_resume_completes_the_run_with_one_row_per_epoch(killed, tmp_path):
    run = _copy(killed, tmp_path)
    handler = signal.getsignal(signal.SIGTERM)
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert signal.getsignal(signal.SIGTERM) is handler  # train's SIGTERM handler is gone again
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert summary["env_steps"] == TOTAL_STEPS and summary["epochs"] == EPOCHS
    assert summary["resumed_from_epochs"][0] >= 2
    rows = read_metrics(run / "metrics.csv")
    assert list(rows["epoch"]) == list(range(1, EPOCHS + 1))  # the lost epoch's row is not repeated
    assert list(rows["env_steps"]) == [N_STEPS * k for k in range(1, EPOCHS + 1)]
    assert json.loads((run / "checkpoint.json").read_text())["epoch"] == EPOCHS
    assert (run / "learning_curve.png").is_file()
    load_run(run)
    with pytest.raises(FileExistsError, match="completed"):
        resume(run, log=None)


def test_resume_refuses_options_that_would_change_the_config(killed, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--resume", str(killed), "--total-steps", "10"])
    assert exc.value.code == 2 and "--total-steps" in capsys.readouterr().err
