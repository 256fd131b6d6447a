"""How far the discrete map's command moves after each chord iteration (``discrete.CHORD_ITERATIONS``).

For each system of ``qp_anchor.py``, a compiled velocity-level layer with the library's
``CHORD_ITERATIONS`` steps a random-action trajectory; layers built with 1 to ``CHORD_ITERATIONS - 1``
iterations (in this process only) then command the same actions at the same states. The table gives
the median and largest ``max |u_k - u|`` over the steps: where a count's difference is at the level of
the counts above it, its later iterations only move round-off on that trajectory. The air-hockey arm's
boundary policy needs all five (``discrete.CHORD_ITERATIONS``'s comment); these are random actions.

    python benchmarks/chord_iterations.py [--systems kuka64,minitaur40,7x35] [--steps 500] [--out ...]
"""
from __future__ import annotations

import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import roscom_opt as ro  # noqa: E402
from _common import RESULTS, parser, write_json  # noqa: E402
from qp_anchor import DT, V_MAX, build  # noqa: E402
from roscom_opt import discrete, manifold  # noqa: E402

SYSTEMS = "kuka64,minitaur40,7x35"


def commands(name: str, iterations: int, actions, states) -> np.ndarray:
    """The commands of a layer built with ``iterations`` chord steps; ``states`` None: its own trajectory."""
    kept, defaults = manifold.CHORD_ITERATIONS, discrete.chord_command.__defaults__
    manifold.CHORD_ITERATIONS = iterations  # the build key holds it: a build of its own
    discrete.chord_command.__defaults__ = (iterations,) + defaults[1:]
    try:
        m, q0 = build(name)
        layer = ro.SafetyLayer(m, dt=DT, velocity_limit=V_MAX, compiled=True)
    finally:
        manifold.CHORD_ITERATIONS, discrete.chord_command.__defaults__ = kept, defaults
    layer.reset(q0)
    q, out = q0.copy(), []
    for i, alpha in enumerate(actions):
        out.append(layer.command(alpha, q if states is None else states[i]))
        q = q + DT * out[-1]
    return np.array(out)


def main(argv=None):
    ap = parser(__doc__, 500)
    ap.add_argument("--systems", default=SYSTEMS, help=f"comma-separated (default {SYSTEMS})")
    args = ap.parse_args(argv)
    systems = ["7x35"] if args.quick else args.systems.split(",")
    steps = 50 if args.quick else args.steps
    full = discrete.CHORD_ITERATIONS
    warnings.simplefilter("ignore", ro.errors.PlantMismatchWarning)  # the others follow the reference's states
    print(f"{'system':10s} {'iterations':>10s} {'median max|du|':>15s} {'largest':>10s}   (against {full} iterations)")
    results = {}
    for name in systems:
        m, q0 = build(name)
        rng = np.random.default_rng(0)
        actions = rng.uniform(-1, 1, (steps, m.tangent_dim))
        reference = commands(name, full, actions, None)
        states = np.cumsum(np.vstack([q0, DT * reference[:-1]]), axis=0)
        results[name] = {}
        for k in range(1, full):
            difference = np.abs(commands(name, k, actions, states) - reference).max(axis=1)
            results[name][k] = {"median": float(np.median(difference)), "max": float(difference.max())}
            print(f"{name:10s} {k:10d} {np.median(difference):15.2e} {difference.max():10.2e}", flush=True)
    write_json("chord_iterations", {"reference_iterations": full, "steps": steps, "systems": results},
               args.out or RESULTS / "chord_iterations.json", argv)


if __name__ == "__main__":
    main()
