"""The safety layer: a tangent-space action in, a joint command out, every step.

``SafetyLayer`` is one class for every method: the manifold decides ROSCOM
(tightened) or ATACOM (``risk="none"``), ``mode`` decides null-space map or
QP projection, ``level`` velocity or acceleration commands.

The hot path, :meth:`SafetyLayer.command`, with a compiler, is one call of the generated C
controller's step (:mod:`roscom_opt.controller`): the same code a robot's controller links, so
the two cannot drift apart; QP mode projects that step's command in Python, from the rows the
step left in its workspace (one library for both modes). The interpreted path (``compiled=False``)
runs the same step in Python around the map Function, bound once to preallocated arrays through
``Function.buffer()``. Nothing symbolic is built and nothing is allocated per step but the
returned copy (and, in QP mode, the projection's arrays and the workspace's snapshot).
"""
from __future__ import annotations

import ctypes
import warnings

import casadi as ca
import numpy as np

from .actuator import Actuator, ActuatorState
from .errors import (ActionError, CodegenError, CompilerNotFoundError, EmptySetError, InfeasibleError,
                     InfeasibleWarning, InvalidParameterError, PlantMismatchWarning, QPSolverError, StartOutsideError,
                     StartOutsideWarning, StateError, shown)
from . import controller as c_step
from .discrete import DISCRETISATIONS
from .feasibility import local_search, phase1
from .fastcall import BoundFunction
from .manifold import ConstraintManifold
from .qp import REFERENCE_FEASIBLE, ProjectionQP
from .tracking import MIN_SAMPLES, REFRESH, TrackingMargin
from .tangent import null_space_svd, procrustes_align

LEVELS = ("velocity", "acceleration")
MODES = ("nullspace", "qp")
FALLBACKS = ("nullspace", "stop", "raise")
BASIS_TOLERANCE = 1e-9
START_TOLERANCE = 1e-9  # a start this close to a bound counts as on it (round-off of the rows)
# A slack past this has run away: h(s) would claim 5e5 of room, where rows are metres or radians
# (their rates at the acceleration level). Only a plant that stopped following the commands gets there.
SLACK_LIMIT = 1e3
NONFINITE_WHY = (": a row or its gradient is undefined or overflows there (refused; the layer "
                 "is as it was)")
BOX_TOLERANCE = 1e-9  # a predicted excess past this is the box binding (templates/controller.c)
INFEASIBLE_STEPS = 10  # rank-deficient steps missing their targets in a row: the set is empty here
# NAME_project's failures, named as ProjectionQP names DAQP's.
_C_QP_FAILURES = {c_step.ERR_QP_INFEASIBLE: "primal infeasible", c_step.ERR_QP_ITERATIONS: "iteration limit"}
TRACKING_CAP_SHARE = 0.5  # the default tracking cap: this share of the set's depth (roscom_opt.tracking)
# A plant that the declared model (exact integrator and actuator) explains misses its predicted
# configuration by round-off; one that departs from it by more than this, on this many steps in a row, is reported.
MISMATCH_TOLERANCE = 1e-6
MISMATCH_STEPS = 3


def _stage(value, target: np.ndarray, name: str) -> None:
    """Copy ``value`` into ``target`` (a fast path for an array of the right shape); a wrong size is a StateError."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != target.shape:
        if arr.size != target.size:
            raise (ActionError if name == "action" else StateError)(
                f"{name} must have {target.size} elements, got shape {arr.shape}")
        arr = arr.reshape(target.shape)
    target[...] = arr


def _limit(value, n: int, name: str) -> np.ndarray:
    if value is None:
        return np.full(n, np.inf)
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    if np.any(np.isnan(arr)) or np.any(arr <= 0):
        raise InvalidParameterError(f"{name} must be > 0 (inf for none), got {shown(value)}")
    return arr


class SafetyLayer:
    """Maps an action ``alpha`` in ``[-1, 1]^action_dim`` to a joint velocity or acceleration command.

    Parameters
    ----------
    manifold: the tightened manifold (``ConstraintSet.tighten``).
    dt: control period, used to integrate the slack variables.
    level: ``"velocity"`` returns ``dq``; ``"acceleration"`` returns ``ddq`` (viability form).
    mode: ``"nullspace"`` (ATACOM's map) or ``"qp"`` (the null-space command projected onto
        the linearised tightened set by a QP).
    K_c, K_v: error-correction gains on ``c`` and, at the acceleration level, on the viability
        constraint ``psi = dc/dt + K_c c``.
    velocity_limit, acceleration_limit: per-joint limits the command respects by scaling the
        action (error correction keeps priority).
    action_scale: multiplies ``alpha``; by default the largest finite command limit.
    compiled: ``True`` compiles the Functions to C (raises without a compiler), ``False`` keeps the
        interpreted CasADi path, ``"auto"`` compiles when a compiler exists and warns otherwise.
    discretisation: ``"discrete"`` (default) makes the command consistent with the sampled plant
        (``q+ = q + dt u``, or the zero-order-hold double integrator): every tightened inequality
        holds at every sample whenever the box leaves room (``roscom_opt.discrete``);
        ``"euler"`` is the paper's continuous-time map, kept to reproduce its experiments.
    tracking_margin: budget the plant's tracking error like constraint noise (``roscom_opt.tracking``):
        each step's innovation ``e(measured) - e(predicted)`` of every slack row is estimated online
        and the row tightened for it. An ideal plant gets no margin. Default: on with the discrete map
        (it needs its prediction), off with the Euler map.
    tracking_cap: the largest tracking margin of each slack row, so that a plant that stops following
        the commands cannot tighten the set until it is empty: ``None`` (default) takes half of each row's
        room at the point of the set found deepest by a phase-1 NLP at the first reset's ``x`` and ``p``
        (:meth:`ConstraintManifold.check_feasible`), so that the set keeps that point with every margin at its cap;
        a number or one per row sets it; ``inf`` leaves it unbounded. A margin held at its cap sets
        ``diagnostics["tracking_capped"]`` (C: ``WARN_TRACKING_CAPPED``) and the layer keeps commanding.
    strict_actions: an action outside ``[-1, 1]`` is clipped into it and counted
        (``diagnostics["actions_clipped"]``; C: ``WARN_ACTION_CLIPPED``), as the ATACOM reference does;
        with ``strict_actions=True`` it raises :class:`ActionError` instead.
    strict: rows in conflict (rank lost) that miss their sampled targets for ``INFEASIBLE_STEPS`` steps
        in a row mean that the tightened set is empty where the robot is: the layer warns
        (:class:`InfeasibleWarning`, once an episode; C: ``WARN_INFEASIBLE``) and goes on commanding its
        least-squares compromise, or with ``strict=True`` raises :class:`InfeasibleError`.
    actuator: how the plant executes a command (:mod:`roscom_opt.actuator`): ``FirstOrderLag(rate)``
        (velocity level), ``Delay(steps)``, or both added. The discrete map predicts through it, and the
        returned command is what to send; at the velocity level ``dq``, where given, is the velocity
        the joints apply now (the lag's state). Needs the discrete map and null-space mode.
    mismatch_tolerance, mismatch_steps: a plant whose configuration misses the map's prediction, in
        the rows' units (``J_q (q - q_predicted)``; what ``x`` and ``p`` did is not the plant), by more than
        ``mismatch_tolerance`` on ``mismatch_steps`` consecutive steps is not the declared one: the layer
        warns :class:`~roscom_opt.errors.PlantMismatchWarning` once per episode and counts the steps in
        ``diagnostics["plant_mismatches"]`` (discrete map only).
    qp_solver, qp_gamma, qp_fallback, qp_tolerance: QP mode backend, inequality decay rate, what a failed
        solve returns (the null-space command, a stop, or a :class:`QPSolverError`), and how far a
        bound may be missed. ``"auto"``: ``"compiled"`` where the step is compiled, the step's own dual
        active-set solver in C (``NAME_project``: no Python between the step and its projection), else
        ``"daqp"``, a persistent, warm-started DAQP workspace (on the 7-joint arm's QPs 5.2x faster than
        persistent OSQP at 1e-9 and more accurate, ``BENCHMARKS.md``); ``"osqp"``, the design card's
        choice, and any qpsolvers backend remain available.

    A call that raises leaves the layer exactly as it was (state, slack, basis, cascade memory, tracking
    estimate, counters): the next step runs as if the failed one had not been made.
    """

    def __init__(self, manifold: ConstraintManifold, dt: float, level: str = "velocity", mode: str = "nullspace",
                 K_c: float = 10.0, K_v: float = 20.0, velocity_limit=None, acceleration_limit=None,
                 action_scale=None, compiled="auto", qp_solver: str = "auto", qp_gamma: float | None = None,
                 qp_fallback: str = "nullspace", qp_tolerance: float = 1e-9, discretisation: str = "discrete",
                 tracking_margin: bool | None = None, tracking_cap=None, strict_actions: bool = False,
                 strict: bool = False, actuator: Actuator | None = None,
                 mismatch_tolerance: float = MISMATCH_TOLERANCE, mismatch_steps: int = MISMATCH_STEPS):
        # A copy (pickle, deepcopy) is this constructor called again, then the carried state put back.
        self._arguments = {k: v for k, v in locals().items() if k not in ("self", "manifold", "__class__")}
        if not isinstance(manifold, ConstraintManifold):
            raise InvalidParameterError(f"manifold must be a ConstraintManifold (from ConstraintSet.tighten), got {type(manifold).__name__}")
        for name, value, allowed in (("level", level, LEVELS), ("mode", mode, MODES), ("qp_fallback", qp_fallback, FALLBACKS),
                                     ("discretisation", discretisation, DISCRETISATIONS)):
            if value not in allowed:
                raise InvalidParameterError(f"{name} must be one of {allowed}, got {shown(value)}")
        for name, value in (("dt", dt), ("K_c", K_c), ("K_v", K_v), ("qp_gamma", K_c if qp_gamma is None else qp_gamma),
                            ("qp_tolerance", qp_tolerance)):
            if not np.isfinite(value) or value <= 0:
                raise InvalidParameterError(f"{name} must be finite and > 0, got {shown(value)}")
        self.manifold, self.level, self.mode = manifold, level, mode
        self.discretisation = discretisation
        self._discrete = discretisation == "discrete"
        self._map_name = ("discrete_" if self._discrete else "") + f"{level}_map"
        self._rows_name = "constraint_rows" if level == "velocity" else "viability_rows"
        self._cascade = self._discrete and level == "acceleration"
        if tracking_margin and not self._discrete:
            raise InvalidParameterError("tracking_margin needs discretisation='discrete' (it uses its prediction)")
        self._tracking = TrackingMargin(manifold) if (self._discrete if tracking_margin is None else tracking_margin) \
            else None
        self.dt = float(dt)
        m = manifold
        if actuator is not None and not isinstance(actuator, Actuator):
            raise InvalidParameterError(f"actuator must be a roscom_opt FirstOrderLag, Delay or their sum, got "
                                        f"{type(actuator).__name__}")
        if actuator is not None and not self._discrete:
            raise InvalidParameterError(f"actuator={actuator!r} needs discretisation='discrete' (the map predicts "
                                        "through it)")
        if actuator is not None and mode == "qp":
            raise InvalidParameterError(f"actuator={actuator!r}: mode='qp' does not project through an actuator "
                                        "(its rows are the current state's); use mode='nullspace'")
        self.actuator = actuator
        self._actuator = ActuatorState(actuator, level, m.nq, self.dt) if actuator is not None else None
        if not (np.isfinite(mismatch_tolerance) and mismatch_tolerance > 0):
            raise InvalidParameterError(f"mismatch_tolerance must be finite and > 0, got {shown(mismatch_tolerance)}")
        if isinstance(mismatch_steps, bool) or int(mismatch_steps) != mismatch_steps or mismatch_steps < 1:
            raise InvalidParameterError(f"mismatch_steps must be an integer >= 1, got {shown(mismatch_steps)}")
        self.mismatch_tolerance, self.mismatch_steps = float(mismatch_tolerance), int(mismatch_steps)
        self._mismatch_run, self._mismatch_warned = 0, False
        self.nq, self.action_dim = m.nq, m.tangent_dim
        self.velocity_limit = _limit(velocity_limit, m.nq, "velocity_limit")
        self.acceleration_limit = _limit(acceleration_limit, m.nq, "acceleration_limit")
        command_limit = self.velocity_limit if level == "velocity" else self.acceleration_limit
        finite = command_limit[np.isfinite(command_limit)]
        default_scale = float(finite.max()) if finite.size else 1.0
        self.action_scale = _limit(default_scale if action_scale is None else action_scale,
                                   self.action_dim, "action_scale")
        self.K_c, self.K_v = float(K_c), float(K_v)
        self.strict_actions, self.strict = bool(strict_actions), bool(strict)
        self._cap_pending = tracking_cap is None and self._tracking is not None  # found at the first reset
        if self._tracking is not None and tracking_cap is not None:
            cap = np.broadcast_to(np.asarray(tracking_cap, dtype=float), (m.n_rows,))
            if np.any(np.isnan(cap)) or np.any(cap < 0):
                raise InvalidParameterError(f"tracking_cap must be >= 0 (inf for none), got {shown(tracking_cap)}")
            self._tracking.cap[:] = cap
        self._warned_infeasible = False
        self._saved_diagnostics: dict = {}
        self.compiled = False
        self._diagnostics = {"rank_deficient": False, "smallest_pivot": np.inf, "basis_resets": 0,
                             "qp_status": None, "qp_fallbacks": 0, "steps": 0, "predicted_excess": 0.0,
                             "tracking_margin": 0.0, "cascade_restarts": 0, "actions_clipped": 0,
                             "infeasible_steps": 0, "tracking_capped": False, "plant_mismatches": 0}
        # Both modes run the compiled step (QP mode projects its command afterwards, from the rows the
        # step leaves in the workspace): one library, cached by its sources, whatever the mode.
        self._c = self._compile_step(compiled) if compiled is not False else None
        if self._c is None:
            # A layer whose C step did not compile runs interpreted (warned once, above).
            self._functions = self._select_functions()
            self._bind()
        else:
            self._bind_compiled_step()
        self.qp_fallback = qp_fallback
        self.qp_gamma = float(K_c if qp_gamma is None else qp_gamma)
        self.qp_tolerance = float(qp_tolerance)
        self.qp_solver = None
        self._qp = None  # a Python solver (ProjectionQP); None in null-space mode and for the compiled one
        if mode == "qp":
            self.qp_solver = ("compiled" if self._c is not None else "daqp") if qp_solver == "auto" else qp_solver
            if self.qp_solver == "compiled" and self._c is None:
                raise InvalidParameterError("qp_solver='compiled' is the compiled step's own solver, and this layer "
                                            "runs interpreted (compiled=False, or no C compiler): use 'auto' or 'daqp'")
            self._qp_checkpoint = c_step.Checkpoint(self._c) if self._c is not None else None
            if self.qp_solver != "compiled":
                eq = np.array([not r.has_slack for r in m.rows])
                self._eq_rows, self._in_rows = np.flatnonzero(eq), np.flatnonzero(~eq)
                self._qp = ProjectionQP(m.nq, self._eq_rows.size, self._in_rows.size, self.qp_solver, qp_tolerance)
                self._qp_room = np.empty(m.n_rows)
                if not self._eq_rows.size:  # all rows inequalities, in order: a slice takes them without a copy
                    self._in_rows = slice(None)
                # The compiled step writes the QP's data straight into its buffers (NAME_projection_rows).
                self._qp_pointers = tuple(b.ctypes.data for b in self._qp.buffers)
        self._offsets_version = m.offsets_version
        self._ready = False

    # ----- copies ------------------------------------------------------------
    def __getstate__(self) -> dict:
        """The manifold, the constructor's arguments and the carried state: compiled code, bound buffers and
        the QP workspace are rebuilt by the copy (the compiled step from the cache, keyed by its sources)."""
        arguments = dict(self._arguments, compiled=True if self.compiled else False)
        return {"manifold": self.manifold, "arguments": arguments, "snapshot": self._snapshot(),
                "offsets_version": self._offsets_version}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["manifold"], **state["arguments"])
        self._restore(state["snapshot"])
        self._offsets_version = state["offsets_version"]

    # ----- set-up ------------------------------------------------------------
    def step_options(self) -> c_step.StepOptions:
        """This layer's numbers, as the C controller's ``NAME_params`` holds them."""
        m, t = self.manifold, self._tracking
        kappa, sigma = np.zeros(m.n_rows), np.zeros(m.n_rows)
        if t is not None:
            kappa[t.rows], sigma[t.rows] = t.kappa, t.sigma
        return c_step.StepOptions(
            dt=self.dt, K_c=self.K_c, K_v=self.K_v, velocity_limit=self.velocity_limit.copy(),
            acceleration_limit=self.acceleration_limit.copy(), action_scale=self.action_scale.copy(),
            offsets=m.offsets.copy(), tracking=t is not None,
            tracking_min_samples=t.min_samples if t else MIN_SAMPLES,
            tracking_refresh=t.refresh if t else REFRESH,
            tracking_kappa=kappa, tracking_sigma=sigma,
            tracking_cap=t.cap.copy() if t is not None else np.full(m.n_rows, np.inf),
            actuator_rate=self._actuator.rate.copy() if self._actuator is not None else np.ones(m.nq),
            actuator_delay=self.actuator.delay if self.actuator is not None else 0,
            mismatch_tolerance=self.mismatch_tolerance, mismatch_steps=self.mismatch_steps,
            strict_actions=self.strict_actions, strict=self.strict)

    def _compiled(self, build, compiled):
        """``build()`` (a compilation), or None with a warning where it fails and ``compiled`` is ``"auto"``."""
        try:
            result = build()
        except (CompilerNotFoundError, CodegenError) as exc:
            if compiled is True:
                raise
            warnings.warn(f"safety layer runs on the interpreted CasADi path (slower): {exc}", RuntimeWarning)
            return None
        self.compiled = True
        return result

    def _compile_step(self, compiled) -> c_step.CompiledStep | None:
        return self._compiled(
            lambda: c_step.CompiledStep(self.manifold, self.level, self.discretisation, self.step_options()), compiled)

    def _bind_compiled_step(self) -> None:
        """The compiled step's workspace, viewed in place; staging arrays for the inputs, bound once."""
        m, c = self.manifold, self._c
        k, nz = self.action_dim, m.nz
        self._q, self._dq = np.zeros(m.nq), np.zeros(m.nq)
        self._x, self._dx, self._p = np.zeros(m.nx), np.zeros(m.nx), np.zeros(m.np)
        self._alpha = np.zeros(k)
        self._command = np.zeros(m.nq)
        self._pointers = {name: getattr(self, f"_{name}").ctypes.data
                          for name in ("alpha", "q", "dq", "x", "dx", "p", "command")}
        self._s = c.view("s")
        self._N_prev = c.view("N_prev")
        self._N_view = self._N_prev.reshape(k, nz).T
        self._psi_prev = c.view("psi_prev")
        self._c_offsets = c.view("offsets")
        if self._tracking is not None:
            self._tracking.share(c.view("innovation_sums"), c.view("margin"), c.view("innovation_count", ctypes.c_long),
                                 c.view("tracking_cap"))
        self._u = c.outputs["u"]
        self._J_q = c.outputs["J_q"].reshape(m.nq, m.n_rows).T
        self._c_predicted, self._c_q_predicted = c.view("predicted_prev"), c.view("q_predicted_prev")

    def _select_functions(self) -> dict[str, ca.Function]:
        """The Functions the interpreted step calls (the compiled step generates the same ones)."""
        every = self.manifold.functions
        names = [self._map_name, "manifold_jacobian", self._rows_name, "constraint_rows"]
        if self._cascade:
            names.append("discrete_acceleration_start")
        return {name: every[name] for name in names}

    def _bind(self) -> None:
        m = self.manifold
        k, nz = self.action_dim, m.nz
        # Everything a step carries to the next lives in one buffer, so that a step that raises restores it
        # with one copy (``_carry``): state, slack, basis, cascade memory, offsets, prediction, tracking.
        sizes = {"q": m.nq, "dq": m.nq, "x": m.nx, "dx": m.nx, "p": m.np, "alpha": k, "s": m.n_slack,
                 "N_prev": nz * k, "psi_prev": m.n_rows, "r": m.n_rows, "offsets": m.n_rows, "predicted": m.n_rows,
                 "q_predicted": m.nq,
                 "sums": 2 * m.n_rows, "margin": m.n_rows, "cap": m.n_rows,
                 "pending": self._actuator.pending.size if self._actuator else 0, "lag_velocity": m.nq}
        self._carried = np.zeros(sum(sizes.values()))
        self._saved = np.zeros_like(self._carried)
        views, start = {}, 0
        for name, n in sizes.items():
            views[name] = self._carried[start:start + n]
            start += n
        self._q, self._dq, self._x, self._dx, self._p = (views[n] for n in ("q", "dq", "x", "dx", "p"))
        self._alpha, self._s, self._N_prev, self._psi_prev = (views[n] for n in ("alpha", "s", "N_prev", "psi_prev"))
        self._N_view = self._N_prev.reshape(k, nz).T  # column-major, as CasADi stores it
        if self._actuator is not None:
            self._actuator.share(views["pending"], views["lag_velocity"])
        self._v_lo, self._v_hi = -self.velocity_limit, self.velocity_limit.copy()  # the applied velocity's box
        self._measured = (np.zeros(m.nq), np.zeros(m.nq), np.zeros(m.nx))  # the state before an actuator's prediction
        # The offsets the Functions see: the manifold's (which re-tightening updates in place), less the
        # tracking margin; with the raw row values predicted for the next sample and measured at it.
        self._r, self._offsets = views["r"], views["offsets"]
        self._offsets[:] = m.offsets
        self._r[:] = m.offsets
        self._predicted, self._q_predicted = views["predicted"], views["q_predicted"]
        self._has_prediction = False
        if self._tracking is not None:
            self._tracking.share(views["sums"], views["margin"], np.zeros(1, dtype=np.int64), views["cap"])
        self._saved_scalars: tuple = ()
        inputs = {"q": self._q, "s": self._s, "x": self._x, "p": self._p, "r": self._r, "dx": self._dx,
                  "N_prev": self._N_prev, "alpha": self._alpha, "K_c": np.array([self.K_c]),
                  "K_v": np.array([self.K_v]), "v_max": self.velocity_limit, "a_max": self.acceleration_limit,
                  "dt": np.array([self.dt]), "dq": self._dq, "psi_prev": self._psi_prev,
                  "v_lo": self._v_lo, "v_hi": self._v_hi,
                  "predicted_prev": self._predicted, "q_predicted_prev": self._q_predicted}
        self._map = BoundFunction(self._functions[self._map_name], inputs)
        self._jac = BoundFunction(self._functions["manifold_jacobian"], inputs)
        self._rows = BoundFunction(self._functions[self._rows_name], inputs)
        self._positions = BoundFunction(self._functions["constraint_rows"], inputs)
        self._start = BoundFunction(self._functions["discrete_acceleration_start"], inputs) if self._cascade else None
        out = self._map.out
        self._u = out["u"]
        self._J_q = out["J_q"].reshape(m.nq, m.n_rows).T

    @property
    def outputs(self) -> dict[str, np.ndarray]:
        """The map's outputs of the last step (``u`` = [command; slack rates], ``N``, ``c``, ...), by name.

        Arrays are overwritten by the next step; copy what you keep.
        """
        return self._c.outputs if self._c is not None else self._map.out

    @property
    def diagnostics(self) -> dict:
        """The last step's: ``steps``, ``basis_resets``, ``rank_deficient``, ``predicted_excess``, ..."""
        if self._c is not None:
            c = self._c.diagnostics
            self._diagnostics.update(
                steps=c.steps, basis_resets=c.basis_resets, cascade_restarts=c.cascade_restarts,
                smallest_pivot=c.smallest_pivot, rank_deficient=bool(c.rank_deficient),
                predicted_excess=c.predicted_excess, tracking_margin=c.tracking_margin,
                actions_clipped=c.actions_clipped, infeasible_steps=c.infeasible_steps,
                tracking_capped=bool(c.tracking_capped), plant_mismatches=c.plant_mismatches)
            if self._ready:
                self._diagnostics["start_violation"] = c.start_violation
        return self._diagnostics

    @property
    def slack(self) -> np.ndarray:
        return self._s

    # ----- per episode ------------------------------------------------------
    def reset(self, q0, dq0=None, x=None, p=None, dx=None, strict: bool = False) -> None:
        """Start an episode at the state: slack from the state, a fresh SVD tangent basis.

        A start outside the tightened inequalities (beyond ``START_TOLERANCE``)
        warns with :class:`~roscom_opt.errors.StartOutsideWarning`, naming each
        row and its excess, or raises :class:`~roscom_opt.errors.StartOutsideError`
        with ``strict=True``. Otherwise that row gets zero slack and error
        correction brings it back at rate ``K_c``; ``diagnostics["start_violation"]``
        holds the largest excess. A reset that raises leaves the layer as it was.
        """
        snapshot = self._snapshot()
        try:
            self._reset(q0, dq0, x, p, dx, strict)
        except BaseException:
            self._restore(snapshot)
            raise

    def _reset(self, q0, dq0, x, p, dx, strict: bool) -> None:
        m = self.manifold
        if self._c is not None:
            self._ready = False
            self._stage_state(q0, dq0, x, dx, p)
            self._c_offsets[:] = m.offsets
            self._offsets_version = m.offsets_version
            code = self._c.reset(*self._state_pointers(q0, dq0, x, dx, p))
            if code < 0:
                self._raise_step_error(code)
            positions = self._c.view("positions")
        else:
            self._copy_state(q0, dq0, x, dx, p)
            self._offsets[:] = m.offsets
            self._offsets_version = m.offsets_version
            self._update_offsets()
            self._has_prediction = False
            self._positions.trigger()
            positions = self._positions.out["rows"]
            if not np.isfinite(positions).all():
                raise StateError(f"the rows are not finite at the start q={shown(self._q)}{NONFINITE_WHY}")
        outside = {m.rows[i].label: float(positions[i]) for i in m.slack_rows if positions[i] > START_TOLERANCE}
        if outside:
            listed = ", ".join(f"{label} by {excess:.3g}" for label, excess in outside.items())
            message = f"the start is outside the tightened set: {listed}"
            if strict:
                raise StartOutsideError(message, outside)
            warnings.warn(message + "; error correction brings it back at rate K_c", StartOutsideWarning, stacklevel=3)
        if self._cap_pending:
            self._set_tracking_cap()
        self._warned_infeasible = False
        if self._c is not None:
            self._diagnostics.update(qp_fallbacks=0, qp_status=None)
            self._mismatch_warned = False
            self._ready = True
            return
        self._alpha[:] = 0.0
        self._mismatch_run, self._mismatch_warned = 0, False
        if self._actuator is not None:
            self._actuator.reset(dq0)
            self._predict_through_actuator(dq0 is not None)
        self._start_from_state()
        self._jac.trigger()
        J_z = self._jac.out["J_z"].reshape(m.nz, m.n_rows).T
        # The basis closest to the first coordinate axes (joints first), as the C step starts: the same
        # basis whatever the SVD's rotation within the null space, and alpha_i moves joint i where it can.
        self._N_view[...] = procrustes_align(null_space_svd(J_z, self.action_dim), np.eye(m.nz, self.action_dim))
        self.diagnostics.update(rank_deficient=False, basis_resets=0, qp_fallbacks=0, steps=0, qp_status=None,
                                predicted_excess=0.0, cascade_restarts=0, actions_clipped=0, infeasible_steps=0,
                                plant_mismatches=0,
                                start_violation=float(max(0.0, positions[m.slack_rows].max(initial=0.0))))
        if self._actuator is not None:
            self._restore_measured()
        self._ready = True

    def _set_tracking_cap(self) -> None:
        """The default tracking cap: half of each row's room at the phase-1 point of this start's x and p
        (a phase-1 NLP, once): that point keeps every row with every margin at its cap, so the set has a point."""
        m, t = self.manifold, self._tracking
        found = phase1(m, self._q, self._x, self._p, random_starts=0)
        t.cap[m.slack_rows] = TRACKING_CAP_SHARE * np.maximum(found.room[m.slack_rows], 0.0) if not found.empty else 0.0
        self._cap_pending = False

    def _snapshot(self, checkpoint: "c_step.Checkpoint | None" = None):
        """What a failed reset or step restores: the carried state, its flags and the diagnostics.

        The compiled workspace is saved into ``checkpoint`` where one is given (what a step changes, into
        buffers allocated once), else copied whole.
        """
        if checkpoint is not None:
            checkpoint.save()
            memory = checkpoint
        else:
            memory = (self._c.memory if self._c is not None else self._carried).copy()
        count = self._tracking.samples if self._tracking is not None else 0
        capped = self._tracking.capped if self._tracking is not None else False
        return (memory, count, capped, self._ready, self._has_prediction if self._c is None else None,
                self._warned_infeasible, self._cap_pending, dict(self._diagnostics))

    def _restore(self, snapshot) -> None:
        memory, count, capped, self._ready, has_prediction, self._warned_infeasible, self._cap_pending, diagnostics \
            = snapshot
        if isinstance(memory, c_step.Checkpoint):
            memory.restore()
        elif self._c is not None:
            self._c.memory[...] = memory
        else:
            self._carried[:] = memory
            self._has_prediction = has_prediction
            if self._tracking is not None:
                self._tracking.restore(count, capped)
        self._diagnostics.clear()
        self._diagnostics.update(diagnostics)

    def _predict_through_actuator(self, measured_dq: bool) -> None:
        """The map's state becomes the one at which the next command acts; its box, the applied velocity's."""
        for kept, value in zip(self._measured, (self._q, self._dq, self._x)):
            kept[:] = value
        a = self._actuator
        a.predict(self._q, self._dq, self._x, self._dx, measured_dq)
        if self.level == "velocity":
            np.subtract(a.hold, a.rate * self.velocity_limit, out=self._v_lo)
            np.add(a.hold, a.rate * self.velocity_limit, out=self._v_hi)

    def _restore_measured(self) -> None:
        for value, kept in zip((self._q, self._dq, self._x), self._measured):
            value[:] = kept

    # ----- per step ---------------------------------------------------------
    def command(self, alpha, q, dq=None, x=None, dx=None, p=None) -> np.ndarray:
        """Joint command for the action ``alpha`` at the current state.

        ``alpha`` outside ``[-1, 1]`` is clipped into it (counted; ``strict_actions=True`` raises
        :class:`ActionError`). A call that raises leaves the layer exactly as it was.
        """
        if not self._ready:
            raise StateError("call SafetyLayer.reset(q0) before command()")
        if self._c is not None:
            return self._compiled_command(alpha, q, dq, x, dx, p)  # the C step restores itself on an error
        self._saved[:] = self._carried
        scalars = (self._has_prediction, self._tracking.samples if self._tracking is not None else 0,
                   self._tracking.capped if self._tracking is not None else False)
        self._saved_diagnostics.update(self._diagnostics)
        try:
            return self._interpreted_command(alpha, q, dq, x, dx, p)
        except BaseException:
            self._carried[:] = self._saved
            self._has_prediction = scalars[0]
            if self._tracking is not None:
                self._tracking.restore(scalars[1], scalars[2])
            self._diagnostics.update(self._saved_diagnostics)
            raise

    def _clip_action(self, alpha) -> bool:
        """The scaled, clipped action into ``_alpha``; True where it was outside ``[-1, 1]``."""
        a = np.asarray(alpha, dtype=float)
        if a.size != self.action_dim:
            raise ActionError(f"action must have {self.action_dim} elements, got shape {a.shape}")
        a = a.reshape(self.action_dim)
        if not np.isfinite(a).all():
            raise ActionError(f"action contains NaN or inf: {shown(a)}")
        np.clip(a, -1.0, 1.0, out=self._alpha)
        clipped = bool(np.any(self._alpha != a))
        if clipped and self.strict_actions:
            raise ActionError(f"action outside [-1, 1] with strict_actions=True: {shown(a)}")
        self._alpha *= self.action_scale
        return clipped

    def _interpreted_command(self, alpha, q, dq, x, dx, p) -> np.ndarray:
        clipped = self._clip_action(alpha)
        if self.manifold.offsets_version != self._offsets_version:
            self._new_offsets()
        self._copy_state(q, dq, x, dx, p)
        self._update_offsets()
        if self._actuator is not None:
            self._predict_through_actuator(dq is not None)
        self._map.trigger()
        out = self._map.out
        if out["basis_defect"][0] > BASIS_TOLERANCE:
            if self._discrete:
                self._s[:] = out["s_sync"]  # the slack the map used, synchronised where it claimed too much room
            self._reinitialise_basis()
        u = self._u
        # A NaN slack compares False too, so a non-finite cascade restarts as well.
        if self._cascade and not out["slack_size"][0] <= SLACK_LIMIT:
            self._restart_cascade()
        if not np.isfinite(u).all():
            raise StateError(f"safety layer produced a non-finite command {shown(u)} at q={shown(self._q)}"
                             f"{NONFINITE_WHY}")
        pivot = out["smallest_pivot"][0]
        d = self.diagnostics
        d["smallest_pivot"] = pivot
        d["rank_deficient"] = bool(pivot < self.manifold.rank_tol)
        d["actions_clipped"] += clipped
        command = u[:self.nq].copy()
        if self._discrete:
            d["predicted_excess"] = out["predicted_excess"][0]
            conflict = d["rank_deficient"] and d["predicted_excess"] > BOX_TOLERANCE
            d["infeasible_steps"] = d["infeasible_steps"] + 1 if conflict else 0
            if d["infeasible_steps"] >= INFEASIBLE_STEPS:
                self._infeasible()
        d["steps"] += 1
        self._N_prev[:] = out["N"]
        if self._qp is not None:
            command = self._project(command)
        # The projection moved the command; the rows it reaches move with it, to first order.
        moved = self._J_q @ (command - u[:self.nq]) if self._qp is not None else None
        if self._discrete:
            if self._has_prediction:
                self._check_mismatch(out["state_innovation"])
            if self._tracking is not None and self._has_prediction and \
                    self._tracking.accumulate(out["innovation_moments"]):
                d["tracking_margin"] = float(self._tracking.margin.max(initial=0.0))
                d["tracking_capped"] = self._tracking.capped
            self._predicted[:] = out["predicted"]
            self._q_predicted[:] = out["q_next"]
            if moved is not None:
                self._predict_projection(command - u[:self.nq], moved, self._predicted, self._q_predicted)
            self._has_prediction = True
        if self._discrete:
            self._s[:] = out["s_next"]  # the synchronised slack, integrated: one copy
        else:
            self._s += self.dt * u[self.nq:]
        if self._cascade:
            self._psi_prev[:] = out["psi"]
            if moved is not None:
                self._psi_prev += 0.5 * self.dt * moved
        if self._actuator is not None:
            command = self._actuator.command(command)
            self._restore_measured()
        return command

    def _predict_projection(self, shift: np.ndarray, moved: np.ndarray, rows: np.ndarray, q: np.ndarray) -> None:
        """Move the next sample's predicted rows and configuration by the QP's change ``shift`` of the command."""
        scale = self.dt if self.level == "velocity" else 0.5 * self.dt ** 2
        rows += scale * moved
        q += scale * shift

    def _infeasible(self) -> None:
        """Rows in conflict have missed their targets for INFEASIBLE_STEPS steps: warn once an episode, or raise."""
        if self.strict:
            raise InfeasibleError(self._infeasible_message())
        if not self._warned_infeasible:
            self._warned_infeasible = True
            warnings.warn(self._infeasible_message(), InfeasibleWarning, stacklevel=4)

    def _infeasible_message(self) -> str:
        return (f"safety layer: the tightened set is empty at q={shown(self._q)}: rows in conflict (rank lost) have "
                f"missed their sampled targets for {INFEASIBLE_STEPS} steps in a row; "
                f"ConstraintManifold.check_feasible() names the rows that contradict each other")

    def _check_mismatch(self, innovation: np.ndarray) -> None:
        """Count a step whose rows missed the prediction, after ``mismatch_steps`` such steps in a row; warn once."""
        worst = float(np.abs(innovation).max(initial=0.0))
        self._mismatch_run = self._mismatch_run + 1 if worst > self.mismatch_tolerance else 0
        if self._mismatch_run < self.mismatch_steps:
            return
        self._diagnostics["plant_mismatches"] += 1
        if not self._mismatch_warned:
            self._warn_mismatch(worst, self._mismatch_run, stacklevel=5)

    def _warn_mismatch(self, worst: float, run: int, stacklevel: int = 4) -> None:
        """PlantMismatchWarning, once per episode (``stacklevel``: the user's call of ``command``)."""
        self._mismatch_warned = True
        if self.actuator is not None:
            declared = f"actuator {self.actuator!r}"
        else:
            declared = "no actuator (q+ = q + dt u)" if self.level == "velocity" else "no actuator (the zero-order hold)"
        warnings.warn(
            f"safety layer: the measured state has departed from the map's prediction by up to {worst:.3g} on "
            f"{run} steps in a row (mismatch_tolerance {self.mismatch_tolerance:g}), with {declared} declared: the "
            "plant is not the model, so the noise-free rows may pass their bounds. Declare the actuator "
            "(roscom_opt.fit_actuator estimates lag and delay from a log) or budget the error (tracking_margin); "
            "diagnostics['plant_mismatches'] counts these steps", PlantMismatchWarning, stacklevel=stacklevel)

    def _compiled_command(self, alpha, q, dq, x, dx, p) -> np.ndarray:
        """One call of the compiled step; the action and the state staged in arrays bound once."""
        _stage(alpha, self._alpha, "action")
        self._stage_state(q, dq, x, dx, p)
        if self.manifold.offsets_version != self._offsets_version:
            self._new_offsets()
        ptr = self._pointers
        # QP mode projects after the step: a projection that raises puts the workspace back as it was.
        snapshot = self._snapshot(self._qp_checkpoint) if self.qp_solver is not None else None
        code = self._c.step(ptr["alpha"], *self._state_pointers(q, dq, x, dx, p), ptr["command"])
        if code:
            if code < 0:
                self._raise_step_error(code)
            if code & c_step.WARN_CASCADE_RESTART:
                self._warn_cascade_restart()
            if code & c_step.WARN_INFEASIBLE:
                self._infeasible()
            if code & c_step.WARN_PLANT_MISMATCH and not self._mismatch_warned:
                self._warn_mismatch(float(np.abs(self._c.outputs["state_innovation"]).max()),
                                    int(self._c.view("mismatch_run", ctypes.c_long)[0]))
        if self.qp_solver is None:
            return self._command.copy()
        if self._qp is None:  # the step's own solver: the command projected in C, and the prediction moved with it
            try:
                return self._project_in_c()
            except BaseException:
                self._restore(snapshot)
                raise
        u_ref = self._command.copy()
        try:
            command = self._project_compiled(u_ref)
        except BaseException:
            self._restore(snapshot)
            raise
        return self._follow(command, u_ref)

    def _follow(self, command: np.ndarray, u_ref: np.ndarray) -> np.ndarray:
        """``command``, after the compiled step's prediction and cascade memory follow it from ``u_ref``."""
        if command is u_ref:  # the reference stands: nothing the step predicted moves
            return command
        # The projection moved the command; the rows the step predicted move with it, to first order.
        moved = self._J_q @ (command - u_ref)
        if self._discrete:
            self._predict_projection(command - u_ref, moved, self._c_predicted, self._c_q_predicted)
        if self._cascade:
            self._psi_prev += 0.5 * self.dt * moved
        return command

    def _stage_state(self, q, dq, x, dx, p) -> None:
        if q is None:
            raise StateError(f"q is required at the {self.level} level")
        _stage(q, self._q, "q")
        for name, value, target in (("dq", dq, self._dq), ("x", x, self._x), ("dx", dx, self._dx), ("p", p, self._p)):
            if value is not None:
                _stage(value, target, name)

    def _state_pointers(self, q, dq, x, dx, p) -> tuple:
        """The staged arrays' addresses, NULL (None) for an input not given: the step keeps its last value."""
        ptr = self._pointers
        return (ptr["q"] if q is not None else None, ptr["dq"] if dq is not None else None,
                ptr["x"] if x is not None else None, ptr["dx"] if dx is not None else None,
                ptr["p"] if p is not None else None)

    def _raise_step_error(self, code: int):
        """The exception the Python path raises for what the compiled step refused."""
        argument = c_step.ARGUMENTS.get(self._c.diagnostics.bad_argument, "?")
        staged = {"alpha": self._alpha, "q": self._q, "dq": self._dq, "x": self._x, "dx": self._dx, "p": self._p}
        if code == c_step.ERR_NULL_ARGUMENT:
            raise StateError(f"{argument} is required at the {self.level} level")
        if code == c_step.ERR_NONFINITE_INPUT and argument == "alpha":
            raise ActionError(f"action contains NaN or inf: {shown(self._alpha)}")
        if code == c_step.ERR_NONFINITE_INPUT:
            raise StateError(f"{argument} contains NaN or inf: {shown(staged.get(argument))}")
        if code == c_step.ERR_ACTION_RANGE:
            raise ActionError(f"action outside [-1, 1] with strict_actions=True: {shown(self._alpha)}")
        if code == c_step.ERR_INFEASIBLE:
            raise InfeasibleError(self._infeasible_message())
        if code == c_step.ERR_NONFINITE_OUTPUT and not self._ready:
            raise StateError(f"the rows are not finite at the start q={shown(self._q)}{NONFINITE_WHY}")
        if code == c_step.ERR_NONFINITE_OUTPUT:
            raise StateError(f"safety layer produced a non-finite command {shown(self._u)} at q={shown(self._q)}"
                             f"{NONFINITE_WHY}")
        if code == c_step.ERR_BASIS:
            raise StateError(f"the SVD of the tangent basis did not converge at q={shown(self._q)}")
        raise StateError(f"the compiled safety step failed with code {code} (roscom_opt/templates/controller.h)")

    def _new_offsets(self) -> None:
        """The manifold was re-tightened: take its offsets, unless they empty the set at the last state.

        The compiled step's ``NAME_set_offsets`` decides (a local phase 1 from that state); the
        interpreted path runs its twin. A refusal keeps the old offsets until the next re-tightening
        and raises :class:`InfeasibleError`, the layer otherwise unchanged.
        """
        m = self.manifold
        self._offsets_version = m.offsets_version
        if self._c is not None:
            code = self._c.set_offsets(m.offsets.ctypes.data)
            if code == c_step.ERR_INFEASIBLE:
                empty = True
            elif code < 0:
                self._raise_step_error(code)
            else:
                return
        else:
            margin = self._tracking.margin if self._tracking is not None else 0.0
            empty = local_search(m, self._q, self._x, self._p, m.offsets - margin)
            if not empty:
                self._offsets[:] = m.offsets
                return
        raise InfeasibleError(
            f"the re-tightened offsets {shown(m.offsets)} empty the tightened set at q={shown(self._q)} (no point "
            f"of it found from there): refused, the layer keeps its offsets {shown(self._current_offsets())}")

    def _current_offsets(self) -> np.ndarray:
        return self._c_offsets if self._c is not None else self._offsets

    def _update_offsets(self) -> None:
        if self._tracking is None:
            self._r[:] = self._offsets
        else:
            np.subtract(self._offsets, self._tracking.margin, out=self._r)

    @property
    def tracking(self) -> TrackingMargin | None:
        """The online estimate of the plant's tracking error and its margins (None when off)."""
        return self._tracking

    def _copy_state(self, q, dq, x, dx, p) -> None:
        for name, value, target in (("q", q, self._q), ("dq", dq, self._dq), ("x", x, self._x),
                                    ("dx", dx, self._dx), ("p", p, self._p)):
            if value is None:
                if name == "q" or (name == "dq" and self.level == "acceleration"):
                    raise StateError(f"{name} is required at the {self.level} level")
                continue
            arr = np.asarray(value, dtype=float)
            if arr.size != target.size:
                raise StateError(f"{name} must have {target.size} elements, got shape {arr.shape}")
            target[:] = arr.reshape(target.size)
            if not np.isfinite(target).all():
                raise StateError(f"{name} contains NaN or inf: {shown(arr)}")

    def _restart_cascade(self) -> None:
        """The slack ran away (the plant stopped following, or the QP moved the commands): start afresh here.

        The acceleration level's sampled cascade follows its own memory, which assumes the plant moved
        as commanded; where it did not for many steps the slack can run away. Recovery is what a reset
        does, at this state: slack from the viability rows, memory from the Euler step.
        """
        self._start_from_state()
        self._map.trigger()
        self.diagnostics["cascade_restarts"] += 1
        self._warn_cascade_restart()

    def _warn_cascade_restart(self) -> None:
        warnings.warn(f"safety layer: the acceleration cascade's slack ran away (|s| > {SLACK_LIMIT:g}: a plant that "
                      f"did not follow the commands, or a QP projection far from them); restarted at "
                      f"q={shown(self._q)} (diagnostics['cascade_restarts'] = {self.diagnostics['cascade_restarts']})",
                      RuntimeWarning, stacklevel=4)

    def _start_from_state(self) -> None:
        """Slack from the state's rows and, for the acceleration cascade, its memory from the Euler step."""
        self._rows.trigger()
        self._s[:] = self.manifold.slack_from_rows(self._rows.out["rows"])
        if self._cascade:
            self._start.trigger()
            self._psi_prev[:] = self._start.out["psi_start"]

    def _reinitialise_basis(self) -> None:
        """Consecutive null spaces were too far apart for the polar iteration: restart it from an SVD."""
        m = self.manifold
        self._jac.trigger()
        J_z = self._jac.out["J_z"].reshape(m.nz, m.n_rows).T
        previous = self._N_view.copy()
        self._N_view[...] = procrustes_align(null_space_svd(J_z, self.action_dim), previous)
        self.diagnostics["basis_resets"] += 1
        self._map.trigger()

    def _project(self, u_ref: np.ndarray) -> np.ndarray:
        return self._settle(self._qp.solve_step(u_ref, *self._projection_data(u_ref)), u_ref)

    def _projection_data(self, u_ref: np.ndarray) -> tuple:
        """The QP's rows as room from ``u_ref`` (``ProjectionQP.solve_step``'s arguments after ``u_ref``), from the
        last step's outputs; the compiled step computes the same in C (``NAME_projection_rows``)."""
        out = self.outputs
        J_q, g, J_x_dx = self._J_q, out["g_rows"], out["J_x_dx"]
        gamma, dt = self.qp_gamma, self.dt
        room = self._qp_room  # each row's room from u_ref: A (u - u_ref) <= room
        if self.level == "velocity":
            A = J_q
            if self._discrete:
                # Rows linearised at the sampled prediction of u_ref, not at the current state:
                # e(q + dt u) ~ e_next + dt J (u - u_ref) <= (1 - gamma dt) e.
                np.multiply(g, 1.0 - gamma * dt, out=room)
                np.subtract(room, out["e_next"], out=room)
                np.divide(room, dt, out=room)
            else:
                np.subtract(-gamma * g - J_x_dx, A @ u_ref, out=room)
            lo, hi = -self.velocity_limit, self.velocity_limit
        elif self._discrete:
            # Rows at the sampled prediction of u_ref under the zero-order hold, with the map's bound:
            # e(q+) ~ e_next + dt^2/2 J (u - u_ref) <= max(0, (1 - gamma dt) e), which the map's command
            # meets to its round-off (BOX_TOLERANCE) wherever the box left room; an equality row keeps
            # the map's prediction (its target is the cascade's memory, not a decay of e). The box is
            # the velocity rows' (discrete.VelocityRows).
            A = J_q * (0.5 * dt ** 2)
            np.multiply(g, 1.0 - gamma * dt, out=room)
            np.maximum(room, 0.0, out=room)
            room += BOX_TOLERANCE - out["e_next"]
            room[self._eq_rows] = 0.0
            rate = min(self.K_v, 1.0 / dt)
            lo = np.maximum(-self.acceleration_limit, -rate * (self.velocity_limit + self._dq))
            hi = np.minimum(self.acceleration_limit, rate * (self.velocity_limit - self._dq))
        else:
            A = J_q * dt
            np.subtract(-gamma * g - J_x_dx - J_q @ self._dq, A @ u_ref, out=room)
            lo = np.maximum(-self.acceleration_limit, (-self.velocity_limit - self._dq) / dt)
            hi = np.minimum(self.acceleration_limit, (self.velocity_limit - self._dq) / dt)
        eq, ineq = self._eq_rows, self._in_rows
        A_eq, room_eq = (A[eq], room[eq]) if eq.size else (None, None)
        return A_eq, room_eq, A[ineq], room[ineq], lo, hi

    def _project_compiled(self, u_ref: np.ndarray) -> np.ndarray:
        """:meth:`_project` with the QP's data from the compiled step (the same rows, written in C)."""
        qp = self._qp
        code = self._c.projection_rows(self.qp_gamma, qp.tolerance, self._pointers["command"], *self._qp_pointers)
        if code < 0:
            raise StateError(f"the compiled step refused QP mode's rows (code {code})")
        if code == 0:  # the reference stands: its own projection, exact, and no solver call
            self._diagnostics["qp_status"] = REFERENCE_FEASIBLE
            return u_ref
        return self._settle(qp.solve_filled(u_ref), u_ref)

    def _project_in_c(self) -> np.ndarray:
        """QP mode on the compiled step's own solver (``NAME_project``)."""
        code = self._c.project(self.qp_gamma, self.qp_tolerance, self._pointers["command"])
        if code >= 0:
            self._diagnostics["qp_status"] = "solved" if code == c_step.PROJECTED else REFERENCE_FEASIBLE
            return self._command.copy()
        if code not in _C_QP_FAILURES:
            raise StateError(f"the compiled QP projection failed with code {code} at q={shown(self._q)}")
        self._diagnostics["qp_status"] = _C_QP_FAILURES[code]
        u_ref = self._command.copy()
        return self._follow(self._fall_back(_C_QP_FAILURES[code], u_ref), u_ref)

    def _settle(self, result, u_ref: np.ndarray) -> np.ndarray:
        """The projection's command, or the fallback's where it failed."""
        self._diagnostics["qp_status"] = result.status
        if result.status == REFERENCE_FEASIBLE:
            return u_ref
        if result.success:
            return result.u.copy()
        return self._fall_back(result.status, u_ref)

    def _fall_back(self, status: str, u_ref: np.ndarray) -> np.ndarray:
        """A failed projection's command, as ``qp_fallback`` says: ``u_ref``, a stop, or an error."""
        self._diagnostics["qp_fallbacks"] += 1
        if self.qp_fallback == "raise":
            raise QPSolverError(f"QP projection failed: {status}")
        if self.qp_fallback == "stop":
            if self.level == "velocity":
                return np.zeros(self.nq)
            return np.clip(-self._dq / self.dt, -self.acceleration_limit, self.acceleration_limit)
        return u_ref
