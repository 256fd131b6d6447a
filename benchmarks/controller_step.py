"""The C controller's step in C: ns per ``NAME_step`` in the shipped example loop, and its build.

For the circle, the 7-joint arm (15 rows) and the air-hockey arm (16 rows), at both levels,
``roscom_opt.controller.write_controller`` writes the controller folder of the system (the same
options as ``benchmarks/layer_latency.py``: dt 0.01, v_max 1.5, a_max 10, the default gains and
the discrete map), ``make`` builds it (``-O2 -Wall -Wextra -Werror``, timed: the whole folder,
CasADi's file included), and ``./controller --steps N --bench`` runs the closed loop around the
exact plant with pseudo-random actions, timing each ``NAME_step`` with ``clock_gettime``. The loop
is repeated ``--repeats`` times; the median of the repetitions' means is the figure. Steps with a
basis reset are inside the mean (the loop prints how many there were).

    python benchmarks/controller_step.py [--steps 100000] [--repeats 5] [--systems circle,arm7,air_hockey] [--quick]
                                         [--out ...]
"""
from __future__ import annotations

import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _common import parser, write_json  # noqa: E402
from layer_latency import A_MAX, DT, V_MAX, systems  # noqa: E402
from roscom_opt.controller import write_controller  # noqa: E402
from roscom_opt.system_file import System  # noqa: E402


def system(manifold, q0, p, level) -> System:
    m = manifold
    return System(path=Path(f"benchmark_{level}"), manifold=m, q0=np.asarray(q0, float), dq0=np.zeros(m.nq),
                  x0=np.zeros(m.nx), dx0=np.zeros(m.nx), p0=np.zeros(m.np) if p is None else np.asarray(p, float),
                  layer_options={"dt": DT, "level": level, "velocity_limit": V_MAX, "acceleration_limit": A_MAX})


def main(argv=None):
    ap = parser(__doc__, 100000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--systems", default="circle,arm7,air_hockey")
    args = ap.parse_args(argv)
    steps = 10000 if args.quick else args.steps
    repeats = 2 if args.quick else args.repeats
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        chosen = {k: v for k, v in systems().items() if k in args.systems.split(",")}
        for name, (manifold, q0, p) in chosen.items():
            for level in ("velocity", "acceleration"):
                folder = Path(tmp) / f"{name}_{level}"
                write_controller(system(manifold, q0, p, level), folder, "bench")
                t0 = time.perf_counter()
                subprocess.run(["make", "-s", "controller"], cwd=folder, check=True, capture_output=True)
                build_s = time.perf_counter() - t0
                means, printed = [], ""
                for _ in range(repeats):
                    printed = subprocess.run(["./controller", "--steps", str(steps), "--bench"], cwd=folder,
                                             check=True, capture_output=True, text=True).stdout
                    means.append(float(re.search(r"([\d.]+) ns per step", printed).group(1)))
                resets = int(re.search(r"basis reset (\d+)", printed).group(1))
                entry = {"joints": manifold.nq, "rows": manifold.n_rows, "steps": steps, "repeats": repeats,
                         "step_ns_median_of_means": float(np.median(means)), "step_ns_means": means,
                         "basis_resets_per_run": resets, "make_s": build_s,
                         "source_kB": sum(f.stat().st_size for f in folder.glob("*.c")) / 1e3}
                results[f"{name}/{level}"] = entry
                print(f"{name:10s} {level:12s} {manifold.nq:2d} joints {manifold.n_rows:2d} rows: "
                      f"{entry['step_ns_median_of_means']:9.0f} ns per step (median of {repeats} means over "
                      f"{steps} steps; {resets} basis resets a run); make {build_s:.1f} s, "
                      f"C {entry['source_kB']:.0f} kB")
    write_json("controller_step", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
