"""Where the runs of a sweep execute: a local process pool or Ray tasks.

:func:`run_local` runs the grid in a local process pool (``workers`` processes, one torch
thread each); :func:`run_ray` runs it as Ray tasks (``ray.init(address)`` joins a running
cluster, e.g. ``address="auto"`` after ``ray start --head``, and without an address starts a
local Ray with ``num_cpus=workers``). Both call the same per-run function, :func:`run_one`,
so they write the same files, and both stop on Ctrl-C or SIGTERM by letting the running runs
checkpoint, recording them as interrupted and raising :class:`SweepInterrupted`.
"""
from __future__ import annotations

import os
import signal
import sys
import time
import traceback
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Mapping

from ..errors import CheckpointError, MissingDependencyError
from .checkpoints import run_state
from .config import TrainConfig
from .sweep_config import RunSpec
from .sweep_record import SweepBook, run_outcome
from .training import resume, train

BACKENDS = ("local", "ray")
RUN_LOG = "train.log"


def run_one(config: Mapping[str, Any], run_dir: str, quiet: bool = True) -> dict[str, Any]:
    """Train, resume or skip one run of a sweep; the function both backends call.

    A completed run is skipped, a run with a checkpoint resumed, anything else (re)trained from the
    start. The run's log lines go to ``run_dir/train.log``. Returns the run's outcome (action,
    status, J, c_avg, ...); an interrupt or a failure is recorded in the run's summary.json by
    ``train`` itself and raised on.
    """
    run_dir_path = Path(run_dir)
    state = run_state(run_dir_path)
    if state == "completed":
        return run_outcome(run_dir_path, "skipped")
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
        return run_outcome(run_dir_path, action)
    except BaseException as exc:
        log(f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}")
        raise
    finally:
        log_file.close()


def _init_worker() -> None:
    """Pool workers: one BLAS/torch thread each, and Ctrl-C left to the parent, which stops
    the runs with SIGTERM (``train`` turns that into a graceful interrupt)."""
    import warnings

    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[name] = "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Tables I/II pair n_steps 500/3000 with batch size 64: the short last mini-batch is by design.
    warnings.filterwarnings("ignore", message=".*mini-batch size.*")


class SweepInterrupted(KeyboardInterrupt):
    """The sweep was stopped (Ctrl-C or SIGTERM); ``signum`` says which."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(f"sweep interrupted ({signal.Signals(signum).name})")
        self.signum = signum


def _report(book: SweepBook, run: RunSpec, outcome: dict | None, error: BaseException | None,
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


def run_local(jobs, book: SweepBook, workers: int, address, log) -> None:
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


def _settle(book: SweepBook, run: RunSpec) -> None:
    """After an interrupt, a run's status from what its folder holds."""
    run_dir = run.run_dir(book.sweep_dir)
    state = run_state(run_dir)
    if state == "completed":
        book.by_key[run.key].update(run_outcome(run_dir, "trained"))
    elif (run_dir / "config.json").is_file():
        book.by_key[run.key].update(status="interrupted", resumable=state == "resumable")
    else:
        book.by_key[run.key]["status"] = "pending"


def _summary_written(book: SweepBook, run: RunSpec) -> bool:
    path = run.run_dir(book.sweep_dir) / "summary.json"
    return path.is_file() and path.stat().st_mtime >= book.wall_started


def _mark_running(book: SweepBook, runs) -> None:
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


def import_ray():
    try:
        import ray
    except ImportError as exc:
        raise MissingDependencyError("the ray backend needs Ray: pip install 'roscom-opt[distributed]' "
                                     "(or pip install 'ray>=2.9')") from exc
    return ray


def run_ray(jobs, book: SweepBook, workers: int, address: str | None, log) -> None:
    ray = import_ray()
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


__all__ = ["BACKENDS", "RUN_LOG", "SweepInterrupted", "import_ray", "run_local", "run_one", "run_ray"]
