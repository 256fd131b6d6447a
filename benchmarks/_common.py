"""Shared pieces of the benchmark scripts: the manifolds measured, timing statistics, JSON output.

Every script in this folder runs as ``python benchmarks/<name>.py`` (this folder is then on
``sys.path``), prints its figures and writes them as JSON under ``results/benchmarks/``.

Timings are wall-clock (``time.perf_counter_ns``) on a shared machine: absolute numbers move
with the load, so the scripts interleave the implementations they compare (round-robin, one
call each in turn) and report ratios of medians from the same run, beside median and p99.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results" / "benchmarks"

import roscom_opt as ro  # noqa: E402  (whichever package the interpreter imports: PYTHONPATH a checkout to measure it)


# ----- manifolds ---------------------------------------------------------------------------

def circle_manifold():
    """The paper's circle: one equality (the unit circle) and the floor, both noisy; 2 rows."""
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_equality("circle", ca.sqrt(ca.sumsqr(q)) - 1.0, noise=ro.Gaussian(0.0, 0.05))
    cs.add_inequality("floor", -q[1] - 0.5, noise=ro.Gaussian(0.0, 0.05))
    return cs.tighten(0.99, "cvar"), np.array([-1.0, 0.0])


def chain_frames(q, link: float = 0.2, rotate_first: bool = False):
    """Frame origins of a spatial serial chain: alternating z/y joint axes, links of ``link`` along z.

    ``rotate_first``: each joint turns its own link (frame ``j`` moves with joints ``0..j``);
    otherwise the link comes before the joint, as in :func:`arm_manifold`, and frame ``j``
    moves with joints ``0..j-1``.
    """
    T = ca.SX.eye(4)
    frames = []
    for i in range(q.numel()):
        c, s = ca.cos(q[i]), ca.sin(q[i])
        R = ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1)) if i % 2 == 0 else \
            ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
        offset = R @ ca.vertcat(0, 0, link) if rotate_first else ca.vertcat(0, 0, link)
        step = ca.vertcat(ca.horzcat(R, offset), ca.horzcat(0, 0, 0, 1))
        T = T @ step
        frames.append(T[:3, 3])
    return frames


def arm_manifold(n_joints: int = 7):
    """A 7-joint spatial chain (0.2 m links) with the air-hockey rows: 15 rows, 8 constraints.

    A tip height band on a noisy table (two slack rows), x/y bounds of the tip, two links above
    the table, and one limit per joint.
    """
    q = ca.SX.sym("q", n_joints)
    p = ca.SX.sym("p", 1)  # table height
    frames = chain_frames(q)
    tip = frames[-1]
    cs = ro.ConstraintSet(q, p=p)
    table = ro.Gaussian(0.0, 0.002)
    cs.add_equality("height", tip[2] - p[0] - 0.01, noise=table, tolerance=0.0075)
    cs.add_inequality("x_low", -tip[0] - 0.5)
    cs.add_inequality("x_high", tip[0] - 0.9)
    cs.add_inequality("y_low", -tip[1] - 0.45)
    cs.add_inequality("y_high", tip[1] - 0.45)
    cs.add_inequality("elbow", p[0] + 0.05 - frames[3][2], noise=table)
    cs.add_inequality("wrist", p[0] + 0.05 - frames[5][2], noise=table)
    for i in range(n_joints):
        cs.add_inequality(f"joint{i}", (q[i] / 2.9) ** 2 - 1.0)
    m = cs.tighten(0.99, "cvar")
    return m, feasible_start(m, n_joints)


def feasible_start(m, n, seed: int = 0):
    """A configuration inside every tightened constraint, found once by a small optimisation."""
    from scipy.optimize import minimize
    fn = m.functions["constraint_rows"]
    pz = np.zeros(m.np)

    def violation(qv):
        rows = np.array(fn(qv, np.zeros(m.nx), pz, m.offsets)).ravel()
        return np.sum(np.maximum(rows + 1e-3, 0.0) ** 2)

    rng = np.random.default_rng(seed)
    best = None
    for _ in range(20):
        res = minimize(violation, rng.uniform(-1.5, 1.5, n), method="BFGS")
        if best is None or res.fun < best.fun:
            best = res
        if res.fun < 1e-12:
            break
    return best.x


def chain_manifold(n_joints: int, n_constraints: int, seed: int = 0):
    """A generated ``n_joints`` chain with ``n_constraints`` half-space rows on its frames, for scaling.

    Row ``i``: ``d_i . frame_j(q) <= b_i``, ``j`` cycling over the frames from the tip (the first
    frame, which no joint moves, left out), ``d_i`` a
    random unit direction and ``b_i`` set so that the home pose ``q0`` keeps every row 0.1 to 0.3 m
    inside: ``q0`` starts strictly feasible and no search is needed. Links are ``1.4 / n_joints``
    long, so that every chain has the same reach.
    """
    if n_joints < 2:
        raise ValueError("a chain needs at least 2 joints (the first frame does not move)")
    q = ca.SX.sym("q", n_joints)
    frames = chain_frames(q, link=1.4 / n_joints, rotate_first=True)
    rng = np.random.default_rng(seed)
    q0 = np.full(n_joints, 0.3)
    frame_fn = ca.Function("frames", [q], frames)
    at_home = [np.array(v).ravel() for v in frame_fn(q0)]
    cs = ro.ConstraintSet(q)
    for i in range(n_constraints):
        j = n_joints - 1 - (i % (n_joints - 1))
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        b = float(d @ at_home[j] + rng.uniform(0.1, 0.3))
        cs.add_inequality(f"plane{i}", ca.dot(ca.DM(d), frames[j]) - b)
    return cs.tighten(0.99, "none"), q0


# ----- timing ------------------------------------------------------------------------------

def stats(times_us) -> dict:
    """Median, p99, mean, min and count of per-call times in microseconds."""
    t = np.asarray(times_us, dtype=float)
    return {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
            "mean_us": float(t.mean()), "min_us": float(t.min()), "n": int(t.size)}


def ratio(slow: dict, fast: dict, key: str = "median_us") -> float:
    return float(slow[key] / fast[key])


def interleaved(calls: dict, n: int, prepare=None) -> dict:
    """Time ``n`` rounds of every callable in ``calls``, one call each in turn, in microseconds.

    ``prepare(i)``, if given, runs untimed before round ``i`` (a new state, say). Interleaving
    means that a burst of load on the shared machine hits every implementation alike, which is
    what makes the ratios comparable even when the absolute times are not.
    """
    clock = time.perf_counter_ns
    names = list(calls)
    times = {name: np.empty(n) for name in names}
    for i in range(n):
        if prepare is not None:
            prepare(i)
        for name in names:
            fn = calls[name]
            t0 = clock()
            fn()
            times[name][i] = clock() - t0
    return {name: t / 1e3 for name, t in times.items()}


def percall(fn, n: int = 2000, warmup: int = 50) -> dict:
    """Per-call times of ``fn()`` in microseconds: a median of single calls resists the load of a
    shared machine (a preempted call lands in the tail), where a mean over a loop does not."""
    clock = time.perf_counter_ns
    for _ in range(warmup):
        fn()
    t = np.empty(n)
    for i in range(n):
        t0 = clock()
        fn()
        t[i] = clock() - t0
    return stats(t / 1e3)


def fmt(name: str, s: dict, extra: str = "") -> str:
    return f"{name:34s} median {s['median_us']:9.2f} us   p99 {s['p99_us']:9.2f} us {extra}"


# ----- command line and output ---------------------------------------------------------------

def parser(doc: str, steps: int) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--steps", type=int, default=steps, help=f"measured steps (default {steps})")
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test that the script runs")
    ap.add_argument("--out", type=Path, default=None, help="JSON output (default results/benchmarks/<name>.json)")
    return ap


def machine() -> dict:
    import scipy
    info = {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "numpy": np.__version__, "scipy": scipy.__version__, "casadi": ca.__version__,
            "processor": platform.processor() or platform.machine()}
    try:
        info["load_average"] = list(os.getloadavg())
    except OSError:
        pass
    return info


def write_json(name: str, results: dict, out: Path | None = None, argv=None) -> Path:
    """Write ``results`` with the command that produced them and the machine, to ``out``."""
    out = Path(out) if out is not None else RESULTS / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    args = sys.argv[1:] if argv is None else list(argv)
    doc = {"benchmark": name, "command": " ".join(["python", f"benchmarks/{name}.py", *args]),
           "timestamp": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "machine": machine(),
           "note": "wall-clock on a shared machine; compare ratios within one run", "results": results}
    out.write_text(json.dumps(doc, indent=2, default=_jsonable) + "\n")
    print(f"wrote {out}")
    return out


def _jsonable(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
