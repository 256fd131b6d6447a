"""Sweep configs: a grid of algorithms x tasks x seeds, read, checked and expanded into runs.

A sweep config (``.toml``, ``.yaml``/``.yml`` or ``.json``) names the grid and the
:class:`~.config.TrainConfig` overrides all of its runs share::

    name = "circle_atacom"
    algorithms = ["roscom-ppo", "atacom-ppo"]     # registered names or [variants.NAME]
    tasks = ["circle"]                            # keys of ENVIRONMENTS
    seeds = 5                                     # 0..4, or a list [0, 1, 2, 3, 4]
    comparisons = [["roscom-ppo", "atacom-ppo"]]  # one learning-curve figure each
    sweep_dir = "runs/sweeps/circle"              # optional; `roscom sweep --out` wins

    [train]                                       # TrainConfig keys, shared by every run
    total_steps = 25000
    cost_limit = 25.0

    [variants.cpo-d5]                             # optional: an algorithm with its own overrides,
    algo = "cpo"                                  # run and labelled as "cpo-d5"
    cost_limit = 5.0

Unknown keys (top level, in ``[train]``, in a variant) raise
:class:`~roscom_opt.errors.InvalidParameterError` naming the key. The grid's own keys
(``env``, ``algo``, ``seed``) cannot be overridden in ``[train]``; ``torch_threads`` is 1
in every run, since the runs themselves are the parallelism.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..errors import InvalidParameterError
from .config import TrainConfig, read_config_file
from .registry import ALGORITHMS, ENVIRONMENTS

#: Top-level keys of a sweep config.
SWEEP_KEYS = ("name", "description", "algorithms", "tasks", "seeds", "comparisons", "train", "variants",
              "sweep_dir")
#: TrainConfig keys that the grid sets itself.
GRID_KEYS = ("env", "algo", "seed")


@dataclass
class RunSpec:
    """One cell of the grid: where it goes and the config it trains with."""

    env: str
    label: str          # algorithm or variant name: the run folder and the plot label
    seed: int
    config: dict[str, Any]  # TrainConfig.to_dict()

    @property
    def key(self) -> str:
        return f"{self.env}/{self.label}/seed{self.seed}"

    def run_dir(self, sweep_dir: str | Path) -> Path:
        return Path(sweep_dir) / self.env / self.label / f"seed{self.seed}"


@dataclass
class SweepSpec:
    """A parsed, checked sweep config (possibly several merged)."""

    name: str
    runs: list[RunSpec]
    comparisons: list[list[str]]
    algorithms: list[str]
    tasks: list[str]
    seeds: list[int]
    train: dict[str, Any] = field(default_factory=dict)
    variants: dict[str, dict[str, Any]] = field(default_factory=dict)
    sweep_dir: str | None = None
    description: str = ""
    sources: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description, "sources": self.sources,
                "algorithms": self.algorithms, "tasks": self.tasks, "seeds": self.seeds, "train": self.train,
                "variants": self.variants, "comparisons": self.comparisons}


def _fail(source: str, message: str):
    raise InvalidParameterError(f"{source}: {message}")


def _unknown(source: str, where: str, data: Mapping, allowed: Sequence[str]) -> None:
    unknown = sorted(str(k) for k in data if k not in allowed)
    if unknown:
        _fail(source, f"unknown {where} key {unknown[0]!r}" + (f" (and {unknown[1:]})" if len(unknown) > 1 else "")
              + f"; known keys: {sorted(allowed)}")


def _str_list(source: str, key: str, value) -> list[str]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, (list, tuple)) or not value or not all(isinstance(v, str) and v for v in value):
        _fail(source, f"sweep key {key!r} must be a non-empty list of names, got {value!r}")
    if len(set(value)) != len(value):
        _fail(source, f"sweep key {key!r} lists a name twice: {value!r}")
    return list(value)


def _seeds(source: str, value) -> list[int]:
    def is_int(v):
        return isinstance(v, int) and not isinstance(v, bool)

    if is_int(value):
        if value <= 0:
            _fail(source, f"sweep key 'seeds' must be > 0 (a count) or a list of seeds, got {value!r}")
        return list(range(value))
    if (not isinstance(value, (list, tuple)) or not value or not all(is_int(v) and v >= 0 for v in value)
            or len(set(value)) != len(value)):
        _fail(source, f"sweep key 'seeds' must be a count or a list of distinct seeds >= 0, got {value!r}")
    return list(value)


def _overrides(source: str, where: str, data, extra: Sequence[str] = ()) -> dict[str, Any]:
    import dataclasses

    if not isinstance(data, Mapping):
        _fail(source, f"{where} must be a table of TrainConfig keys, got {data!r}")
    allowed = [f.name for f in dataclasses.fields(TrainConfig) if f.name not in GRID_KEYS] + list(extra)
    for key in data:
        if key in GRID_KEYS and key not in extra:
            _fail(source, f"{where} key {key!r} is set by the grid (algorithms, tasks, seeds), not here")
    _unknown(source, where, data, allowed)
    return dict(data)


def parse_sweep(data: Mapping[str, Any], source: str = "sweep config") -> SweepSpec:
    """Check a sweep config mapping and expand its grid (every run's :class:`TrainConfig` is built,
    so a bad value fails here, before anything trains)."""
    if not isinstance(data, Mapping):
        _fail(source, "a sweep config must be a mapping of keys to values")
    _unknown(source, "sweep", data, SWEEP_KEYS)
    for key in ("algorithms", "tasks", "seeds"):
        if key not in data:
            _fail(source, f"sweep key {key!r} is missing")
    algorithms = _str_list(source, "algorithms", data["algorithms"])
    tasks = _str_list(source, "tasks", data["tasks"])
    seeds = _seeds(source, data["seeds"])
    train = _overrides(source, "[train]", data.get("train", {}))
    for key, kind in (("name", str), ("description", str), ("sweep_dir", str)):
        if key in data and not isinstance(data[key], kind):
            _fail(source, f"sweep key {key!r} must be a string, got {data[key]!r}")

    raw_variants = data.get("variants", {})
    if not isinstance(raw_variants, Mapping):
        _fail(source, f"sweep key 'variants' must be a table of tables, got {raw_variants!r}")
    variants: dict[str, dict[str, Any]] = {}
    for name, body in raw_variants.items():
        where = f"[variants.{name}]"
        body = _overrides(source, where, body, extra=("algo",))
        if not isinstance(body.get("algo"), str):
            _fail(source, f"{where} needs algo = <a registered algorithm>")
        if body["algo"] not in ALGORITHMS:
            _fail(source, f"{where}: unknown algo {body['algo']!r}; choose one of {sorted(ALGORITHMS)}")
        if name in ALGORITHMS:
            _fail(source, f"{where}: a variant cannot take the name of a registered algorithm")
        variants[str(name)] = body
    for label in algorithms:
        if label not in ALGORITHMS and label not in variants:
            _fail(source, f"unknown algorithm {label!r} in 'algorithms'; choose one of {sorted(ALGORITHMS)} "
                          f"or define [variants.{label}]")
    for env in tasks:
        if env not in ENVIRONMENTS:
            _fail(source, f"unknown task {env!r} in 'tasks'; choose one of {sorted(ENVIRONMENTS)}")

    comparisons_raw = data.get("comparisons", [algorithms])
    if not isinstance(comparisons_raw, (list, tuple)) or not comparisons_raw:
        _fail(source, f"sweep key 'comparisons' must be a list of lists of algorithms, got {comparisons_raw!r}")
    comparisons = []
    for group in comparisons_raw:
        group = _str_list(source, "comparisons", group)
        missing = [g for g in group if g not in algorithms]
        if missing:
            _fail(source, f"comparison {group!r} names {missing[0]!r}, which is not in 'algorithms' {algorithms}")
        comparisons.append(group)

    runs = []
    for env in tasks:
        for label in algorithms:
            variant = dict(variants.get(label, {}))
            algo = variant.pop("algo", label)
            for seed in seeds:
                values = {**train, **variant, "env": env, "algo": algo, "seed": seed, "torch_threads": 1}
                try:
                    config = TrainConfig.from_dict(values)
                except InvalidParameterError as exc:
                    _fail(source, f"run {env}/{label}/seed{seed}: {exc}")
                runs.append(RunSpec(env, label, seed, config.to_dict()))
    return SweepSpec(name=str(data.get("name", Path(source).stem)), runs=runs, comparisons=comparisons,
                     algorithms=algorithms, tasks=tasks, seeds=seeds, train=train, variants=variants,
                     sweep_dir=data.get("sweep_dir"), description=str(data.get("description", "")),
                     sources=[source])


def load_sweep(paths: str | Path | Sequence[str | Path]) -> SweepSpec:
    """Read and check one sweep config, or merge several into one grid.

    Merging takes the union of the runs (a run two configs share trains once; they must agree on its
    config) and of the comparisons, so that e.g. ``circle_atacom.toml`` and ``circle_cmdp.toml`` share
    their ROSCOM-PPO runs in one sweep folder.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    specs = []
    for path in paths:
        path = Path(path)
        if not path.is_file():
            raise InvalidParameterError(f"no such sweep config: {path}")
        specs.append(parse_sweep(_read(path), str(path)))
    if not specs:
        raise InvalidParameterError("no sweep config given")
    return merge_sweeps(specs)


def _read(path: Path) -> dict[str, Any]:
    # read_config_file unwraps a lone [train] table (a TrainConfig file): a sweep with only [train]
    # is missing its grid, which parse_sweep reports.
    data = read_config_file(path)
    text_keys = set(data)
    if text_keys <= set(TrainConfig.__dataclass_fields__) and "algorithms" not in data:
        return {"train": data}
    return data


def merge_sweeps(specs: Sequence[SweepSpec]) -> SweepSpec:
    if len(specs) == 1:
        return specs[0]
    runs: dict[str, RunSpec] = {}
    for spec in specs:
        for run in spec.runs:
            other = runs.get(run.key)
            if other is not None and other.config != run.config:
                diff = sorted(k for k in run.config if other.config.get(k) != run.config[k])
                raise InvalidParameterError(
                    f"{spec.sources[0]}: run {run.key} is also in another config with a different setting of "
                    f"{diff}; give one of them another algorithm label ([variants]) or use separate sweeps")
            runs.setdefault(run.key, run)
    dirs = {s.sweep_dir for s in specs if s.sweep_dir is not None}
    if len(dirs) > 1:
        raise InvalidParameterError(f"the configs name different sweep_dir values {sorted(dirs)}; pass --out")

    def union(lists):
        out = []
        for items in lists:
            for item in items:
                if item not in out:
                    out.append(item)
        return out

    variants = {}
    for spec in specs:
        variants.update(spec.variants)
    return SweepSpec(name="+".join(s.name for s in specs), runs=list(runs.values()),
                     comparisons=union(s.comparisons for s in specs), algorithms=union(s.algorithms for s in specs),
                     tasks=union(s.tasks for s in specs), seeds=union(s.seeds for s in specs),
                     train={k: v for s in specs for k, v in s.train.items()}, variants=variants,
                     sweep_dir=dirs.pop() if dirs else None,
                     description=" | ".join(s.description for s in specs if s.description),
                     sources=[src for s in specs for src in s.sources])


def default_sweep_dir(spec: SweepSpec) -> Path:
    return Path(spec.sweep_dir) if spec.sweep_dir else Path("runs") / "sweeps" / spec.name


__all__ = ["GRID_KEYS", "SWEEP_KEYS", "RunSpec", "SweepSpec", "default_sweep_dir", "load_sweep", "merge_sweeps",
           "parse_sweep"]
