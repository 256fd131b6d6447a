"""Sweeps: a grid of algorithms x tasks x seeds (:mod:`.sweep_config`), trained through
:func:`~.training.train`.

Each run goes to ``SWEEP_DIR/<env>/<label>/seed<k>/`` (``label``: the algorithm or variant
name). :func:`run_sweep` runs the grid in a local process pool (``backend="local"``,
``workers`` processes, default ``os.cpu_count()``, one torch thread each) or as Ray tasks
(``backend="ray"``); :mod:`.backends` holds both.

Restarting a sweep skips the runs whose ``summary.json`` says ``completed``, resumes the
others from their ``checkpoint.zip`` (:func:`~.training.resume`) and starts afresh the ones
without a checkpoint. A run folder whose ``config.json`` differs from what the sweep config
asks for is refused (use another sweep folder), so a skipped run is never a different
experiment. ``SWEEP_DIR/sweep.json`` (:mod:`.sweep_record`) lists the grid, the comparisons
and each run's status, rewritten as runs end.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ..errors import InvalidParameterError
from .backends import BACKENDS, import_ray, run_local, run_ray
from .checkpoints import run_state
from .provenance import capture, refuse_unclean
from .config import TrainConfig
from .sweep_config import RunSpec, SweepSpec, default_sweep_dir, load_sweep
from .sweep_record import SweepBook, format_sweep, run_outcome
from .training import log_stdout


@dataclass
class SweepResult:
    sweep_dir: Path
    record: dict[str, Any]

    @property
    def runs(self) -> list[dict[str, Any]]:
        return self.record["runs"]

    @property
    def ok(self) -> bool:
        return all(r["status"] == "completed" for r in self.runs)


def check_run_folder(run_dir: Path, config: Mapping[str, Any]) -> None:
    """Refuse a run folder trained with another config than ``config`` (the sweep's)."""
    path = run_dir / "config.json"
    if not path.is_file():
        return
    try:
        # Read as training reads it: a key TrainConfig gained after that run takes the value it ran with.
        existing = TrainConfig.from_run_file(path).to_dict()
    except (OSError, ValueError) as exc:
        raise InvalidParameterError(f"{path} cannot be read ({exc}); remove the run folder to retrain it") from exc
    diff = sorted(k for k in set(existing) | set(config) if existing.get(k) != config.get(k))
    if diff:
        shown = ", ".join(f"{k}: {existing.get(k)!r} there, {config.get(k)!r} asked" for k in diff[:4])
        raise InvalidParameterError(
            f"{run_dir} holds a run with another config ({shown}); use another sweep folder (--out) or "
            "remove that run folder")


def plan_sweep(spec: SweepSpec, sweep_dir: str | Path) -> list[tuple[RunSpec, str]]:
    """``(run, state)`` for every run of the grid, after checking each existing run folder holds
    the config the sweep asks for (:class:`InvalidParameterError` otherwise)."""
    sweep_dir = Path(sweep_dir)
    plan = []
    for run in spec.runs:
        run_dir = run.run_dir(sweep_dir)
        check_run_folder(run_dir, run.config)
        plan.append((run, run_state(run_dir)))
    return plan


def run_sweep(spec: SweepSpec | str | Path | Sequence[str | Path], sweep_dir: str | Path | None = None, *,
              backend: str = "local", workers: int | None = None, address: str | None = None,
              log: Callable[[str], None] | None = log_stdout, export: str | Path | None = None,
              allow_dirty: bool = False) -> SweepResult:
    """Run every run of the grid that has not completed; write ``sweep.json``; return the record.

    ``backend``: ``"local"`` (a process pool of ``workers`` processes, default ``os.cpu_count()``)
    or ``"ray"`` (Ray tasks of one CPU each; ``address`` joins a running cluster, e.g. ``"auto"``,
    None starts a local Ray with ``num_cpus=workers``). ``export``: a folder that receives each run's
    small files (:data:`~.sweep_record.EXPORT_FILES`) and ``sweep.json`` as soon as the run completes, so that
    a long sweep's finished runs can be committed while it goes on. A failed run is recorded and the others go
    on; Ctrl-C or SIGTERM stops the running runs gracefully (each keeps its checkpoint), records
    them as interrupted and raises :class:`~.backends.SweepInterrupted`.

    Run it from the checkout whose code is installed: a checkout with uncommitted changes to its code or
    configs, or whose code is not the installed package, is refused (:class:`InvalidParameterError`) unless
    ``allow_dirty``, so that every run can name its commit (:mod:`.provenance`; each invocation's record is
    kept in ``sweep.json``). Outside any git checkout the runs record no commit.
    """
    if not isinstance(spec, SweepSpec):
        spec = load_sweep(spec)
    if backend not in BACKENDS:
        raise InvalidParameterError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool) or workers <= 0):
        raise InvalidParameterError(f"workers must be a positive integer, got {workers!r}")
    if address is not None and backend != "ray":
        raise InvalidParameterError("an address is for the ray backend (--backend ray)")
    if backend == "ray":
        import_ray()  # fail before touching the folder
    source = capture()
    if source["git_sha"] is not None and not allow_dirty:
        refuse_unclean(source)
    sweep_dir = Path(sweep_dir) if sweep_dir is not None else default_sweep_dir(spec)
    plan = plan_sweep(spec, sweep_dir)
    # Seed-major order: a sweep cut short has every algorithm on its first seeds.
    todo = sorted(((run, state) for run, state in plan if state != "completed"),
                  key=lambda item: (spec.tasks.index(item[0].env), spec.seeds.index(item[0].seed)))
    workers = workers or os.cpu_count() or 1
    sweep_dir.mkdir(parents=True, exist_ok=True)
    book = SweepBook(spec, sweep_dir, backend, workers, export, source)
    for run, state in plan:
        if state == "completed":
            book.by_key[run.key].update({**run_outcome(run.run_dir(sweep_dir), "skipped")})
    book.write()
    if log is not None:
        done = len(plan) - len(todo)
        resumable = sum(state == "resumable" for _, state in todo)
        log(f"sweep {spec.name}: {len(plan)} runs ({done} completed already, {resumable} to resume, "
            f"{len(todo) - resumable} to train) -> {sweep_dir} [{backend}, {min(workers, max(len(todo), 1))} "
            f"worker(s)]")
    if todo:
        jobs = [(run, str(run.run_dir(sweep_dir))) for run, _ in todo]
        runner = run_local if backend == "local" else run_ray
        runner(jobs, book, workers, address, log)
    book.write(finished=True)
    if log is not None:
        log(format_sweep(book.data))
    return SweepResult(sweep_dir, book.data)


__all__ = ["SweepResult", "check_run_folder", "plan_sweep", "run_sweep"]
