"""The C controller: the shipped folder against the Python layer, its build, memory and faults."""
import ctypes
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import needs_cc
from roscom_opt import controller as c_step
from roscom_opt.cli import main
from roscom_opt.errors import InvalidParameterError, SystemFileError, UnsafePathError
from roscom_opt.plant_task import integrate
from roscom_opt.system_file import load_system

ROOT = Path(__file__).resolve().parents[1]
ARM = ROOT / "examples" / "three_link_arm.py"
HOCKEY = ROOT / "examples" / "air_hockey_arm.py"
ACCELERATION_OPTIONS = ('layer_options = {"dt": 0.01, "level": "acceleration", "velocity_limit": 2.0, '
                        '"acceleration_limit": 20.0, "K_c": 10.0, "K_v": 20.0}\n')
HARNESS_STEPS = 100_000
ACTIONS = 4096  # main.c reuses the actions file from its start when it runs out


def _system_file(tmp_path, level):
    if level == "velocity":
        return ARM
    path = tmp_path / "arm_acceleration.py"
    path.write_text(ARM.read_text() + "\n" + ACCELERATION_OPTIONS)
    return path


def _controller(tmp_path, level, name="arm"):
    folder = tmp_path / f"{name}_{level}"
    assert main(["codegen", str(_system_file(tmp_path, level)), "--controller", str(folder), "--name", name]) == 0
    return folder


def _make(folder, target="controller"):
    run = subprocess.run(["make", "-s", target], cwd=folder, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "warning" not in run.stderr  # -Wall -Wextra -Werror: nothing to say
    return folder / target


@needs_cc
@pytest.mark.parametrize("case, steps", [("velocity", HARNESS_STEPS), ("acceleration", HARNESS_STEPS),
                                         ("air_hockey", 20_000), ("air_hockey_qp", 20_000)])
def test_the_c_harness_runs_the_python_layer_for_1e5_steps(tmp_path, case, steps):
    """main.c (the shipped example, built -Wall -Wextra -Werror) against SafetyLayer, same start, same actions:
    the 3-link arm at both levels, and the air-hockey arm's 16 rows with the puck as x and the table as p
    (the compact form), for fewer steps, also in QP mode (``main.c --qp``: NAME_project after each step)."""
    qp = case.endswith("_qp")
    if case.startswith("air_hockey"):
        folder, path = tmp_path / "hockey", HOCKEY
        if qp:  # the system file asks for QP mode; main.c follows it, with the file's rate and fallback
            path = tmp_path / "hockey_qp.py"
            path.write_text(HOCKEY.read_text() + '\nlayer_options = {**layer_options, "mode": "qp", "qp_gamma": 5.0}\n')
        assert main(["codegen", str(path), "--controller", str(folder), "--name", "hockey"]) == 0
        system = load_system(path)
    else:
        folder = _controller(tmp_path, case)
        system = load_system(_system_file(tmp_path, case))
    level = system.level
    binary = _make(folder)
    layer = system.layer()
    assert layer.mode == ("qp" if qp else "nullspace")
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, (ACTIONS, layer.action_dim))
    actions.tofile(folder / "actions.bin")
    run = subprocess.run([str(binary), "--steps", str(steps), "--actions", "actions.bin", "--commands",
                          "commands.bin"], cwd=folder, capture_output=True, text=True, check=True)
    assert f"{steps} steps" in run.stdout
    if qp:
        projected = int(re.search(r"QP mode: (\d+) commands projected", run.stdout).group(1))
        assert projected > 100  # the boundary policy's random actions: the QP acts on many steps
    from_c = np.fromfile(folder / "commands.bin").reshape(steps, layer.nq)

    q, dq, x = system.q0.copy(), system.dq0.copy(), system.x0.copy()
    layer.reset(q, dq, x, system.p0)
    worst, moved = 0.0, 0.0
    for k in range(steps):
        u = layer.command(actions[k % ACTIONS], q, dq, x, system.dx0, system.p0)
        worst = max(worst, float(np.max(np.abs(u - from_c[k]))))
        moved = max(moved, float(np.max(np.abs(u))))
        q, dq = integrate(level, q, dq, u, system.dt)
        x = x + system.dt * system.dx0
    assert worst <= 1e-9
    assert moved > 0.1  # the loop did move the arm


@needs_cc
def test_the_controller_is_clean_under_address_and_undefined_behaviour_sanitizers(tmp_path):
    for level in ("velocity", "acceleration"):
        binary = _make(_controller(tmp_path, level), "controller-sanitize")
        for qp in ([], ["--qp"]):
            run = subprocess.run([str(binary), "--steps", "20000", *qp], capture_output=True, text=True)
            assert run.returncode == 0, run.stderr
            assert "runtime error" not in run.stderr and "AddressSanitizer" not in run.stderr


@needs_cc
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed (Debian package valgrind)")
def test_the_control_loop_uses_no_heap(tmp_path):
    """Memcheck: no error, and as many allocations for 3000 steps as for 10 (stdio's buffer): none per step."""
    binary = _make(_controller(tmp_path, "acceleration"))

    def heap(steps):
        run = subprocess.run(["valgrind", "--error-exitcode=99", str(binary), "--steps", str(steps)],
                             capture_output=True, text=True)
        assert run.returncode == 0, run.stderr[-2000:]
        assert "ERROR SUMMARY: 0 errors" in run.stderr
        return int(re.search(r"total heap usage: ([\d,]+) allocs", run.stderr).group(1).replace(",", ""))

    assert heap(3000) == heap(10) <= 1


@pytest.fixture
def arm_step():
    system = load_system(ARM)
    layer = system.layer(compiled=False)
    step = c_step.CompiledStep(system.manifold, layer.level, layer.discretisation, layer.step_options())
    return system, step


def _pointer(array):
    return array.ctypes.data


@needs_cc
def test_non_finite_and_missing_inputs_are_refused_without_touching_u_or_the_state(arm_step):
    system, step = arm_step
    q, alpha, u = system.q0.copy(), np.zeros(3), np.full(3, 7.0)
    assert step.step(_pointer(alpha), _pointer(q), None, None, None, None, _pointer(u)) == c_step.ERR_NOT_INITIALISED
    assert step.reset(_pointer(q), None, None, None, None) == 0 and step.ready
    slack = step.view("s").copy()
    bad = q.copy()
    bad[1] = np.nan
    assert step.step(_pointer(alpha), _pointer(bad), None, None, None, None, _pointer(u)) == c_step.ERR_NONFINITE_INPUT
    assert c_step.ARGUMENTS[step.diagnostics.bad_argument] == "q"
    alpha_bad = np.array([0.0, np.inf, 0.0])
    assert step.step(_pointer(alpha_bad), _pointer(q), None, None, None, None, _pointer(u)) == \
        c_step.ERR_NONFINITE_INPUT
    assert c_step.ARGUMENTS[step.diagnostics.bad_argument] == "alpha"
    assert step.step(_pointer(alpha), None, None, None, None, None, _pointer(u)) == c_step.ERR_NULL_ARGUMENT
    assert c_step.ARGUMENTS[step.diagnostics.bad_argument] == "q"
    assert np.all(u == 7.0) and np.array_equal(step.view("s"), slack) and step.diagnostics.steps == 0
    assert step.step(_pointer(alpha), _pointer(q), None, None, None, None, _pointer(u)) == 0
    assert np.all(np.isfinite(u)) and step.diagnostics.steps == 1


@needs_cc
def test_set_offsets_refuses_non_finite_values_and_takes_effect_at_the_next_step(arm_step):
    system, step = arm_step
    set_offsets = getattr(step._lib, f"{step.NAME}_set_offsets")
    set_offsets.argtypes, set_offsets.restype = [ctypes.c_void_p] * 2, ctypes.c_int
    q, alpha, u = system.q0.copy(), np.zeros(3), np.zeros(3)
    step.reset(_pointer(q), None, None, None, None)
    before = step.view("offsets").copy()
    bad = before.copy()
    bad[0] = np.nan
    assert set_offsets(step.address, _pointer(bad)) == c_step.ERR_NONFINITE_INPUT
    assert np.array_equal(step.view("offsets"), before)
    wider = before + 0.01
    assert set_offsets(step.address, _pointer(wider)) == 0
    step.step(_pointer(alpha), _pointer(q), None, None, None, None, _pointer(u))
    np.testing.assert_array_equal(step.view("r"), wider)


@needs_cc
def test_an_option_out_of_range_is_named(arm_step):
    system, step = arm_step
    layer = system.layer(compiled=False)
    options = layer.step_options()
    bad = c_step.StepOptions(**{**options.__dict__, "action_scale": np.array([1.0, 0.0, 1.0])})
    with pytest.raises(InvalidParameterError, match="action_scale"):
        c_step.CompiledStep(system.manifold, layer.level, layer.discretisation, bad)


@needs_cc
def test_a_basis_too_far_to_follow_is_rebuilt_in_c_and_reported(arm_step):
    system, step = arm_step
    q, alpha, u = system.q0.copy(), np.zeros(3), np.zeros(3)
    step.reset(_pointer(q), None, None, None, None)
    step.view("N_prev")[:] = np.random.default_rng(0).normal(size=step.view("N_prev").size)
    code = step.step(_pointer(alpha), _pointer(q), None, None, None, None, _pointer(u))
    assert code & c_step.WARN_BASIS_RESET and step.diagnostics.basis_resets == 1
    m = system.manifold
    N = step.view("N_prev").reshape(m.tangent_dim, m.nz).T
    J = step.view("J_z").reshape(m.nz, m.n_rows).T
    np.testing.assert_allclose(N.T @ N, np.eye(m.tangent_dim), atol=1e-12)
    np.testing.assert_allclose(J @ N, 0.0, atol=1e-10)


def test_a_system_file_without_layer_options_is_refused(tmp_path, capsys):
    path = tmp_path / "bare.py"
    path.write_text(ARM.read_text().replace("layer_options =", "unused_options ="))
    assert main(["codegen", str(path), "--controller", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert "bare.py" in error and "layer_options" in error
    assert not (tmp_path / "out").exists()


def test_an_unknown_level_is_named_with_its_file(tmp_path):
    path = tmp_path / "jerk.py"
    path.write_text(ARM.read_text() + '\nlayer_options = {"dt": 0.01, "level": "jerk"}\n')
    with pytest.raises(SystemFileError, match=r"jerk\.py.*level must be one of"):
        c_step.write_controller(load_system(path), tmp_path / "out")


@pytest.mark.parametrize("name", ["1arm", "arm-7", "int", "bras_\u00e9", "_hidden", ""])
def test_a_name_that_is_not_a_c_identifier_is_refused(tmp_path, capsys, name):
    assert main(["codegen", str(ARM), "--controller", str(tmp_path / "out"), "--name", name]) == 2
    assert "C identifier" in capsys.readouterr().err
    with pytest.raises(UnsafePathError):
        c_step.write_controller(load_system(ARM), tmp_path / "out", name)


def test_a_python_qp_solver_is_refused_with_the_reason(tmp_path):
    path = tmp_path / "qp.py"
    path.write_text(ARM.read_text() + '\nlayer_options = {"dt": 0.01, "mode": "qp", "qp_solver": "osqp"}\n')
    with pytest.raises(InvalidParameterError, match="projects with its own"):
        c_step.write_controller(load_system(path), tmp_path / "out")


PROJECTION_CASES = [("arm", level, d) for level in ("velocity", "acceleration") for d in ("discrete", "euler")] + \
    [("circle", "velocity", d) for d in ("discrete", "euler")]


@needs_cc
@pytest.mark.filterwarnings("ignore:safety layer. the acceleration cascade's slack ran away")
@pytest.mark.parametrize("system, level, discretisation", PROJECTION_CASES, ids=["-".join(c) for c in PROJECTION_CASES])
def test_projection_rows_in_c_are_the_layers_qp_data(system, level, discretisation):
    """NAME_projection_rows writes the box, the rows and the verdict that the layer's numpy path computes
    (``SafetyLayer._projection_data`` into a ``ProjectionQP``), at the layer's decay rate and a slower one: bands,
    x and p on the arm, driven into conflict by the obstacle (so that the map's command misses the QP's rows at
    both levels), and a held equality on the circle, started off it."""
    import roscom_opt as ro
    from conftest import ARM_P0, ARM_Q0, CONFLICT_DX, arm_set, circle_set, conflict_obstacle
    from roscom_opt.qp import ProjectionQP
    if system == "circle":
        m, q, x, dx, p = circle_set().tighten(0.99, "cvar"), np.array([1.03, 0.1]), None, None, None
    else:
        m, q, p = arm_set().tighten(0.99, "cvar"), ARM_Q0.copy(), ARM_P0
        x, dx = conflict_obstacle(q), CONFLICT_DX
    layer = ro.SafetyLayer(m, 0.01, level=level, discretisation=discretisation, mode="qp", compiled=True,
                           qp_solver="daqp", velocity_limit=1.0, acceleration_limit=10.0)
    assert layer._c is not None
    dq = np.zeros(m.nq)
    layer.reset(q, dq, x, p, dx)
    qp = layer._qp
    mine = ProjectionQP(qp.n, qp.n_eq, qp.n_in, "daqp", qp.tolerance)
    A, lower, upper = (np.full_like(b, np.nan) for b in qp.buffers)
    exact = discretisation == "discrete"  # the same operations in the same order; the Euler rows add up J u
    rng = np.random.default_rng(4)
    verdicts = []
    for _ in range(100):
        u = layer.command(rng.uniform(-1, 1, layer.action_dim), q, dq, x, dx, p)
        u_ref = layer._command.copy()  # the step's command, before the projection
        for gamma in (layer.K_c, 0.5):
            layer.qp_gamma = gamma
            code = layer._c.projection_rows(gamma, qp.tolerance, u_ref.ctypes.data, A.ctypes.data,
                                            lower.ctypes.data, upper.ctypes.data)
            stands = mine.fill(u_ref, *layer._projection_data(u_ref))
            assert code == (0 if stands else c_step.PROJECTED)
            for ours, theirs in ((lower, mine.buffers[1]), (upper, mine.buffers[2])):
                np.testing.assert_allclose(ours, theirs, rtol=0 if exact else 1e-12, atol=0 if exact else 1e-12)
            if not stands:
                np.testing.assert_allclose(A, mine.buffers[0], rtol=1e-15, atol=0)
            verdicts.append(code)
        layer.qp_gamma = layer.K_c
        q, dq = integrate(level, q, dq, u, 0.01)
        if dx is not None:
            x = x + 0.01 * dx
    assert 0 < sum(verdicts) < len(verdicts) * c_step.PROJECTED
    assert layer._c.projection_rows(-1.0, qp.tolerance, u_ref.ctypes.data, A.ctypes.data, lower.ctypes.data,
                                    upper.ctypes.data) == c_step.ERR_PARAMETER


def _half_planes_arm(n_planes: int, seed: int = 0):
    """The 3-link arm among ``n_planes`` half-planes on its elbow, mid-link and tip points (each plane twice, so that
    active normals depend on each other), and a held equality on the last joint: many rows, few joints."""
    import casadi as ca

    import roscom_opt as ro
    from conftest import ARM_Q0
    q = ca.SX.sym("q", 3)
    angles = ca.cumsum(q)
    links = [ca.vertcat(0.5 * ca.cos(angles[i]), 0.5 * ca.sin(angles[i])) for i in range(3)]
    points = [links[0], links[0] + links[1], links[0] + links[1] + links[2]]
    point_at = ca.Function("points", [q], points)
    rng = np.random.default_rng(seed)
    cs = ro.ConstraintSet(q)
    for i in range(n_planes):
        k = i % 3
        w = rng.normal(size=2)
        w /= np.linalg.norm(w)
        b = float(w @ np.array(point_at(ARM_Q0)[k]).ravel()) + rng.uniform(0.02, 0.2)
        for copy in ("a", "b"):
            cs.add_inequality(f"plane{i}{copy}", ca.dot(ca.DM(w), points[k]) - b)
    cs.add_equality("wrist", q[2] - ARM_Q0[2])
    return cs.tighten(0.99, "none")


@needs_cc
@pytest.mark.filterwarnings("ignore:safety layer. the acceleration cascade's slack ran away")
@pytest.mark.parametrize("scene, level", [("planes", "velocity"), ("conflict", "velocity"), ("conflict", "acceleration")])
def test_the_compiled_projection_is_daqps_and_meets_the_kkt_conditions(scene, level):
    """NAME_project (qp_solver="compiled") against DAQP on the same steps: a layer of each, on the same carried state
    every step, command the same to 1e-9, their predictions follow the projection alike, and the C solution is the
    projection by its KKT certificate (``qp.kkt_residual``). Scenes: 12 half-planes, each twice (dependent active
    normals), and a held row; the 3-link arm's bands and inequalities with the obstacle driven at its elbow (at the
    acceleration level the map meets the QP's rows wherever the box leaves room, so only a conflict projects, and
    its QPs are nearly all empty: there the verdicts and commands are compared, the certificate at the velocity level)."""
    import roscom_opt as ro
    from conftest import ARM_P0, ARM_Q0, CONFLICT_DX, arm_set, conflict_obstacle
    from roscom_opt.qp import kkt_residual
    q, dq = ARM_Q0.copy(), np.zeros(3)
    if scene == "planes":
        m, x, dx, p = _half_planes_arm(12), None, None, None
    else:
        m, x, dx, p = arm_set().tighten(0.99, "cvar"), conflict_obstacle(q), CONFLICT_DX, ARM_P0
    kw = dict(level=level, mode="qp", compiled=True, velocity_limit=1.0, acceleration_limit=10.0, qp_gamma=0.5)
    ours, daqp = ro.SafetyLayer(m, 0.01, **kw), ro.SafetyLayer(m, 0.01, qp_solver="daqp", **kw)
    assert ours.qp_solver == "compiled" and daqp.qp_solver == "daqp"
    for layer in (ours, daqp):
        layer.reset(q, dq, x, p, dx)
    rng = np.random.default_rng(3)
    solved = infeasible = 0
    for _ in range(150):
        daqp._c._carried[:] = ours._c._carried  # the same state, slack, basis and prediction
        alpha = rng.uniform(-1, 1, ours.action_dim)
        u = ours.command(alpha, q, dq, x, dx, p)
        v = daqp.command(alpha, q, dq, x, dx, p)
        status = ours.diagnostics["qp_status"]
        assert status == daqp.diagnostics["qp_status"] or "infeasible" in status and "infeasible" in \
            daqp.diagnostics["qp_status"]  # DAQP may find it so at its set-up
        infeasible += "infeasible" in status
        np.testing.assert_allclose(u, v, rtol=0, atol=1e-9)
        for name in ("_c_predicted", "_c_q_predicted", "_psi_prev"):
            np.testing.assert_allclose(getattr(ours, name), getattr(daqp, name), rtol=0, atol=1e-12, err_msg=name)
        if ours.diagnostics["qp_status"] == "solved":
            solved += 1
            u_ref = daqp._command.copy()  # the step's own command
            A_eq, c_eq, A_in, c_in, lo, hi = daqp._projection_data(u_ref)
            if A_eq is None:
                A_eq, c_eq = np.zeros((0, m.nq)), np.zeros(0)
            assert kkt_residual(u, u_ref, A_eq, c_eq + A_eq @ u_ref, A_in, c_in + A_in @ u_ref, lo, hi) < 1e-8
        q, dq = integrate(level, q, dq, u, 0.01)
        if dx is not None:
            x = x + 0.01 * dx
    if level == "velocity":  # at the acceleration level a conflict's QP is empty or the map's command stands: a
        assert solved >= 10  # solved one came 0 to 11 times in 400 steps, varying with the seed and the host
    assert infeasible == 0 if scene == "planes" else infeasible > 0


@needs_cc
def test_the_projection_solver_on_random_qps_is_daqps(tmp_path):
    """The C dual active-set method (NAME_project's solver alone, ``ProjectionHarness``) on 400 random
    projections, 3 variables, a box and 25 rows whose bounds often conflict: where DAQP solves, the same d to 1e-9
    and a KKT certificate; where DAQP finds the bounds empty, so does the C solver. Random rows also make bounds leave the active set on the way (the
    partial steps and the refactoring), which the layer's trajectories rarely need."""
    from roscom_opt.qp import ProjectionQP, kkt_residual
    m = _half_planes_arm(12)
    nq, nr = m.nq, m.n_rows
    rng = np.random.default_rng(5)
    problems = []
    for _ in range(400):
        A = rng.normal(size=(nr, nq))
        lower = np.concatenate([-rng.uniform(0.1, 2.0, nq), np.full(nr, -np.inf)])
        upper = np.concatenate([rng.uniform(0.1, 2.0, nq), rng.normal(1.0, 0.8, nr)])
        problems.append((A, lower, upper))
    codes, _, ds = c_step.ProjectionHarness(m, tmp_path).solve(problems)
    solved = empty = 0
    for (A, lower, upper), code, d in zip(problems, codes, ds):
        daqp = ProjectionQP(nq, 0, nr, "daqp")
        daqp.buffers[0][...], daqp.buffers[1][...], daqp.buffers[2][...] = A, lower, upper
        result = daqp.solve_filled(np.zeros(nq))
        if not result.success:
            assert "infeasible" in result.status and code == c_step.ERR_QP_INFEASIBLE
            empty += 1
            continue
        assert code == 0
        np.testing.assert_allclose(d, result.u, rtol=0, atol=1e-9)
        assert kkt_residual(d, np.zeros(nq), np.zeros((0, nq)), np.zeros(0), A, upper[nq:], lower[:nq],
                            upper[:nq]) < 1e-8
        solved += 1
    assert solved > 100 and empty > 20


def test_every_function_and_return_code_is_documented(tmp_path):
    folder = tmp_path / "doc"
    c_step.write_controller(load_system(ARM), folder, "arm")
    header = (folder / "arm_controller.h").read_text()
    prototypes = re.findall(r"\n((?:int|unsigned long|long|void\*|double\*) arm_\w+\()", header)
    assert len(prototypes) >= 7
    for prototype in prototypes:
        before = header[:header.index(prototype)].rstrip()
        assert before.endswith("*/"), f"{prototype} has no doc comment"
    guide = (ROOT / "docs" / "c_api.md").read_text()
    for code in re.findall(r"#define ARM_((?:WARN|ERR)_\w+) ", header):
        assert f"NAME_{code}" in guide, f"docs/c_api.md does not explain NAME_{code}"


@needs_cc
def test_two_controllers_link_into_one_program(tmp_path):
    folder = tmp_path / "both"
    c_step.write_controller(load_system(ARM), folder, "left")
    c_step.write_controller(load_system(_system_file(tmp_path, "acceleration")), folder, "right")
    (folder / "both.c").write_text(
        '#include "left_controller.h"\n#include "right_controller.h"\n'
        "static left_workspace a;\nstatic right_workspace b;\n"
        "int main(void) {\n  return left_init(&a, left_q0, left_dq0, left_x0, left_p0) < 0 ||\n"
        "         right_init(&b, right_q0, right_dq0, right_x0, right_p0) < 0;\n}\n")
    sources = [str(p.name) for p in sorted(folder.glob("*_*.c"))]
    subprocess.run(["cc", "-O1", "-Wall", "-Wextra", "-Werror", "-o", "both", "both.c", *sources, "-lm"], cwd=folder,
                   check=True, capture_output=True, text=True)
    assert subprocess.run([str(folder / "both")]).returncode == 0


@needs_cc
@pytest.mark.parametrize("level", ["velocity", "acceleration"])
def test_the_euler_maps_step_in_c_equals_the_interpreted_step(tmp_path, level):
    """discretisation="euler": the slack integrated in C (no map output for it), no tracking, no cascade."""
    system = load_system(_system_file(tmp_path, level))
    compiled, interpreted = (system.layer(discretisation="euler", compiled=flag) for flag in (True, False))
    assert compiled._c is not None and compiled.tracking is None
    q, dq, x = system.q0.copy(), system.dq0.copy(), system.x0.copy()
    for layer in (compiled, interpreted):
        layer.reset(q, dq, x, system.p0)
    rng = np.random.default_rng(11)
    for _ in range(300):
        interpreted._s[:], interpreted._N_prev[:] = compiled._s, compiled._N_prev
        alpha = rng.uniform(-1, 1, compiled.action_dim)
        a = compiled.command(alpha, q, dq, x, system.dx0, system.p0)
        b = interpreted.command(alpha, q, dq, x, system.dx0, system.p0)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
        np.testing.assert_allclose(compiled._s, interpreted._s, rtol=0, atol=1e-9)
        q, dq = integrate(level, q, dq, a, system.dt)


@needs_cc
@pytest.mark.skipif(shutil.which("nm") is None, reason="no nm (binutils)")
def test_the_controller_has_no_writable_global_data(tmp_path):
    """What makes one workspace per instance enough for threads: no static or global variable to share."""
    folder = tmp_path / "globals"
    c_step.write_controller(load_system(_system_file(tmp_path, "acceleration")), folder, "arm")
    for source in ("arm_controller.c", "arm_functions.c", "arm_params.c"):
        obj = folder / source.replace(".c", ".o")
        subprocess.run(["cc", "-O2", "-c", source, "-o", obj.name], cwd=folder, check=True, capture_output=True)
        table = subprocess.run(["nm", "-f", "sysv", str(obj)], capture_output=True, text=True, check=True).stdout
        # .data.rel.ro holds const tables with pointers (the name tables): read-only once loaded.
        writable = [line for line in table.splitlines() if "|" in line and line.split("|")[2].strip() in "bBdDcC"
                    and not line.split("|")[-1].strip().startswith(".data.rel.ro")]
        assert not writable, f"{source}: {writable}"


ROWS_PROGRAM = r"""#include <stdio.h>
#include "arm_controller.h"
#include "arm_functions.h"
int main(void) {
  static const char* const names[ARM_N_ROWS] = ARM_ROW_NAMES;
  static const double offsets[ARM_N_ROWS] = ARM_ROW_OFFSETS;
  static const int signs[ARM_N_ROWS] = ARM_ROW_SIGNS;
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  const double* arg[16];
  double* res[16];
  casadi_int iw[64];
  double w[1024], rows[ARM_N_ROWS];
  arm_constraint_rows_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  if (sz_arg > 16 || sz_res > 16 || sz_iw > 64 || sz_w > 1024) return 2;
  arg[0] = arm_q0; arg[1] = arm_x0; arg[2] = arm_p0; arg[3] = offsets; res[0] = rows;
  if (arm_constraint_rows(arg, res, iw, w, 0)) return 3;
  for (int i = 0; i < ARM_N_ROWS; i++) printf("%s %d %.17g\n", names[i], signs[i], rows[i]);
  return arm_NQ == ARM_NQ && arm_N_ROWS == ARM_N_ROWS ? 0 : 4; /* the lowercase aliases */
}
"""


@needs_cc
def test_the_header_names_the_rows_and_their_tightening_and_the_rows_compute_as_in_python(tmp_path):
    """docs/c_api.md's claims: ROW_NAMES in order, offsets as the rows' tightened upper bounds, uppercase macros."""
    folder = tmp_path / "rows"
    system = load_system(ARM)
    c_step.write_controller(system, folder, "arm")
    header = (folder / "arm_controller.h").read_text()
    assert header.count("#ifndef ARM_CONTROLLER_H") == 1 and "#define arm_NQ ARM_NQ" in header
    assert '#define ARM_RISK "cvar"' in header and "#define ARM_ROW_ETA {0.99, 0.99, 0.99, 0.99}" in header
    (folder / "rows.c").write_text(ROWS_PROGRAM)
    sources = ["rows.c", "arm_functions.c", "arm_params.c", "arm_controller.c"]
    subprocess.run(["cc", "-O1", "-Wall", "-Wextra", "-Werror", "-o", "rows", *sources, "-lm"], cwd=folder, check=True,
                   capture_output=True, text=True)
    out = subprocess.run([str(folder / "rows")], capture_output=True, text=True, check=True).stdout.split("\n")
    m = system.manifold
    expected = np.asarray(m.functions["constraint_rows"](system.q0, system.x0, system.p0, m.offsets)).ravel()
    got = [line.split() for line in out if line]
    assert [name for name, _, _ in got] == m.row_labels() == ["tip_height:upper", "tip_height:lower", "wall", "joint0"]
    assert [int(sign) for _, sign, _ in got] == [1, -1, 1, 1]
    np.testing.assert_allclose([float(v) for _, _, v in got], expected, rtol=0, atol=1e-15)
    assert all(float(v) <= 0 for _, _, v in got)  # q0 is inside: every row at or below its tightened bound
    # The offset of an inequality row is its tightened upper bound b: the row is g - b.
    tip = np.asarray(m.functions["constraint_values"](system.q0, system.x0, system.p0)).ravel()
    assert float(got[2][2]) == pytest.approx(tip[1] - m.bounds["wall"][1], abs=1e-15)
