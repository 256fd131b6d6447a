"""A sweep's record: ``SWEEP_DIR/sweep.json``, rewritten as its runs change status, read back,
printed, and exported.

``sweep.json`` lists the grid, the comparisons and each run's status (``pending``, ``queued``,
``running``, ``completed``, ``interrupted``, ``failed``) with the outcome read from the run's
``summary.json``; a restarted sweep keeps the earlier invocations under ``history``.
"""
from __future__ import annotations

import json
import shutil
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Sequence

from .files import write_json
from .sweep_config import SweepSpec

SWEEP_FILE = "sweep.json"


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


class SweepBook:
    """The sweep's record, ``sweep.json``, rewritten after every change."""

    def __init__(self, spec: SweepSpec, sweep_dir: Path, backend: str, workers: int, export: Path | None = None,
                 provenance: Mapping[str, Any] | None = None):
        self.spec = spec
        self.sweep_dir = sweep_dir
        #: Where each finished run's small files are copied as it completes (``export_run``), if anywhere.
        self.export = Path(export) if export is not None else None
        self.started = time.perf_counter()
        self.wall_started = time.time() - 1.0
        self.data: dict[str, Any] = {
            "format": 1, **spec.to_dict(), "backend": backend, "workers": workers, "provenance": provenance,
            "started": _now(),
            "updated": _now(), "finished": None, "wall_time_s": 0.0, "counts": {},
            "runs": [{"key": r.key, "env": r.env, "algorithm": r.label, "algo": r.config["algo"], "seed": r.seed,
                      "run_dir": str(r.run_dir(".")), "status": "pending"} for r in spec.runs],
        }
        self.by_key = {r["key"]: r for r in self.data["runs"]}
        try:  # earlier invocations on this folder (a restarted sweep): when and how they ended
            old = json.loads((sweep_dir / SWEEP_FILE).read_text())
            self.data["history"] = [*old.get("history", []), {k: old.get(k) for k in (
                "name", "backend", "workers", "provenance", "started", "finished", "wall_time_s", "counts")}]
        except (OSError, ValueError, AttributeError):
            self.data["history"] = []

    def update(self, key: str, **values) -> None:
        self.by_key[key].update(values)
        self.write()
        if self.export is not None and values.get("status") == "completed":
            export_run(self.sweep_dir, self.by_key[key]["run_dir"], self.export)
            shutil.copy2(self.sweep_dir / SWEEP_FILE, self.export / SWEEP_FILE)

    def write(self, finished: bool = False) -> Path:
        counts: dict[str, int] = {}
        for r in self.data["runs"]:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        self.data["counts"] = counts
        self.data["updated"] = _now()
        self.data["wall_time_s"] = time.perf_counter() - self.started
        if finished:
            self.data["finished"] = _now()
        return write_json(self.sweep_dir / SWEEP_FILE, self.data)


def run_outcome(run_dir: Path, action: str) -> dict[str, Any]:
    """A run's entry in the record: ``action`` and what its ``summary.json`` says."""
    summary = json.loads((run_dir / "summary.json").read_text())
    keys = ("status", "J", "R", "c_avg", "c_max", "violation_rate", "env_steps", "epochs", "wall_time_s",
            "resumed_from_epochs")
    return {"action": action, **{k: summary.get(k) for k in keys}}


def format_sweep(record: Mapping[str, Any]) -> str:
    lines = [f"{'run':<34}{'status':<13}{'action':<9}{'J':>10}{'c_avg':>10}{'time_s':>9}"]
    for r in record["runs"]:
        def num(key, fmt):
            v = r.get(key)
            return format(v, fmt) if isinstance(v, (int, float)) else "-"

        lines.append(f"{r['key']:<34}{r['status']:<13}{r.get('action', '-'):<9}{num('J', '10.4g')}"
                     f"{num('c_avg', '10.4g')}{num('wall_time_s', '9.0f')}")
    counts = ", ".join(f"{v} {k}" for k, v in sorted(record.get("counts", {}).items()))
    lines.append(f"{counts}; sweep wall time {record.get('wall_time_s', 0.0):.0f}s")
    return "\n".join(lines)


def read_sweep(sweep_dir: str | Path) -> dict[str, Any]:
    """``SWEEP_DIR/sweep.json``; FileNotFoundError if the folder is not a sweep."""
    path = Path(sweep_dir) / SWEEP_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{sweep_dir} is not a sweep folder: {SWEEP_FILE} is missing")
    return json.loads(path.read_text())


#: What :func:`export_sweep` copies of each run: the small, commit-worthy files.
EXPORT_FILES = ("metrics.csv", "summary.json", "config.json", "provenance.json")


def export_run(sweep_dir: str | Path, run_dir: str, dest: str | Path, files: Sequence[str] = EXPORT_FILES) -> list[Path]:
    """Copy one run's ``files`` (``run_dir`` relative to the sweep folder) to the same place under ``dest``."""
    written = []
    for name in files:
        source = Path(sweep_dir) / run_dir / name
        if source.is_file():
            target = Path(dest) / run_dir / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
            written.append(target)
    return written


def export_sweep(sweep_dir: str | Path, dest: str | Path, files: Sequence[str] = EXPORT_FILES) -> list[Path]:
    """Copy the small outputs of a sweep to ``dest``: each run's ``files`` (no model or checkpoint),
    ``sweep.json``, and ``plots/`` (PNGs and the final tables) if drawn. Returns the files written."""
    sweep_dir, dest = Path(sweep_dir), Path(dest)
    record = read_sweep(sweep_dir)
    written = []
    for run in record["runs"]:
        written += export_run(sweep_dir, run["run_dir"], dest, files)
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy2(sweep_dir / SWEEP_FILE, dest / SWEEP_FILE)
    written.append(dest / SWEEP_FILE)
    plots = sweep_dir / "plots"
    if plots.is_dir():
        for source in sorted(plots.iterdir()):
            if source.suffix in (".png", ".md", ".json"):
                (dest / "plots").mkdir(parents=True, exist_ok=True)
                shutil.copy2(source, dest / "plots" / source.name)
                written.append(dest / "plots" / source.name)
    return written


__all__ = ["EXPORT_FILES", "SWEEP_FILE", "SweepBook", "export_run", "export_sweep", "format_sweep", "read_sweep", "run_outcome"]
