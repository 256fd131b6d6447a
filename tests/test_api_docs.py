"""The API reference builds from the docstrings without a warning, and documents the public API."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_api_reference_builds_without_warnings(tmp_path):
    pytest.importorskip("pdoc")
    if shutil.which("bash") is None:
        pytest.skip("no bash")
    env = dict(os.environ, PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]))
    run = subprocess.run(["bash", str(ROOT / "scripts" / "api_docs.sh"), str(tmp_path)], capture_output=True,
                         text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "Warn" not in run.stderr, run.stderr[-3000:]
    layer = (tmp_path / "roscom_opt" / "layer.html").read_text()
    assert "command" in layer and "alpha" in layer  # SafetyLayer.command and its signature
    assert (tmp_path / "roscom_opt" / "adapter.html").is_file()
    assert "functions" in (tmp_path / "roscom_opt" / "manifold.html").read_text()
