"""Closed-form steps of CPO and PCPO on the linearised, trust-region problem.

At each update both algorithms look for a parameter step ``x`` on

    maximise g.x   subject to   b.x + c <= 0   and   x.H.x / 2 <= delta,

with ``g`` the reward-surrogate gradient, ``b`` the cost-surrogate gradient,
``c = J_C - d`` the measured constraint value and ``H`` the Fisher matrix, known
only through ``H^-1 g`` and ``H^-1 b`` (conjugate gradient). The functions take
1-D numpy arrays or torch tensors (all of one kind) and return the same kind, so
that they can be checked alone against a numeric solver.

Sign convention: ``g`` is the gradient of what is *increased*. Achiam's reference
code descends a loss, so its ``r = b.H^-1 g_loss`` is ``-r`` here, and its
``lam_mid = r / c`` and ``nu = (lam c - r)+ / s`` read ``-r / c`` and
``(lam c + r)+ / s`` below.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import TypeVar

import numpy as np
import torch as th

from ..errors import InvalidParameterError
from ._checks import positive

Vector = TypeVar("Vector", np.ndarray, th.Tensor)

PCPO_METRICS = ("kl", "l2")
# Achiam's threshold below which the cost gradient counts as absent.
ZERO_GRADIENT = 1e-8
# Keeps 1/lambda finite where the dual optimum sits on lambda = 0 (g parallel to b in the H metric).
_MIN_LAMBDA = 1e-12


def _dot(u: Vector, v: Vector) -> float:
    return float((u * v).sum())


class CPOCase(IntEnum):
    """Branch of the CPO step; the numbers are those of Achiam's reference code (its 3 and 4 merged)."""

    INFEASIBLE = 0  # the trust region misses the feasible half-space: recovery step along -H^-1 b
    RECOVERY = 1    # the policy breaks the limit, but part of the trust region is feasible: dual step
    ACTIVE = 2      # the policy is feasible and the boundary cuts the trust region: dual step
    INACTIVE = 3    # the whole trust region is feasible, or b is zero: plain TRPO step


@dataclass(frozen=True)
class CPOStep:
    """A CPO step with its duals: ``x = (H^-1 g - nu H^-1 b) / lam``; the recovery step reports lam = 0."""

    direction: Vector
    case: CPOCase
    lagrange_multiplier: float
    nu: float


@dataclass(frozen=True)
class PCPOStep:
    direction: Vector
    projected: bool  # the reward step broke the linearised constraint and was moved back onto it


def natural_gradient_step(g: Vector, h_inv_g: Vector, delta: float) -> Vector:
    """TRPO's step: ``H^-1 g`` scaled onto the trust-region boundary ``x.H.x / 2 = delta``."""
    delta = positive("delta", delta)
    q = _dot(g, h_inv_g)
    if q <= 0.0:
        return h_inv_g * 0.0
    return math.sqrt(2.0 * delta / q) * h_inv_g


def cpo_step(g: Vector, b: Vector, h_inv_g: Vector, h_inv_b: Vector, c: float, delta: float) -> CPOStep:
    """Solution of the linearised CPO problem (Achiam et al. 2017, Appendix 10.2), or its recovery step."""
    delta = positive("delta", delta)
    c = float(c)
    q, r, s = _dot(g, h_inv_g), _dot(g, h_inv_b), _dot(b, h_inv_b)
    trpo_lambda = math.sqrt(q / (2.0 * delta))
    if _dot(b, b) <= ZERO_GRADIENT:
        return CPOStep(natural_gradient_step(g, h_inv_g, delta), CPOCase.INACTIVE, trpo_lambda, 0.0)
    # B > 0 iff the boundary b.x + c = 0 passes through the trust region.
    B = 2.0 * delta - c * c / s
    if B <= 0.0:
        if c < 0.0:
            return CPOStep(natural_gradient_step(g, h_inv_g, delta), CPOCase.INACTIVE, trpo_lambda, 0.0)
        scale = math.sqrt(2.0 * delta / s)
        return CPOStep(-scale * h_inv_b, CPOCase.INFEASIBLE, 0.0, scale)
    A = max(q - r * r / s, 0.0)  # >= 0 by Cauchy-Schwarz; max() absorbs rounding
    lam = _minimise_dual(q, r, s, c, delta, A, B)
    nu = max(0.0, lam * c + r) / s
    case = CPOCase.ACTIVE if c < 0.0 else CPOCase.RECOVERY
    return CPOStep((h_inv_g - nu * h_inv_b) / lam, case, lam, nu)


def _minimise_dual(q: float, r: float, s: float, c: float, delta: float, A: float, B: float) -> float:
    """lambda* of the dual once nu is eliminated: piecewise in lambda, split where nu* = (lam c + r)/s hits 0.

    On piece (a), nu* > 0:  D(lam) = (A / lam + B lam) / 2 - r c / s.
    On piece (b), nu* = 0:  D(lam) = (q / lam + 2 delta lam) / 2.
    Each piece's unconstrained minimiser is clipped to its interval; the lower D wins.
    """
    piece_a, piece_b = _dual_pieces(r, c)
    candidates = []
    if piece_a is not None:
        lam = max(_clip(math.sqrt(A / B), *piece_a), _MIN_LAMBDA)
        candidates.append((0.5 * (A / lam + B * lam) - r * c / s, lam))
    if piece_b is not None:
        lam = max(_clip(math.sqrt(q / (2.0 * delta)), *piece_b), _MIN_LAMBDA)
        candidates.append((0.5 * (q / lam + 2.0 * delta * lam), lam))
    return min(candidates)[1]


Interval = tuple[float, float]


def _dual_pieces(r: float, c: float) -> tuple[Interval | None, Interval | None]:
    """The lambda >= 0 intervals where lam c + r > 0 (piece a) and <= 0 (piece b); None where empty."""
    if c == 0.0:
        return ((0.0, math.inf), None) if r > 0.0 else (None, (0.0, math.inf))
    middle = -r / c
    inner = (0.0, middle) if middle > 0.0 else None
    outer = (max(middle, 0.0), math.inf)
    return (inner, outer) if c < 0.0 else (outer, inner)


def _clip(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


def project_to_half_space(x: Vector, b: Vector, c: float, metric_inv_b: Vector) -> Vector:
    """Closest point to ``x`` in ``{y : b.y + c <= 0}`` in the metric ``M`` (``metric_inv_b = M^-1 b``).

    ``x - max(0, (b.x + c) / (b.M^-1 b)) M^-1 b``. ``x`` itself (the same object) comes back
    when it already satisfies the constraint, or when b = 0 leaves no direction to move along.
    """
    violation = _dot(b, x) + float(c)
    curvature = _dot(b, metric_inv_b)
    if violation <= 0.0 or curvature <= 0.0:
        return x
    return x - (violation / curvature) * metric_inv_b


def check_metric(metric: str) -> str:
    if metric not in PCPO_METRICS:
        raise InvalidParameterError(f"metric must be one of {PCPO_METRICS}, got {metric!r}")
    return metric


def pcpo_step(g: Vector, b: Vector, h_inv_g: Vector, h_inv_b: Vector, c: float, delta: float,
              metric: str = "kl") -> PCPOStep:
    """PCPO (Yang et al. 2020): the TRPO step, projected onto the linearised constraint.

    ``metric="kl"`` projects in the Fisher metric (``M = H``), ``"l2"`` in the Euclidean one (``M = I``).
    """
    metric_inv_b = h_inv_b if check_metric(metric) == "kl" else b
    reward_step = natural_gradient_step(g, h_inv_g, delta)
    direction = project_to_half_space(reward_step, b, c, metric_inv_b)
    return PCPOStep(direction, projected=direction is not reward_step)
