"""The tightened constraint manifold: slack variables, ``c``, ``J_c``, ``J_x``, and their Functions.

Tightening turns each constraint's noise into numbers (the row offsets ``r``);
everything symbolic is traced here, once, into named ``casadi.Function``s whose
inputs include ``r``. A new noise estimate changes ``r``, never a graph, so the
same compiled code serves every estimate.

Rows of ``c(q, s, x, p; r)``:
- an equality without tolerance keeps the mean surface: ``f - r`` with ``r = -mu``;
- an equality with tolerance is its band, two slack rows: ``f - hi + h(s1)`` and ``lo - f + h(s2)``;
- an inequality: ``g - b + h(s)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np

from . import risk
from .errors import ConstraintDefinitionError, InvalidParameterError
from .noise import Gaussian, NoiseModel
from .discrete import chord_command, row_excess, synchronised_slack
from .tangent import DampedPseudoInverse, aligned_basis_sym, box_share_sym

RISKS = ("var", "cvar", "cantelli", "exact", "none")


@dataclass(frozen=True)
class Row:
    """One row of ``c``: ``sign * expr(constraint) - r + [h(s)]``."""

    label: str
    constraint: str
    sign: float
    has_slack: bool


class Slack:
    """A monotone slack ``h(s) >= 0`` that turns ``g <= b`` into ``g - b + h(s) = 0``.

    ``square``: ``h = s^2 / 2`` (the paper's). ``exp``: ``h = exp(beta s)``,
    strictly positive, so the boundary ``g = b`` is approached but not reached;
    math.md's ``exp(beta s) - 1`` would let ``h`` go negative and the constraint
    break by up to 1, so the shift is left out on purpose.
    """

    KINDS = ("square", "exp")

    def __init__(self, kind: str = "square", beta: float = 10.0):
        if kind not in self.KINDS:
            raise InvalidParameterError(f"slack must be one of {self.KINDS}, got {kind!r}")
        if not np.isfinite(beta) or beta <= 0:
            raise InvalidParameterError(f"slack_beta must be finite and > 0, got {beta!r}")
        self.kind, self.beta = kind, float(beta)

    def h(self, s):
        return 0.5 * s * s if self.kind == "square" else ca.exp(self.beta * s)

    def inverse_sym(self, value):
        """The non-negative slack with ``h(s) = value`` for ``value >= 0`` (exp: floored at 1e-12), symbolic."""
        if self.kind == "square":
            return ca.sqrt(2.0 * value)
        return ca.log(ca.fmax(value, 1e-12)) / self.beta

    def inverse(self, value: np.ndarray) -> np.ndarray:
        """The slack that makes ``h(s) = value`` for ``value >= 0`` (clipped where negative)."""
        if self.kind == "square":
            return np.sqrt(2.0 * np.maximum(value, 0.0))
        return np.log(np.maximum(value, 1e-12)) / self.beta


class ConstraintManifold:
    """A :class:`~roscom_opt.constraints.ConstraintSet` tightened to hold with probability ``eta``.

    ``bounds`` maps each constraint to the tightened interval of its expression: ``(-inf, b)`` for an
    inequality; for an equality with a tolerance, the band ``(lo, hi)`` the layer keeps it in; for an
    equality with ``tolerance=0``, the eta-band in which the true surface lies: the layer then holds
    the mean surface ``f = -mu``, and the band is reported, not a band to move in (``docs/math.md``).
    """

    def __init__(self, cset, eta: float | Mapping[str, float] = 0.99, risk: str = "cvar",
                 slack: str = "square", slack_beta: float = 10.0, rank_tol: float = 1e-4):
        if len(cset) == 0:
            raise ConstraintDefinitionError("the constraint set is empty")
        if risk not in RISKS:
            raise InvalidParameterError(f"risk must be one of {RISKS}, got {risk!r}")
        if not np.isfinite(rank_tol) or rank_tol <= 0:
            raise InvalidParameterError(f"rank_tol must be finite and > 0, got {rank_tol!r}")
        self.constraint_set = cset
        self.risk = risk
        self.slack = Slack(slack, slack_beta)
        self.rank_tol = float(rank_tol)
        self.eta = self._per_constraint_eta(cset, eta)
        self.noise: dict[str, NoiseModel] = {c.name: c.noise or Gaussian(0.0, 0.0) for c in cset}
        self.rows = self._make_rows(cset)
        self.n_rows = len(self.rows)
        self.n_equality = sum(not r.has_slack for r in self.rows)
        self.n_slack = self.n_rows - self.n_equality
        self.slack_rows = np.array([i for i, row in enumerate(self.rows) if row.has_slack], dtype=int)
        self.nq, self.nx, self.np = cset.q.numel(), cset.x.numel(), cset.p.numel()
        self.nz = self.nq + self.n_slack
        self.tangent_dim = self.nz - self.n_rows
        if self.tangent_dim <= 0:
            raise ConstraintDefinitionError(
                f"{self.n_equality} equality rows on {self.nq} joints leave no tangent space to act in")
        self.offsets = np.zeros(self.n_rows)
        self.bounds: dict[str, tuple[float, float]] = {}
        self.retighten()
        self._functions: dict[str, ca.Function] | None = None

    # ----- numbers ---------------------------------------------------------
    @staticmethod
    def _per_constraint_eta(cset, eta) -> dict[str, float]:
        if isinstance(eta, Mapping):
            unknown = set(eta) - set(cset.names)
            if unknown:
                raise InvalidParameterError(f"eta given for unknown constraints: {sorted(unknown)}")
            missing = set(cset.names) - set(eta)
            if missing:
                raise InvalidParameterError(f"eta missing for constraints: {sorted(missing)}")
            values = dict(eta)
        else:
            values = {name: eta for name in cset.names}
        for name, value in values.items():
            risk.check_eta(value, f"eta of constraint {name!r}")
        return {name: float(v) for name, v in values.items()}

    @staticmethod
    def _make_rows(cset) -> list[Row]:
        rows = []
        for c in cset:
            if c.is_equality and c.tolerance == 0.0:
                rows.append(Row(c.name, c.name, 1.0, False))
            elif c.is_equality:
                rows.append(Row(f"{c.name}:upper", c.name, 1.0, True))
                rows.append(Row(f"{c.name}:lower", c.name, -1.0, True))
            else:
                rows.append(Row(c.name, c.name, 1.0, True))
        return rows

    def set_noise(self, name: str, noise: NoiseModel, retighten: bool = True) -> None:
        """Replace the noise model of one constraint; margins follow, graphs do not change."""
        if name not in self.noise:
            raise InvalidParameterError(f"no constraint named {name!r}; known: {sorted(self.noise)}")
        if not isinstance(noise, NoiseModel):
            raise InvalidParameterError(f"noise for {name!r} must be a noise model, got {noise!r}")
        self.noise[name] = noise
        if retighten:
            self.retighten()

    def retighten(self) -> None:
        """Recompute ``bounds`` and the row offsets from the current noise models."""
        measure = self.risk
        for i, row in enumerate(self.rows):
            c = self.constraint_set[row.constraint]
            eta, noise = self.eta[c.name], self.noise[c.name]
            if c.is_equality:
                lo, hi = noise.equality_band(eta, c.tolerance, measure, c.name)
                self.bounds[c.name] = (lo, hi)
                if not row.has_slack:
                    self.offsets[i] = 0.0 if measure == "none" else noise.center()
                else:
                    self.offsets[i] = hi if row.sign > 0 else -lo
            else:
                b = noise.inequality_bound(eta, measure)
                self.bounds[c.name] = (-np.inf, b)
                self.offsets[i] = b

    # ----- symbols ---------------------------------------------------------
    @property
    def functions(self) -> dict[str, ca.Function]:
        """Named Functions the layer evaluates; :meth:`generate_c` writes exactly these."""
        if self._functions is None:
            self._functions = self._build()
        return self._functions

    def _build(self) -> dict[str, ca.Function]:
        cs = self.constraint_set
        q, x, p = cs.q, cs.x, cs.p
        nq = self.nq
        s = ca.SX.sym("s", self.n_slack)
        r = ca.SX.sym("r", self.n_rows)
        exprs = ca.vertcat(*[c.expr for c in cs])
        index = {name: i for i, name in enumerate(cs.names)}
        # The slack-free rows e (``g - b`` or ``f - target``); c adds h(s) on the slack rows.
        g_rows = ca.vertcat(*[row.sign * exprs[index[row.constraint]] for row in self.rows]) - r
        slack_rows = self.slack_rows.tolist()
        slack_mask = [row.has_slack for row in self.rows]

        def h_rows(slack):
            values = [ca.SX(0.0)] * self.n_rows
            for j, i in enumerate(slack_rows):
                values[i] = self.slack.h(slack[j])
            return ca.vertcat(*values)

        c = g_rows + h_rows(s)
        z = ca.vertcat(q, s)
        J_z, J_x = ca.jacobian(c, z), ca.jacobian(c, x)
        # Inner Functions, called on symbols: the same rows evaluated at a predicted or re-synchronised state.
        e_fn = ca.Function("e", [q, x, p, r], [g_rows])
        jac_fn = ca.Function("jacobians", [q, s, x, p, r], [J_z, J_x])
        dx = ca.SX.sym("dx", self.nx)
        base_in = [q, s, x, p, r]
        base_names = ["q", "s", "x", "p", "r"]
        fns = {
            "constraint_values": _function("constraint_values", [q, x, p], [exprs], ["q", "x", "p"], ["values"]),
            "manifold_constraint": _function("manifold_constraint", base_in, [c], base_names, ["c"]),
            "manifold_jacobian": _function("manifold_jacobian", base_in, [J_z, J_x], base_names, ["J_z", "J_x"]),
        }
        N_prev = ca.SX.sym("N_prev", self.nz, self.tangent_dim)
        alpha = ca.SX.sym("alpha", self.tangent_dim)
        K_c, K_v, dt = ca.SX.sym("K_c"), ca.SX.sym("K_v"), ca.SX.sym("dt")
        v_max, a_max = ca.SX.sym("v_max", nq), ca.SX.sym("a_max", nq)
        dq = ca.SX.sym("dq", nq)
        diag_names = ["N", "c", "g_rows", "J_q", "J_x_dx", "smallest_pivot", "basis_defect"]
        discrete_names = ["s_sync", "s_next", "e_next", "predicted_excess", "predicted", "innovation_moments"]
        # The tracking margin's inputs: the raw rows (offsets added back) this step was predicted to reach.
        predicted_prev = ca.SX.sym("predicted_prev", self.n_rows)
        innovation = g_rows + r - predicted_prev
        moments = ca.vertcat(innovation, innovation * innovation)

        def tangent_at(slack):
            Jz, Jx = jac_fn(q, slack, x, p, r)
            pinv = DampedPseudoInverse(Jz, self.rank_tol)
            N, defect = aligned_basis_sym(pinv, N_prev)
            return Jz[:, :nq], Jx, pinv, N, defect

        # Velocity level: [dq; ds] = N alpha - J^+ (K_c c + J_x dx).
        for discrete in (False, True):
            slack = synchronised_slack(s, g_rows[slack_rows], self.slack) if discrete else s
            c_now = g_rows + h_rows(slack)
            J_q, Jx, pinv, N, defect = tangent_at(slack)
            tangent = N @ alpha
            correction = -pinv.apply(K_c * c_now + Jx @ dx)
            beta = box_share_sym(correction[:nq], tangent[:nq], -v_max, v_max)
            diag = [N, c_now, g_rows, J_q, Jx @ dx, pinv.smallest_pivot, defect]
            names_in = base_names + ["dx", "N_prev", "alpha", "K_c", "v_max"]
            if not discrete:
                u = _clipped(correction + beta * tangent, nq, -v_max, v_max)
                fns["velocity_map"] = _function("velocity_map", base_in + [dx, N_prev, alpha, K_c, v_max],
                                                [u] + diag, names_in, ["u"] + diag_names)
                continue

            def predicted(u, slack=slack):
                return e_fn(q + dt * u[:nq], x + dt * dx, p, r), slack + dt * u[nq:]

            # The sampled target: equality rows decay at rate K_c; a slack row outside its bound (the
            # synchronised c > 0: a plant error or a binding box put it there) is brought back within
            # the step, as far as the box allows, rather than left to decay across many samples.
            target = ca.vertcat(*[(1 - K_c * dt) * (ca.fmin(c_now[i], 0.0) if has else c_now[i])
                                  for i, has in enumerate(slack_mask)])

            def residual(u, target=target, predicted=predicted):
                e_next, s_next = predicted(u)
                return e_next + h_rows(s_next) - target

            def jacobian(u, slack=slack):
                return jac_fn(q + dt * u[:nq], slack + dt * u[nq:], x + dt * dx, p, r)[0]

            u = _clipped(chord_command(correction, tangent, beta, residual, jacobian, pinv, dt, nq, -v_max, v_max),
                         nq, -v_max, v_max)
            e_next, _ = predicted(u)
            excess = row_excess(e_next, ca.SX.zeros(self.n_rows), residual(u), slack_mask)
            fns["discrete_velocity_map"] = _function(
                "discrete_velocity_map", base_in + [dx, N_prev, alpha, K_c, v_max, dt, predicted_prev],
                [u] + diag + [slack, slack + dt * u[nq:], e_next, excess, e_next + r, moments],
                names_in + ["dt", "predicted_prev"],
                ["u"] + diag_names + discrete_names)

        # Acceleration level (the reference ATACOM): the slack sits on the viability
        # constraint psi = J_q dq + J_x dx + K_c * e + h(s), so that psi = 0 makes
        # every row decay at rate K_c; psi has the same Jacobian [J_q, diag h'(s)]
        # in (dq, s) as c has in (q, s), so the tangent basis above serves both.
        J_q, Jx, pinv, N, defect = tangent_at(s)
        viability_free = J_q @ dq + Jx @ dx + K_c * g_rows
        psi = viability_free + h_rows(s)
        drift = ca.jacobian(psi, ca.vertcat(q, x)) @ ca.vertcat(dq, dx)
        correction = -pinv.apply(K_v * psi + drift)
        lo = ca.fmax(-a_max, (-v_max - dq) / dt)
        hi = ca.fmin(a_max, (v_max - dq) / dt)
        tangent = N @ alpha
        beta = box_share_sym(correction[:nq], tangent[:nq], lo, hi)
        diag = [N, psi, g_rows, J_q, Jx @ dx, pinv.smallest_pivot, defect]
        acc_in = base_in + [dq, dx, N_prev, alpha, K_c, K_v, v_max, a_max, dt]
        acc_names = base_names + ["dq", "dx", "N_prev", "alpha", "K_c", "K_v", "v_max", "a_max", "dt"]
        fns["acceleration_map"] = _function("acceleration_map", acc_in, [_clipped(correction + beta * tangent, nq, lo, hi)]
                                            + diag, acc_names, ["u"] + diag_names)
        psi_prev = ca.SX.sym("psi_prev", self.n_rows)

        def landing(ds):
            """Per slack, whether the step's rate is replaced (1.0) or kept (0.0); see slack_rates."""
            if self.slack.kind == "square":
                return [ca.if_else(s[j] * (s[j] + dt * ds[j]) < 0, 1.0, 0.0) for j in range(self.n_slack)]
            return [ca.if_else(ds[j] < -2.0 / (self.slack.beta * dt), 1.0, 0.0) for j in range(self.n_slack)]

        def slack_rates(ds):
            """The slack rates the step applies: a slack that would cross zero within it lands on zero.

            With h = s^2/2 the slack's part of psi_k, h(s) + dt/2 h'(s) ds = s (s + dt ds) / 2, is then
            never negative, so psi_k <= 0 implies e_{k+1} <= (1 - K_c dt) e_k; and the slack does not
            flip sign from step to step (a limit cycle that the crossing otherwise allows). The exp
            slack's part, h (1 + beta dt ds / 2), is kept >= 0 the same way.
            """
            floor = [-s[j] / dt if self.slack.kind == "square" else -2.0 / (self.slack.beta * dt)
                     for j in range(self.n_slack)]
            rates = [ca.if_else(flag > 0, floor[j], ds[j]) for j, flag in enumerate(landing(ds))]
            return ca.vertcat(*rates) if rates else ds

        def slack_term(ds):
            """The slack's part of psi_k, h(s) + dt/2 h'(s) ds: linear in ds, with the weight dt/2 that the
            step's acceleration has on the rows, so that the tangent directions of [J, h'(s)] stay
            tangent to psi_k."""
            rates = slack_rates(ds)
            return [self.slack.h(s[j]) + 0.5 * dt * ca.jacobian(self.slack.h(s[j]), s[j]) * rates[j]
                    for j in range(self.n_slack)]

        def sampled_viability(u):
            """psi_k of the step under the zero-order hold as (slack-free part, slack part), and e_{k+1}."""
            e_next = e_fn(q + dt * dq + 0.5 * dt ** 2 * u[:nq], x + dt * dx, p, r)
            terms = [ca.SX(0.0)] * self.n_rows
            for j, value in zip(slack_rows, slack_term(u[nq:])):
                terms[j] = value
            return (e_next - (1 - K_c * dt) * g_rows) / dt, ca.vertcat(*terms), e_next

        def remembered(u):
            """psi_k as the next step's memory, its slack-free part held at or below 0 on slack rows.

            Where the box cut a step short, the row rose faster than its decay (that part > 0): the next
            step is asked to return, e_{k+1} <= (1 - K_c dt) e_k, not allowed to go on rising.
            """
            free, terms, _ = sampled_viability(u)
            return ca.vertcat(*[ca.fmin(free[i], 0.0) if has else free[i] for i, has in enumerate(slack_mask)]) + terms

        def viability_residual(u):
            free, terms, _ = sampled_viability(u)
            return free + terms - (1 - K_v * dt) * psi_prev

        def viability_jacobian(u):
            # d psi_k / d(a, ds) = dt/2 [J_q(q+), diag h'(s)], without the slacks that land on zero.
            J_next = jac_fn(q + dt * dq + 0.5 * dt ** 2 * u[:nq], s, x + dt * dx, p, r)[0]
            if not self.n_slack:
                return J_next
            kept = ca.vertcat(*[1.0 - flag for flag in landing(u[nq:])])
            return ca.horzcat(J_next[:, :nq], J_next[:, nq:] @ ca.diag(kept))

        u = _clipped(chord_command(correction, tangent, beta, viability_residual, viability_jacobian, pinv, 0.5 * dt,
                                   nq, lo, hi), nq, lo, hi)
        u = ca.vertcat(u[:nq], slack_rates(u[nq:]))
        e_next = sampled_viability(u)[2]
        excess = row_excess(e_next, ca.fmax(0.0, (1 - K_c * dt) * g_rows), dt * viability_residual(u), slack_mask)
        # At a start there is no previous step: the memory that makes the first step the Euler map's
        # (its sampled viability, one decay step back), so that a reset does not jolt the command.
        euler = _clipped(correction + beta * tangent, nq, lo, hi)
        fns["discrete_acceleration_map"] = _function(
            "discrete_acceleration_map", acc_in + [psi_prev, predicted_prev],
            [u] + diag + [s, s + dt * u[nq:], e_next, excess, e_next + r, moments, remembered(u),
                          ca.mmax(ca.fabs(s)) if self.n_slack else ca.SX(0.0)],
            acc_names + ["psi_prev", "predicted_prev"],
            ["u"] + diag_names + discrete_names + ["psi", "slack_size"])
        # Its own Function, called at a (re)start only: every output of a Function is computed on every call.
        fns["discrete_acceleration_start"] = _function(
            "discrete_acceleration_start", acc_in, [remembered(euler) / (1 - K_v * dt)], acc_names, ["psi_start"])
        fns["constraint_rows"] = _function("constraint_rows", [q, x, p, r], [g_rows], ["q", "x", "p", "r"], ["rows"])
        fns["viability_rows"] = _function(
            "viability_rows", [q, x, p, r, dq, dx, K_c], [viability_free],
            ["q", "x", "p", "r", "dq", "dx", "K_c"], ["rows"])
        return fns

    # ----- numeric helpers for set-up ---------------------------------------
    def slack_from_rows(self, rows: np.ndarray) -> np.ndarray:
        """Slack values that zero the slack rows, given their slack-free values (``g - b`` or ``psi``)."""
        values = np.asarray(rows, dtype=float).ravel()
        return self.slack.inverse(-values[self.slack_rows])

    def slack_for(self, q, x=None, p=None) -> np.ndarray:
        """Velocity-level slack that puts ``(q, s)`` on the manifold where ``q`` keeps the inequalities."""
        rows = self.functions["constraint_rows"](q, _col(x, self.nx), _col(p, self.np), self.offsets)
        return self.slack_from_rows(np.asarray(rows))

    def generate_c(self, directory, name: str = "roscom_manifold") -> "Path":
        """Write C source and header of :attr:`functions` into ``directory``; return the ``.c`` path."""
        from .codegen import generate
        return generate(self.functions.values(), directory, name)

    def write_c_example(self, directory, function: str = "velocity_map", name: str = "roscom_manifold"):
        """Generated C plus a standalone controller example (``main.c``, ``Makefile``) in ``directory``."""
        from .codegen import write_example
        return write_example(self.functions.values(), directory, function, name)

    def row_labels(self) -> list[str]:
        return [row.label for row in self.rows]


def _function(name, inputs, outputs, names_in, names_out) -> ca.Function:
    """A Function with dense outputs, so that callers bind plain column-major arrays.

    Common subexpressions are merged: the discrete maps evaluate the same rows at
    several predicted states, and the Euler and discrete maps share their prefix.
    """
    return ca.Function(name, inputs, [ca.densify(o) for o in outputs], names_in, names_out, {"cse": True})


def _clipped(u: ca.SX, nq: int, lo: ca.SX, hi: ca.SX) -> ca.SX:
    """The joint part of ``[command; slack rates]`` clipped into its box (where correction alone leaves it)."""
    return ca.vertcat(ca.fmin(ca.fmax(u[:nq], lo), hi), u[nq:])


def _col(value, n: int) -> np.ndarray:
    if value is None:
        return np.zeros(n)
    return np.asarray(value, dtype=float).reshape(n)
