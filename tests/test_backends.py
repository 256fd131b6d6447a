"""Sweep backends: Ray gives the files and numbers of the local process pool, and its absence is named."""
import json
import sys
from pathlib import Path

import pytest

from roscom_opt.errors import MissingDependencyError
from roscom_opt.experiments.sweep import run_sweep
from roscom_opt.experiments.sweep_config import load_sweep
from roscom_opt.experiments.sweep_record import read_sweep

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
    pytest.mark.filterwarnings("ignore:.*batch_size"),
]


def _files(sweep_dir: Path) -> set[str]:
    return {str(p.relative_to(sweep_dir)) for p in sweep_dir.rglob("*")
            if p.is_file() and p.name != "sweep.json" and "plots" not in p.parts}


def test_ray_backend_gives_the_same_result_files(smoke, tmp_path):
    pytest.importorskip("ray", reason="the ray backend needs Ray (pip install 'roscom-opt[distributed]')")
    config, local = smoke
    sweep_dir = tmp_path / "ray"
    result = run_sweep(load_sweep(config), sweep_dir, backend="ray", workers=2, log=None)
    assert result.ok and result.record["backend"] == "ray"
    assert _files(sweep_dir) == _files(local)
    for key in (r["key"] for r in read_sweep(local)["runs"]):  # the same per-run function and seeds: the same numbers
        a = json.loads((local / key / "summary.json").read_text())
        b = json.loads((sweep_dir / key / "summary.json").read_text())
        assert a["env_steps"] == b["env_steps"] and a["J"] == pytest.approx(b["J"], rel=1e-6)


def test_ray_absent_is_a_clear_error(smoke, tmp_path, monkeypatch):
    config, _ = smoke
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(MissingDependencyError, match="needs Ray"):
        run_sweep(load_sweep(config), tmp_path / "x", backend="ray", log=None)
    assert not (tmp_path / "x").exists()
