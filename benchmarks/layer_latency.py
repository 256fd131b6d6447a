"""Per-step latency of SafetyLayer.command on the circle and on a 7-joint arm.

Prints median and p99 in microseconds and writes them as JSON. The arm is a
generated 7-joint serial chain with 15 constraint rows (a height band, x/y
bounds, two links above a surface, and joint limits), the size of the
air-hockey task.

    python benchmarks/layer_latency.py [--steps N] [--out results/layer_latency.json]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import casadi as ca
import numpy as np

import roscom_opt as ro


def circle_manifold():
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_equality("circle", ca.sqrt(ca.sumsqr(q)) - 1.0, noise=ro.Gaussian(0.0, 0.05))
    cs.add_inequality("floor", -q[1] - 0.5, noise=ro.Gaussian(0.0, 0.05))
    return cs.tighten(0.99, "cvar"), np.array([-1.0, 0.0])


def arm_manifold(n_joints: int = 7):
    """A spatial serial chain (alternating z/y axes, 0.2 m links) with the air-hockey constraint rows."""
    q = ca.SX.sym("q", n_joints)
    p = ca.SX.sym("p", 1)  # table height
    T = ca.SX.eye(4)
    frames = []
    for i in range(n_joints):
        c, s = ca.cos(q[i]), ca.sin(q[i])
        R = ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1)) if i % 2 == 0 else \
            ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
        step = ca.vertcat(ca.horzcat(R, ca.vertcat(0, 0, 0.2)), ca.horzcat(0, 0, 0, 1))
        T = T @ step
        frames.append(T[:3, 3])
    tip = frames[-1]
    cs = ro.ConstraintSet(q, p=p)
    table = ro.Gaussian(0.0, 0.002)
    cs.add_equality("height", tip[2] - p[0] - 0.01, noise=table, tolerance=0.0075)
    cs.add_inequality("x_low", -tip[0] - 0.5)
    cs.add_inequality("x_high", tip[0] - 0.9)
    cs.add_inequality("y_low", -tip[1] - 0.45)
    cs.add_inequality("y_high", tip[1] - 0.45)
    cs.add_inequality("elbow", p[0] + 0.05 - frames[3][2], noise=table)
    cs.add_inequality("wrist", p[0] + 0.05 - frames[5][2], noise=table)
    for i in range(n_joints):
        cs.add_inequality(f"joint{i}", (q[i] / 2.9) ** 2 - 1.0)
    m = cs.tighten(0.99, "cvar")
    q0 = _start(m, n_joints)
    return m, q0


def _start(m, n):
    """A configuration inside every tightened constraint, found once by a small optimisation."""
    from scipy.optimize import minimize
    fn = m.functions["constraint_rows"]
    def violation(qv):
        rows = np.array(fn(qv, [], [0.0], m.offsets)).ravel()
        return np.sum(np.maximum(rows + 1e-3, 0.0) ** 2)
    rng = np.random.default_rng(0)
    best = None
    for _ in range(20):
        res = minimize(violation, rng.uniform(-1.5, 1.5, n), method="BFGS")
        if best is None or res.fun < best.fun:
            best = res
        if res.fun < 1e-12:
            break
    return best.x


def measure(layer, q0, p, steps):
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (steps, layer.action_dim))
    q = q0.copy()
    layer.reset(q, None, None, p)
    times = np.empty(steps)
    clock = time.perf_counter_ns
    for i in range(steps):
        t0 = clock()
        u = layer.command(actions[i], q, None, None, None, p)
        times[i] = clock() - t0
        q += layer.dt * u
    return times / 1e3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    results = {}
    circle, qc = circle_manifold()
    arm, qa = arm_manifold()
    for name, m, q0, p in (("circle", circle, qc, None), ("arm7", arm, qa, np.array([0.0]))):
        for mode in ("nullspace", "qp"):
            layer = ro.SafetyLayer(m, 0.01, mode=mode, velocity_limit=1.5)
            t = measure(layer, q0, p, args.steps if mode == "nullspace" else args.steps // 4)
            key = f"{name}/{mode}"
            results[key] = {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
                            "rows": m.n_rows, "joints": m.nq, "compiled": layer.compiled,
                            "basis_resets": layer.diagnostics["basis_resets"]}
            print(f"{key:16s} rows={m.n_rows:2d} median {results[key]['median_us']:7.1f} us  "
                  f"p99 {results[key]['p99_us']:7.1f} us  compiled={layer.compiled}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
