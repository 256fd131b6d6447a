"""Long-run stability of the safety layer: a million steps on the circle, never reset.

The circle of the README (the unit circle, the floor at ``y = -0.5``, both noisy, CVaR-tightened at
eta 0.99) behind ``SafetyLayer`` at the acceleration level, as the circle task runs it (``dt`` 0.01,
speed limit 1, acceleration limit 10), with uniformly random actions, the command integrated as the
task does (``q += dq dt + a dt^2 / 2; dq += a dt``). One trajectory: drift, a degenerating basis or a
leak would pile up over it. Reported:

- the drift of the equality constraint ``|f - target|`` (``f = ||q|| - 1``, target its row offset):
  max over the run, max over each stretch between checkpoints (a trend would show there), and final;
- the first step with a NaN or inf (state or command), if any;
- the layer's basis resets and the steps it flagged rank-deficient;
- the worst floor margin (``-q_y - 0.5 - b``, ``b`` the tightened bound: <= 0 is inside) and the largest
  joint speed (the limit is per joint);
- the resident memory at several checkpoints (``VmRSS`` of /proc/self/status) and its peak
  (``VmHWM``), to show it does not grow.

    python benchmarks/long_run.py [--steps 1000000] [--checkpoints 10] [--out results/long_run.json]

Not run in CI: it takes minutes.
"""
from __future__ import annotations

import resource
import time

import numpy as np
from _common import ROOT, circle_manifold, parser, write_json

import roscom_opt as ro
from roscom_opt.errors import StateError

DT, VELOCITY_LIMIT, ACCELERATION_LIMIT = 0.01, 1.0, 10.0
ACTION_BLOCK = 100_000  # random actions drawn per block, so memory does not scale with the run


def rss_kib(field: str = "VmRSS") -> int | None:
    """A memory figure of /proc/self/status in KiB (``VmRSS``: resident now, ``VmHWM``: its peak);
    None where /proc is missing (not Linux)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(f"{field}:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def peak_rss_kib() -> int:
    """Peak resident memory; ``getrusage`` only where /proc is missing, as Linux updates it lazily."""
    return rss_kib("VmHWM") or int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


class Tally:
    """Running figures of the trajectory, updated every step."""

    def __init__(self, target: float, floor_bound: float):
        self.target, self.floor_bound = target, floor_bound
        self.max_drift = self.drift = self.window_max_drift = 0.0
        self.worst_floor = -np.inf
        self.top_joint_speed = 0.0
        self.rank_deficient = 0
        self.non_finite_step: int | None = None

    def update(self, step: int, q: np.ndarray, dq: np.ndarray, layer: ro.SafetyLayer) -> bool:
        """Record one step; False once the state is no longer finite."""
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            self.non_finite_step = step
            return False
        self.drift = abs(float(np.hypot(q[0], q[1])) - 1.0 - self.target)
        self.window_max_drift = max(self.window_max_drift, self.drift)
        self.max_drift = max(self.max_drift, self.drift)
        self.worst_floor = max(self.worst_floor, -q[1] - 0.5 - self.floor_bound)
        self.top_joint_speed = max(self.top_joint_speed, float(np.abs(dq).max()))
        self.rank_deficient += layer.diagnostics["rank_deficient"]
        return True


def run(steps: int, checkpoints: int, seed: int = 0) -> dict:
    manifold, q0 = circle_manifold()
    layer = ro.SafetyLayer(manifold, dt=DT, level="acceleration", velocity_limit=VELOCITY_LIMIT,
                           acceleration_limit=ACCELERATION_LIMIT)
    circle_row = [row.label for row in manifold.rows].index("circle")
    tally = Tally(float(manifold.offsets[circle_row]), manifold.bounds["floor"][1])
    q, dq = q0.astype(float), np.zeros(2)
    layer.reset(q, dq)
    rng = np.random.default_rng(seed)
    every = max(1, steps // checkpoints)
    marks, started = [], time.perf_counter()
    for step in range(steps):
        if step % ACTION_BLOCK == 0:
            actions = rng.uniform(-1.0, 1.0, (ACTION_BLOCK, layer.action_dim))
        try:
            ddq = layer.command(actions[step % ACTION_BLOCK], q, dq)
        except StateError:  # the layer refuses a non-finite command
            tally.non_finite_step = step
            break
        q += DT * dq + (0.5 * DT * DT) * ddq
        dq += DT * ddq
        if not tally.update(step, q, dq, layer):
            break
        if (step + 1) % every == 0:
            marks.append(_mark(step + 1, tally, layer, started))
            print(_format_mark(marks[-1]), flush=True)
    return _results(steps, layer, tally, marks, time.perf_counter() - started)


def _results(steps: int, layer: ro.SafetyLayer, tally: Tally, marks: list[dict], wall_time_s: float) -> dict:
    rss = [m["rss_kib"] for m in marks if m["rss_kib"] is not None]
    return {
        "steps": steps, "completed_steps": layer.diagnostics["steps"], "dt": DT, "level": "acceleration",
        "velocity_limit": VELOCITY_LIMIT, "acceleration_limit": ACCELERATION_LIMIT, "compiled": layer.compiled,
        "equality_target": tally.target, "max_drift": tally.max_drift, "final_drift": tally.drift,
        "non_finite_step": tally.non_finite_step, "basis_resets": layer.diagnostics["basis_resets"],
        "rank_deficient_steps": tally.rank_deficient, "worst_floor_margin": float(tally.worst_floor),
        "top_joint_speed": tally.top_joint_speed, "rss_first_kib": rss[0] if rss else None,
        "rss_last_kib": rss[-1] if rss else None, "rss_growth_kib": rss[-1] - rss[0] if rss else None,
        "peak_rss_kib": peak_rss_kib(), "wall_time_s": wall_time_s, "checkpoints": marks,
    }


def _mark(step: int, tally: Tally, layer: ro.SafetyLayer, started: float) -> dict:
    elapsed = time.perf_counter() - started
    window, tally.window_max_drift = tally.window_max_drift, 0.0
    return {"step": step, "drift": tally.drift, "window_max_drift": window, "max_drift": tally.max_drift,
            "basis_resets": layer.diagnostics["basis_resets"], "rank_deficient_steps": tally.rank_deficient,
            "rss_kib": rss_kib(), "elapsed_s": elapsed, "us_per_step": 1e6 * elapsed / step}


def _format_mark(m: dict) -> str:
    return (f"step {m['step']:>9d}  drift {m['drift']:.3e}  window max {m['window_max_drift']:.3e}  "
            f"basis resets {m['basis_resets']}  rank-deficient {m['rank_deficient_steps']}  "
            f"RSS {m['rss_kib']} KiB  {m['us_per_step']:.1f} us/step")


def main() -> None:
    ap = parser(__doc__, steps=1_000_000)
    ap.add_argument("--checkpoints", type=int, default=10, help="memory and drift readings (default 10)")
    args = ap.parse_args()
    steps = 20_000 if args.quick else args.steps
    results = run(steps, args.checkpoints)
    print(f"{results['completed_steps']} steps in {results['wall_time_s']:.1f} s: equality drift max "
          f"{results['max_drift']:.3e}, final {results['final_drift']:.3e}; non-finite at "
          f"{results['non_finite_step']}; basis resets {results['basis_resets']}; rank-deficient steps "
          f"{results['rank_deficient_steps']}; worst floor margin {results['worst_floor_margin']:.3e}; "
          f"top joint speed {results['top_joint_speed']:.4f}; RSS {results['rss_first_kib']} -> "
          f"{results['rss_last_kib']} KiB (peak {results['peak_rss_kib']} KiB)")
    write_json("long_run", results, args.out or ROOT / "results" / "long_run.json")


if __name__ == "__main__":
    main()
