"""Statistics over seeds: the numbers a claims table is decided by.

Every function takes per-seed values (one number per run) and ignores NaNs.

- :func:`t_interval`: mean and Student-t confidence half-width.
- :func:`welch`: Welch's two-sided t-test and the confidence interval of the difference of means,
  which is what a verdict is taken from (:func:`verdict`).
- :func:`hedges_g`: the effect size, with a confidence interval.
- :func:`n_for_power`: seeds per arm a two-sided Welch test needs to detect a given effect.
- :func:`wilson_interval`: a proportion's confidence interval (the fraction of seeds in a mode).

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
class WelchResult:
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

    def to_dict(self) -> dict:
        return asdict(self)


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
class EffectSize:
    """Hedges' g of ``a`` against ``b`` (positive: ``a`` is larger) and its confidence interval."""

    g: float
    ci_low: float
    ci_high: float
    d: float            # Cohen's d, uncorrected
    confidence: float
    method: str = "noncentral t"

    def to_dict(self) -> dict:
        return asdict(self)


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
        df = 2 * n - 2
        ncp = effect * math.sqrt(n / 2.0)
        crit = stats.t.ppf(1.0 - alpha / 2.0, df)
        return float(stats.nct.sf(crit, df, ncp) + stats.nct.cdf(-crit, df, ncp))

    n = 2
    while n <= n_max:
        if achieved(n) >= power:
            return n
        n = n + 1 if n < 64 else int(n * 1.1)
    return None


@dataclass(frozen=True)
class Proportion:
    """``k`` of ``n`` and its Wilson score interval."""

    k: int
    n: int
    fraction: float
    ci_low: float
    ci_high: float
    confidence: float

    def to_dict(self) -> dict:
        return asdict(self)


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


__all__ = ["DIRECTIONS", "EffectSize", "Proportion", "REFUTED", "REPRODUCED", "WelchResult", "finite",
           "fraction_at_least", "hedges_correction", "hedges_g", "n_for_power", "t_interval", "verdict", "welch",
           "welch_p", "wilson_interval"]
