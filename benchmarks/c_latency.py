"""Per-call latency of the generated C, in the standalone controller example, circle and 7-joint arm.

For each system, ``manifold.write_c_example(dir, function=f)`` writes the generated C, ``main.c``
and the ``Makefile`` for every exported Function ``f``. The generated ``roscom_manifold.c`` is
compiled once per flag set with exactly the Makefile's rule (``$(CC) $(CFLAGS) ...``, default
``-O2 -Wall``; then ``-O3 -march=native``) and linked with each example's ``main.c``; for the
circle the velocity-map example is also built by ``make`` itself, to check that the shipped
Makefile works. Then:

- ``./controller < inputs.txt`` once: its outputs are checked against the Python Function;
- ``./controller --bench N < inputs.txt``, repeated ``--repeats`` times: the mean ns per call of
  each repetition (its clock_gettime loop), summarised as median and p99 over repetitions; on a
  loaded machine a loop mean also counts other processes' time slices;
- a per-call variant of the same main (one clock_gettime pair around every call, written beside
  it, not shipped): median and p99 over single calls, less the measured cost of an empty timed
  call. Its median is the headline figure: a preempted call lands in the tail, not the median.

All binaries are built first and then measured in interleaved rounds (every flag set and
function once per round), so that the flag sets see the same load.

    python benchmarks/c_latency.py [--quick] [--flags "-O2 -Wall" "-O3 -march=native"] [--out ...]
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

import roscom_opt as ro  # noqa: E402
from _common import arm_manifold, circle_manifold, parser, percall, write_json  # noqa: E402
from roscom_opt.codegen import compile_functions, find_compiler  # noqa: E402
from roscom_opt.fastcall import BoundFunction  # noqa: E402

TARGETS_NS = {"circle": 2000.0, "arm7": 10000.0}  # velocity_map per call (BENCHMARKS.md)
PERCALL_SAMPLES = 20000
QUICK_FUNCTIONS = ("manifold_jacobian", "velocity_map", "acceleration_map")

# Replaces the bench loop of the template's main with per-call timing (written only beside it).
_PERCALL_LOOP = r"""
  if (calls > 0) {
    struct timespec t0, t1;
    double* ns = malloc(calls * sizeof(double));
    double* empty = malloc(calls * sizeof(double));
    for (long c = 0; c < calls; ++c) {
      clock_gettime(CLOCK_MONOTONIC, &t0);
      clock_gettime(CLOCK_MONOTONIC, &t1);
      empty[c] = (t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec);
    }
    for (long c = 0; c < calls; ++c) {
      clock_gettime(CLOCK_MONOTONIC, &t0);
      FN(arg, res, iw, w, 0);
      clock_gettime(CLOCK_MONOTONIC, &t1);
      ns[c] = (t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec);
    }
    for (long c = 0; c < calls; ++c) printf("%.1f %.1f\n", ns[c], empty[c]);
    return 0;
  }
"""


def example_inputs(m, layer) -> dict[str, np.ndarray]:
    """Every input a manifold Function can take, at a real state: the layer's bound arrays after a step."""
    return {"q": layer._q, "s": layer._s, "x": layer._x, "dx": layer._dx, "p": layer._p, "r": m.offsets,
            "N_prev": layer._N_prev, "alpha": layer._alpha, "K_c": np.array([10.0]), "K_v": np.array([20.0]),
            "v_max": layer.velocity_limit, "v_lo": -layer.velocity_limit, "v_hi": layer.velocity_limit, "a_max": layer.acceleration_limit, "dt": np.array([layer.dt]),
            "dq": layer._dq, "psi_prev": layer._psi_prev, "predicted_prev": np.zeros(m.n_rows),
            "q_predicted_prev": layer._q}


def makefile_cflags(makefile: Path) -> str:
    match = re.search(r"^CFLAGS \?= (.*)$", makefile.read_text(), re.M)
    return match.group(1).strip() if match else "-O2 -Wall"


def sh(cmd, cwd, stdin=None, timeout=900):
    proc = subprocess.run(cmd, cwd=cwd, shell=isinstance(cmd, str), input=stdin, capture_output=True, text=True,
                          timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"{cmd} failed in {cwd}:\n{proc.stderr[-2000:]}")
    return proc.stdout


def parse_outputs(text: str) -> dict[str, np.ndarray]:
    out = {}
    for line in text.strip().splitlines():
        name, *values = line.split()
        out[name] = np.array([float(v) for v in values])
    return out


def bench_system(name, m, q0, p, level, flag_sets, repeats, quick, workdir: Path):
    kw = dict(level=level, velocity_limit=1.5, acceleration_limit=10.0)
    layer = ro.SafetyLayer(m, 0.01, **kw)
    dq = np.zeros(m.nq)
    layer.reset(q0, dq, None, p)
    layer.command(np.full(layer.action_dim, 0.3), q0, dq, None, None, p)
    values = example_inputs(m, layer)
    fns = m.functions
    cc = find_compiler()
    root = workdir / name
    examples = {}
    chosen = QUICK_FUNCTIONS if quick else tuple(fns)
    for fname, fn in ((f, fns[f]) for f in chosen):
        d = root / fname
        makefile = m.write_c_example(d, function=fname)
        inputs = [values[fn.name_in(i)] for i in range(fn.n_in())]
        (d / "inputs.txt").write_text("\n".join(" ".join(f"{v:.17g}" for v in a.ravel()) for a in inputs) + "\n")
        main_c = (d / "main.c").read_text()
        start, end = main_c.index("  if (calls > 0) {"), main_c.index("  if (FN(arg, res, iw, w, 0) != 0)")
        (d / "main_percall.c").write_text(main_c[:start] + _PERCALL_LOOP + main_c[end:])
        shaped = [np.reshape(a, fn.size_in(i), order="F") for i, a in enumerate(inputs)]  # column-major
        expected = {fn.name_out(i): np.asarray(o).ravel(order="F") for i, o in enumerate(fn.call(shaped))}
        examples[fname] = (d, makefile, expected, fn.n_instructions())
    source = root / "velocity_map" / "roscom_manifold.c"
    result = {"c_source_bytes": source.stat().st_size,
              "instructions": {f: e[3] for f, e in examples.items()}, "flags": {}}
    if name == "circle" or quick:
        # The shipped Makefile, as a user runs it.
        d = examples["velocity_map"][0]
        t0 = time.perf_counter()
        sh(["make", "-s"], d)
        result["make_seconds"] = time.perf_counter() - t0
        (d / "controller").unlink()
    # Build every (flag set, function) pair first, then measure them in interleaved rounds, so
    # that a change in the machine's load over minutes hits every flag set alike.
    builds = []
    for flags in flag_sets:
        objdir = root / ("obj" + re.sub(r"[^A-Za-z0-9]+", "_", flags))
        objdir.mkdir(exist_ok=True)
        shutil.copy(source, objdir / "roscom_manifold.c")
        shutil.copy(source.with_suffix(".h"), objdir / "roscom_manifold.h")
        t0 = time.perf_counter()
        sh(f"{cc} {flags} -c roscom_manifold.c -o roscom_manifold.o", objdir)
        result["flags"][flags] = {"compile_seconds": time.perf_counter() - t0, "functions": {}}
        tag = re.sub(r"[^A-Za-z0-9]+", "_", flags)
        for fname, (d, makefile, expected, n_instr) in examples.items():
            obj = objdir / "roscom_manifold.o"
            exe, exe_pc = f"controller{tag}", f"controller_percall{tag}"
            sh(f"{cc} {flags} -o {exe} main.c {obj} -lm", d)
            sh(f"{cc} {flags} -o {exe_pc} main_percall.c {obj} -lm", d)
            stdin = (d / "inputs.txt").read_text()
            got = parse_outputs(sh([f"./{exe}"], d, stdin))
            err = max(float(np.abs(got[k] - v).max(initial=0.0)) for k, v in expected.items())
            # Size N so that one repetition lasts about 20 ms (at least 1000 calls).
            probe = float(sh([f"./{exe}", "--bench", "2000"], d, stdin).split()[0])
            calls = int(min(max(0.02e9 / max(probe, 1.0), 1000), 2_000_000))
            if quick:
                calls = min(calls, 20000)
            builds.append({"flags": flags, "fname": fname, "dir": d, "exe": exe, "exe_pc": exe_pc, "stdin": stdin,
                           "err": err, "calls": calls, "n_instr": n_instr, "means": [], "per_call": [],
                           "overhead": []})
    samples = 1000 if quick else PERCALL_SAMPLES // repeats + 1
    for _ in range(repeats):
        for b in builds:
            d, stdin = b["dir"], b["stdin"]
            b["means"].append(float(sh([f"./{b['exe']}", "--bench", str(b["calls"])], d, stdin).split()[0]))
            raw = np.array([[float(v) for v in line.split()] for line in
                            sh([f"./{b['exe_pc']}", "--bench", str(samples)], d, stdin).strip().splitlines()])
            overhead = float(np.median(raw[:, 1]))
            b["overhead"].append(overhead)
            b["per_call"].append(raw[:, 0] - overhead)
    for b in builds:
        means, per_call = np.array(b["means"]), np.concatenate(b["per_call"])
        result["flags"][b["flags"]]["functions"][b["fname"]] = {
            "instructions": b["n_instr"], "max_output_error": b["err"], "calls_per_repeat": b["calls"],
            "bench_mean_ns": {"median": float(np.median(means)), "p99": float(np.percentile(means, 99)),
                              "min": float(np.min(means)), "repeats": len(means)},
            "per_call_ns": {"median": float(np.median(per_call)), "p99": float(np.percentile(per_call, 99)),
                            "samples": int(per_call.size), "clock_overhead_ns": float(np.median(b["overhead"]))},
        }
    # The same map from Python: the compiled .so (codegen's -O2 -fPIC -shared) via Function.buffer, as the
    # layer's interpreted-step path (QP mode) calls it.
    map_name = f"{level}_map"
    bound = BoundFunction(compile_functions({map_name: fns[map_name]})[map_name], values)
    trig = percall(bound.trigger, 5000)
    result["python_trigger_ns"] = {f"{level}_map": {"median": trig["median_us"] * 1e3, "p99": trig["p99_us"] * 1e3}}
    return result


def main(argv=None):
    ap = parser(__doc__, 0)
    ap.add_argument("--flags", nargs="+", default=None, help="flag sets (default: the Makefile's, then -O3 -march=native)")
    ap.add_argument("--repeats", type=int, default=15, help="measurement rounds (each: --bench N and per-call samples)")
    ap.add_argument("--systems", default="circle,arm7")
    ap.add_argument("--keep", type=Path, default=None, help="build in this folder and keep it")
    args = ap.parse_args(argv)
    systems = {"circle": circle_manifold, "arm7": arm_manifold}
    names = ["circle"] if args.quick else args.systems.split(",")
    repeats = 3 if args.quick else args.repeats
    workdir = args.keep or Path(tempfile.mkdtemp(prefix="roscom_c_bench_"))
    results = {}
    try:
        for name in names:
            m, q0 = systems[name]()
            p = np.array([0.0]) if m.np else None
            tmpl = m.write_c_example(workdir / "_makefile_probe", function="velocity_map")
            default_flags = makefile_cflags(tmpl)
            flag_sets = args.flags or ([default_flags] if args.quick else [default_flags, "-O3 -march=native -Wall"])
            res = bench_system(name, m, q0, p, "velocity", flag_sets, repeats, args.quick, workdir)
            res["target_ns"] = TARGETS_NS[name]
            vm = res["flags"][flag_sets[0]]["functions"]["velocity_map"]
            # Per-call median: a loop mean on a loaded machine counts other processes' time slices.
            res["target_met"] = bool(vm["per_call_ns"]["median"] <= TARGETS_NS[name])
            results[name] = res
            print(f"--- {name}: {m.nq} joints, {m.n_rows} rows; generated C {res['c_source_bytes'] / 1e3:.0f} kB ---")
            for flags, fr in res["flags"].items():
                print(f"  [{flags}] compile {fr['compile_seconds']:.1f} s")
                for fname, r in fr["functions"].items():
                    b, pc = r["bench_mean_ns"], r["per_call_ns"]
                    print(f"    {fname:20s} {r['instructions']:6d} instr  --bench mean/call: median {b['median']:9.1f} ns "
                          f"p99 {b['p99']:9.1f} ns | per call: median {pc['median']:9.1f} ns p99 {pc['p99']:9.1f} ns"
                          f"  (output err {r['max_output_error']:.1e})")
            if len(flag_sets) > 1:
                a = res["flags"][flag_sets[0]]["functions"]["velocity_map"]["per_call_ns"]["median"]
                b = res["flags"][flag_sets[1]]["functions"]["velocity_map"]["per_call_ns"]["median"]
                res["velocity_map_ratio_flags"] = a / b
                print(f"  velocity_map per-call median, {flag_sets[0]} / {flag_sets[1]}: {a / b:.2f}x")
            pt = res["python_trigger_ns"]["velocity_map"]
            print(f"  Python layer's map trigger (codegen -O2 .so through Function.buffer): "
                  f"median {pt['median']:.0f} ns, p99 {pt['p99']:.0f} ns")
    finally:
        if args.keep is None:
            shutil.rmtree(workdir, ignore_errors=True)
    write_json("c_latency", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
