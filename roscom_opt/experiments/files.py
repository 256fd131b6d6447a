"""Result files written atomically: after a crash a file is the old one or the new one, never torn.

:func:`atomic_target` writes a temporary file beside the target, syncs it and renames it onto the
target. :func:`save_model_atomic` (``model.zip``, ``checkpoint.zip``), :func:`write_json` (configs,
summaries, ``sweep.json``) and the videos go through it.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

_UMASK = os.umask(0)  # read once, at import: os.umask has no read-only form and is process-wide
os.umask(_UMASK)


@contextmanager
def atomic_target(path: Path, suffix: str):
    """A temporary file beside ``path``: on success it is synced and replaces ``path``; on failure it goes."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}-", suffix=suffix)
    os.close(fd)
    # mkstemp makes the file 0600; results are meant to be shared, so give it the umask's usual mode.
    os.chmod(tmp, 0o666 & ~_UMASK)
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_model_atomic(model, path: str | Path) -> Path:
    """``model.save`` to a temporary file in the same folder, then ``os.replace`` onto ``path``."""
    path = Path(path)
    with atomic_target(path, ".zip") as tmp:
        model.save(tmp)
    return path


def write_json(path: str | Path, data: dict) -> Path:
    """Write JSON atomically; non-finite floats become null."""
    path = Path(path)
    with atomic_target(path, ".json") as tmp:
        with open(tmp, "w") as f:
            json.dump(_finite(data), f, indent=2, sort_keys=False)
            f.write("\n")
    return path


def _fsync(path: str) -> None:
    """Put the file's bytes on disk before it replaces another: a crash then leaves old or new, not empty."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _finite(value):
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


__all__ = ["atomic_target", "save_model_atomic", "write_json"]
