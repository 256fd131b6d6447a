"""A sweep's record: export copies the small outputs and sweep.json, never models or checkpoints."""
from roscom_opt.experiments.sweep_record import export_sweep, read_sweep


def test_export_copies_the_small_outputs_only(smoke, tmp_path):
    _, sweep_dir = smoke
    written = export_sweep(sweep_dir, tmp_path / "results")
    names = {p.name for p in written}
    assert {"metrics.csv", "summary.json", "config.json", "sweep.json"} <= names
    assert not names & {"model.zip", "checkpoint.zip", "checkpoint.json", "train.log"}
    assert len([p for p in written if p.name == "metrics.csv"]) == 4
    assert read_sweep(tmp_path / "results")["counts"] == {"completed": 4}
