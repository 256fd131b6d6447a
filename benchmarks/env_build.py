"""Building a wrapped env, the first time in a process and again: what the per-process cache of built maps saves.

A wrapped env's build is the env's own construction, then the layer's: the manifold's Functions
(CasADi), the C step's sources and their library (compiled once into ``ROSCOM_CACHE_DIR``, then loaded).
The second instance of the same system reuses the first one's Functions and library. Per system:

- ``env_s``: the bare env (``gym.make``, a URDF, the constraint set), each time;
- ``layer_first_s``, ``layer_second_s``: ``make_safe_env`` on it, the first and the second time;
- the systems: the built-in circle and air hockey, and the two examples of ``ro.adapt`` where their
  envs are installed (the ``envs`` extra).

    python benchmarks/env_build.py [--repeats 3] [--quick]
"""
from __future__ import annotations

import runpy
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

from _common import parser, write_json  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def systems(quick: bool) -> dict:
    """Name -> a function that makes the bare env (with the task interface)."""
    import roscom_envs  # noqa: F401  (registers the tasks)

    found = {"circle": lambda: gym.make("roscom/CircularMotion-v0")}
    if not quick:
        found["air_hockey"] = lambda: gym.make("roscom/AirHockeyHit-v0")
    for name, needs in (("panda_gym_reach", "panda_gym"), ("mujoco_reacher", "mujoco")):
        try:
            __import__(needs)
        except ImportError:
            print(f"{name}: skipped ({needs} is not installed: pip install 'roscom-opt[envs]')")
            continue
        found[name] = runpy.run_path(str(EXAMPLES / f"{name}.py"))["make_env"]
    return found


def build(make, repeats: int) -> dict:
    import roscom_opt as ro

    env_s, layer_s = [], []
    for _ in range(1 + repeats):
        start = time.perf_counter()
        env = make()
        built = time.perf_counter()
        safe = ro.make_safe_env(env)
        safe.reset(seed=0)
        env_s.append(built - start)
        layer_s.append(time.perf_counter() - built)
        safe.close()
    return {"env_s": float(np.median(env_s)), "layer_first_s": layer_s[0],
            "layer_second_s": float(np.median(layer_s[1:])), "repeats": repeats}


def main(argv=None):
    ap = parser(__doc__, 0)
    ap.add_argument("--repeats", type=int, default=3, help="instances after the first (default 3), median")
    args = ap.parse_args(argv)
    repeats = 1 if args.quick else args.repeats
    results = {}
    for name, make in systems(args.quick).items():
        r = results[name] = build(make, repeats)
        print(f"{name:18s} layer: first {r['layer_first_s']:7.3f} s, again {r['layer_second_s']:6.3f} s "
              f"(median of {repeats});  the env itself {r['env_s']:6.3f} s")
    write_json("env_build", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
