"""How fast two rollouts of the 3-link arm part: the C map against the interpreted one, and each against
itself from a start moved by 1e-13 (issue 22 item 9).

    python scripts/rollout_sensitivity.py [--level acceleration] [--steps 10000]

The arm of tests/conftest.py (tip band, a moving obstacle, a measured wall; 2 rad/s, 20 rad/s^2) under
the exact plant, the actions of tests/test_discrete.py (1000 random steps, then 1000 smooth, repeated).
Each row: the largest command difference (rad/s or rad/s^2) within the first k steps, and the e-folding
time of the difference between steps 100 and 1000. A loop that parts as fast from a 1e-13 start as from
the other implementation amplifies round-off; no pair of implementations short of bit-identical agrees
over it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from conftest import arm_rollout as rollout, arm_set  # noqa: E402

SHIFT = 1e-13 * np.array([1.0, -1.0, 0.5])
MARKS = (10, 100, 500, 1000, 2000, 5000, 10000)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--level", choices=("velocity", "acceleration"), default="acceleration")
    parser.add_argument("--steps", type=int, default=10000)
    args = parser.parse_args()
    m = arm_set().tighten(0.99, "cvar")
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
