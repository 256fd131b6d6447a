"""Claims tables: every claim of the paper (Figs. 7, 8, 10-12), the ablation and the noise-std
sweep, decided from the runs of one or more sweep folders or exported results folders.

    python scripts/claims_tables.py /work/sweeps/circle [results/air_hockey ...] --out DIR

writes ``DIR/claims.md`` and ``DIR/claims.json``: per claim, n per arm, mean ± 95% CI, the test that
fits its metric with its raw and Holm-adjusted p, Hedges' g, the verdict (reproduced / refuted /
inconclusive at n=a/b; the rule is printed at the top), the seeds per arm 80% power would need, the
wall time per run and the command that made the runs, and the paper's sizes as ratios with bootstrap
intervals. ``--protocol configs/protocol.toml`` decides the protocol's families first, as it fixes
them, and labels every other table exploratory (docs/protocol.md). Runs not yet finished are skipped and counted, so a sweep can be tabulated
while it trains. Only reads the folders. ``--all`` also lists claims that have no runs yet.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from roscom_opt.experiments.claims import ClaimsInputError  # noqa: E402
from roscom_opt.experiments.claims_report import write_claims  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+", type=Path, help="sweep folders or exported results folders")
    ap.add_argument("--out", type=Path, default=Path("claims"), help="where claims.md and claims.json go")
    ap.add_argument("--all", action="store_true", help="also list the claims no runs speak to yet")
    ap.add_argument("--protocol", type=Path, default=None,
                    help="configs/protocol.toml: decide its families as it fixes them (docs/protocol.md)")
    ap.add_argument("--pool-commits", action="store_true",
                    help="pool runs of one arm that name different commits (exploratory only)")
    args = ap.parse_args(argv)
    try:
        md, js, table = write_claims(args.folders, args.out, keep_empty=args.all, protocol=args.protocol,
                                     pool_commits=args.pool_commits)
    except ClaimsInputError as exc:
        print(f"claims_tables.py: {exc}", file=sys.stderr)
        return 2
    counts: dict[str, int] = {}
    for row in table["claims"]:
        key = row["verdict"].split(" at ")[0]
        counts[key] = counts.get(key, 0) + 1
    for family in table["families"]:
        verdicts = ", ".join(f"{row['id']} {row['verdict']}" for row in family["claims"])
        print(f"protocol family {family['family']} [{family['kind']}]: {verdicts}")
    print(f"{len(table['claims'])} exploratory claims: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
    print(f"wrote {md} and {js}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
