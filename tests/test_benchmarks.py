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

from roscom_opt.discrete import CHORD_ITERATIONS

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
    res, out = _run("layer_latency", tmp_path)
    for key in ("circle/velocity", "circle/acceleration", "arm7/velocity", "arm7/acceleration",
                "air_hockey/velocity", "air_hockey/acceleration"):
        entry = res[key]
        impls = ["layer", "layer_euler", "layer_interpreted", "reference", "layer_alone", "reference_alone"]
        if key.endswith("velocity"):
            impls += ["layer_qp_osqp", "layer_qp_daqp"]
        if key.startswith("circle"):
            impls += ["reference_numpy", "reference_call"]
        for impl in impls:
            _finite_stats(entry["timing"][impl])
        # The reference's step and the Euler layer: same null space everywhere, same command wherever no
        # limit binds in either (and such steps exist); its versions with other user functions, same command.
        check = entry["check"]
        assert check["agree"], check
        assert check["free_steps"] >= entry["steps"] // 4, check
        assert entry["speedup_vs_reference"] > 0 and entry["discrete_over_euler"] > 0
        assert entry["instructions"]["discrete"] > entry["instructions"]["euler"] > 0
        assert "C step (foreign call)" in entry["breakdown_us"]
    assert set(res["circle/acceleration"]["reference_versions_over_reference"]) == {"reference_numpy", "reference_call"}
    assert "reference / layer" in out and "discrete / euler map" in out


def test_reference_step_rules(monkeypatch):
    """reference_step keeps the reference's rules: the K_q limit, the slack at the unclipped rate, the clipped
    action, a viability gain per constraint; and its three kinds of user function give the same command."""
    import numpy as np
    monkeypatch.syspath_prepend(str(BENCH))
    from _common import circle_manifold
    from layer_latency import circle_by_hand
    from reference_step import ReferenceStep

    m, _ = circle_manifold()
    K = {"circle": 0.5, "floor": 2.0}
    kw = dict(K_c=20.0, K_q=20.0, velocity_limit=1.0, acceleration_limit=10.0)
    steps = [ReferenceStep(m, 0.01, "acceleration", K=K, via="buffer", **kw),
             ReferenceStep(m, 0.01, "acceleration", K=K, via="call", **kw),
             ReferenceStep(m, 0.01, "acceleration", constraints=circle_by_hand(m, K), **kw)]
    q, dq = np.array([0.97, -0.2]), np.array([0.95, 0.9])
    r = m.offsets
    n = np.linalg.norm(q)
    e = np.array([n - 1 - r[0], -q[1] - 0.5 - r[1]])
    J = np.array([q / n, [0.0, -1.0]])
    b = np.array([(dq @ dq - (q @ dq) ** 2 / n ** 2) / n, 0.0])
    gains = np.array([K["circle"], K["floor"]])
    s0 = np.sqrt(max(-2 * (e[1] + gains[1] * J[1] @ dq), 0.0))
    lo = np.minimum(np.maximum(-10.0, -20.0 * (dq + 1.0)), 10.0)
    hi = np.maximum(np.minimum(10.0, -20.0 * (dq - 1.0)), -10.0)
    commands, binds = [], False
    for step in steps:
        for alpha in (np.array([1.0]), np.array([-1.0]), np.array([3.0])):
            step.reset(q, dq)
            assert np.allclose(step.s, [s0], atol=1e-12)
            u = step.command(alpha, q, dq)
            full = step.correction() + step.last["tangent"]
            J_c = np.array([[*(gains[0] * J[0]), 0.0], [*(gains[1] * J[1]), s0]])
            rows = e + gains * (J @ dq) + np.array([0.0, s0 ** 2 / 2])
            psi = J @ dq + gains * b
            assert np.allclose(J_c @ step.correction(), -(psi + 20.0 * rows), atol=1e-10)
            assert np.allclose(u, np.clip(full[:2], lo, hi), atol=1e-12)
            assert np.allclose(step.s, s0 + 0.01 * full[2:], atol=1e-12)
            binds |= bool(np.any(full[:2] != u))
            commands.append(u)
    assert binds  # the state is chosen so that the K_q rule cuts the command
    for i in range(3):  # alpha = 3 is clipped to 1; every kind of user function gives the same command
        assert np.allclose(commands[3 * i + 2], commands[3 * i], atol=1e-12)
        assert np.allclose(commands[3 * i], commands[0], atol=1e-12)
        assert np.allclose(commands[3 * i + 1], commands[1], atol=1e-12)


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


@pytest.mark.skipif(not _has_compiler(), reason="no C compiler")
def test_controller_step(tmp_path):
    res, out = _run("controller_step", tmp_path, "--systems", "circle")
    assert set(res) == {"circle/velocity", "circle/acceleration"}
    for entry in res.values():
        assert entry["step_ns_median_of_means"] > 0 and entry["make_s"] > 0 and entry["steps"] == 10000
    assert "ns per step" in out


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


def test_epoch_overheads(tmp_path):
    res, _ = _run("epoch_overheads", tmp_path, "--envs", "circle")
    circle = res["circle"]
    assert set(circle["build"]) == {"roscom-ppo", "atacom-ppo", "cpo"}
    assert all(b["median_s"] > 0 and b["n"] == 2 for b in circle["build"].values())
    copies = circle["info_copy"]
    for k in ("wrapped_step", "deepcopy_info", "deepcopy_info_without_safety"):
        _finite_stats(copies[k])
        assert copies[k]["n"] == 100
    assert 0 < copies["copy_share_of_step"] and copies["safety_share_of_step"] < copies["copy_share_of_step"]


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
    assert all(e["compile"]["gcc_cpu_s"] > 0 for e in res["joints"] + res["rows"])
    for e in res["joints"] + res["rows"]:
        assert e["instructions"] > 0
        _finite_stats(e["interpreted_command"])
    assert (tmp_path / "scaling.png").stat().st_size > 0


@pytest.mark.skipif(not _has_compiler(), reason="no C compiler")
def test_scaling_build_only(tmp_path):
    res, _ = _run("scaling", tmp_path, "--build-only")
    assert [(e["system"], e["level"]) for e in res["builds"]] == [("circle", "velocity"), ("circle", "acceleration")]
    assert all(e["compiled"] and e["build_s"] > 0 and e["compiler_cpu_s"] > 0 for e in res["builds"])


@pytest.mark.skipif(not _has_compiler(), reason="no C compiler")
@pytest.mark.skipif(not _has_compiler(), reason="no C compiler")
def test_build_profile(tmp_path):
    res, out = _run("build_profile", tmp_path, "--min-s", "0")
    assert res["system"] == "circle" and res["build_s"] > 0
    timed = {(s["what"], s["function"]) for s in res["steps"]}
    assert ("construct", "discrete_velocity_map") in timed
    assert ("generate", "roscom_layer_discrete_velocity_map") in timed


@pytest.mark.skipif(not _has_compiler(), reason="no C compiler")
def test_jacobian_forms(tmp_path):
    """Both forms of a chain's Jacobian compile, run, and give the same derivatives."""
    res, out = _run("jacobian_forms", tmp_path, "--o2")
    forms = res["20x20"]
    assert set(forms) == {"symbolic", "symbolic -O2", "swept"}
    for form in forms.values():
        assert form["instructions"] > 0 and form["compile_s"] > 0 and form["call_us"] > 0
        assert form["max_difference"] < 1e-12
    assert forms["swept"]["instructions"] > forms["symbolic"]["instructions"] and "call us" in out


@pytest.mark.skipif(not _has_compiler(), reason="no C compiler")
def test_chord_iterations(tmp_path):
    """Fewer chord iterations move the command, by less the more there are: the first differs, the rest shrink."""
    res, out = _run("chord_iterations", tmp_path)
    by_count = res["systems"]["7x35"]
    assert set(by_count) == {str(k) for k in range(1, res["reference_iterations"])}
    assert by_count["1"]["max"] > 0 and by_count["1"]["max"] >= by_count["4"]["max"] and "median" in out


def test_qp_anchor(tmp_path):
    res, out = _run("qp_anchor", tmp_path, timeout=900)
    for name in ("7x35", "circle"):
        entry = res[name]
        for key in ("command", "step", "daqp", "command_qp", "command_alone", "command_qp_alone", "daqp_alone"):
            _finite_stats(entry[key])
        assert entry["multiply_adds"] > 0 and entry["gflops"] > 0 and entry["ratio_daqp"] > 0
        assert entry["qp_over_map_daqp"] > 0 and entry["qp_over_map_daqp_alone"] > 0 and entry["qp_layer_s"] >= 0
    assert res["7x35"]["lowrank"] and res["circle"]["form"] == "unrolled"
    assert 0 <= res["7x35"]["held_rows_mean"] <= res["7x35"]["held_rows_max"] <= 35
    assert res["dgemm_gflops_before"] > 0 and "cmd/DAQP" in out and "QP/(cmd+DAQP)" in out
    # The user's rows: at the rows now and after each chord step and the final command, the Jacobian now and
    # at the Newton step's prediction; counted in the MX map, which the SX circle's inlined rows are not.
    lowrank = res["7x35"]
    assert lowrank["user_calls"] == {"e": CHORD_ITERATIONS + 2, "jacobians": 2}
    assert 0 < lowrank["user_floor_us"] < lowrank["step"]["median_us"] and lowrank["floor_over_daqp"] > 0
    assert 0 < lowrank["user_floor_interleaved_us"] < lowrank["step"]["median_us"]
    assert lowrank["floor_over_daqp_interleaved"] > 0
    assert "user_calls" not in res["circle"]
    for entry in (lowrank, res["circle"]):
        for key in ("user_rows", "user_jacobian", "buffer_call", "user_rows_alone", "user_jacobian_alone"):
            _finite_stats(entry[key])
        assert entry["qp_filter_us"] > entry["daqp"]["median_us"] and entry["ratio_qp_filter"] > 0
    assert "floor/DAQP" in out


@pytest.mark.parametrize("level", ["velocity", "acceleration"])
def test_step_profile(tmp_path, level):
    """The medians of the command and of the step alone; the step's parts by perf where it can profile."""
    res, out = _run("step_profile", tmp_path, "--level", level, timeout=900)
    entry = res["7x35"]
    for key in ("command", "step"):
        _finite_stats(entry[key])
    assert entry["rows"] == 35 and isinstance(entry["python_us"], float)
    parts = entry["parts"]
    if parts is not None:  # None without perf (or where perf may not sample this process)
        assert set(parts) >= {"factor", "solves", "projection", "polar", "map glue"}
        assert all(v >= 0 for v in parts.values()) and sum(parts.values()) > 0
    assert "Python" in out


def test_step_profile_probe(tmp_path):
    """``--probe`` times the user's Functions inside the step: every call counted, the commands unchanged."""
    res, out = _run("step_profile", tmp_path, "--probe", timeout=900)
    entry = res["7x35"]
    functions = entry["functions"]
    assert functions["e"]["calls_per_step"] == CHORD_ITERATIONS + 2 and functions["jacobians"]["calls_per_step"] == 2
    assert all(f["us_per_call"] > 0 for f in functions.values())
    assert 0 < entry["floor_us"] < entry["probed"]["median_us"] and entry["max_command_difference"] == 0.0
    assert "floor" in out


def test_step_profile_before_measures_the_other_checkout(tmp_path):
    """``--before`` builds the named checkout's library, even run from this checkout's root (where ``python
    -c`` would import this one): a copy whose chord stops after the Newton step commands otherwise."""
    other = tmp_path / "other"
    shutil.copytree(ROOT / "roscom_opt", other / "roscom_opt", ignore=shutil.ignore_patterns("__pycache__"))
    discrete = other / "roscom_opt" / "discrete.py"
    text = discrete.read_text()
    assert "\nCHORD_ITERATIONS = 5\n" in text
    discrete.write_text(text.replace("\nCHORD_ITERATIONS = 5\n", "\nCHORD_ITERATIONS = 0\n"))
    res, out = _run("step_profile", tmp_path, "--before", str(other), timeout=900)
    assert f"now: {ROOT}" in out
    assert res["7x35"]["max_command_difference"] > 1e-9
    _finite_stats(res["7x35"]["before"])


def test_map_profile(tmp_path):
    res, _ = _run("map_profile", tmp_path)
    arm = res["arm7"]["instructions"]
    assert arm["total"] == arm["instructions_by_polar_iterations"][4]
    assert set(res["arm7"]["polar_iterations"]) == {"2", "3", "4"}


def test_kinematics_backends(tmp_path):
    """UrdfTree equals pinocchio on every robot; adam is measured where installed, its failures recorded."""
    res, out = _run("kinematics_backends", tmp_path)
    assert set(res) == {"iiwa", "panda", "minitaur", "minitaur_20", "xarm6_gripper"}
    for robot, row in res.items():
        ours = row["roscom_opt"]
        assert ours["fk_err"] < 1e-12 and ours["jac_err"] < 1e-12 and ours["fk_err_bullet"] < 1e-6, (robot, ours)
        assert ours["fk_instr"][0] > 0 and ours["build_s"] > 0
        assert "error" in row["adam"] or row["adam"]["fk_instr"][0] > 0, (robot, row["adam"])
    assert "instr: without / with cse" in out


def test_env_build(tmp_path):
    res, out = _run("env_build", tmp_path)
    assert "circle" in res
    for entry in res.values():
        assert entry["layer_first_s"] > 0 and entry["layer_second_s"] > 0 and entry["env_s"] > 0
        assert entry["form"] in ("unrolled", "compact") and entry["rows"] > 0 and entry["layer_first_cpu_s"] > 0
    assert "again" in out
