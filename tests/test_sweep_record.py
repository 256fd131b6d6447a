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


def test_a_book_with_an_export_folder_copies_each_run_as_it_completes(smoke, tmp_path):
    from roscom_opt.experiments.sweep_config import load_sweep
    from roscom_opt.experiments.sweep_record import SweepBook

    import shutil

    config, shared = smoke
    sweep_dir = tmp_path / "sweep"  # a copy: the book rewrites sweep.json
    shutil.copytree(shared, sweep_dir)
    spec = load_sweep(config)
    live = tmp_path / "live"
    book = SweepBook(spec, sweep_dir, "local", 1, export=live)
    first, second = spec.runs[0], spec.runs[1]
    book.update(first.key, status="running")
    assert not live.exists()  # nothing finished yet
    book.update(first.key, status="completed")
    assert (live / first.run_dir(".") / "summary.json").is_file()
    assert not (live / second.run_dir(".")).exists()  # only what has completed
    assert read_sweep(live)["runs"][0]["status"] == "completed"
