"""The hand-written C kernels in generated code: every kernel body replaced, nothing left unused, warning-free."""
import re
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from roscom_opt import codegen, compact, fastcall, kernels, layer, tangent
from roscom_opt.errors import CodegenError

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")


def _lowrank_solver(m, n, k):
    """``J^+ B`` and the projection of ``N`` for ``J = [U, diag(e)]``, through the low-rank kernels."""
    U, e, B, N = ca.MX.sym("U", m, n), ca.MX.sym("e", m), ca.MX.sym("B", m, k), ca.MX.sym("N", n + m, k)
    J = ca.horzcat(U, ca.diag(e))
    pinv = compact.CompactPseudoInverse(J, 1e-4, nq=n)
    return ca.Function("solver", [U, e, B, N], [pinv.apply(B), pinv.project(N), pinv.smallest_pivot],
                       ["U", "e", "B", "N"], ["X", "P", "smallest_pivot"])


@needs_cc
def test_kernel_bodies_are_replaced_and_the_file_compiles_warning_free(tmp_path):
    fn = _lowrank_solver(40, 4, 3)
    source = codegen.generate([fn], tmp_path, "solver")
    text = source.read_text()
    for kernel in ("rk_lowrank_factor_40_4", "rk_lowrank_solve_40_4_3", "rk_lowrank_project_40_4_3"):
        assert f"static int {kernel}(" in text  # the hand-written loops, at this size
        assert f"return {kernel}(arg, res);" in text  # called from the kernel Function's body
    # -Wno-unused-parameter: CasADi passes every work pointer to every Function (controller.py says so too).
    run = subprocess.run(["cc", "-O2", "-Wall", "-Wextra", "-Werror", "-Wno-unused-parameter", "-c", str(source), "-o",
                          str(tmp_path / "s.o")],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


@needs_cc
def test_compiled_kernels_equal_their_definitions(tmp_path):
    fn = _lowrank_solver(40, 4, 3)
    compiled = codegen.compile_functions({"solver": fn}, directory=tmp_path)["solver"]
    rng = np.random.default_rng(0)
    e = rng.uniform(0.1, 1.0, 40)
    e[:3] = 0.0  # rows on their bounds
    args = [rng.normal(size=(40, 4)), e, rng.normal(size=(40, 3)), rng.normal(size=(44, 3))]
    for a, b in zip(fn(*args), compiled(*args)):
        np.testing.assert_allclose(np.array(b), np.array(a), rtol=1e-12, atol=1e-13)
    J = np.hstack([args[0], np.diag(e)])
    np.testing.assert_allclose(np.array(compiled(*args)[0]), np.linalg.pinv(J) @ args[2], rtol=1e-8, atol=1e-10)


@pytest.fixture
def chain_definitions(monkeypatch):
    """The low-rank kernels defined as chains of MX calls of their row step, as above ``DEFINITION_UNROLLED_MAX``."""
    cached = (compact._lowrank_factor, compact._lowrank_solve)
    for f in cached:
        f.cache_clear()
    monkeypatch.setattr(compact, "DEFINITION_UNROLLED_MAX", 0)
    yield
    for f in cached:
        f.cache_clear()  # built under the patched limit


@needs_cc
def test_chain_definitions_generate_the_same_kernels_warning_free(tmp_path, chain_definitions):
    fn = _lowrank_solver(40, 4, 3)
    assert compact._lowrank_factor(40, 4).is_a("MXFunction") and compact._lowrank_solve(40, 4, 3, True).is_a("MXFunction")
    text = codegen.generate([fn], tmp_path, "solver").read_text()
    for kernel in ("rk_lowrank_factor_40_4", "rk_lowrank_solve_40_4_3", "rk_lowrank_project_40_4_3"):
        assert f"return {kernel}(arg, res);" in text
    assert "lowrank_factor_row" not in text and "lowrank_substitution_row" not in text  # the steps went with the bodies
    run = subprocess.run(["cc", "-O2", "-Wall", "-Wextra", "-Werror", "-Wno-unused-parameter", "-c",
                          str(tmp_path / "solver.c"), "-o", str(tmp_path / "s.o")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    compiled = codegen.compile_functions({"solver": fn}, directory=tmp_path / "built")["solver"]
    rng = np.random.default_rng(1)
    e = rng.uniform(0.1, 1.0, 40)
    e[:3] = 0.0
    args = [rng.normal(size=(40, 4)), e, rng.normal(size=(40, 3)), rng.normal(size=(44, 3))]
    for a, b in zip(fn(*args), compiled(*args)):
        np.testing.assert_allclose(np.array(b), np.array(a), rtol=1e-12, atol=1e-13)


def test_substitute_leaves_files_without_kernels_alone():
    x = ca.SX.sym("x")
    gen = ca.CodeGenerator("plain.c")
    gen.add(ca.Function("plain", [x], [x * x]))
    text = gen.dump()
    assert kernels.substitute(text) == text


def test_an_unknown_kernel_is_an_error():
    x, y = ca.MX.sym("x", 2), ca.SX.sym("y", 2)
    inner = ca.Function(kernels.name("unknown_kind", 2), [y], [2 * y])
    gen = ca.CodeGenerator("bad.c")
    gen.add(ca.Function("outer", [x], [inner(x)]))
    with pytest.raises(CodegenError, match="rk_unknown_kind_2"):
        kernels.substitute(gen.dump())


@needs_cc
@pytest.mark.parametrize("nz, k", [(71, 7), (61, 13), (60, 50)])
def test_compiled_polar_kernel_equals_its_definition_and_the_polar_factor(tmp_path, nz, k):
    """The polar kernel at sizes that take its column-by-column products (k < 8), its 4 x 4 tiles with edges
    (13 = 3 tiles + 1) and whole tiles: its definition to round-off, and the SVD's polar factor of a basis
    that has drifted from orthonormal by 1e-3."""
    kernel = compact._polar(nz, k)
    assert kernel.name().startswith(kernels.PREFIX)  # the hand-written C, not unrolled SX, at these sizes
    X_sym = ca.MX.sym("X", nz, k)
    fn = ca.Function("polar", [X_sym], kernel(X_sym))  # called, as the maps call it
    compiled = codegen.compile_functions({"polar": fn}, directory=tmp_path)["polar"]
    rng = np.random.default_rng(k)
    X = np.linalg.qr(rng.normal(size=(nz, k)))[0] + 1e-3 * rng.normal(size=(nz, k))
    (N_def, defect_def), (N_c, defect_c) = fn(X), compiled(X)
    np.testing.assert_allclose(np.array(N_c), np.array(N_def), rtol=1e-12, atol=1e-13)
    U, _, Vt = np.linalg.svd(X, full_matrices=False)
    np.testing.assert_allclose(np.array(N_c), U @ Vt, atol=1e-10)
    assert float(defect_c) < 1e-12 and abs(float(defect_c) - float(defect_def)) < 1e-13


RANK_TOL = 0.1  # large, so that a repeated row's damping moves the basis by more than round-off


def _rowspace_basis(m, n):
    """The aligned basis of ``J = [U, diag(e)]`` through the row-space kernel, beside the projection and
    polar kernel it stands in for."""
    nz = n + m
    U, e, N = ca.MX.sym("U", m, n), ca.MX.sym("e", m), ca.MX.sym("N", nz, n)
    pinv = compact.CompactPseudoInverse(ca.horzcat(U, ca.diag(e)), RANK_TOL)
    N_row, defect_row = compact.aligned_basis(pinv, N)
    N_std, defect_std = compact._polar(nz, n)(pinv.project(N))
    return ca.Function("basis", [U, e, N], [N_row, defect_row, N_std, defect_std, pinv.smallest_pivot],
                       ["U", "e", "N"], ["N_row", "defect_row", "N_std", "defect_std", "smallest_pivot"])


@needs_cc
@pytest.mark.parametrize("m, n", [(10, 50), (3, 17), (9, 30)])
def test_compiled_rowspace_kernel_equals_its_definition_and_the_tangent_form(tmp_path, m, n):
    """Few rows against a large basis take the row-space kernel. It equals its definition to round-off and
    the projection and polar factor it replaces, at full rank and with a repeated row (damped)."""
    nz, k = n + m, n
    assert compact.rowspace(m, nz, k) and not compact.rowspace(64, 71, 7)
    fn = _rowspace_basis(m, n)
    compiled = codegen.compile_functions({"basis": fn}, directory=tmp_path)["basis"]
    kernel = kernels.name("rowspace_polar", m, nz, k, compact.POLAR_ITERATIONS)
    assert f"static int {kernel}(" in codegen.generate([fn], tmp_path, "basis").read_text()
    rng = np.random.default_rng(m)
    U, e = rng.normal(size=(m, n)), rng.uniform(0.1, 1.0, m)
    e[:2] = 0.0
    N_prev = tangent.null_space_svd(np.hstack([U, np.diag(e)]) + 0.03 * rng.normal(size=(m, nz)), k)
    repeated = U.copy()
    repeated[1] = repeated[0]
    for rows, damped in ((U, False), (repeated, True)):
        definition = [np.array(v) for v in fn(rows, e, N_prev)]
        c = [np.array(v) for v in compiled(rows, e, N_prev)]
        assert (c[4].item() < RANK_TOL) == damped  # the damping is on where the rows repeat
        np.testing.assert_allclose(c[0], definition[0], rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(c[0], c[2], atol=1e-13)
        assert c[1].item() < 1e-13 and abs(c[1].item() - definition[1].item()) < 1e-13


@needs_cc
def test_rowspace_basis_stays_orthonormal_along_a_trajectory(tmp_path):
    """The row-space iteration takes the previous basis as orthonormal and does not correct its defect, so
    the defect can only grow by round-off: along 5000 steps of turning rows it stays far below the
    layer's basis tolerance, and the basis stays that of the tangent form."""
    m, n = 10, 50
    compiled = codegen.compile_functions({"basis": _rowspace_basis(m, n)}, directory=tmp_path)["basis"]
    rng = np.random.default_rng(0)
    A, B, e = rng.normal(size=(m, n)), rng.normal(size=(m, n)), rng.uniform(0.1, 1.0, m)
    start = tangent.null_space_svd(np.hstack([A, np.diag(e)]), n).ravel(order="F")
    inputs = {"U": np.empty(m * n), "e": e, "N": np.empty(start.size)}
    basis = fastcall.BoundFunction(compiled, inputs)  # the compiled code without CasADi's Python call around it
    N_row, N_std = start.copy(), start.copy()
    for t in range(5000):
        inputs["U"][:] = (A * np.cos(4e-3 * t) + B * np.sin(4e-3 * t)).ravel(order="F")
        inputs["N"][:] = N_row
        basis.trigger()
        N_row[:], defect = basis.out["N_row"], basis.out["defect_row"][0]
        inputs["N"][:] = N_std
        basis.trigger()
        N_std[:] = basis.out["N_std"]
    assert defect < 1e-12 < layer.BASIS_TOLERANCE
    np.testing.assert_allclose(N_row, N_std, atol=1e-12)


def test_the_kernels_constants_are_the_packages():
    """The C's pivot floor and block threshold are the Python ones, which the definitions use."""
    text = kernels._SOURCE.read_text()
    defined = dict(re.findall(r"^#define (RK_PIVOT_FLOOR|RK_BLOCK) (\S+)", text, flags=re.M))
    assert float(defined["RK_PIVOT_FLOOR"]) == tangent._PIVOT_FLOOR
    assert float(defined["RK_BLOCK"]) == compact.BLOCK_THRESHOLD
