"""The README's example runs as written and prints what it promises."""
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_example_runs(tmp_path, monkeypatch, capsys):
    if not README.is_file():
        pytest.skip("README not shipped with this install")
    code = re.search(r"```python\n(.*?)```", README.read_text(), re.S).group(1)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    lines = capsys.readouterr().out.strip().splitlines()
    assert "-0.1332" in lines[0]
    err, kept = lines[1].split()
    assert float(err) < 2e-3 and kept == "True"
    assert (tmp_path / "controller_c" / "main.c").is_file()
