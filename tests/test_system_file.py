"""System files: what `roscom verify --constraints` and `roscom codegen` read, and the faults they name."""
from pathlib import Path

import numpy as np
import pytest

import roscom_opt as ro
from roscom_opt.errors import SystemFileError
from roscom_opt.system_file import load_system

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "three_link_arm.py"
HEADER = "import casadi as ca, numpy as np, roscom_opt as ro\nq = ca.SX.sym('q', 2)\n"
CIRCLE = HEADER + ("constraints = ro.ConstraintSet(q)\n"
                   "constraints.add_inequality('floor', -q[1] - 0.5, noise=ro.Gaussian(0.0, 0.05))\n")


def _file(tmp_path, text, name="system.py"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_example_loads_with_its_layer_options():
    system = load_system(EXAMPLE, eta=0.9, risk="var")
    assert system.manifold.nq == 3 and system.manifold.risk == "var"
    assert system.dt == 0.01 and system.level == "velocity"
    np.testing.assert_array_equal(system.dx0, np.zeros(0))
    layer = system.layer()
    assert layer.velocity_limit.tolist() == [2.0] * 3


def test_a_manifold_is_used_as_it_is(tmp_path):
    path = _file(tmp_path, CIRCLE.replace("constraints", "cs") + "manifold = cs.tighten(0.95, 'cantelli')\n"
                 "q0 = [0.0, 0.0]\ndq0 = [0.1, 0.0]\n")
    system = load_system(path, eta=0.5, risk="var")
    assert system.manifold.risk == "cantelli" and system.manifold.eta["floor"] == 0.95
    assert system.dq0.tolist() == [0.1, 0.0]


@pytest.mark.parametrize("text,message", [
    (HEADER + "q0 = [0, 0]\n", "neither `constraints`"),
    (CIRCLE, "defines no `q0`"),
    (CIRCLE + "q0 = [0.0, -1.0]\n", r"`q0` is outside the tightened set: floor by 0\.633"),
    (CIRCLE + "q0 = [0.0, 0.0, 0.0]\n", "`q0` has 3 values, the constraints need 2"),
    (CIRCLE + "q0 = [0.0, float('nan')]\n", "`q0` contains NaN"),
    (CIRCLE + "q0 = [0, 0]\nlayer_options = [1]\n", "`layer_options` must be a dict"),
    (CIRCLE + "q0 = [0, 0]\nplant = 3\n", "`plant` must be a function"),
    (HEADER + "constraints = 'floor'\nq0 = [0, 0]\n", "`constraints` must be a ConstraintSet"),
    (HEADER + "raise RuntimeError('broken')\n", "raised RuntimeError when executed: broken"),
])
def test_bad_files_name_the_file_and_the_fault(tmp_path, text, message):
    path = _file(tmp_path, text)
    with pytest.raises(SystemFileError, match=message) as info:
        load_system(path)
    assert str(path) in str(info.value)


def test_bad_layer_options_are_named_when_the_layer_is_built(tmp_path):
    system = load_system(_file(tmp_path, CIRCLE + "q0 = [0, 0]\nlayer_options = {'dt': 0.01, 'levle': 'velocity'}\n"))
    with pytest.raises(SystemFileError, match="levle"):
        system.layer()
    system = load_system(_file(tmp_path, CIRCLE + "q0 = [0, 0]\nlayer_options = {'level': 'jerk'}\n", "b.py"))
    with pytest.raises(SystemFileError, match="level must be one of"):
        system.layer()


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.py"):
        load_system(tmp_path / "nope.py")


def test_the_file_is_the_codegen_file_too(tmp_path):
    """`roscom codegen` reads the same file: a system file exports C."""
    from roscom_opt.cli import main
    assert main(["codegen", str(EXAMPLE), "--out", str(tmp_path / "c")]) == 0
    assert (tmp_path / "c" / "roscom_manifold.c").is_file()
    assert isinstance(load_system(EXAMPLE).manifold, ro.ConstraintManifold)
