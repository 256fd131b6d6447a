"""Every notebook runs top to bottom at a small budget (set through environment variables) and shows
the figures it promises; the README's way of running them works."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
SMALL = {"ROSCOM_NB_SAMPLES": "20000", "ROSCOM_NB_STEPS": "300", "ROSCOM_NB_TRAIN_STEPS": "1000"}
# The figures each notebook's text promises: 01 the bound curves and the circle of Fig. 6; 02 the
# tightened set, then with the exploration path; 03 the learning curves; 04 the rollout frames and
# the mallet height against what the cost charges.
FIGURES = {"01_safety_bounds": 2, "02_define_your_constraint": 2, "03_train_circle": 1, "04_air_hockey": 2}


def _small_budget(monkeypatch):
    for key, value in SMALL.items():
        monkeypatch.setenv(key, value)
    # The kernel's inline backend is what displays figures; MPLBACKEND=Agg would silently drop them.
    monkeypatch.delenv("MPLBACKEND", raising=False)


def test_every_notebook_is_listed():
    assert {p.stem for p in NOTEBOOKS} == set(FIGURES)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_and_shows_its_figures(path, tmp_path, monkeypatch):
    _small_budget(monkeypatch)
    nb = nbformat.read(path, as_version=4)
    assert all(not cell.get("outputs") for cell in nb.cells if cell.cell_type == "code"), "commit without outputs"
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
    figures = sum("image/png" in o.get("data", {}) for o in outputs)
    assert figures == FIGURES[path.stem]


def test_the_readme_commands_open_and_execute_the_notebooks(tmp_path, monkeypatch):
    """`jupyter lab` and `jupyter nbconvert --execute` come with the notebooks extra (in dev)."""
    pytest.importorskip("nbconvert")
    pytest.importorskip("jupyterlab")
    _small_budget(monkeypatch)
    jupyter = [sys.executable, "-m", "jupyter"]
    assert subprocess.run(jupyter + ["lab", "--version"], capture_output=True, text=True, check=True).stdout.strip()
    first = NOTEBOOKS[0]
    subprocess.run(jupyter + ["nbconvert", "--to", "notebook", "--execute", "--output-dir", str(tmp_path), str(first)],
                   capture_output=True, text=True, check=True, env=dict(os.environ), timeout=600)
    executed = nbformat.read(tmp_path / first.name, as_version=4)
    assert any(cell.get("outputs") for cell in executed.cells if cell.cell_type == "code")
