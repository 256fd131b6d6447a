"""How the layer's cost, the generated C's compile time and its peak memory grow with joints and rows.

Two families of :func:`_common.chain_manifold` (a generated spatial chain, half-space rows on its
frames, a strictly feasible home pose): ``joints`` 2..50 with 4 rows, and ``rows`` 1..100 on 7
joints; and ``--extra`` systems: 50 joints x 10 rows (a target of issue 12), BENCHMARKS.md's
7-joint 15-row arm (``arm7``) and the paper's circle. Every system is built with ``map_form=--form``
(default ``auto``: ``ConstraintManifold`` picks unrolled SX or compact MX linear algebra by size,
``docs/architecture.md`` item 12). For each:

- ``instructions``: the discrete velocity map's CasADi instruction count in its form (an MX
  Function counts its nodes, a call of a loop-form step as one: not comparable across forms);
  ``unrolled_size``: the multiply-adds of its dense linear algebra that decide ``auto``;
- ``interpreted``: ``SafetyLayer.command`` and the bare map evaluation on CasADi's interpreted
  Functions (``compiled=False``);
- ``compile``: from a cold start in a fresh folder, the Functions a velocity-level discrete
  ``SafetyLayer`` compiles (``LAYER_FUNCTIONS``): C generation, then the compiler exactly as
  ``roscom_opt.codegen.compile_shared`` runs it (``-O2 -fPIC -shared``), its wall time and its peak
  resident memory (GNU ``/usr/bin/time -f %M``, the largest of the compiler's processes; without it
  ``os.wait4``'s ``ru_maxrss``, an upper bound that includes this process's own size), and its CPU
  seconds (``gcc_cpu_s``: user + system of the compiler's processes, ``os.wait4``'s rusage, which
  counts every descendant that was waited for; wall time moves with the load, this much less), beside
  the generation's (``generate_cpu_s``, this process's ``time.process_time``);
- ``compiled_map``: the bare compiled map, bound once (``fastcall.BoundFunction``) and triggered on
  the home pose;
- ``daqp``: the anchor, a persistent DAQP workspace (``qp_anchor.Filters``) solving the QP filter on the
  rows the compiled map evaluated at the home pose, timed interleaved with it; ``gflops``: twice
  ``qp_anchor.multiply_adds`` (the cost model of the map's form) over the compiled map's median, beside
  ``dgemm_gflops``, a single-thread numpy dgemm timed at the start of the run;
- ``other_form``: for sizes whose ``unrolled_size`` is at most ``--compare-max`` (default 40000, the
  unrolled form's compile stays under about a minute), the other form too, compiled the same way,
  its map timed interleaved with this one's: ``ratio`` is its median over this form's. This is
  the measurement that sets ``manifold.AUTO_UNROLLED_MAX``.

``--build-only`` measures set-up alone instead: for each ``--extra`` system and ``--levels`` level, a
fresh process (no built Functions) with a fresh ``ROSCOM_CACHE_DIR`` (no compiled library) builds the
default compiled ``SafetyLayer`` (discrete map): its wall seconds, that process's CPU seconds (CasADi,
code generation) and the compiler's (``RUSAGE_CHILDREN``); the system's manifold is made beforehand.
It measures whichever package the interpreter imports (``PYTHONPATH`` another checkout to compare);
results/benchmarks/scaling_build.json.

Cost model of one velocity-map evaluation, ``m`` rows (all slack rows here), ``n`` joints,
``k = n`` tangent directions, ``nz = n + m``: ``J J^T`` O(m^2 n); two Cholesky factorisations of
it O(m^3) (the undamped one only for its smallest pivot); solves for the correction and for
``J^+ J N_prev`` O(m^2 k + m nz k); four Newton-Schulz polar iterations O(nz k^2) each. The
unrolled form is that many instructions of straight-line code; the compact form is loops.

    python benchmarks/scaling.py [--quick] [--form auto|unrolled|compact] [--compare-max 40000] [--extra 50x10]
                                 [--out ...]
    python benchmarks/scaling.py --build-only [--extra 7x35,50x100] [--levels velocity,acceleration]
"""
from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # the dgemm beside the map is single-threaded, as the map is

import numpy as np  # noqa: E402

import roscom_opt as ro  # noqa: E402
from _common import (RESULTS, interleaved, parser, stats,  # noqa: E402
                     write_json)
from qp_anchor import Filters, build as system, dgemm_gflops, multiply_adds  # noqa: E402
from roscom_opt import codegen  # noqa: E402
from roscom_opt.fastcall import BoundFunction  # noqa: E402
from roscom_opt.manifold import MAP_FORMS, unrolled_size  # noqa: E402
from roscom_opt.tangent import null_space_svd  # noqa: E402

JOINTS = (2, 3, 5, 7, 10, 15, 20, 30, 40, 50)
ROWS = (1, 2, 5, 10, 20, 35, 50, 70, 100)
FIXED_ROWS, FIXED_JOINTS = 4, 7
EXTRA = "50x10,50x100,arm7,circle"
# What SafetyLayer._select_functions compiles for a velocity-level layer with the discrete map.
LAYER_FUNCTIONS = ("discrete_velocity_map", "manifold_jacobian", "constraint_rows")
DT, V_MAX = 0.01, 1.5
TIME = "/usr/bin/time" if os.access("/usr/bin/time", os.X_OK) else None


def time_layer(layer, q0, budget_s, max_steps, seed=0):
    """``command`` and bare map-trigger times (us) over up to ``max_steps`` steps or ``budget_s``."""
    rng = np.random.default_rng(seed)
    q = q0.copy()
    layer.reset(q)
    clock = time.perf_counter_ns
    cmd, trig = [], []
    start = time.perf_counter()
    for i in range(max_steps):
        a = rng.uniform(-1, 1, layer.action_dim)
        t0 = clock()
        u = layer.command(a, q)
        cmd.append(clock() - t0)
        t0 = clock()
        layer._map.trigger()  # same inputs again: the map alone, without the Python around it
        trig.append(clock() - t0)
        q += layer.dt * u
        if i >= 20 and time.perf_counter() - start > budget_s:
            break
    return stats(np.array(cmd) / 1e3), stats(np.array(trig) / 1e3)


def compile_measured(m, directory: Path):
    """Generate and compile the layer's Functions in ``directory``; times, the compiler's peak memory, the map."""
    fns = {name: m.functions[name] for name in LAYER_FUNCTIONS}
    t0, c0 = time.perf_counter(), time.process_time()
    source = codegen.generate(fns.values(), directory)
    gen_s, gen_cpu = time.perf_counter() - t0, time.process_time() - c0
    library = directory / "roscom_manifold.so"
    cmd = [codegen.find_compiler(), *codegen.CFLAGS, str(source), "-o", str(library), "-lm"]
    report = directory / "peak_kb.txt"
    # A child's ru_maxrss starts at its parent's peak (Linux keeps it across fork and exec), so this
    # process's own size would be counted; GNU time, a small parent, reports cc1's peak instead.
    timed = [TIME, "-f", "%M", "-o", str(report), *cmd] if TIME else cmd
    t0 = time.perf_counter()
    proc = subprocess.Popen(timed)
    _, status, usage = os.wait4(proc.pid, 0)
    gcc_s = time.perf_counter() - t0
    if status != 0:
        raise RuntimeError(f"{' '.join(timed)} failed with status {status}")
    peak_kb = float(report.read_text().split()[-1]) if TIME else usage.ru_maxrss
    loaded = codegen.load(library, [LAYER_FUNCTIONS[0]])[LAYER_FUNCTIONS[0]]
    gcc_cpu = usage.ru_utime + usage.ru_stime
    return {"generate_s": gen_s, "gcc_s": gcc_s, "compile_functions_s": gen_s + gcc_s,
            "generate_cpu_s": gen_cpu, "gcc_cpu_s": gcc_cpu, "compile_functions_cpu_s": gen_cpu + gcc_cpu,
            "gcc_peak_mb": peak_kb / 1024, "peak_from": "/usr/bin/time" if TIME else "wait4 (an upper bound)",
            "c_bytes": source.stat().st_size}, loaded


def map_inputs(m, q0, fn, seed=0):
    """The discrete velocity map's inputs at the home pose: its slack, an SVD basis, a random action."""
    rng = np.random.default_rng(seed)
    s = m.slack_for(q0)
    J = np.array(m.functions["manifold_jacobian"](q0, s, np.zeros(m.nx), np.zeros(m.np), m.offsets)[0])
    values = {"q": q0, "s": s, "r": m.offsets, "N_prev": null_space_svd(J, m.tangent_dim).ravel(order="F"),
              "alpha": rng.uniform(-1, 1, m.tangent_dim), "K_c": [1.0], "v_max": np.full(m.nq, V_MAX),
              "v_lo": np.full(m.nq, -V_MAX), "v_hi": np.full(m.nq, V_MAX),
              "dt": [DT], "predicted_prev": np.zeros(m.n_rows)}
    return {fn.name_in(i): np.ascontiguousarray(values.get(fn.name_in(i), np.zeros(fn.nnz_in(i))), dtype=float)
            for i in range(fn.n_in())}


def rebuilt(m, form):
    return ro.ConstraintManifold(m.constraint_set, m.eta, m.risk, slack=m.slack.kind, slack_beta=m.slack.beta,
                                 rank_tol=m.rank_tol, map_form=form)


def one_size(name, args):
    t0 = time.perf_counter()
    base, q0 = system(name)
    m = rebuilt(base, args.form)
    fns = m.functions
    build_s = time.perf_counter() - t0
    instr = fns[LAYER_FUNCTIONS[0]].n_instructions()
    size = unrolled_size(m.n_rows, m.nz, m.tangent_dim)
    entry = {"system": name, "joints": m.nq, "rows": m.n_rows, "tangent_dim": m.tangent_dim, "form": m.resolved_map_form,
             "instructions": instr, "unrolled_size": size, "build_s": build_s}
    layer = ro.SafetyLayer(m, DT, compiled=False, velocity_limit=V_MAX)
    entry["interpreted_command"], entry["interpreted_map"] = time_layer(layer, q0, args.budget, args.steps)
    entry["interpreted_ns_per_instruction"] = entry["interpreted_map"]["median_us"] * 1e3 / instr
    root = Path(tempfile.mkdtemp(prefix="roscom_scaling_"))
    try:
        entry["compile"], compiled = compile_measured(m, root / "this")
        bound = {"this": BoundFunction(compiled, map_inputs(m, q0, compiled))}
        if size <= args.compare_max:
            other = "compact" if m.resolved_map_form == "unrolled" else "unrolled"
            mo = rebuilt(base, other)
            entry["other_form"] = {"form": other}
            entry["other_form"]["compile"], compiled_o = compile_measured(mo, root / "other")
            bound["other"] = BoundFunction(compiled_o, map_inputs(mo, q0, compiled_o))
            for b in bound.values():
                b.trigger()
            entry["other_form"]["max_abs_difference_u"] = float(np.max(np.abs(bound["other"].out["u"]
                                                                              - bound["this"].out["u"])))
        for b in bound.values():
            for _ in range(50):
                b.trigger()
        # The anchor: a persistent DAQP on the rows this map evaluated, at the same state (qp_anchor.py).
        out = bound["this"].out
        filters = Filters(m.nq, np.array([not r.has_slack for r in m.rows]))
        qp = filters.data(out["J_q"].reshape(m.nq, m.n_rows).T.copy(), out["g_rows"].copy(),
                          np.random.default_rng(0).uniform(-V_MAX, V_MAX, m.nq))
        calls = {k: b.trigger for k, b in bound.items()}
        calls["daqp"] = lambda: filters.solve_daqp(*qp)
        times = interleaved(calls, args.map_calls)
        entry["compiled_map"] = stats(times["this"])
        entry["daqp"] = stats(times["daqp"])
        entry["multiply_adds"] = multiply_adds(m)
        entry["gflops"] = 2 * entry["multiply_adds"] / (entry["compiled_map"]["median_us"] * 1e3)
        entry["compiled_ns_per_instruction"] = entry["compiled_map"]["median_us"] * 1e3 / instr
        if "other" in times:
            entry["other_form"]["compiled_map"] = stats(times["other"])
            entry["other_form"]["ratio"] = float(np.median(times["other"]) / np.median(times["this"]))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return entry


def slope(xs, ys, last=4):
    xs, ys = np.log(np.asarray(xs[-last:], float)), np.log(np.asarray(ys[-last:], float))
    return float(np.polyfit(xs, ys, 1)[0]) if len(xs) >= 2 else float("nan")


def plot(results, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter, ScalarFormatter
    fig, axes = plt.subplots(1, 5, figsize=(25, 4.3))
    for ax, family, xkey, xlabel in ((axes[0], "joints", "joints", f"joints ({FIXED_ROWS} rows)"),
                                     (axes[1], "rows", "rows", f"constraint rows ({FIXED_JOINTS} joints)")):
        es = results[family]
        x = [e[xkey] for e in es]
        ax.loglog(x, [e["interpreted_command"]["median_us"] for e in es], "o-", label="command, interpreted")
        ax.loglog(x, [e["interpreted_map"]["median_us"] for e in es], "s--", label="map only, interpreted")
        ax.loglog(x, [e["compiled_map"]["median_us"] for e in es], "s-", label="map only, compiled C")
        ax.loglog(x, [e["daqp"]["median_us"] for e in es], "k^-", label="persistent DAQP, same rows")
        xo = [e[xkey] for e in es if "other_form" in e]
        if xo:
            ax.loglog(xo, [e["other_form"]["compiled_map"]["median_us"] for e in es if "other_form" in e], "x:",
                      label="map only, compiled C, the other form")
        for e in es:
            ax.annotate(e["form"][0], (e[xkey], e["compiled_map"]["median_us"]), fontsize=7)
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xticks(x)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("median us per step (u: unrolled, c: compact)")
        ax.set_title(f"cost vs {family}")
        ax.legend(fontsize=7, loc="upper left")
    ax = axes[2]
    for family, marker in (("joints", "o"), ("rows", "s")):
        es = results[family]
        x = [e[family] for e in es]
        ax.semilogy(x, [e["compile"]["compile_functions_s"] for e in es], marker + "-", label=f"compile wall s vs {family}")
        ax.semilogy(x, [e["compile"]["compile_functions_cpu_s"] for e in es], marker + ":",
                    label=f"compile CPU s vs {family}")
        ax.semilogy(x, [e["compile"]["gcc_peak_mb"] / 1e3 for e in es], marker + "--", label=f"gcc peak GB vs {family}")
    ax.axhline(30, color="grey", lw=0.5)
    ax.set_xlabel("joints (4 rows) or rows (7 joints)")
    ax.set_title("cold compile of the layer's Functions (gcc -O2)")
    ax.legend(fontsize=7)
    # Every system, the extras (50 x 100, ...) included, against one measure of size: the cost model's work.
    every = [e for family in ("joints", "rows", "extra") for e in results[family]]
    macs = [e["multiply_adds"] for e in every]
    ax = axes[3]
    ax.loglog(macs, [e["compiled_map"]["median_us"] for e in every], "s", label="map only, compiled C")
    ax.loglog(macs, [e["daqp"]["median_us"] for e in every], "k^", label="persistent DAQP, same rows")
    for e, x in zip(every, macs):
        ax.annotate(f"{e['joints']}x{e['rows']}", (x, e["compiled_map"]["median_us"]), fontsize=6)
    ax.set_xlabel("multiply-adds of the map's linear algebra (cost model)")
    ax.set_ylabel("median us per call")
    ax.set_title("compiled map against its DAQP anchor, every system")
    ax.legend(fontsize=7, loc="upper left")
    ax = axes[4]
    ax.loglog(macs, [e["gflops"] for e in every], "o", label="compiled map")
    for e, x in zip(every, macs):
        ax.annotate(f"{e['joints']}x{e['rows']}", (x, e["gflops"]), fontsize=6)
    ax.axhline(results["dgemm_gflops"], color="grey", lw=0.8, label="single-thread dgemm 256, same run")
    ax.set_xlabel("multiply-adds of the map's linear algebra (cost model)")
    ax.set_ylabel("GFlop/s (2 x the cost model's multiply-adds)")
    ax.set_title("arithmetic rate of the compiled map")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def layer_build(name: str, level: str) -> dict:
    """Seconds this process takes to build ``name``'s compiled layer at ``level`` (``--build-only``)."""
    m, _ = system(name)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings(record=True) as caught:  # why a layer runs interpreted, where it does
        warnings.simplefilter("always")
        layer = ro.SafetyLayer(m, DT, level=level)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    compiler = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return {"system": name, "level": level, "compiled": layer.compiled, "build_s": wall, "python_cpu_s": cpu,
            "compiler_cpu_s": compiler, "cpu_s": cpu + compiler, "warnings": [str(w.message)[:2000] for w in caught]}


def cold_builds(systems: list[str], levels: list[str]) -> list[dict]:
    """:func:`layer_build` of each system and level, each in a fresh process and a fresh library cache."""
    found = []
    for name in systems:
        for level in levels:
            with tempfile.TemporaryDirectory() as cache:
                code = (f"import json, sys; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
                        f"from scaling import layer_build; print(json.dumps(layer_build({name!r}, {level!r})))")
                done = subprocess.run([sys.executable, "-c", code], env={**os.environ, "ROSCOM_CACHE_DIR": cache},
                                      capture_output=True, text=True, check=True)
            e = json.loads(done.stdout.splitlines()[-1])
            print(f"{name:>8} {level:>12} {e['build_s']:8.1f} {e['python_cpu_s']:8.1f} {e['compiler_cpu_s']:8.1f} "
                  f"{e['cpu_s']:8.1f} {e['compiled']!s:>8}", flush=True)
            for message in e.get("warnings", []):
                print(f"    warned: {message[:300]}")
            found.append(e)
    return found


def main(argv=None):
    ap = parser(__doc__, 2000)
    ap.add_argument("--budget", type=float, default=1.5, help="seconds of timing per size and path")
    ap.add_argument("--form", choices=MAP_FORMS, default="auto")
    ap.add_argument("--compare-max", type=int, default=40000,
                    help="time the other form too where unrolled_size is at most this")
    ap.add_argument("--map-calls", type=int, default=3000, help="interleaved calls of each compiled map")
    ap.add_argument("--joints", default=",".join(map(str, JOINTS)))
    ap.add_argument("--rows", default=",".join(map(str, ROWS)))
    ap.add_argument("--extra", default=EXTRA, help="further sizes JOINTSxROWS (issue 12's targets)")
    ap.add_argument("--plot", type=Path, default=None, help="PNG (default results/benchmarks/scaling.png)")
    ap.add_argument("--build-only", action="store_true",
                    help="only the cold set-up of a compiled layer of each --extra system (default 7x35,50x100)")
    ap.add_argument("--levels", default="velocity,acceleration", help="the layers' levels (--build-only)")
    args = ap.parse_args(argv)
    if args.build_only:
        systems = ["circle"] if args.quick else (args.extra if args.extra != EXTRA else "7x35,50x100").split(",")
        print(f"{'system':>8} {'level':>12} {'wall s':>8} {'py cpu s':>8} {'cc cpu s':>8} {'cpu s':>8} {'compiled':>8}")
        results = {"package": ro.__file__, "builds": cold_builds(systems, args.levels.split(","))}
        write_json("scaling", results, args.out or RESULTS / "scaling_build.json", argv)
        return results
    if args.quick:
        args.joints, args.rows, args.budget, args.steps, args.map_calls = "2,3", "1,2", 0.2, 200, 200
        args.extra = ""
        args.compare_max = min(args.compare_max, 2000)
    results = {"fixed_rows": FIXED_ROWS, "fixed_joints": FIXED_JOINTS, "form": args.form,
               "layer_functions": list(LAYER_FUNCTIONS), "compare_max": args.compare_max, "joints": [], "rows": [],
               "extra": [], "dgemm_gflops": dgemm_gflops()}
    print(f"single-thread dgemm 256: {results['dgemm_gflops']:.1f} GFlop/s")
    for family, sizes in (("joints", args.joints), ("rows", args.rows), ("extra", args.extra)):
        print(f"--- vs {family} ---")
        print(f"{'n':>4} {'rows':>4} {'form':>8} {'instr':>8} {'la size':>9} {'interp cmd us':>13} "
              f"{'interp map us':>13} {'C map us':>9} {'gen s':>6} {'gcc s':>6} {'cpu s':>6} {'gcc MB':>7} {'C kB':>6} "
              f"{'other: gcc s':>12} {'MB':>6} {'map/this':>8} {'DAQP us':>8} {'map/DAQP':>8} {'GFlop/s':>7}")
        for size in [v for v in sizes.split(",") if v]:
            name = (f"{size}x{FIXED_ROWS}" if family == "joints" else f"{FIXED_JOINTS}x{size}" if family == "rows"
                    else size)
            e = one_size(name, args)
            n, rows = e["joints"], e["rows"]
            results[family].append(e)
            c, o = e["compile"], e.get("other_form")
            other = (f"{o['compile']['gcc_s']:12.1f} {o['compile']['gcc_peak_mb']:6.0f} {o['ratio']:8.2f}" if o
                     else f"{'':>12} {'':>6} {'':>8}")
            print(f"{n:4d} {rows:4d} {e['form']:>8} {e['instructions']:8d} {e['unrolled_size']:9d} "
                  f"{e['interpreted_command']['median_us']:13.1f} {e['interpreted_map']['median_us']:13.1f} "
                  f"{e['compiled_map']['median_us']:9.2f} {c['generate_s']:6.2f} {c['gcc_s']:6.1f} "
                  f"{c['compile_functions_cpu_s']:6.1f} "
                  f"{c['gcc_peak_mb']:7.0f} {c['c_bytes'] / 1e3:6.0f} {other} {e['daqp']['median_us']:8.2f} "
                  f"{e['compiled_map']['median_us'] / e['daqp']['median_us']:8.2f} {e['gflops']:7.2f}", flush=True)
    fits = {}
    for family in ("joints", "rows"):
        es = results[family]
        x = [e[family] for e in es]
        fits[family] = {key: slope(x, [e[key]["median_us"] for e in es]) for key in ("interpreted_map", "compiled_map")}
        fits[family]["compile_s"] = slope(x, [e["compile"]["compile_functions_s"] for e in es])
    results["loglog_slopes_last4"] = fits
    print("log-log slopes over the largest 4 sizes: " + ", ".join(
        f"{fam}: " + " ".join(f"{k} {v:.2f}" for k, v in d.items()) for fam, d in fits.items()))
    png = args.plot or (RESULTS / "scaling.png" if args.out is None else args.out.with_suffix(".png"))
    plot(results, png)
    results["plot"] = str(png)
    print(f"wrote {png}")
    write_json("scaling", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
