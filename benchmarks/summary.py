"""The headline figures of results/benchmarks/*.json as Markdown tables (for BENCHMARKS.md).

    python benchmarks/summary.py [--results results/benchmarks]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def load(folder: Path, name: str):
    path = folder / f"{name}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def us(s):
    return f"{s['median_us']:.1f} / {s['p99_us']:.0f}"


def layer_table(doc):
    results = doc["results"]
    r = {key: e for key, e in results.items() if "joints" in e}
    lines = ["| system / level | layer alone | layer (interleaved) | Euler map (interleaved) | interpreted | reference alone | reference (interleaved) | reference / layer (alone; interleaved) | agreement: projector; command where no limit binds (steps) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for key, e in r.items():
        t, c = e["timing"], e["check"]
        lines.append(f"| {key} ({e['joints']} joints, {e['rows']} rows) | {us(t['layer_alone'])} | {us(t['layer'])} | "
                     f"{us(t['layer_euler'])} | {us(t['layer_interpreted'])} | {us(t['reference_alone'])} | "
                     f"{us(t['reference'])} | {e['speedup_alone']:.1f}x; {e['speedup_vs_reference']:.1f}x | "
                     f"{c['max_projector_error']:.0e}; {c['max_command_error_free_steps']:.0e} "
                     f"({c['free_steps']} of {e['steps']}) |")
    lines.append("")
    for key, e in r.items():
        versions = e.get("reference_versions_over_reference")
        if versions:
            t = e["timing"]
            lines.append(f"- {key}, the reference with other user functions (interleaved, x of `reference`): "
                         + ", ".join(f"{name} {us(t[name])} us ({x:.2f}x)" for name, x in versions.items())
                         + f"; same command to {e['check']['max_reference_version_disagreement']:.0e}; "
                         f"layer / reference_numpy {t['reference_numpy']['median_us'] / t['layer']['median_us']:.1f}x")
    real = results.get("real_reference/circle_acceleration")
    if real:
        t = real["timing"]
        lines.append(f"- the reference's own circle step (commit {(real['commit'] or 'unknown')[:7]}, {real['steps']} "
                     f"steps, interleaved, its gains): {us(t['real_reference'])} us; "
                     + ", ".join(f"{name} {us(t[name])} us ({x:.2f}x), command to {real['max_command_difference'][name]:.0e}"
                                 for name, x in real["over_real_reference"].items()))
    lines.append("")
    lines.append("| system (velocity) | layer, mode=nullspace | mode=qp, osqp | mode=qp, daqp | qp osqp / daqp |")
    lines.append("|---|---|---|---|---|")
    for key, e in r.items():
        t = e["timing"]
        if "layer_qp_osqp" in t and "layer_qp_daqp" in t:
            lines.append(f"| {key} | {us(t['layer'])} | {us(t['layer_qp_osqp'])} | {us(t['layer_qp_daqp'])} | "
                         f"{t['layer_qp_osqp']['median_us'] / t['layer_qp_daqp']['median_us']:.2f}x |")
    lines.append("")
    lines.append("Line timings of `command` (median per call, fixed state, us):")
    lines.append("")
    keys = list(next(iter(r.values()))["breakdown_us"])
    lines.append("| part | " + " | ".join(r) + " |")
    lines.append("|---|" + "---|" * len(r))
    for k in keys:
        lines.append(f"| {k} | " + " | ".join(f"{e['breakdown_us'][k]:.2f}" for e in r.values()) + " |")
    return "\n".join(lines)


def c_table(doc):
    lines = ["| system | function | instructions | " + " | ".join(
        f"{fl}: per call median / p99 ns | {fl}: --bench mean, median of repeats ns" for fl in
        next(iter(doc["results"].values()))["flags"]) + " |"]
    ncol = 3 + 2 * len(next(iter(doc["results"].values()))["flags"])
    lines.append("|" + "---|" * ncol)
    for sysname, res in doc["results"].items():
        flags = list(res["flags"])
        for fname in res["flags"][flags[0]]["functions"]:
            cells = []
            for fl in flags:
                r = res["flags"][fl]["functions"][fname]
                cells += [f"{r['per_call_ns']['median']:.0f} / {r['per_call_ns']['p99']:.0f}",
                          f"{r['bench_mean_ns']['median']:.0f}"]
            n = res["flags"][flags[0]]["functions"][fname]["instructions"]
            lines.append(f"| {sysname} | {fname} | {n} | " + " | ".join(cells) + " |")
    lines.append("")
    for sysname, res in doc["results"].items():
        comp = ", ".join(f"{fl}: {v['compile_seconds']:.1f} s" for fl, v in res["flags"].items())
        pt = res["python_trigger_ns"]["velocity_map"]
        lines.append(f"- {sysname}: C source {res['c_source_bytes'] / 1e3:.0f} kB; compile {comp}; "
                     f"Python-side map trigger (the layer's .so) median {pt['median']:.0f} ns, p99 {pt['p99']:.0f} ns"
                     + (f"; velocity_map -O2 / -O3 -march=native {res['velocity_map_ratio_flags']:.2f}x"
                        if "velocity_map_ratio_flags" in res else ""))
    return "\n".join(lines)


def qp_table(doc):
    r = doc["results"]["arm7"]
    lines = [f"Arm: {r['qps_needing_a_solver']} of {r['qps']} QPs need a solver; references: "
             f"{r['reference']['kkt_certified']} KKT-certified, {r['reference']['slsqp']} SLSQP.", "",
             "| backend | alone, median / p99 us | interleaved, median / p99 us | x of osqp (alone) | max error | median error | max KKT residual | failures |",
             "|---|---|---|---|---|---|---|---|"]
    alone = r.get("alone", {})
    base = alone.get("osqp", r["backends"]["osqp"])["median_us"]
    for k, b in r["backends"].items():
        a = alone.get(k)
        lines.append(f"| {k} | {us(a) if a else '-'} | {us(b)} | {a['median_us'] / base:.2f} | " if a else
                     f"| {k} | - | {us(b)} | - | ")
        lines[-1] += (f"{b['max_error']:.1e} | {b['median_error']:.1e} | {b['max_kkt_residual']:.1e} | {b['failures']} |")
    lines.append("")
    for k, s_ in r["all_qps_through_projectionqp"].items():
        lines.append(f"- all {r['qps']} arm QPs through ProjectionQP alone (feasible references included), {k}: {us(s_)} us")
    if "daqp_breakdown_us" in r:
        lines.append("- ProjectionQP.solve with daqp, median per call (us): "
                     + ", ".join(f"{k} {v:.2f}" for k, v in r["daqp_breakdown_us"].items()))
    rec = doc["results"].get("recommendation")
    if rec:
        lines.append(f"- recommendation: **{rec['default']}** ({rec['reason']})")
    return "\n".join(lines)


def env_table(doc):
    lines = ["| task | bare | wrapped | bare replaying the wrapper's commands | wrapped / bare | wrapped / replay | layer.command in the wrapper | wrapper's own | map cold / warm |",
             "|---|---|---|---|---|---|---|---|---|"]
    for env_id, e in doc["results"].items():
        if not isinstance(e, dict) or "bare" not in e:
            if isinstance(e, dict) and "skipped" in e:
                lines.append(f"| {env_id} | skipped: {e['skipped'][:80]} |  |  |  |  |  |  |  |")
            continue
        sps = lambda k: f"{e[k]['steps_per_s']:.0f} steps/s ({us(e[k])} us)"
        mc = e.get("map_after_task_step")
        lines.append(f"| {env_id} | {sps('bare')} | {sps('wrapped')} | {sps('bare_replay')} | "
                     f"{e['ratio_wrapped_over_bare']:.2f} | {e['ratio_wrapped_over_bare_replay']:.2f} | "
                     f"{us(e['layer_command'])} us, {100 * e['layer_command']['share_of_wrapped_time']:.0f} % | "
                     f"{us(e['wrapper_overhead']) if e.get('wrapper_overhead') else '-'} us | "
                     + (f"{mc['cold']['median_us']:.1f} / {mc['warm']['median_us']:.1f} us |" if mc else "- |"))
    return "\n".join(lines)


def training_table(doc):
    r = doc["results"]
    return "\n".join([
        "| | bare PPO | ROSCOM-PPO (wrapped) | wrapped / bare |", "|---|---|---|---|",
        f"| steps / wall s, whole learn | {r['ppo']['steps_per_s']:.0f} | {r['roscom-ppo']['steps_per_s']:.0f} | {r['ratio_wrapped_over_bare']:.2f} |",
        f"| steps / wall s, rollouts | {r['ppo']['rollout_steps_per_s']:.0f} | {r['roscom-ppo']['rollout_steps_per_s']:.0f} | {r['ratio_rollout_wrapped_over_bare']:.2f} |",
        f"| steps / CPU s, whole learn | {r['ppo']['steps_per_cpu_s']:.0f} | {r['roscom-ppo']['steps_per_cpu_s']:.0f} | {r['ratio_cpu_wrapped_over_bare']:.2f} |",
        f"| steps / CPU s, rollouts | {r['ppo']['rollout_steps_per_cpu_s']:.0f} | {r['roscom-ppo']['rollout_steps_per_cpu_s']:.0f} | {r['ratio_cpu_rollout_wrapped_over_bare']:.2f} |"])


def scaling_table(doc):
    """BENCHMARKS.md section 6: one table per family (joints, rows, extra sizes)."""
    r = doc["results"]
    header = ["| system | form | linear-algebra multiply-adds | interpreted command | compiled map | DAQP, same rows | "
              "map / DAQP | cost-model MACs | GFlop/s | build s | compile s wall (gen s) | compile CPU s | gcc peak MB | "
              "C kB | other form: compile s wall / CPU, peak MB, its map / this map |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    lines = [f"Single-thread dgemm (numpy, 256), same run: {r['dgemm_gflops']:.1f} GFlop/s.", ""]
    for family in ("joints", "rows", "extra"):
        lines += header
        for e in r.get(family, []):
            c, o = e["compile"], e.get("other_form")
            other = (f"{o['form']}: {o['compile']['compile_functions_s']:.1f} / "
                     f"{o['compile']['compile_functions_cpu_s']:.1f} s, {o['compile']['gcc_peak_mb']:.0f} MB, "
                     f"{o['ratio']:.2f}x" if o else "")
            lines.append(f"| {e['system']} | {e['form']} | {e['unrolled_size']} | {us(e['interpreted_command'])} | "
                         f"{us(e['compiled_map'])} | {us(e['daqp'])} | "
                         f"{e['compiled_map']['median_us'] / e['daqp']['median_us']:.2f} | {e['multiply_adds']} | "
                         f"{e['gflops']:.2f} | {e['build_s']:.2f} | {c['compile_functions_s']:.1f} "
                         f"({c['generate_s']:.2f}) | {c['compile_functions_cpu_s']:.1f} | {c['gcc_peak_mb']:.0f} | "
                         f"{c['c_bytes'] / 1e3:.0f} | {other} |")
        lines.append("")
    fits = r["loglog_slopes_last4"]
    lines.append("Log-log slopes over the largest 4 sizes: " + "; ".join(
        f"{k}: " + ", ".join(f"{kk} {vv:.2f}" for kk, vv in v.items()) for k, v in fits.items()))
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=ROOT / "results" / "benchmarks")
    args = ap.parse_args(argv)
    for name, fn in (("layer_latency", layer_table), ("c_latency", c_table), ("qp_projection", qp_table),
                     ("env_throughput", env_table), ("training_throughput", training_table),
                     ("scaling", scaling_table)):
        doc = load(args.results, name)
        if doc is None:
            continue
        print(f"### {name}\n\n`{doc['command']}` ({doc['timestamp']}, load average "
              f"{', '.join(f'{x:.1f}' for x in doc['machine'].get('load_average', []))})\n")
        print(fn(doc))
        print()


if __name__ == "__main__":
    main()
