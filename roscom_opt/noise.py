"""Noise models of a constraint: what is known of ``eps`` in ``c(q) + eps``.

Each model turns itself into the numbers of :mod:`roscom_opt.risk` (an
inequality bound or an equality band). None of them knows of CasADi: the
manifold feeds these numbers to its compiled Functions as parameters, so a new
estimate changes margins, never graphs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import risk
from .errors import InsufficientSamplesError, InvalidParameterError, shown


class NoiseModel:
    """Base class: a law of the additive noise ``eps`` on one constraint expression."""

    def moments(self) -> tuple[float, float]:
        raise NotImplementedError

    def inequality_bound(self, eta: float, measure: str) -> float:
        mean, std = self.moments()
        return float(risk.inequality_bound(mean, std, eta, _moment_measure(measure)))

    def equality_band(self, eta: float, tolerance: float, measure: str, name: str) -> tuple[float, float]:
        mean, std = self.moments()
        lo, hi = risk.equality_band(mean, std, eta, tolerance, measure, name=name)
        return float(lo), float(hi)

    def center(self) -> float:
        """The value of the expression on the mean constraint surface, ``-mu``."""
        return -self.moments()[0]


def _moment_measure(measure: str) -> str:
    # For Gaussian noise VaR is exact, so "exact" on an inequality is VaR.
    return "var" if measure == "exact" else measure


@dataclass(frozen=True)
class Gaussian(NoiseModel):
    """Known Gaussian noise ``eps ~ N(mean, std^2)``."""

    mean: float = 0.0
    std: float = 0.0

    def __post_init__(self):
        if not np.isfinite(self.mean):
            raise InvalidParameterError(f"Gaussian mean must be finite, got {shown(self.mean)}")
        risk.check_std(self.std, "Gaussian std")

    def moments(self) -> tuple[float, float]:
        return float(self.mean), float(self.std)


class Samples(NoiseModel):
    """Noise known only through samples: empirical VaR/CVaR bounds.

    ``cantelli`` uses the sample moments, so it holds for any law with them.
    """

    def __init__(self, samples):
        values = np.asarray(samples, dtype=float).ravel()
        if values.size < 2 or not np.all(np.isfinite(values)):
            raise InvalidParameterError(f"Samples needs at least 2 finite values, got {values.size}")
        self.values = values

    def moments(self) -> tuple[float, float]:
        return risk.sample_moments(self.values)

    def inequality_bound(self, eta: float, measure: str) -> float:
        if measure in ("var", "cvar", "exact"):
            return risk.empirical_inequality_bound(self.values, eta, _moment_measure(measure))
        return super().inequality_bound(eta, measure)

    def equality_band(self, eta: float, tolerance: float, measure: str, name: str) -> tuple[float, float]:
        if measure in ("var", "cvar"):
            return risk.empirical_equality_band(self.values, eta, tolerance, measure, name=name)
        return super().equality_band(eta, tolerance, measure, name)


class OnlineGaussian(NoiseModel):
    """Mean and variance estimated online from noisy constraint measurements.

    Welford's recursion, or over a sliding ``window`` of the latest samples
    (a preallocated ring buffer; the windowed update adds the new sample and
    removes the oldest in O(1)). Until ``min_samples`` have been seen the
    ``prior`` is used; with no prior, asking for moments raises
    :class:`InsufficientSamplesError`.
    """

    def __init__(self, window: int | None = None, min_samples: int = 30, prior: Gaussian | None = None):
        if window is not None and int(window) < 2:
            raise InvalidParameterError(f"window must be >= 2 or None, got {shown(window)}")
        if int(min_samples) < 2:
            raise InvalidParameterError(f"min_samples must be >= 2, got {shown(min_samples)}")
        if window is not None and int(min_samples) > int(window):
            # A window holds at most `window` samples: such an estimate could never become ready.
            raise InvalidParameterError(
                f"min_samples={shown(min_samples)} exceeds window={shown(window)}: the estimate would never be ready")
        self.window = None if window is None else int(window)
        self.min_samples = int(min_samples)
        self.prior = prior
        self._ring = np.empty(self.window) if self.window else None
        self.reset()

    def reset(self) -> None:
        self.count = 0
        self._mean = 0.0
        self._m2 = 0.0

    def update(self, sample: float) -> None:
        x = float(sample)
        if not np.isfinite(x):
            raise InvalidParameterError(f"noise measurement must be finite, got {shown(sample)}")
        if self.window and self.count >= self.window:
            slot = self.count % self.window
            old = self._ring[slot]
            self._ring[slot] = x
            new_mean = self._mean + (x - old) / self.window
            self._m2 += (x - old) * (x - new_mean + old - self._mean)
            self._mean = new_mean
            self.count += 1
            return
        if self.window:
            self._ring[self.count] = x
        self.count += 1
        delta = x - self._mean
        self._mean += delta / self.count
        self._m2 += delta * (x - self._mean)

    @property
    def n_effective(self) -> int:
        return min(self.count, self.window) if self.window else self.count

    @property
    def ready(self) -> bool:
        return self.n_effective >= self.min_samples

    def moments(self) -> tuple[float, float]:
        if not self.ready:
            if self.prior is not None:
                return self.prior.moments()
            raise InsufficientSamplesError(
                f"online noise estimate has {self.n_effective} samples, fewer than min_samples="
                f"{self.min_samples}, and no prior was given")
        n = self.n_effective
        return self._mean, float(np.sqrt(max(self._m2, 0.0) / (n - 1)))
