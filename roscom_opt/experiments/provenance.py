"""Where a run's code came from: the commit, whether the tree was clean, and whether the installed
package is that commit's code.

A run records :func:`capture` when it starts and each time it is resumed
(``RUN/provenance.json``, one segment per start), and its ``summary.json`` carries
:func:`summarise` of those segments. The checkout is the git repository around the working
directory, which is where ``roscom train`` and ``roscom sweep`` are run from; the package is the
``roscom_opt`` and ``roscom_envs`` that Python imports, which ``scripts/setup_env.sh`` installs
non-editable. Both are hashed under the same names, so ``source_matches`` says whether the code
that ran is the checkout's, and with ``git_dirty`` false, the commit's.
"""
from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from ..errors import InvalidParameterError

#: Paths of a checkout whose state decides what a run computes: the packages and the sweep configs.
CODE_PATHS = ("roscom_opt", "envs", "models", "configs", "pyproject.toml")
#: File kinds that are code or data the code reads (compiled caches and bytecode are not).
_HASHED = (".py", ".c", ".h", ".mk", ".urdf", ".obj", ".stl", ".toml")
PROVENANCE_FILE = "provenance.json"


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _git(repo: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def checkout(start: str | Path = ".") -> Path | None:
    """The top of the git work tree around ``start``, or None outside one."""
    top = _git(Path(start), "rev-parse", "--show-toplevel")
    return Path(top) if top else None


def _digest(files: Iterable[tuple[str, Path]]) -> str:
    h = hashlib.sha256()
    for name, path in sorted(files):
        h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _tree_files(root: Path, prefix: str) -> list[tuple[str, Path]]:
    return [(f"{prefix}/{p.relative_to(root).as_posix()}", p) for p in root.rglob("*")
            if p.is_file() and (p.suffix in _HASHED or p.name == "Makefile") and "__pycache__" not in p.parts]


def installed_source_hash() -> str:
    """SHA-256 of the imported ``roscom_opt`` and ``roscom_envs`` packages' source files."""
    import roscom_envs

    import roscom_opt

    return _digest(_tree_files(Path(roscom_opt.__file__).parent, "roscom_opt")
                   + _tree_files(Path(roscom_envs.__file__).parent, "roscom_envs"))


def checkout_source_hash(repo: Path) -> str:
    """The same hash over a checkout's ``roscom_opt/``, ``envs/`` and ``models/`` (pyproject's package map)."""
    return _digest(_tree_files(repo / "roscom_opt", "roscom_opt") + _tree_files(repo / "envs", "roscom_envs")
                   + _tree_files(repo / "models", "roscom_envs/models"))


def capture(start: str | Path = ".") -> dict[str, Any]:
    """This process's provenance: commit, dirty flag, source hashes, versions, time."""
    repo = checkout(start)
    installed = installed_source_hash()
    record: dict[str, Any] = {"started_at": now(), "git_sha": None, "git_dirty": None, "checkout": None,
                              "source_hash": installed, "source_matches": None, "versions": versions()}
    if repo is not None:
        status = _git(repo, "status", "--porcelain", "--", *CODE_PATHS)
        record.update(checkout=str(repo), git_sha=_git(repo, "rev-parse", "HEAD"),
                      git_dirty=bool(status) if status is not None else None,
                      source_matches=checkout_source_hash(repo) == installed)
    return record


def is_clean(record: Mapping[str, Any]) -> bool:
    """A commit is known, nothing under :data:`CODE_PATHS` differs from it, and the installed package is its code."""
    return bool(record.get("git_sha")) and record.get("git_dirty") is False and record.get("source_matches") is True


def why_not_clean(record: Mapping[str, Any]) -> str:
    if not record.get("git_sha"):
        return "the working directory is not inside a git checkout, so no commit can be recorded"
    if record.get("git_dirty"):
        return (f"the checkout {record['checkout']} has uncommitted changes under {', '.join(CODE_PATHS)} "
                "(git status)")
    return (f"the installed roscom_opt is not the code of {record['checkout']} (reinstall it: "
            "source scripts/setup_env.sh)")


def refuse_unclean(record: Mapping[str, Any]) -> None:
    """For ``roscom sweep``: a sweep's runs must be attributable to one commit."""
    if not is_clean(record):
        raise InvalidParameterError(f"refusing to start the sweep: {why_not_clean(record)}; commit first, or "
                                    "pass --allow-dirty to run anyway (its runs are then exploratory)")


def append_segment(run_dir: Path, record: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Add this start of a run to ``RUN/provenance.json``; return every segment so far."""
    from .files import write_json

    path = Path(run_dir) / PROVENANCE_FILE
    segments = json.loads(path.read_text()) if path.is_file() else []
    segments.append(dict(record))
    write_json(path, segments)
    return segments


def summarise(segments: Sequence[Mapping[str, Any]], finished_at: str) -> dict[str, Any]:
    """One run's provenance for ``summary.json``: its commit when every segment ran the same clean code,
    else ``git_sha`` None and ``consistent`` false."""
    first = segments[0]
    same = all(s.get("git_sha") == first.get("git_sha") and s.get("source_hash") == first.get("source_hash")
               for s in segments)
    clean = all(is_clean(s) for s in segments)
    return {"git_sha": first.get("git_sha") if same else None, "git_dirty": not clean,
            "source_hash": first.get("source_hash") if same else None, "consistent": same,
            "segments": len(segments), "started_at": first.get("started_at"), "finished_at": finished_at,
            "versions": first.get("versions")}


def versions() -> dict[str, str]:
    import casadi
    import gymnasium
    import numpy
    import stable_baselines3
    import torch

    from .. import __version__

    return {"roscom_opt": __version__, "casadi": casadi.__version__, "numpy": numpy.__version__,
            "torch": torch.__version__, "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gymnasium.__version__, "python": sys.version.split()[0]}


__all__ = ["CODE_PATHS", "PROVENANCE_FILE", "append_segment", "capture", "checkout", "checkout_source_hash",
           "installed_source_hash", "is_clean", "now", "refuse_unclean", "summarise", "versions", "why_not_clean"]
