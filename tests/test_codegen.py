"""Generated C against the interpreted CasADi path, the standalone controller example, and codegen faults."""
import subprocess

import numpy as np
import pytest

import roscom_opt as ro
from conftest import ARM_P0, ARM_Q0, ARM_X0, arm_set, circle_set, needs_cc
from roscom_opt import codegen, kernels
from roscom_opt.errors import CodegenError, CompilerNotFoundError, UnsafePathError



def _random_inputs(fn, rng, manifold):
    args = []
    for i in range(fn.n_in()):
        name, n = fn.name_in(i), fn.nnz_in(i)
        if name == "q":
            v = ARM_Q0 + rng.normal(0, 0.2, n) if n == 3 else rng.normal(0, 1, n)
        elif name in ("v_max", "a_max", "v_hi"):
            v = rng.uniform(0.5, 3.0, n)
        elif name == "v_lo":
            v = -rng.uniform(0.5, 3.0, n)
        elif name in ("dt",):
            v = np.array([0.01])
        elif name == "r":
            v = manifold.offsets + rng.normal(0, 0.01, n)
        else:
            v = rng.normal(0, 1, n)
        args.append(np.reshape(v, fn.size_in(i), order="F"))
    return args


@needs_cc
@pytest.mark.parametrize("make", [circle_set, arm_set])
def test_compiled_functions_equal_python_path(make, tmp_path):
    m = make().tighten(0.99, "cvar")
    compiled = codegen.compile_functions(m.functions, directory=tmp_path)
    assert set(compiled) == set(m.functions)
    rng = np.random.default_rng(0)
    for name, fn in m.functions.items():
        for _ in range(20):
            args = _random_inputs(fn, rng, m)
            expected = fn.call(args)
            got = compiled[name].call(args)
            for e, g in zip(expected, got):
                np.testing.assert_allclose(np.array(g), np.array(e), rtol=1e-9, atol=1e-9, err_msg=name)


def _marked(text: str, name: str) -> bool:
    """Whether the generated Function ``name`` carries the -O1 mark."""
    return "*/\nROSCOM_LARGE_FUNCTION static int" in text.split(f"/* {name}:(", 1)[1][:2000]


@needs_cc
def test_the_user_rows_large_functions_compile_at_o1_warning_free_and_equal_the_python_path(monkeypatch, tmp_path):
    """Of the user's rows' Functions, those over codegen.LARGE_FUNCTION_LINES lines are marked for -O1, and
    no other Function however large; here the limit is lowered to sit between the sizes of the arm's."""
    import casadi as ca
    cs = arm_set()
    rows = ca.vertcat(*[c.expr for c in cs])
    x = ca.vertcat(cs.q, cs.x, cs.p)
    functions = {"e": ca.Function("e", [x], [rows]), "jacobians": ca.Function("jacobians", [x], [ca.jacobian(rows, x)]),
                 "gram": ca.Function("gram", [x], [ca.jacobian(rows, x) @ ca.jacobian(rows, x).T])}
    monkeypatch.setattr(codegen, "LARGE_FUNCTION_LINES", 10 ** 9)
    plain = codegen.generate(functions.values(), tmp_path / "plain", "marked").read_text()
    lines = {found["name"]: found["body"].count("\n") for found in kernels.DEFINITION.finditer(plain)}
    assert lines["e"] < lines["jacobians"] and lines["e"] < lines["gram"]
    monkeypatch.setattr(codegen, "LARGE_FUNCTION_LINES", lines["e"] + 1)
    source = codegen.generate(functions.values(), tmp_path / "c", "marked")
    text = source.read_text()
    assert {name for name in functions if _marked(text, name)} == {"jacobians"}
    assert text.count("#define ROSCOM_LARGE_FUNCTION") == 2  # once for gcc, once (empty) for the others
    assert text.replace("ROSCOM_LARGE_FUNCTION static int", "static int").replace(codegen._LARGE_ATTRIBUTE + "\n", "") == plain
    run = subprocess.run(["cc", "-O2", "-Wall", "-Wextra", "-Werror", "-Wno-unused-parameter", "-c", str(source), "-o",
                          str(tmp_path / "marked.o")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    compiled = codegen.compile_functions(functions, directory=tmp_path / "lib")
    rng = np.random.default_rng(3)
    for name, fn in functions.items():
        for _ in range(5):
            point = np.concatenate([ARM_Q0, ARM_X0, ARM_P0]) + rng.normal(0, 0.1, x.numel())
            np.testing.assert_allclose(np.array(compiled[name](point)), np.array(fn(point)), rtol=1e-12, atol=1e-12,
                                       err_msg=name)


def test_the_manifold_names_its_user_rows_as_codegen_expects():
    """codegen marks the user's rows' Functions by their names: the manifold must give them those names."""
    m = arm_set().tighten(0.99, "cvar")
    m.map_form = "compact"
    user = m._build_rows()[1]
    assert {fn.name() for fn in (user.e, user.jacobians, user.drift)} == codegen.USER_ROWS_FUNCTIONS


@needs_cc
def test_standalone_controller_example_builds_and_matches(tmp_path):
    m = arm_set().tighten(0.99, "cvar")
    m.write_c_example(tmp_path, function="velocity_map")
    subprocess.run(["make", "-s"], cwd=tmp_path, check=True, capture_output=True)
    fn = m.functions["velocity_map"]
    rng = np.random.default_rng(1)
    for _ in range(5):
        args = _random_inputs(fn, rng, m)
        stdin = " ".join(f"{v:.17g}" for a in args for v in np.ravel(a, order="F"))
        run = subprocess.run([str(tmp_path / "controller")], input=stdin, capture_output=True, text=True, check=True)
        printed = {line.split()[0]: np.array(line.split()[1:], float) for line in run.stdout.strip().splitlines()}
        expected = fn.call(args)
        for i in range(fn.n_out()):
            e = np.ravel(np.array(expected[i]), order="F")
            np.testing.assert_allclose(printed[fn.name_out(i)], e, rtol=1e-9, atol=1e-12)
    bench = subprocess.run([str(tmp_path / "controller"), "--bench", "1000"], input=stdin, capture_output=True,
                           text=True, check=True)
    assert "ns/call" in bench.stdout


def test_generated_names_stay_inside_the_directory(tmp_path):
    m = circle_set().tighten(0.99, "var")
    for bad in ("../evil", "a/b", "", "_hidden", "x.c"):
        with pytest.raises(UnsafePathError):
            m.generate_c(tmp_path, name=bad)
    path = m.generate_c(tmp_path / "out", name="circle")
    assert path == tmp_path / "out" / "circle.c" and (tmp_path / "out" / "circle.h").is_file()
    text = path.read_text()
    for fname in m.functions:
        assert f"int {fname}(const casadi_real** arg" in text


def test_missing_compiler_is_a_clear_error_and_the_layer_falls_back(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    monkeypatch.setenv("ROSCOM_CACHE_DIR", str(tmp_path))
    # A process that has not built this system yet: an earlier test's library, kept in the process's
    # cache, would otherwise be loaded without compiling anything.
    monkeypatch.setattr(ro.controller, "_libraries", {})
    with pytest.raises(CompilerNotFoundError, match="no-such-compiler-xyz"):
        codegen.find_compiler()
    m = circle_set().tighten(0.99, "cvar")
    with pytest.raises(CompilerNotFoundError):
        ro.SafetyLayer(m, 0.01, compiled=True)
    with pytest.warns(RuntimeWarning, match="interpreted") as record:
        layer = ro.SafetyLayer(m, 0.01, compiled="auto")
    assert not layer.compiled and layer._c is None
    assert sum("interpreted" in str(w.message) for w in record) == 1  # said once, not once per attempt
    layer.reset(np.array([-1.0, 0.0]))
    assert np.all(np.isfinite(layer.command([0.5], [-1.0, 0.0])))


@needs_cc
def test_compile_error_and_unloadable_library_are_codegen_errors(tmp_path):
    bad = tmp_path / "broken.c"
    bad.write_text("int f( {")
    with pytest.raises(CodegenError, match="broken.c"):
        codegen.compile_shared(bad)
    junk = tmp_path / "junk.so"
    junk.write_bytes(b"not an ELF file")
    with pytest.raises(CodegenError, match="junk.so"):
        codegen.load(junk, ["velocity_map"])
    with pytest.raises(CodegenError, match="does not exist"):
        codegen.load(tmp_path / "absent.so", ["velocity_map"])
