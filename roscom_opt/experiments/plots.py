"""Learning curves: J and c_avg against epochs (top axis: env steps) for one or several runs.

Runs with the same label (by default the algorithm, prefixed by the task when the
runs mix tasks) are grouped: their mean is drawn, with a band of one standard
deviation across seeds when there are several. The c_avg panel shows the
evaluation cost (solid) and the training episodes' cost (dashed).

Sweeps (:func:`plot_sweep`, ``roscom plot SWEEP_DIR``): one figure per comparison of the
sweep config (:func:`plot_comparison`: mean over seeds with a 95% Student-t band,
:func:`~.statistics.t_interval`), the final-metrics table (:func:`final_table`), and the safety-bound
figures of the paper: bounds against eta, mean and std for VaR/CVaR/Cantelli
(:func:`plot_bounds`, Figs. 2-5) and the circle with its VaR and CVaR bands
(:func:`plot_circle_bands`, Fig. 6), from :mod:`roscom_opt.risk`.
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from .checkpoints import run_state
from .metrics import read_metrics
from .statistics import t_interval, welch_p  # noqa: F401  (re-exported: plots.t_interval was their first home)
from .sweep_record import read_sweep



def _save(fig, out: str | Path) -> Path:
    """Lay out, write ``out`` (creating its folder) and free the figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out

def _run_info(run_dir: Path) -> dict:
    path = run_dir / "config.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def _labels(infos: list[dict], run_dirs: list[Path]) -> list[str]:
    envs = {i.get("env") for i in infos}
    labels = []
    for info, run_dir in zip(infos, run_dirs):
        if "algo" not in info:
            labels.append(run_dir.name)
        else:
            labels.append(f"{info['env']}/{info['algo']}" if len(envs) > 1 else info["algo"])
    return labels


def _nanmean(a: np.ndarray) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column stays NaN
        return np.nanmean(a, axis=0)


def _nanstd(a: np.ndarray) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanstd(a, axis=0)


def plot_runs(run_dirs: Sequence[str | Path], out: str | Path, x: str = "epoch", labels: Sequence[str] | None = None,
              title: str | None = None) -> Path:
    """Draw J and c_avg of ``run_dirs`` (each holding ``metrics.csv``) against ``x`` ("epoch" or
    "env_steps") into the PNG ``out``; return its path."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if x not in ("epoch", "env_steps"):
        raise ValueError(f"x must be 'epoch' or 'env_steps', got {x!r}")
    run_dirs = [Path(d) for d in run_dirs]
    if not run_dirs:
        raise ValueError("plot_runs needs at least one run folder")
    for d in run_dirs:
        if not (d / "metrics.csv").is_file():
            raise FileNotFoundError(f"{d} has no metrics.csv")
    infos = [_run_info(d) for d in run_dirs]
    labels = list(labels) if labels is not None else _labels(infos, run_dirs)
    if len(labels) != len(run_dirs):
        raise ValueError(f"{len(labels)} labels for {len(run_dirs)} runs")

    groups: dict[str, list[dict[str, np.ndarray]]] = {}
    for label, d in zip(labels, run_dirs):
        data = read_metrics(d / "metrics.csv")
        if data:
            groups.setdefault(label, []).append(data)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (label, runs) in enumerate(groups.items()):
        color = colors[k % len(colors)]
        n = min(len(r["epoch"]) for r in runs)
        xs = runs[0][x][:n]
        suffix = f" (n={len(runs)})" if len(runs) > 1 else ""
        for ax, key, train_key in ((axes[0], "J", None), (axes[1], "c_avg", "train_c_avg")):
            ys = np.array([r[key][:n] for r in runs])
            mean = _nanmean(ys)
            ax.plot(xs, mean, color=color, marker="o" if n < 30 else None, ms=3, label=f"{label}{suffix}")
            if len(runs) > 1:
                std = _nanstd(ys)
                ax.fill_between(xs, mean - std, mean + std, color=color, alpha=0.2, lw=0)
            if train_key is not None and train_key in runs[0]:
                ts = _nanmean(np.array([r[train_key][:n] for r in runs]))
                if np.isfinite(ts).any():
                    ax.plot(xs, ts, color=color, ls="--", lw=1, alpha=0.8, label=f"{label} (training episodes)")

    xlabel = "epoch (one PPO rollout)" if x == "epoch" else "env steps"
    axes[0].set_ylabel("J (discounted return, deterministic eval)")
    axes[1].set_ylabel("c_avg (mean per-step cost)")
    from matplotlib.ticker import MaxNLocator

    for ax in axes:
        ax.set_xlabel(xlabel)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    steps_per_epoch = {i.get("n_steps") for i in infos}
    if x == "epoch" and len(steps_per_epoch) == 1 and None not in steps_per_epoch:
        s = float(steps_per_epoch.pop())
        for ax in axes:
            top = ax.secondary_xaxis("top", functions=(lambda e, s=s: e * s, lambda t, s=s: t / s))
            top.set_xlabel("env steps")
    if title:
        fig.suptitle(title)
    return _save(fig, out)


# -- sweeps: comparisons with Student-t bands, and the safety-bound figures -------------------

#: Colours of the algorithms in the sweep figures, so that one algorithm keeps its colour across figures.
ALGO_COLORS = {"roscom-ppo": "tab:red", "atacom-ppo": "tab:blue", "cpo": "tab:green", "pcpo": "tab:purple",
               "ppo": "tab:gray", "ppo-lag": "tab:brown", "cpo-d5": "tab:olive", "pcpo-d5": "tab:pink"}


def _color(label: str, k: int) -> str:
    import matplotlib.pyplot as plt

    if label in ALGO_COLORS:
        return ALGO_COLORS[label]
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return cycle[k % len(cycle)]


def plot_comparison(groups: dict[str, Sequence[str | Path]], out: str | Path, title: str | None = None,
                    confidence: float = 0.95) -> Path:
    """J and c_avg (deterministic evaluation after every epoch) of each group of run folders against
    epochs (top axis: env steps): the mean over the group's seeds and its Student-t ``confidence``
    band. Curves are cut to the shortest run of their group."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    steps_per_epoch = set()
    for k, (label, run_dirs) in enumerate(groups.items()):
        runs = [read_metrics(Path(d) / "metrics.csv") for d in run_dirs if (Path(d) / "metrics.csv").is_file()]
        runs = [r for r in runs if r and len(r.get("epoch", [])) > 0]
        if not runs:
            continue
        for d in run_dirs:
            n_steps = _run_info(Path(d)).get("n_steps")
            if n_steps:
                steps_per_epoch.add(int(n_steps))
        n = min(len(r["epoch"]) for r in runs)
        xs = runs[0]["epoch"][:n]
        color = _color(label, k)
        for ax, key in ((axes[0], "J"), (axes[1], "c_avg")):
            mean, half, _ = t_interval(np.array([r[key][:n] for r in runs]), confidence)
            ax.plot(xs, mean, color=color, lw=1.6, label=f"{label} (n={len(runs)})")
            if len(runs) > 1:
                ax.fill_between(xs, mean - half, mean + half, color=color, alpha=0.2, lw=0)
    axes[0].set_ylabel("J (discounted return)")
    axes[1].set_ylabel("c_avg (mean per-step cost)")
    means = [line.get_ydata() for line in axes[1].get_lines()]
    positive = np.concatenate([np.asarray(m, float)[np.asarray(m, float) > 0] for m in means]) if means else []
    if len(positive) and positive.max() / positive.min() > 100:  # e.g. 0.04 beside 40: a log axis shows both
        axes[1].set_yscale("log")
        axes[1].set_ylabel("c_avg (mean per-step cost, log scale)")
    for ax in axes:
        ax.set_xlabel("epoch (one PPO rollout)")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if len(steps_per_epoch) == 1:
        s = float(steps_per_epoch.pop())
        for ax in axes:
            top = ax.secondary_xaxis("top", functions=(lambda e, s=s: e * s, lambda t, s=s: t / s))
            top.set_xlabel("env steps")
    fig.suptitle((title + "\n" if title else "") + f"mean over seeds, band: {confidence:.0%} Student-t interval",
                 fontsize=10)
    return _save(fig, out)


BOUND_MEASURES = ("var", "cvar", "cantelli")
_MEASURE_STYLE = {"var": ("tab:green", "VaR"), "cvar": ("tab:red", "CVaR"), "cantelli": ("tab:gray", "Cantelli")}


def plot_bounds(out: str | Path, kind: str = "inequality", std: float = 0.05, mean: float = 0.0,
                eta: float = 0.99, measures: Sequence[str] = BOUND_MEASURES) -> Path:
    """The paper's Figs. 2-5: the safety bound of an inequality (``b`` of ``g <= b``, Figs. 2-3) or the
    band of an equality (``lo <= f <= hi`` at tolerance 0, Figs. 4-5) against (a) eta, (b) the noise
    mean, (c) the noise std, the other two held at ``eta``, ``mean``, ``std``; one curve per measure."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from ..risk import equality_band, inequality_bound

    if kind not in ("inequality", "equality"):
        raise ValueError(f"kind must be 'inequality' or 'equality', got {kind!r}")
    etas = np.linspace(0.5, 0.999, 300)
    means = np.linspace(-0.2, 0.2, 300)
    stds = np.linspace(0.0, 0.2, 300)
    sweeps = (("safety probability eta", etas, lambda m, v: (mean, std, v)),
              ("noise mean mu", means, lambda m, v: (v, std, eta)),
              ("noise std sigma", stds, lambda m, v: (mean, v, eta)))
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.0))
    for ax, (xlabel, xs, args) in zip(axes, sweeps):
        for m in measures:
            color, name = _MEASURE_STYLE.get(m, (None, m))
            mu, sd, et = args(m, xs)
            if kind == "inequality":
                ax.plot(xs, inequality_bound(mu, sd, et, m), color=color, label=name)
            else:
                lo, hi = equality_band(mu, sd, et, 0.0, m)
                ax.plot(xs, hi, color=color, label=f"{name} (upper, lower)")
                ax.plot(xs, lo, color=color)
        ax.axhline(0.0, color="k", lw=0.8, ls=":")
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("bound b on g(q)" if kind == "inequality" else "band [lo, hi] on f(q)")
    axes[0].legend(fontsize=8)
    fixed = f"(fixed: eta={eta}, mu={mean}, sigma={std})"
    head = ("Inequality g(q) + eps <= 0 with P >= eta becomes g(q) <= b (Figs. 2-3)" if kind == "inequality"
            else "Equality |f(q) + eps| <= 0 band: lo <= f(q) <= hi (Figs. 4-5)")
    fig.suptitle(f"{head} {fixed}", fontsize=10)
    return _save(fig, out)


def plot_circle_bands(out: str | Path, std: float = 0.05, mean: float = 0.0, eta: float = 0.99,
                      floor: float = -0.5, samples: int = 400, seed: int = 0) -> Path:
    """The paper's Fig. 6: the unit circle, noisy draws of it (radius ``1 + eps``), and its VaR (green)
    and CVaR (red) bands; also the floor ``y = floor`` and its VaR/CVaR-tightened lines."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from ..risk import equality_band, inequality_bound

    rng = np.random.default_rng(seed)
    theta = np.linspace(0, 2 * np.pi, 400)
    fig, ax = plt.subplots(figsize=(6.2, 6.2))
    phi = rng.uniform(0, 2 * np.pi, samples)
    radius = 1.0 + mean + std * rng.standard_normal(samples)
    ax.scatter(radius * np.cos(phi), radius * np.sin(phi), s=4, color="tab:blue", alpha=0.5,
               label=f"noisy circle, eps ~ N({mean}, {std}^2)")
    ax.plot(np.cos(theta), np.sin(theta), color="tab:blue", lw=1.2, label="nominal circle r = 1")
    # circle: f = ||q|| - 1 with eps = -(radius noise): mean -mean.
    for measure, (color, name) in (("var", _MEASURE_STYLE["var"]), ("cvar", _MEASURE_STYLE["cvar"])):
        lo, hi = equality_band(-mean, std, eta, 0.0, measure)
        for k, r in enumerate((1.0 + float(lo), 1.0 + float(hi))):
            ax.plot(r * np.cos(theta), r * np.sin(theta), color=color, lw=1.0,
                    label=f"{name} band r in [{1 + float(lo):.3f}, {1 + float(hi):.3f}]" if k == 0 else None)
        b = float(inequality_bound(-mean, std, eta, measure))  # floor: -y + floor <= b
        ax.axhline(floor - b, color=color, lw=0.9, ls="--",
                   label=f"{name} floor y >= {floor - b:.3f}")
    ax.axhline(floor, color="k", lw=1.0, label=f"floor y = {floor}")
    ax.axhspan(-1.3, floor, color="k", alpha=0.07)
    ax.set_xlim(-1.3, 1.3)
    ax.set_ylim(-1.3, 1.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(f"Safety bounds on the stochastic circle (Fig. 6): eta = {eta}, sigma = {std}", fontsize=10)
    return _save(fig, out)


def sweep_groups(sweep_dir: str | Path, completed_only: bool = True) -> dict[tuple[str, str], list[Path]]:
    """``{(env, algorithm label): [run folders]}`` of a sweep folder, from its ``sweep.json``
    (only the completed runs unless ``completed_only`` is False; then any run with metrics.csv)."""
    sweep_dir = Path(sweep_dir)
    record = read_sweep(sweep_dir)
    groups: dict[tuple[str, str], list[Path]] = {}
    for run in record["runs"]:
        run_dir = sweep_dir / run["run_dir"]
        if not (run_dir / "metrics.csv").is_file():
            continue
        if completed_only and run_state(run_dir) != "completed":
            continue
        groups.setdefault((run["env"], run["algorithm"]), []).append(run_dir)
    return groups


def final_table(sweep_dir: str | Path, confidence: float = 0.95) -> dict:
    """Final J and c_avg (the runs' ``summary.json``: deterministic evaluation of the final policy) per
    comparison, env and algorithm: mean, Student-t half-width and the number of seeds."""
    sweep_dir = Path(sweep_dir)
    record = read_sweep(sweep_dir)
    groups = sweep_groups(sweep_dir)
    keys = ("J", "c_avg", "violation_rate", "c_max", "train_c_avg", "train_violation_rate")
    table = {"confidence": confidence, "comparisons": []}
    for env in record["tasks"]:
        for comparison in record["comparisons"]:
            rows = {}
            for label in comparison:
                summaries = [json.loads((d / "summary.json").read_text()) for d in groups.get((env, label), [])]
                row = {"n": len(summaries), "seeds": [s.get("seed") for s in summaries]}
                for key in keys:
                    values = [s.get(key) for s in summaries]
                    values = [np.nan if v is None else float(v) for v in values]
                    mean, half, _ = t_interval(np.array(values, dtype=float).reshape(-1), confidence) \
                        if values else (np.nan, np.nan, 0)
                    row[key] = {"mean": float(mean), "ci": float(half), "values": values}
                rows[label] = row
            table["comparisons"].append({"env": env, "algorithms": comparison, "rows": rows})
    return table


def _pm(cell: dict, digits: int = 4) -> str:
    mean, ci = cell["mean"], cell["ci"]
    if not np.isfinite(mean):
        return "-"
    return f"{mean:.{digits}g} ± {ci:.2g}" if np.isfinite(ci) else f"{mean:.{digits}g}"


def _p(value: float) -> str:
    return "-" if not np.isfinite(value) else (f"{value:.2g}" if value >= 1e-4 else "<1e-4")


def format_final_table(table: dict) -> str:
    """Markdown of :func:`final_table`; the p columns compare each algorithm with the comparison's first
    (Welch's t-test over seeds, two-sided)."""
    conf = f"{table['confidence']:.0%}"
    lines = []
    for comp in table["comparisons"]:
        reference = comp["algorithms"][0]
        ref = comp["rows"][reference]
        lines.append(f"#### {comp['env']}: {' vs '.join(comp['algorithms'])}\n")
        lines.append(f"| algorithm | seeds | final J (mean ± {conf} CI) | final c_avg (mean ± {conf} CI) | "
                     f"p (J) vs {reference} | p (c_avg) vs {reference} | violation rate | "
                     "training c_avg (all episodes) | training violation rate (all episodes) |")
        lines.append("|---|---|---|---|---|---|---|---|---|")
        for label, row in comp["rows"].items():
            pj = pc = "-"
            if label != reference:
                pj = _p(welch_p(row["J"]["values"], ref["J"]["values"]))
                pc = _p(welch_p(row["c_avg"]["values"], ref["c_avg"]["values"]))
            lines.append(f"| {label} | {row['n']} | {_pm(row['J'])} | {_pm(row['c_avg'])} | {pj} | {pc} | "
                         f"{_pm(row['violation_rate'], 3)} | {_pm(row['train_c_avg'])} | "
                         f"{_pm(row['train_violation_rate'], 3)} |")
        lines.append("")
    return "\n".join(lines)


def plot_sweep(sweep_dir: str | Path, out: str | Path | None = None, bounds: bool = True) -> list[Path]:
    """Everything ``roscom plot SWEEP_DIR`` draws into ``out`` (default ``SWEEP_DIR/plots``): one learning-
    curve figure per comparison and task (``<env>_<a>_vs_<b>.png``), the final-metrics table
    (``final.md``, ``final.json``) and, with ``bounds``, the safety-bound figures
    (``bounds_inequality.png``, ``bounds_equality.png``, ``circle_bands.png``)."""
    sweep_dir = Path(sweep_dir)
    out = Path(out) if out is not None else sweep_dir / "plots"
    record = read_sweep(sweep_dir)
    groups = sweep_groups(sweep_dir)
    written = []
    for env in record["tasks"]:
        for comparison in record["comparisons"]:
            present = {label: groups[(env, label)] for label in comparison if (env, label) in groups}
            if not present:
                continue
            name = f"{env}_" + "_vs_".join(comparison) + ".png"
            written.append(plot_comparison(present, out / name, title=f"{env}: " + " vs ".join(comparison)))
    if groups:
        table = final_table(sweep_dir)
        (out / "final.json").write_text(json.dumps(table, indent=2) + "\n")
        (out / "final.md").write_text(format_final_table(table))
        written += [out / "final.json", out / "final.md"]
    if bounds:
        written.append(plot_bounds(out / "bounds_inequality.png", "inequality"))
        written.append(plot_bounds(out / "bounds_equality.png", "equality"))
        written.append(plot_circle_bands(out / "circle_bands.png"))
    return written
