"""How the layer's cost and the generated C's compile time grow with joints and with constraint rows.

Two families of :func:`_common.chain_manifold` (a generated spatial chain, half-space rows on its
frames, a strictly feasible home pose): ``joints`` 2..50 with 4 rows, and ``rows`` 1..100 on 7
joints. For each size:

- ``instructions``: the velocity map's CasADi instruction count, the machine-independent cost;
- ``interpreted``: ``SafetyLayer.command`` and the bare map evaluation on CasADi's interpreted
  Functions (``compiled=False``), which execute the same instruction list (every size);
- ``compiled``: the same on the generated C, for sizes whose velocity map has at most
  ``--max-compile-instructions`` instructions (default 60000: up to 20 rows on 7 joints): the
  map is straight-line code and gcc -O2 time grows faster than linearly with it (50 rows on 7
  joints, 301k instructions, ran over four minutes and took 13 GB before it was stopped), so
  larger sizes are not compiled;
- ``compile_s``: ``roscom_opt.codegen.compile_functions(manifold.functions, directory=fresh)``
  (all seven Functions), split into C generation and compilation, with the C size.

Cost model of one velocity-map evaluation, ``m`` rows (all slack rows here), ``n`` joints,
``k = n`` tangent directions, ``nz = n + m``: ``J J^T`` O(m^2 n); two Cholesky factorisations of
it O(m^3) (the undamped one only for its smallest pivot); solves for the correction and for
``J^+ J N_prev`` O(m^2 k + m nz k); four Newton-Schulz polar iterations O(nz k^2) each. With a
fixed small ``m`` the polar term makes it O(n^3) in joints; with fixed ``n`` the Cholesky makes
it O(m^3) in rows. The fitted log-log slopes over the largest sizes are printed: of the
instruction count (the cost model, exact) and of the measured times, which also carry the
machine's load and, past about 500k instructions, the interpreter's instruction list falling out
of cache (its ns per instruction grows; see the table).

    python benchmarks/scaling.py [--quick] [--max-compile-instructions 60000] [--out ...]
"""
from __future__ import annotations

import hashlib
import os
import shutil
import sys
import tempfile
import time
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import roscom_opt as ro  # noqa: E402
from _common import RESULTS, chain_manifold, parser, stats, write_json  # noqa: E402
from roscom_opt import codegen  # noqa: E402

JOINTS = (2, 3, 5, 7, 10, 15, 20, 30, 40, 50)
ROWS = (1, 2, 5, 10, 20, 35, 50, 70, 100)
FIXED_ROWS, FIXED_JOINTS = 4, 7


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


def compile_timed(m, cache_root: Path):
    """Generate + compile ``m.functions`` in a fresh folder (timed); seed the layer's cache with the result."""
    fresh = Path(tempfile.mkdtemp(prefix="roscom_scaling_"))
    try:
        t0 = time.perf_counter()
        source = codegen.generate(m.functions.values(), fresh / "gen_only")
        gen_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        codegen.compile_functions(m.functions, directory=fresh / "build")
        total_s = time.perf_counter() - t0
        size = source.stat().st_size
        # The layer's compile_functions caches by the source hash: put the library where it looks.
        digest = hashlib.sha256((fresh / "build" / "roscom_manifold.c").read_bytes()).hexdigest()[:16]
        (cache_root / digest).mkdir(parents=True, exist_ok=True)
        shutil.copy(fresh / "build" / "roscom_manifold.so", cache_root / digest / "roscom_manifold.so")
    finally:
        shutil.rmtree(fresh, ignore_errors=True)
    return {"generate_s": gen_s, "compile_functions_s": total_s, "gcc_s": max(total_s - gen_s, 0.0),
            "c_bytes": size}


def one_size(n, rows, args, cache_root):
    t0 = time.perf_counter()
    m, q0 = chain_manifold(n, rows)
    fns = m.functions
    build_s = time.perf_counter() - t0
    instr = fns["velocity_map"].n_instructions()
    entry = {"joints": n, "rows": m.n_rows, "tangent_dim": m.tangent_dim, "instructions": instr,
             "build_s": build_s}
    layer = ro.SafetyLayer(m, 0.01, compiled=False, velocity_limit=1.5)
    entry["interpreted_command"], entry["interpreted_map"] = time_layer(layer, q0, args.budget, args.steps)
    entry["interpreted_ns_per_instruction"] = entry["interpreted_map"]["median_us"] * 1e3 / instr
    if instr <= args.max_compile_instructions:
        entry["compile"] = compile_timed(m, cache_root)
        t0 = time.perf_counter()
        layer = ro.SafetyLayer(m, 0.01, compiled=True, velocity_limit=1.5)
        entry["compiled_layer_setup_s"] = time.perf_counter() - t0
        assert layer.compiled
        entry["compiled_command"], entry["compiled_map"] = time_layer(layer, q0, args.budget, args.steps)
        entry["compiled_ns_per_instruction"] = entry["compiled_map"]["median_us"] * 1e3 / instr
    return entry


def slope(xs, ys, last=4):
    xs, ys = np.log(np.asarray(xs[-last:], float)), np.log(np.asarray(ys[-last:], float))
    return float(np.polyfit(xs, ys, 1)[0]) if len(xs) >= 2 else float("nan")


def plot(results, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter, ScalarFormatter
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.3))
    for ax, family, xkey, xlabel in ((axes[0], "joints", "joints", f"joints ({FIXED_ROWS} rows)"),
                                     (axes[1], "rows", "rows", f"constraint rows ({FIXED_JOINTS} joints)")):
        es = results[family]
        x = [e[xkey] for e in es]
        ax.loglog(x, [e["interpreted_command"]["median_us"] for e in es], "o-", label="command, interpreted")
        ax.loglog(x, [e["interpreted_map"]["median_us"] for e in es], "s--", label="map only, interpreted")
        xc = [e[xkey] for e in es if "compiled_command" in e]
        if xc:
            ax.loglog(xc, [e["compiled_command"]["median_us"] for e in es if "compiled_command" in e], "o-",
                      label="command, compiled C")
            ax.loglog(xc, [e["compiled_map"]["median_us"] for e in es if "compiled_map" in e], "s--",
                      label="map only, compiled C")
        ax2 = ax.twinx()
        ax2.loglog(x, [e["instructions"] for e in es], ":", color="grey", label="instructions (right)")
        ax2.set_ylabel("velocity-map instructions (dotted)")
        for a in (ax, ax2):
            a.xaxis.set_major_formatter(ScalarFormatter())
            a.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xticks(x)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("median us per step")
        ax.set_title(f"cost vs {family}")
        ax.legend(fontsize=7, loc="upper left")
    ax = axes[2]
    pts = [(e["instructions"], e["compile"]) for fam in ("joints", "rows") for e in results[fam] if "compile" in e]
    if pts:
        pts.sort(key=lambda p: p[0])
        ax.loglog([p[0] for p in pts], [p[1]["compile_functions_s"] for p in pts], "o-", label="compile_functions (gcc -O2)")
        ax.loglog([p[0] for p in pts], [p[1]["generate_s"] for p in pts], "s--", label="C generation only")
    ax.set_xlabel("velocity-map instructions")
    ax.set_ylabel("seconds")
    ax.set_title("generated C: compile time vs size")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = parser(__doc__, 2000)
    ap.add_argument("--budget", type=float, default=1.5, help="seconds of timing per size and path")
    ap.add_argument("--max-compile-instructions", type=int, default=60000)
    ap.add_argument("--joints", default=",".join(map(str, JOINTS)))
    ap.add_argument("--rows", default=",".join(map(str, ROWS)))
    ap.add_argument("--plot", type=Path, default=None, help="PNG (default results/benchmarks/scaling.png)")
    args = ap.parse_args(argv)
    if args.quick:
        args.joints, args.rows, args.budget, args.steps = "2,3", "1,2", 0.2, 200
        args.max_compile_instructions = min(args.max_compile_instructions, 1500)  # compiles the 2-joint chain only
    cache_root = Path(tempfile.mkdtemp(prefix="roscom_scaling_cache_"))
    old_cache = os.environ.get("ROSCOM_CACHE_DIR")
    os.environ["ROSCOM_CACHE_DIR"] = str(cache_root)
    results = {"fixed_rows": FIXED_ROWS, "fixed_joints": FIXED_JOINTS,
               "max_compile_instructions": args.max_compile_instructions, "joints": [], "rows": []}
    try:
        for family, sizes in (("joints", args.joints), ("rows", args.rows)):
            print(f"--- vs {family} ---")
            print(f"{'n':>4} {'rows':>4} {'instr':>9} {'interp cmd us':>14} {'interp map us':>14} {'ns/instr':>8} "
                  f"{'C cmd us':>9} {'C map us':>9} {'ns/instr':>8} {'compile s':>10} {'C kB':>8}")
            for size in [int(s) for s in sizes.split(",") if s]:
                n, rows = (size, FIXED_ROWS) if family == "joints" else (FIXED_JOINTS, size)
                e = one_size(n, rows, args, cache_root)
                results[family].append(e)
                c = e.get("compile")
                print(f"{n:4d} {rows:4d} {e['instructions']:9d} {e['interpreted_command']['median_us']:14.1f} "
                      f"{e['interpreted_map']['median_us']:14.1f} {e['interpreted_ns_per_instruction']:8.2f} "
                      f"{e['compiled_command']['median_us'] if c else float('nan'):9.1f} "
                      f"{e['compiled_map']['median_us'] if c else float('nan'):9.2f} "
                      f"{e['compiled_ns_per_instruction'] if c else float('nan'):8.2f} "
                      f"{c['compile_functions_s'] if c else float('nan'):10.1f} {c['c_bytes'] / 1e3 if c else float('nan'):8.0f}",
                      flush=True)
    finally:
        if old_cache is None:
            os.environ.pop("ROSCOM_CACHE_DIR", None)
        else:
            os.environ["ROSCOM_CACHE_DIR"] = old_cache
        shutil.rmtree(cache_root, ignore_errors=True)
    fits = {}
    for family, key in (("joints", "joints"), ("rows", "rows")):
        es = results[family]
        x = [e[key] for e in es]
        fits[family] = {"instructions": slope(x, [e["instructions"] for e in es]),
                        "interpreted_map": slope(x, [e["interpreted_map"]["median_us"] for e in es])}
        comp = [e for e in es if "compiled_map" in e]
        if len(comp) >= 2:
            fits[family]["compiled_map"] = slope([e[key] for e in comp], [e["compiled_map"]["median_us"] for e in comp])
    pts = sorted((e["instructions"], e["compile"]["compile_functions_s"]) for f in ("joints", "rows")
                 for e in results[f] if "compile" in e)
    if len(pts) >= 2:
        fits["compile_s_vs_instructions"] = slope([p[0] for p in pts], [p[1] for p in pts])
    results["loglog_slopes_last4"] = fits
    print("log-log slopes over the largest 4 sizes: " + ", ".join(
        f"{fam}: " + " ".join(f"{k} {v:.2f}" for k, v in d.items()) if isinstance(d, dict) else f"{fam} {d:.2f}"
        for fam, d in fits.items()))
    png = args.plot or (RESULTS / "scaling.png" if args.out is None else args.out.with_suffix(".png"))
    plot(results, png)
    results["plot"] = str(png)
    print(f"wrote {png}")
    write_json("scaling", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
