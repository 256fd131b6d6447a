"""Symbolic stochastic constraints: what a user writes.

A :class:`ConstraintSet` holds named CasADi expressions of the controllable
configuration ``q``, the uncontrollable state ``x`` and measured parameters
``p``, each with the law of its additive noise. Defining happens once; the
numbers come later, in :meth:`ConstraintSet.tighten`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Mapping

import casadi as ca
import numpy as np

from .errors import ConstraintDefinitionError, shown
from .noise import NoiseModel


@dataclass(frozen=True)
class Constraint:
    """One named constraint: ``expr + eps = 0`` (within ``tolerance``) or ``expr + eps <= 0``."""

    name: str
    kind: str  # "equality" | "inequality"
    expr: ca.SX
    noise: NoiseModel | None
    tolerance: float = 0.0

    @property
    def is_equality(self) -> bool:
        return self.kind == "equality"


def _symbol(value, role: str) -> ca.SX:
    if value is None:
        return ca.SX(0, 1)
    if isinstance(value, ca.MX):
        raise ConstraintDefinitionError(f"{role} must be casadi.SX symbols; MX graphs cannot be code-generated here")
    if not isinstance(value, ca.SX) or not value.is_valid_input() or value.size2() != 1:
        raise ConstraintDefinitionError(f"{role} must be a column of purely symbolic casadi.SX, e.g. SX.sym('{role}', n)")
    return value


class ConstraintSet:
    """Named stochastic constraints on ``q`` (controllable), ``x`` (uncontrollable) and ``p`` (parameters)."""

    def __init__(self, q: ca.SX, x: ca.SX | None = None, p: ca.SX | None = None):
        self.q = _symbol(q, "q")
        if self.q.numel() == 0:
            raise ConstraintDefinitionError("q must have at least one element")
        self.x = _symbol(x, "x")
        self.p = _symbol(p, "p")
        self._declared = ca.symvar(ca.vertcat(self.q, self.x, self.p))
        if len(self._declared) != self.q.numel() + self.x.numel() + self.p.numel():
            raise ConstraintDefinitionError("q, x and p must be distinct symbols")
        self._symbols = {"q": self.q, "x": self.x, "p": self.p}
        self._role = {self._symbols[role][i].name(): role for role in self._symbols
                      for i in range(self._symbols[role].numel())}
        self._constraints: dict[str, Constraint] = {}

    def add_equality(self, name: str, expr, noise: NoiseModel | None = None, tolerance: float = 0.0) -> Constraint:
        """``|expr(q, x, p) + eps| <= tolerance`` with probability eta once tightened.

        ``tolerance=0`` (the default) means *hold the mean surface*: the layer keeps
        ``expr = -mean(eps)`` exactly, and the manifold's ``bounds`` for it is the
        eta-band in which the true surface lies, not a band the robot may move in.
        A tolerance ``> 0`` is a band ``|expr + eps| <= tolerance`` to stay in with
        probability eta; too small a one raises :class:`~roscom_opt.errors.EmptyBandError`
        at :meth:`tighten`, listing the smallest tolerance of every risk measure.
        """
        tol = float(tolerance)
        if not np.isfinite(tol) or tol < 0.0:
            raise ConstraintDefinitionError(
                f"constraint {name!r}: tolerance must be finite and >= 0, got {shown(tolerance)}")
        return self._add(Constraint(name, "equality", self._check(name, expr), self._check_noise(name, noise), tol))

    def add_inequality(self, name: str, expr, noise: NoiseModel | None = None) -> Constraint:
        """``expr(q, x, p) + eps <= 0`` with probability eta once tightened."""
        return self._add(Constraint(name, "inequality", self._check(name, expr), self._check_noise(name, noise)))

    def _add(self, constraint: Constraint) -> Constraint:
        self._constraints[constraint.name] = constraint
        return constraint

    def _check(self, name, expr) -> ca.SX:
        if not isinstance(name, str) or not name or not name.replace("_", "a").isalnum():
            raise ConstraintDefinitionError(f"constraint name must be a non-empty identifier, got {name!r}")
        if name in self._constraints:
            raise ConstraintDefinitionError(f"constraint {name!r} is already defined")
        if isinstance(expr, ca.MX):
            raise ConstraintDefinitionError(f"constraint {name!r}: expression must be casadi.SX, not MX")
        try:
            expr = ca.SX(expr)
        except Exception as exc:  # casadi raises NotImplementedError/RuntimeError on foreign types
            raise ConstraintDefinitionError(f"constraint {name!r}: cannot convert {type(expr).__name__} to casadi.SX") from exc
        if expr.shape != (1, 1):
            raise ConstraintDefinitionError(f"constraint {name!r}: expression must be scalar, got shape {expr.shape}")
        unknown = [s for s in ca.symvar(expr) if not any(ca.is_equal(s, d) for d in self._declared)]
        # A symbol named like a declared one is a second SX.sym call with the same name, which
        # CasADi keeps apart: say so, since the names alone read as the set's own symbols.
        twins = sorted({s.name() for s in unknown if s.name() in self._role})
        if twins:
            roles = sorted({self._role[n] for n in twins}, key="qxp".index)
            made_with = " and ".join(
                f"{r} ({', '.join(self._symbols[r][i].name() for i in range(self._symbols[r].numel()))})"
                for r in roles)
            raise ConstraintDefinitionError(
                f"constraint {name!r} uses {', '.join(twins)} of a different casadi symbol than the {made_with} "
                f"this set was made with, although the names are the same; CasADi tells symbols apart by "
                f"identity, not by name. Build the expression from the set's own "
                f"{' and '.join('cs.' + r for r in roles)}")
        if unknown:
            names = ", ".join(sorted({s.name() for s in unknown}))
            raise ConstraintDefinitionError(
                f"constraint {name!r} depends on undeclared symbols: {names}; pass them as q, x or p to ConstraintSet")
        if not ca.depends_on(expr, self.q):
            raise ConstraintDefinitionError(f"constraint {name!r} does not depend on q, so no action can keep it")
        return expr

    @staticmethod
    def _check_noise(name, noise):
        if noise is not None and not isinstance(noise, NoiseModel):
            raise ConstraintDefinitionError(
                f"constraint {name!r}: noise must be a roscom_opt noise model (Gaussian, Samples, OnlineGaussian), got {noise!r}")
        return noise

    def __getstate__(self) -> dict:
        """The set without CasADi symbols (which pickle only inside a casadi context): one serialised
        Function of ``(q, x, p)`` holds every expression, rebuilt on the symbols it comes back with."""
        items = list(self._constraints.values())
        exprs = ca.Function("constraint_set", [self.q, self.x, self.p], [c.expr for c in items])
        return {"exprs": exprs.serialize(),
                "constraints": [(c.name, c.kind, c.noise, c.tolerance) for c in items]}

    def __setstate__(self, state: dict) -> None:
        exprs = ca.Function.deserialize(state["exprs"])
        q, x, p = exprs.sx_in()
        self.__init__(q, x if x.numel() else None, p if p.numel() else None)
        for (name, kind, noise, tolerance), expr in zip(state["constraints"], exprs.call([q, x, p])):
            self._add(Constraint(name, kind, expr, noise, tolerance))

    def __len__(self) -> int:
        return len(self._constraints)

    def __iter__(self) -> Iterator[Constraint]:
        return iter(self._constraints.values())

    def __getitem__(self, name: str) -> Constraint:
        return self._constraints[name]

    @property
    def names(self) -> list[str]:
        return list(self._constraints)

    def tighten(self, eta: float | Mapping[str, float] = 0.99, risk: str = "cvar", slack: str = "square",
                slack_beta: float = 10.0, map_form: str = "auto"):
        """Tighten every constraint to hold with probability ``eta``; see :class:`ConstraintManifold`."""
        from .manifold import ConstraintManifold
        return ConstraintManifold(self, eta=eta, risk=risk, slack=slack, slack_beta=slack_beta, map_form=map_form)
