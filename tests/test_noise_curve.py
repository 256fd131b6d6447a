"""The noise-std curve from a fake sweep folder: gaps against scipy, the floor, the files."""
import csv
import json
import math

import numpy as np
import pytest
from scipy import stats

from roscom_opt.experiments.claims import ClaimsInputError, collect_runs
from roscom_opt.experiments.config import TrainConfig
from roscom_opt.experiments.noise_curve import noise_floor, noise_gaps, write_noise_curve


def _run(folder, label, algo, seed, std, J, c_avg, violation_rate=0.0, status="completed"):
    run_dir = folder / "circle" / label / f"seed{seed}"
    run_dir.mkdir(parents=True)
    kwargs = {} if std == 0.05 else {"env_kwargs": {"noise_std": std}}
    config = TrainConfig.for_env("circle", algo=algo, seed=seed, **kwargs).to_dict()
    (run_dir / "config.json").write_text(json.dumps(config))
    (run_dir / "summary.json").write_text(json.dumps({"status": status, "J": J, "c_avg": c_avg,
                                                      "violation_rate": violation_rate, "wall_time_s": 20.0}))


@pytest.fixture
def noise_sweep(tmp_path):
    rng = np.random.default_rng(1)
    folder = tmp_path / "sweep"
    for std, (r, a) in ((0.05, ("roscom-ppo", "atacom-ppo")), (0.1, ("roscom-std0.1", "atacom-std0.1")),
                        (0.2, ("roscom-std0.2", "atacom-std0.2"))):
        for seed in range(4):
            _run(folder, r, "roscom-ppo", seed, std, 20 + rng.normal(), noise_floor(std) + 1e-4 * rng.random())
            _run(folder, a, "atacom-ppo", seed, std, 14 + rng.normal(), noise_floor(std) * 1.3 + 1e-3 * rng.random(),
                 0.1 + 0.01 * seed)
    _run(folder, "roscom-std0.01", "roscom-ppo", 0, 0.01, 20.0, 0.008)  # its ATACOM arm has not run: left out
    return folder


def test_gaps_are_welch_and_the_floor_is_e_abs_eps(noise_sweep):
    assert noise_floor(0.05) == pytest.approx(0.0399, abs=1e-4)
    rng = np.random.default_rng(0)
    assert noise_floor(0.2) == pytest.approx(np.mean(np.abs(rng.normal(0, 0.2, 400_000))), rel=5e-3)
    runs = collect_runs([noise_sweep])
    rows = noise_gaps(runs)
    assert [r["std"] for r in rows] == [0.05, 0.1, 0.2]
    for row in rows:
        r = runs.values("circle", row["labels"]["roscom"], "c_avg")
        a = runs.values("circle", row["labels"]["atacom"], "c_avg")
        ref = stats.ttest_ind(r, a, equal_var=False)
        low, high = ref.confidence_interval(0.95)
        gap = row["gap_c_avg"]
        assert gap["p"] == pytest.approx(ref.pvalue, rel=1e-9)
        assert (gap["ci_low"], gap["ci_high"]) == (pytest.approx(low, rel=1e-9), pytest.approx(high, rel=1e-9))
        # ATACOM sits 30% above the floor, ROSCOM on it
        assert row["atacom"]["c_avg_excess"]["relative"] == pytest.approx(0.3, abs=0.05)
        assert abs(row["roscom"]["c_avg_excess"]["mean"]) < 1e-4
        assert row["gap_J"]["diff"] > 3 and row["gap_violation_rate"]["diff"] < 0


def test_files_and_a_mislabelled_std(noise_sweep, tmp_path):
    written, rows = write_noise_curve([noise_sweep], tmp_path / "out")
    names = {p.name for p in written}
    assert names == {"noise_gap.png", "noise_gap.csv", "noise_gap.json"}
    assert (tmp_path / "out" / "noise_gap.png").stat().st_size > 20_000
    with open(tmp_path / "out" / "noise_gap.csv") as f:
        lines = list(csv.DictReader(f))
    assert len(lines) == 3 * 4
    excess = [line for line in lines if line["metric"] == "c_avg_excess" and line["std"] == "0.2"][0]
    assert float(excess["atacom_mean"]) == pytest.approx(rows[2]["atacom"]["c_avg_excess"]["mean"], rel=1e-5)
    assert math.isclose(float(excess["gap"]), rows[2]["gap_c_avg"]["diff"], rel_tol=1e-5)
    _run(noise_sweep, "atacom-std0.01", "atacom-ppo", 0, 0.05, 14.0, 0.05)  # labelled 0.01, trained at 0.05
    with pytest.raises(ClaimsInputError, match="atacom-std0.01 should have noise std 0.01"):
        noise_gaps(collect_runs([noise_sweep]))


def test_no_complete_std_is_an_error(tmp_path):
    folder = tmp_path / "lonely"
    _run(folder, "roscom-std0.1", "roscom-ppo", 0, 0.1, 20.0, 0.08)
    with pytest.raises(ClaimsInputError, match="no noise std has completed runs"):
        write_noise_curve([folder], tmp_path / "out")
