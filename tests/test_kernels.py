"""The hand-written C kernels in generated code: every kernel body replaced, nothing left unused, warning-free."""
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from roscom_opt import codegen, compact, kernels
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
