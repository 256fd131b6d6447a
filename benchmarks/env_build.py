"""Building a wrapped env, the first time in a process and again: what the per-process cache of built maps saves.

A wrapped env's build is the env's own construction, then the layer's: the manifold's Functions
(CasADi), the C step's sources and their library (compiled once into ``ROSCOM_CACHE_DIR``, then loaded).
The second instance of the same system reuses the first one's Functions and library. Per system:

- ``env_s``: the bare env (``gym.make``, a URDF, the constraint set), each time;
- ``layer_first_s``, ``layer_second_s``: ``make_safe_env`` on it, the first and the second time;
- ``layer_first_cpu_s``: the first build's CPU seconds, this process's (CasADi, code generation) and
  ``compiler_cpu_s``, its children's (the C compiler: ``resource.getrusage(RUSAGE_CHILDREN)``, user +
  system); wall time moves with the machine's load, CPU time much less;
- ``form``, ``rows``, ``unrolled_size``: the map form ``map_form="auto"`` chose for the layer's manifold,
  and the size it chose by (``manifold.unrolled_size``, against ``manifold.AUTO_UNROLLED_MAX``);
- ``--cold``: ``ROSCOM_CACHE_DIR`` (``codegen.cache_dir``) is a fresh temporary folder, so the first build
  compiles the library whatever an earlier run left in the user's cache;
- the systems: the built-in circle and air hockey, and the two examples of ``ro.adapt`` where their
  envs are installed (the ``envs`` extra).

    python benchmarks/env_build.py [--repeats 3] [--cold] [--systems panda_gym_reach,...] [--quick]
"""
from __future__ import annotations

import os
import resource
import runpy
import shutil
import sys
import tempfile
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

    from roscom_opt.manifold import unrolled_size

    env_s, layer_s, cpu_s, compiler_s = [], [], [], []
    for _ in range(1 + repeats):
        start = time.perf_counter()
        env = make()
        built = time.perf_counter()
        cpu0, children0 = time.process_time(), resource.getrusage(resource.RUSAGE_CHILDREN)
        safe = ro.make_safe_env(env)
        safe.reset(seed=0)
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        env_s.append(built - start)
        layer_s.append(time.perf_counter() - built)
        cpu_s.append(time.process_time() - cpu0)
        compiler_s.append(children.ru_utime + children.ru_stime - children0.ru_utime - children0.ru_stime)
        m = safe.layer.manifold
        safe.close()
    return {"env_s": float(np.median(env_s)), "layer_first_s": layer_s[0],
            "layer_second_s": float(np.median(layer_s[1:])), "repeats": repeats,
            "layer_first_cpu_s": cpu_s[0], "compiler_cpu_s": compiler_s[0], "form": m.resolved_map_form,
            "rows": m.n_rows, "joints": m.nq, "unrolled_size": unrolled_size(m.n_rows, m.nz, m.tangent_dim)}


def main(argv=None):
    ap = parser(__doc__, 0)
    ap.add_argument("--repeats", type=int, default=3, help="instances after the first (default 3), median")
    ap.add_argument("--cold", action="store_true", help="compile into a fresh ROSCOM_CACHE_DIR")
    ap.add_argument("--systems", default=None, help="comma-separated subset of the systems found")
    args = ap.parse_args(argv)
    repeats = 1 if args.quick else args.repeats
    found = systems(args.quick)
    if args.systems:
        wanted = args.systems.split(",")
        unknown = sorted(set(wanted) - set(found))
        if unknown:
            raise SystemExit(f"--systems: {unknown} not among the systems found here: {sorted(found)}")
        found = {k: found[k] for k in wanted}
    cache = tempfile.mkdtemp(prefix="roscom_cold_cache_") if args.cold else None
    if cache:
        os.environ["ROSCOM_CACHE_DIR"] = cache  # codegen.cache_dir reads it at every compile
    results = {}
    try:
        for name, make in found.items():
            r = results[name] = {**build(make, repeats), "cold_cache": bool(cache)}
            print(f"{name:18s} layer: first {r['layer_first_s']:7.3f} s (CPU {r['layer_first_cpu_s']:6.2f} s here, "
                  f"{r['compiler_cpu_s']:6.2f} s compiler), again {r['layer_second_s']:6.3f} s (median of {repeats}); "
                  f"the env itself {r['env_s']:6.3f} s; {r['joints']} joints x {r['rows']} rows, form {r['form']} "
                  f"(unrolled_size {r['unrolled_size']})")
    finally:
        if cache:
            shutil.rmtree(cache, ignore_errors=True)
    write_json("env_build", results, args.out, argv)
    return results


if __name__ == "__main__":
    main()
