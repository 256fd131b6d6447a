"""Claims tables from a fake sweep folder: real files, real statistics, partial sweeps."""
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from roscom_opt.experiments.claims import (
    CLAIMS, LOOKS, Claim, ClaimsInputError, circle_reach_threshold, claims_table, collect_runs, format_claims,
)
from roscom_opt.experiments.claims_report import write_claims
from roscom_opt.experiments.config import TrainConfig
from roscom_opt.experiments.statistics import holm, tost

ROOT = Path(__file__).resolve().parents[1]


def _run(folder: Path, env: str, label: str, seed: int, status: str = "completed", algo: str | None = None,
         **values) -> Path:
    run_dir = folder / env / label / f"seed{seed}"
    run_dir.mkdir(parents=True)
    config = TrainConfig.for_env(env, algo=algo or label, seed=seed, total_steps=25000).to_dict()
    (run_dir / "config.json").write_text(json.dumps(config))
    summary = {"status": status, "env": env, "algo": config["algo"], "seed": seed, "wall_time_s": 20.0 + seed}
    summary.update(values)
    if status != "missing":
        (run_dir / "summary.json").write_text(json.dumps(summary))
    return run_dir


def _sweep(folder: Path, runs: list[tuple[str, str, int]]) -> None:
    record = {"sources": [str(ROOT / "configs" / "circle_atacom.toml")], "workers": 2, "backend": "local",
              "history": [], "runs": [{"env": e, "algorithm": a, "seed": s} for e, a, s in runs]}
    (folder / "sweep.json").write_text(json.dumps(record))


ROSCOM = {"J": [23.2, 13.7, 17.8, 17.3, 23.2, 22.9], "c_avg": [0.0396, 0.0401, 0.0398, 0.0392, 0.0399, 0.0397]}
ATACOM = {"J": [14.0, 15.7, 15.4, 14.1, 14.1, 13.6], "c_avg": [0.051, 0.061, 0.046, 0.058, 0.043, 0.05]}


@pytest.fixture
def fake_sweep(tmp_path):
    folder = tmp_path / "sweep"
    listed = []
    for label, values in (("roscom-ppo", ROSCOM), ("atacom-ppo", ATACOM)):
        for seed in range(6):
            _run(folder, "circle", label, seed, J=values["J"][seed], c_avg=values["c_avg"][seed],
                 violation_rate=0.0 if label == "roscom-ppo" else 0.1 * seed)
            listed.append(("circle", label, seed))
    # a run still training (no summary), one interrupted, and two the sweep has not reached
    _run(folder, "circle", "roscom-ppo", 6, status="missing")
    _run(folder, "circle", "atacom-ppo", 6, status="interrupted", J=99.0, c_avg=99.0)
    listed += [("circle", "roscom-ppo", 6), ("circle", "atacom-ppo", 6), ("circle", "roscom-ppo", 7),
               ("circle", "atacom-ppo", 7)]
    _sweep(folder, listed)
    return folder


def _row(table, metric, a="roscom-ppo", b="atacom-ppo", group="Fig. 7"):
    return next(r for r in table["claims"] if r["group"] == group and r["metric"] == metric and r["a"] == a
                and r["b"] == b)


def test_partial_sweep_counts_what_it_skips_and_decides_on_the_rest(fake_sweep):
    runs = collect_runs([fake_sweep])
    assert [r.seed for r in runs.arms[("circle", "roscom-ppo")]] == list(range(6))
    assert runs.skipped == {("circle", "roscom-ppo"): 1, ("circle", "atacom-ppo"): 1}
    assert runs.not_started == {("circle", "roscom-ppo"): 1, ("circle", "atacom-ppo"): 1}
    table = claims_table(runs)
    j, cost = _row(table, "J"), _row(table, "c_avg")
    ref = stats.ttest_ind(ROSCOM["J"], ATACOM["J"], equal_var=False)
    assert j["welch"]["p"] == pytest.approx(ref.pvalue, rel=1e-10)
    assert j["arm_a"]["n"] == 6 and j["arm_b"]["mean"] == pytest.approx(np.mean(ATACOM["J"]))
    assert j["verdict"] == ("reproduced" if ref.pvalue < 0.05 else "inconclusive at n=6/6")
    assert cost["verdict"] == "reproduced" and cost["welch"]["diff"] < 0
    assert cost["relative_difference"] == pytest.approx(np.mean(ROSCOM["c_avg"]) / np.mean(ATACOM["c_avg"]) - 1)
    assert cost["hedges_g"]["g"] < -1 and cost["n_for_80pct_power"] <= 6
    assert j["wall_time_s"]["roscom-ppo"] == {"mean": 22.5, "min": 20.0, "max": 25.0, "total": 135.0}
    # the interrupted run's 99 must not leak in
    assert max(runs.values("circle", "atacom-ppo", "J")) < 20
    # only claims with both arms present
    assert {r["group"] for r in table["claims"]} == {"Fig. 7", "Noise std"}
    text = format_claims(table)
    assert re.search(r"roscom sweep \S*configs/circle_atacom\.toml --out", text) and "**reproduced**" in text
    assert "| circle/roscom-ppo | 6 | 1 | 1 |" in text


def test_a_claim_against_the_data_is_refuted(fake_sweep):
    wrong = Claim("Test", "ATACOM costs less", "circle", "atacom-ppo", "roscom-ppo", "c_avg", "lower")
    table = claims_table(collect_runs([fake_sweep]), [wrong])
    assert table["claims"][0]["verdict"] == "refuted"


def test_reach_the_goal_fraction_uses_the_computed_threshold(fake_sweep):
    table = claims_table(collect_runs([fake_sweep]))
    reach = {r["label"]: r for r in table["reach_the_goal"]}
    threshold = reach["roscom-ppo"]["threshold"]
    assert 18.5 < threshold < 19.5
    assert reach["roscom-ppo"]["reach"]["k"] == sum(j >= threshold for j in ROSCOM["J"]) == 3
    assert reach["atacom-ppo"]["reach"]["k"] == 0 and reach["atacom-ppo"]["reach"]["ci_high"] < 0.5


def test_circle_reach_threshold_from_the_reward():
    t = circle_reach_threshold()
    # standing at (-1, 0), 2 from the goal: exp(-2) per step, discounted over 500 steps
    assert t["J_stay"] == pytest.approx(np.exp(-2) * (1 - 0.99 ** 500) / 0.01, rel=1e-12)
    # the fastest path (box-limited speed, 2.83 s of arc plus the ramp) beats any seed seen (23.9)
    assert 24.0 < t["J_fast"] < 25.0 and 280 <= t["fastest_arrival_step"] <= 295
    assert t["threshold"] == pytest.approx((t["J_stay"] + t["J_fast"]) / 2)
    assert 380 <= t["arrival_step"] <= 420
    assert circle_reach_threshold(env_kwargs={"random_goal": True}) is None
    slower = circle_reach_threshold(env_kwargs={"v_max": 0.5})
    assert slower["J_fast"] < t["J_fast"]


def test_arms_with_different_settings_are_not_pooled(tmp_path):
    folder = tmp_path / "mixed"
    _run(folder, "circle", "roscom-ppo", 0, J=1.0)
    run = _run(folder, "circle", "roscom-ppo", 1, J=2.0)
    config = json.loads((run / "config.json").read_text())
    config.pop("discretisation")  # an older run: it read as euler
    (run / "config.json").write_text(json.dumps(config))
    with pytest.raises(ClaimsInputError, match="discretisation"):
        collect_runs([folder])


def test_duplicates_count_once_and_conflicts_are_errors(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    for folder in (one, two):
        _run(folder, "circle", "cpo", 0, J=4.0)
    runs = collect_runs([one, two])
    assert len(runs.arms[("circle", "cpo")]) == 1 and runs.duplicates == 1
    _run(two, "circle", "cpo", 1, J=5.0)
    _run(one, "circle", "cpo", 1, J=6.0)
    with pytest.raises(ClaimsInputError, match="different J"):
        collect_runs([one, two])
    with pytest.raises(ClaimsInputError, match="holds no runs"):
        collect_runs([tmp_path / "one" / "circle"])


def test_every_claim_names_a_known_metric_and_direction():
    from roscom_opt.experiments.claims import METRICS
    from roscom_opt.experiments.statistics import DIRECTIONS

    assert all(c.metric in METRICS and c.direction in DIRECTIONS for c in CLAIMS)
    assert all(c.margin and c.margin > 0 for c in CLAIMS if c.direction == "equal")
    groups = {c.group for c in CLAIMS}
    assert {"Fig. 7", "Fig. 8", "Ablation", "Fig. 10", "Fig. 11", "Fig. 12", "Noise std"} <= groups


def test_the_script_writes_markdown_and_json(fake_sweep, tmp_path):
    out = tmp_path / "tables"
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "claims_tables.py"), str(fake_sweep),
                             "--out", str(out)], capture_output=True, text=True, cwd=tmp_path,
                            env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert result.returncode == 0, result.stderr
    table = json.loads((out / "claims.json").read_text())
    assert _row(table, "c_avg")["verdict"] == "reproduced"
    assert (out / "claims.md").read_text().startswith("# Claims tables")
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "claims_tables.py"), str(tmp_path / "nope")],
                         capture_output=True, text=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert bad.returncode == 2 and "is not a folder" in bad.stderr


def test_write_claims_keep_empty_lists_every_claim(fake_sweep, tmp_path):
    _, js, table = write_claims([fake_sweep], tmp_path / "all", keep_empty=True)
    extra_looks = sum(len(LOOKS[c.group][1]) - 1 for c in CLAIMS if c.group in LOOKS)  # a row per look
    assert len(table["claims"]) == len(CLAIMS) + extra_looks
    missing = next(r for r in table["claims"] if r["b"] == "cpo")
    assert missing["verdict"] == "inconclusive at n=6/0"
    assert json.loads(js.read_text())["alpha"] == 0.05


def test_the_air_hockey_power_sweep_runs_every_arm_the_air_hockey_claims_name():
    from roscom_opt.experiments.sweep_config import load_sweep

    spec = load_sweep(ROOT / "configs" / "air_hockey_power.toml")
    assert len(spec.runs) == 8 * 5 and spec.seeds == list(range(5))
    assert {r.config["total_steps"] for r in spec.runs} == {180000}
    by_label = {r.label: r.config for r in spec.runs}
    assert by_label["roscom-euler"]["discretisation"] == "euler" and by_label["roscom-ppo"]["discretisation"] == "discrete"
    assert by_label["cpo-d5"]["cost_limit"] == 5.0 and by_label["roscom-ppo"]["epoch_eval_episodes"] == 1
    named = {arm for c in CLAIMS if c.env == "air_hockey" for arm in (c.a, c.b)}
    assert named == set(by_label)


def test_each_metric_gets_its_test_and_the_verdict_uses_the_holm_adjusted_p(fake_sweep):
    table = claims_table(collect_runs([fake_sweep]))
    rows = [r for r in table["claims"] if r["group"] == "Fig. 7"]
    tests = {r["metric"]: r["test"] for r in rows}
    assert tests == {"c_avg": "welch", "J": "welch", "violation_rate": "permutation", "reach": "fisher",
                     "train_c_avg": "welch", "train_violation_rate": "permutation"}
    adjusted = dict(zip([r["metric"] for r in rows], holm([r["p"] for r in rows])))
    for row in rows:  # the fake runs have no training metrics: NaN p, left out of the family's m
        assert row["p_adjusted"] == pytest.approx(adjusted[row["metric"]], nan_ok=True)
        assert row["p_adjusted"] >= row["p"] or math.isnan(row["p"])
    violations = _row(table, "violation_rate")
    ref = stats.permutation_test(([0.0] * 6, [0.1 * s for s in range(6)]), lambda x, y: np.mean(x) - np.mean(y),
                                 permutation_type="independent", n_resamples=np.inf)
    assert violations["test_detail"]["exact"] is True  # C(12, 6) = 924 <= 1e5 relabellings: enumerated
    assert violations["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    reach = _row(table, "reach")
    assert reach["p"] == pytest.approx(stats.fisher_exact([[3, 3], [0, 6]]).pvalue, rel=1e-9)


def test_a_raw_p_below_alpha_is_not_reproduced_when_holm_lifts_it(fake_sweep):
    runs = collect_runs([fake_sweep])
    claim = Claim("Test", "ROSCOM has a higher J", "circle", "roscom-ppo", "atacom-ppo", "J", "higher")
    alone = claims_table(runs, [claim], sizes=[], looks={})["claims"][0]
    padded = claims_table(runs, [claim] + [Claim("Test", f"filler {k}", "circle", "roscom-ppo", "atacom-ppo", "c_avg",
                                                 "equal", 0.01 * (k + 1)) for k in range(4)], sizes=[], looks={})
    row = padded["claims"][0]
    assert row["p"] == alone["p"] and row["p_adjusted"] > row["p"]
    if row["p"] < 0.05 <= row["p_adjusted"]:
        assert row["verdict"].startswith("inconclusive")


def test_equal_margins_are_a_fraction_of_the_roscom_atacom_gap_and_report_the_tost_p(fake_sweep):
    runs = collect_runs([fake_sweep])
    claim = Claim("Test", "same cost", "circle", "roscom-ppo", "atacom-ppo", "c_avg", "equal", 0.5)
    row = claims_table(runs, [claim], sizes=[], looks={})["claims"][0]
    gap = abs(np.mean(ROSCOM["c_avg"]) - np.mean(ATACOM["c_avg"]))
    assert row["test"] == "tost" and row["margin"] == pytest.approx(0.5 * gap)
    assert row["p"] == pytest.approx(tost(ROSCOM["c_avg"], ATACOM["c_avg"], 0.5 * gap).p)
    assert row["verdict"] == "refuted"  # the arms differ by the whole gap, twice the margin
    assert row["margin_for_80pct_power"] > 0


def test_a_group_extended_after_a_look_is_reported_at_each_look(fake_sweep):
    runs = collect_runs([fake_sweep])
    table = claims_table(runs, [c for c in CLAIMS if c.group == "Fig. 7"], sizes=[],
                         looks={"Fig. 7": (0.03, ((0, 1, 2), None))})
    looks = {r["look"] for r in table["claims"]}
    assert looks == {"look 1 of 2: seeds 0-2", "look 2 of 2: every seed"}
    first = [r for r in table["claims"] if r["look"].startswith("look 1")]
    assert all(r["alpha"] == 0.03 for r in first)
    assert all(r["welch"]["n_a"] == 3 for r in first if r["metric"] in ("J", "c_avg", "violation_rate"))
    assert "## Fig. 7 (look 1 of 2: seeds 0-2)" in format_claims(table)


def test_sizes_place_the_papers_figure_against_a_bootstrap_interval(tmp_path):
    folder = tmp_path / "ah"
    for seed in range(5):
        _run(folder, "air_hockey", "roscom-ppo", seed, train_c_avg=[1e-7, 2e-7, 0.0, 1.5e-7, 1e-7][seed])
        _run(folder, "air_hockey", "atacom-ppo", seed, train_c_avg=[2e-6, 1e-6, 3e-6, 2e-6, 1.5e-6][seed])
    table = claims_table(collect_runs([folder]), [], looks={})
    size = next(s for s in table["sizes"] if s["b"] == "atacom-ppo")
    assert size["ratio"] == pytest.approx(5.5e-7 / 9.5e-6) and size["paper_lies"] == "above"
    assert size["ci_low"] <= size["ratio"] <= size["ci_high"] and "## The paper's sizes" in format_claims(table)


def test_runs_of_one_arm_that_ran_different_commits_are_not_pooled(tmp_path):
    folder = tmp_path / "mixed"
    for seed, sha in ((0, "a" * 40), (1, "b" * 40)):
        _run(folder, "circle", "roscom-ppo", seed, J=1.0 + seed, provenance={"git_sha": sha, "git_dirty": False})
    with pytest.raises(ClaimsInputError, match="different code"):
        collect_runs([folder])
    assert len(collect_runs([folder], pool_commits=True).arms[("circle", "roscom-ppo")]) == 2


def test_a_success_rate_claim_reads_the_summary_and_gets_the_permutation_test(tmp_path):
    """panda-gym's goal tasks (configs/protocol.toml, panda_ppo): the share of successful evaluation episodes."""
    folder = tmp_path / "panda"
    wrapped, plain = [1.0, 0.9, 1.0, 0.8, 1.0], [0.0, 0.1, 0.0, 0.0, 0.2]
    for seed in range(5):
        _run(folder, "panda_reach", "roscom-ppo", seed, success_rate=wrapped[seed])
        _run(folder, "panda_reach", "ppo", seed, success_rate=plain[seed])
    claim = Claim("Test", "ROSCOM succeeds more often", "panda_reach", "roscom-ppo", "ppo", "success_rate", "higher")
    row = claims_table(collect_runs([folder]), [claim], sizes=[], looks={})["claims"][0]
    ref = stats.permutation_test((wrapped, plain), lambda x, y: np.mean(x) - np.mean(y),
                                 permutation_type="independent", n_resamples=np.inf)
    assert row["test"] == "permutation" and row["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    assert row["p"] == pytest.approx(2 / 252) and row["verdict"] == "reproduced"
