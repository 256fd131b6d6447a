"""How far the tip line of examples/three_link_line.py drifts when the joint velocity limit binds.

    python scripts/velocity_rows.py            # smooth and random actions, 20 and 200 rad/s^2, both paths

The planar 3-link arm (links 0.5 m) holds its tip on a line (an equality, 1 cm noise), its elbow above
a floor and its wrist left of a wall, with a 2 rad/s joint velocity limit, under the exact plant (the
zero-order hold) for 3000 steps from rest; the velocity level's rows are the same arm's with the
velocity command. Columns: the line's worst drift, the inequalities' worst excess past their bounds,
the worst joint speed past the limit, the steps with a joint at its limit, basis resets, cascade restarts.
"""
from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

from roscom_opt.plant_task import integrate
from roscom_opt.system_file import load_system

ROOT = Path(__file__).resolve().parents[1]
SYSTEM = ROOT / "examples" / "three_link_line.py"
STEPS = 3000


def actions(kind: str, k: int, n: int, rng) -> np.ndarray:
    if kind == "random":
        return rng.uniform(-1.0, 1.0, n)
    return np.sin(0.02 * k * (1.0 + np.arange(n)))


def rollout(system, level: str, a_max: float, kind: str, compiled: bool, steps: int = STEPS, seed: int = 0) -> dict:
    """Worst line drift, worst inequality excess (past their bounds), worst |dq| past v_max; resets, limit steps."""
    layer = system.layer(level=level, acceleration_limit=a_max, compiled=compiled)
    m, dt, v_max = system.manifold, layer.dt, layer.velocity_limit
    rows = m.functions["constraint_rows"]
    eq = np.array([not row.has_slack for row in m.rows])
    q, dq = system.q0.copy(), np.zeros(m.nq)
    layer.reset(q, dq)
    rng = np.random.default_rng(seed)
    drift = excess = speeding = 0.0
    at_limit = 0
    for k in range(steps):
        u = layer.command(actions(kind, k, layer.action_dim, rng), q, dq)
        q, dq = integrate(level, q, dq, u, dt)
        e = np.asarray(rows(q, [], [], m.offsets)).ravel()
        drift = max(drift, float(np.max(np.abs(e[eq]))))
        excess = max(excess, float(np.max(e[~eq])))
        speeding = max(speeding, float(np.max(np.abs(dq) - v_max)))
        at_limit += bool(np.any(np.abs(dq) >= v_max - 1e-9))
    return {"drift": drift, "excess": excess, "speeding": speeding, "at_limit": at_limit,
            "resets": layer.diagnostics["basis_resets"], "restarts": layer.diagnostics.get("cascade_restarts", 0)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=STEPS)
    args = parser.parse_args(argv)
    system = load_system(SYSTEM)
    warnings.simplefilter("ignore", RuntimeWarning)  # cascade restarts are counted in the table
    print(f"{'level':<13}{'a_max':>6} {'actions':<9}{'path':<12}{'line drift':>11}{'ineq excess':>12}"
          f"{'|dq|-v_max':>11}{'at limit':>9}{'resets':>7}{'restarts':>9}")
    cases = [("velocity", 20.0, kind) for kind in ("sinusoid", "random")]
    cases += [("acceleration", a, kind) for a in (20.0, 200.0) for kind in ("sinusoid", "random")]
    for level, a_max, kind in cases:
        for compiled in (True, False):
            r = rollout(system, level, a_max, kind, compiled, args.steps)
            print(f"{level:<13}{a_max:>6g} {kind:<9}{'compiled' if compiled else 'interpreted':<12}"
                  f"{r['drift']:>11.2e}{r['excess']:>12.2e}{r['speeding']:>11.1e}{r['at_limit']:>9d}"
                  f"{r['resets']:>7d}{r['restarts']:>9d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
