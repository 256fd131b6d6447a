"""Generated C against the interpreted CasADi path, the standalone controller example, and codegen faults."""
import subprocess

import numpy as np
import pytest

import roscom_opt as ro
from conftest import ARM_P0, ARM_Q0, ARM_X0, arm_set, circle_set, needs_cc
from roscom_opt import codegen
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
