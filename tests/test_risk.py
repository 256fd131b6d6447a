"""roscom_opt.risk against docs/math.md (the specification), scipy, and Monte Carlo.

Reference values come from scipy.stats.norm computed here, independently of the
library (which uses scipy.special.ndtri/ndtr and its own pdf), and from the
sheet's literal numbers.

Monte Carlo conventions (all seeds fixed, so nothing flakes):
* a probability p_hat = k/n is tested with an exact Clopper-Pearson interval
  (scipy.stats.beta) at confidence 1 - ALPHA, ALPHA = 1e-6 (about 5 standard
  errors): "P >= eta" passes iff eta lies below the upper confidence limit,
  "P == eta" iff eta lies inside the two-sided interval;
* a Monte Carlo mean is tested within Z_MARGIN = 5 standard errors.
"""
import math

import numpy as np
import pytest
from scipy import optimize, stats

import roscom_opt as ro
from roscom_opt.errors import EmptyBandError, InvalidParameterError

risk = ro.risk
norm = stats.norm

ALPHA = 1e-6          # Clopper-Pearson: two-sided confidence 1 - ALPHA
Z_MARGIN = 5.0        # standard errors allowed on Monte Carlo means
N_MC = 400_000        # Monte Carlo noise draws per check (>= 2e5)


# ----------------------------------------------------------------------------- helpers
def clopper_pearson(k: int, n: int, alpha: float = ALPHA) -> tuple[float, float]:
    """Exact two-sided (1 - alpha) confidence interval of a binomial proportion k/n."""
    lo = 0.0 if k == 0 else stats.beta.ppf(alpha / 2, k, n - k + 1)
    hi = 1.0 if k == n else stats.beta.ppf(1 - alpha / 2, k + 1, n - k)
    return float(lo), float(hi)


def assert_prob_at_least(ok: np.ndarray, p: float, what: str = "") -> None:
    """The data do not reject P(ok) >= p: p is below the upper Clopper-Pearson limit."""
    k, n = int(np.count_nonzero(ok)), ok.size
    lo, hi = clopper_pearson(k, n)
    assert p <= hi, f"{what}: P_hat = {k / n:.6f} (CI [{lo:.6f}, {hi:.6f}], n={n}) is below {p}"


def assert_prob_close(ok: np.ndarray, p: float, what: str = "") -> None:
    """p lies inside the two-sided Clopper-Pearson interval of P(ok)."""
    k, n = int(np.count_nonzero(ok)), ok.size
    lo, hi = clopper_pearson(k, n)
    assert lo <= p <= hi, f"{what}: P_hat = {k / n:.6f} (CI [{lo:.6f}, {hi:.6f}], n={n}) excludes {p}"


def z(p):
    return norm.ppf(p)


def ref_kappa(eta: float, measure: str) -> float:
    """One-tail multiple of sigma, from the sheet's table, via scipy.stats.norm."""
    if measure == "var":
        return z(eta)
    if measure == "cvar":
        return norm.pdf(z(eta)) / (1.0 - eta)
    if measure == "cantelli":
        return math.sqrt(eta / (1.0 - eta))
    assert measure == "none"
    return 0.0


def ref_two_sided_kappa(eta: float, measure: str) -> float:
    """Per-tail multiple of the split equality bound: each tail gets (1 - eta) / 2."""
    tail = (1.0 - eta) / 2.0
    if measure == "var":
        return z(1.0 - tail)
    assert measure == "cvar"
    return norm.pdf(z(1.0 - tail)) / tail


def ref_exact_half_width(std: float, eta: float, delta: float) -> float:
    """w* solving Phi((delta - w)/sigma) - Phi((-delta - w)/sigma) = eta, by brentq."""
    def coverage_minus_eta(w):
        return norm.cdf((delta - w) / std) - norm.cdf((-delta - w) / std) - eta
    if coverage_minus_eta(0.0) == 0.0:
        return 0.0
    return optimize.brentq(coverage_minus_eta, 0.0, delta, xtol=1e-15, rtol=4 * np.finfo(float).eps)


ETAS = [0.5, 0.8, 0.9, 0.95, 0.99, 0.995, 0.999, 0.9999]
MEASURES = ["var", "cvar", "cantelli", "none"]

# ----------------------------------------------------------------------------- kappa and the inequality bound
# The sheet's literal numbers: (eta, measure, kappa).
SHEET_KAPPAS = [
    (0.99, "var", 2.326348), (0.99, "cvar", 2.665214), (0.99, "cantelli", 9.949874),
    (0.9, "var", 1.281552), (0.9, "cvar", 1.754983),
    (0.999, "var", 3.090232), (0.999, "cvar", 3.367090),
]


@pytest.mark.parametrize("eta, measure, expected", SHEET_KAPPAS)
def test_kappa_matches_the_sheets_numbers(eta, measure, expected):
    assert float(risk.kappa(eta, measure)) == pytest.approx(expected, abs=5e-7)


@pytest.mark.parametrize("measure", MEASURES)
@pytest.mark.parametrize("eta", ETAS)
def test_kappa_matches_scipy(eta, measure):
    assert float(risk.kappa(eta, measure)) == pytest.approx(ref_kappa(eta, measure), rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("measure", MEASURES)
@pytest.mark.parametrize("eta", [0.9, 0.99, 0.999])
@pytest.mark.parametrize("mean, std", [(0.0, 1.0), (0.3, 0.05), (-2.0, 0.7), (1.5, 0.0)])
def test_inequality_bound_matches_the_table(mean, std, eta, measure):
    """b = -mu - sigma*kappa for var/cvar/cantelli; 'none' ignores the noise: b = 0."""
    expected = 0.0 if measure == "none" else -mean - std * ref_kappa(eta, measure)
    assert float(risk.inequality_bound(mean, std, eta, measure)) == pytest.approx(expected, rel=1e-12, abs=1e-14)


def test_inequality_bound_sheet_example_numbers():
    # sigma = 0.05 (Fig. 6), mu = 0.01, eta = 0.99
    assert float(risk.inequality_bound(0.01, 0.05, 0.99, "var")) == pytest.approx(-0.01 - 0.05 * 2.326348, abs=1e-7)
    assert float(risk.inequality_bound(0.01, 0.05, 0.99, "cvar")) == pytest.approx(-0.01 - 0.05 * 2.665214, abs=1e-7)
    assert float(risk.inequality_bound(0.01, 0.05, 0.99, "cantelli")) == pytest.approx(-0.01 - 0.05 * 9.949874,
                                                                                       abs=1e-7)


def test_cvar_is_at_least_var_on_a_random_eta_grid():
    """CVaR >= VaR always, and both increase with eta (and so does Cantelli)."""
    rng = np.random.default_rng(11)
    eta = np.sort(np.concatenate([rng.uniform(1e-6, 1 - 1e-6, 2000), 1 - 10.0 ** -rng.uniform(1, 9, 500)]))
    k_var, k_cvar, k_cant = (risk.kappa(eta, m) for m in ("var", "cvar", "cantelli"))
    assert k_var.shape == eta.shape
    assert np.all(k_cvar >= k_var)
    assert np.all(k_cant >= k_var)
    assert np.all(np.diff(k_var) >= 0) and np.all(np.diff(k_cvar) >= 0) and np.all(np.diff(k_cant) >= 0)
    b_var = risk.inequality_bound(0.1, 0.3, eta, "var")
    b_cvar = risk.inequality_bound(0.1, 0.3, eta, "cvar")
    assert np.all(b_cvar <= b_var)      # CVaR is the more conservative (smaller) bound


def test_inequality_bound_is_vectorised_elementwise():
    rng = np.random.default_rng(3)
    mean, std = rng.normal(size=7), rng.uniform(0.0, 2.0, size=7)
    eta = np.array([0.6, 0.9, 0.95, 0.99, 0.995, 0.999, 0.9999])
    for measure in MEASURES:
        out = risk.inequality_bound(mean, std, eta, measure)
        assert out.shape == (7,)
        expected = [float(risk.inequality_bound(m, s, e, measure)) for m, s, e in zip(mean, std, eta)]
        np.testing.assert_allclose(out, expected, rtol=1e-14, atol=0)
        ref = [0.0 if measure == "none" else -m - s * ref_kappa(e, measure) for m, s, e in zip(mean, std, eta)]
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-14)
    # broadcasting a scalar eta over a (3, 1) x (1, 4) grid of means and stds
    out = risk.inequality_bound(np.zeros((3, 1)), np.ones((1, 4)), 0.99, "var")
    assert out.shape == (3, 4)
    np.testing.assert_allclose(out, -z(0.99))


# ----------------------------------------------------------------------------- Monte Carlo: Gaussian noise
@pytest.mark.parametrize("eta", [0.9, 0.99, 0.999])
@pytest.mark.parametrize("measure", ["var", "cvar", "cantelli"])
def test_gaussian_monte_carlo_inequality_holds_at_the_bound(measure, eta):
    """At g = b, P(g + eps <= 0) >= eta for eps ~ N(mu, sigma^2); VaR is exact: == eta."""
    mu, sigma = 0.2, 0.05
    eps = np.random.default_rng(1000 + int(eta * 1000)).normal(mu, sigma, N_MC)
    b = float(risk.inequality_bound(mu, sigma, eta, measure))
    safe = b + eps <= 0.0
    assert_prob_at_least(safe, eta, f"{measure} at eta={eta}")
    if measure == "var":
        assert_prob_close(safe, eta, f"VaR is exact at eta={eta}")


@pytest.mark.parametrize("eta", [0.9, 0.99])
def test_gaussian_monte_carlo_tail_mean_beyond_var_is_cvar(eta):
    """The mean of eps beyond its VaR is the CVaR: -b_cvar, within 5 MC standard errors."""
    mu, sigma = -0.1, 0.3
    eps = np.random.default_rng(77).normal(mu, sigma, 1_000_000)
    var_level = -float(risk.inequality_bound(mu, sigma, eta, "var"))
    tail = eps[eps >= var_level]
    assert tail.size == pytest.approx((1 - eta) * eps.size, rel=0.05)
    cvar_level = -float(risk.inequality_bound(mu, sigma, eta, "cvar"))
    se = tail.std(ddof=1) / math.sqrt(tail.size)
    assert abs(tail.mean() - cvar_level) <= Z_MARGIN * se, (tail.mean(), cvar_level, se)


# ----------------------------------------------------------------------------- Monte Carlo: non-Gaussian laws
def _law(name: str, mu: float, sigma: float, n: int, rng: np.random.Generator, eta: float) -> np.ndarray:
    """Draws of a law with mean mu and standard deviation sigma (exactly, in population)."""
    if name == "student_t3":            # Var(t_3) = 3
        return mu + sigma * rng.standard_t(3, n) / math.sqrt(3.0)
    if name == "uniform":               # Var(U(-1, 1)) = 1/3
        return mu + sigma * math.sqrt(3.0) * rng.uniform(-1.0, 1.0, n)
    if name == "bimodal":               # 0.5 N(-a, s^2) + 0.5 N(a, s^2), a^2 + s^2 = 1
        a, s = 0.9, math.sqrt(1 - 0.81)
        return mu + sigma * (rng.choice([-a, a], n) + s * rng.standard_normal(n))
    if name == "two_point":             # Cantelli's extremal law: atom k (prob 1/(1+k^2)) and -1/k
        k = math.sqrt(eta / (1 - eta)) * (1 + 1e-3)   # just beyond the Cantelli margin
        up = rng.random(n) < 1.0 / (1.0 + k * k)
        return mu + sigma * np.where(up, k, -1.0 / k)
    raise AssertionError(name)


LAWS = ["student_t3", "uniform", "bimodal", "two_point"]


@pytest.mark.parametrize("law", LAWS)
def test_non_gaussian_laws_have_the_stated_moments(law):
    x = _law(law, 0.4, 0.2, N_MC, np.random.default_rng(5), 0.9)
    assert x.mean() == pytest.approx(0.4, abs=Z_MARGIN * 0.2 / math.sqrt(N_MC))
    assert x.std() == pytest.approx(0.2, rel=0.05)


@pytest.mark.parametrize("eta", [0.9, 0.99, 0.999])
@pytest.mark.parametrize("law", LAWS)
def test_cantelli_holds_for_any_law_with_that_mean_and_std(law, eta):
    """P(violation) <= 1 - eta at g = b_cantelli for non-Gaussian noise.

    The two-point law sits just beyond the margin with P(violation) = 1/(1+k^2),
    a hair below 1 - eta, so a smaller kappa than Cantelli's would fail there.
    """
    mu, sigma = 0.4, 0.2
    eps = _law(law, mu, sigma, N_MC, np.random.default_rng(2024 + LAWS.index(law)), eta)
    b = float(risk.inequality_bound(mu, sigma, eta, "cantelli"))
    assert_prob_at_least(b + eps <= 0.0, eta, f"Cantelli, {law}, eta={eta}")


def test_gaussian_var_bound_breaks_for_student_t_at_0999():
    """Why Cantelli exists: with the same mean/std, heavy-tailed t_3 noise violates the
    Gaussian VaR bound at eta = 0.999 several times more often than 1 - eta allows."""
    eta, mu, sigma = 0.999, 0.0, 1.0
    eps = _law("student_t3", mu, sigma, N_MC, np.random.default_rng(99), eta)
    b_var = float(risk.inequality_bound(mu, sigma, eta, "var"))
    violated = b_var + eps > 0.0
    lo, _ = clopper_pearson(int(np.count_nonzero(violated)), violated.size)
    assert lo > 3 * (1 - eta), f"t_3 violation rate {violated.mean():.5f} should exceed 3*(1 - eta)"
    # the exact t_3 tail agrees: P(T3/sqrt(3) > z(0.999)) ~ 0.0064
    assert violated.mean() == pytest.approx(stats.t.sf(z(eta) * math.sqrt(3.0), 3), rel=0.1)
    # ... and Cantelli does hold for it
    b_cant = float(risk.inequality_bound(mu, sigma, eta, "cantelli"))
    assert_prob_at_least(b_cant + eps <= 0.0, eta, "Cantelli, t_3")


# ----------------------------------------------------------------------------- equality band: formulas
@pytest.mark.parametrize("measure, eta, expected", [
    ("var", 0.99, 2.575829), ("cvar", 0.99, 2.891949),
])
def test_two_sided_kappa_matches_the_sheet(measure, eta, expected):
    assert ref_two_sided_kappa(eta, measure) == pytest.approx(expected, abs=5e-7)   # the sheet vs scipy
    # band with mu = 0, sigma = 1 and a wide tolerance: hi = delta - kappa
    lo, hi = risk.equality_band(0.0, 1.0, eta, 10.0, measure)
    assert float(hi) == pytest.approx(10.0 - expected, abs=5e-7)
    assert float(lo) == pytest.approx(-10.0 + expected, abs=5e-7)


@pytest.mark.parametrize("measure", ["var", "cvar"])
@pytest.mark.parametrize("eta", [0.8, 0.9, 0.99, 0.999])
@pytest.mark.parametrize("mean, std, delta", [(0.0, 0.05, 0.2), (0.3, 0.1, 0.5), (-1.0, 0.02, 0.1)])
def test_split_band_formula(mean, std, delta, eta, measure):
    """-delta - mu + kappa*sigma <= f <= delta - mu - kappa*sigma."""
    k = ref_two_sided_kappa(eta, measure)
    if delta < k * std:
        pytest.skip("band empty here; covered by the empty-band tests")
    lo, hi = risk.equality_band(mean, std, eta, delta, measure)
    assert float(lo) == pytest.approx(-delta - mean + k * std, rel=1e-12, abs=1e-13)
    assert float(hi) == pytest.approx(delta - mean - k * std, rel=1e-12, abs=1e-13)


def test_exact_band_sheet_example():
    """delta = 0.2, sigma = 0.05, mu = 0, eta = 0.99: exact w* = 0.083683, split w = 0.071209."""
    lo, hi = risk.equality_band(0.0, 0.05, 0.99, 0.2, "exact")
    assert float(hi) == pytest.approx(0.083683, abs=5e-7)
    assert float(lo) == pytest.approx(-0.083683, abs=5e-7)
    assert float(risk.exact_half_width(0.05, 0.99, 0.2)) == pytest.approx(0.083683, abs=5e-7)
    lo_s, hi_s = risk.equality_band(0.0, 0.05, 0.99, 0.2, "var")
    assert float(hi_s) == pytest.approx(0.071209, abs=5e-7)
    assert float(lo_s) == pytest.approx(-0.071209, abs=5e-7)
    assert float(hi) > float(hi_s)      # exact is less conservative than split


@pytest.mark.parametrize("std, eta, delta", [
    (0.05, 0.99, 0.2), (0.05, 0.9, 0.2), (1.0, 0.5, 3.0), (0.01, 0.999, 0.04), (2.0, 0.95, 4.5),
    (0.3, 0.99, 0.3 * 2.5759), (1e-4, 0.99, 1.0), (0.05, 0.9999, 0.5),
])
def test_exact_half_width_solves_its_defining_equation(std, eta, delta):
    """exact_half_width against scipy.optimize.brentq on Phi((d-w)/s) - Phi((-d-w)/s) = eta."""
    w = float(risk.exact_half_width(std, eta, delta))
    assert w == pytest.approx(ref_exact_half_width(std, eta, delta), abs=1e-12 * max(delta, 1.0))
    coverage = norm.cdf((delta - w) / std) - norm.cdf((-delta - w) / std)
    assert coverage >= eta - 1e-12
    lo, hi = risk.equality_band(0.25, std, eta, delta, "exact")
    assert float(lo) == pytest.approx(-0.25 - w, abs=1e-14) and float(hi) == pytest.approx(-0.25 + w, abs=1e-14)


@pytest.mark.parametrize("eta", [0.9, 0.99, 0.999])
def test_exact_band_contains_the_split_band(eta):
    std, delta, mean = 0.05, 0.4, 0.1
    lo_e, hi_e = risk.equality_band(mean, std, eta, delta, "exact")
    for measure in ("var", "cvar"):
        lo, hi = risk.equality_band(mean, std, eta, delta, measure)
        assert lo_e < lo <= hi < hi_e


@pytest.mark.parametrize("measure, kappa_", [("var", 2.575829), ("exact", 2.575829), ("cvar", 2.891949)])
@pytest.mark.parametrize("mean", [0.0, 0.3, -1.2])
def test_zero_tolerance_returns_the_eta_band_edges(measure, kappa_, mean):
    """delta = 0 (the paper's circle): the eta-band [-mu - kappa*sigma, -mu + kappa*sigma] (Fig. 6)."""
    std = 0.05
    lo, hi = risk.equality_band(mean, std, 0.99, 0.0, measure)
    assert float(lo) == pytest.approx(-mean - kappa_ * std, abs=5e-8)
    assert float(hi) == pytest.approx(-mean + kappa_ * std, abs=5e-8)
    # independent of the sheet's rounding, at another eta
    k = ref_two_sided_kappa(0.9, "cvar" if measure == "cvar" else "var")
    lo, hi = risk.equality_band(mean, std, 0.9, 0.0, measure)
    assert (float(lo), float(hi)) == pytest.approx((-mean - k * std, -mean + k * std), rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("measure", ["var", "cvar", "exact"])
@pytest.mark.parametrize("delta", [0.0, 0.3])
def test_nonzero_mean_shifts_the_band(measure, delta):
    """The band for mean mu is the band for mean 0 moved by -mu (f + eps depends on f + mu only)."""
    std, eta = 0.05, 0.99
    lo0, hi0 = risk.equality_band(0.0, std, eta, delta, measure)
    for mu in (0.07, -0.5, 3.0):
        lo, hi = risk.equality_band(mu, std, eta, delta, measure)
        assert float(lo) == pytest.approx(float(lo0) - mu, abs=1e-12)
        assert float(hi) == pytest.approx(float(hi0) - mu, abs=1e-12)
    # the inequality bound shifts the same way
    for m in MEASURES[:3]:
        assert float(risk.inequality_bound(0.25, std, eta, m)) == pytest.approx(
            float(risk.inequality_bound(0.0, std, eta, m)) - 0.25, abs=1e-14)


@pytest.mark.parametrize("mean", [0.0, 0.3, -2.0])
def test_measure_none_ignores_the_noise(mean):
    """ATACOM's use: the band is [-delta, delta] and b = 0, whatever the noise's mean and std."""
    lo, hi = risk.equality_band(mean, 0.5, 0.99, 0.1, "none")
    assert (float(lo), float(hi)) == (-0.1, 0.1)
    assert float(risk.inequality_bound(mean, 0.5, 0.99, "none")) == 0.0


@pytest.mark.parametrize("measure", ["var", "cvar", "exact"])
def test_equality_band_is_vectorised_elementwise(measure):
    rng = np.random.default_rng(21)
    mean = rng.normal(size=6)
    std = rng.uniform(0.01, 0.1, size=6)
    eta = np.array([0.8, 0.9, 0.95, 0.99, 0.995, 0.999])
    delta = rng.uniform(0.4, 0.8, size=6)
    lo, hi = risk.equality_band(mean, std, eta, delta, measure)
    assert lo.shape == hi.shape == (6,)
    for i in range(6):
        lo_i, hi_i = risk.equality_band(mean[i], std[i], eta[i], delta[i], measure)
        assert lo[i] == pytest.approx(float(lo_i), abs=1e-14) and hi[i] == pytest.approx(float(hi_i), abs=1e-14)
        if measure == "exact":
            w = ref_exact_half_width(std[i], eta[i], delta[i])
        else:
            w = delta[i] - ref_two_sided_kappa(eta[i], measure) * std[i]
        assert lo[i] == pytest.approx(-mean[i] - w, abs=1e-12) and hi[i] == pytest.approx(-mean[i] + w, abs=1e-12)
    # zero tolerance, vectorised
    lo, hi = risk.equality_band(mean, std, eta, 0.0, measure)
    k = np.array([ref_two_sided_kappa(e, "cvar" if measure == "cvar" else "var") for e in eta])
    np.testing.assert_allclose(lo, -mean - k * std, rtol=1e-12)
    np.testing.assert_allclose(hi, -mean + k * std, rtol=1e-12)


# ----------------------------------------------------------------------------- equality band: Monte Carlo
@pytest.mark.parametrize("eta", [0.9, 0.99])
@pytest.mark.parametrize("measure", ["var", "cvar", "exact"])
def test_monte_carlo_band_edges_meet_eta(measure, eta):
    """At both band edges, P(|f + eps| <= delta) >= eta; for 'exact' it is == eta."""
    mu, sigma, delta = 0.05, 0.05, 0.2
    eps = np.random.default_rng(500 + int(100 * eta)).normal(mu, sigma, N_MC)
    lo, hi = (float(v) for v in risk.equality_band(mu, sigma, eta, delta, measure))
    assert lo < hi
    for edge in (lo, hi):
        inside = np.abs(edge + eps) <= delta
        assert_prob_at_least(inside, eta, f"{measure} edge {edge:.4f}")
        if measure == "exact":
            assert_prob_close(inside, eta, f"exact edge {edge:.4f}")
    # the middle of the band is safer still
    assert_prob_at_least(np.abs(0.5 * (lo + hi) + eps) <= delta, eta, "band centre")


def test_monte_carlo_just_outside_the_exact_band_fails():
    """The exact band is tight: 10% beyond its edge, the probability drops measurably below eta."""
    mu, sigma, delta, eta = 0.0, 0.05, 0.2, 0.99
    eps = np.random.default_rng(4).normal(mu, sigma, N_MC)
    _, hi = risk.equality_band(mu, sigma, eta, delta, "exact")
    outside = float(hi) + 0.1 * sigma
    inside = np.abs(outside + eps) <= delta
    _, upper = clopper_pearson(int(np.count_nonzero(inside)), inside.size)
    assert upper < eta


# ----------------------------------------------------------------------------- empty band
def ref_min_tolerance(std: float, eta: float, measure: str) -> float:
    if measure == "exact":      # 2 Phi(delta/sigma) - 1 >= eta
        return std * z((1 + eta) / 2)
    return std * ref_two_sided_kappa(eta, measure)   # delta - k sigma >= -delta + k sigma ... >= k sigma


@pytest.mark.parametrize("measure", ["var", "cvar", "exact"])
@pytest.mark.parametrize("mean, std, eta", [(0.0, 0.05, 0.99), (0.3, 0.2, 0.9), (-1.0, 0.01, 0.999)])
def test_empty_band_raises_naming_the_constraint_and_min_tolerance(measure, mean, std, eta):
    needed = ref_min_tolerance(std, eta, measure)
    with pytest.raises(EmptyBandError) as info:
        risk.equality_band(mean, std, eta, 0.5 * needed, measure, name="circle_radius")
    err = info.value
    assert isinstance(err, ValueError)
    assert "circle_radius" in str(err) and err.constraint == "circle_radius"
    assert err.min_tolerance == pytest.approx(needed, rel=1e-12)
    assert f"{err.min_tolerance:.6g}" in str(err)
    assert float(risk.minimum_tolerance(std, eta, measure)) == pytest.approx(needed, rel=1e-12)
    # delta = min_tolerance works (a band, not inverted) ...
    lo, hi = risk.equality_band(mean, std, eta, err.min_tolerance, measure, name="circle_radius")
    assert float(lo) <= float(hi)
    # (split: exactly the point -mu; exact: w* ~ sqrt(rounding) since the coverage is flat at w = 0)
    assert float(hi) - float(lo) <= (1e-6 if measure == "exact" else 1e-12) * std
    assert 0.5 * (float(lo) + float(hi)) == pytest.approx(-mean, abs=1e-12)
    # ... and slightly less fails
    with pytest.raises(EmptyBandError):
        risk.equality_band(mean, std, eta, err.min_tolerance * (1 - 1e-9), measure, name="circle_radius")


@pytest.mark.parametrize("measure", ["var", "cvar"])
def test_band_at_min_tolerance_is_never_inverted_by_rounding(measure):
    """At delta = minimum_tolerance the band collapses to the point -mu: lo <= hi for any inputs."""
    rng = np.random.default_rng(6)
    mean, std = rng.normal(size=3000) * 10, rng.uniform(1e-3, 3.0, 3000)
    eta = rng.uniform(0.5, 0.9999, 3000)
    delta = risk.minimum_tolerance(std, eta, measure)
    lo, hi = risk.equality_band(mean, std, eta, delta, measure)
    assert np.all(lo <= hi)


# ----------------------------------------------------------------------------- bad input
BAD_ETAS = [0.0, 1.0, -0.1, 1.5, float("nan"), float("inf")]
BAD_STDS = [-0.01, float("nan"), float("inf")]


@pytest.mark.parametrize("eta", BAD_ETAS)
@pytest.mark.parametrize("call", [
    lambda eta: risk.kappa(eta, "var"),
    lambda eta: risk.inequality_bound(0.0, 0.1, eta, "cvar"),
    lambda eta: risk.equality_band(0.0, 0.1, eta, 1.0, "var"),
    lambda eta: risk.equality_band(0.0, 0.1, eta, 1.0, "exact"),
    lambda eta: risk.minimum_tolerance(0.1, eta, "var"),
    lambda eta: risk.empirical_inequality_bound(np.arange(10.0), eta, "var"),
    lambda eta: risk.empirical_equality_band(np.arange(10.0), eta, 100.0, "var"),
], ids=["kappa", "inequality_bound", "equality_band", "equality_band_exact", "minimum_tolerance",
        "empirical_inequality_bound", "empirical_equality_band"])
def test_bad_eta_raises_invalid_parameter(call, eta):
    with pytest.raises(InvalidParameterError, match="eta") as info:
        call(eta)
    assert isinstance(info.value, ValueError)


def test_bad_eta_inside_an_array_is_caught():
    with pytest.raises(InvalidParameterError, match="eta"):
        risk.kappa(np.array([0.9, 0.99, 1.0]), "var")


@pytest.mark.parametrize("std", BAD_STDS)
@pytest.mark.parametrize("call", [
    lambda std: risk.inequality_bound(0.0, std, 0.99, "var"),
    lambda std: risk.inequality_bound(0.0, std, 0.99, "none"),
    lambda std: risk.equality_band(0.0, std, 0.99, 0.0, "cvar"),
    lambda std: risk.minimum_tolerance(std, 0.99, "exact"),
    lambda std: risk.inequality_bound(0.0, np.array([0.1, std]), 0.99, "var"),
], ids=["inequality_bound", "inequality_bound_none", "equality_band", "minimum_tolerance", "array"])
def test_bad_std_raises_invalid_parameter(call, std):
    with pytest.raises(InvalidParameterError, match="std") as info:
        call(std)
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("call", [
    lambda: risk.kappa(0.99, "gaussian"),
    lambda: risk.inequality_bound(0.0, 0.1, 0.99, "VaR"),
    lambda: risk.equality_band(0.0, 0.1, 0.99, 1.0, "bogus"),
    lambda: risk.minimum_tolerance(0.1, 0.99, "bogus"),
    lambda: risk.empirical_inequality_bound(np.arange(10.0), 0.9, "cantelli"),
    lambda: risk.empirical_equality_band(np.arange(10.0), 0.9, 10.0, "exact"),
], ids=["kappa", "inequality_bound", "equality_band", "minimum_tolerance", "empirical_ineq", "empirical_eq"])
def test_unknown_measure_raises_invalid_parameter(call):
    with pytest.raises(InvalidParameterError, match="measure") as info:
        call()
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("mean", [float("nan"), float("inf")])
def test_non_finite_mean_raises_invalid_parameter(mean):
    with pytest.raises(InvalidParameterError, match="mean"):
        risk.inequality_bound(mean, 0.1, 0.99, "var")
    with pytest.raises(InvalidParameterError, match="mean"):
        risk.equality_band(mean, 0.1, 0.99, 1.0, "var")


@pytest.mark.parametrize("tolerance", [-0.1, float("nan"), float("inf")])
def test_bad_tolerance_raises_invalid_parameter(tolerance):
    with pytest.raises(InvalidParameterError, match="tolerance"):
        risk.equality_band(0.0, 0.1, 0.99, tolerance, "var", name="c1")
    with pytest.raises(InvalidParameterError, match="tolerance"):
        risk.empirical_equality_band(np.random.default_rng(0).normal(size=100), 0.9, tolerance, "var")


@pytest.mark.parametrize("samples", [[1.0], [], [0.0, float("nan"), 1.0], [0.0, float("inf")]])
def test_bad_samples_raise_invalid_parameter(samples):
    with pytest.raises(InvalidParameterError, match="samples"):
        risk.empirical_inequality_bound(samples, 0.9, "var", name="h")
    with pytest.raises(InvalidParameterError, match="samples"):
        risk.empirical_equality_band(samples, 0.9, 1.0, "var", name="h")


# ----------------------------------------------------------------------------- empirical bounds
@pytest.mark.parametrize("n", [10, 101, 1000, 4567])
@pytest.mark.parametrize("eta", [0.5, 0.9, 0.95, 0.99])
def test_empirical_var_is_an_empirical_quantile(n, eta):
    """-b lies between numpy's inverted-CDF and 'higher' quantiles and at least a fraction eta
    of the samples are <= -b (the empirical inequality holds on its own data)."""
    s = np.random.default_rng(n).standard_t(4, n) * 0.3 + 1.0
    b = risk.empirical_inequality_bound(s, eta, "var")
    assert isinstance(b, float)
    assert np.quantile(s, eta, method="inverted_cdf") <= -b <= np.quantile(s, eta, method="higher")
    assert np.mean(s <= -b) >= eta
    assert -b in s


@pytest.mark.parametrize("n", [10, 101, 1000, 4567])
@pytest.mark.parametrize("eta", [0.5, 0.9, 0.99])
def test_empirical_cvar_is_the_mean_of_the_upper_tail(n, eta):
    s = np.random.default_rng(n + 1).normal(0.2, 0.1, n)
    var = -risk.empirical_inequality_bound(s, eta, "var")
    cvar = -risk.empirical_inequality_bound(s, eta, "cvar")
    srt = np.sort(s)
    assert cvar == pytest.approx(srt[np.searchsorted(srt, var):].mean(), rel=1e-12)
    assert var <= cvar <= srt[-1]


@pytest.mark.parametrize("tolerance", [0.0, 2.0])
@pytest.mark.parametrize("measure", ["var", "cvar"])
def test_empirical_equality_band_uses_the_two_tails(measure, tolerance):
    """Each tail gets (1 - eta)/2: the band is [-delta - lower, delta - upper] (edges -upper, -lower at delta=0)."""
    eta = 0.9
    s = np.random.default_rng(31).gumbel(0.1, 0.2, 2001)    # skewed: the two tails differ
    level = 1 - (1 - eta) / 2
    upper_q = np.quantile(s, level, method="higher")
    lower_q = np.quantile(s, 1 - level, method="lower")
    if measure == "var":
        upper, lower = upper_q, lower_q
    else:
        upper, lower = s[s >= upper_q].mean(), s[s <= lower_q].mean()
    lo, hi = risk.empirical_equality_band(s, eta, tolerance, measure)
    if tolerance == 0.0:
        assert (lo, hi) == pytest.approx((-upper, -lower), rel=1e-12)
    else:
        assert (lo, hi) == pytest.approx((-tolerance - lower, tolerance - upper), rel=1e-12)
    assert lo <= hi


@pytest.mark.parametrize("measure", ["var", "cvar"])
def test_empirical_empty_band_and_min_tolerance(measure):
    s = np.random.default_rng(12).normal(0.3, 0.05, 5000)
    with pytest.raises(EmptyBandError) as info:
        risk.empirical_equality_band(s, 0.99, 0.01, measure, name="table_height")
    err = info.value
    assert "table_height" in str(err) and err.constraint == "table_height"
    lo0, hi0 = risk.empirical_equality_band(s, 0.99, 0.0, measure)
    assert err.min_tolerance == pytest.approx((hi0 - lo0) / 2, rel=1e-12)    # half the eta-band width
    lo, hi = risk.empirical_equality_band(s, 0.99, err.min_tolerance, measure, name="table_height")
    assert lo <= hi and hi - lo <= 1e-12
    with pytest.raises(EmptyBandError):
        risk.empirical_equality_band(s, 0.99, err.min_tolerance * (1 - 1e-9), measure)


def test_empirical_empty_band_lists_every_measure():
    s = np.random.default_rng(12).normal(0.3, 0.05, 5000)
    with pytest.raises(EmptyBandError) as info:
        risk.empirical_equality_band(s, 0.99, 0.01, "var", name="table_height")
    listed = info.value.min_tolerances
    assert set(listed) == {"var", "cvar", "exact", "cantelli"}
    assert listed["var"] == info.value.min_tolerance
    # cvar from the same samples; exact and cantelli from their moments, as Samples tightens them
    lo, hi = risk.empirical_equality_band(s, 0.99, 0.0, "cvar")
    assert listed["cvar"] == pytest.approx((hi - lo) / 2, rel=1e-12)
    std = np.std(s, ddof=1)
    assert listed["cantelli"] == pytest.approx(std / math.sqrt(0.01), rel=1e-12)
    assert listed["exact"] == pytest.approx(float(risk.minimum_tolerance(std, 0.99, "exact")), rel=1e-12)
    assert all(f"{m} {v:.6g}" in str(info.value) for m, v in listed.items())


def test_empirical_min_tolerance_always_works():
    """Rounding must not turn 'the smallest tolerance that works' into one that does not."""
    for seed in range(200):
        s = np.random.default_rng(seed).normal(0.3, 0.05, 300)
        with pytest.raises(EmptyBandError) as info:
            risk.empirical_equality_band(s, 0.99, 1e-6, "var")
        lo, hi = risk.empirical_equality_band(s, 0.99, info.value.min_tolerance, "var")
        assert lo <= hi


@pytest.mark.parametrize("eta", [0.9, 0.99])
@pytest.mark.parametrize("measure", ["var", "cvar"])
def test_empirical_matches_gaussian_formulas_for_a_large_gaussian_sample(measure, eta):
    """n = 400k draws of N(0.2, 0.05^2): empirical bound == Gaussian formula within 5 sampling SEs.

    SE of the sample eta-quantile: sigma*sqrt(eta(1-eta)/n)/phi(z(eta)); SE of the sample
    CVaR: sd((eps - VaR)_+)/((1-eta) sqrt(n)) (asymptotic, Rockafellar-Uryasev form).
    """
    mu, sigma, n = 0.2, 0.05, N_MC
    eps = np.random.default_rng(13).normal(mu, sigma, n)

    def se(level):
        if measure == "var":
            return sigma * math.sqrt(level * (1 - level) / n) / norm.pdf(z(level))
        excess = np.maximum(eps - (mu + sigma * z(level)), 0.0)
        return excess.std() / ((1 - level) * math.sqrt(n))

    b = risk.empirical_inequality_bound(eps, eta, measure)
    assert abs(b - float(risk.inequality_bound(mu, sigma, eta, measure))) <= Z_MARGIN * se(eta)
    level = 1 - (1 - eta) / 2
    for tolerance in (0.0, 0.5):
        lo, hi = risk.empirical_equality_band(eps, eta, tolerance, measure)
        lo_g, hi_g = risk.equality_band(mu, sigma, eta, tolerance, measure)
        assert abs(lo - float(lo_g)) <= Z_MARGIN * se(level)
        assert abs(hi - float(hi_g)) <= Z_MARGIN * se(level)


@pytest.mark.parametrize("law", ["gaussian", "student_t3"])
@pytest.mark.parametrize("measure", ["var", "cvar"])
def test_empirical_bounds_hold_on_fresh_samples(measure, law):
    """Bounds fitted on N_FIT samples hold on N_MC fresh draws of the same law with prob >= eta.

    The coverage of a fitted empirical quantile is itself random (SD sqrt(eta(1-eta)/N_FIT)),
    so the margin is the Clopper-Pearson limit of the test draws plus 5 of those SDs.
    Student-t shows the empirical bound needs no Gaussian assumption.
    """
    eta, mu, sigma, n_fit = 0.95, 0.1, 0.2, 20_000
    rng = np.random.default_rng(41 + (law == "student_t3"))

    def draw(n):
        if law == "gaussian":
            return rng.normal(mu, sigma, n)
        return _law("student_t3", mu, sigma, n, rng, eta)

    fit_margin = Z_MARGIN * math.sqrt(eta * (1 - eta) / n_fit)
    b = risk.empirical_inequality_bound(draw(n_fit), eta, measure)
    fresh = draw(N_MC)
    assert_prob_at_least(b + fresh <= 0.0, eta - fit_margin, f"empirical {measure} inequality, {law}")

    delta = 4.0 * sigma
    lo, hi = risk.empirical_equality_band(draw(n_fit), eta, delta, measure)
    for edge in (lo, hi):
        assert_prob_at_least(np.abs(edge + fresh) <= delta, eta - fit_margin, f"empirical {measure} band, {law}")
