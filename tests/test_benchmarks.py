"""Smoke tests of the benchmark scripts: each runs at tiny sizes (``--quick``) and writes well-formed JSON.

No timing is asserted: the figures belong in BENCHMARKS.md, measured on purpose, not in CI.
"""
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks"


def _has_compiler():
    return any(shutil.which(c) for c in ([os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]))


def _run(script, tmp_path, *extra, timeout=300):
    out = tmp_path / f"{script}.json"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.setdefault("MPLBACKEND", "Agg")
    proc = subprocess.run([sys.executable, str(BENCH / f"{script}.py"), "--quick", "--out", str(out), *extra],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{script} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == script
    assert doc["command"].startswith(f"python benchmarks/{script}.py")
    assert "machine" in doc and "results" in doc
    return doc["results"], proc.stdout


def _finite_stats(s):
    for key in ("median_us", "p99_us"):
        assert isinstance(s[key], float) and s[key] > 0


def test_layer_latency(tmp_path):
    res, out = _run("layer_latency", tmp_path, "--levels", "velocity")
    for key in ("circle/velocity", "arm7/velocity", "air_hockey/velocity"):
        entry = res[key]
        for impl in ("layer", "layer_euler", "layer_interpreted", "reference", "layer_qp_osqp", "layer_qp_daqp",
                     "layer_alone", "reference_alone"):
            _finite_stats(entry["timing"][impl])
        assert entry["check"]["agree"], entry["check"]  # the reference-style step computes the Euler map's command
        assert entry["speedup_vs_reference"] > 0 and entry["discrete_over_euler"] > 0
        assert entry["instructions"]["discrete"] > entry["instructions"]["euler"] > 0
        assert "map trigger (compiled C)" in entry["breakdown_us"]
    assert "reference / layer" in out and "discrete / euler map" in out


@pytest.mark.skipif(not _has_compiler(), reason="no C compiler")
def test_c_latency(tmp_path):
    res, _ = _run("c_latency", tmp_path)
    circle = res["circle"]
    assert circle["make_seconds"] > 0  # the shipped Makefile builds the example
    (flags,) = circle["flags"]
    fns = circle["flags"][flags]["functions"]
    assert {"velocity_map", "acceleration_map", "manifold_jacobian"} <= set(fns)
    for r in fns.values():
        assert r["max_output_error"] < 1e-9  # the C outputs match the Python Function
        assert r["per_call_ns"]["median"] >= 0 and r["bench_mean_ns"]["median"] > 0


def test_qp_projection(tmp_path):
    res, _ = _run("qp_projection", tmp_path)
    arm = res["arm7"]
    assert arm["qps"] == 100 and arm["qps_needing_a_solver"] > 0
    assert {"osqp", "daqp"} <= set(arm["backends"])
    for name in ("osqp", "daqp"):
        b = arm["backends"][name]
        _finite_stats(b)
        assert b["failures"] == 0 and b["max_error"] < 1e-6
    assert res["recommendation"]["default"] in arm["backends"]


def test_env_throughput(tmp_path):
    res, _ = _run("env_throughput", tmp_path, "--envs", "roscom/CircularMotion-v0,roscom/NoSuchTask-v0")
    circle = res["roscom/CircularMotion-v0"]
    for k in ("bare", "wrapped", "bare_replay"):
        _finite_stats(circle[k])
        assert circle[k]["steps_per_s"] > 0 and circle[k]["n"] == 400
    assert circle["ratio_wrapped_over_bare"] > 0 and circle["ratio_wrapped_over_bare_replay"] > 0
    assert circle["layer_command"]["n"] == 400
    assert "skipped" in res["roscom/NoSuchTask-v0"]  # a task that cannot be built is reported, not fatal


@pytest.mark.skipif(importlib.util.find_spec("stable_baselines3") is None, reason="needs stable-baselines3")
def test_training_throughput(tmp_path):
    res, _ = _run("training_throughput", tmp_path)
    for algo in ("ppo", "roscom-ppo"):
        assert res[algo]["steps_per_s"] > 0
        assert res["runs"][algo][0]["env_steps"] >= 128
    assert res["ratio_wrapped_over_bare"] > 0


@pytest.mark.skipif(not _has_compiler(), reason="no C compiler")
def test_scaling(tmp_path):
    res, _ = _run("scaling", tmp_path)
    assert [e["joints"] for e in res["joints"]] == [2, 3]
    assert [e["rows"] for e in res["rows"]] == [1, 2]
    assert any("compile" in e and e["compile"]["compile_functions_s"] > 0 for e in res["joints"])
    for e in res["joints"] + res["rows"]:
        assert e["instructions"] > 0
        _finite_stats(e["interpreted_command"])
    assert (tmp_path / "scaling.png").stat().st_size > 0


def test_map_profile(tmp_path):
    res, _ = _run("map_profile", tmp_path)
    arm = res["arm7"]["instructions"]
    assert arm["total"] == arm["instructions_by_polar_iterations"][4]
    assert set(res["arm7"]["polar_iterations"]) == {"2", "3", "4"}
