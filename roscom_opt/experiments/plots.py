"""Learning curves: J and c_avg against epochs (top axis: env steps) for one or several runs.

Runs with the same label (by default the algorithm, prefixed by the task when the
runs mix tasks) are grouped: their mean is drawn, with a band of one standard
deviation across seeds when there are several. The c_avg panel shows the
evaluation cost (solid) and the training episodes' cost (dashed).
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from .metrics import read_metrics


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
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
