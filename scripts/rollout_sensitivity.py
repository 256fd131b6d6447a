"""How fast two rollouts of the 3-link arm part: the C map against the interpreted one, and each against
itself from a start moved by 1e-13 (issue 22 item 9).

    python scripts/rollout_sensitivity.py [--level acceleration] [--steps 10000]
    python scripts/rollout_sensitivity.py --conflict [--steps 150]

The arm of tests/conftest.py (tip band, a moving obstacle, a measured wall; 2 rad/s, 20 rad/s^2) under
the exact plant, the actions of tests/test_discrete.py (1000 random steps, then 1000 smooth, repeated).
Each row: the largest command difference (rad/s or rad/s^2) within the first k steps, and the e-folding
time of the difference between steps 100 and 1000. A loop that parts as fast from a 1e-13 start as from
the other implementation amplifies round-off; no pair of implementations short of bit-identical agrees
over it.

``--conflict`` runs the scene of tests/test_layer.py's acceleration-level QP test instead: the obstacle
starts at the elbow and is driven at 1 m/s, faster than the box (1 rad/s, 10 rad/s^2) lets the arm give
way, under seeded uniform actions; the C map's rollout against itself from starts moved by 1e-15 to
1e-12, and the first step at which the commands differ by more than 1e-6.
"""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from conftest import ARM_P0, ARM_Q0, CONFLICT_DX, arm_rollout as rollout, arm_set, conflict_obstacle  # noqa: E402

SHIFT = 1e-13 * np.array([1.0, -1.0, 0.5])
MARKS = (10, 100, 500, 1000, 2000, 5000, 10000)


def conflict_rollout(m, steps: int, shift: float, dt: float = 0.01) -> np.ndarray:
    """The C map's commands in tests/test_layer.py's conflict scene (see ``--conflict``), from ARM_Q0 + shift."""
    import roscom_opt as ro
    from roscom_opt.plant_task import integrate

    layer = ro.SafetyLayer(m, dt, level="acceleration", velocity_limit=1.0, acceleration_limit=10.0, compiled=True)
    q, dq = ARM_Q0 + shift, np.zeros(m.nq)
    x, dx = conflict_obstacle(q), CONFLICT_DX
    layer.reset(q, dq, x, ARM_P0, dx)
    rng = np.random.default_rng(2)
    us, restarts = np.empty((steps, m.nq)), []
    for k in range(steps):
        with warnings.catch_warnings():  # a conflict on purpose: its warnings are counted, not printed
            warnings.simplefilter("ignore")
            us[k] = layer.command(rng.uniform(-1, 1, layer.action_dim), q, dq, x, dx, ARM_P0)
        if layer.diagnostics["cascade_restarts"] > len(restarts):
            restarts.append(k)
        q, dq = integrate("acceleration", q, dq, us[k], dt)
        x = x + dt * dx
    return us, restarts


def conflict(m, steps: int) -> None:
    base, restarts = conflict_rollout(m, steps, 0.0)
    print("conflict scene, C map against itself from a moved start; largest command difference (rad/s^2); "
          f"the unmoved rollout's cascade restarts at steps {restarts}")
    print("| start moved by | largest | first step above 1e-6 | its cascade restarts |")
    print("|---|---|---|---|")
    for shift in (1e-15, 1e-14, 1e-13, 1e-12):
        us, moved_restarts = conflict_rollout(m, steps, shift)
        d = np.abs(us - base).max(axis=1)
        above = np.flatnonzero(d > 1e-6)
        print(f"| {shift:.0e} | {d.max():.1e} | {above[0] if above.size else 'none'} | {moved_restarts} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--level", choices=("velocity", "acceleration"), default="acceleration")
    parser.add_argument("--steps", type=int, default=None, help="default 10000 (150 with --conflict)")
    parser.add_argument("--conflict", action="store_true", help="tests/test_layer.py's conflict scene instead")
    args = parser.parse_args()
    m = arm_set().tighten(0.99, "cvar")
    if args.conflict:
        return conflict(m, args.steps or 150)
    args.steps = args.steps or 10000
    base = rollout(m, args.level, False, args.steps)
    pairs = {"C map, same start": rollout(m, args.level, True, args.steps),
             "interpreted, start + 1e-13": rollout(m, args.level, False, args.steps, SHIFT),
             "C map, start + 1e-13": rollout(m, args.level, True, args.steps, SHIFT)}
    marks = [k for k in MARKS if k <= args.steps]
    print(f"{args.level} level, against the interpreted map from the start; largest difference within k steps")
    print("| rollout | " + " | ".join(f"k={k}" for k in marks) + " | e-folding steps (100-1000) |")
    print("|---|" + "---|" * (len(marks) + 1))
    for name, other in pairs.items():
        d = np.abs(other - base).max(axis=1)
        upto = [d[:k].max() for k in marks]
        lo, hi = d[:100].max(), d[:min(1000, args.steps)].max()
        folding = (min(1000, args.steps) - 100) / np.log(hi / lo) if hi > lo > 0 else float("inf")
        print(f"| {name} | " + " | ".join(f"{v:.1e}" for v in upto) + f" | {folding:.0f} |")


if __name__ == "__main__":
    main()
