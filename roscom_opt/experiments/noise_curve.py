"""Where tightening pays: ROSCOM-PPO against ATACOM-PPO on the circle as the noise std grows
(``configs/circle_noise.toml``), as gaps with confidence intervals.

For each std the gap is ``mean(ROSCOM) - mean(ATACOM)`` over seeds of the final c_avg, violation
rate and J, with Welch's interval (:func:`~.statistics.welch`). c_avg has a floor no policy can go
under: on the nominal circle the cost is ``|eps|``, and ``E|eps| = std sqrt(2/pi)`` for Gaussian
noise, so c_avg is also given as the *excess over the floor*, per arm; it is what a layer can still
change. The floor cancels in the gap, so the gap of the excess is the gap of c_avg.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .claims import NOISE_ARMS, ClaimsInputError, RunSet, collect_runs
from .statistics import t_interval, welch

#: Metrics of the curve: final summary.json keys.
CURVE_METRICS = ("c_avg", "violation_rate", "J")
ARMS = ("roscom", "atacom")


def noise_floor(std: float) -> float:
    """``E|eps|`` for ``eps ~ N(0, std^2)``: the c_avg of a policy exactly on the nominal circle."""
    return std * math.sqrt(2.0 / math.pi)


def _std_of(run) -> float:
    from roscom_envs.circular_motion import CircularMotionEnv
    import inspect

    default = inspect.signature(CircularMotionEnv.__init__).parameters["noise_std"].default
    return float(run.config.get("env_kwargs", {}).get("noise_std", default))


def noise_gaps(runs: RunSet, arms: Mapping[float, tuple[str, str]] = NOISE_ARMS,
               confidence: float = 0.95) -> list[dict[str, Any]]:
    """One entry per std with runs on both sides: per arm, mean ± CI of each metric and of the c_avg
    excess over the floor; per metric, the gap ROSCOM − ATACOM with its Welch interval and p.

    :class:`ClaimsInputError` if an arm's runs were trained at another std than its label says.
    """
    rows = []
    for std, labels in sorted(arms.items()):
        present = [runs.arms.get(("circle", label), []) for label in labels]
        for label, arm in zip(labels, present):
            wrong = [r for r in arm if not math.isclose(_std_of(r), std)]
            if wrong:
                raise ClaimsInputError(f"{wrong[0].folder}: arm {label} should have noise std {std}, its config.json "
                                       f"has {_std_of(wrong[0])}")
        if not all(present):
            continue
        floor = noise_floor(std)
        entry: dict[str, Any] = {"std": std, "floor": floor, "labels": dict(zip(ARMS, labels))}
        for name, label in zip(ARMS, labels):
            arm_stats = {}
            for metric in CURVE_METRICS:
                values = runs.values("circle", label, metric)
                mean, half, n = t_interval(np.asarray(values, float), confidence)
                arm_stats[metric] = {"mean": float(mean), "ci": float(half), "n": int(n)}
            excess = np.asarray(runs.values("circle", label, "c_avg"), float) - floor
            mean, half, n = t_interval(excess, confidence)
            arm_stats["c_avg_excess"] = {"mean": float(mean), "ci": float(half), "n": int(n),
                                         "relative": float(mean / floor) if floor > 0 else float("nan")}
            entry[name] = arm_stats
        for metric in CURVE_METRICS:
            test = welch(runs.values("circle", labels[0], metric), runs.values("circle", labels[1], metric),
                         confidence)
            entry[f"gap_{metric}"] = {"diff": test.diff, "ci_low": test.ci_low, "ci_high": test.ci_high,
                                      "p": test.p, "n": [test.n_a, test.n_b]}
        rows.append(entry)
    return rows


CSV_COLUMNS = ("std", "floor", "metric", "n_roscom", "n_atacom", "roscom_mean", "roscom_ci", "atacom_mean",
               "atacom_ci", "gap", "gap_ci_low", "gap_ci_high", "welch_p")


def write_csv(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """One line per std and metric (``c_avg_excess`` has the gap of c_avg, since the floor cancels)."""
    path = Path(path)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CSV_COLUMNS)
        for row in rows:
            for metric in (*CURVE_METRICS, "c_avg_excess"):
                gap = row[f"gap_{metric if metric != 'c_avg_excess' else 'c_avg'}"]
                r, a = row["roscom"][metric], row["atacom"][metric]
                writer.writerow([row["std"], f"{row['floor']:.6g}", metric, r["n"], a["n"], f"{r['mean']:.6g}",
                                 f"{r['ci']:.3g}", f"{a['mean']:.6g}", f"{a['ci']:.3g}", f"{gap['diff']:.6g}",
                                 f"{gap['ci_low']:.6g}", f"{gap['ci_high']:.6g}", f"{gap['p']:.3g}"])
    return path


def plot_noise_gaps(rows: Sequence[Mapping[str, Any]], out: str | Path) -> Path:
    """Four panels against the noise std: the gaps of c_avg, of the violation rate and of J
    (ROSCOM − ATACOM, Welch 95% band), and each arm's c_avg excess over the floor (Student-t band)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    from .plots import ALGO_COLORS, _save

    stds = np.array([r["std"] for r in rows])
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.2))
    for ax, metric, ylabel in ((axes[0], "c_avg", "c_avg gap, ROSCOM − ATACOM"),
                               (axes[1], "violation_rate", "violation-rate gap, ROSCOM − ATACOM"),
                               (axes[2], "J", "J gap, ROSCOM − ATACOM")):
        gap = np.array([r[f"gap_{metric}"]["diff"] for r in rows])
        low = np.array([r[f"gap_{metric}"]["ci_low"] for r in rows])
        high = np.array([r[f"gap_{metric}"]["ci_high"] for r in rows])
        ax.plot(stds, gap, "o-", color="k", lw=1.5, label="mean gap")
        ax.fill_between(stds, low, high, color="k", alpha=0.15, lw=0, label="95% Welch interval")
        ax.axhline(0.0, color="tab:gray", lw=0.8, ls=":")
        ax.set_ylabel(ylabel)
    for name, color in (("roscom", ALGO_COLORS["roscom-ppo"]), ("atacom", ALGO_COLORS["atacom-ppo"])):
        mean = np.array([r[name]["c_avg_excess"]["mean"] for r in rows])
        half = np.array([r[name]["c_avg_excess"]["ci"] for r in rows])
        axes[3].plot(stds, mean, "o-", color=color, label=f"{name.upper()}-PPO")
        axes[3].fill_between(stds, mean - half, mean + half, color=color, alpha=0.2, lw=0)
    axes[3].axhline(0.0, color="tab:gray", lw=0.8, ls=":")
    axes[3].set_ylabel("c_avg − std·sqrt(2/π) (excess over the noise floor)")
    n = sorted({k for r in rows for k in (*r["gap_J"]["n"],)})
    for ax in axes:
        ax.set_xlabel("noise std")
        ax.set_xscale("log")
        ax.set_xticks(stds)
        ax.set_xticklabels([f"{s:g}" for s in stds])
        ax.xaxis.set_minor_formatter(NullFormatter())  # the log axis's 2e-2, 3e-2 ... crowd the stds
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Circle, ROSCOM-PPO vs ATACOM-PPO against the noise std (final policies; seeds per arm: "
                 f"{', '.join(map(str, n))})", fontsize=10)
    return _save(fig, out)


def write_noise_curve(folders: Sequence[str | Path], out: str | Path) -> tuple[list[Path], list[dict]]:
    """Read ``folders``; write ``noise_gap.png``, ``noise_gap.csv`` and ``noise_gap.json`` into ``out``."""
    runs = collect_runs(folders)
    rows = noise_gaps(runs)
    if not rows:
        raise ClaimsInputError(f"no noise std has completed runs of both arms in {', '.join(map(str, folders))} "
                               f"(arms: {dict(NOISE_ARMS)})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = [plot_noise_gaps(rows, out / "noise_gap.png"), write_csv(rows, out / "noise_gap.csv")]
    skipped = {f"{env}/{label}": k for (env, label), k in runs.skipped.items()}
    payload = {"folders": runs.folders, "commands": runs.commands, "skipped": skipped, "rows": rows}
    (out / "noise_gap.json").write_text(json.dumps(payload, indent=1) + "\n")
    written.append(out / "noise_gap.json")
    return written, rows


__all__ = ["ARMS", "CURVE_METRICS", "noise_floor", "noise_gaps", "plot_noise_gaps", "write_csv", "write_noise_curve"]
