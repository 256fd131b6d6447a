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

import hashlib
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import astuple, dataclass
from functools import partial
from pathlib import Path

import casadi as ca
import numpy as np

from . import risk
from .errors import ConstraintDefinitionError, InvalidParameterError
from .noise import Gaussian, NoiseModel
from . import compact, feasibility
from .discrete import CHORD_ITERATIONS, VelocityRows, chord_command, on_rows, row_excess, synchronised_slack
from .tangent import POLAR_ITERATIONS, DampedPseudoInverse, aligned_basis_sym, box_share_sym

RISKS = ("var", "cvar", "cantelli", "exact", "none")
MAP_FORMS = ("auto", "unrolled", "compact")
# ``auto`` unrolls the maps' linear algebra up to this many multiply-adds (``unrolled_size``). Between 4000
# and 8000 (6 and 7 joints with a few rows) the unrolled form's cold set-up took up to 11.0 s at the
# acceleration level (7 x 6), against 4.4 s compact (benchmarks/scaling.py --build-only); its command
# is the faster, by 3% to 19% (benchmarks/step_profile.py --before; BENCHMARKS.md section 8).
AUTO_UNROLLED_MAX = 4000
# The user's rows' Jacobian is one symbolic SX Function up to this many instructions, else a sweep of
# one pass of the rows per row or variable (``_swept_jacobians``), for MX maps. Each pass evaluates
# the rows again: at 50 joints x 10 rows the sweep runs 40.9k instructions a call (16.3 us) against
# the symbolic 26.0k (7.0 us), which compiles in 7.4 s at -O1 (codegen.LARGE_FUNCTION_LINES;
# benchmarks/jacobian_forms.py). Not above: gcc's time on one function is not its size's (50 x 30's
# 39k instructions took 9.9 s, 50 x 100's 48.7k 4.3 s), and with the symbolic form 50 x 30's layer
# took 31.5 s to build at the acceleration level (23.8 s swept; benchmarks/scaling.py --build-only,
# results/benchmarks/build_jacobian_{symbolic_to_50000,swept_1ce30f2}.json).
JACOBIAN_UNROLLED_MAX = 30000
# A manifold's attributes that set numbers only (the maps take them as the input r), never a graph:
# every other attribute is part of the key under which built maps are shared (build_key).
NUMBERS_ONLY = frozenset({"eta", "risk", "noise", "offsets", "offsets_version", "bounds", "_functions"})
BUILT_MAPS_KEPT = 16  # systems whose maps a process keeps (a few MB each at most)
LANDED = 1e-12  # a square slack this close to zero has landed (h = 5e-25): it moves freely, it does not land again
# The Functions, in the order generate_c writes them, and the groups they are built in, each on first use:
# the rows and Jacobians every caller needs, then each map alone (the discrete acceleration map with its
# start, which the cascade calls together), since a layer calls one level's and one discretisation's map
# and each map's Function constructor (its CSE) is most of a build (BENCHMARKS.md section 6).
FUNCTION_NAMES = ("constraint_values", "manifold_constraint", "manifold_jacobian", "velocity_map",
                  "discrete_velocity_map", "acceleration_map", "discrete_acceleration_map",
                  "discrete_acceleration_start", "constraint_rows", "viability_rows")
GROUPS = {"rows": ("constraint_values", "manifold_constraint", "manifold_jacobian", "constraint_rows", "viability_rows"),
          "velocity_map": ("velocity_map",), "discrete_velocity_map": ("discrete_velocity_map",),
          "acceleration_map": ("acceleration_map",),
          "discrete_acceleration_map": ("discrete_acceleration_map", "discrete_acceleration_start")}
_GROUP_OF = {name: group for group, names in GROUPS.items() for name in names}
_built_maps: "OrderedDict[str, _Built]" = OrderedDict()


def unrolled_size(n_rows: int, nz: int, k: int) -> int:
    """Multiply-adds of a velocity map's dense linear algebra: polar iterations, factorisations, solves."""
    return (POLAR_ITERATIONS + 1) * 2 * nz * k * k + n_rows ** 3 // 2 + 2 * n_rows * nz * k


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

    def dh(self, s):
        """``h'(s)``."""
        return s if self.kind == "square" else self.beta * ca.exp(self.beta * s)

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
                 slack: str = "square", slack_beta: float = 10.0, rank_tol: float = 1e-4, map_form: str = "auto"):
        if len(cset) == 0:
            raise ConstraintDefinitionError("the constraint set is empty")
        if risk not in RISKS:
            raise InvalidParameterError(f"risk must be one of {RISKS}, got {risk!r}")
        if not np.isfinite(rank_tol) or rank_tol <= 0:
            raise InvalidParameterError(f"rank_tol must be finite and > 0, got {rank_tol!r}")
        if map_form not in MAP_FORMS:
            raise InvalidParameterError(f"map_form must be one of {MAP_FORMS}, got {map_form!r}")
        self.map_form = map_form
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
        #: Counts the re-tightenings, so that a layer sees new offsets without comparing them every step.
        self.offsets_version = 0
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
        self.offsets_version += 1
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
    def resolved_map_form(self) -> str:
        """``map_form``, with ``"auto"`` decided by the size of the maps' unrolled linear algebra."""
        if self.map_form != "auto":
            return self.map_form
        return "unrolled" if unrolled_size(self.n_rows, self.nz, self.tangent_dim) <= AUTO_UNROLLED_MAX else "compact"

    @property
    def functions(self) -> "ManifoldFunctions":
        """Named Functions the layer evaluates, a read-only mapping; :meth:`generate_c` writes all of them.

        Each group of ``GROUPS`` is built when one of its Functions is first read, so that a layer builds
        its own level's map only. Built once per process for each :meth:`build_key`: a second manifold of
        the same system (an evaluation env, another eta or noise estimate) shares the first one's
        Functions, the groups either builds later included.
        """
        if self._functions is None:
            key = self.build_key()
            built = _built_maps.get(key)
            if built is None:
                built = _built_maps[key] = _Built()
                if len(_built_maps) > BUILT_MAPS_KEPT:
                    _built_maps.popitem(last=False)
            _built_maps.move_to_end(key)
            self._functions = ManifoldFunctions(self, built)
        return self._functions

    def build_key(self) -> str:
        """A digest of everything the Functions are built from; equal keys, equal Functions.

        Every attribute counts but those in ``NUMBERS_ONLY``: the constraints as CasADi serialises
        their expressions (with their symbols, names, kinds and tolerances), the rows, the slack,
        ``rank_tol``, the map form, the size thresholds that decide the form and the Jacobians, the
        iteration counts unrolled into the discrete maps (chord steps, velocity-row passes), and
        ``LANDED``, which the acceleration map's landing test holds. The command limits, gains and
        ``dt`` are the maps' inputs, not build inputs.
        """
        parts = [(name, _key_part(name, value)) for name, value in sorted(vars(self).items())
                 if name not in NUMBERS_ONLY]
        parts.append(("thresholds", AUTO_UNROLLED_MAX, JACOBIAN_UNROLLED_MAX, POLAR_ITERATIONS,
                      compact.thresholds(), self.resolved_map_form, CHORD_ITERATIONS, VelocityRows.PASSES,
                      LANDED))
        return hashlib.sha256(repr(parts).encode()).hexdigest()

    def _build(self) -> "ManifoldFunctions":
        """This manifold's Functions from a build of its own, shared with no other manifold."""
        return ManifoldFunctions(self, _Built())

    def _build_rows(self) -> tuple[dict[str, ca.Function], "_UserRows", type]:
        """The rows group's Functions, and the user's rows and the symbol type the maps are built on."""
        cs = self.constraint_set
        q, x, p = cs.q, cs.x, cs.p
        nq = self.nq
        s = ca.SX.sym("s", self.n_slack)
        r = ca.SX.sym("r", self.n_rows)
        exprs = ca.vertcat(*[c.expr for c in cs])
        index = {name: i for i, name in enumerate(cs.names)}
        # The slack-free rows e (``g - b`` or ``f - target``); c adds h(s) on the slack rows.
        g_rows = ca.vertcat(*[row.sign * exprs[index[row.constraint]] for row in self.rows]) - r
        c = g_rows + self._h_rows(s)
        z = ca.vertcat(q, s)
        J_z, J_x = ca.jacobian(c, z), ca.jacobian(c, x)
        dx, dq, K_c = ca.SX.sym("dx", self.nx), ca.SX.sym("dq", nq), ca.SX.sym("K_c")
        viability_free = J_z[:, :nq] @ dq + J_x @ dx + K_c * g_rows
        # The drift, psi's rate along (dq, dx) (psi = viability_free + h(s), and h(s) depends on neither q
        # nor x): forward over forward mode on the rows themselves, whose graph is much smaller than the
        # Jacobian's in psi (8.5x fewer instructions at 50 joints x 10 rows, scripts/drift_forms.py).
        v, dv = ca.vertcat(q, x), ca.vertcat(dq, dx)
        row_rates = ca.jtimes(g_rows, v, dv)
        drift = ca.jtimes(row_rates, v, dv) + K_c * row_rates
        # The user's rows stay SX, exact and sparse, in either form: the maps call these (inlined
        # when the maps are SX, emitted once and called when they are MX).
        user = _UserRows(
            ca.Function("e", [q, x, p, r], [g_rows]),
            ca.Function("jacobians", [q, s, x, p, r], [J_z, J_x]),
            ca.Function("drift", [q, s, x, p, r, dq, dx, K_c], [drift]))
        base_names = ["q", "s", "x", "p", "r"]
        T = ca.SX if self.resolved_map_form == "unrolled" else ca.MX
        if T is ca.MX and user.jacobians.n_instructions() > JACOBIAN_UNROLLED_MAX:
            user = _UserRows(user.e, _swept_jacobians(user.e, self.slack_rows.tolist(), self.slack), user.drift)
        if T is ca.MX:
            # Wrappers of the same Functions the maps call, so that a library holding several of them
            # compiles the user's rows once (gcc takes most of its time there on a large chain).
            q, s, x, p, r, dq, dx, K_c = (ca.MX.sym(n, *shape) for n, shape in (
                ("q", q.shape), ("s", s.shape), ("x", x.shape), ("p", p.shape), ("r", r.shape),
                ("dq", dq.shape), ("dx", dx.shape), ("K_c", K_c.shape)))
            g_rows = user.e(q, x, p, r)
            c = g_rows + self._h_rows(s)
            J_z, J_x = user.jacobians(q, s, x, p, r)
            # J_q and J_x do not depend on s (h(s) enters the rows additively).
            J_q, J_x_free = (J[:, :nq] if i == 0 else J for i, J in
                             enumerate(user.jacobians(q, ca.MX.zeros(s.shape), x, p, r)))
            viability_free = ca.mtimes(J_q, dq) + ca.mtimes(J_x_free, dx) + K_c * g_rows
        base_in = [q, s, x, p, r]
        fns = {
            "constraint_values": _function("constraint_values", [cs.q, cs.x, cs.p], [exprs], ["q", "x", "p"],
                                           ["values"]),
            "manifold_constraint": _function("manifold_constraint", base_in, [c], base_names, ["c"]),
            "manifold_jacobian": _function("manifold_jacobian", base_in, [J_z, J_x], base_names, ["J_z", "J_x"]),
        }
        fns["constraint_rows"] = _function("constraint_rows", [q, x, p, r], [g_rows], ["q", "x", "p", "r"], ["rows"])
        fns["viability_rows"] = _function(
            "viability_rows", [q, x, p, r, dq, dx, K_c], [viability_free],
            ["q", "x", "p", "r", "dq", "dx", "K_c"], ["rows"])
        return fns, user, T

    def _h_rows(self, slack):
        """``h(s)`` on the slack rows, zero on the others."""
        values = type(slack).zeros(self.n_rows, 1)
        if self.n_slack:
            values[self.slack_rows.tolist()] = self.slack.h(slack)
        return values

    def _maps(self, user: "_UserRows", T, group: str) -> dict[str, ca.Function]:
        """The map(s) of one group of ``GROUPS``, in symbols of type ``T``: SX unrolls their linear algebra,
        MX keeps it as loops. Each group traces only its own graph: the Function constructor (its CSE) is
        most of a build, and a layer calls the maps of one level and discretisation only."""
        if T is ca.SX:
            Pinv, basis, box = DampedPseudoInverse, aligned_basis_sym, box_share_sym
        else:
            Pinv = partial(compact.CompactPseudoInverse, nq=self.nq)
            basis, box = compact.aligned_basis, compact.box_share
        nq, n_rows, n_slack = self.nq, self.n_rows, self.n_slack
        q, s, x, p, r = (T.sym(n, k) for n, k in (("q", nq), ("s", n_slack), ("x", self.nx), ("p", self.np),
                                                   ("r", n_rows)))
        h_rows = self._h_rows
        slack_rows = self.slack_rows.tolist()
        g_rows = user.e(q, x, p, r)
        dx = T.sym("dx", self.nx)
        base_in = [q, s, x, p, r]
        base_names = ["q", "s", "x", "p", "r"]
        fns = {}
        N_prev = T.sym("N_prev", self.nz, self.tangent_dim)
        alpha = T.sym("alpha", self.tangent_dim)
        K_c, K_v, dt = T.sym("K_c"), T.sym("K_v"), T.sym("dt")
        v_max, a_max = T.sym("v_max", nq), T.sym("a_max", nq)
        dq = T.sym("dq", nq)
        diag_names = ["N", "c", "g_rows", "J_q", "J_x_dx", "smallest_pivot", "basis_defect"]
        discrete_names = ["s_sync", "s_next", "e_next", "predicted_excess", "predicted", "innovation_moments",
                          "q_next", "state_innovation"]
        # The tracking margin's inputs: the raw rows (offsets added back) this step was predicted to reach.
        predicted_prev = T.sym("predicted_prev", n_rows)
        innovation = g_rows + r - predicted_prev
        moments = ca.vertcat(innovation, innovation * innovation)
        # The plant-mismatch test's: the configuration's miss alone, in row units. The rows' innovation
        # also holds what x and measured p did since the last step (a redrawn measurement, a puck), which
        # no actuator explains and which is not the plant departing from the model.
        q_predicted_prev = T.sym("q_predicted_prev", nq)

        def state_innovation(J_q):
            return J_q @ (q - q_predicted_prev)

        def tangent_at(slack):
            Jz, Jx = user.jacobians(q, slack, x, p, r)
            pinv = Pinv(Jz, self.rank_tol)
            N, defect = basis(pinv, N_prev)
            return Jz[:, :nq], Jx, pinv, N, defect

        # Velocity level: [dq; ds] = N alpha - J^+ (K_c c + J_x dx). The discrete map's box is that of the
        # applied velocity, [v_lo, v_hi]: +-v_max, or what a declared lag can reach (roscom_opt.actuator).
        v_lo, v_hi = T.sym("v_lo", nq), T.sym("v_hi", nq)
        if group in ("velocity_map", "discrete_velocity_map"):
            discrete = group == "discrete_velocity_map"
            slack = synchronised_slack(s, g_rows[slack_rows], self.slack) if discrete else s
            c_now = g_rows + h_rows(slack)
            J_q, Jx, pinv, N, defect = tangent_at(slack)
            tangent = N @ alpha
            correction = -pinv.apply(K_c * c_now + Jx @ dx)
            lo, hi = (v_lo, v_hi) if discrete else (-v_max, v_max)
            beta = box(correction[:nq], tangent[:nq], lo, hi)
            diag = [N, c_now, g_rows, J_q, Jx @ dx, pinv.smallest_pivot, defect]
            names_in = base_names + ["dx", "N_prev", "alpha", "K_c", "v_max"]
            if not discrete:
                u = _clipped(correction + beta * tangent, nq, -v_max, v_max)
                fns["velocity_map"] = _function("velocity_map", base_in + [dx, N_prev, alpha, K_c, v_max],
                                                [u] + diag, names_in, ["u"] + diag_names)
                return fns

            def predicted(u, slack=slack):
                return user.e(q + dt * u[:nq], x + dt * dx, p, r), slack + dt * u[nq:]

            # The sampled target: equality rows decay at rate K_c; a slack row outside its bound (the
            # synchronised c > 0: a plant error or a binding box put it there) is brought back within
            # the step, as far as the box allows, rather than left to decay across many samples.
            target = (1 - K_c * dt) * on_rows(ca.fmin(c_now, 0.0), c_now, slack_rows)

            def residual(u, target=target, predicted=predicted):
                e_next, s_next = predicted(u)
                return e_next + h_rows(s_next) - target

            def jacobian(u, slack=slack):
                return user.jacobians(q + dt * u[:nq], slack + dt * u[nq:], x + dt * dx, p, r)[0]

            u = _clipped(chord_command(correction, tangent, beta, residual, jacobian, pinv, dt, nq, lo, hi,
                                       box_share=box), nq, lo, hi)
            e_next, _ = predicted(u)
            excess = row_excess(e_next, T.zeros(n_rows), residual(u), slack_rows)
            fns["discrete_velocity_map"] = _function(
                "discrete_velocity_map",
                base_in + [dx, N_prev, alpha, K_c, v_lo, v_hi, dt, predicted_prev, q_predicted_prev],
                [u] + diag + [slack, slack + dt * u[nq:], e_next, excess, e_next + r, moments, q + dt * u[:nq],
                              state_innovation(J_q)],
                names_in[:-1] + ["v_lo", "v_hi", "dt", "predicted_prev", "q_predicted_prev"],
                ["u"] + diag_names + discrete_names)
            return fns

        # Acceleration level (the reference ATACOM): the slack sits on the viability
        # constraint psi = J_q dq + J_x dx + K_c * e + h(s), so that psi = 0 makes
        # every row decay at rate K_c; psi has the same Jacobian [J_q, diag h'(s)]
        # in (dq, s) as c has in (q, s), so the tangent basis above serves both.
        J_q, Jx, pinv, N, defect = tangent_at(s)
        viability_free = J_q @ dq + Jx @ dx + K_c * g_rows
        psi = viability_free + h_rows(s)
        drift = user.drift(q, s, x, p, r, dq, dx, K_c)
        correction = -pinv.apply(K_v * psi + drift)
        lo = ca.fmax(-a_max, (-v_max - dq) / dt)
        hi = ca.fmin(a_max, (v_max - dq) / dt)
        tangent = N @ alpha
        beta = box(correction[:nq], tangent[:nq], lo, hi)
        diag = [N, psi, g_rows, J_q, Jx @ dx, pinv.smallest_pivot, defect]
        acc_in = base_in + [dq, dx, N_prev, alpha, K_c, K_v, v_max, a_max, dt]
        acc_names = base_names + ["dq", "dx", "N_prev", "alpha", "K_c", "K_v", "v_max", "a_max", "dt"]
        if group == "acceleration_map":
            fns["acceleration_map"] = _function("acceleration_map", acc_in,
                                                [_clipped(correction + beta * tangent, nq, lo, hi)] + diag, acc_names,
                                                ["u"] + diag_names)
            return fns
        psi_prev = T.sym("psi_prev", n_rows)

        def landing(ds):
            """Per slack, whether the step's rate is replaced (1.0) or kept (0.0); see slack_rates."""
            if self.slack.kind == "square":
                # A landing slack halves (s_next below), so a falling one lands again and again, down to
                # round-off size, where the test would see only the sign of the round-off: a slack at
                # +1e-18 would land and one at -1e-18 fall on, and two evaluations 1e-15 apart would part
                # by a whole step's slack. Within LANDED of zero it has landed and moves freely.
                return ca.logic_and(s * (s + dt * ds) < 0, ca.fabs(s) > LANDED)
            return ds < -2.0 / (self.slack.beta * dt)

        def slack_rates(ds):
            """The slack rates the step applies: a slack that would cross zero within it lands on zero.

            With h = s^2/2 the slack's part of psi_k, h(s) + dt/2 h'(s) ds = s (s + dt ds) / 2, is then
            never negative, so psi_k <= 0 implies e_{k+1} <= (1 - K_c dt) e_k; and the slack does not
            flip sign from step to step (a limit cycle that the crossing otherwise allows). The exp
            slack's part, h (1 + beta dt ds / 2), is kept >= 0 the same way.
            """
            if not n_slack:
                return ds
            floor = -s / dt if self.slack.kind == "square" else -2.0 / (self.slack.beta * dt) * T.ones(n_slack)
            return ca.if_else(landing(ds), floor, ds)

        def slack_term(ds):
            """The slack's part of psi_k, h(s) + dt/2 h'(s) ds: linear in ds, with the weight dt/2 that the
            step's acceleration has on the rows, so that the tangent directions of [J, h'(s)] stay
            tangent to psi_k."""
            return self.slack.h(s) + 0.5 * dt * self.slack.dh(s) * slack_rates(ds)

        def sampled_viability(u):
            """psi_k of the step under the zero-order hold as (slack-free part, slack part), and e_{k+1}."""
            e_next = user.e(q + dt * dq + 0.5 * dt ** 2 * u[:nq], x + dt * dx, p, r)
            terms = T.zeros(n_rows)
            if n_slack:
                terms[slack_rows] = slack_term(u[nq:])
            return (e_next - (1 - K_c * dt) * g_rows) / dt, terms, e_next

        def remembered(u):
            """psi_k as the next step's memory, its slack-free part held at or below 0 on slack rows.

            Where the box cut a step short, the row rose faster than its decay (that part > 0): the next
            step is asked to return, e_{k+1} <= (1 - K_c dt) e_k, not allowed to go on rising.
            """
            free, terms, _ = sampled_viability(u)
            return on_rows(ca.fmin(free, 0.0), free, slack_rows) + terms

        def viability_residual(u):
            free, terms, _ = sampled_viability(u)
            return free + terms - (1 - K_v * dt) * psi_prev

        def viability_jacobian(u):
            # d psi_k / d(a, ds) = dt/2 [J_q(q+), diag h'(s)], without the slacks that land on zero.
            J_next = user.jacobians(q + dt * dq + 0.5 * dt ** 2 * u[:nq], s, x + dt * dx, p, r)[0]
            if not n_slack:
                return J_next
            return ca.horzcat(J_next[:, :nq], J_next[:, nq:] @ ca.diag(1.0 - landing(u[nq:])))

        # The velocity rows' sampled viability: |dq| - v_max decays at rate K_v, as psi does (VelocityRows).
        v_rate = ca.fmin(K_v, 1.0 / dt)
        lo = ca.fmax(-a_max, -v_rate * (v_max + dq))
        hi = ca.fmin(a_max, v_rate * (v_max - dq))
        beta = box(correction[:nq], tangent[:nq], lo, hi)
        rows_first = VelocityRows(self.rank_tol)
        u = _clipped(chord_command(correction, tangent, beta, viability_residual, viability_jacobian, pinv, 0.5 * dt,
                                   nq, lo, hi, box_share=box, velocity_rows=rows_first), nq, lo, hi)
        u = ca.vertcat(u[:nq], slack_rates(u[nq:]))
        # The slack advances by the half step that psi_k's bracket h(s) + dt/2 h'(s) ds gave it (to first
        # order), so that the next step starts from the slack part this one was held to. With the full step
        # the bracket fixes only the mean of h(s_k) and h(s_k+1) (s_k s_k+1 / 2 for the square slack): the
        # slack keeps a neutral period-2 mode, s_k+1 = C / s_k, which the joints chatter with. The half step
        # turns it into Heron's iteration for sqrt(C). A landing slack halves rather than sitting on zero.
        s_next = s + 0.5 * dt * u[nq:]
        e_next = sampled_viability(u)[2]
        excess = row_excess(e_next, ca.fmax(0.0, (1 - K_c * dt) * g_rows), dt * viability_residual(u), slack_rows)
        # At a start there is no previous step: the memory that makes the first step the Euler map's
        # (its sampled viability, one decay step back), so that a reset does not jolt the command.
        euler = _clipped(correction + beta * tangent, nq, lo, hi)
        fns["discrete_acceleration_map"] = _function(
            "discrete_acceleration_map", acc_in + [psi_prev, predicted_prev, q_predicted_prev],
            [u] + diag + [s, s_next, e_next, excess, e_next + r, moments,
                          q + dt * dq + 0.5 * dt ** 2 * u[:nq], state_innovation(J_q), remembered(u),
                          ca.mmax(ca.fabs(s)) if n_slack else T(0.0)],
            acc_names + ["psi_prev", "predicted_prev", "q_predicted_prev"],
            ["u"] + diag_names + discrete_names + ["psi", "slack_size"])
        # Its own Function, called at a (re)start only: every output of a Function is computed on every call.
        fns["discrete_acceleration_start"] = _function(
            "discrete_acceleration_start", acc_in, [remembered(euler) / (1 - K_v * dt)], acc_names, ["psi_start"])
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

    def generate_c(self, directory, name: str = "roscom_manifold") -> Path:
        """Write C source and header of :attr:`functions` into ``directory``; return the ``.c`` path."""
        from .codegen import generate
        return generate(self.functions.values(), directory, name)

    def write_c_example(self, directory, function: str = "velocity_map", name: str = "roscom_manifold"):
        """Generated C plus a driver calling ``function`` (``main.c``, ``Makefile``) in ``directory``; a controller is ``roscom_opt.controller.write_controller``."""
        from .codegen import write_example
        return write_example(self.functions.values(), directory, function, name)

    def check_feasible(self, q0=None, x=None, p=None, random_starts: int = feasibility.RANDOM_STARTS, seed: int = 0):
        """Whether the tightened set has a point: a phase-1 NLP from ``q0``, zero and a few random starts.

        Returns a :class:`~roscom_opt.feasibility.Feasibility` (the best point, the set's depth there, the
        rows ``q0`` misses: a start outside a set that has points). Raises
        :class:`~roscom_opt.errors.EmptySetError`, naming the rows that stay positive at the best point,
        where the set has none. ``x`` and ``p`` default to zeros.
        """
        return feasibility.check(self, q0, x, p, random_starts=random_starts, seed=seed)

    def row_labels(self) -> list[str]:
        return [row.label for row in self.rows]


def _key_part(name: str, value):
    """``value`` as plain data that determines it; a type not known here is refused, not guessed."""
    if name == "constraint_set":
        exprs = ca.Function("key", [value.q, value.x, value.p], [ca.vertcat(*[c.expr for c in value])])
        return exprs.serialize(), [(c.name, c.kind, c.tolerance) for c in value]
    if isinstance(value, Slack):
        return value.kind, value.beta
    if isinstance(value, np.ndarray):
        return str(value.dtype), value.shape, value.tolist()
    if isinstance(value, list) and all(isinstance(row, Row) for row in value):
        return [astuple(row) for row in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"ConstraintManifold.build_key: attribute {name!r} of type {type(value).__name__} has no key; "
                    "add it to NUMBERS_ONLY if it never changes the maps, or to _key_part")


def _function(name, inputs, outputs, names_in, names_out) -> ca.Function:
    """A Function with dense outputs, so that callers bind plain column-major arrays.

    Common subexpressions are merged: the discrete maps evaluate the same rows at
    several predicted states, and the Euler and discrete maps share their prefix.
    """
    return ca.Function(name, inputs, [ca.densify(o) for o in outputs], names_in, names_out, {"cse": True})


class ManifoldFunctions(Mapping):
    """A manifold's Functions by name (``FUNCTION_NAMES``): listing them builds nothing, reading one
    builds its group (``GROUPS``) if no manifold of the same build has yet."""

    def __init__(self, manifold: ConstraintManifold, built: "_Built"):
        self._manifold, self._built = manifold, built

    def __getitem__(self, name: str) -> ca.Function:
        if name not in _GROUP_OF:
            raise KeyError(f"no manifold Function named {name!r}; have {list(FUNCTION_NAMES)}")
        return self._built.function(self._manifold, name)

    def __iter__(self):
        return iter(FUNCTION_NAMES)

    def __len__(self) -> int:
        return len(FUNCTION_NAMES)

    @property
    def built_groups(self) -> frozenset[str]:
        """The groups of ``GROUPS`` built so far (by any manifold sharing this build)."""
        return frozenset(self._built.groups)


class _Built:
    """One build's Functions, grown group by group; the maps are built on the rows group's user rows, so
    that the maps and the rows' Functions call the same Functions (generated once in one C file)."""

    def __init__(self):
        self.functions: dict[str, ca.Function] = {}
        self.groups: set[str] = set()
        self._rows: tuple[_UserRows, type] | None = None

    def function(self, manifold: ConstraintManifold, name: str) -> ca.Function:
        if name not in self.functions:
            if self._rows is None:
                rows, user, T = manifold._build_rows()
                self.functions.update(rows)
                self.groups.add("rows")
                self._rows = user, T
            group = _GROUP_OF[name]
            if group not in self.groups:
                self.functions.update(manifold._maps(*self._rows, group))
                self.groups.add(group)
        return self.functions[name]


@dataclass(frozen=True)
class _UserRows:
    """The user's rows as SX Functions: slack-free rows, Jacobians, and the viability's drift term."""

    e: ca.Function
    jacobians: ca.Function
    drift: ca.Function


def _swept_jacobians(e: ca.Function, slack_rows: list[int], slack: Slack) -> ca.Function:
    """``jacobians`` by algorithmic differentiation of ``e`` swept in a loop, one row (reverse mode) or
    one variable (forward mode) a pass, whichever needs fewer passes.

    The same exact derivatives as the symbolic Jacobian, to round-off; its code is one derivative of
    the rows, not the whole Jacobian: on 50 joints x 10 rows of benchmarks/_common.chain_manifold the
    symbolic Jacobian is 26k instructions that gcc -O2 needs 17 s for, and the layer's Functions
    compiled in 29 s with it, 5 s with the sweep.
    """
    nq, nx, m = e.nnz_in(0), e.nnz_in(1), e.nnz_out(0)
    # Only non-empty inputs go through the loop: CasADi's generated loop over an empty argument
    # does pointer arithmetic on 0, which gcc warns about (and -Werror refuses).
    kept = [i for i in range(4) if e.nnz_in(i)]
    inner = [ca.SX.sym(e.name_in(i), e.size_in(i)) for i in kept]
    full = [inner[kept.index(i)] if i in kept else ca.SX(*e.size_in(i)) for i in range(4)]
    rows_fn = ca.Function("e_rows", inner, [e(*full)])
    q, x, p, r = (ca.MX.sym(name, e.size_in(i)) for i, name in enumerate(("q", "x", "p", "r")))
    args = [(q, x, p, r)[i] for i in kept]
    wrt = [kept.index(0)] + ([kept.index(1)] if nx else [])
    s = ca.MX.sym("s", len(slack_rows))
    rows = rows_fn(*args)
    if m <= nq + nx:
        adjoint = rows_fn.reverse(1).map(m, "serial")(*args, rows, ca.DM.eye(m))
        J_q, J_x = adjoint[wrt[0]].T, adjoint[wrt[1]].T if nx else ca.MX(m, 0)
    else:
        eye = ca.DM.eye(nq + nx)
        seeds = [ca.DM.zeros(rows_fn.nnz_in(k), nq + nx) for k in range(len(kept))]
        seeds[wrt[0]] = eye[:nq, :]
        if nx:
            seeds[wrt[1]] = eye[nq:, :]
        J = rows_fn.forward(1).map(nq + nx, "serial")(*args, rows, *seeds)
        J_q, J_x = J[:, :nq], J[:, nq:]
    # The slack columns diag(h'(s)) on the slack rows, with the sparsity the symbolic Jacobian has.
    columns = ca.MX(ca.Sparsity.triplet(m, len(slack_rows), slack_rows, list(range(len(slack_rows)))), slack.dh(s))
    return ca.Function("jacobians", [q, s, x, p, r], [ca.horzcat(J_q, columns), J_x])


def _clipped(u: ca.SX, nq: int, lo: ca.SX, hi: ca.SX) -> ca.SX:
    """The joint part of ``[command; slack rates]`` clipped into its box (where correction alone leaves it)."""
    return ca.vertcat(ca.fmin(ca.fmax(u[:nq], lo), hi), u[nq:])


def _col(value, n: int) -> np.ndarray:
    if value is None:
        return np.zeros(n)
    return np.asarray(value, dtype=float).reshape(n)
