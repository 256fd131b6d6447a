"""The README's examples run as written and print what they promise."""
import re
import shutil
import subprocess
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _examples() -> list[str]:
    if not README.is_file():
        pytest.skip("README not shipped with this install")
    return re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def _run(code: str, tmp_path, monkeypatch, capsys) -> list[str]:
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    return capsys.readouterr().out.strip().splitlines()


def test_readme_example_runs(tmp_path, monkeypatch, capsys):
    lines = _run(_examples()[0], tmp_path, monkeypatch, capsys)
    assert "-0.1332" in lines[0]
    err, kept = lines[1].split()
    assert float(err) < 2e-3 and kept == "True"


@pytest.mark.skipif(shutil.which("make") is None or shutil.which("cc") is None, reason="no make or C compiler")
def test_readme_controller_commands_build_and_run(tmp_path, monkeypatch):
    """The README's `roscom codegen ... --controller` and `make` lines, as written, from the repository root."""
    from roscom_opt.cli import main

    (block,) = [b for b in re.findall(r"```bash\n(.*?)```", README.read_text(), re.S) if "make -C arm_c" in b]
    codegen, build = (line.split("#")[0].split() for line in block.strip().splitlines())
    assert codegen[:2] == ["roscom", "codegen"]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "examples").symlink_to(README.parent / "examples")
    assert main(codegen[1:]) == 0
    run = subprocess.run(" ".join(build), shell=True, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "100000 steps" in run.stdout and "ns per step" in run.stdout


def test_readme_urdf_example_keeps_the_flange_above_the_tightened_table(tmp_path, monkeypatch, capsys):
    (line,) = _run(_examples()[1], tmp_path, monkeypatch, capsys)
    lowest, bound = (float(v) for v in re.findall(r"\d+\.\d+", line))
    assert bound == pytest.approx(0.3 + 0.01 * 2.665214, abs=1e-4)
    # the exploration comes within 2 mm of the tightened bound, and stays above it
    assert bound <= lowest < bound + 2e-3


def test_readme_adapter_example_keeps_the_gripper_above_the_tightened_table(tmp_path, monkeypatch, capsys):
    pytest.importorskip("panda_gym")
    (block,) = [b for b in _examples() if "ro.adapt(" in b]
    lines = [line for line in _run(block, tmp_path, monkeypatch, capsys) if line.startswith("lowest")]
    lowest = float(re.findall(r"\d+\.\d+", lines[0])[0])
    assert 0.05 + 0.01 * 2.665214 - 2e-3 <= lowest < 0.2  # above the tightened table, and it went down towards it
