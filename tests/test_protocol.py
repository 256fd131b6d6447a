"""The analysis protocol: configs/protocol.toml is valid, bad entries are named, and a family's table is
confirmatory only when its runs are complete, match the sweep config, name one clean commit and that commit
holds the same protocol."""
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from roscom_opt.experiments.claims import ClaimsInputError, collect_runs
from roscom_opt.experiments.claims_report import write_claims
from roscom_opt.experiments.protocol import family_table, load_protocol
from roscom_opt.experiments.statistics import holm
from roscom_opt.experiments.sweep_config import load_sweep

ROOT = Path(__file__).resolve().parents[1]


def test_the_committed_protocol_is_valid_and_names_unused_seeds():
    protocol = load_protocol(ROOT / "configs" / "protocol.toml")
    assert set(protocol.families) == {"fig7", "fig10", "table2", "panda_ppo", "panda_lag"}
    assert protocol.tests.alpha == 0.05 and protocol.tests.permutation_resamples >= 100_000
    for family in protocol.families.values():
        spec = load_sweep(ROOT / family.sweep)
        assert spec.seeds == family.seeds and {family.a, family.b} <= set(spec.algorithms)
        assert min(family.seeds) >= 100  # the exploratory sweeps used seeds 0-19
    assert {r.config["total_steps"] for r in load_sweep(ROOT / "configs" / "confirm_table2.toml").runs} == {600000}


@pytest.mark.parametrize("edit, message", [
    (("metric = \"J\"", "metric = \"Jay\""), "family 'fig7', claim 'fig7-reward': metric 'Jay'"),
    (("test = \"fisher\"", "test = \"chi2\""), "claim 'fig7-reach': test 'chi2'"),
    (("pool_commits = false", "pool_commits = false\nowner = 1"), "unknown key 'owner'"),
    (("alpha = 0.05", "alpha = 5"), "alpha must lie in (0, 1)"),
])
def test_a_bad_protocol_names_the_family_claim_and_key(tmp_path, edit, message):
    text = (ROOT / "configs" / "protocol.toml").read_text().replace(*edit, 1)
    path = tmp_path / "protocol.toml"
    path.write_text(text)
    with pytest.raises(ClaimsInputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_protocol(path)


def _git(repo, *args):
    return subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t", *args], check=True,
                          capture_output=True, text=True).stdout.strip()


@pytest.fixture
def repo_with_fig7_runs(tmp_path):
    """A git checkout holding the protocol and fig7's sweep config, and fig7's 20 runs naming its commit."""
    repo = tmp_path / "repo"
    (repo / "configs").mkdir(parents=True)
    for name in ("protocol.toml", "confirm_fig7.toml"):
        shutil.copy(ROOT / "configs" / name, repo / "configs" / name)
    _git(repo, "init", "-q")
    _git(repo, "add", "-A")
    _git(repo, "commit", "-qm", "protocol")
    sha = _git(repo, "rev-parse", "HEAD")
    runs = tmp_path / "runs"
    rng = np.random.default_rng(0)
    for run in load_sweep(repo / "configs" / "confirm_fig7.toml").runs:
        roscom = run.label == "roscom-ppo"
        folder = run.run_dir(runs)
        folder.mkdir(parents=True)
        (folder / "config.json").write_text(json.dumps(run.config))
        summary = {"status": "completed", "J": float(rng.normal(22 if roscom else 14, 1)),
                   "c_avg": float(rng.normal(0.040 if roscom else 0.06, 0.002)),
                   "train_c_avg": float(rng.normal(0.041 if roscom else 0.07, 0.002)),
                   "violation_rate": 0.0 if roscom else float(rng.uniform(0.1, 0.2)),
                   "train_violation_rate": float(rng.uniform(0, 1e-3)) if roscom else float(rng.uniform(0.1, 0.2)),
                   "provenance": {"git_sha": sha, "git_dirty": False}}
        (folder / "summary.json").write_text(json.dumps(summary))
    return repo, runs, sha


def test_a_complete_clean_family_is_confirmatory_with_holm_over_its_claims(repo_with_fig7_runs):
    repo, runs, _ = repo_with_fig7_runs
    protocol = load_protocol(repo / "configs" / "protocol.toml")
    table = family_table(protocol.families["fig7"], protocol, collect_runs([runs]))
    assert table["kind"] == "confirmatory" and table["reasons"] == []
    rows = {r["id"]: r for r in table["claims"]}
    assert [r["p_adjusted"] for r in table["claims"]] == pytest.approx(holm([r["p"] for r in table["claims"]]))
    assert rows["fig7-train-violations"]["test"] == "permutation" and rows["fig7-reach"]["test"] == "fisher"
    assert rows["fig7-reward"]["verdict"] == "reproduced" and rows["fig7-final-cost"]["verdict"] == "reproduced"
    assert rows["fig7-reach"]["arm_a"]["mean"] == 1.0 and rows["fig7-reach"]["arm_b"]["mean"] == 0.0


def test_a_family_is_exploratory_when_its_protocol_changed_or_runs_are_missing_or_dirty(repo_with_fig7_runs):
    repo, runs, sha = repo_with_fig7_runs
    path = repo / "configs" / "protocol.toml"
    text = path.read_text()
    assert 'direction = "higher"\ntest = "fisher"' in text
    path.write_text(text.replace('direction = "higher"\ntest = "fisher"', 'direction = "lower"\ntest = "fisher"'))
    protocol = load_protocol(path)
    table = family_table(protocol.families["fig7"], protocol, collect_runs([runs]))
    assert table["kind"] == "exploratory"
    assert any(f"at commit {sha[:8]} differ" in r for r in table["reasons"])

    _git(repo, "checkout", "-q", "--", "configs/protocol.toml")
    shutil.rmtree(runs / "circle" / "atacom-ppo" / "seed109")
    dirty = runs / "circle" / "roscom-ppo" / "seed100" / "summary.json"
    summary = json.loads(dirty.read_text())
    summary["provenance"]["git_dirty"] = True
    dirty.write_text(json.dumps(summary))
    protocol = load_protocol(path)
    reasons = family_table(protocol.families["fig7"], protocol, collect_runs([runs]))["reasons"]
    assert any("1 of 20 planned runs have not completed" in r for r in reasons)
    assert any("seed100 does not name one clean commit" in r for r in reasons)


def test_write_claims_puts_the_families_first_and_leaves_their_runs_out_of_the_exploratory_tables(
        repo_with_fig7_runs, tmp_path):
    repo, runs, _ = repo_with_fig7_runs
    md, _, table = write_claims([runs], tmp_path / "out", protocol=repo / "configs" / "protocol.toml")
    text = md.read_text()
    assert text.index("# Protocol families") < text.index("# Exploratory tables")
    assert "[confirmatory]" in text and table["families"][0]["family"] == "fig7"
    assert table["claims"] == []  # every run is planned by fig7, so nothing is left to explore
