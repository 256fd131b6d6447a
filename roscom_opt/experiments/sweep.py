"""Sweeps: a grid of algorithms x tasks x seeds, trained through :func:`~.training.train`.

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

Each run goes to ``SWEEP_DIR/<env>/<label>/seed<k>/`` (``label``: the algorithm or variant
name). :func:`run_sweep` runs the grid in a local process pool (``backend="local"``,
``workers`` processes, default ``os.cpu_count()``, one torch thread each) or as Ray tasks (``backend="ray"``:
``ray.init(address)`` joins a running cluster, e.g. ``address="auto"`` after
``ray start --head``, and without an address starts a local Ray with ``num_cpus=workers``).
Both call the same per-run function, :func:`run_one`, so they write the same files.

Restarting a sweep skips the runs whose ``summary.json`` says ``completed``, resumes the
others from their ``checkpoint.zip`` (:func:`~.training.resume`) and starts afresh the ones
without a checkpoint. A run folder whose ``config.json`` differs from what the sweep config
asks for is refused (use another sweep folder), so a skipped run is never a different
experiment. ``SWEEP_DIR/sweep.json`` lists the grid, the comparisons and each run's status
(``pending``, ``running``, ``completed``, ``interrupted``, ``failed``), rewritten as runs end.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ..errors import CheckpointError, InvalidParameterError, MissingDependencyError
from .config import TrainConfig, read_config_file

SWEEP_FILE = "sweep.json"
RUN_LOG = "train.log"
BACKENDS = ("local", "ray")

#: Top-level keys of a sweep config.
SWEEP_KEYS = ("name", "description", "algorithms", "tasks", "seeds", "comparisons", "train", "variants",
              "sweep_dir")
#: TrainConfig keys that the grid sets itself.
GRID_KEYS = ("env", "algo", "seed")


# -- the sweep config ---------------------------------------------------------------------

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
    from .training import ALGORITHMS, ENVIRONMENTS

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


# -- one run ------------------------------------------------------------------------------

def run_state(run_dir: str | Path) -> str:
    """``"completed"`` (summary.json says so), ``"resumable"`` (a checkpoint to continue from) or
    ``"fresh"`` (nothing usable: train from the start)."""
    run_dir = Path(run_dir)
    try:
        status = json.loads((run_dir / "summary.json").read_text()).get("status")
    except (OSError, ValueError, AttributeError):
        status = None
    if status == "completed":
        return "completed"
    if (run_dir / "checkpoint.zip").is_file() and (run_dir / "config.json").is_file():
        return "resumable"
    return "fresh"


def check_run_folder(run_dir: Path, config: Mapping[str, Any]) -> None:
    """Refuse a run folder trained with another config than ``config`` (the sweep's)."""
    path = run_dir / "config.json"
    if not path.is_file():
        return
    try:
        # Read as training reads it: a key TrainConfig gained after that run takes its default.
        existing = TrainConfig.from_file(path).to_dict()
    except (OSError, ValueError) as exc:
        raise InvalidParameterError(f"{path} cannot be read ({exc}); remove the run folder to retrain it") from exc
    diff = sorted(k for k in set(existing) | set(config) if existing.get(k) != config.get(k))
    if diff:
        shown = ", ".join(f"{k}: {existing.get(k)!r} there, {config.get(k)!r} asked" for k in diff[:4])
        raise InvalidParameterError(
            f"{run_dir} holds a run with another config ({shown}); use another sweep folder (--out) or "
            "remove that run folder")


def run_one(config: Mapping[str, Any], run_dir: str, quiet: bool = True) -> dict[str, Any]:
    """Train, resume or skip one run of a sweep; the function both backends call.

    A completed run is skipped, a run with a checkpoint resumed, anything else (re)trained from the
    start. The run's log lines go to ``run_dir/train.log``. Returns the run's outcome (action,
    status, J, c_avg, ...); an interrupt or a failure is recorded in the run's summary.json by
    ``train`` itself and raised on.
    """
    from .training import resume, train

    run_dir_path = Path(run_dir)
    state = run_state(run_dir_path)
    if state == "completed":
        return _outcome(run_dir_path, "skipped")
    run_dir_path.mkdir(parents=True, exist_ok=True)
    log_file = open(run_dir_path / RUN_LOG, "a", buffering=1)

    def log(message: str) -> None:
        log_file.write(f"{datetime.now().isoformat(timespec='seconds')} {message}\n")
        if not quiet:
            print(message, flush=True)

    try:
        log(f"sweep worker (pid {os.getpid()}): {'resuming' if state == 'resumable' else 'training'} {run_dir}")
        cfg = TrainConfig.from_dict(dict(config))
        action = "trained"
        if state == "resumable":
            try:
                resume(run_dir_path, progress=False, log=log)
                action = "resumed"
            except CheckpointError as exc:
                log(f"cannot resume ({exc}); training afresh")
                state = "fresh"
        if state == "fresh":
            train(cfg, run_dir_path, progress=False, overwrite=True, log=log)
        return _outcome(run_dir_path, action)
    except BaseException as exc:
        log(f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}")
        raise
    finally:
        log_file.close()


def _outcome(run_dir: Path, action: str) -> dict[str, Any]:
    summary = json.loads((run_dir / "summary.json").read_text())
    keys = ("status", "J", "R", "c_avg", "c_max", "violation_rate", "env_steps", "epochs", "wall_time_s",
            "resumed_from_epochs")
    return {"action": action, **{k: summary.get(k) for k in keys}}


# -- the sweep ----------------------------------------------------------------------------

def _init_worker() -> None:
    """Pool workers: one BLAS/torch thread each, and Ctrl-C left to the parent, which stops
    the runs with SIGTERM (``train`` turns that into a graceful interrupt)."""
    import warnings

    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[name] = "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Tables I/II pair n_steps 500/3000 with batch size 64: the short last mini-batch is by design.
    warnings.filterwarnings("ignore", message=".*mini-batch size.*")


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


class SweepInterrupted(KeyboardInterrupt):
    """The sweep was stopped (Ctrl-C or SIGTERM); ``signum`` says which."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(f"sweep interrupted ({signal.Signals(signum).name})")
        self.signum = signum


class _Book:
    """The sweep's record, ``sweep.json``, rewritten after every change."""

    def __init__(self, spec: SweepSpec, sweep_dir: Path, backend: str, workers: int):
        self.spec = spec
        self.sweep_dir = sweep_dir
        self.started = time.perf_counter()
        self.wall_started = time.time() - 1.0
        self.data: dict[str, Any] = {
            "format": 1, **spec.to_dict(), "backend": backend, "workers": workers, "started": _now(),
            "updated": _now(), "finished": None, "wall_time_s": 0.0, "counts": {},
            "runs": [{"key": r.key, "env": r.env, "algorithm": r.label, "algo": r.config["algo"], "seed": r.seed,
                      "run_dir": str(r.run_dir(".")), "status": "pending"} for r in spec.runs],
        }
        self.by_key = {r["key"]: r for r in self.data["runs"]}
        try:  # earlier invocations on this folder (a restarted sweep): when and how they ended
            old = json.loads((sweep_dir / SWEEP_FILE).read_text())
            self.data["history"] = [*old.get("history", []), {k: old.get(k) for k in (
                "name", "backend", "workers", "started", "finished", "wall_time_s", "counts")}]
        except (OSError, ValueError, AttributeError):
            self.data["history"] = []

    def update(self, key: str, **values) -> None:
        self.by_key[key].update(values)
        self.write()

    def write(self, finished: bool = False) -> Path:
        from .training import write_json

        counts: dict[str, int] = {}
        for r in self.data["runs"]:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        self.data["counts"] = counts
        self.data["updated"] = _now()
        self.data["wall_time_s"] = time.perf_counter() - self.started
        if finished:
            self.data["finished"] = _now()
        return write_json(self.sweep_dir / SWEEP_FILE, self.data)


@dataclass
class SweepResult:
    sweep_dir: Path
    record: dict[str, Any]

    @property
    def runs(self) -> list[dict[str, Any]]:
        return self.record["runs"]

    @property
    def ok(self) -> bool:
        return all(r["status"] == "completed" for r in self.runs)


def _log_stdout(message: str) -> None:
    print(message, flush=True)


def plan_sweep(spec: SweepSpec, sweep_dir: str | Path) -> list[tuple[RunSpec, str]]:
    """``(run, state)`` for every run of the grid, after checking each existing run folder holds
    the config the sweep asks for (:class:`InvalidParameterError` otherwise)."""
    sweep_dir = Path(sweep_dir)
    plan = []
    for run in spec.runs:
        run_dir = run.run_dir(sweep_dir)
        check_run_folder(run_dir, run.config)
        plan.append((run, run_state(run_dir)))
    return plan


def run_sweep(spec: SweepSpec | str | Path | Sequence[str | Path], sweep_dir: str | Path | None = None, *,
              backend: str = "local", workers: int | None = None, address: str | None = None,
              log: Callable[[str], None] | None = _log_stdout) -> SweepResult:
    """Run every run of the grid that has not completed; write ``sweep.json``; return the record.

    ``backend``: ``"local"`` (a process pool of ``workers`` processes, default ``os.cpu_count()``)
    or ``"ray"`` (Ray tasks of one CPU each; ``address`` joins a running cluster, e.g. ``"auto"``,
    None starts a local Ray with ``num_cpus=workers``). A failed run is recorded and the others go
    on; Ctrl-C or SIGTERM stops the running runs gracefully (each keeps its checkpoint), records
    them as interrupted and raises :class:`SweepInterrupted`.
    """
    if not isinstance(spec, SweepSpec):
        spec = load_sweep(spec)
    if backend not in BACKENDS:
        raise InvalidParameterError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool) or workers <= 0):
        raise InvalidParameterError(f"workers must be a positive integer, got {workers!r}")
    if address is not None and backend != "ray":
        raise InvalidParameterError("an address is for the ray backend (--backend ray)")
    if backend == "ray":
        _import_ray()  # fail before touching the folder
    sweep_dir = Path(sweep_dir) if sweep_dir is not None else default_sweep_dir(spec)
    plan = plan_sweep(spec, sweep_dir)
    # Seed-major order: a sweep cut short has every algorithm on its first seeds.
    todo = sorted(((run, state) for run, state in plan if state != "completed"),
                  key=lambda item: (spec.tasks.index(item[0].env), spec.seeds.index(item[0].seed)))
    workers = workers or os.cpu_count() or 1
    sweep_dir.mkdir(parents=True, exist_ok=True)
    book = _Book(spec, sweep_dir, backend, workers)
    for run, state in plan:
        if state == "completed":
            book.by_key[run.key].update({**_outcome(run.run_dir(sweep_dir), "skipped")})
    book.write()
    if log is not None:
        done = len(plan) - len(todo)
        resumable = sum(state == "resumable" for _, state in todo)
        log(f"sweep {spec.name}: {len(plan)} runs ({done} completed already, {resumable} to resume, "
            f"{len(todo) - resumable} to train) -> {sweep_dir} [{backend}, {min(workers, max(len(todo), 1))} "
            f"worker(s)]")
    if todo:
        jobs = [(run, str(run.run_dir(sweep_dir))) for run, _ in todo]
        runner = _run_local if backend == "local" else _run_ray
        runner(jobs, book, workers, address, log)
    book.write(finished=True)
    if log is not None:
        log(format_sweep(book.data))
    return SweepResult(sweep_dir, book.data)


def _report(book: _Book, run: RunSpec, outcome: dict | None, error: BaseException | None,
            log: Callable[[str], None] | None, done: int, total: int) -> None:
    if error is None:
        book.update(run.key, **outcome)
        if log is not None:
            log(f"[{done}/{total}] {run.key}: {outcome['action']}, J {outcome['J']:.4g}, c_avg "
                f"{outcome['c_avg']:.4g}, {outcome['wall_time_s']:.0f}s")
    else:
        status = "interrupted" if isinstance(error, KeyboardInterrupt) else "failed"
        book.update(run.key, status=status, error=f"{type(error).__name__}: {error}")
        if log is not None:
            log(f"[{done}/{total}] {run.key}: {status} ({type(error).__name__}: {error}); see "
                f"{run.run_dir(book.sweep_dir) / RUN_LOG}")


class _StopOnSigterm:
    """In the main thread, turn SIGTERM into :class:`SweepInterrupted` while the sweep runs."""

    def __enter__(self):
        import threading

        self.previous = None
        self.signum = signal.SIGINT  # until a SIGTERM says otherwise
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.getsignal(signal.SIGTERM)

            def stop(signum, frame):
                signal.signal(signal.SIGTERM, signal.SIG_DFL if self.previous is None else self.previous)
                self.signum = signum
                raise SweepInterrupted(signum)

            signal.signal(signal.SIGTERM, stop)
        return self

    def __exit__(self, *exc):
        if self.previous is not None:
            signal.signal(signal.SIGTERM, self.previous)


def _mp_context(multiprocessing):
    """A forkserver that has imported the training stack once (workers fork from it in milliseconds
    instead of importing torch each), where the platform has one; else spawn. Either way the workers
    never inherit a forked copy of a process that has already run torch (its thread pools are not
    fork-safe)."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(["roscom_opt.experiments.training", "roscom_opt.experiments.baselines",
                                        "roscom_opt.wrappers"])
        return context
    return multiprocessing.get_context("spawn")


def _run_local(jobs, book: _Book, workers: int, address, log) -> None:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=_mp_context(multiprocessing),
                               initializer=_init_worker)
    futures = {}
    done = 0
    stopper = _StopOnSigterm()
    try:
        with stopper:
            for run, run_dir in jobs:
                futures[pool.submit(run_one, run.config, run_dir)] = run
                book.by_key[run.key]["status"] = "queued"
            book.write()
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, timeout=5.0, return_when=FIRST_COMPLETED)
                _mark_running(book, [futures[f] for f in pending if f.running()])
                for future in finished:
                    done += 1
                    error = future.exception()
                    _report(book, futures[future], None if error else future.result(), error, log, done, len(jobs))
    except KeyboardInterrupt as exc:
        if log is not None:
            log("stopping the sweep: the running runs checkpoint and stop (restart the sweep to resume them)")
        for future in futures:
            future.cancel()
        for process in list(getattr(pool, "_processes", {}).values()):
            if process.is_alive():
                os.kill(process.pid, signal.SIGTERM)
        pool.shutdown(wait=True, cancel_futures=True)
        for run in futures.values():
            if book.by_key[run.key]["status"] in ("queued", "running"):
                _settle(book, run)
        book.write()
        # Ray turns a signal that arrives inside its calls into a plain KeyboardInterrupt: the stopper knows which.
        raise exc if isinstance(exc, SweepInterrupted) else SweepInterrupted(stopper.signum) from exc
    finally:
        pool.shutdown(wait=True)


def _settle(book: _Book, run: RunSpec) -> None:
    """After an interrupt, a run's status from what its folder holds."""
    run_dir = run.run_dir(book.sweep_dir)
    state = run_state(run_dir)
    if state == "completed":
        book.by_key[run.key].update(_outcome(run_dir, "trained"))
    elif (run_dir / "config.json").is_file():
        book.by_key[run.key].update(status="interrupted", resumable=state == "resumable")
    else:
        book.by_key[run.key]["status"] = "pending"


def _summary_written(book: _Book, run: RunSpec) -> bool:
    path = run.run_dir(book.sweep_dir) / "summary.json"
    return path.is_file() and path.stat().st_mtime >= book.wall_started


def _mark_running(book: _Book, runs) -> None:
    """``queued`` -> ``running`` once a worker has taken the run, seen by its log starting (a process
    pool hands out one call ahead of its free workers, so a future's ``running()`` is not enough)."""
    changed = False
    for run in runs:
        log = run.run_dir(book.sweep_dir) / RUN_LOG
        if book.by_key[run.key]["status"] == "queued" and log.is_file() and log.stat().st_mtime >= book.wall_started:
            book.by_key[run.key]["status"] = "running"
            changed = True
    if changed:
        book.write()


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise MissingDependencyError("the ray backend needs Ray: pip install 'roscom-opt[distributed]' "
                                     "(or pip install 'ray>=2.9')") from exc
    return ray


def _run_ray(jobs, book: _Book, workers: int, address: str | None, log) -> None:
    ray = _import_ray()
    started_here = not ray.is_initialized()
    if started_here:
        # Workers import this checkout the way the driver does: a local Ray inherits the driver's
        # environment, a cluster's workers get the driver's path through the job's runtime_env
        # (on other machines roscom_opt must be installed there).
        path = os.pathsep.join(p for p in sys.path if p)
        kwargs: dict[str, Any] = {"log_to_driver": False}
        previous = os.environ.get("PYTHONPATH")
        if address is None:
            os.environ["PYTHONPATH"] = path  # read by the raylet that ray.init starts
            kwargs.update(num_cpus=workers, include_dashboard=False)
        else:
            kwargs.update(address=address, runtime_env={"env_vars": {"PYTHONPATH": path}})
        try:
            ray.init(**kwargs)
        finally:
            if previous is None:
                os.environ.pop("PYTHONPATH", None)
            else:
                os.environ["PYTHONPATH"] = previous
    remote = ray.remote(num_cpus=1, max_retries=0)(run_one)
    refs = {}
    done = 0
    stopper = _StopOnSigterm()
    try:
        with stopper:
            for run, run_dir in jobs:
                refs[remote.remote(run.config, str(Path(run_dir).resolve()))] = run
                book.by_key[run.key]["status"] = "queued"
            book.write()
            pending = list(refs)
            while pending:
                finished, pending = ray.wait(pending, num_returns=1, timeout=5.0)
                _mark_running(book, [refs[ref] for ref in pending])
                for ref in finished:
                    done += 1
                    run = refs[ref]
                    try:
                        outcome, error = ray.get(ref), None
                    except Exception as exc:  # RayTaskError wraps the run's exception
                        outcome, error = None, getattr(exc, "cause", None) or exc
                    _report(book, run, outcome, error, log, done, len(jobs))
    except KeyboardInterrupt as exc:
        if log is not None:
            log("stopping the sweep: cancelling the Ray tasks (each running run checkpoints and stops)")
        open_runs = [(ref, run) for ref, run in refs.items() if book.by_key[run.key]["status"] in ("queued", "running")]
        for ref, _ in open_runs:
            ray.cancel(ref)  # a running task gets a KeyboardInterrupt: train writes its interrupted summary
        # ray.get answers a cancelled task at once: wait for the runs' own summaries before shutting down.
        deadline = time.monotonic() + 120.0
        started = [run for _, run in open_runs if (run.run_dir(book.sweep_dir) / RUN_LOG).is_file()]
        while started and time.monotonic() < deadline:
            started = [run for run in started if not _summary_written(book, run)]
            time.sleep(0.5)
        for _, run in open_runs:
            _settle(book, run)
        book.write()
        # Ray turns a signal that arrives inside its calls into a plain KeyboardInterrupt: the stopper knows which.
        raise exc if isinstance(exc, SweepInterrupted) else SweepInterrupted(stopper.signum) from exc
    finally:
        if started_here:
            ray.shutdown()


def format_sweep(record: Mapping[str, Any]) -> str:
    lines = [f"{'run':<34}{'status':<13}{'action':<9}{'J':>10}{'c_avg':>10}{'time_s':>9}"]
    for r in record["runs"]:
        def num(key, fmt):
            v = r.get(key)
            return format(v, fmt) if isinstance(v, (int, float)) else "-"

        lines.append(f"{r['key']:<34}{r['status']:<13}{r.get('action', '-'):<9}{num('J', '10.4g')}"
                     f"{num('c_avg', '10.4g')}{num('wall_time_s', '9.0f')}")
    counts = ", ".join(f"{v} {k}" for k, v in sorted(record.get("counts", {}).items()))
    lines.append(f"{counts}; sweep wall time {record.get('wall_time_s', 0.0):.0f}s")
    return "\n".join(lines)


def read_sweep(sweep_dir: str | Path) -> dict[str, Any]:
    """``SWEEP_DIR/sweep.json``; FileNotFoundError if the folder is not a sweep."""
    path = Path(sweep_dir) / SWEEP_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{sweep_dir} is not a sweep folder: {SWEEP_FILE} is missing")
    return json.loads(path.read_text())


#: What :func:`export_sweep` copies of each run: the small, commit-worthy files.
EXPORT_FILES = ("metrics.csv", "summary.json", "config.json")


def export_sweep(sweep_dir: str | Path, dest: str | Path, files: Sequence[str] = EXPORT_FILES) -> list[Path]:
    """Copy the small outputs of a sweep to ``dest``: each run's ``files`` (no model or checkpoint),
    ``sweep.json``, and ``plots/`` (PNGs and the final tables) if drawn. Returns the files written."""
    import shutil

    sweep_dir, dest = Path(sweep_dir), Path(dest)
    record = read_sweep(sweep_dir)
    written = []
    for run in record["runs"]:
        for name in files:
            source = sweep_dir / run["run_dir"] / name
            if source.is_file():
                target = dest / run["run_dir"] / name
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(source, target)
                written.append(target)
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy2(sweep_dir / SWEEP_FILE, dest / SWEEP_FILE)
    written.append(dest / SWEEP_FILE)
    plots = sweep_dir / "plots"
    if plots.is_dir():
        for source in sorted(plots.iterdir()):
            if source.suffix in (".png", ".md", ".json"):
                (dest / "plots").mkdir(parents=True, exist_ok=True)
                shutil.copy2(source, dest / "plots" / source.name)
                written.append(dest / "plots" / source.name)
    return written


__all__ = ["BACKENDS", "EXPORT_FILES", "export_sweep", "RUN_LOG", "SWEEP_FILE", "RunSpec", "SweepInterrupted", "SweepResult", "SweepSpec",
           "check_run_folder", "default_sweep_dir", "format_sweep", "load_sweep", "merge_sweeps", "parse_sweep",
           "plan_sweep", "read_sweep", "run_one", "run_state", "run_sweep"]
