"""Certification tables for docs/verification.md: `roscom verify` over noise laws, risks and eta.

Each cell is one `verify` run of STEPS steps with the worst-case boundary policy
(it pushes the inequality nearest its bound along the tangent, with exploration),
on a task behind a ROSCOM layer with known noise (air hockey: both layer modes).

    python scripts/verification_tables.py [--task circle|air_hockey] [--steps 100000] [--out results/verification]
"""
from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

TASKS = {"circle": "roscom/CircularMotion-v0", "air_hockey": "roscom/AirHockeyHit-v0"}
GRID = ([("gaussian", risk, eta, "nullspace") for eta in (0.9, 0.99) for risk in ("var", "cvar", "cantelli")]
        + [(law, risk, 0.99, "nullspace") for law in ("student_t3", "uniform", "bimodal")
           for risk in ("var", "cvar", "cantelli")])
# Air hockey in both layer modes: the null-space map overshoots deterministic rows it rides (docs/verification.md).
AIR_HOCKEY_GRID = [("gaussian", risk, eta, mode) for mode in ("nullspace", "qp") for eta in (0.9, 0.99)
                   for risk in ("var", "cvar")]


def run_cell(cell, steps: int, task: str = "circle", seed: int = 0) -> dict:
    import roscom_envs  # noqa: F401
    from roscom_opt.verify import verify
    from roscom_opt.wrappers import make_safe_env

    law, risk, eta, mode = cell
    env = make_safe_env(TASKS[task], method="roscom", risk=risk, eta=eta, mode=mode,
                        env_kwargs={"noise_law": law})
    reports = verify(env, policy="boundary", steps=steps, seed=seed)
    return {"law": law, "risk": risk, "eta": eta, "mode": mode,
            "reports": [{**r.__dict__, "kept": r.kept} for r in reports]}


def table(results) -> str:
    lines = ["| noise law | risk | eta | mode | constraint | steps | violations | rate | 95% upper | promised | worst excess | kept |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for res in results:
        for r in res["reports"]:
            lines.append(f"| {res['law']} | {res['risk']} | {res['eta']} | {res['mode']} | {r['name']} ({r['kind']}) | "
                         f"{r['steps']} | {r['violations']} | {r['rate']:.5f} | {r['upper_95']:.5f} | "
                         f"{r['promised']:.3f} | {r['worst_excess']:.1e} | "
                         f"{'yes' if r['kept'] else '**no**'} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--out", type=Path, default=Path("results/verification"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--task", choices=sorted(TASKS), default="circle")
    args = ap.parse_args(argv)
    grid = GRID if args.task == "circle" else AIR_HOCKEY_GRID
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run_cell, grid, [args.steps] * len(grid), [args.task] * len(grid)))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.task}.json").write_text(json.dumps(results, indent=2))
    text = table(results)
    (args.out / f"{args.task}.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
