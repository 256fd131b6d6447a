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
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.stats import beta

from .errors import InvalidParameterError
from .plant_task import DECLARED, PlantTask
from .system_file import System
from .wrappers import SafeActionWrapper


NOMINAL_TOLERANCE = 1e-9  # a noise-free row this close past its bound is on it (round-off)


def clopper_pearson_upper(violations: int, steps: int, confidence: float = 0.95) -> float:
    """One-sided exact upper confidence bound on a binomial rate."""
    if violations >= steps:
        return 1.0
    return float(beta.ppf(confidence, violations + 1, steps - violations))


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

    @property
    def kept(self) -> bool:
        """The promise is met with 95% confidence."""
        return self.upper_95 <= self.promised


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


def verify(env: SafeActionWrapper, policy="random", steps: int = 100_000, seed: int = 0) -> list[ConstraintReport]:
    """Run ``steps`` steps and report every constraint of the layer's manifold."""
    if not isinstance(env, SafeActionWrapper):
        raise InvalidParameterError("verify needs a SafeActionWrapper (see make_safe_env)")
    if int(steps) < 1:
        raise InvalidParameterError(f"steps must be >= 1, got {steps!r}")
    m = env.layer.manifold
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
    rows_fn = m.functions["constraint_rows"]
    p_key = "p_measured" if getattr(env, "parameters", "nominal") == "measured" else "p_nominal"
    obs, _ = env.reset(seed=seed)
    for _ in range(int(steps)):
        obs, _, terminated, truncated, info = env.step(act(obs))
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
                if nominal > NOMINAL_TOLERANCE:
                    nominal_counts[name] += 1
                    nominal_worst[name] = max(nominal_worst[name], nominal)
        if terminated or truncated:
            obs, _ = env.reset()
    n = int(steps)
    return [ConstraintReport(name, kind, n, int(counts[name]), counts[name] / n,
                             clopper_pearson_upper(int(counts[name]), n), 1.0 - m.eta[name], worst[name],
                             nominal_counts[name], nominal_worst[name])
            for name, (kind, _) in limits.items()]


def verify_system(system: System, policy="boundary", steps: int = 100_000, seed: int = 0,
                  noise_law: str = DECLARED, max_episode_steps: int = 1000, **layer_overrides) -> list[ConstraintReport]:
    """Certify a user's system (:func:`~roscom_opt.system_file.load_system`) behind its safety layer.

    The task is :class:`~roscom_opt.plant_task.PlantTask`: the system file's plant
    (the exact integrator by default) and true noise drawn from the declared
    models, or from ``noise_law`` with their moments. ``layer_overrides`` replace
    the file's ``layer_options`` (``mode="qp"``, ``discretisation="euler"``, ``K_c``).
    """
    task = PlantTask(system, noise_law=noise_law, max_episode_steps=max_episode_steps)
    env = SafeActionWrapper(task, system.layer(**layer_overrides))
    return verify(env, policy=policy, steps=steps, seed=seed)


def write_report(reports: list[ConstraintReport], directory, title: str = "") -> Path:
    """``verification.json`` and ``verification.png`` (rates, 95% upper bounds, promises) in ``directory``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "verification.json").write_text(
        json.dumps([{**asdict(r), "kept": r.kept} for r in reports], indent=2))
    fig, ax = plt.subplots(figsize=(1.6 + 1.2 * len(reports), 3.2))
    x = np.arange(len(reports))
    rates = [r.rate for r in reports]
    err = [max(r.upper_95 - r.rate, 0.0) for r in reports]
    ax.bar(x, rates, color="tab:blue", label="empirical rate")
    ax.errorbar(x, rates, yerr=[np.zeros(len(reports)), err], fmt="none", ecolor="k", capsize=4,
                label="Clopper-Pearson 95% upper")
    ax.scatter(x, [r.promised for r in reports], marker="_", s=600, color="tab:red", label="promised 1 - eta",
               zorder=3)
    ax.set_xticks(x, [f"{r.name}\n({r.kind})" for r in reports])
    ax.set_ylabel("violation rate")
    ax.set_title(title or f"{reports[0].steps} steps")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = directory / "verification.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
