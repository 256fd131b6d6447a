"""Risk bounds that tighten a noisy constraint into a deterministic one.

Numbers only: nothing here knows of CasADi, robots or RL. Every function is
vectorised over constraints through numpy broadcasting, and the formulas are
those of ``docs/math.md`` (the specification), which corrects the paper's
two-sided bound.

Conventions: an inequality ``g(q) + eps <= 0`` is required with probability
``eta`` and becomes ``g(q) <= b``; an equality ``|f(q) + eps| <= delta``
becomes ``lo <= f(q) <= hi``.
"""
from __future__ import annotations

import numpy as np
from scipy.special import ndtr, ndtri

from .errors import EmptyBandError, InvalidParameterError, shown

INEQUALITY_MEASURES = ("var", "cvar", "cantelli", "none")
EQUALITY_MEASURES = ("var", "cvar", "exact", "cantelli", "none")
# The measures whose band can be empty: "none" ignores the noise.
BAND_MEASURES = ("var", "cvar", "exact", "cantelli")
_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


def _pdf(z):
    return _INV_SQRT_2PI * np.exp(-0.5 * np.square(z))


def check_eta(eta, name: str = "eta") -> np.ndarray:
    eta = np.asarray(eta, dtype=float)
    if not np.all(np.isfinite(eta)) or np.any(eta <= 0.0) or np.any(eta >= 1.0):
        raise InvalidParameterError(f"{name} must lie strictly inside (0, 1), got {shown(eta)}")
    return eta


def check_std(std, name: str = "std") -> np.ndarray:
    std = np.asarray(std, dtype=float)
    if not np.all(np.isfinite(std)) or np.any(std < 0.0):
        raise InvalidParameterError(f"{name} must be finite and >= 0, got {shown(std)}")
    return std


def _check_mean(mean, name: str = "mean") -> np.ndarray:
    mean = np.asarray(mean, dtype=float)
    if not np.all(np.isfinite(mean)):
        raise InvalidParameterError(f"{name} must be finite, got {shown(mean)}")
    return mean


def _check_measure(measure: str, allowed: tuple[str, ...]) -> None:
    if measure not in allowed:
        raise InvalidParameterError(f"measure must be one of {allowed}, got {measure!r}")


def kappa(eta, measure: str = "var") -> np.ndarray:
    """Multiple of sigma removed from one tail of probability ``1 - eta``.

    VaR: ``z(eta)`` (Lemma 1); CVaR: ``phi(z(eta)) / (1 - eta)`` (Lemma 2);
    Cantelli: ``sqrt(eta / (1 - eta))``, valid for any law with that mean and std.
    """
    _check_measure(measure, INEQUALITY_MEASURES)
    eta = check_eta(eta)
    if measure == "var":
        return ndtri(eta)
    if measure == "cvar":
        return _pdf(ndtri(eta)) / (1.0 - eta)
    if measure == "cantelli":
        return np.sqrt(eta / (1.0 - eta))
    return np.zeros_like(eta)


def inequality_bound(mean, std, eta, measure: str = "var") -> np.ndarray:
    """Return ``b`` such that ``g(q) <= b`` implies ``P(g + eps <= 0) >= eta``.

    ``measure="none"`` ignores the noise (ATACOM's use): ``b = 0``.
    """
    mean = _check_mean(mean)
    std = check_std(std)
    k = kappa(eta, measure)
    if measure == "none":
        return np.zeros(np.broadcast(mean, std, k).shape)
    return -mean - std * k


def _two_sided_kappa(eta, measure: str) -> np.ndarray:
    """Per-tail multiple for the split bound: each tail gets ``(1 - eta) / 2``."""
    if measure == "cantelli":
        # Two-sided distribution-free analogue: Chebyshev, P(|eps-mu| >= k sigma) <= 1/k^2.
        return 1.0 / np.sqrt(1.0 - eta)
    tail = (1.0 - eta) / 2.0
    z = ndtri(1.0 - tail)
    if measure == "cvar":
        return _pdf(z) / tail
    return z


def minimum_tolerance(std, eta, measure: str = "var") -> np.ndarray:
    """Smallest ``delta`` for which the equality band is not empty."""
    _check_measure(measure, EQUALITY_MEASURES)
    std = check_std(std)
    eta = check_eta(eta)
    if measure == "none":
        return np.zeros(np.broadcast(std, eta).shape)
    if measure == "exact":
        return std * ndtri((1.0 + eta) / 2.0)
    return std * _two_sided_kappa(eta, measure)


def exact_half_width(std, eta, tolerance) -> np.ndarray:
    """Root ``w*`` of ``Phi((delta - w)/sigma) - Phi((-delta - w)/sigma) = eta``.

    The left side decreases in ``w >= 0``, so bisection on ``[0, delta]`` is safe;
    60 halvings reach machine precision for any ``delta``.
    """
    std, eta, delta = np.broadcast_arrays(
        np.asarray(std, float), np.asarray(eta, float), np.asarray(tolerance, float))
    safe_std = np.where(std > 0.0, std, 1.0)
    lo = np.zeros_like(delta)
    hi = delta.copy()
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        p = ndtr((delta - mid) / safe_std) - ndtr((-delta - mid) / safe_std)
        feasible = p >= eta
        lo = np.where(feasible, mid, lo)
        hi = np.where(feasible, hi, mid)
    return np.where(std > 0.0, lo, delta)


def equality_band(mean, std, eta, tolerance=0.0, measure: str = "var", name: str = "equality"):
    """Return ``(lo, hi)`` on ``f`` for ``P(|f + eps| <= tolerance) >= eta``.

    With ``tolerance = 0`` no configuration meets the requirement when
    ``std > 0``; the band returned is then the eta-band of the constraint
    surface, ``-mu -/+ kappa*sigma`` (Fig. 6 of the paper), where the true
    surface lies with probability eta. It is not a band the robot may move in:
    the layer holds ``f = -mu``. With ``tolerance > 0`` an empty band raises
    :class:`EmptyBandError` naming the smallest tolerance of every measure.
    """
    _check_measure(measure, EQUALITY_MEASURES)
    mean = _check_mean(mean)
    std = check_std(std)
    eta = check_eta(eta)
    delta = np.asarray(tolerance, dtype=float)
    if not np.all(np.isfinite(delta)) or np.any(delta < 0.0):
        raise InvalidParameterError(f"tolerance of {name!r} must be finite and >= 0, got {shown(delta)}")
    if measure == "none":
        return -delta - 0.0 * mean, delta + 0.0 * mean
    if np.all(delta == 0.0):
        k = _two_sided_kappa(eta, "var" if measure == "exact" else measure)
        return -mean - k * std, -mean + k * std
    needed = minimum_tolerance(std, eta, measure)
    if np.any(delta < needed):
        per_measure = {m: float(np.max(minimum_tolerance(std, eta, m))) for m in BAND_MEASURES}
        raise _empty_band(name, float(np.max(delta)), f"noise std {float(np.max(std)):.6g}",
                          float(np.max(eta)), measure, per_measure)
    if measure == "exact":
        w = exact_half_width(std, eta, delta)
        return -mean - w, -mean + w
    # Same band as ``-delta - mu + k*sigma <= f <= delta - mu - k*sigma``, written as
    # centre -/+ half-width so that rounding can never invert it at delta = min_tolerance.
    half = delta - _two_sided_kappa(eta, measure) * std
    return -mean - half, -mean + half


def _empirical_tail(samples: np.ndarray, level, measure: str, upper: bool) -> np.ndarray:
    """Empirical VaR (quantile) or CVaR (tail mean) of one tail of ``samples``."""
    level = np.asarray(level, float)
    if upper:
        q = np.quantile(samples, level, method="higher")
        if measure == "var":
            return q
        return np.mean(samples[samples >= q]) if samples[samples >= q].size else q
    q = np.quantile(samples, 1.0 - level, method="lower")
    if measure == "var":
        return q
    return np.mean(samples[samples <= q]) if samples[samples <= q].size else q


def _empirical_half_width(samples: np.ndarray, level: float, measure: str) -> float:
    """Half the width of the samples' split eta-band: the empirical band's smallest tolerance."""
    upper = float(_empirical_tail(samples, level, measure, upper=True))
    lower = float(_empirical_tail(samples, level, measure, upper=False))
    return (upper - lower) / 2.0


def sample_moments(samples) -> tuple[float, float]:
    """Mean and unbiased (``ddof=1``) standard deviation: the moments a sampled law is tightened with."""
    samples = np.asarray(samples, dtype=float)
    return float(np.mean(samples)), float(np.std(samples, ddof=1))


def _empty_band(name: str, tolerance: float, noise: str, eta: float, measure: str,
                per_measure: dict[str, float]) -> EmptyBandError:
    """The error for a tolerance below ``per_measure[measure]``, listing every measure's minimum at once."""
    listing = ", ".join(f"{m} {value:.6g}" for m, value in per_measure.items())
    return EmptyBandError(
        f"equality {name!r}: tolerance {tolerance:.6g} is too small for {noise} at eta={eta:.6g} with measure "
        f"{measure!r}, which needs at least {per_measure[measure]:.6g}. Smallest tolerance per measure: {listing}. "
        f"(tolerance=0 instead holds the mean surface f = -mean: no band to move in.)",
        constraint=name, min_tolerance=per_measure[measure], min_tolerances=per_measure)


def _check_samples(samples, name: str) -> np.ndarray:
    samples = np.asarray(samples, dtype=float).ravel()
    if samples.size < 2 or not np.all(np.isfinite(samples)):
        raise InvalidParameterError(f"noise samples of {name!r} must be >= 2 finite values, got {samples.size}")
    return samples


def empirical_inequality_bound(samples, eta, measure: str = "var", name: str = "inequality") -> float:
    """``b = -VaR_eta(eps)`` or ``-CVaR_eta(eps)`` of the samples (upper tail)."""
    if measure not in ("var", "cvar"):
        raise InvalidParameterError(f"empirical measure must be 'var' or 'cvar', got {measure!r}")
    eta = float(check_eta(eta))
    return -float(_empirical_tail(_check_samples(samples, name), eta, measure, upper=True))


def empirical_equality_band(samples, eta, tolerance=0.0, measure: str = "var", name: str = "equality"):
    """Split band from samples: each tail of ``eps`` gets ``(1 - eta) / 2``."""
    if measure not in ("var", "cvar"):
        raise InvalidParameterError(f"empirical measure must be 'var' or 'cvar', got {measure!r}")
    eta = float(check_eta(eta))
    eps = _check_samples(samples, name)
    level = 1.0 - (1.0 - eta) / 2.0
    upper = float(_empirical_tail(eps, level, measure, upper=True))
    lower = float(_empirical_tail(eps, level, measure, upper=False))
    delta = float(tolerance)
    if not np.isfinite(delta) or delta < 0.0:
        raise InvalidParameterError(f"tolerance of {name!r} must be finite and >= 0, got {shown(tolerance)}")
    if delta == 0.0:
        return -upper, -lower
    # The band ``-delta - lower <= f <= delta - upper``, as centre -/+ half-width, so that
    # ``delta = min_tolerance`` is accepted exactly and rounding cannot invert the band.
    needed = (upper - lower) / 2.0
    if delta < needed:
        per_measure = {m: _empirical_half_width(eps, level, m) for m in ("var", "cvar")}
        _, std = sample_moments(eps)
        for m in ("exact", "cantelli"):
            per_measure[m] = float(minimum_tolerance(std, eta, m))
        raise _empty_band(name, delta, f"the sampled noise ({eps.size} samples)", eta, measure, per_measure)
    centre, half = -(upper + lower) / 2.0, delta - needed
    return centre - half, centre + half
