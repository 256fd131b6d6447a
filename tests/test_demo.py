"""``roscom demo``: ROSCOM-PPO and ATACOM-PPO trained, evaluated, and set side by side."""
import json

import pytest

from roscom_opt.experiments.demo import DEMO_ALGORITHMS, format_comparison, run_demo

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
]


def test_demo_writes_the_comparison_of_both_runs(tmp_path):
    comparison = run_demo(total_steps=1000, run_root=tmp_path, progress=False, log=None)
    assert list(comparison["runs"]) == list(DEMO_ALGORITHMS)
    assert json.loads((tmp_path / "comparison.json").read_text())["runs"].keys() == comparison["runs"].keys()
    assert (tmp_path / "comparison.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in DEMO_ALGORITHMS:
        assert comparison["runs"][name]["env_steps"] == 1000
        assert json.loads((tmp_path / name / "summary.json").read_text())["status"] == "completed"
    lines = format_comparison(comparison).splitlines()
    assert lines[0].split()[0] == "algo" and [line.split()[0] for line in lines[1:3]] == list(DEMO_ALGORITHMS)
