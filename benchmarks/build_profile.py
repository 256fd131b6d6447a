"""Where a layer's cold set-up goes: each CasADi Function's construction and each code generation, timed.

Builds the default compiled ``SafetyLayer`` of one ``scaling.py`` system (a fresh ``ROSCOM_CACHE_DIR``,
so the C is compiled too) and prints every Function constructor and every ``CodeGenerator.add`` that
took longer than ``--min-s``, with its instruction count, then the whole build's wall seconds. A
Function's constructor holds CasADi's common subexpression elimination (the maps are built with
``{"cse": True}``), which walks into every SX Function the map calls.

``--definition-limit N`` sets ``compact.DEFINITION_UNROLLED_MAX`` before the build: with a huge limit
the low-rank kernels are defined as one SX expression however large, as before that limit existed.

    python benchmarks/build_profile.py --system 50x100 --level velocity [--definition-limit 100000000] [--out ...]

Results: results/benchmarks/build_profile.json (``--quick``: the circle).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--system", default="50x100", help="a scaling.py system: JOINTSxROWS, arm7 or circle")
    ap.add_argument("--level", default="velocity", choices=("velocity", "acceleration"))
    ap.add_argument("--definition-limit", type=int, default=None, help="compact.DEFINITION_UNROLLED_MAX for this build")
    ap.add_argument("--min-s", type=float, default=0.05, help="print the steps that took longer than this")
    ap.add_argument("--quick", action="store_true", help="the circle")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.quick:
        args.system = "circle"
    os.environ["ROSCOM_CACHE_DIR"] = tempfile.mkdtemp(prefix="roscom_build_profile_")
    import casadi as ca

    import roscom_opt as ro
    import scaling
    from _common import write_json
    from roscom_opt import compact
    if args.definition_limit is not None:
        compact.DEFINITION_UNROLLED_MAX = args.definition_limit
    steps: list[tuple] = []
    construct, add = ca.Function.__init__, ca.CodeGenerator.add

    def timed_construct(self, *a, **k):
        t = time.perf_counter()
        construct(self, *a, **k)
        steps.append(("construct", self.name(), self.n_instructions(), time.perf_counter() - t))

    def timed_add(self, f, *a):
        t = time.perf_counter()
        add(self, f, *a)
        steps.append(("generate", f.name(), f.n_instructions(), time.perf_counter() - t))

    ca.Function.__init__, ca.CodeGenerator.add = timed_construct, timed_add
    try:
        m, _ = scaling.system(args.system)
        t = time.perf_counter()
        ro.SafetyLayer(m, dt=0.01, level=args.level, velocity_limit=2.0, acceleration_limit=20.0, compiled=True)
        wall = time.perf_counter() - t
    finally:
        ca.Function.__init__, ca.CodeGenerator.add = construct, add
    print(f"{args.system}, {args.level} level, DEFINITION_UNROLLED_MAX {compact.DEFINITION_UNROLLED_MAX}: "
          f"the layer built in {wall:.1f} s wall (its C compiled)")
    print(f"{'what':>10} {'seconds':>8} {'instructions':>13}  Function")
    steps.sort(key=lambda step: -step[3])
    for kind, name, instructions, seconds in steps:
        if seconds >= args.min_s:
            print(f"{kind:>10} {seconds:8.2f} {instructions:13d}  {name}")
    results = {"system": args.system, "level": args.level, "definition_limit": compact.DEFINITION_UNROLLED_MAX,
               "build_s": wall, "steps": [{"what": kind, "function": name, "instructions": instructions, "s": seconds}
                                           for kind, name, instructions, seconds in steps if seconds >= args.min_s]}
    write_json("build_profile", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
