"""The plant's tracking error, estimated online and budgeted like constraint noise.

The discrete-time map predicts each row at the next sample exactly for the ideal
plant. A real one (a simulator's joint controller, a robot's servo loop) lands
elsewhere by a small error ``delta = e(measured) - e(predicted)``; a worst-case
policy that rides a bound then crosses it on about half of its steps, however
exact the map. ROSCOM's own idea answers it: ``delta`` is one more noise term on
the row. With ``delta ~ (mu_d, sigma_d)`` estimated from the innovations and the
row's noise ``(mu, sigma)``, the row is tightened for the sum,

    extra margin = mu_d + kappa * (sqrt(sigma^2 + sigma_d^2) - sigma),

with the row's own ``kappa`` (its risk measure at its eta; a band edge at
``(1 + eta) / 2``), so that an ideal plant gets no margin at all and a
deterministic row (``sigma = 0``) gets ``mu_d + kappa sigma_d``.
"""
from __future__ import annotations

import numpy as np

from . import risk
from .errors import InvalidParameterError

MIN_SAMPLES = 30


class TrackingMargin:
    """Welford estimates of each slack row's one-step prediction error, and the margins they call for."""

    def __init__(self, manifold, min_samples: int = MIN_SAMPLES):
        if int(min_samples) < 2:
            raise InvalidParameterError(f"tracking min_samples must be >= 2, got {min_samples!r}")
        self.min_samples = int(min_samples)
        m = manifold
        self.rows = np.array([i for i, row in enumerate(m.rows) if row.has_slack], dtype=int)
        measure = "var" if m.risk == "exact" else m.risk
        kappas, sigmas = [], []
        for i in self.rows:
            c = m.constraint_set[m.rows[i].constraint]
            eta = m.eta[c.name]
            eta = 0.5 * (1.0 + eta) if c.is_equality else eta
            kappas.append(0.0 if measure == "none" else float(risk.kappa(eta, measure)))
            sigmas.append(m.noise[c.name].moments()[1] if measure != "none" else 0.0)
        self._kappa, self._sigma = np.array(kappas), np.array(sigmas)
        self.margin = np.zeros(m.n_rows)
        self._n = 0
        self._mean = np.zeros(self.rows.size)
        self._m2 = np.zeros(self.rows.size)
        self._delta = np.zeros(self.rows.size)

    @property
    def samples(self) -> int:
        return self._n

    def std(self) -> np.ndarray:
        return np.sqrt(self._m2 / max(self._n - 1, 1))

    def update(self, measured: np.ndarray, predicted: np.ndarray) -> None:
        """One innovation per slack row (slack-free row values, same offsets), then the margins."""
        d = self._delta
        np.subtract(measured[self.rows], predicted[self.rows], out=d)
        self._n += 1
        step = d - self._mean
        self._mean += step / self._n
        self._m2 += step * (d - self._mean)
        if self._n >= self.min_samples:
            s = self.std()
            self.margin[self.rows] = np.maximum(
                self._mean + self._kappa * (np.sqrt(self._sigma ** 2 + s ** 2) - self._sigma), 0.0)
