"""The user's rows' Jacobian in its two compiled forms: symbolic SX, or swept (one pass a row).

``roscom_opt.manifold`` builds the Jacobian of the rows symbolically (``ca.jacobian``, one SX
Function) up to ``JACOBIAN_UNROLLED_MAX`` instructions, and beyond that as a sweep: one reverse
pass of the rows per row (or one forward pass per variable), each of which evaluates the rows'
forward part again, their sines and cosines included. For each system this prints:

- the instructions a call runs in each form (the swept form: a pass's times the passes);
- gcc's wall time on each form's generated C as the library generates and compiles it (``codegen.CFLAGS``;
  a ``jacobians`` Function of ``codegen.LARGE_FUNCTION_LINES`` lines or more is marked for -O1,
  ``codegen.USER_ROWS_FUNCTIONS``), and with ``--o2`` also the symbolic form with that mark removed;
- the median time of one call of each, from a C loop (``clock_gettime``, 200 calls a sample, the
  fastest of 20 samples: the loop runs alone, so the minimum is the figure least moved by the load),
  and the largest difference of their entries.

    python benchmarks/jacobian_forms.py [--systems 50x10,50x30,50x100] [--o2] [--out ...]
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

from _common import RESULTS, parser, write_json  # noqa: E402
from qp_anchor import build  # noqa: E402
from roscom_opt import codegen, manifold  # noqa: E402

SYSTEMS = "50x10,50x30,50x100"
_HARNESS = r"""
#include <stdio.h>
#include <time.h>
#include "jacobian_form.h"
int main(void) {
  static casadi_real in[5][4096], out[2][65536], w[%(sz_w)d + 1];
  static casadi_int iw[%(sz_iw)d + 1];
  const casadi_real* arg[%(sz_arg)d + 1];
  casadi_real* res[%(sz_res)d + 1];
  double best = 1e30;
  int i, r, k;
  for (i = 0; i < 5; ++i) for (k = 0; k < 4096; ++k) in[i][k] = 0.3 + 0.01 * (k %% 7);
  for (i = 0; i < %(sz_arg)d; ++i) arg[i] = i < 5 ? in[i] : 0;
  for (i = 0; i < %(sz_res)d; ++i) res[i] = i < 2 ? out[i] : 0;
  for (r = 0; r < 20; ++r) {
    struct timespec a, b;
    double t;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (i = 0; i < 200; ++i) { in[0][0] += 1e-12; jacobians(arg, res, iw, w, 0); }
    clock_gettime(CLOCK_MONOTONIC, &b);
    t = ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / 200 / 1e3;
    if (t < best) best = t;
  }
  in[0][0] = 0.3;
  jacobians(arg, res, iw, w, 0);
  printf("%%.3f\n", best);
  for (k = 0; k < %(nnz)d; ++k) printf("%%.17g\n", out[0][k]);
  return 0;
}
"""


def jacobians(m, form: str) -> ca.Function:
    """The manifold's ``jacobians`` Function as the library builds it for MX maps, "symbolic" or "swept"."""
    limit = manifold.JACOBIAN_UNROLLED_MAX
    manifold.JACOBIAN_UNROLLED_MAX = float("inf") if form == "symbolic" else 0
    try:
        m.map_form = "compact"  # the sweep is for MX maps only
        return m._build_rows()[1].jacobians
    finally:
        manifold.JACOBIAN_UNROLLED_MAX = limit


def instructions(fn: ca.Function) -> int:
    """SX instructions a call runs: an SX Function's own, or those of the Functions an MX Function calls
    (a serial map's: its callee's times the passes)."""
    if fn.is_a("SXFunction"):
        return fn.n_instructions()
    if fn.class_name() == "Map":
        info = fn.info()
        return info["n"] * instructions(info["f"])
    return sum(instructions(fn.instruction_MX(k).which_function()) for k in range(fn.n_instructions())
               if fn.instruction_id(k) == ca.OP_CALL)


def measure(fn: ca.Function, directory: Path, strip_o1: bool = False) -> dict:
    source = codegen.generate([fn], directory, "jacobian_form")
    if strip_o1:
        source.write_text(source.read_text().replace("ROSCOM_LARGE_FUNCTION static", "static"))
    (directory / "main.c").write_text(_HARNESS % dict(sz_w=fn.sz_w(), sz_iw=fn.sz_iw(), sz_arg=fn.sz_arg(),
                                                      sz_res=fn.sz_res(), nnz=fn.nnz_out(0)))
    flags = [f for f in codegen.CFLAGS if f not in ("-shared", "-fPIC")]
    t = time.perf_counter()
    subprocess.run([codegen.find_compiler(), *flags, "-c", str(source), "-o", str(directory / "jacobian_form.o")], check=True)
    seconds = time.perf_counter() - t
    subprocess.run([codegen.find_compiler(), "-O2", "-I", str(directory), str(directory / "main.c"),
                    str(directory / "jacobian_form.o"), "-lm", "-o", str(directory / "run")], check=True)
    lines = subprocess.run([str(directory / "run")], check=True, capture_output=True, text=True).stdout.split()
    values = ca.DM(fn.sparsity_out(0), ca.DM(np.array(lines[1:], dtype=float))).full()  # sparsities differ
    return {"compile_s": seconds, "call_us": float(lines[0]), "values": values,
            "o1": "ROSCOM_LARGE_FUNCTION static" in source.read_text()}


def main(argv=None):
    ap = parser(__doc__, 0)
    ap.add_argument("--systems", default=SYSTEMS, help=f"comma-separated (default {SYSTEMS})")
    ap.add_argument("--o2", action="store_true", help="also compile the symbolic form without its -O1 mark")
    args = ap.parse_args(argv)
    systems = ["20x20"] if args.quick else args.systems.split(",")
    print(f"{'system':8s} {'form':11s} {'instructions':>12s} {'-O1':>4s} {'compile s':>9s} {'call us':>8s}"
          f" {'max |dJ|':>9s}")
    results = {}
    for name in systems:
        m, _ = build(name)
        forms = {form: jacobians(m, form) for form in ("symbolic", "swept")}
        rows, reference = {}, None
        for form, fn in forms.items():
            variants = [(form, False)] + ([(form + " -O2", True)] if args.o2 and form == "symbolic" else [])
            for label, strip in variants:
                with tempfile.TemporaryDirectory() as tmp:
                    r = measure(fn, Path(tmp), strip)
                reference = r["values"] if reference is None else reference
                difference = float(np.abs(r.pop("values") - reference).max())
                rows[label] = dict(r, instructions=instructions(fn), max_difference=difference)
                print(f"{name:8s} {label:11s} {rows[label]['instructions']:12d} {'yes' if r['o1'] else 'no':>4s} "
                      f"{r['compile_s']:9.2f} {r['call_us']:8.2f} {difference:9.1e}", flush=True)
        results[name] = rows
    write_json("jacobian_forms", results, args.out or RESULTS / "jacobian_forms.json", argv)


if __name__ == "__main__":
    main()
