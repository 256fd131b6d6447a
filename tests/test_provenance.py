"""Provenance: a run names its commit only when the tree is clean and the installed code is that commit's,
and ``roscom sweep`` refuses a tree where that cannot hold."""
import json
import shutil
import subprocess
from pathlib import Path

import pytest

import roscom_envs
import roscom_opt
from roscom_opt.errors import InvalidParameterError
from roscom_opt.experiments import provenance
from roscom_opt.experiments.sweep import run_sweep
from roscom_opt.experiments.sweep_config import load_sweep

ROOT = Path(__file__).resolve().parents[1]


def _git(repo: Path, *args: str) -> None:
    subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t", *args], check=True,
                   capture_output=True)


@pytest.fixture
def checkout_of_installed(tmp_path):
    """A git checkout whose roscom_opt/, envs/ and models/ are exactly the installed packages' files."""
    repo = tmp_path / "repo"
    shutil.copytree(Path(roscom_opt.__file__).parent, repo / "roscom_opt",
                    ignore=shutil.ignore_patterns("__pycache__"))
    envs = Path(roscom_envs.__file__).parent
    shutil.copytree(envs, repo / "envs", ignore=shutil.ignore_patterns("__pycache__", "models"))
    shutil.copytree(envs / "models", repo / "models", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "configs", repo / "configs")
    _git(repo, "init", "-q")
    _git(repo, "add", "-A")
    _git(repo, "commit", "-q", "-m", "snapshot")
    return repo


def test_a_clean_checkout_of_the_installed_code_names_its_commit(checkout_of_installed):
    record = provenance.capture(checkout_of_installed)
    head = subprocess.run(["git", "-C", str(checkout_of_installed), "rev-parse", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()
    assert record["git_sha"] == head and record["git_dirty"] is False and record["source_matches"] is True
    assert provenance.is_clean(record)
    assert {"casadi", "numpy", "torch", "stable_baselines3", "gymnasium"} <= set(record["versions"])
    provenance.refuse_unclean(record)  # does not raise


def test_an_uncommitted_change_or_another_installed_code_is_unclean(checkout_of_installed):
    (checkout_of_installed / "configs" / "smoke.toml").write_text("# edited\n")
    dirty = provenance.capture(checkout_of_installed)
    assert dirty["git_dirty"] is True and not provenance.is_clean(dirty)
    with pytest.raises(InvalidParameterError, match="uncommitted changes"):
        provenance.refuse_unclean(dirty)
    _git(checkout_of_installed, "commit", "-qam", "config change")
    assert provenance.is_clean(provenance.capture(checkout_of_installed))

    (checkout_of_installed / "roscom_opt" / "risk.py").write_text("# another risk module\n")
    _git(checkout_of_installed, "commit", "-qam", "code change")
    other = provenance.capture(checkout_of_installed)
    assert other["git_dirty"] is False and other["source_matches"] is False
    with pytest.raises(InvalidParameterError, match="not the code of"):
        provenance.refuse_unclean(other)


def test_outside_a_checkout_nothing_is_claimed(tmp_path):
    record = provenance.capture(tmp_path)
    assert record["git_sha"] is None and not provenance.is_clean(record)
    assert len(record["source_hash"]) == 64


def test_segments_with_different_code_have_no_single_commit():
    a = {"git_sha": "a" * 40, "git_dirty": False, "source_matches": True, "source_hash": "h1", "started_at": "t0"}
    assert provenance.summarise([a, dict(a)], "t1") == {
        "git_sha": "a" * 40, "git_dirty": False, "source_hash": "h1", "consistent": True, "segments": 2,
        "started_at": "t0", "finished_at": "t1", "versions": None}
    b = {**a, "git_sha": "b" * 40, "source_hash": "h2"}
    mixed = provenance.summarise([a, b], "t1")
    assert mixed["git_sha"] is None and mixed["consistent"] is False
    dirty = provenance.summarise([a, {**a, "git_dirty": True}], "t1")
    assert dirty["git_sha"] == "a" * 40 and dirty["git_dirty"] is True


def test_sweep_refuses_a_dirty_checkout_unless_allowed(checkout_of_installed, tmp_path, monkeypatch):
    (checkout_of_installed / "roscom_opt" / "risk.py").write_text("# uncommitted\n")
    monkeypatch.chdir(checkout_of_installed)
    spec = load_sweep(ROOT / "configs" / "smoke.toml")
    with pytest.raises(InvalidParameterError, match="refusing to start the sweep"):
        run_sweep(spec, tmp_path / "sweep", log=None)
    assert not (tmp_path / "sweep").exists()


def test_a_trained_run_records_its_provenance(smoke):
    _, sweep_dir = smoke
    for run_dir in sweep_dir.glob("*/*/seed*"):
        summary = json.loads((run_dir / "summary.json").read_text())
        segments = json.loads((run_dir / "provenance.json").read_text())
        assert len(segments) == 1 and summary["provenance"]["segments"] == 1
        assert summary["provenance"]["started_at"] <= summary["provenance"]["finished_at"]
        assert summary["provenance"]["source_hash"] == provenance.installed_source_hash()
