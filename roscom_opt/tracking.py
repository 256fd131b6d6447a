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

The margin is bounded by ``cap`` on each row. A plant that stops following the commands (held,
stuck, pushed, or a state stream from elsewhere) has innovations as large as its miss, and an
unbounded margin then tightens the set until it is empty and the map has nothing to aim at. The
layer's default cap is half of each row's room at the deepest point a phase-1 NLP finds
(:mod:`roscom_opt.feasibility`): with every row at its cap that point is still in the set. A margin
held at its cap sets ``capped``.
"""
from __future__ import annotations

import numpy as np

from . import risk
from .errors import InvalidParameterError

MIN_SAMPLES = 30
REFRESH = 10  # steps between margin updates: the moments move slowly


class TrackingMargin:
    """Running moments of each slack row's one-step prediction error, and the margins they call for.

    The discrete maps compute each step's innovation and its square in compiled code
    (``innovation_moments``); here they are only summed (one numpy call a step) and the
    margins refreshed every ``refresh`` steps, so the hot path stays within a few microseconds
    of the Euler map's.
    """

    def __init__(self, manifold, min_samples: int = MIN_SAMPLES, refresh: int = REFRESH):
        if int(min_samples) < 2:
            raise InvalidParameterError(f"tracking min_samples must be >= 2, got {min_samples!r}")
        if int(refresh) < 1:
            raise InvalidParameterError(f"tracking refresh must be >= 1, got {refresh!r}")
        self.min_samples, self.refresh = int(min_samples), int(refresh)
        m = manifold
        self.rows = m.slack_rows
        measure = "var" if m.risk == "exact" else m.risk
        kappas, sigmas = [], []
        for i in self.rows:
            c = m.constraint_set[m.rows[i].constraint]
            eta = m.eta[c.name]
            eta = 0.5 * (1.0 + eta) if c.is_equality else eta
            kappas.append(0.0 if measure == "none" else float(risk.kappa(eta, measure)))
            sigmas.append(m.noise[c.name].moments()[1] if measure != "none" else 0.0)
        #: Each slack row's risk factor and declared noise std (in the order of ``rows``).
        self.kappa, self.sigma = np.array(kappas), np.array(sigmas)
        self.margin = np.zeros(m.n_rows)
        #: The largest margin of each row (``inf``: unbounded); ``capped``: a row's estimate is above it.
        self.cap = np.full(m.n_rows, np.inf)
        self.capped = False
        self._count = np.zeros(1, dtype=np.int64)
        self._sums = np.zeros(2 * m.n_rows)  # [sum of innovations; sum of their squares], every row

    @property
    def samples(self) -> int:
        return int(self._count[0])

    def share(self, sums: np.ndarray, margin: np.ndarray, count: np.ndarray, cap: np.ndarray | None = None) -> None:
        """Keep the estimate in memory that other code updates (the C step's workspace), from now on."""
        sums[:], margin[:], count[:] = self._sums, self.margin, self._count
        self._sums, self.margin, self._count = sums, margin, count
        if cap is not None:
            cap[:] = self.cap
            self.cap = cap

    def restore(self, samples: int, capped: bool) -> None:
        """Put back the count and flag of an earlier state (the sums and margins are restored with the layer's)."""
        self._count[0] = samples
        self.capped = capped

    def mean(self) -> np.ndarray:
        return self._sums[:self.margin.size][self.rows] / max(self.samples, 1)

    def std(self) -> np.ndarray:
        n = self.samples
        if n < 2:
            return np.zeros(self.rows.size)
        squares = self._sums[self.margin.size:][self.rows]
        return np.sqrt(np.maximum(squares - n * self.mean() ** 2, 0.0) / (n - 1))

    def accumulate(self, moments: np.ndarray) -> bool:
        """Add one step's ``[innovation; innovation^2]`` (all rows); True when the margins were refreshed."""
        np.add(self._sums, moments, out=self._sums)
        self._count[0] += 1
        n = self.samples
        if n < self.min_samples or n % self.refresh:
            return False
        estimate = np.maximum(self.mean() + self.kappa * (np.sqrt(self.sigma ** 2 + self.std() ** 2) - self.sigma), 0.0)
        cap = self.cap[self.rows]
        self.capped = bool(np.any(estimate > cap))
        self.margin[self.rows] = np.minimum(estimate, cap)
        return True

    def update(self, measured: np.ndarray, predicted: np.ndarray) -> bool:
        """:meth:`accumulate` from raw row values measured and predicted (numpy; for callers outside a map)."""
        delta = np.asarray(measured, dtype=float) - np.asarray(predicted, dtype=float)
        return self.accumulate(np.concatenate([delta, delta * delta]))
