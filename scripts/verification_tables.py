"""Certification tables for docs/verification.md: `roscom verify` over noise laws, risks and eta.

Each cell is one `verify` run of STEPS steps with the worst-case boundary policy
(it pushes the inequality nearest its bound along the tangent, with exploration),
on a task behind a ROSCOM layer with known noise, for each layer variant: the
discrete-time null-space map (the default), the paper's Euler map, and QP mode.

    python scripts/verification_tables.py [--task circle|air_hockey] [--steps 100000] [--seeds 0 1 2]
        [--variants discrete euler qp] [--out results/verification]
    python scripts/verification_tables.py --summarise results/verification/air_hockey.json
    python scripts/verification_tables.py --compare results/verification/circle.json
"""
from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

TASKS = {"circle": "roscom/CircularMotion-v0", "air_hockey": "roscom/AirHockeyHit-v0"}
# A layer variant: (mode, discretisation).
VARIANTS = {"discrete": ("nullspace", "discrete"), "euler": ("nullspace", "euler"), "qp": ("qp", "discrete")}
GRID = ([("gaussian", risk, eta) for eta in (0.9, 0.99) for risk in ("var", "cvar", "cantelli")]
        + [(law, risk, 0.99) for law in ("student_t3", "uniform", "bimodal") for risk in ("var", "cvar", "cantelli")])
AIR_HOCKEY_GRID = [("gaussian", risk, eta) for eta in (0.9, 0.99) for risk in ("var", "cvar")]


def run_cell(cell, steps: int, task: str = "circle") -> dict:
    import roscom_envs  # noqa: F401
    from roscom_opt.verify import verify
    from roscom_opt.wrappers import make_safe_env

    law, risk, eta, variant, seed = cell
    mode, discretisation = VARIANTS[variant]
    env = make_safe_env(TASKS[task], method="roscom", risk=risk, eta=eta, mode=mode,
                        discretisation=discretisation, env_kwargs={"noise_law": law})
    reports = verify(env, policy="boundary", steps=steps, seed=seed)
    return {"law": law, "risk": risk, "eta": eta, "variant": variant, "seed": seed,
            "reports": [{**r.__dict__, "kept": r.kept} for r in reports]}


def table(results) -> str:
    lines = ["| noise law | risk | eta | layer | seed | constraint | steps | violations | rate | 95% upper | promised "
             "| worst excess | kept | nominal past bound | worst nominal |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for res in results:
        for r in res["reports"]:
            lines.append(f"| {res['law']} | {res['risk']} | {res['eta']} | {res['variant']} | {res['seed']} | "
                         f"{r['name']} ({r['kind']}) | "
                         f"{r['steps']} | {r['violations']} | {r['rate']:.5f} | {r['upper_95']:.5f} | "
                         f"{r['promised']:.3f} | {r['worst_excess']:.1e} | "
                         f"{'yes' if r['kept'] else '**no**'} | {r['nominal_violations']} | "
                         f"{r['worst_nominal_excess']:.1e} |")
    return "\n".join(lines)


def summary(results) -> str:
    """One line per layer variant, risk, eta and constraint that any seed saw violated: seeds pooled.

    Violations and nominal excursions are summed over the seeds; the 95% upper bound is the
    largest of the seeds' (each seed is its own certification), "kept" whether every seed kept it.
    """
    groups: dict = {}
    for res in results:
        for r in res["reports"]:
            key = (res["law"], res["risk"], res["eta"], res["variant"], r["name"], r["kind"])
            groups.setdefault(key, []).append(r)
    lines = ["| noise law | risk | eta | layer | constraint | seeds | steps | violations | max 95% upper | promised "
             "| worst excess | kept (all seeds) | nominal past bound | worst nominal |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (law, risk, eta, variant, name, kind), reports in groups.items():
        if not any(r["violations"] or r["nominal_violations"] for r in reports):
            continue
        lines.append(f"| {law} | {risk} | {eta} | {variant} | {name} ({kind}) | {len(reports)} | "
                     f"{sum(r['steps'] for r in reports)} | {sum(r['violations'] for r in reports)} | "
                     f"{max(r['upper_95'] for r in reports):.5f} | {reports[0]['promised']:.3f} | "
                     f"{max(r['worst_excess'] for r in reports):.1e} | "
                     f"{'yes' if all(r['kept'] for r in reports) else '**no**'} | "
                     f"{sum(r['nominal_violations'] for r in reports)} | "
                     f"{max(r['worst_nominal_excess'] for r in reports):.1e} |")
    return "\n".join(lines)


def comparison(results, seed: int = 0) -> str:
    """One line per noise law, risk, eta and constraint: the layer variants side by side, for one seed."""
    cells: dict = {}
    for res in results:
        if res["seed"] != seed:
            continue
        for r in res["reports"]:
            cells.setdefault((res["law"], res["risk"], res["eta"], r["name"]), {})[res["variant"]] = r
    variants = [v for v in VARIANTS if any(v in by for by in cells.values())]
    lines = ["| noise law | risk | eta | constraint | promised | "
             + " | ".join(f"{v}: violations (95% upper)" for v in variants)
             + " | nominal past bound: " + " / ".join(variants) + " (worst) |",
             "|---|---|---|---|---|" + "---|" * (len(variants) + 1)]
    for (law, risk, eta, name), by in cells.items():
        rates = [f"{by[v]['violations']} ({by[v]['upper_95']:.4f}){'' if by[v]['kept'] else ' **no**'}"
                 for v in variants]
        nominal = [f"{by[v]['nominal_violations']}"
                   + (f" ({by[v]['worst_nominal_excess']:.1e})" if by[v]["nominal_violations"] else "")
                   for v in variants]
        lines.append(f"| {law} | {risk} | {eta} | {name} | {by[variants[0]]['promised']:.3f} | "
                     + " | ".join(rates) + " | " + " / ".join(nominal) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--out", type=Path, default=Path("results/verification"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--name", default=None, help="file stem of the outputs (default: the task)")
    ap.add_argument("--task", choices=sorted(TASKS), default="circle")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--variants", nargs="+", choices=sorted(VARIANTS), default=list(VARIANTS))
    ap.add_argument("--summarise", type=Path, default=None, metavar="FILE.json",
                    help="print the pooled summary of a finished table instead of running one")
    ap.add_argument("--compare", type=Path, default=None, metavar="FILE.json",
                    help="print the layer variants of a finished table side by side (seed --seeds[0])")
    args = ap.parse_args(argv)
    if args.summarise is not None:
        print(summary(json.loads(args.summarise.read_text())))
        return
    if args.compare is not None:
        print(comparison(json.loads(args.compare.read_text()), args.seeds[0]))
        return
    grid = [(*cell, variant, seed) for variant in args.variants for seed in args.seeds
            for cell in (GRID if args.task == "circle" else AIR_HOCKEY_GRID)]
    args.out.mkdir(parents=True, exist_ok=True)
    name = args.task if args.name is None else args.name
    # Each finished cell is appended at once, so that an interrupted table resumes where it stopped.
    partial = args.out / f"{name}.partial.jsonl"
    done = {}
    if partial.exists():
        for line in partial.read_text().splitlines():
            res = json.loads(line)
            done[(res["law"], res["risk"], res["eta"], res["variant"], res["seed"])] = res
    todo = [cell for cell in grid if cell not in done]
    with ProcessPoolExecutor(args.workers) as pool, partial.open("a") as log:
        futures = [pool.submit(run_cell, cell, args.steps, args.task) for cell in todo]
        for future in as_completed(futures):
            res = future.result()
            done[(res["law"], res["risk"], res["eta"], res["variant"], res["seed"])] = res
            log.write(json.dumps(res) + "\n")
            log.flush()
    results = [done[cell] for cell in grid]
    (args.out / f"{name}.json").write_text(json.dumps(results, indent=2))
    partial.unlink()
    text = table(results)
    (args.out / f"{name}.md").write_text(text + "\n")
    print(text)
    print(summary(results))


if __name__ == "__main__":
    main()
