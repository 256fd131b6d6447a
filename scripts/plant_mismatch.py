"""The table of docs/verification.md, "When the plant is not the model": servos declared and not.

Each row: `roscom verify`'s worst-case (boundary) policy for STEPS steps, seed 0, on a system file
whose rows carry no noise, so that every excess is the plant's and the layer's: the plant executes
the commands through the servo of the row, and the layer is told of it (declared) or not.

    python scripts/plant_mismatch.py [--steps 20000]
"""
import argparse
import time
import warnings
from pathlib import Path

import roscom_opt as ro
from roscom_opt.errors import PlantMismatchWarning
from roscom_opt.system_file import load_system
from roscom_opt.verify import verify_system

ROOT = Path(__file__).resolve().parents[1]
CASES = [("examples/two_link_disc.py", "disc", None),
         ("examples/two_link_disc.py", "disc", ro.FirstOrderLag(0.7)),
         ("examples/two_link_disc.py", "disc", ro.Delay(1)),
         ("examples/two_link_disc.py", "disc", ro.FirstOrderLag(0.7) + ro.Delay(2)),
         ("examples/three_link_arm.py", "joint0", ro.FirstOrderLag(0.6)),
         ("examples/three_link_arm.py", "joint0", ro.Delay(1))]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000)
    args = parser.parse_args()
    print("| system file | row | plant's servo | declared | noise-free past bound (steps) | worst excess | "
          "PlantMismatchWarning (episodes) | steps flagged | kept |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path, row, servo in CASES:
        for declared in ([False] if servo is None else [False, True]):
            system = load_system(ROOT / path)
            system.plant = servo
            layer = {"actuator": servo} if declared else {}
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                start = time.time()
                reports = verify_system(system, "boundary", args.steps, seed=0, **layer)
            report = next(r for r in reports if r.name == row)
            episodes = sum(issubclass(w.category, PlantMismatchWarning) for w in caught)
            print(f"| {path} | {row} | {servo!r} | {'yes' if declared else 'no'} | {report.nominal_violations} | "
                  f"{report.worst_nominal_excess:.2e} | {episodes} | {report.plant_mismatch_steps} | "
                  f"{'yes' if report.kept else '**no**'} |  <!-- {time.time() - start:.0f} s -->")


if __name__ == "__main__":
    main()
