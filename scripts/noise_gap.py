"""Where tightening pays: the cost and reward gaps of ROSCOM-PPO against ATACOM-PPO on the circle
against the noise std, with 95% bands, from the runs of configs/circle_noise.toml.

    python scripts/noise_gap.py SWEEP_DIR [MORE_DIRS ...] --out results/circle_noise

writes ``noise_gap.png`` (gaps of c_avg, violation rate and J, and each arm's c_avg excess over the
noise floor std*sqrt(2/pi)), ``noise_gap.csv`` and ``noise_gap.json``. Stds whose two arms do not
both have finished runs yet are left out. Only reads the folders.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from roscom_opt.experiments.claims import ClaimsInputError  # noqa: E402
from roscom_opt.experiments.noise_curve import write_noise_curve  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", type=Path, help="sweep folders or exported results folders")
    ap.add_argument("--out", type=Path, default=Path("noise_gap"), help="output folder")
    args = ap.parse_args(argv)
    try:
        written, rows = write_noise_curve(args.folders, args.out)
    except ClaimsInputError as exc:
        print(f"noise_gap.py: {exc}", file=sys.stderr)
        return 2
    for row in rows:
        c, v, j = row["gap_c_avg"], row["gap_violation_rate"], row["gap_J"]
        print(f"std {row['std']:<5g} n {c['n'][0]}/{c['n'][1]}  c_avg gap {c['diff']:+.4g} "
              f"[{c['ci_low']:+.3g}, {c['ci_high']:+.3g}]  violation gap {v['diff']:+.3g} "
              f"[{v['ci_low']:+.3g}, {v['ci_high']:+.3g}]  J gap {j['diff']:+.3g} [{j['ci_low']:+.3g}, "
              f"{j['ci_high']:+.3g}]  excess over floor {row['roscom']['c_avg_excess']['mean']:.3g} vs "
              f"{row['atacom']['c_avg_excess']['mean']:.3g}")
    print("wrote " + ", ".join(map(str, written)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
