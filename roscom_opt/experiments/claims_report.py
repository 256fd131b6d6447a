"""The claims report: ``claims.md`` and ``claims.json`` from the runs of some folders, with a protocol's
families first (decided as ``configs/protocol.toml`` fixes them) and every other run in exploratory tables
(:mod:`.claims`). ``scripts/claims_tables.py`` is its command line."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

from .claims import CLAIMS, Claim, claims_table, collect_runs, fmt, format_claim_row, format_claims
from .protocol import load_protocol, protocol_tables, without_families


def format_family(table: Mapping[str, Any]) -> str:
    kind = table["kind"]
    lines = [f"## {table['title']} [{kind}]", "",
             f"Protocol family `{table['family']}`: seeds {min(table['seeds'])}-{max(table['seeds'])}, "
             f"{table['budget']}; runs from `{table['sweep']}`. Holm family of {len(table['claims'])} at alpha = "
             f"{table['alpha']:g}.", ""]
    if table["reasons"]:
        lines += ["Not confirmatory, because:", *[f"- {r}" for r in table["reasons"]], ""]
    lines += ["| claim | metric | n (a/b) | a: mean ± 95% CI | b: mean ± 95% CI | difference a−b [CI] | relative | "
              "test | p | Holm p | verdict | Hedges' g [95% CI] | n/arm for 80% power | "
              "wall time per run, s: a; b (mean (min-max)) | skipped (a/b) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    lines += [format_claim_row(row) for row in table["claims"]]
    lines.append("")
    for row in table["sizes"]:
        lines.append(f"Size `{row['id']}`: {row['claim']}: {fmt(row['ratio'], 3)} [{fmt(row['ci_low'], 3)}, "
                     f"{fmt(row['ci_high'], 3)}] ({row['confidence']:.0%} bootstrap, n {row['n_a']}/{row['n_b']}); "
                     f"the paper's {row['paper']:g} lies {row['paper_lies']} the interval.")
    for row in table["reach_the_goal"]:
        r = row["reach"]
        lines.append(f"Reach the goal, {row['label']}: {r['k']} of {r['n']} seeds (J >= {row['threshold']:.2f}).")
    lines.append("")
    return "\n".join(lines)


def write_claims(folders: Sequence[str | Path], out: str | Path, claims: Sequence[Claim] = CLAIMS,
                 keep_empty: bool = False, protocol: str | Path | None = None,
                 pool_commits: bool = False) -> tuple[Path, Path, dict]:
    """Read ``folders``, decide the claims and write ``out/claims.md`` and ``out/claims.json``. With a
    ``protocol`` (``configs/protocol.toml``), its families come first, each decided as the protocol fixes it,
    and the runs they plan are left out of the exploratory tables."""
    runs = collect_runs(folders, pool_commits)
    families = []
    if protocol is not None:
        plan = load_protocol(protocol)
        families = protocol_tables(plan, runs)
        runs = without_families(plan, runs)
    table = claims_table(runs, claims, keep_empty=keep_empty)
    table["protocol"] = str(protocol) if protocol is not None else None
    table["families"] = families
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / "claims.md", out / "claims.json"
    text = format_claims(table)
    if families:
        head, _, rest = text.partition("**Rule.**")
        text = (head + f"**Protocol.** `{protocol}` (docs/protocol.md): its families first, then the exploratory "
                "tables of every other run.\n\n# Protocol families\n\n" + "".join(format_family(f) for f in families)
                + "\n# Exploratory tables\n\n**Rule.**" + rest)
    md.write_text(text)
    js.write_text(json.dumps(table, indent=1, allow_nan=True) + "\n")
    return md, js, table


__all__ = ["format_family", "write_claims"]
