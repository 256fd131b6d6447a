"""Laws of a task's constraint noise, each standardised to mean 0 and variance 1.

The tasks draw ``mean + std * z`` with ``z`` from one of these, so that a
Gaussian safety bound can be tested against heavier or lighter tails with the
same first two moments (Cantelli's bound must hold for all of them).
"""
from __future__ import annotations

import numpy as np

from .errors import InvalidParameterError

_T_DOF = 3.0
_BIMODAL_CENTRE = 0.9  # modes at +-0.9, each of std sqrt(1 - 0.81): variance 1 in all


def _gaussian(rng: np.random.Generator, out: np.ndarray) -> None:
    rng.standard_normal(out=out)


def _student_t3(rng: np.random.Generator, out: np.ndarray) -> None:
    out[...] = rng.standard_t(_T_DOF, size=out.shape) / np.sqrt(_T_DOF / (_T_DOF - 2.0))


def _uniform(rng: np.random.Generator, out: np.ndarray) -> None:
    out[...] = rng.uniform(-np.sqrt(3.0), np.sqrt(3.0), size=out.shape)


def _bimodal(rng: np.random.Generator, out: np.ndarray) -> None:
    signs = np.where(rng.random(out.shape) < 0.5, -1.0, 1.0)
    rng.standard_normal(out=out)
    out *= np.sqrt(1.0 - _BIMODAL_CENTRE ** 2)
    out += signs * _BIMODAL_CENTRE


LAWS = {"gaussian": _gaussian, "student_t3": _student_t3, "uniform": _uniform, "bimodal": _bimodal}


def law(name: str):
    """The sampler ``f(rng, out)`` that fills ``out`` with standardised draws."""
    try:
        return LAWS[name]
    except KeyError:
        raise InvalidParameterError(f"noise_law must be one of {sorted(LAWS)}, got {name!r}") from None
