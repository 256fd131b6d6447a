"""The statistics a claims table is decided by, against scipy and against cases worked by hand."""
import math

import numpy as np
import pytest
from scipy import stats

from roscom_opt.errors import InvalidParameterError
from roscom_opt.experiments.statistics import (
    fisher_exact, fraction_at_least, hedges_correction, hedges_g, holm, n_for_power, permutation_test, ratio_interval,
    t_interval, tost, tost_margin_for_power, two_look_false_positive_rate, verdict, welch, welch_p, wilson_interval,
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


def _power_by_hand(effect, n, alpha=0.05):
    df, ncp = 2 * n - 2, effect * math.sqrt(n / 2)
    crit = stats.t.ppf(1 - alpha / 2, df)
    return stats.nct.sf(crit, df, ncp) + stats.nct.cdf(-crit, df, ncp)


@pytest.mark.parametrize("effect", [0.11, 0.123, 0.25, 1.9])
def test_n_for_power_is_the_exact_smallest_n_also_above_64(effect):
    n = n_for_power(effect)
    assert _power_by_hand(effect, n) >= 0.8 > _power_by_hand(effect, n - 1)


def test_permutation_test_matches_scipy_exactly_when_enumerated():
    rng = np.random.default_rng(5)
    for _ in range(10):
        a = np.where(rng.random(5) < 0.5, 0.0, rng.exponential(1e-3, 5))   # zero-inflated, as violation rates
        b = rng.exponential(2e-3, 5)
        ours = permutation_test(a, b)
        ref = stats.permutation_test((a, b), lambda x, y: np.mean(x) - np.mean(y), permutation_type="independent",
                                     n_resamples=np.inf, alternative="two-sided")
        assert ours.exact and ours.resamples == 252
        assert ours.p == pytest.approx(ref.pvalue, rel=1e-12)


def test_resampled_permutation_p_agrees_with_scipy_within_monte_carlo_error_and_is_seeded():
    rng = np.random.default_rng(6)
    a, b = rng.normal(0.0, 1.0, 8), rng.normal(0.8, 1.0, 8)
    ours = permutation_test(a, b, resamples=10_000, seed=1)
    exact = stats.permutation_test((a, b), lambda x, y: np.mean(x) - np.mean(y), permutation_type="independent",
                                   n_resamples=np.inf).pvalue  # all 12,870 relabellings
    assert not ours.exact and abs(ours.p - exact) < 4 * math.sqrt(exact * (1 - exact) / 10_000) + 1e-4
    assert permutation_test(a, b, resamples=10_000, seed=1).p == ours.p


def test_arms_that_do_not_overlap_get_a_small_permutation_p_where_welch_cannot():
    roscom = [0.0] * 10      # the zero-inflated case of the issue: ROSCOM at 0, the baseline clearly above
    cpo = [0.32, 0.35, 0.41, 0.38, 0.43, 0.36, 0.40, 0.33, 0.39, 0.42]
    assert permutation_test(roscom, cpo).p < 2e-5
    assert welch(roscom, cpo).p < 1e-9  # here Welch agrees; with 5 zero-inflated seeds a side it cannot:
    assert permutation_test([0, 0, 0, 0, 1e-4], [0.3, 0.4, 0.35, 0.45, 0.5]).p == pytest.approx(2 / 252)


def test_the_permutation_test_keeps_its_level_under_the_null():
    rng = np.random.default_rng(7)
    rejections = 0
    trials = 2000
    for _ in range(trials):
        pooled = np.where(rng.random(10) < 0.6, 0.0, rng.exponential(1.0, 10))
        rejections += permutation_test(pooled[:5], pooled[5:]).p < 0.05
    rate = rejections / trials
    assert rate <= 0.05 + 3 * math.sqrt(0.05 * 0.95 / trials)


def test_fisher_matches_scipy():
    assert fisher_exact(12, 20, 0, 20).p == pytest.approx(4.5e-5, rel=0.01)
    for table in ([[3, 2], [0, 5]], [[10, 10], [9, 11]], [[0, 5], [0, 5]], [[7, 3], [1, 9]], [[20, 0], [0, 20]]):
        (ka, fa), (kb, fb) = table
        assert fisher_exact(ka, ka + fa, kb, kb + fb).p == pytest.approx(stats.fisher_exact(table).pvalue, rel=1e-9)
    with pytest.raises(InvalidParameterError, match="k_b"):
        fisher_exact(1, 2, 3, 2)


def test_fisher_keeps_its_level_under_the_null():
    # Its exact size: every outcome of two arms of 10 seeds that each reach the goal with probability 0.4.
    size = sum(stats.binom.pmf(ka, 10, 0.4) * stats.binom.pmf(kb, 10, 0.4)
               for ka in range(11) for kb in range(11) if fisher_exact(ka, 10, kb, 10).p < 0.05)
    assert 0.0 < size <= 0.05  # Fisher is conservative: at most the level


def test_tost_p_against_two_scipy_one_sided_welch_tests():
    rng = np.random.default_rng(9)
    a, b = rng.normal(0.1, 1.0, 12), rng.normal(0.0, 1.5, 9)
    result = tost(a, b, margin=1.2)
    lower = stats.ttest_ind(a + 1.2, b, equal_var=False, alternative="greater").pvalue
    upper = stats.ttest_ind(a - 1.2, b, equal_var=False, alternative="less").pvalue
    assert result.p_lower == pytest.approx(lower, rel=1e-9) and result.p_upper == pytest.approx(upper, rel=1e-9)
    assert result.p == pytest.approx(max(lower, upper), rel=1e-12)
    assert (result.p < 0.05) == (-1.2 < result.ci_low and result.ci_high < 1.2)


def test_tost_level_at_the_margin_and_power_at_the_planned_margin():
    rng = np.random.default_rng(10)
    n, trials = 10, 1500
    margin = tost_margin_for_power(1.0, n)
    at_margin = sum(tost(rng.normal(margin, 1, n), rng.normal(0, 1, n), margin).p < 0.05 for _ in range(trials))
    assert at_margin / trials <= 0.05 + 3 * math.sqrt(0.05 * 0.95 / trials)
    at_zero = sum(tost(rng.normal(0, 1, n), rng.normal(0, 1, n), margin).p < 0.05 for _ in range(trials))
    assert at_zero / trials == pytest.approx(0.8, abs=0.05)
    assert tost_margin_for_power(1.0, 10) == pytest.approx(1.370, abs=1e-3)


def test_holm_by_hand_and_its_familywise_level():
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, float("nan"), 0.01])[2] == pytest.approx(0.02) and math.isnan(holm([0.5, float("nan")])[1])
    rng = np.random.default_rng(11)
    trials = 20_000
    any_rejected = np.mean([min(holm(rng.random(5))) < 0.05 for _ in range(trials)])
    assert any_rejected <= 0.05 + 3 * math.sqrt(0.05 * 0.95 / trials)


def test_ratio_interval_covers_the_true_ratio_and_places_a_claimed_one():
    rng = np.random.default_rng(12)
    covered = 0
    trials = 300
    for _ in range(trials):
        r = ratio_interval(rng.exponential(0.5, 15), rng.exponential(1.0, 15), resamples=4000, seed=int(rng.integers(1e9)))
        covered += r.ci_low <= 0.5 <= r.ci_high
    assert covered / trials == pytest.approx(0.95, abs=0.05)  # the percentile bootstrap is approximate at n=15
    r = ratio_interval([1e-4, 2e-4, 0.0, 1e-4, 3e-4], [2e-3, 1e-3, 3e-3, 2e-3, 2.5e-3], resamples=20_000)
    assert r.ratio == pytest.approx(0.07 / 1.05 * 1.0, rel=1e-9) and r.place(0.5) == "above" and r.place(0.01) == "below"
    assert ratio_interval([0.0] * 5, [1.0, 2.0, 1.5, 1.0, 2.0]).ci_high == 0.0


def test_the_two_look_design_of_fig10_needs_a_lower_level_per_look():
    assert two_look_false_positive_rate(0.05, 5, 15) == pytest.approx(0.084, abs=0.006)
    assert two_look_false_positive_rate(0.030, 5, 15) == pytest.approx(0.05, abs=0.006)
