"""Statistics over seeds: the numbers a claims table is decided by.

Every function takes per-seed values (one number per run) and ignores NaNs.

- :func:`t_interval`: mean and Student-t confidence half-width.
- :func:`welch`: Welch's two-sided t-test and the confidence interval of the difference of means,
  which is what a verdict is taken from (:func:`verdict`).
- :func:`hedges_g`: the effect size, with a confidence interval.
- :func:`n_for_power`: seeds per arm a two-sided Welch test needs to detect a given effect.
- :func:`wilson_interval`: a proportion's confidence interval (the fraction of seeds in a mode).
- :func:`permutation_test`: the two-sided difference-in-means permutation test, for rates that are
  often exactly zero (docs/protocol.md says why not Welch there).
- :func:`fisher_exact`: Fisher's exact test of two fractions (k of n seeds).
- :func:`tost`: two one-sided Welch tests of equivalence within a margin, and its p.
- :func:`holm`: Holm's step-down adjustment of a family's p values.
- :func:`ratio_interval`: a ratio of means with a percentile bootstrap interval (the paper's sizes).
- :func:`tost_margin_for_power`, :func:`two_look_false_positive_rate`: what a design can decide.

**Why Hedges' g.** Cohen's d, the difference of means over the pooled standard deviation, is biased
away from zero at small n (by a factor of about ``1 + 3 / (4 df - 1)``: 10% at 5 seeds per arm).
Hedges' g is d times the exact correction ``J(df) = Gamma(df/2) / (sqrt(df/2) Gamma((df-1)/2))``, so
it is the nearly unbiased version of the same scale, and at 20 seeds the two agree to 2%. Its
confidence interval is exact under normality with equal variances: the observed t statistic is
noncentral-t distributed with noncentrality ``delta / sqrt(1/n1 + 1/n2)``, and the interval inverts
that distribution (Steiger and Fouladi 1997), then scales by ``J(df)``. The equal-variance
assumption is exactly what the circle's cost violates (ROSCOM's c_avg spreads 10x less than
ATACOM's), so g describes the size of a difference and is never what decides a verdict: that is
Welch's test, which does not assume equal variances.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from ..errors import InvalidParameterError


class _Record:
    """A test's result as a frozen dataclass that also serialises to a plain dict (claims.json)."""

    def to_dict(self) -> dict:
        return asdict(self)


def finite(values: Sequence[float]) -> np.ndarray:
    """The finite entries of ``values`` as a flat float array."""
    a = np.asarray(values, dtype=float).ravel()
    return a[np.isfinite(a)]


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise InvalidParameterError(f"confidence must lie in (0, 1), got {confidence!r}")


def t_interval(values, confidence: float = 0.95, axis: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(mean, half_width, n)`` of a Student-t confidence interval over ``axis``, ignoring NaNs.

    ``half_width = t_{(1+confidence)/2, n-1} * s / sqrt(n)`` with ``s`` the sample standard deviation
    (ddof 1); NaN where fewer than two finite values are left.
    """
    from scipy import stats

    _check_confidence(confidence)
    a = np.asarray(values, dtype=float)
    n = np.sum(np.isfinite(a), axis=axis)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(a, axis=axis)
        sd = np.nanstd(a, axis=axis, ddof=1)
        t = stats.t.ppf(0.5 + confidence / 2.0, np.maximum(n - 1, 1))
        half = np.where(n >= 2, t * sd / np.sqrt(np.maximum(n, 1)), np.nan)
    return mean, half, n


@dataclass(frozen=True)
class WelchResult(_Record):
    """Welch's test of ``mean(a) == mean(b)``: ``diff = mean(a) - mean(b)`` and its interval."""

    n_a: int
    n_b: int
    mean_a: float
    mean_b: float
    diff: float
    ci_low: float
    ci_high: float
    t: float
    df: float
    p: float
    confidence: float


def welch(a: Sequence[float], b: Sequence[float], confidence: float = 0.95) -> WelchResult:
    """Welch's two-sided t-test of equal means and the Welch-Satterthwaite interval of
    ``mean(a) - mean(b)``. The interval excludes 0 exactly when ``p < 1 - confidence``.

    With fewer than two finite values on a side everything but the means is NaN. When both sides
    have zero spread the test is undefined (NaN), except that equal constants give p = 1: two arms
    that are 0 on every seed (a violation rate, say) do not differ.
    """
    from scipy import stats

    _check_confidence(confidence)
    a, b = finite(a), finite(b)
    nan = float("nan")
    mean_a = float(a.mean()) if len(a) else nan
    mean_b = float(b.mean()) if len(b) else nan
    if len(a) < 2 or len(b) < 2:
        return WelchResult(len(a), len(b), mean_a, mean_b, mean_a - mean_b, nan, nan, nan, nan, nan, confidence)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    diff = mean_a - mean_b
    se = math.sqrt(va + vb)
    if se == 0.0:
        p = 1.0 if diff == 0.0 else nan
        return WelchResult(len(a), len(b), mean_a, mean_b, diff, diff, diff, nan, nan, p, confidence)
    df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    t = diff / se
    p = float(2.0 * stats.t.sf(abs(t), df))
    half = float(stats.t.ppf(0.5 + confidence / 2.0, df) * se)
    return WelchResult(len(a), len(b), mean_a, mean_b, diff, diff - half, diff + half, float(t), float(df), p,
                       confidence)


def welch_p(a: Sequence[float], b: Sequence[float]) -> float:
    """Two-sided p-value of Welch's t-test that ``a`` and ``b`` have the same mean (NaN if either has
    fewer than two finite values)."""
    return welch(a, b).p


def hedges_correction(df: float) -> float:
    """``J(df)``, the factor that makes Cohen's d (nearly) unbiased; exact, through log-gamma."""
    if df <= 1:
        return float("nan")
    return math.exp(math.lgamma(df / 2.0) - math.lgamma((df - 1.0) / 2.0)) / math.sqrt(df / 2.0)


@dataclass(frozen=True)
class EffectSize(_Record):
    """Hedges' g of ``a`` against ``b`` (positive: ``a`` is larger) and its confidence interval."""

    g: float
    ci_low: float
    ci_high: float
    d: float            # Cohen's d, uncorrected
    confidence: float
    method: str = "noncentral t"


def hedges_g(a: Sequence[float], b: Sequence[float], confidence: float = 0.95) -> EffectSize:
    """Hedges' g = J(df) (mean(a) - mean(b)) / s_pooled, df = n_a + n_b - 2, with the exact
    noncentral-t confidence interval (module docstring). NaN with fewer than two values on a side or
    no spread at all (then the difference has no scale)."""
    from scipy import optimize, stats

    _check_confidence(confidence)
    a, b = finite(a), finite(b)
    nan = float("nan")
    if len(a) < 2 or len(b) < 2:
            return EffectSize(nan, nan, nan, nan, confidence, "-")
    df = len(a) + len(b) - 2
    pooled = math.sqrt(((len(a) - 1) * a.var(ddof=1) + (len(b) - 1) * b.var(ddof=1)) / df)
    if pooled == 0.0:
        return EffectSize(nan, nan, nan, nan, confidence, "-")
    d = (a.mean() - b.mean()) / pooled
    scale = math.sqrt(1.0 / len(a) + 1.0 / len(b))
    t_obs = d / scale
    tail = (1.0 - confidence) / 2.0

    def ncp_where_cdf_is(target: float) -> float:
        # nct.cdf(t_obs, df, ncp) falls monotonically in ncp; bracket the root generously.
        def f(ncp):
            value = stats.nct.cdf(t_obs, df, ncp)
            if not np.isfinite(value):
                # scipy returns NaN where the cdf underflows: far above t_obs it is 0, far below 1.
                if abs(ncp - t_obs) < 5.0:
                    raise FloatingPointError
                value = 0.0 if ncp > t_obs else 1.0
            return value - target

        width = 10.0 + 2.0 * abs(t_obs)
        lo, hi = t_obs - width, t_obs + width
        for _ in range(50):
            if f(lo) >= 0:
                break
            lo -= width
        for _ in range(50):
            if f(hi) <= 0:
                break
            hi += width
        return optimize.brentq(f, lo, hi, xtol=1e-10)

    j = hedges_correction(df)
    g = j * d
    try:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            low = ncp_where_cdf_is(1.0 - tail) * scale * j
            high = ncp_where_cdf_is(tail) * scale * j
        return EffectSize(float(g), float(low), float(high), float(d), confidence)
    except (FloatingPointError, ValueError):
        # scipy's noncentral t loses precision far out (|t| in the hundreds: CPO's cost against
        # ROSCOM's); there the large-sample variance of Hedges and Olkin (1985) is accurate anyway.
        z = float(stats.norm.ppf(1.0 - tail))
        se = math.sqrt((len(a) + len(b)) / (len(a) * len(b)) + g * g / (2.0 * (len(a) + len(b))))
        return EffectSize(float(g), float(g - z * se), float(g + z * se), float(d), confidence,
                          "normal approximation")


def n_for_power(effect: float, power: float = 0.8, alpha: float = 0.05, n_max: int = 10_000) -> int | None:
    """The smallest n per arm (equal arms, equal variances) at which a two-sided t-test at ``alpha``
    detects a standardised difference ``effect`` with probability ``power``; None if not by ``n_max``
    or if ``effect`` is 0 or not finite. Exact through the noncentral t, not the normal approximation,
    because the answers here are small (5-50 seeds) and that is where the two differ."""
    from scipy import stats

    if not (0.0 < power < 1.0 and 0.0 < alpha < 1.0):
        raise InvalidParameterError(f"power and alpha must lie in (0, 1), got power={power!r}, alpha={alpha!r}")
    if not math.isfinite(effect) or effect == 0.0:
        return None
    effect = abs(effect)

    def achieved(n: int) -> float:
        if n < 2:
            return 0.0
        df = 2 * n - 2
        ncp = effect * math.sqrt(n / 2.0)
        crit = stats.t.ppf(1.0 - alpha / 2.0, df)
        return float(stats.nct.sf(crit, df, ncp) + stats.nct.cdf(-crit, df, ncp))

    if achieved(n_max) < power:
        return None
    lo, hi = 1, 2  # achieved(lo) < power <= achieved(hi); power rises with n
    while achieved(hi) < power:
        lo, hi = hi, min(2 * hi, n_max)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if achieved(mid) >= power else (mid, hi)
    return hi


@dataclass(frozen=True)
class Proportion(_Record):
    """``k`` of ``n`` and its Wilson score interval."""

    k: int
    n: int
    fraction: float
    ci_low: float
    ci_high: float
    confidence: float


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> Proportion:
    """Wilson's score interval for ``k`` successes in ``n`` trials. Chosen over the normal (Wald)
    interval because that collapses to a width of zero at 0 of n or n of n, which is exactly what a
    handful of seeds often gives (5 of 5 Cantelli seeds reach the goal)."""
    from scipy import stats

    _check_confidence(confidence)
    if not (isinstance(k, (int, np.integer)) and isinstance(n, (int, np.integer)) and 0 <= k <= n):
        raise InvalidParameterError(f"wilson_interval needs integers 0 <= k <= n, got k={k!r}, n={n!r}")
    if n == 0:
        nan = float("nan")
        return Proportion(0, 0, nan, nan, nan, confidence)
    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    phat = k / n
    denom = 1.0 + z * z / n
    centre = (phat + z * z / (2 * n)) / denom
    half = z * math.sqrt(phat * (1 - phat) / n + z * z / (4 * n * n)) / denom
    # Clamp the rounding at the ends: the interval always contains 0 at k = 0 and 1 at k = n.
    return Proportion(int(k), int(n), phat, max(0.0, centre - half) if k else 0.0,
                      min(1.0, centre + half) if k < n else 1.0, confidence)


def fraction_at_least(values: Sequence[float], threshold: float, confidence: float = 0.95) -> Proportion:
    """How many finite ``values`` are ``>= threshold``, with the Wilson interval of that fraction."""
    a = finite(values)
    return wilson_interval(int(np.sum(a >= threshold)), len(a), confidence)


@dataclass(frozen=True)
class PermutationResult(_Record):
    """The permutation test of ``mean(a) == mean(b)`` (two-sided, statistic ``mean(a) - mean(b)``)."""

    n_a: int
    n_b: int
    diff: float
    p: float
    exact: bool         # every relabelling enumerated, else ``resamples`` random ones
    resamples: int


def permutation_test(a: Sequence[float], b: Sequence[float], resamples: int = 100_000, seed: int = 0,
                     chunk: int = 10_000) -> PermutationResult:
    """Two-sided permutation test of equal means: the share of relabellings of the pooled values whose
    ``|mean(a*) - mean(b*)|`` is at least the observed one.

    Exact (every one of the C(n_a + n_b, n_a) relabellings) when there are at most ``resamples`` of
    them; otherwise ``resamples`` random relabellings drawn from ``seed``, with the observed labelling
    counted once, p = (1 + hits) / (1 + resamples), so that p is never 0 and the test keeps its level.
    Ties with the observed statistic (within 1e-12 of its scale) count as hits. NaN p with fewer than one
    finite value on a side.
    """
    import itertools

    a, b = finite(a), finite(b)
    if resamples < 1:
        raise InvalidParameterError(f"resamples must be >= 1, got {resamples!r}")
    nan = float("nan")
    if len(a) == 0 or len(b) == 0:
        return PermutationResult(len(a), len(b), nan, nan, False, 0)
    pooled = np.concatenate([a, b])
    n, k = len(pooled), len(a)
    total = pooled.sum()
    observed = a.mean() - b.mean()
    tolerance = 1e-12 * max(1.0, float(np.max(np.abs(pooled))))

    def stats_of(sums_a: np.ndarray) -> np.ndarray:
        return np.abs(sums_a / k - (total - sums_a) / (n - k))

    threshold = abs(observed) - tolerance
    if math.comb(n, k) <= resamples:
        index = np.array(list(itertools.combinations(range(n), k)))
        hits = int(np.sum(stats_of(pooled[index].sum(axis=1)) >= threshold))
        return PermutationResult(k, n - k, float(observed), hits / len(index), True, len(index))
    rng = np.random.default_rng(seed)
    hits, done = 0, 0
    while done < resamples:
        m = min(chunk, resamples - done)
        labels = np.argsort(rng.random((m, n)), axis=1)[:, :k]
        hits += int(np.sum(stats_of(pooled[labels].sum(axis=1)) >= threshold))
        done += m
    return PermutationResult(k, n - k, float(observed), (1 + hits) / (1 + resamples), False, resamples)


@dataclass(frozen=True)
class FisherResult(_Record):
    """Fisher's exact test of ``k_a / n_a == k_b / n_b``; ``diff`` is the difference of the fractions."""

    k_a: int
    n_a: int
    k_b: int
    n_b: int
    diff: float
    p: float


def fisher_exact(k_a: int, n_a: int, k_b: int, n_b: int) -> FisherResult:
    """Two-sided Fisher's exact test on the 2x2 table ``[[k_a, n_a - k_a], [k_b, n_b - k_b]]``: the
    probability, with the margins fixed (hypergeometric), of every table at most as likely as the
    observed one (relative tolerance 1e-7, as R and scipy use)."""
    from scipy import stats

    for name, k, n in (("a", k_a, n_a), ("b", k_b, n_b)):
        if not (isinstance(k, (int, np.integer)) and isinstance(n, (int, np.integer)) and 0 <= k <= n):
            raise InvalidParameterError(f"fisher_exact needs integers 0 <= k <= n, got k_{name}={k!r}, n_{name}={n!r}")
    if n_a == 0 or n_b == 0:
        nan = float("nan")
        return FisherResult(int(k_a), int(n_a), int(k_b), int(n_b), nan, nan)
    successes = k_a + k_b
    law = stats.hypergeom(n_a + n_b, successes, n_a)
    support = np.arange(max(0, successes - n_b), min(successes, n_a) + 1)
    probabilities = law.pmf(support)
    observed = law.pmf(k_a)
    p = float(min(1.0, probabilities[probabilities <= observed * (1 + 1e-7)].sum()))
    return FisherResult(int(k_a), int(n_a), int(k_b), int(n_b), k_a / n_a - k_b / n_b, p)


@dataclass(frozen=True)
class TostResult(_Record):
    """Two one-sided Welch tests that ``|mean(a) - mean(b)| < margin``; ``p`` is the larger one-sided p."""

    diff: float
    margin: float
    ci_low: float       # the (1 - 2 alpha) Welch interval: inside (-margin, margin) iff p < alpha
    ci_high: float
    p: float
    p_lower: float      # H0: diff <= -margin
    p_upper: float      # H0: diff >= +margin
    alpha: float


def tost(a: Sequence[float], b: Sequence[float], margin: float, alpha: float = 0.05) -> TostResult:
    """Equivalence of means within ``±margin`` by two one-sided Welch tests at ``alpha`` each."""
    from scipy import stats

    if not margin > 0:
        raise InvalidParameterError(f"an equivalence margin must be > 0, got {margin!r}")
    test = welch(a, b, 1.0 - 2.0 * alpha)
    nan = float("nan")
    if not math.isfinite(test.df):
        return TostResult(test.diff, margin, test.ci_low, test.ci_high, nan, nan, nan, alpha)
    se = test.diff / test.t if test.t != 0 else (test.ci_high - test.ci_low) / (2 * stats.t.ppf(1 - alpha, test.df))
    p_lower = float(stats.t.sf((test.diff + margin) / se, test.df))
    p_upper = float(stats.t.cdf((test.diff - margin) / se, test.df))
    return TostResult(test.diff, margin, test.ci_low, test.ci_high, max(p_lower, p_upper), p_lower, p_upper, alpha)


def tost_margin_for_power(sd: float, n: int, alpha: float = 0.05, power: float = 0.8) -> float:
    """The smallest margin at which TOST with ``n`` seeds an arm (equal spread ``sd``) succeeds with
    probability ``power`` when the true difference is zero: ``(t_{1-alpha} + t_{(1+power)/2}) sd sqrt(2/n)``
    with ``2n - 2`` degrees of freedom (the usual approximation, checked by simulation in the tests)."""
    from scipy import stats

    if n < 2:
        return float("nan")
    df = 2 * n - 2
    return float((stats.t.ppf(1 - alpha, df) + stats.t.ppf(0.5 + power / 2, df)) * sd * math.sqrt(2.0 / n))


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p values, in the input order: the i-th smallest of m is multiplied by
    ``m - i + 1``, made monotone, and capped at 1. NaN entries stay NaN and do not count in m."""
    p = np.asarray(p_values, dtype=float)
    out = np.full(len(p), np.nan)
    index = np.flatnonzero(np.isfinite(p))
    order = index[np.argsort(p[index], kind="stable")]
    m = len(order)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out.tolist()


@dataclass(frozen=True)
class RatioInterval(_Record):
    """``mean(a) / mean(b)`` and its percentile bootstrap interval."""

    ratio: float
    ci_low: float
    ci_high: float
    confidence: float
    resamples: int

    def place(self, value: float) -> str:
        """Where ``value`` (a claimed ratio) lies: ``"inside"``, ``"below"`` or ``"above"`` the interval."""
        if not (math.isfinite(self.ci_low) and math.isfinite(self.ci_high)):
            return "undetermined"
        return "below" if value < self.ci_low else "above" if value > self.ci_high else "inside"


def ratio_interval(a: Sequence[float], b: Sequence[float], confidence: float = 0.95, resamples: int = 100_000,
                   seed: int = 0, chunk: int = 10_000) -> RatioInterval:
    """The ratio of means with the percentile interval of ``resamples`` bootstrap ratios (each arm resampled
    on its own, seeded). The percentile interval of the ratio is the exponential of the log-ratio's, so it
    needs no transformation and still exists when ``a``'s seeds are all zero. NaN when ``mean(b)`` is 0."""
    _check_confidence(confidence)
    a, b = finite(a), finite(b)
    nan = float("nan")
    if len(a) < 2 or len(b) < 2 or b.mean() == 0.0:
        return RatioInterval(nan, nan, nan, confidence, 0)
    rng = np.random.default_rng(seed)
    ratios = []
    done = 0
    while done < resamples:
        m = min(chunk, resamples - done)
        mean_a = a[rng.integers(0, len(a), (m, len(a)))].mean(axis=1)
        mean_b = b[rng.integers(0, len(b), (m, len(b)))].mean(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios.append(mean_a / mean_b)
        done += m
    r = np.concatenate(ratios)
    r = r[np.isfinite(r)]  # resamples of b that are all zero have no ratio
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(r, [tail, 1.0 - tail]) if len(r) else (nan, nan)
    return RatioInterval(float(a.mean() / b.mean()), float(low), float(high), confidence, int(len(r)))


def two_look_false_positive_rate(alpha_per_look: float, n_first: int, n_second: int, simulations: int = 20_000,
                                 seed: int = 0) -> float:
    """The false-positive rate of "Welch at ``n_first`` seeds an arm; if not significant, add seeds and test
    again at ``n_second``", each look at ``alpha_per_look``, simulated under a true null with normal data.
    At 5 and 15 seeds, 0.05 per look gives about 0.084, and 0.030 per look restores about 0.05."""
    from scipy import stats

    rng = np.random.default_rng(seed)
    a = rng.standard_normal((simulations, n_second))
    b = rng.standard_normal((simulations, n_second))

    def p_values(n: int) -> np.ndarray:
        return stats.ttest_ind(a[:, :n], b[:, :n], axis=1, equal_var=False).pvalue

    first = p_values(n_first) < alpha_per_look
    second = p_values(n_second) < alpha_per_look
    return float(np.mean(first | second))


#: What a claim says of ``mean(a) - mean(b)``: larger, smaller, or the same within a margin.
DIRECTIONS = ("higher", "lower", "equal")

REPRODUCED, REFUTED = "reproduced", "refuted"


def verdict(test: WelchResult, direction: str, alpha: float = 0.05, margin: float | None = None) -> str:
    """The verdict on the claim that ``a`` is ``direction`` than ``b``, from Welch's test.

    - ``"higher"`` / ``"lower"``: **reproduced** when p < alpha with the difference on the claimed
      side (equivalently, the (1 - alpha) Welch interval of the difference lies wholly on that side);
      **refuted** when p < alpha with the difference on the other side; else **inconclusive at
      n=a/b**.
    - ``"equal"`` (needs ``margin`` > 0, in the metric's units): **reproduced** when the (1 - 2 alpha)
      interval lies within ``±margin`` (two one-sided tests at alpha); **refuted** when that interval
      lies wholly beyond ``+margin`` or ``-margin`` (a one-sided test at alpha that the difference
      exceeds the margin); else inconclusive.

    ``test`` must have been computed at ``confidence = 1 - alpha`` (``1 - 2 alpha`` for ``"equal"``).
    """
    if direction not in DIRECTIONS:
        raise InvalidParameterError(f"a claim's direction must be one of {DIRECTIONS}, got {direction!r}")
    inconclusive = f"inconclusive at n={test.n_a}/{test.n_b}"
    if direction == "equal":
        if margin is None or not margin > 0:
            raise InvalidParameterError(f"an 'equal' claim needs a margin > 0, got {margin!r}")
        if not (math.isfinite(test.ci_low) and math.isfinite(test.ci_high)):
            return inconclusive
        expected = 1.0 - 2.0 * alpha
        if not math.isclose(test.confidence, expected):
            raise InvalidParameterError(f"an 'equal' verdict needs the {expected:.0%} interval, "
                                        f"got a {test.confidence:.0%} one")
        if -margin < test.ci_low and test.ci_high < margin:
            return REPRODUCED
        # A (1 - 2 alpha) interval wholly beyond the margin is a one-sided test at alpha that the
        # difference exceeds it.
        if test.ci_low >= margin or test.ci_high <= -margin:
            return REFUTED
        return inconclusive
    if not math.isclose(test.confidence, 1.0 - alpha):
        raise InvalidParameterError(f"a {direction!r} verdict needs the {1 - alpha:.0%} interval, "
                                    f"got a {test.confidence:.0%} one")
    if not math.isfinite(test.p) or test.p >= alpha:
        return inconclusive
    claimed_side = test.diff > 0 if direction == "higher" else test.diff < 0
    return REPRODUCED if claimed_side else REFUTED


__all__ = ["DIRECTIONS", "EffectSize", "FisherResult", "PermutationResult", "Proportion", "REFUTED", "REPRODUCED",
           "RatioInterval", "TostResult", "WelchResult", "finite", "fisher_exact", "fraction_at_least",
           "hedges_correction", "hedges_g", "holm", "n_for_power", "permutation_test", "ratio_interval", "t_interval",
           "tost", "tost_margin_for_power", "two_look_false_positive_rate", "verdict", "welch", "welch_p",
           "wilson_interval"]
