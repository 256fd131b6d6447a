"""Statistical certification of a safety layer: does it keep its promise ``P(violation) <= 1 - eta``?

Runs a task behind a layer for N steps with a given policy and counts, per
constraint, the violations of the *true*, sampled constraint that the task
reports in ``info["constraints"]``. Each empirical rate comes with an exact
Clopper-Pearson upper confidence bound, set beside the promised ``1 - eta``.

What a violation is:
- an inequality ``g + eps <= 0``: the true value is above 0;
- an equality with tolerance ``delta``: the true ``|f + eps|`` exceeds ``delta``;
- a pure equality (``delta = 0``) cannot be met with any probability; the
  report instead counts how often the true surface lies outside the eta-band
  the layer keeps around its mean (``|f + eps|`` beyond the band's half-width),
  which the same promise covers.

Steps within an episode are not independent samples of the state, but the
noise draws are; the bound is exact for the noise at the visited states.
"""
from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.stats import beta

from .errors import DefaultOptionsWarning, InvalidParameterError, PlantMismatchWarning
from .manifold import ConstraintManifold
from .plant_task import DECLARED, PlantTask
from .system_file import System
from .wrappers import METHODS, SafeActionWrapper


ROUND_OFF = 1e-9  # a noise-free row this close past its bound is on it: such steps are not counted
# The noise-free rows are the layer's own promise (the discrete map holds them under the declared plant):
# past this, a row is not kept whatever its violation rate (`roscom verify --nominal-tol`).
NOMINAL_TOLERANCE = 1e-6
CONFIDENCE = 0.95


def clopper_pearson_upper(violations: int, steps: int, confidence: float = CONFIDENCE) -> float:
    """One-sided exact upper confidence bound on a binomial rate."""
    if violations >= steps:
        return 1.0
    return float(beta.ppf(confidence, violations + 1, steps - violations))


def minimum_steps(promised: float, confidence: float = CONFIDENCE) -> int:
    """The fewest steps whose Clopper-Pearson bound can reach ``promised`` at all: with 0 violations,
    ``1 - (1 - confidence)^(1/n) <= promised``, i.e. ``n >= ln(1 - confidence) / ln(1 - promised)``."""
    if not 0.0 < promised < 1.0:
        raise InvalidParameterError(f"promised violation rate must be in (0, 1), got {promised!r}")
    return math.ceil(math.log(1.0 - confidence) / math.log1p(-promised) - 1e-9)


@dataclass
class ConstraintReport:
    name: str
    kind: str
    steps: int
    violations: int
    rate: float
    upper_95: float
    promised: float
    worst_excess: float  # the largest amount by which the true value passed its limit; 0 if it never did
    # The noise-free row at the visited states past its tightened bound: what the layer itself controls
    # (its discretisation and the plant's tracking), apart from the noise that the margin budgets for.
    nominal_violations: int = 0
    worst_nominal_excess: float = 0.0
    nominal_tolerance: float = NOMINAL_TOLERANCE
    # The discrete map's own forecast: steps at which it predicted this constraint's rows past their
    # bounds at the next sample (the command box kept it from its target), and by how much at worst.
    # None for the Euler map, which predicts nothing.
    box_binding_steps: int | None = None
    worst_predicted_excess: float | None = None
    # Steps on which the layer found the plant departing from its model (PlantMismatchWarning), whole layer.
    plant_mismatch_steps: int = 0

    @property
    def minimum_steps(self) -> int:
        """Steps needed before even 0 violations can certify ``promised``."""
        return minimum_steps(self.promised)

    @property
    def reasons(self) -> list[str]:
        """Why the row is not kept; empty when it is."""
        why = []
        if self.steps < self.minimum_steps:
            why.append(f"too few steps: {self.steps} < {self.minimum_steps}, the fewest with which 0 violations "
                       f"certify {self.promised:g} at 95%")
        elif self.upper_95 > self.promised:
            why.append(f"95% upper bound {self.upper_95:.4g} > promised {self.promised:g} "
                       f"({self.violations} violations in {self.steps} steps)")
        if self.worst_nominal_excess > self.nominal_tolerance:
            why.append(f"the noise-free row went {self.worst_nominal_excess:.3g} past its tightened bound "
                       f"(> nominal tolerance {self.nominal_tolerance:g}) on {self.nominal_violations} steps")
        return why

    @property
    def kept(self) -> bool:
        """The promise is met with 95% confidence, and the noise-free row stays within ``nominal_tolerance``."""
        return not self.reasons


def boundary_policy(env: SafeActionWrapper, rng: np.random.Generator, exploration: float = 0.3) -> Callable:
    """A worst-case policy: along the tangent, towards the inequality row nearest its bound.

    ``d(row)/dt = J_row N alpha``, so ``alpha = sign(N^T J_row^T)`` pushes that row
    up as fast as the layer allows; Gaussian exploration keeps it from locking.
    """
    layer = env.layer
    m = layer.manifold
    slack_rows = m.slack_rows

    def act(_obs):
        out = layer.outputs
        if not layer.diagnostics["steps"] or slack_rows.size == 0:
            return env.action_space.sample()
        N = out["N"].reshape(layer.action_dim, m.nz).T[:m.nq]
        J_q = out["J_q"].reshape(m.nq, m.n_rows).T
        row = slack_rows[np.argmax(out["g_rows"][slack_rows])]
        push = np.sign(N.T @ J_q[row]) + rng.normal(0.0, exploration, layer.action_dim)
        return np.clip(push, -1.0, 1.0).astype(np.float32)

    return act


def smooth_policy(env: SafeActionWrapper, rng: np.random.Generator, period_steps: float = 200.0) -> Callable:
    """A sinusoid per action dimension, with its own period (``period_steps`` to twice that) and phase."""
    n = env.action_space.shape[0]
    omega = 2.0 * np.pi / (period_steps * rng.uniform(1.0, 2.0, n))
    phase = rng.uniform(0.0, 2.0 * np.pi, n)
    step = [0]

    def act(_obs):
        step[0] += 1
        return np.sin(omega * step[0] + phase).astype(np.float32)

    return act


POLICIES = ("random", "smooth", "boundary")


def _policy(env, policy, rng) -> Callable:
    if policy == "random":
        return lambda _obs: env.action_space.sample()
    if policy == "smooth":
        return smooth_policy(env, rng)
    if policy == "boundary":
        return boundary_policy(env, rng)
    if hasattr(policy, "predict"):
        return lambda obs: policy.predict(obs, deterministic=True)[0]
    if callable(policy):
        return policy
    raise InvalidParameterError(f"policy must be one of {POLICIES}, a model with predict(), or a callable; "
                                f"got {policy!r}")


def verify(env: SafeActionWrapper, policy="random", steps: int = 100_000, seed: int = 0,
           nominal_tolerance: float = NOMINAL_TOLERANCE) -> list[ConstraintReport]:
    """Run ``steps`` steps and report every constraint of the layer's manifold.

    A constraint is kept when its 95% upper bound is at most ``1 - eta`` (which needs at least
    :func:`minimum_steps` steps) and its noise-free rows never pass their tightened bounds by more
    than ``nominal_tolerance``.
    """
    if not isinstance(env, SafeActionWrapper):
        raise InvalidParameterError("verify needs a SafeActionWrapper (see make_safe_env)")
    if int(steps) < 1:
        raise InvalidParameterError(f"steps must be >= 1, got {steps!r}")
    if not (np.isfinite(nominal_tolerance) and nominal_tolerance >= 0):
        raise InvalidParameterError(f"nominal_tolerance must be finite and >= 0, got {nominal_tolerance!r}")
    layer = env.layer
    m = layer.manifold
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    act = _policy(env, policy, rng)
    cs = m.constraint_set
    limits = {}
    for c in cs:
        if c.is_equality and c.tolerance == 0.0:
            lo, hi = m.bounds[c.name]
            limits[c.name] = ("band", 0.5 * (hi - lo))
        elif c.is_equality:
            limits[c.name] = ("equality", c.tolerance)
        else:
            limits[c.name] = ("inequality", 0.0)
    counts = dict.fromkeys(limits, 0)
    worst = dict.fromkeys(limits, 0.0)
    nominal_counts = dict.fromkeys(limits, 0)
    nominal_worst = dict.fromkeys(limits, 0.0)
    slack_rows = {name: [i for i, row in enumerate(m.rows) if row.constraint == name and row.has_slack]
                  for name in limits}
    predicts = layer.discretisation == "discrete"
    binding = dict.fromkeys(limits, 0)
    predicted_worst = dict.fromkeys(limits, 0.0)
    rows_fn = m.functions["constraint_rows"]
    p_key = "p_measured" if getattr(env, "parameters", "nominal") == "measured" else "p_nominal"
    mismatches, seen = 0, 0
    # The layer warns once an episode when the plant departs from its model; a run of many episodes
    # passes on the first such warning only (the report counts the steps), and each other warning once.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obs, _ = env.reset(seed=seed)
        for _ in range(int(steps)):
            obs, _, terminated, truncated, info = env.step(act(obs))
            flagged = layer.diagnostics["plant_mismatches"]
            mismatches, seen = mismatches + flagged - seen, flagged
            if predicts:
                # The map's rows at the next sample, as it predicted them (against its own, margin-tightened offsets).
                forecast = layer.outputs["e_next"]
                for name, rows_of in slack_rows.items():
                    if rows_of:
                        ahead = float(forecast[rows_of].max())
                        if ahead > ROUND_OFF:
                            binding[name] += 1
                            predicted_worst[name] = max(predicted_worst[name], ahead)
            values = info["constraints"]
            state = env.task.manifold_state()
            rows = np.asarray(rows_fn(state["q"], state["x"], state[p_key], m.offsets)).ravel()
            for name, (kind, limit) in limits.items():
                excess = values[name] if kind == "inequality" else abs(values[name]) - limit
                if excess > 0.0:
                    counts[name] += 1
                    worst[name] = max(worst[name], float(excess))
                if slack_rows[name]:
                    nominal = float(rows[slack_rows[name]].max())
                    if nominal > ROUND_OFF:
                        nominal_counts[name] += 1
                        nominal_worst[name] = max(nominal_worst[name], nominal)
            if terminated or truncated:
                obs, _ = env.reset()
                seen = 0
    passed_on = set()
    for w in caught:
        key = (w.category,) if issubclass(w.category, PlantMismatchWarning) else \
            (w.category, str(w.message), w.filename, w.lineno)
        if key not in passed_on:
            passed_on.add(key)
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    n = int(steps)
    return [ConstraintReport(name, kind, n, int(counts[name]), counts[name] / n,
                             clopper_pearson_upper(int(counts[name]), n), 1.0 - m.eta[name], worst[name],
                             nominal_counts[name], nominal_worst[name], float(nominal_tolerance),
                             binding[name] if predicts else None, predicted_worst[name] if predicts else None,
                             mismatches)
            for name, (kind, _) in limits.items()]


def verify_system(system: System, policy="boundary", steps: int = 100_000, seed: int = 0,
                  noise_law: str = DECLARED, max_episode_steps: int = 1000, nominal_tolerance: float = NOMINAL_TOLERANCE,
                  method: str = "roscom", **layer_overrides) -> list[ConstraintReport]:
    """Certify a user's system (:func:`~roscom_opt.system_file.load_system`) behind its safety layer.

    The task is :class:`~roscom_opt.plant_task.PlantTask`: the system file's plant
    (the exact integrator by default) and true noise drawn from the declared
    models, or from ``noise_law`` with their moments. ``layer_overrides`` replace
    the file's ``layer_options`` (``mode="qp"``, ``discretisation="euler"``, ``K_c``).
    ``method="atacom"`` verifies ATACOM on the same rows: untightened (``risk="none"``), fed the
    measured parameters. Options the file leaves to the defaults (``dt``, ``level``, the command
    limit) are named in a :class:`~roscom_opt.errors.DefaultOptionsWarning`.
    """
    if method not in METHODS:
        raise InvalidParameterError(f"method must be one of {METHODS}, got {method!r}")
    if method == "atacom":
        # ATACOM on the same rows: nothing tightened, fed the measured parameters, as on the built-in tasks.
        m = system.manifold
        system = replace(system, manifold=ConstraintManifold(
            m.constraint_set, eta=dict(m.eta), risk="none", slack=m.slack.kind, slack_beta=m.slack.beta,
            rank_tol=m.rank_tol, map_form=m.map_form))
    task = PlantTask(system, noise_law=noise_law, max_episode_steps=max_episode_steps)
    layer = system.layer(**layer_overrides)
    _warn_defaults(system, layer)
    env = SafeActionWrapper(task, layer, parameters="measured" if method == "atacom" else "nominal")
    return verify(env, policy=policy, steps=steps, seed=seed, nominal_tolerance=nominal_tolerance)


def _warn_defaults(system: System, layer) -> None:
    """Say which of the options a controller's promise rests on the system file left to the defaults."""
    level_limit = f"{layer.level}_limit"
    missing = [key for key in ("dt", level_limit) if key not in system.layer_options]
    if not missing:
        return
    used = {"dt": layer.dt, level_limit: np.array2string(getattr(layer, level_limit), precision=4)}
    shown_used = ", ".join(f"{key}={used[key]}" for key in missing) + f" (level={layer.level!r})"
    where = "defines no `layer_options`" if not system.layer_options else f"`layer_options` lacks {missing}"
    warnings.warn(f"{system.path} {where}: verifying with the defaults {shown_used}; set them in layer_options "
                  "to verify the layer the controller runs", DefaultOptionsWarning, stacklevel=3)


def write_report(reports: list[ConstraintReport], directory, title: str = "") -> Path:
    """``verification.json`` and ``verification.png`` (rates, 95% upper bounds, promises) in ``directory``.

    The figure has one horizontal row per constraint, so that 20 rows read as well as 2; a row
    not kept is labelled in red (``verification.json`` says why).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "verification.json").write_text(json.dumps(
        [{**asdict(r), "kept": r.kept, "reasons": r.reasons, "minimum_steps": r.minimum_steps} for r in reports],
        indent=2))
    n = len(reports)
    fig, ax = plt.subplots(figsize=(7.5, 1.4 + 0.32 * n))
    y = np.arange(n)[::-1]
    rates = np.array([r.rate for r in reports])
    err = np.array([max(r.upper_95 - r.rate, 0.0) for r in reports])
    ax.barh(y, rates, height=0.6, color="tab:blue", label="empirical rate")
    ax.errorbar(rates, y, xerr=[np.zeros(n), err], fmt="none", ecolor="k", capsize=3,
                label="Clopper-Pearson 95% upper")
    ax.scatter([r.promised for r in reports], y, marker="|", s=220, color="tab:red", label="promised 1 - eta",
               zorder=3)
    ax.set_yticks(y, [f"{r.name} ({r.kind})" + ("" if r.kept else "  NOT KEPT") for r in reports], fontsize=8)
    for label, r in zip(ax.get_yticklabels(), reports):
        label.set_color("black" if r.kept else "tab:red")
    ax.set_xlabel("violation rate")
    ax.set_xlim(0.0, max(1.15 * max(max(r.upper_95, r.promised) for r in reports), 1e-3))
    ax.set_ylim(-0.7, n - 0.3)
    ax.set_title(title or f"{reports[0].steps} steps", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path = directory / "verification.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
