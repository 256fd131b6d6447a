"""Sweep configs: unknown keys and names raise the typed error naming them, and the shipped configs are valid."""
from pathlib import Path

import pytest

from roscom_opt.cli import main
from roscom_opt.errors import InvalidParameterError
from roscom_opt.experiments.sweep_config import load_sweep, parse_sweep

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("text, key", [
    ('bogus = 1', "'bogus'"),
    ('[train]\nlearning_rate = 0.1', "'learning_rate'"),
    ('[train]\nseed = 3', "'seed'"),
    ('[train]\ntotal_steps = "many"', "'total_steps'"),
    ('[variants.x]\nalgo = "cpo"\nhorizon = 3', "'horizon'"),
])
def test_bad_config_keys_raise_the_typed_error_naming_the_key(text, key):
    data = {"algorithms": ["ppo"], "tasks": ["circle"], "seeds": 1}
    import tomllib

    extra = tomllib.loads(text)
    for name, value in extra.items():
        data[name] = value
    with pytest.raises(InvalidParameterError, match=key):
        parse_sweep(data, "test.toml")


def test_bad_config_via_the_cli_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('algorithms = ["ppo"]\ntasks = ["circle"]\nseeds = 1\nworkerz = 3\n')
    assert main(["sweep", str(bad), "--out", str(tmp_path / "s")]) == 2
    assert "'workerz'" in capsys.readouterr().err
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("algorithms: [roscom-ppo, sac]\ntasks: [circle]\nseeds: 1\n")
    pytest.importorskip("yaml")
    assert main(["sweep", str(unknown), "--out", str(tmp_path / "s")]) == 2
    assert "'sac'" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_the_shipped_configs_are_valid():
    # protocol.toml is the pre-registration, not a sweep (tests/test_protocol.py checks it).
    shipped = {p.name: load_sweep(p) for p in sorted((ROOT / "configs").glob("*.toml")) if p.name != "protocol.toml"}
    assert {"circle_atacom.toml", "circle_cmdp.toml", "air_hockey.toml", "smoke.toml"} <= set(shipped)
    assert shipped["circle_cmdp.toml"].comparisons == [["roscom-ppo", "cpo", "pcpo"]]
    hockey = {r.label: r.config["cost_limit"] for r in shipped["air_hockey.toml"].runs}
    assert hockey["cpo"] == 25 and hockey["cpo-d5"] == 5 and hockey["pcpo-d5"] == 5
    both = load_sweep([ROOT / "configs/circle_atacom.toml", ROOT / "configs/circle_cmdp.toml"])
    assert len(both.runs) == 4 * 20  # 3 + 2 algorithms x 20 seeds, the ROSCOM-PPO runs shared
