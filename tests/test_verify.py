"""Statistical certification: the tightened Gaussian floor keeps its promise; heavy tails break the Gaussian bound."""
import json

import numpy as np
import pytest
from scipy.stats import beta

import roscom_envs  # noqa: F401
from roscom_opt.errors import InvalidParameterError
from roscom_opt.verify import clopper_pearson_upper, verify, write_report
from roscom_opt.wrappers import make_safe_env

ENV = "roscom/CircularMotion-v0"


def test_clopper_pearson_against_known_values():
    # exact one-sided 95% bounds: 0 of 100 -> 1 - 0.05**(1/100); all of n -> 1
    assert clopper_pearson_upper(0, 100) == pytest.approx(1 - 0.05 ** (1 / 100), rel=1e-9)
    assert clopper_pearson_upper(5, 5) == 1.0
    assert clopper_pearson_upper(10, 1000) > 0.01


def _floor(reports):
    return next(r for r in reports if r.name == "floor")


def test_cvar_floor_keeps_its_promise_under_a_worst_case_policy(tmp_path):
    """8000 steps pressed against the floor, seed fixed: the 95% upper bound stays under 1 - eta = 0.01."""
    env = make_safe_env(ENV, method="roscom", risk="cvar", eta=0.99)
    reports = verify(env, policy="boundary", steps=8000, seed=0)
    floor = _floor(reports)
    assert floor.violations > 0  # the policy really reaches the bound
    assert floor.kept, floor
    # the worst excess is that of a noise draw past the tightened floor: a few std, not a drift
    assert 0.0 < floor.worst_excess < 5 * 0.05
    write_report(reports, tmp_path)
    data = json.loads((tmp_path / "verification.json").read_text())
    assert {d["name"] for d in data} == {"circle", "floor"} and (tmp_path / "verification.png").is_file()


def test_student_t_noise_breaks_the_gaussian_var_bound_and_cantelli_keeps_it():
    """Riding the floor, a t3 draw passes the Gaussian VaR margin with P = 1.4%: proven above 1% at 30,000 steps."""
    def floor_rate(risk, steps):
        env = make_safe_env(ENV, method="roscom", risk=risk, eta=0.99, env_kwargs={"noise_law": "student_t3"})
        return _floor(verify(env, policy="boundary", steps=steps, seed=1))

    var, cantelli = floor_rate("var", 30_000), floor_rate("cantelli", 8000)
    lower_95 = beta.ppf(0.05, var.violations, var.steps - var.violations + 1)  # one-sided Clopper-Pearson
    assert lower_95 > 0.01 and not var.kept
    assert cantelli.kept


def test_verify_rejects_bad_arguments():
    env = make_safe_env(ENV)
    with pytest.raises(InvalidParameterError, match="policy"):
        verify(env, policy="greedy", steps=10)
    with pytest.raises(InvalidParameterError, match="steps"):
        verify(env, steps=0)
