"""Any gymnasium env as a task the safety layer can drive: :func:`adapt`.

:class:`~roscom_opt.wrappers.SafeActionWrapper` drives a task through a small interface
(``command_level``, ``dt``, ``velocity_limit``, ``manifold_state()``, ``constraint_set()``, and an
action space that is the box of joint commands). An env written without roscom_opt in mind has
none of it; :func:`adapt` supplies it from a few functions of the env:

- ``q(env)``, ``dq(env)`` (and ``x``, ``dx``, ``p`` where the constraints have them) read the state;
- ``to_action(u, env)`` turns the layer's joint command ``u`` into the env's own action (a
  position delta, a torque through :mod:`roscom_opt.inverse_dynamics`, ...).

Every value these return is checked where it enters: a wrong length or an action outside the
env's action space raises an error that names the function at fault.
"""
from __future__ import annotations

from typing import Callable

import gymnasium as gym
import numpy as np

from .constraints import ConstraintSet
from .errors import ActionError, InvalidParameterError, StateError, shown

LEVELS = ("velocity", "acceleration")
# An action this far outside the env's bounds (relative to their scale) is round-off of to_action's
# arithmetic, and is put back on the bound; anything further is refused.
ACTION_TOLERANCE = 1e-9


def adapt(env: gym.Env, constraints: ConstraintSet, q: Callable, dq: Callable | None = None,
          to_action: Callable | None = None, dt: float | None = None, level: str = "velocity",
          velocity_limit=None, acceleration_limit=None, x: Callable | None = None, dx: Callable | None = None,
          p=None, p_measured=None) -> "AdaptedEnv":
    """``env`` with the task interface of :class:`~roscom_opt.wrappers.SafeActionWrapper`.

    Parameters
    ----------
    constraints: the :class:`~roscom_opt.ConstraintSet` in the joints ``q`` (and ``x``, ``p``).
    q, dq: ``q(env)``, ``dq(env)``: the joint positions and velocities, ``constraints.q``'s length.
        ``dq`` is required at the acceleration level; at the velocity level it defaults to the last
        commanded velocity (zero after a reset).
    to_action: ``to_action(u, env)``: the env's action for the joint command ``u`` (a velocity or an
        acceleration, per ``level``). Default: the env's action is the command itself.
    dt: the period of one ``env.step``. Required unless the env states it (``env.unwrapped.dt``, as
        gymnasium's MuJoCo envs do); a ``dt`` that contradicts the env's is refused.
    level: ``"velocity"`` or ``"acceleration"``: what the layer commands.
    velocity_limit, acceleration_limit: per-joint limits (a number or one per joint). The limit of
        the command level is required unless ``to_action`` is the default and the env's action box
        is symmetric, when it is that box.
    x, dx: ``x(env)``, ``dx(env)``: the uncontrollable state and its velocity, where the constraints
        have ``x`` (default: empty, or zero velocity).
    p, p_measured: the constraints' parameters: a vector, or ``p(env)``. ``p`` is the nominal value
        ROSCOM's layer is fed; ``p_measured`` (default ``p``) the noisy reading ATACOM is fed.
    """
    return AdaptedEnv(env, constraints, q, dq, to_action, dt, level, velocity_limit, acceleration_limit, x, dx, p,
                      p_measured)


class AdaptedEnv(gym.Wrapper):
    """An env with the task interface: joint commands in, the env's own actions out.

    Its action space is the box of joint commands at ``command_level``; :func:`adapt` builds it.
    """

    def __init__(self, env: gym.Env, constraints: ConstraintSet, q: Callable, dq: Callable | None,
                 to_action: Callable | None, dt: float | None, level: str, velocity_limit, acceleration_limit,
                 x: Callable | None, dx: Callable | None, p, p_measured):
        super().__init__(env)
        if not isinstance(constraints, ConstraintSet):
            raise InvalidParameterError(f"constraints must be a ConstraintSet, got {type(constraints).__name__}")
        if level not in LEVELS:
            raise InvalidParameterError(f"level must be one of {LEVELS}, got {shown(level)}")
        self._cset = constraints
        self.nq, self.nx, self.np = constraints.q.numel(), constraints.x.numel(), constraints.p.numel()
        self.command_level = level
        self.dt = _period(env, dt)
        _require_callable("q", q)
        if dq is None and level == "acceleration":
            raise InvalidParameterError("dq is required at the acceleration level: dq(env) -> joint velocities")
        for name, fn in (("dq", dq), ("to_action", to_action), ("x", x), ("dx", dx)):
            if fn is not None:
                _require_callable(name, fn)
        if self.nx and x is None:
            raise InvalidParameterError(f"the constraints have {self.nx} x variables: give x(env)")
        if self.np and p is None:
            raise InvalidParameterError(f"the constraints have {self.np} parameters: give p (a vector or p(env))")
        self._read = {"q": q, "dq": dq, "x": x, "dx": dx}
        self._p_nominal = _parameter("p", p, self.np)
        self._p_measured = self._p_nominal if p_measured is None else _parameter("p_measured", p_measured, self.np)
        self._to_action = to_action
        self.velocity_limit, command_limit = self._limits(velocity_limit, acceleration_limit)
        self.action_space = gym.spaces.Box(-command_limit, command_limit, dtype=np.float64)
        self._last_command = np.zeros(self.nq)

    def _limits(self, velocity_limit, acceleration_limit) -> tuple[np.ndarray, np.ndarray]:
        """The velocity limit and the command box; the command level's limit from the env where it is its action."""
        level = self.command_level
        given = {"velocity": velocity_limit, "acceleration": acceleration_limit}
        if given[level] is None:
            given[level] = self._native_limit(f"{level}_limit")
        velocity = _per_joint("velocity_limit", given["velocity"], self.nq, np.inf)
        command = velocity if level == "velocity" else _per_joint("acceleration_limit", given["acceleration"],
                                                                   self.nq, np.inf)
        if not np.isfinite(command).all():
            raise InvalidParameterError(f"{level}_limit must be finite at the {level} level (it bounds the command), "
                                        f"got {shown(command)}")
        return velocity, command

    def _native_limit(self, name: str) -> np.ndarray:
        space = self.env.action_space
        if self._to_action is not None:
            raise InvalidParameterError(f"{name} is required: with to_action the env's action space does not bound "
                                        "the joint command")
        if not (isinstance(space, gym.spaces.Box) and space.shape == (self.nq,)
                and np.array_equal(space.low, -space.high) and np.isfinite(space.high).all()):
            raise InvalidParameterError(f"{name} is required: the env's action space {space} is not a finite, "
                                        f"symmetric box of {self.nq} joint commands")
        return np.asarray(space.high, dtype=float)

    # -- the task interface ----------------------------------------------------------------
    def constraint_set(self) -> ConstraintSet:
        return self._cset

    def manifold_state(self) -> dict[str, np.ndarray]:
        env, read = self.env, self._read
        dq = self._last_command.copy() if read["dq"] is None else _vector("dq", read["dq"](env), self.nq)
        return {"q": _vector("q", read["q"](env), self.nq), "dq": dq,
                "x": _vector("x", read["x"](env), self.nx) if read["x"] else np.zeros(self.nx),
                "dx": _vector("dx", read["dx"](env), self.nx) if read["dx"] else np.zeros(self.nx),
                "p_nominal": self._p_nominal(env), "p_measured": self._p_measured(env)}

    # -- gymnasium ------------------------------------------------------------------------
    def reset(self, **kwargs):
        self._last_command[:] = 0.0
        return self.env.reset(**kwargs)

    def step(self, action):
        u = np.asarray(action, dtype=float).reshape(-1)
        if u.size != self.nq:
            raise ActionError(f"the joint command must have {self.nq} elements, got shape {np.shape(action)}")
        native = u.astype(self.env.action_space.dtype) if self._to_action is None else \
            self._checked_action(self._to_action(u.copy(), self.env))
        self._last_command[:] = u
        return self.env.step(native)

    def _checked_action(self, action):
        space = self.env.action_space
        if not isinstance(space, gym.spaces.Box):
            if not space.contains(action):
                raise ActionError(f"to_action returned {shown(action)}, outside the env's action space {space}")
            return action
        try:
            a = np.asarray(action, dtype=float).reshape(space.shape)
        except (TypeError, ValueError):
            raise ActionError(f"to_action returned {shown(action)}; the env's action space is {space}") from None
        low, high = space.low.astype(float), space.high.astype(float)
        scale = ACTION_TOLERANCE * (1.0 + np.maximum(np.abs(low), np.abs(high)))
        outside = ~((a >= low - scale) & (a <= high + scale))
        if outside.any():
            i = int(np.flatnonzero(outside.ravel())[0])
            raise ActionError(f"to_action returned an action outside the env's action space: element {i} is "
                              f"{a.ravel()[i]:.6g}, its bounds [{low.ravel()[i]:.6g}, {high.ravel()[i]:.6g}]"
                              f" (the command's limits are too wide for the env's actions)")
        return np.clip(a, low, high).astype(space.dtype)


def _period(env: gym.Env, dt) -> float:
    stated = getattr(env.unwrapped, "dt", None)
    stated = float(stated) if isinstance(stated, (int, float)) and np.isfinite(stated) and stated > 0 else None
    if dt is None:
        if stated is None:
            raise InvalidParameterError(f"dt is required: {type(env.unwrapped).__name__} does not state the period "
                                        "of one step (env.unwrapped.dt)")
        return stated
    if not np.isfinite(dt) or dt <= 0:
        raise InvalidParameterError(f"dt must be finite and > 0, got {shown(dt)}")
    if stated is not None and not np.isclose(float(dt), stated, rtol=1e-9, atol=0.0):
        raise InvalidParameterError(f"dt={dt!r} contradicts the env's own step period env.unwrapped.dt={stated!r}")
    return float(dt)


def _require_callable(name: str, fn) -> None:
    if not callable(fn):
        raise InvalidParameterError(f"{name} must be a function of the env, {name}(env), got {type(fn).__name__}")


def _parameter(name: str, value, n: int) -> Callable:
    """``value`` as a function of the env that returns a checked vector of ``n``."""
    if callable(value):
        return lambda env: _vector(name, value(env), n)
    fixed = _vector(name, np.zeros(n) if value is None else value, n)
    return lambda env: fixed.copy()


def _vector(name: str, value, n: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise StateError(f"{name} returned {shown(value)}, not a vector of {n} numbers") from None
    if arr.size != n:
        raise StateError(f"{name} returned {arr.size} values; the constraints have {n}")
    return arr


def _per_joint(name: str, value, n: int, default: float) -> np.ndarray:
    if value is None:
        return np.full(n, default)
    try:
        arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    except ValueError:
        raise InvalidParameterError(f"{name} must be a number or {n} numbers, got {shown(value)}") from None
    if np.isnan(arr).any() or (arr <= 0).any():
        raise InvalidParameterError(f"{name} must be > 0, got {shown(value)}")
    return arr
