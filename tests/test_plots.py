"""Sweep figures: the Student-t band, and `roscom plot SWEEP_DIR` drawing the comparisons, table and bounds."""
import json

import numpy as np
import pytest
from scipy import stats

from roscom_opt.cli import main
from roscom_opt.experiments.plots import t_interval

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
    pytest.mark.filterwarnings("ignore:.*batch_size"),
]


def test_plot_sweep_writes_the_comparisons_and_the_bound_figures(smoke, tmp_path, capsys):
    _, sweep_dir = smoke
    out = tmp_path / "plots"
    assert main(["plot", str(sweep_dir), "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"circle_ppo_vs_ppo-lag.png", "bounds_inequality.png", "bounds_equality.png", "circle_bands.png",
            "final.md", "final.json"} <= names
    assert all((out / n).stat().st_size > 10_000 for n in names if n.endswith(".png"))
    table = json.loads((out / "final.json").read_text())
    rows = table["comparisons"][0]["rows"]
    assert rows["ppo"]["n"] == 2 and rows["ppo-lag"]["n"] == 2
    assert "± " in (out / "final.md").read_text() and "training violation rate" in (out / "final.md").read_text()


def test_t_interval_is_the_student_t_interval():
    values = np.array([[1.0, 2.0], [2.0, 2.0], [4.0, np.nan]])
    mean, half, n = t_interval(values)
    assert mean[0] == pytest.approx(7 / 3) and list(n) == [3, 2]
    assert half[0] == pytest.approx(stats.t.ppf(0.975, 2) * np.std([1, 2, 4], ddof=1) / np.sqrt(3))
    assert half[1] == 0.0
    assert np.isnan(t_interval(np.array([[1.0], [np.nan]]))[1][0])
