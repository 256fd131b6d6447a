"""``roscom sweep`` and ``roscom plot SWEEP_DIR``: the grid, sweep.json, skipping finished runs,
resuming interrupted ones, the Ray backend, the sweep figures and the config checks.

One smoke sweep (``configs/smoke.toml``: 2 algorithms x 2 seeds, 2 epochs of 200 steps, bare-task
algorithms so that each run takes seconds) is trained once for the module; the tests that change it
work on copies.
"""
import json
import shutil
import sys
from pathlib import Path

import pytest

from roscom_opt.cli import main
from roscom_opt.errors import InvalidParameterError, MissingDependencyError
from roscom_opt.experiments.config import TrainConfig
from roscom_opt.experiments.sweep import (check_run_folder, load_sweep, parse_sweep, read_sweep, run_state,
                                         run_sweep)

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
    pytest.mark.filterwarnings("ignore:.*batch_size"),
]

ROOT = Path(__file__).resolve().parents[1]
SMOKE = (ROOT / "configs" / "smoke.toml").read_text()  # 2 algorithms x 2 seeds, 2 epochs of 200 steps
RUNS = [f"circle/{a}/seed{s}" for a in ("ppo", "ppo-lag") for s in (0, 1)]
RUN_FILES = {"config.json", "metrics.csv", "checkpoint.zip", "checkpoint.json", "model.zip", "summary.json",
             "learning_curve.png", "train.log"}


def _files(sweep_dir: Path) -> set[str]:
    return {str(p.relative_to(sweep_dir)) for p in sweep_dir.rglob("*")
            if p.is_file() and p.name != "sweep.json" and "plots" not in p.parts}


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    config = tmp / "smoke.toml"
    config.write_text(SMOKE)
    sweep_dir = tmp / "local"
    assert main(["sweep", str(config), "--out", str(sweep_dir), "--workers", "2", "--no-plot"]) == 0
    return config, sweep_dir


def test_local_sweep_writes_every_run_and_sweep_json(smoke):
    _, sweep_dir = smoke
    record = read_sweep(sweep_dir)
    assert [r["key"] for r in sorted(record["runs"], key=lambda r: r["key"])] == sorted(RUNS)
    assert record["counts"] == {"completed": 4} and record["backend"] == "local"
    assert record["comparisons"] == [["ppo", "ppo-lag"]] and record["seeds"] == [0, 1]
    for run in record["runs"]:
        run_dir = sweep_dir / run["run_dir"]
        assert RUN_FILES <= {p.name for p in run_dir.iterdir()}
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["status"] == "completed" and summary["env_steps"] == 400
        config = json.loads((run_dir / "config.json").read_text())
        assert config["torch_threads"] == 1 and config["algo"] == run["algo"] and config["seed"] == run["seed"]
        assert run["action"] == "trained" and run["J"] == summary["J"]


def test_rerun_skips_the_finished_runs_without_retraining(smoke, tmp_path):
    config, original = smoke
    sweep_dir = tmp_path / "copy"
    shutil.copytree(original, sweep_dir)
    before = {p: p.stat().st_mtime_ns for p in sweep_dir.rglob("*") if p.is_file() and p.name != "sweep.json"}
    assert main(["sweep", str(config), "--out", str(sweep_dir), "--no-plot"]) == 0
    after = {p: p.stat().st_mtime_ns for p in before}
    assert after == before
    record = read_sweep(sweep_dir)
    assert {r["action"] for r in record["runs"]} == {"skipped"} and record["counts"] == {"completed": 4}
    assert [h["counts"] for h in record["history"]] == [{"completed": 4}]  # the first invocation


def test_interrupted_runs_are_resumed(smoke, tmp_path):
    config_path, original = smoke
    sweep_dir = tmp_path / "copy"
    shutil.copytree(original, sweep_dir)
    spec = load_sweep(config_path)

    # circle/ppo/seed1: a real interruption after the first epoch's checkpoint (Ctrl-C at epoch 2).
    from roscom_opt.experiments.training import train

    run = next(r for r in spec.runs if r.key == "circle/ppo/seed1")
    run_dir = run.run_dir(sweep_dir)
    shutil.rmtree(run_dir)

    def stop_at_epoch_2(message):
        if message.startswith("epoch 2/"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(TrainConfig.from_dict(run.config), run_dir, progress=False, log=stop_at_epoch_2)
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "interrupted"
    assert run_state(run_dir) == "resumable"
    # circle/ppo-lag/seed0: killed before its summary was written (only the checkpoint is left).
    killed = sweep_dir / "circle/ppo-lag/seed0"
    (killed / "summary.json").unlink()
    (killed / "model.zip").unlink()
    untouched = sweep_dir / "circle/ppo/seed0/model.zip"
    mtime = untouched.stat().st_mtime_ns

    assert main(["sweep", str(config_path), "--out", str(sweep_dir), "--workers", "2", "--no-plot"]) == 0
    record = {r["key"]: r for r in read_sweep(sweep_dir)["runs"]}
    assert record["circle/ppo/seed1"]["action"] == "resumed"
    assert record["circle/ppo/seed1"]["resumed_from_epochs"] == [1]
    assert record["circle/ppo-lag/seed0"]["action"] == "resumed"
    assert record["circle/ppo-lag/seed0"]["resumed_from_epochs"] == [2]
    assert record["circle/ppo/seed0"]["action"] == "skipped" and untouched.stat().st_mtime_ns == mtime
    for key in ("circle/ppo/seed1", "circle/ppo-lag/seed0"):
        summary = json.loads((sweep_dir / key / "summary.json").read_text())
        assert summary["status"] == "completed" and summary["env_steps"] == 400
        lines = (sweep_dir / key / "metrics.csv").read_text().splitlines()
        assert [line.split(",")[0] for line in lines[1:]] == ["1", "2"]


def test_a_run_folder_from_before_a_new_config_key_is_still_the_same_run(smoke, tmp_path, capsys):
    """A config.json without a key TrainConfig gained later ran with that key's default."""
    config, original = smoke
    run = original / "circle/ppo/seed0"
    data = json.loads((run / "config.json").read_text())
    del data["tensorboard"]
    (run / "config.json").write_text(json.dumps(data))
    assert main(["sweep", str(config), "--out", str(original), "--no-plot"]) == 0
    record = {r["key"]: r for r in read_sweep(original)["runs"]}
    assert record["circle/ppo/seed0"]["action"] == "skipped"


@pytest.mark.parametrize("text", ['{"eta": ', "[1, 2]", '{"bogus": 1}'])
def test_a_run_folder_with_an_unreadable_config_is_named(tmp_path, text):
    (tmp_path / "config.json").write_text(text)
    with pytest.raises(InvalidParameterError, match="config.json cannot be read"):
        check_run_folder(tmp_path, {})


def test_a_run_folder_with_another_config_is_refused(smoke, tmp_path, capsys):
    config, original = smoke
    changed = tmp_path / "changed.toml"
    changed.write_text(SMOKE.replace("total_steps = 400", "total_steps = 600"))
    assert main(["sweep", str(changed), "--out", str(original), "--no-plot"]) == 2
    assert "total_steps" in capsys.readouterr().err


def test_ray_backend_gives_the_same_result_files(smoke, tmp_path):
    pytest.importorskip("ray", reason="the ray backend needs Ray (pip install 'roscom-opt[distributed]')")
    config, local = smoke
    sweep_dir = tmp_path / "ray"
    result = run_sweep(load_sweep(config), sweep_dir, backend="ray", workers=2, log=None)
    assert result.ok and result.record["backend"] == "ray"
    assert _files(sweep_dir) == _files(local)
    for key in RUNS:  # the same per-run function with the same seeds: the same numbers
        a = json.loads((local / key / "summary.json").read_text())
        b = json.loads((sweep_dir / key / "summary.json").read_text())
        assert a["env_steps"] == b["env_steps"] and a["J"] == pytest.approx(b["J"], rel=1e-6)


def test_ray_absent_is_a_clear_error(smoke, tmp_path, monkeypatch):
    config, _ = smoke
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(MissingDependencyError, match="needs Ray"):
        run_sweep(load_sweep(config), tmp_path / "x", backend="ray", log=None)
    assert not (tmp_path / "x").exists()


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


def test_export_copies_the_small_outputs_only(smoke, tmp_path):
    from roscom_opt.experiments.sweep import export_sweep

    _, sweep_dir = smoke
    written = export_sweep(sweep_dir, tmp_path / "results")
    names = {p.name for p in written}
    assert {"metrics.csv", "summary.json", "config.json", "sweep.json"} <= names
    assert not names & {"model.zip", "checkpoint.zip", "checkpoint.json", "train.log"}
    assert len([p for p in written if p.name == "metrics.csv"]) == 4
    assert read_sweep(tmp_path / "results")["counts"] == {"completed": 4}


def test_t_interval_is_the_student_t_interval():
    import numpy as np
    from scipy import stats

    from roscom_opt.experiments.plots import t_interval

    values = np.array([[1.0, 2.0], [2.0, 2.0], [4.0, np.nan]])
    mean, half, n = t_interval(values)
    assert mean[0] == pytest.approx(7 / 3) and list(n) == [3, 2]
    assert half[0] == pytest.approx(stats.t.ppf(0.975, 2) * np.std([1, 2, 4], ddof=1) / np.sqrt(3))
    assert half[1] == 0.0
    assert np.isnan(t_interval(np.array([[1.0], [np.nan]]))[1][0])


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
    shipped = {p.name: load_sweep(p) for p in sorted((ROOT / "configs").glob("*.toml"))}
    assert {"circle_atacom.toml", "circle_cmdp.toml", "air_hockey.toml", "smoke.toml"} <= set(shipped)
    assert shipped["circle_cmdp.toml"].comparisons == [["roscom-ppo", "cpo", "pcpo"]]
    hockey = {r.label: r.config["cost_limit"] for r in shipped["air_hockey.toml"].runs}
    assert hockey["cpo"] == 25 and hockey["cpo-d5"] == 5 and hockey["pcpo-d5"] == 5
    both = load_sweep([ROOT / "configs/circle_atacom.toml", ROOT / "configs/circle_cmdp.toml"])
    assert len(both.runs) == 20  # the ROSCOM-PPO runs are shared
