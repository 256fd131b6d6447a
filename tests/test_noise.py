"""roscom_opt.noise: Gaussian, Samples and OnlineGaussian turn themselves into risk.py's numbers.

All streams come from fixed seeds. Reference moments are numpy's mean and
std(ddof=1) of the same samples (numpy sums pairwise, so it is an independent,
accurate reference for Welford's recursion).
"""
import numpy as np
import pytest

import roscom_opt as ro
from roscom_opt.errors import EmptyBandError, InsufficientSamplesError, InvalidParameterError

risk = ro.risk
INEQ_MEASURES = ["var", "cvar", "cantelli", "none"]
EQ_MEASURES = ["var", "cvar", "exact", "cantelli", "none"]


# ----------------------------------------------------------------------------- Gaussian
@pytest.mark.parametrize("kwargs, argument", [
    (dict(mean=float("nan"), std=0.1), "mean"),
    (dict(mean=float("inf"), std=0.1), "mean"),
    (dict(mean=0.0, std=-0.1), "std"),
    (dict(mean=0.0, std=float("nan")), "std"),
    (dict(mean=0.0, std=float("inf")), "std"),
])
def test_gaussian_rejects_bad_parameters(kwargs, argument):
    with pytest.raises(InvalidParameterError, match=argument) as info:
        ro.Gaussian(**kwargs)
    assert isinstance(info.value, ValueError)


def test_gaussian_defaults_and_moments():
    assert ro.Gaussian().moments() == (0.0, 0.0)
    g = ro.Gaussian(0.3, 0.05)
    assert g.moments() == (0.3, 0.05)
    assert g.center() == -0.3
    assert isinstance(g, ro.NoiseModel)


@pytest.mark.parametrize("eta", [0.9, 0.99, 0.999])
@pytest.mark.parametrize("measure", INEQ_MEASURES)
def test_gaussian_inequality_bound_matches_risk(measure, eta):
    g = ro.Gaussian(0.02, 0.05)
    b = g.inequality_bound(eta, measure)
    assert isinstance(b, float)
    assert b == float(risk.inequality_bound(0.02, 0.05, eta, measure))


@pytest.mark.parametrize("eta", [0.9, 0.99, 0.999])
def test_gaussian_exact_on_an_inequality_is_var(eta):
    """For Gaussian noise VaR is exact, so 'exact' on an inequality is VaR (risk.py has no 'exact' there)."""
    g = ro.Gaussian(-0.1, 0.2)
    assert g.inequality_bound(eta, "exact") == g.inequality_bound(eta, "var")
    assert g.inequality_bound(eta, "exact") == pytest.approx(0.1 - 0.2 * float(risk.kappa(eta, "var")))


@pytest.mark.parametrize("tolerance", [0.0, 0.6])     # 0.6 > Chebyshev's 10 sigma = 0.5
@pytest.mark.parametrize("measure", EQ_MEASURES)
def test_gaussian_equality_band_matches_risk(measure, tolerance):
    g = ro.Gaussian(0.01, 0.05)
    lo, hi = g.equality_band(0.99, tolerance, measure, name="circle")
    assert isinstance(lo, float) and isinstance(hi, float)
    assert (lo, hi) == tuple(float(v) for v in risk.equality_band(0.01, 0.05, 0.99, tolerance, measure))


def test_gaussian_empty_band_names_the_constraint():
    with pytest.raises(EmptyBandError, match="table_height") as info:
        ro.Gaussian(0.0, 0.05).equality_band(0.99, 0.01, "var", name="table_height")
    assert info.value.min_tolerance == pytest.approx(0.05 * 2.575829, abs=1e-6)


def test_gaussian_unknown_measure_raises():
    with pytest.raises(InvalidParameterError, match="measure"):
        ro.Gaussian(0.0, 0.1).inequality_bound(0.99, "bogus")
    with pytest.raises(InvalidParameterError, match="measure"):
        ro.Gaussian(0.0, 0.1).equality_band(0.99, 1.0, "bogus", name="c")


# ----------------------------------------------------------------------------- Samples
@pytest.fixture(scope="module")
def skewed_samples():
    return np.random.default_rng(17).gamma(2.0, 0.05, 5000) - 0.1


def test_samples_moments_use_ddof_1(skewed_samples):
    s = ro.Samples(skewed_samples)
    mean, std = s.moments()
    assert mean == pytest.approx(np.mean(skewed_samples), rel=1e-14)
    assert std == pytest.approx(np.std(skewed_samples, ddof=1), rel=1e-14)
    assert std != pytest.approx(np.std(skewed_samples, ddof=0), rel=1e-6)
    assert ro.Samples([1.0, 3.0]).moments() == (2.0, pytest.approx(np.sqrt(2.0)))
    assert ro.Samples(np.ones((3, 2))).moments() == (1.0, 0.0)        # any shape, flattened


@pytest.mark.parametrize("values", [[], [1.0], [0.0, float("nan")], [1.0, float("inf"), 2.0]])
def test_samples_rejects_bad_values(values):
    with pytest.raises(InvalidParameterError, match="Samples"):
        ro.Samples(values)


@pytest.mark.parametrize("eta", [0.9, 0.99])
@pytest.mark.parametrize("measure", ["var", "cvar"])
def test_samples_inequality_uses_the_empirical_bound(skewed_samples, measure, eta):
    s = ro.Samples(skewed_samples)
    b = s.inequality_bound(eta, measure)
    assert b == risk.empirical_inequality_bound(skewed_samples, eta, measure)
    # ... which differs from the Gaussian bound of the same moments (the samples are skewed)
    assert b != pytest.approx(float(risk.inequality_bound(*s.moments(), eta, measure)), rel=1e-3)


def test_samples_exact_on_an_inequality_is_empirical_var(skewed_samples):
    s = ro.Samples(skewed_samples)
    assert s.inequality_bound(0.99, "exact") == risk.empirical_inequality_bound(skewed_samples, 0.99, "var")


@pytest.mark.parametrize("eta", [0.9, 0.99, 0.999])
def test_samples_cantelli_uses_the_sample_moments(skewed_samples, eta):
    s = ro.Samples(skewed_samples)
    mean, std = np.mean(skewed_samples), np.std(skewed_samples, ddof=1)
    expected = -mean - std * np.sqrt(eta / (1 - eta))
    assert s.inequality_bound(eta, "cantelli") == pytest.approx(expected, rel=1e-12)
    assert s.inequality_bound(eta, "none") == 0.0


@pytest.mark.parametrize("tolerance", [0.0, 0.5])
@pytest.mark.parametrize("measure", ["var", "cvar"])
def test_samples_equality_band_uses_the_empirical_band(skewed_samples, measure, tolerance):
    s = ro.Samples(skewed_samples)
    assert s.equality_band(0.95, tolerance, measure, name="c") == risk.empirical_equality_band(
        skewed_samples, 0.95, tolerance, measure, name="c")


def test_samples_exact_equality_band_uses_the_sample_moments(skewed_samples):
    s = ro.Samples(skewed_samples)
    mean, std = np.mean(skewed_samples), np.std(skewed_samples, ddof=1)
    lo, hi = s.equality_band(0.95, 0.5, "exact", name="c")
    lo_r, hi_r = risk.equality_band(mean, std, 0.95, 0.5, "exact")
    assert (lo, hi) == pytest.approx((float(lo_r), float(hi_r)), rel=1e-12)


def test_samples_empty_band_names_the_constraint(skewed_samples):
    with pytest.raises(EmptyBandError, match="rim") as info:
        ro.Samples(skewed_samples).equality_band(0.99, 1e-4, "var", name="rim")
    assert info.value.constraint == "rim"


# ----------------------------------------------------------------------------- OnlineGaussian
def _stream(n, mean=0.0, std=1.0, seed=0):
    return np.random.default_rng(seed).normal(mean, std, n)


def _feed(est, xs):
    for x in xs:
        est.update(x)
    return est


@pytest.mark.parametrize("kwargs", [dict(window=1), dict(window=0), dict(min_samples=1),
                                    dict(window=10, min_samples=11)])
def test_online_rejects_bad_configuration(kwargs):
    """window < 2, min_samples < 2, and min_samples > window (it could never become ready)."""
    with pytest.raises(InvalidParameterError):
        ro.OnlineGaussian(**kwargs)


def test_online_welford_matches_numpy_on_a_stream():
    """Unwindowed: at every 97th step and at the end, (mean, std) == numpy's, rel. error < 1e-10."""
    xs = _stream(10_000, mean=3.0, std=2.0, seed=1)
    est = ro.OnlineGaussian(min_samples=2)
    for i, x in enumerate(xs, start=1):
        est.update(x)
        if i >= 2 and (i % 97 == 0 or i == xs.size or i < 5):
            mean, std = est.moments()
            assert mean == pytest.approx(np.mean(xs[:i]), rel=1e-10)
            assert std == pytest.approx(np.std(xs[:i], ddof=1), rel=1e-10)
    assert est.count == est.n_effective == 10_000


@pytest.mark.parametrize("window", [2, 7, 64, 1000])
def test_online_window_matches_numpy_on_the_last_w_samples(window):
    """Windowed: (mean, std) == numpy on the last W samples, before the window fills and after many wraps."""
    xs = _stream(6000, mean=-1.0, std=0.5, seed=window)
    est = ro.OnlineGaussian(window=window, min_samples=2)
    checked_before_full = checked_after_wraps = 0
    for i, x in enumerate(xs, start=1):
        est.update(x)
        if i >= 2 and (i < 2 * window + 3 or i % 53 == 0):
            ref = xs[max(0, i - window):i]
            mean, std = est.moments()
            assert est.n_effective == min(i, window)
            assert mean == pytest.approx(np.mean(ref), rel=1e-9, abs=1e-12)
            assert std == pytest.approx(np.std(ref, ddof=1), rel=1e-8)
            checked_before_full += i < window
            checked_after_wraps += i > 5 * window
    assert checked_after_wraps > 0 and (window == 2 or checked_before_full > 0)
    assert est.count == xs.size            # the total seen, the window holding the latest W


def test_online_window_forgets_old_samples():
    """A level shift is tracked by a window and diluted without one."""
    xs = np.concatenate([_stream(500, 0.0, 0.1, seed=3), _stream(100, 5.0, 0.1, seed=4)])
    windowed = _feed(ro.OnlineGaussian(window=100, min_samples=2), xs)
    full = _feed(ro.OnlineGaussian(min_samples=2), xs)
    assert windowed.moments()[0] == pytest.approx(np.mean(xs[-100:]), rel=1e-10)
    assert windowed.moments()[1] == pytest.approx(np.std(xs[-100:], ddof=1), rel=1e-8)
    assert full.moments()[0] == pytest.approx(np.mean(xs), rel=1e-10)


@pytest.mark.parametrize("window", [None, 50, 1000])
def test_online_is_stable_with_a_large_offset(window):
    """mean 1e6, std 1e-3: the naive E[x^2] - E[x]^2 loses every digit here (std relative error >> 1).

    float64 holds x only to ~1e-10 absolute, i.e. ~1e-7 of std; Welford's running mean drifts by a random
    walk of such roundings, so we ask: std within 1e-4 relative, mean within 1e-4 std, over 30000 samples
    (30 wraps of a 1000-window, 600 of a 50-window).
    """
    xs = _stream(30_000, mean=1e6, std=1e-3, seed=5)
    naive_var = (np.sum(xs * xs) - xs.size * np.mean(xs) ** 2) / (xs.size - 1)
    assert abs(np.sqrt(abs(naive_var)) - np.std(xs, ddof=1)) > 0.1 * np.std(xs, ddof=1)   # the trap is real
    est = ro.OnlineGaussian(window=window, min_samples=2)
    for i, x in enumerate(xs, start=1):
        est.update(x)
        if i >= 10 and i % 499 == 0:
            ref = xs[max(0, i - window):i] if window else xs[:i]
            mean, std = est.moments()
            ref_std = np.std(ref, ddof=1)
            assert abs(std - ref_std) <= 1e-4 * ref_std, (i, std, ref_std)
            assert abs(mean - np.mean(ref)) <= 1e-4 * ref_std, (i, mean, np.mean(ref))


@pytest.mark.parametrize("window", [None, 20])
def test_online_uses_the_prior_before_min_samples(window):
    prior = ro.Gaussian(0.5, 0.2)
    est = ro.OnlineGaussian(window=window, min_samples=10, prior=prior)
    assert not est.ready and est.moments() == (0.5, 0.2)
    xs = _stream(10, mean=-3.0, std=0.01, seed=6)
    _feed(est, xs[:9])
    assert not est.ready and est.n_effective == 9
    assert est.moments() == (0.5, 0.2)
    assert est.inequality_bound(0.99, "var") == prior.inequality_bound(0.99, "var")
    assert est.equality_band(0.99, 1.0, "exact", name="c") == prior.equality_band(0.99, 1.0, "exact", name="c")
    est.update(xs[9])
    assert est.ready
    assert est.moments() == (pytest.approx(np.mean(xs), rel=1e-12), pytest.approx(np.std(xs, ddof=1), rel=1e-9))
    assert est.center() == pytest.approx(-np.mean(xs), rel=1e-12)


@pytest.mark.parametrize("window", [None, 20])
def test_online_without_prior_raises_insufficient_samples(window):
    est = ro.OnlineGaussian(window=window, min_samples=10)
    _feed(est, _stream(9, seed=7))
    for call in (est.moments, lambda: est.inequality_bound(0.99, "var"),
                 lambda: est.equality_band(0.99, 1.0, "var", name="c")):
        with pytest.raises(InsufficientSamplesError, match="min_samples") as info:
            call()
        assert isinstance(info.value, ValueError)
    est.update(0.0)
    est.moments()           # ready now


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_online_rejects_non_finite_samples_and_keeps_its_state(bad):
    xs = _stream(40, seed=8)
    est = _feed(ro.OnlineGaussian(window=16, min_samples=2), xs)
    before = est.moments()
    with pytest.raises(InvalidParameterError, match="finite"):
        est.update(bad)
    assert est.count == 40 and est.moments() == before


@pytest.mark.parametrize("window", [None, 16])
def test_online_reset_clears_the_estimate(window):
    est = _feed(ro.OnlineGaussian(window=window, min_samples=5), _stream(100, mean=10.0, std=3.0, seed=9))
    est.reset()
    assert est.count == 0 and est.n_effective == 0 and not est.ready
    with pytest.raises(InsufficientSamplesError):
        est.moments()
    fresh = _stream(37, mean=-2.0, std=0.1, seed=10)
    _feed(est, fresh)
    ref = fresh[-window:] if window else fresh
    assert est.moments()[0] == pytest.approx(np.mean(ref), rel=1e-10)
    assert est.moments()[1] == pytest.approx(np.std(ref, ddof=1), rel=1e-8)


def test_online_bounds_follow_the_estimate():
    xs = _stream(2000, mean=0.05, std=0.02, seed=11)
    est = _feed(ro.OnlineGaussian(min_samples=30), xs)
    mean, std = np.mean(xs), np.std(xs, ddof=1)
    for measure in ("var", "cvar", "cantelli"):
        assert est.inequality_bound(0.99, measure) == pytest.approx(
            float(risk.inequality_bound(mean, std, 0.99, measure)), rel=1e-9)
    assert est.inequality_bound(0.99, "exact") == est.inequality_bound(0.99, "var")
    lo, hi = est.equality_band(0.99, 0.2, "exact", name="c")
    lo_r, hi_r = risk.equality_band(mean, std, 0.99, 0.2, "exact")
    assert (lo, hi) == pytest.approx((float(lo_r), float(hi_r)), rel=1e-9)
