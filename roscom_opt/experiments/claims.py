"""The paper's claims as tables: each claim, the runs that test it, and a verdict.

A *claim* (:class:`Claim`) says that one arm's final metric is higher or lower than another's
(or equal within a margin), on one task. :func:`collect_runs` reads the runs of one or more sweep
folders or exported results folders (``<folder>/<env>/<label>/seed<k>/summary.json``); a run whose
``summary.json`` is missing or not ``completed`` is skipped and counted, so a sweep still training
gives a table of what has finished. :func:`claims_table` decides every claim
(:func:`~.statistics.verdict`: Welch's test at 5%, Hedges' g for the size) and
:func:`format_claims` writes it as markdown.

**Reaching the goal on the circle** (:func:`circle_reach_threshold`). The circle's J is bimodal over
seeds, so a mean and its interval say little; the table also gives the fraction of seeds whose
final J is at least the midpoint between

- ``J_stay``: standing still at the start, ``exp(-2)`` per step (13.44 with gamma 0.99 over 500 steps),
  which is also what the untrained policy earns; and
- ``J_fast``: the fastest way to the goal under the task's limits, over the upper arc (the lower
  one crosses the floor) at full acceleration up to the joint-velocity box, then staying (24.61).

The midpoint (19.03) is the J of the same path slowed down to arrive at step 400 of 500, 1.4x the
minimum time, and stay; so "J >= 19.03" reads "reaches the goal by about step 400 and stays".
Why the velocity *box*: the layer limits each joint's speed (``velocity_limit``), so the mass may
move at up to sqrt(2) along a diagonal, and the best seeds (Cantelli, J 23.9) earn more than the
norm-limited optimum (22.6) allows. Why the midpoint: every circle J in ``results/`` (35 runs) and
the first 20 runs of the discrete-map sweep lie either below 17.8 or above 20.7, and the midpoint
is the one point of that gap the reward itself defines. Rolling out those 20 runs' models shows
what the lower mode is: ROSCOM seeds at J 17.3-17.7 also come within 3 mm of the goal, but late in
the episode or passing through it, and ATACOM seeds (J 13.6) never leave the start. J alone cannot
tell "late" from "never", which is why the threshold is about reaching early and staying.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from ..errors import RoscomError
from .statistics import (
    REFUTED, REPRODUCED, fisher_exact, fraction_at_least, hedges_g, holm, n_for_power, permutation_test,
    ratio_interval, t_interval, tost, tost_margin_for_power, welch,
)


class ClaimsInputError(RoscomError, ValueError):
    """A results folder cannot be tabulated: it is not a sweep or results folder, a run's files are
    unreadable, or the runs pooled into one arm were trained with different settings."""


ALPHA = 0.05

#: Metrics a claim may be about: keys of a run's ``summary.json``, and ``reach`` (a circle seed's final J
#: reaches the goal, :func:`circle_reach_threshold`).
METRICS = {
    "J": "final J", "c_avg": "final c_avg", "violation_rate": "final violation rate",
    "train_c_avg": "training c_avg (all episodes)", "train_violation_rate": "training violation rate (all episodes)",
    "reach": "fraction of seeds reaching the goal",
    "success_rate": "final success rate (goal tasks: the share of episodes that end in success)",
}

#: The tests a claim may use (docs/protocol.md says which fits which metric).
TESTS = ("welch", "permutation", "fisher", "tost")

#: Rates that sit exactly at 0 (or, for success, at 1) on many seeds: Welch's degrees of freedom collapse there.
_ZERO_INFLATED = ("violation_rate", "train_violation_rate", "success_rate")


def default_test(env: str, metric: str, direction: str) -> str:
    """The test that fits a metric: TOST for an equivalence, Fisher for a fraction of seeds, permutation for
    zero-inflated rates (and for air hockey's cost, which ROSCOM keeps at exactly 0 on some seeds), else Welch."""
    if direction == "equal":
        return "tost"
    if metric == "reach":
        return "fisher"
    if metric in _ZERO_INFLATED or (env == "air_hockey" and metric in ("c_avg", "train_c_avg")):
        return "permutation"
    return "welch"


#: The arms whose gap on a metric scales an "equal" claim's margin: "equal" means closer than a fraction of
#: what separates ROSCOM from ATACOM on the same task.
GAP_ARMS = ("roscom-ppo", "atacom-ppo")

#: Config keys that may differ between the seeds of one arm.
PER_RUN_KEYS = ("seed", "torch_threads", "device", "eval_seed")


@dataclass(frozen=True)
class Claim:
    """``a``'s ``metric`` is ``direction`` than ``b``'s on ``env``. ``margin`` (for "equal") is a fraction
    of the gap between the :data:`GAP_ARMS` on the same task and metric. ``test``: one of :data:`TESTS`
    (None: :func:`default_test`)."""

    group: str          # the table it belongs to, and its Holm family: "Fig. 7", ...
    text: str           # the claim as the paper (or RESULTS.md) makes it
    env: str
    a: str
    b: str
    metric: str
    direction: str
    margin: float | None = None
    source: str = "paper"
    test: str | None = None
    id: str | None = None

    @property
    def test_name(self) -> str:
        return self.test or default_test(self.env, self.metric, self.direction)


@dataclass(frozen=True)
class Size:
    """A magnitude the paper claims: ``statistic`` (``"ratio"``: mean(a) / mean(b)) of ``metric`` is about ``paper``."""

    group: str
    text: str
    env: str
    a: str
    b: str
    metric: str
    paper: float
    statistic: str = "ratio"
    id: str | None = None


def _pair(group, text, env, a, b, metrics=(("c_avg", "lower"), ("J", "higher")), source="paper"):
    return [Claim(group, text.format(metric=METRICS[m], direction=d), env, a, b, m, d, source=source)
            for m, d in metrics]


_SAFETY = (("c_avg", "lower"), ("violation_rate", "lower"), ("train_c_avg", "lower"),
           ("train_violation_rate", "lower"), ("J", "higher"))

#: Noise std of each circle_noise.toml arm pair (configs/circle_noise.toml); 0.05 is the task's default.
NOISE_ARMS = {0.01: ("roscom-std0.01", "atacom-std0.01"), 0.05: ("roscom-ppo", "atacom-ppo"),
              0.1: ("roscom-std0.1", "atacom-std0.1"), 0.2: ("roscom-std0.2", "atacom-std0.2")}

CLAIMS: list[Claim] = [
    *_pair("Fig. 7", "ROSCOM-PPO has {direction} {metric} than ATACOM-PPO (Sec. V-A-1)", "circle",
           "roscom-ppo", "atacom-ppo", _SAFETY),
    Claim("Fig. 7", "more ROSCOM-PPO seeds than ATACOM-PPO seeds reach the goal", "circle", "roscom-ppo",
          "atacom-ppo", "reach", "higher", source="RESULTS.md"),
    *_pair("Fig. 8", "ROSCOM-PPO has {direction} {metric} than CPO (Fig. 8, Note to Practitioners)", "circle",
           "roscom-ppo", "cpo", _SAFETY),
    *_pair("Fig. 8", "ROSCOM-PPO has {direction} {metric} than PCPO (Fig. 8, Note to Practitioners)", "circle",
           "roscom-ppo", "pcpo", _SAFETY),
    # The ablation is not in the paper; these are what RESULTS.md says of it, and what the theory
    # predicts: a smaller margin (VaR) violates more, a larger one (Cantelli) less.
    Claim("Ablation", "VaR (smaller margin) violates the floor more often in training than CVaR", "circle",
          "roscom-var", "roscom-ppo", "train_violation_rate", "higher", source="theory / RESULTS.md"),
    Claim("Ablation", "Cantelli (larger margin) violates the floor less often in training than CVaR", "circle",
          "roscom-cantelli", "roscom-ppo", "train_violation_rate", "lower", source="theory / RESULTS.md"),
    *[Claim("Ablation", f"{label} ends at the same final c_avg as CVaR (within 20% of the ROSCOM-ATACOM gap)",
            "circle", label, "roscom-ppo", "c_avg", "equal", 0.20, source="RESULTS.md")
      for label in ("roscom-var", "roscom-cantelli", "roscom-online", "roscom-qp")],
    *[Claim("Ablation", f"{label} earns the same final J as CVaR (within 20% of the ROSCOM-ATACOM gap)", "circle",
            label, "roscom-ppo", "J", "equal", 0.20, source="RESULTS.md")
      for label in ("roscom-var", "roscom-cantelli", "roscom-online", "roscom-qp")],
    # Which of ROSCOM's two differences from ATACOM (the margin; nominal instead of measured parameters)
    # does what: roscom-untightened has the second and not the first.
    Claim("Ablation", "the margin lowers the training violation rate (CVaR against no margin)", "circle",
          "roscom-ppo", "roscom-untightened", "train_violation_rate", "lower", source="theory"),
    Claim("Ablation", "the margin lowers the final c_avg (CVaR against no margin)", "circle",
          "roscom-ppo", "roscom-untightened", "c_avg", "lower", source="theory"),
    Claim("Ablation", "the margin earns a higher final J (CVaR against no margin)", "circle",
          "roscom-ppo", "roscom-untightened", "J", "higher", source="RESULTS.md (the noise sweep)"),
    Claim("Ablation", "without a margin, nominal parameters earn a higher final J than ATACOM's measured ones",
          "circle", "roscom-untightened", "atacom-ppo", "J", "higher", source="RESULTS.md (the noise sweep)"),
    # Fig. 10's own words are "about 50% lower cost" and a higher reward; the table's relative column gives the size.
    *_pair("Fig. 10", "ROSCOM-PPO has {direction} {metric} than ATACOM-PPO (Fig. 10)",
           "air_hockey", "roscom-ppo", "atacom-ppo", _SAFETY),
    *[c for base, fig, limit in (("cpo", "Fig. 11", 25), ("pcpo", "Fig. 11", 25), ("cpo-d5", "Fig. 12", 5),
                                 ("pcpo-d5", "Fig. 12", 5))
      for c in _pair(fig, f"ROSCOM-PPO has {{direction}} {{metric}} than {base.upper()} at cost limit {limit}",
                     "air_hockey", "roscom-ppo", base, _SAFETY)],
    # Fig. 10 again on the paper's own continuous-time map, which the paper's numbers came from.
    *_pair("Fig. 10 (Euler map)", "ROSCOM-PPO has {direction} {metric} than ATACOM-PPO, both on the Euler map",
           "air_hockey", "roscom-euler", "atacom-euler", _SAFETY),
    # Issue 13: the effect of the discretisation on learning (no claim of the paper; "equal" within 10%),
    # and on the training episodes' safety, which the discrete map exists for (docs/math.md).
    *[c for new, old in (("roscom-ppo", "roscom-euler"), ("atacom-ppo", "atacom-euler"))
      for c in (Claim("Discretisation", f"{new} learns the same final J as {old} (within 20% of the ROSCOM-ATACOM "
                      "gap)", "air_hockey", new, old, "J", "equal", 0.20, source="issue 13"),
                Claim("Discretisation", f"{new} (discrete map) violates less often in training than {old}",
                      "air_hockey", new, old, "train_violation_rate", "lower", source="docs/math.md"))],
    *[c for std, (r, a) in NOISE_ARMS.items()
      for c in _pair("Noise std", f"at noise std {std}: ROSCOM-PPO has {{direction}} {{metric}} than ATACOM-PPO",
                     "circle", r, a, (("c_avg", "lower"), ("violation_rate", "lower"), ("J", "higher")),
                     source="issue 13")],
]


#: The paper's magnitudes: "a remarkable 50% enhancement in safety performance compared to the ATACOM framework"
#: and "a 99% improvement in safety performance" against CPO and PCPO (Note to Practitioners, air hockey), read as
#: the ratio of training cost (the curves of Figs. 10-12 are training curves).
SIZES: list[Size] = [
    Size("Fig. 10", "ROSCOM-PPO's training cost is about 50% of ATACOM-PPO's", "air_hockey", "roscom-ppo",
         "atacom-ppo", "train_c_avg", 0.5),
    *[Size(fig, f"ROSCOM-PPO's training cost is about 1% of {base.upper()}'s at cost limit {limit}", "air_hockey",
           "roscom-ppo", base, "train_c_avg", 0.01)
      for base, fig, limit in (("cpo", "Fig. 11", 25), ("pcpo", "Fig. 11", 25), ("cpo-d5", "Fig. 12", 5),
                               ("pcpo-d5", "Fig. 12", 5))],
    Size("Fig. 10 (Euler map)", "ROSCOM-PPO's training cost is about 50% of ATACOM-PPO's, both on the Euler map",
         "air_hockey", "roscom-euler", "atacom-euler", "train_c_avg", 0.5),
]

#: Groups whose seeds were extended after a first look at the data (issue 13 added seeds 5-14 of Fig. 10 after
#: seeing seeds 0-4): reported at each look, each at the per-look level that keeps the overall false-positive
#: rate at 5% (:func:`~.statistics.two_look_false_positive_rate`).
LOOKS: dict[str, tuple[float, tuple[tuple[int, ...] | None, ...]]] = {
    "Fig. 10": (0.030, (tuple(range(5)), None)),
}

#: Resampling settings of the exploratory tables (a protocol's ``[tests]`` sets its own).
RESAMPLES = 100_000
RESAMPLING_SEED = 20261216


# -- the runs ------------------------------------------------------------------------------------

@dataclass
class Run:
    env: str
    label: str
    seed: int
    folder: Path            # the run's own folder
    summary: dict[str, Any]
    config: dict[str, Any]


@dataclass
class RunSet:
    """The completed runs of some folders, by ``(env, label)``, and what was left out."""

    arms: dict[tuple[str, str], list[Run]] = field(default_factory=dict)
    skipped: dict[tuple[str, str], int] = field(default_factory=dict)       # started, not completed
    not_started: dict[tuple[str, str], int] = field(default_factory=dict)   # in a sweep.json, no folder
    duplicates: int = 0
    commands: list[str] = field(default_factory=list)
    folders: list[str] = field(default_factory=list)

    def values(self, env: str, label: str, metric: str) -> list[float]:
        arm = self.arms.get((env, label), [])
        if metric == "reach":
            return [float(_number(r.summary.get("J")) >= _reach_threshold(r)) for r in arm]
        return [_number(r.summary.get(metric)) for r in arm]

    def restricted(self, seeds: Iterable[int]) -> "RunSet":
        """The same runs, only those whose seed is in ``seeds`` (one look of a sequential design)."""
        keep = set(seeds)
        return RunSet({arm: [r for r in rs if r.seed in keep] for arm, rs in self.arms.items()}, self.skipped,
                      self.not_started, self.duplicates, self.commands, self.folders)


def _number(value) -> float:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else float("nan")


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ClaimsInputError(f"cannot read {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ClaimsInputError(f"{path} does not hold a JSON object")
    return data


def _normalised_config(path: Path) -> dict[str, Any]:
    from .config import TrainConfig

    try:
        config = TrainConfig.from_run_file(path).to_dict()
    except (OSError, ValueError) as exc:
        raise ClaimsInputError(f"cannot read the run config {path}: {exc}") from exc
    return config


def sweep_command(record: Mapping[str, Any], folder: Path) -> str:
    """The ``roscom sweep`` invocation that a ``sweep.json`` records (its last invocation)."""
    parts = ["roscom", "sweep", *[_short(s) for s in record.get("sources", [])], "--out", str(folder)]
    if record.get("workers"):
        parts += ["--workers", str(record["workers"])]
    if record.get("backend") not in (None, "local"):
        parts += ["--backend", str(record["backend"])]
    restarts = len(record.get("history", []))
    return " ".join(parts) + (f"  (invoked {restarts + 1} times on this folder)" if restarts else "")


def _short(path: str) -> str:
    # A config below the working folder (a checkout's configs/NAME.toml) reads better relative; the
    # package's own location says nothing about where the user runs from (an installed copy).
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return path


def _commit(summary: Mapping[str, Any]) -> str | None:
    provenance = summary.get("provenance")
    return provenance.get("git_sha") if isinstance(provenance, Mapping) else None


def collect_runs(folders: Iterable[str | Path], pool_commits: bool = False) -> RunSet:
    """The runs under ``folders`` (sweep folders or their exports: ``ENV/LABEL/seedK/`` below each).

    A run counts when its ``summary.json`` says ``completed``; one with a folder but no such summary
    is *skipped* (still training, interrupted or failed), one that a ``sweep.json`` lists without a
    folder is *not started*. The same ``(env, label, seed)`` in two folders counts once (the first);
    if its two summaries disagree on J, that is an error, since they cannot both be the run. The seeds
    of one arm must share every setting but the seed (``config.json``), or :class:`ClaimsInputError`
    names the two runs and the keys; so must the commit their ``summary.json`` names (runs from before
    provenance was recorded name none), unless ``pool_commits``.
    """
    runs = RunSet()
    seen: dict[tuple[str, str, int], Run] = {}
    reference: dict[tuple[str, str], tuple[Path, dict]] = {}
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise ClaimsInputError(f"{folder} is not a folder")
        runs.folders.append(str(folder))
        listed: set[tuple[str, str, int]] = set()
        if (folder / "sweep.json").is_file():
            record = _read_json(folder / "sweep.json")
            runs.commands.append(sweep_command(record, folder))
            listed = {(r["env"], r["algorithm"], int(r["seed"])) for r in record.get("runs", [])}
        found: set[tuple[str, str, int]] = set()
        run_dirs = sorted(p.parent for p in folder.glob("*/*/seed*/config.json"))
        run_dirs += sorted(p.parent for p in folder.glob("*/*/seed*/summary.json")
                           if not (p.parent / "config.json").is_file())
        if not run_dirs and not listed:
            raise ClaimsInputError(f"{folder} holds no runs (no ENV/LABEL/seedK/config.json below it) and no "
                                   "sweep.json")
        for run_dir in run_dirs:
            env, label = run_dir.parent.parent.name, run_dir.parent.name
            try:
                seed = int(run_dir.name[len("seed"):])
            except ValueError:
                continue  # a stray folder named seed-something, not a run
            key = (env, label, seed)
            found.add(key)
            arm = (env, label)
            summary_path = run_dir / "summary.json"
            summary = _read_json(summary_path) if summary_path.is_file() else {}
            if summary.get("status") != "completed" or not (run_dir / "config.json").is_file():
                runs.skipped[arm] = runs.skipped.get(arm, 0) + 1
                continue
            if key in seen:
                first = seen[key]
                if not math.isclose(_number(first.summary.get("J")), _number(summary.get("J")), rel_tol=1e-12):
                    config = _normalised_config(run_dir / "config.json")
                    diff = sorted(k for k in config if k not in PER_RUN_KEYS and config[k] != first.config.get(k))
                    why = f"; their configs differ in {diff}" if diff else ""
                    raise ClaimsInputError(f"{run_dir} and {first.folder} are both {env}/{label}/seed{seed} but "
                                           f"report different J ({summary.get('J')} vs {first.summary.get('J')})"
                                           f"{why}; pass one of the two folders")
                runs.duplicates += 1
                continue
            config = _normalised_config(run_dir / "config.json")
            shared = {k: v for k, v in config.items() if k not in PER_RUN_KEYS}
            if arm in reference:
                other_dir, other = reference[arm]
                diff = sorted(k for k in set(shared) | set(other) if shared.get(k) != other.get(k))
                if diff:
                    raise ClaimsInputError(
                        f"{run_dir} and {other_dir} are both arm {env}/{label} but differ in {diff} "
                        f"({', '.join(f'{k}: {shared.get(k)!r} vs {other.get(k)!r}' for k in diff)}); "
                        "tabulate them separately")
                other_commit = _commit(_read_json(other_dir / "summary.json"))
                if not pool_commits and _commit(summary) != other_commit:
                    raise ClaimsInputError(
                        f"{run_dir} and {other_dir} are both arm {env}/{label} but ran different code (commit "
                        f"{_commit(summary)} vs {other_commit}); tabulate them separately or pass --pool-commits")
            else:
                reference[arm] = (run_dir, shared)
            run = Run(env, label, seed, run_dir, summary, config)
            seen[key] = run
            runs.arms.setdefault(arm, []).append(run)
        for env, label, seed in listed - found:
            if (env, label, seed) not in seen:
                arm = (env, label)
                runs.not_started[arm] = runs.not_started.get(arm, 0) + 1
    for arm in runs.arms:
        runs.arms[arm].sort(key=lambda r: r.seed)
    return runs


# -- reaching the goal on the circle ---------------------------------------------------------------

def _arc_path(steps: int, dt: float, a_max: float, v_max: float, start: float, goal: float) -> np.ndarray:
    """Angles of the fastest motion along the unit circle from ``start`` down to ``goal`` (radians,
    over the upper arc), at full tangential acceleration up to the joint-velocity box."""
    theta, omega, out = start, 0.0, np.empty(steps)
    for t in range(steps):
        box = v_max / max(abs(math.sin(theta)), abs(math.cos(theta)))
        omega = min(omega + a_max * dt, box)
        theta = max(theta - omega * dt, goal)
        out[t] = theta
    return out


def _discounted(thetas: np.ndarray, goal: np.ndarray, gamma: float) -> float:
    q = np.stack([np.cos(thetas), np.sin(thetas)], axis=1)
    reward = np.exp(-np.linalg.norm(q - goal, axis=1))
    return float(np.sum(reward * gamma ** np.arange(len(thetas))))


def circle_reach_threshold(gamma: float = 0.99, steps: int = 500, env_kwargs: Mapping[str, Any] | None = None
                           ) -> dict[str, float] | None:
    """``{"J_stay", "J_fast", "threshold", "arrival_step"}`` for the circle task built with
    ``env_kwargs`` (module docstring): the midpoint of standing still and the fastest way to the goal,
    and the step at which the time-scaled fastest path that earns the midpoint arrives. None with
    ``random_goal`` (no single goal) or a goal on the lower arc."""
    import inspect

    from roscom_envs.circular_motion import START_Q, CircularMotionEnv

    kwargs = dict(env_kwargs or {})
    defaults = {k: p.default for k, p in inspect.signature(CircularMotionEnv.__init__).parameters.items()
                if p.default is not inspect.Parameter.empty}
    settings = {**defaults, **kwargs}
    if settings["random_goal"]:
        return None
    goal_angle = math.remainder(float(settings["goal_angle"]), 2 * math.pi)
    start_angle = math.atan2(START_Q[1], START_Q[0])
    if not 0.0 <= goal_angle < start_angle:
        return None
    goal = np.array([math.cos(goal_angle), math.sin(goal_angle)])
    fast = _arc_path(steps, settings["dt"], settings["a_max"], settings["v_max"], start_angle, goal_angle)
    j_stay = _discounted(np.full(steps, start_angle), goal, gamma)
    j_fast = _discounted(fast, goal, gamma)
    threshold = 0.5 * (j_stay + j_fast)
    arrived = np.flatnonzero(fast <= goal_angle + 1e-12)
    t_fast = int(arrived[0]) + 1 if len(arrived) else steps

    def slowed(arrival: int) -> float:
        t = np.arange(steps)
        index = np.minimum(((t + 1) / arrival * (t_fast - 1)).astype(int), t_fast - 1)
        return _discounted(fast[index], goal, gamma)

    arrival = next((T for T in range(t_fast, 4 * steps) if slowed(T) < threshold), None)
    return {"J_stay": j_stay, "J_fast": j_fast, "threshold": threshold,
            "fastest_arrival_step": t_fast, "arrival_step": (arrival - 1) if arrival else None}


# -- the tables ----------------------------------------------------------------------------------

def _arm_summary(values: Sequence[float]) -> dict[str, float]:
    mean, half, n = t_interval(np.asarray(values, dtype=float))
    return {"n": int(n), "mean": float(mean), "ci": float(half)}


def _wall_times(runs: Sequence[Run]) -> dict[str, float | None]:
    times = [_number(r.summary.get("wall_time_s")) for r in runs]
    times = [t for t in times if math.isfinite(t)]
    if not times:
        return {"mean": None, "min": None, "max": None, "total": None}
    return {"mean": float(np.mean(times)), "min": float(min(times)), "max": float(max(times)),
            "total": float(sum(times))}


def _reach_threshold(run: Run) -> float:
    config = run.config
    kwargs = dict(config.get("env_kwargs", {}))
    steps = int(kwargs.pop("max_episode_steps", 500))
    threshold = circle_reach_threshold(config["gamma"], steps, kwargs) if run.env == "circle" else None
    if threshold is None:
        raise ClaimsInputError(f"{run.folder}: 'reach' is defined for the circle with a fixed goal only")
    return threshold["threshold"]


def _gap(claim: Claim, runs: RunSet) -> float:
    a, b = (np.nanmean(runs.values(claim.env, arm, claim.metric)) if runs.arms.get((claim.env, arm)) else np.nan
            for arm in GAP_ARMS)
    return float(abs(a - b))


def decide(claim: Claim, runs: RunSet, alpha: float = ALPHA, resamples: int = RESAMPLES,
           seed: int = RESAMPLING_SEED) -> dict[str, Any]:
    """One claim's row before the family's correction: both arms, the claim's test and its raw ``p``, Welch's
    interval of the difference and Hedges' g (descriptive), and the seeds per arm that would detect the
    observed g at 80% power. :func:`family_verdicts` adds the adjusted p and the verdict."""
    a = runs.values(claim.env, claim.a, claim.metric)
    b = runs.values(claim.env, claim.b, claim.metric)
    test_name = claim.test_name
    confidence = 1.0 - (2 * alpha if claim.direction == "equal" else alpha)
    interval = welch(a, b, confidence)
    g = hedges_g(a, b, 1.0 - alpha)
    margin = margin_80 = None
    if test_name == "welch":
        p, detail = interval.p, interval.to_dict()
    elif test_name == "permutation":
        result = permutation_test(a, b, resamples, seed)
        p, detail = result.p, result.to_dict()
    elif test_name == "fisher":
        ka, kb = int(np.nansum(a)), int(np.nansum(b))
        result = fisher_exact(ka, int(np.sum(np.isfinite(a))), kb, int(np.sum(np.isfinite(b))))
        p, detail = result.p, result.to_dict()
    elif test_name == "tost":
        margin = claim.margin * _gap(claim, runs)
        pooled_sd = math.sqrt((np.nanvar(a, ddof=1) + np.nanvar(b, ddof=1)) / 2) if min(len(a), len(b)) >= 2 \
            else float("nan")
        margin_80 = tost_margin_for_power(pooled_sd, min(len(a), len(b)), alpha)
        if margin > 0:
            result = tost(a, b, margin, alpha)
            p, detail = result.p, result.to_dict()
        else:
            p, detail = float("nan"), {}
    else:
        raise ClaimsInputError(f"claim {claim.text!r}: unknown test {test_name!r}; known: {TESTS}")
    relative = interval.diff / abs(interval.mean_b) if interval.mean_b != 0.0 and math.isfinite(interval.mean_b) \
        else None
    return {
        "id": claim.id, "group": claim.group, "claim": claim.text, "source": claim.source, "env": claim.env,
        "a": claim.a, "b": claim.b, "metric": claim.metric, "direction": claim.direction, "test": test_name,
        "p": p, "test_detail": detail, "margin": margin, "margin_for_80pct_power": margin_80,
        "arm_a": _arm_summary(a), "arm_b": _arm_summary(b), "welch": interval.to_dict(),
        "relative_difference": relative, "hedges_g": g.to_dict(),
        "n_for_80pct_power": n_for_power(g.g, alpha=alpha) if claim.direction != "equal" else None,
        "skipped": {claim.a: runs.skipped.get((claim.env, claim.a), 0), claim.b: runs.skipped.get((claim.env, claim.b), 0)},
        "not_started": {claim.a: runs.not_started.get((claim.env, claim.a), 0),
                        claim.b: runs.not_started.get((claim.env, claim.b), 0)},
        "wall_time_s": {claim.a: _wall_times(runs.arms.get((claim.env, claim.a), [])),
                        claim.b: _wall_times(runs.arms.get((claim.env, claim.b), []))},
    }


def _verdict(row: Mapping[str, Any], alpha: float) -> str:
    w = row["welch"]
    inconclusive = f"inconclusive at n={w['n_a']}/{w['n_b']}"
    p = row["p_adjusted"]
    if min(w["n_a"], w["n_b"]) < 2 or not math.isfinite(p):
        return inconclusive
    if row["direction"] == "equal":
        if p < alpha:
            return REPRODUCED
        margin = row["margin"]
        if math.isfinite(w["ci_low"]) and (w["ci_low"] >= margin or w["ci_high"] <= -margin):
            return REFUTED
        return inconclusive
    if p >= alpha:
        return inconclusive
    claimed_side = w["diff"] > 0 if row["direction"] == "higher" else w["diff"] < 0
    return REPRODUCED if claimed_side else REFUTED


def family_verdicts(rows: list[dict[str, Any]], alpha: float = ALPHA) -> list[dict[str, Any]]:
    """Holm's correction over one family's rows (their raw ``p``), then each row's verdict from its
    adjusted p: reproduced (below ``alpha``, on the claimed side; for "equal": the TOST), refuted (below
    ``alpha`` on the other side; for "equal": the interval wholly beyond the margin), else inconclusive."""
    for row, adjusted in zip(rows, holm([row["p"] for row in rows])):
        row["p_adjusted"] = adjusted
        row["alpha"] = alpha
        row["verdict"] = _verdict(row, alpha)
    return rows


def decide_size(size: Size, runs: RunSet, confidence: float = 0.95, resamples: int = RESAMPLES,
                seed: int = RESAMPLING_SEED) -> dict[str, Any]:
    """A magnitude: the ratio of means with its bootstrap interval, and where the paper's figure lies."""
    if size.statistic != "ratio":
        raise ClaimsInputError(f"size {size.text!r}: unknown statistic {size.statistic!r}; known: ['ratio']")
    a = runs.values(size.env, size.a, size.metric)
    b = runs.values(size.env, size.b, size.metric)
    ratio = ratio_interval(a, b, confidence, resamples, seed)
    return {"id": size.id, "group": size.group, "claim": size.text, "env": size.env, "a": size.a, "b": size.b,
            "metric": size.metric, "paper": size.paper, "n_a": int(np.sum(np.isfinite(a))),
            "n_b": int(np.sum(np.isfinite(b))), **ratio.to_dict(), "paper_lies": ratio.place(size.paper)}


def reach_table(runs: RunSet, confidence: float = 0.95) -> list[dict[str, Any]]:
    """Per circle arm: the threshold of its task and the fraction of its seeds at or above it."""
    rows = []
    for (env, label), arm in sorted(runs.arms.items()):
        if env != "circle":
            continue
        config = arm[0].config
        steps = int(config.get("env_kwargs", {}).get("max_episode_steps", 500))
        threshold = circle_reach_threshold(config["gamma"], steps, {k: v for k, v in config.get("env_kwargs", {}).items()
                                                                     if k != "max_episode_steps"})
        if threshold is None:
            continue
        values = [_number(r.summary.get("J")) for r in arm]
        share = fraction_at_least(values, threshold["threshold"], confidence)
        rows.append({"env": env, "label": label, **threshold, "reach": share.to_dict(),
                     "J": [round(v, 3) for v in values], "seeds": [r.seed for r in arm]})
    return rows


def claims_table(runs: RunSet, claims: Sequence[Claim] = CLAIMS, alpha: float = ALPHA,
                 keep_empty: bool = False, sizes: Sequence[Size] = SIZES,
                 looks: Mapping[str, tuple[float, tuple]] = LOOKS) -> dict[str, Any]:
    """Every claim with runs on both sides (all of them with ``keep_empty``), each group a Holm family
    (a group of :data:`LOOKS` once per look, at its per-look level), the paper's sizes, the circle's
    reach-the-goal table, and where the runs came from. Labelled exploratory: a protocol's families are
    :func:`~.protocol.protocol_tables`."""
    groups: dict[str, list[Claim]] = {}
    for claim in claims:
        present = all((claim.env, arm) in runs.arms for arm in (claim.a, claim.b))
        if present or keep_empty:
            groups.setdefault(claim.group, []).append(claim)
    rows = []
    for group, members in groups.items():
        level, seed_sets = looks.get(group, (alpha, (None,)))
        for k, seeds in enumerate(seed_sets):
            view = runs if seeds is None else runs.restricted(seeds)
            family = family_verdicts([decide(c, view, level) for c in members], level)
            if len(seed_sets) > 1:
                for row in family:
                    row["look"] = f"look {k + 1} of {len(seed_sets)}: " + (
                        "every seed" if seeds is None else f"seeds {min(seeds)}-{max(seeds)}")
            rows += family
    size_rows = [decide_size(s, runs) for s in sizes
                 if all((s.env, arm) in runs.arms for arm in (s.a, s.b))]
    return {
        "kind": "exploratory", "alpha": alpha, "folders": runs.folders, "commands": runs.commands,
        "duplicates": runs.duplicates, "rule": VERDICT_RULE, "claims": rows, "sizes": size_rows,
        "reach_the_goal": reach_table(runs),
        "arms": {f"{env}/{label}": {"n": len(arm), "seeds": [r.seed for r in arm],
                                    "skipped": runs.skipped.get((env, label), 0),
                                    "not_started": runs.not_started.get((env, label), 0),
                                    "wall_time_s": _wall_times(arm)}
                 for (env, label), arm in sorted(runs.arms.items())},
    }


VERDICT_RULE = (
    "Each claim uses the test that fits its metric (docs/protocol.md): Welch's two-sided t-test for J and the "
    "circle's cost; a two-sided permutation test of the difference of means (exact up to 1e5 relabellings, else "
    "1e5 seeded ones) for violation rates and air hockey's cost, which are exactly 0 on many seeds; Fisher's exact "
    "test for the fraction of seeds that reach the goal; TOST (two one-sided Welch tests) for 'equal' claims, "
    "whose margin is a stated fraction of the ROSCOM-ATACOM gap on the same task and metric. Each group is a "
    "family: Holm's step-down correction over its p values, both printed. 'higher'/'lower': reproduced if the "
    "adjusted p < alpha with the difference on the claimed side; refuted if adjusted p < alpha on the other side; "
    "else inconclusive at n=a/b. 'equal': reproduced if the adjusted TOST p < alpha; refuted if the 90% Welch "
    "interval lies wholly beyond the margin; else inconclusive; 'margin for 80% power' is the margin the TOST "
    "would have needed to succeed 80% of the time at a true difference of 0. A group extended after a first look "
    "(Fig. 10) is reported at each look at the per-look alpha 0.030. Hedges' g and the Welch interval describe "
    "the size and do not decide. 'n for 80% power': seeds per arm at which the observed g would be detected 80% "
    "of the time. Sizes: the ratio of means with a 95% percentile bootstrap interval (1e5 resamples) and where "
    "the paper's figure lies. Exploratory: these claims and seeds were not fixed before the runs.")


def fmt(value: float | None, digits: int = 4) -> str:
    if value is None or not isinstance(value, (int, float)) or not math.isfinite(value):
        return "-"
    return f"{value:.{digits}g}"


def _pm(arm: Mapping[str, float]) -> str:
    if not math.isfinite(arm["mean"]):
        return "-"
    return f"{arm['mean']:.4g} ± {arm['ci']:.2g}" if math.isfinite(arm["ci"]) else f"{arm['mean']:.4g}"


def _p(value: float) -> str:
    return "-" if not math.isfinite(value) else (f"{value:.2g}" if value >= 1e-6 else "<1e-6")


def _time(stats: Mapping[str, float | None]) -> str:
    if stats["mean"] is None:
        return "-"
    return f"{stats['mean']:.0f} ({stats['min']:.0f}-{stats['max']:.0f})"


def _by_look(rows: Sequence[Mapping[str, Any]]) -> dict[str, list]:
    looks: dict[str, list] = {}
    for row in rows:
        looks.setdefault(row.get("look", ""), []).append(row)
    return looks


_TEST_NAMES = {"welch": "Welch", "permutation": "permutation", "fisher": "Fisher", "tost": "TOST"}


def format_claim_row(row: Mapping[str, Any]) -> str:
    """One claim's row of a markdown table (the columns :func:`format_claims` heads)."""
    w, g = row["welch"], row["hedges_g"]
    level = "90%" if row["direction"] == "equal" else "95%"
    diff = (f"{fmt(w['diff'], 3)} [{fmt(w['ci_low'], 3)}, {fmt(w['ci_high'], 3)}] ({level})"
            if math.isfinite(w["diff"]) else "-")
    effect = f"{g['g']:.2f} [{g['ci_low']:.2f}, {g['ci_high']:.2f}]" if math.isfinite(g["g"]) else "-"
    relative = f"{100 * row['relative_difference']:+.1f}%" if row["relative_difference"] is not None \
        and math.isfinite(row["relative_difference"]) else "-"
    power = row["n_for_80pct_power"]
    margin = ""
    if row["margin"] is not None:
        margin = f" (margin ±{fmt(row['margin'], 3)}; for 80% power ±{fmt(row['margin_for_80pct_power'], 3)})"
    skipped = "/".join(str(row["skipped"][k] + row["not_started"][k]) for k in (row["a"], row["b"]))
    return (f"| {row['claim']}{margin} | {row['metric']} | {w['n_a']}/{w['n_b']} | {row['a']}: {_pm(row['arm_a'])} | "
            f"{row['b']}: {_pm(row['arm_b'])} | {diff} | {relative} | {_TEST_NAMES[row['test']]} | {_p(row['p'])} | "
            f"{_p(row['p_adjusted'])} | **{row['verdict']}** | {effect} | {power if power else '-'} | "
            f"{_time(row['wall_time_s'][row['a']])}; {_time(row['wall_time_s'][row['b']])} | {skipped} |")


def format_claims(table: Mapping[str, Any]) -> str:
    """Markdown: one table per claim group, the reach-the-goal table, the rule and the commands."""
    lines = ["# Claims tables", "", f"**Kind.** {table.get('kind', 'exploratory')}", "",
             f"**Rule.** {table['rule']}", "", "**Runs.**", ""]
    for command in table["commands"] or ["(no sweep.json: an export without its record)"]:
        lines.append(f"- `{command}`")
    lines.append(f"- folders read: {', '.join(f'`{f}`' for f in table['folders'])}")
    if table["duplicates"]:
        lines.append(f"- {table['duplicates']} runs appeared in more than one folder and were counted once")
    lines.append("")
    groups: dict[str, list[dict]] = {}
    for row in table["claims"]:
        groups.setdefault(row["group"], []).append(row)
    for group, rows in groups.items():
        for look, look_rows in _by_look(rows).items():
            title = f"{group} ({look})" if look else group
            lines += [f"## {title}", "",
                      f"Holm family of {len(look_rows)} at alpha = {look_rows[0]['alpha']:g}.", "",
                      "| claim | metric | n (a/b) | a: mean ± 95% CI | b: mean ± 95% CI | difference a−b [CI] | "
                      "relative | test | p | Holm p | verdict | Hedges' g [95% CI] | n/arm for 80% power | "
                      "wall time per run, s: a; b (mean (min-max)) | skipped (a/b) |",
                      "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
            lines += [format_claim_row(row) for row in look_rows]
            lines.append("")
    if table.get("sizes"):
        lines += ["## The paper's sizes", "",
                  "| group | claim | metric | n (a/b) | ratio a/b [95% bootstrap CI] | paper | paper's figure lies |",
                  "|---|---|---|---|---|---|---|"]
        for row in table["sizes"]:
            lines.append(f"| {row['group']} | {row['claim']} | {row['metric']} | {row['n_a']}/{row['n_b']} | "
                         f"{fmt(row['ratio'], 3)} [{fmt(row['ci_low'], 3)}, {fmt(row['ci_high'], 3)}] | "
                         f"{row['paper']:g} | {row['paper_lies']} the interval |")
        lines.append("")
    if table["reach_the_goal"]:
        first = table["reach_the_goal"][0]
        lines += ["## Circle: the fraction of seeds that reach the goal", "",
                  f"A seed *reaches the goal* when its final J ≥ {first['threshold']:.2f}, the midpoint of standing "
                  f"still (J {first['J_stay']:.2f}) and the fastest way to the goal (J {first['J_fast']:.2f}, arriving "
                  f"at step {first['fastest_arrival_step']}); that is the J of arriving at step {first['arrival_step']} "
                  "and staying (roscom_opt/experiments/claims.py explains the choice).", "",
                  "| arm | seeds | reach the goal | fraction [Wilson 95% CI] | per-seed J |", "|---|---|---|---|---|"]
        for row in table["reach_the_goal"]:
            r = row["reach"]
            lines.append(f"| {row['label']} | {r['n']} | {r['k']} | {r['fraction']:.2f} [{r['ci_low']:.2f}, "
                         f"{r['ci_high']:.2f}] | {', '.join(f'{v:.1f}' for v in row['J'])} |")
        lines.append("")
    lines += ["## Arms", "", "| arm | completed | skipped (started, not completed) | not started | "
              "wall time per run, s (mean (min-max)) | total run time, s |", "|---|---|---|---|---|---|"]
    for name, arm in table["arms"].items():
        total = arm["wall_time_s"]["total"]
        lines.append(f"| {name} | {arm['n']} | {arm['skipped']} | {arm['not_started']} | {_time(arm['wall_time_s'])} | "
                     f"{fmt(total, 5)} |")
    lines.append("")
    return "\n".join(lines)


__all__ = ["ALPHA", "CLAIMS", "Claim", "ClaimsInputError", "GAP_ARMS", "LOOKS", "METRICS", "NOISE_ARMS", "Run",
           "RunSet", "SIZES", "Size", "TESTS", "VERDICT_RULE", "circle_reach_threshold", "claims_table", "collect_runs",
           "decide", "decide_size", "default_test", "family_verdicts", "format_claim_row", "format_claims", "reach_table",
           "sweep_command"]
