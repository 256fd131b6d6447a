"""The statistics a claims table is decided by, against scipy and against cases worked by hand."""
import math

import numpy as np
import pytest
from scipy import stats

from roscom_opt.errors import InvalidParameterError
from roscom_opt.experiments.statistics import (
    fraction_at_least, hedges_correction, hedges_g, n_for_power, t_interval, verdict, welch, welch_p, wilson_interval,
)

ROSCOM_J = [23.21, 13.65, 17.77, 17.31, 23.2]   # Fig. 7, the 5-seed Euler-map runs of 2026-12-13
ATACOM_J = [14.0, 15.65, 15.43, 14.05, 14.08]


def test_welch_matches_scipy_and_its_interval_matches_the_p_value():
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = rng.normal(0.3, 1.0, rng.integers(3, 25))
        b = rng.normal(0.0, 3.0, rng.integers(3, 25))
        test = welch(a, b)
        ref = stats.ttest_ind(a, b, equal_var=False)
        assert test.p == pytest.approx(ref.pvalue, rel=1e-10)
        assert test.t == pytest.approx(ref.statistic, rel=1e-10)
        low, high = ref.confidence_interval(0.95)
        assert (test.ci_low, test.ci_high) == (pytest.approx(low, rel=1e-9), pytest.approx(high, rel=1e-9))
        assert (test.p < 0.05) == (test.ci_low > 0 or test.ci_high < 0)


def test_welch_on_results_circle_gives_the_p_of_results_md():
    assert welch_p(ROSCOM_J, ATACOM_J) == pytest.approx(0.076, abs=0.001)


def test_welch_degenerate_cases():
    assert welch([0.0, 0.0, 0.0], [0.0, 0.0]).p == 1.0       # equal constants do not differ
    assert math.isnan(welch([0.0, 0.0], [1.0, 1.0]).p)       # different constants: no scale
    assert math.isnan(welch([1.0], [1.0, 2.0]).p)
    assert welch([1.0, np.nan, 3.0], [0.0, 1.0]).n_a == 2    # NaN seeds are left out


def test_hedges_g_by_hand():
    a, b = [1.0, 2.0, 3.0], [3.0, 4.0, 5.0]  # both sd 1, difference -2: d = -2
    g = hedges_g(a, b)
    j = math.gamma(2) / (math.sqrt(2) * math.gamma(1.5))  # df 4: J = 0.7979
    assert hedges_correction(4) == pytest.approx(j, rel=1e-12)
    assert g.d == pytest.approx(-2.0) and g.g == pytest.approx(-2.0 * j)
    assert g.ci_low < g.g < g.ci_high < 0.5
    # The interval inverts the noncentral t: at its ends the observed t sits at the 2.5% / 97.5% point.
    scale, t_obs = math.sqrt(2 / 3), -2.0 / math.sqrt(2 / 3)
    assert stats.nct.cdf(t_obs, 4, g.ci_low / j / scale) == pytest.approx(0.975, abs=1e-6)
    assert stats.nct.cdf(t_obs, 4, g.ci_high / j / scale) == pytest.approx(0.025, abs=1e-6)


def test_hedges_g_interval_covers_the_true_effect_about_95_percent_of_the_time():
    rng = np.random.default_rng(0)
    hits = sum(g.ci_low <= 0.8 <= g.ci_high
               for g in (hedges_g(rng.normal(0.8, 1, 8), rng.normal(0, 1, 8)) for _ in range(400)))
    assert 0.92 <= hits / 400 <= 0.98


def test_hedges_g_far_out_falls_back_to_the_normal_approximation():
    g = hedges_g([0.0396, 0.0398, 0.0394, 0.0395, 0.0397], [43.0, 40.0, 45.0, 41.0, 44.0])
    assert g.g < -20 and g.ci_low < g.g < g.ci_high < 0 and np.isfinite([g.ci_low, g.ci_high]).all()
    assert math.isnan(hedges_g([1.0, 1.0], [1.0, 1.0]).g)


def test_n_for_power_against_the_textbook_values():
    # Cohen (1988), two-sided alpha 0.05, power 0.8: d 0.5 -> 64 per group, d 0.8 -> 26, d 1.0 -> 17.
    assert n_for_power(0.5) == 64
    assert n_for_power(0.8) == 26
    assert n_for_power(1.0) == 17
    assert n_for_power(-1.0) == 17
    assert n_for_power(0.0) is None and n_for_power(float("nan")) is None


def test_wilson_interval_by_hand_and_at_the_ends():
    p = wilson_interval(2, 5)
    z = stats.norm.ppf(0.975)
    centre = (0.4 + z * z / 10) / (1 + z * z / 5)
    half = z * math.sqrt(0.4 * 0.6 / 5 + z * z / 100) / (1 + z * z / 5)
    assert (p.ci_low, p.ci_high) == (pytest.approx(centre - half), pytest.approx(centre + half))
    assert (p.ci_low, p.ci_high) == (pytest.approx(0.1176, abs=1e-4), pytest.approx(0.7693, abs=1e-4))
    five = wilson_interval(5, 5)
    assert five.ci_high == 1.0 and five.ci_low == pytest.approx(0.5655, abs=1e-4)
    assert wilson_interval(0, 5).ci_low == 0.0
    with pytest.raises(InvalidParameterError, match="k=6"):
        wilson_interval(6, 5)
    share = fraction_at_least(ROSCOM_J, 19.03)
    assert (share.k, share.n) == (2, 5)


def test_verdicts():
    lower = welch([1.0, 1.1, 0.9, 1.0], [2.0, 2.2, 1.9, 2.1])
    assert verdict(lower, "lower") == "reproduced"
    assert verdict(lower, "higher") == "refuted"
    assert verdict(welch(ROSCOM_J, ATACOM_J), "higher") == "inconclusive at n=5/5"
    same = welch([1.0, 1.01, 0.99, 1.0, 1.0], [1.0, 1.02, 0.98, 1.01, 0.99], confidence=0.90)
    assert verdict(same, "equal", margin=0.05) == "reproduced"
    assert verdict(welch([1.0, 1.1, 0.9, 1.0], [2.0, 2.2, 1.9, 2.1], 0.90), "equal", margin=0.05) == "refuted"
    with pytest.raises(InvalidParameterError, match="90%"):
        verdict(welch([1, 2], [1, 2]), "equal", margin=0.1)  # a 95% interval where TOST needs the 90% one
    with pytest.raises(InvalidParameterError, match="margin"):
        verdict(same, "equal")
    with pytest.raises(InvalidParameterError, match="direction"):
        verdict(lower, "bigger")


def test_t_interval_moved_but_plots_still_exports_it():
    from roscom_opt.experiments import plots

    assert plots.t_interval is t_interval and plots.welch_p is welch_p
    mean, half, n = t_interval([1.0, 2.0, 4.0])
    assert half == pytest.approx(stats.t.ppf(0.975, 2) * np.std([1, 2, 4], ddof=1) / math.sqrt(3))
