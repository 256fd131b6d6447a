"""ConstraintSet: what a user may write, and the typed errors for what they may not."""
import casadi as ca
import numpy as np
import pytest

import roscom_opt as ro
from roscom_opt.errors import ConstraintDefinitionError, EmptyBandError, InvalidParameterError


def test_public_api_example_from_the_issue():
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_equality("circle", ca.sqrt(ca.sumsqr(q)) - 1.0, noise=ro.Gaussian(mean=0.0, std=0.05))
    cs.add_inequality("floor", -q[1] - 0.5, noise=ro.Gaussian(0.0, 0.05))
    m = cs.tighten(eta=0.99, risk="cvar")
    lo, hi = m.bounds["floor"]
    assert lo == -np.inf and hi == pytest.approx(-0.05 * 2.665214, abs=1e-7)
    assert cs.names == ["circle", "floor"] and len(cs) == 2


def test_non_scalar_expression_is_rejected_with_its_name():
    q = ca.SX.sym("q", 2)
    with pytest.raises(ConstraintDefinitionError, match="'both'.*scalar"):
        ro.ConstraintSet(q).add_inequality("both", q)


def test_undeclared_symbol_is_named():
    q, y = ca.SX.sym("q", 2), ca.SX.sym("hidden")
    with pytest.raises(ConstraintDefinitionError, match="'wall'.*hidden"):
        ro.ConstraintSet(q).add_inequality("wall", q[0] - y)


def test_a_second_symbol_with_the_same_name_is_called_that():
    """SX.sym('q', 3) twice gives two symbols both named q_0..q_2; the error must not read 'undeclared q_0'."""
    q, p = ca.SX.sym("q", 3), ca.SX.sym("p")
    cs = ro.ConstraintSet(q, p=p)
    other_q = ca.SX.sym("q", 3)
    with pytest.raises(ConstraintDefinitionError) as info:
        cs.add_inequality("reach", ca.sumsqr(other_q) - p)
    message = str(info.value)
    assert "'reach'" in message and "names are the same" in message and "q (q_0, q_1, q_2)" in message
    assert "cs.q" in message and "cs.p" not in message       # p is the set's own, so it is not blamed
    assert "reach" not in cs.names


def test_duplicate_name_is_rejected():
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_inequality("a", q[0])
    with pytest.raises(ConstraintDefinitionError, match="'a' is already defined"):
        cs.add_equality("a", q[1])


@pytest.mark.parametrize("bad", [ca.MX.sym("q", 2), ca.SX.sym("q", 2, 2), 3.0])
def test_q_must_be_a_column_of_sx_symbols(bad):
    with pytest.raises(ConstraintDefinitionError):
        ro.ConstraintSet(bad)


def test_expression_of_x_and_p_only_is_rejected():
    q, x = ca.SX.sym("q", 2), ca.SX.sym("x")
    with pytest.raises(ConstraintDefinitionError, match="does not depend on q"):
        ro.ConstraintSet(q, x=x).add_inequality("no_q", x - 1.0)


@pytest.mark.parametrize("eta", [0.0, 1.0, -0.1, 1.5, float("nan")])
def test_eta_outside_open_unit_interval(eta):
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_inequality("floor", -q[1], noise=ro.Gaussian(0, 0.1))
    with pytest.raises(InvalidParameterError, match="eta"):
        cs.tighten(eta=eta)


@pytest.mark.parametrize("std", [-0.1, float("nan")])
def test_bad_std_is_rejected(std):
    with pytest.raises(InvalidParameterError, match="std"):
        ro.Gaussian(0.0, std)


def test_empty_band_names_constraint_and_smallest_tolerance():
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_equality("height", q[0] - 0.1, noise=ro.Gaussian(0.0, 0.01), tolerance=0.02)
    with pytest.raises(EmptyBandError, match="'height'") as err:
        cs.tighten(eta=0.99, risk="var")
    assert err.value.constraint == "height"
    assert err.value.min_tolerance == pytest.approx(0.01 * 2.575829, rel=1e-6)
    assert isinstance(err.value, ValueError)


def test_empty_band_lists_every_measures_minimum_and_what_tolerance_zero_means():
    """One error answers which tolerance each measure accepts, so the user does not try three times."""
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_equality("height", q[0] - 0.1, noise=ro.Gaussian(0.0, 0.01), tolerance=0.02)
    with pytest.raises(EmptyBandError) as err:
        cs.tighten(eta=0.99, risk="var")
    listed = err.value.min_tolerances
    assert set(listed) == {"var", "cvar", "exact", "cantelli"}
    for measure, value in listed.items():
        assert value == pytest.approx(float(ro.risk.minimum_tolerance(0.01, 0.99, measure)), rel=1e-12)
        assert f"{measure} {value:.6g}" in str(err.value)
    # each listed minimum is accepted by its own measure
    for measure, value in listed.items():
        cs2 = ro.ConstraintSet(q)
        cs2.add_equality("height", q[0] - 0.1, noise=ro.Gaussian(0.0, 0.01), tolerance=value)
        lo, hi = cs2.tighten(eta=0.99, risk=measure).bounds["height"]
        assert lo <= hi
    assert "tolerance=0" in str(err.value) and "mean surface" in str(err.value)


def test_numbers_in_messages_are_shown_as_passed():
    q = ca.SX.sym("q", 2)
    with pytest.raises(ConstraintDefinitionError) as err:
        ro.ConstraintSet(q).add_equality("height", q[0], tolerance=np.float64(-0.01))
    assert "got -0.01" in str(err.value) and "float64" not in str(err.value)
    with pytest.raises(InvalidParameterError) as err:
        ro.risk.check_eta(np.asarray(1.5))
    assert str(err.value).endswith("got 1.5")
    with pytest.raises(InvalidParameterError) as err:
        ro.Gaussian(0.0, np.float64(-0.01))
    assert str(err.value).endswith("got -0.01")


def test_unknown_risk_and_per_constraint_eta():
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_inequality("a", q[0], noise=ro.Gaussian(0, 0.1))
    cs.add_inequality("b", q[1], noise=ro.Gaussian(0, 0.1))
    with pytest.raises(InvalidParameterError, match="risk"):
        cs.tighten(risk="worst")
    m = cs.tighten(eta={"a": 0.9, "b": 0.999}, risk="var")
    assert m.bounds["a"][1] == pytest.approx(-0.1 * 1.281552, abs=1e-6)
    assert m.bounds["b"][1] == pytest.approx(-0.1 * 3.090232, abs=1e-6)
    with pytest.raises(InvalidParameterError, match="missing"):
        cs.tighten(eta={"a": 0.9})


def test_a_constraint_set_pickles_without_a_casadi_context():
    """SX symbols do not pickle alone; the set serialises its expressions as one Function and rebuilds them."""
    import copy
    import pickle

    from conftest import arm_set

    cs = arm_set()
    for twin in (pickle.loads(pickle.dumps(cs)), copy.deepcopy(cs)):
        assert twin.names == cs.names and twin.q.numel() == 3 and twin.x.numel() == 2 and twin.p.numel() == 1
        rng = np.random.default_rng(0)
        for _ in range(5):
            args = [rng.standard_normal(n) for n in (3, 2, 1)]
            for c, d in zip(cs, twin):
                assert (c.kind, c.tolerance, type(c.noise)) == (d.kind, d.tolerance, type(d.noise))
                value = ca.Function("f", [cs.q, cs.x, cs.p], [c.expr])(*args)
                assert float(ca.Function("g", [twin.q, twin.x, twin.p], [d.expr])(*args)) == float(value)
        np.testing.assert_array_equal(twin.tighten().offsets, cs.tighten().offsets)
