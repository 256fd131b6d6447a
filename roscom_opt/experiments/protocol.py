"""The analysis protocol (``configs/protocol.toml``, explained in ``docs/protocol.md``): families of claims fixed
before their runs, and the checks that a table computed from them is confirmatory.

:func:`load_protocol` reads and checks the file (errors name the family, claim and key). :func:`family_table`
decides one family's claims on its own seeds with its own tests and Holm's correction, and calls the table
confirmatory only when every one of these holds; otherwise it is labelled exploratory, with the reasons:

- every planned run (arms x seeds) has completed;
- each run's config is what the family's sweep config asks for;
- each run names one clean commit (``summary.json``'s provenance), and all name the same one unless
  ``pool_commits``;
- the family's entry and the ``[tests]`` settings in ``configs/protocol.toml`` at that commit are the ones
  being applied (so the protocol existed, unchanged, when the runs' code was committed).
"""
from __future__ import annotations

import subprocess
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from .claims import (
    METRICS, TESTS, Claim, ClaimsInputError, RunSet, Size, decide, decide_size, family_verdicts, reach_table,
)
from .provenance import checkout
from .statistics import DIRECTIONS

PROTOCOL_FILE = "configs/protocol.toml"
_TEST_KEYS = ("alpha", "multiplicity", "permutation_resamples", "bootstrap_resamples", "random_seed",
              "ratio_confidence")
_FAMILY_KEYS = ("title", "kind", "sweep", "env", "a", "b", "seeds", "budget", "pool_commits", "claims", "sizes")
_CLAIM_KEYS = ("id", "metric", "direction", "test", "margin", "text")
_SIZE_KEYS = ("id", "metric", "statistic", "paper", "text")


@dataclass(frozen=True)
class TestSettings:
    alpha: float
    permutation_resamples: int
    bootstrap_resamples: int
    random_seed: int
    ratio_confidence: float


@dataclass
class Family:
    """One family of claims: two arms on one task, its seeds, its sweep config, its claims and sizes."""

    name: str
    title: str
    kind: str
    sweep: str
    env: str
    a: str
    b: str
    seeds: list[int]
    budget: str
    pool_commits: bool
    claims: list[Claim]
    sizes: list[Size]
    entry: dict[str, Any] = field(repr=False)   # the family's table as written, to compare across commits


@dataclass
class Protocol:
    path: Path
    tests: TestSettings
    families: dict[str, Family]
    raw: dict[str, Any] = field(repr=False)


def _fail(path: Path, where: str, message: str):
    raise ClaimsInputError(f"{path}: {where}: {message}")


def _known(path: Path, where: str, data: Mapping, allowed: Sequence[str]) -> None:
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        _fail(path, where, f"unknown key {unknown[0]!r}; known keys: {sorted(allowed)}")


def _require(path: Path, where: str, data: Mapping, key: str, kind: type | tuple):
    if key not in data:
        _fail(path, where, f"missing key {key!r}")
    value = data[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        _fail(path, where, f"{key!r} must be {getattr(kind, '__name__', kind)}, got {value!r}")
    return value


def _claim(path: Path, family: str, title: str, env: str, a: str, b: str, entry: Mapping) -> Claim:
    where = f"family {family!r}, claim {entry.get('id', '?')!r}"
    _known(path, where, entry, _CLAIM_KEYS)
    metric = _require(path, where, entry, "metric", str)
    direction = _require(path, where, entry, "direction", str)
    test = _require(path, where, entry, "test", str)
    if metric not in METRICS:
        _fail(path, where, f"metric {metric!r} is not one of {sorted(METRICS)}")
    if direction not in DIRECTIONS:
        _fail(path, where, f"direction {direction!r} is not one of {list(DIRECTIONS)}")
    if test not in TESTS:
        _fail(path, where, f"test {test!r} is not one of {list(TESTS)}")
    if (direction == "equal") != (test == "tost"):
        _fail(path, where, "an 'equal' claim takes test 'tost', and 'tost' only an 'equal' claim")
    margin = entry.get("margin")
    if direction == "equal" and not (isinstance(margin, (int, float)) and margin > 0):
        _fail(path, where, f"an 'equal' claim needs a margin > 0 (a fraction of the ROSCOM-ATACOM gap), got {margin!r}")
    text = entry.get("text") or f"{a} has {direction} {METRICS[metric]} than {b}"
    return Claim(title, text, env, a, b, metric, direction, margin, f"protocol {family}", test, _require(
        path, where, entry, "id", str))


def load_protocol(path: str | Path = PROTOCOL_FILE) -> Protocol:
    """Read and check a protocol file; :class:`ClaimsInputError` names the family, claim and key at fault."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ClaimsInputError(f"cannot read the protocol {path}: {exc}") from exc
    return _parse(path, raw)


def _parse(path: Path, raw: Mapping[str, Any]) -> Protocol:
    _known(path, "top level", raw, ("version", "tests", "families"))
    t = raw.get("tests", {})
    _known(path, "[tests]", t, _TEST_KEYS)
    if t.get("multiplicity", "holm") != "holm":
        _fail(path, "[tests]", f"multiplicity {t['multiplicity']!r}: only 'holm' is implemented")
    tests = TestSettings(float(_require(path, "[tests]", t, "alpha", (int, float))),
                         int(_require(path, "[tests]", t, "permutation_resamples", int)),
                         int(_require(path, "[tests]", t, "bootstrap_resamples", int)),
                         int(_require(path, "[tests]", t, "random_seed", int)),
                         float(t.get("ratio_confidence", 0.95)))
    if not 0 < tests.alpha < 1:
        _fail(path, "[tests]", f"alpha must lie in (0, 1), got {tests.alpha!r}")
    families = {}
    ids: set[str] = set()
    for name, entry in raw.get("families", {}).items():
        where = f"family {name!r}"
        _known(path, where, entry, _FAMILY_KEYS)
        env, a, b = (_require(path, where, entry, k, str) for k in ("env", "a", "b"))
        title = _require(path, where, entry, "title", str)
        seeds = _require(path, where, entry, "seeds", list)
        if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds) \
                or len(set(seeds)) != len(seeds):
            _fail(path, where, f"'seeds' must be distinct integers >= 0, got {seeds!r}")
        claims = [_claim(path, name, title, env, a, b, c) for c in entry.get("claims", [])]
        sizes = []
        for s in entry.get("sizes", []):
            swhere = f"{where}, size {s.get('id', '?')!r}"
            _known(path, swhere, s, _SIZE_KEYS)
            metric = _require(path, swhere, s, "metric", str)
            if metric not in METRICS:
                _fail(path, swhere, f"metric {metric!r} is not one of {sorted(METRICS)}")
            sizes.append(Size(title, s.get("text") or f"mean({a}) / mean({b}) of {metric}", env, a, b, metric,
                              float(_require(path, swhere, s, "paper", (int, float))), s.get("statistic", "ratio"),
                              _require(path, swhere, s, "id", str)))
        for item in [*claims, *sizes]:
            if item.id in ids:
                _fail(path, where, f"id {item.id!r} is used twice")
            ids.add(item.id)
        if not claims:
            _fail(path, where, "a family needs at least one claim")
        families[name] = Family(name, title, _require(path, where, entry, "kind", str),
                                _require(path, where, entry, "sweep", str), env, a, b, list(seeds),
                                str(entry.get("budget", "")), bool(entry.get("pool_commits", False)), claims, sizes,
                                dict(entry))
    return Protocol(path, tests, families, dict(raw))


def _protocol_at(repo: Path, sha: str, relative: str) -> dict[str, Any] | None:
    try:
        out = subprocess.run(["git", "-C", str(repo), "show", f"{sha}:{relative}"], capture_output=True, text=True,
                             timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        return None
    try:
        return tomllib.loads(out.stdout)
    except tomllib.TOMLDecodeError:
        return None


def _planned_configs(family: Family, repo: Path | None) -> dict[tuple[str, int], dict[str, Any]]:
    from .sweep_config import load_sweep

    sweep = Path(family.sweep)
    if not sweep.is_absolute():
        sweep = (repo / sweep) if repo is not None else sweep
    try:
        spec = load_sweep(sweep)
    except (OSError, ValueError) as exc:
        raise ClaimsInputError(f"family {family.name!r}: cannot read its sweep config {sweep}: {exc}") from exc
    return {(r.label, r.seed): r.config for r in spec.runs if r.env == family.env}


def check_family(family: Family, protocol: Protocol, runs: RunSet) -> list[str]:
    """Why a table of ``family`` from ``runs`` is not confirmatory (empty: it is)."""
    from .claims import PER_RUN_KEYS

    reasons = []
    if family.kind != "confirmatory":
        reasons.append(f"the protocol calls the family {family.kind!r}")
    repo = checkout(protocol.path.resolve().parent)
    planned = _planned_configs(family, repo)
    shas = set()
    missing = 0
    for label in (family.a, family.b):
        by_seed = {r.seed: r for r in runs.arms.get((family.env, label), [])}
        for seed in family.seeds:
            run = by_seed.get(seed)
            if run is None:
                missing += 1
                continue
            want = planned.get((label, seed))
            if want is None:
                reasons.append(f"{family.sweep} plans no run {family.env}/{label}/seed{seed}")
                continue
            diff = sorted(k for k in set(want) | set(run.config) if k not in PER_RUN_KEYS
                          and want.get(k) != run.config.get(k))
            if diff:
                reasons.append(f"{run.folder} differs from {family.sweep} in {diff}")
            prov = run.summary.get("provenance") or {}
            if not prov.get("git_sha") or prov.get("git_dirty") is not False:
                reasons.append(f"{run.folder} does not name one clean commit")
            else:
                shas.add(prov["git_sha"])
    if missing:
        reasons.append(f"{missing} of {2 * len(family.seeds)} planned runs have not completed (an interim look)")
    if len(shas) > 1 and not family.pool_commits:
        reasons.append(f"the runs name {len(shas)} commits ({', '.join(sorted(s[:8] for s in shas))}) and the "
                       "family does not allow pooling them")
    relative = None
    if repo is not None:
        try:
            relative = protocol.path.resolve().relative_to(repo).as_posix()
        except ValueError:
            relative = None
    for sha in sorted(shas):
        then = _protocol_at(repo, sha, relative) if repo is not None and relative is not None else None
        if then is None:
            reasons.append(f"the protocol at commit {sha[:8]} cannot be read, so it cannot be shown to precede the runs")
            continue
        if then.get("families", {}).get(family.name) != family.entry or then.get("tests") != protocol.raw.get("tests"):
            reasons.append(f"the family or [tests] in {relative} at commit {sha[:8]} differ from the ones applied")
    return reasons


def family_table(family: Family, protocol: Protocol, runs: RunSet) -> dict[str, Any]:
    """One family decided on its own seeds, tests and level, with Holm over its claims."""
    view = runs.restricted(family.seeds)
    t = protocol.tests
    rows = family_verdicts([decide(c, view, t.alpha, t.permutation_resamples, t.random_seed) for c in family.claims],
                           t.alpha)
    sizes = [decide_size(s, view, t.ratio_confidence, t.bootstrap_resamples, t.random_seed) for s in family.sizes]
    reasons = check_family(family, protocol, runs)
    return {"family": family.name, "title": family.title, "kind": "confirmatory" if not reasons else "exploratory",
            "reasons": reasons, "budget": family.budget, "seeds": family.seeds, "sweep": family.sweep,
            "alpha": t.alpha, "claims": rows, "sizes": sizes,
            "reach_the_goal": [r for r in reach_table(view) if r["label"] in (family.a, family.b)]}


def protocol_tables(protocol: Protocol, runs: RunSet) -> list[dict[str, Any]]:
    """Every family of ``protocol`` that ``runs`` hold at least one run of."""
    return [family_table(f, protocol, runs) for f in protocol.families.values()
            if any((f.env, arm) in runs.arms for arm in (f.a, f.b))]


def without_families(protocol: Protocol, runs: RunSet) -> RunSet:
    """``runs`` less every run a family of ``protocol`` plans (its env, arms and seeds): what is left is exploratory."""
    planned = {(f.env, arm, seed) for f in protocol.families.values() for arm in (f.a, f.b) for seed in f.seeds}
    return RunSet({arm: [r for r in rs if (r.env, r.label, r.seed) not in planned] for arm, rs in runs.arms.items()
                   if any((r.env, r.label, r.seed) not in planned for r in rs)},
                  runs.skipped, runs.not_started, runs.duplicates, runs.commands, runs.folders)


__all__ = ["Family", "PROTOCOL_FILE", "Protocol", "TestSettings", "check_family", "family_table", "load_protocol",
           "protocol_tables", "without_families"]
