"""Declared actuators: how the plant executes a command, so that the map can predict through it.

A joint servo does not apply its command at once: ``FirstOrderLag(a)`` applies
``v+ = v + a (u - v)`` (velocity level), ``Delay(d)`` applies each command ``d``
samples after it was sent (either level); ``FirstOrderLag(a) + Delay(d)`` is both.
The layer predicts the state at which its command will start to act and solves
for the *applied* velocity there (``docs/math.md``, "Declared actuators");
:class:`ActuatorState` is that prediction and the commands in flight.
:func:`fit_actuator` estimates a lag and a delay from a logged command/velocity trace.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from .errors import InvalidParameterError, shown

MAX_FIT_DELAY = 20
MIN_FIT_R_SQUARED = 0.5  # a fit that explains less of the velocity's changes describes no lag


class Actuator:
    """A first-order lag with rate ``rate`` (1: none) after a delay of ``delay`` samples (0: none)."""

    def __init__(self, rate=1.0, delay: int = 0):
        arr = np.asarray(rate, dtype=float)
        if arr.ndim > 1 or arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr <= 0) or np.any(arr > 1):
            raise InvalidParameterError(f"FirstOrderLag rate must be in (0, 1] (a scalar or one per joint), "
                                        f"got {shown(rate)}")
        if isinstance(delay, bool) or not isinstance(delay, numbers.Integral) or delay < 0:
            raise InvalidParameterError(f"Delay steps must be a non-negative integer, got {delay!r}")
        self.rate = arr.copy()
        self.delay = int(delay)

    @property
    def lags(self) -> bool:
        return bool(np.any(self.rate < 1.0))

    def __add__(self, other: "Actuator") -> "Actuator":
        """Both in series (they commute): delays add; two lags would be a second-order actuator."""
        if not isinstance(other, Actuator):
            return NotImplemented
        if self.lags and other.lags:
            raise InvalidParameterError("two FirstOrderLags in series are a second-order actuator, which is not "
                                        "modelled; declare one lag (fit_actuator estimates it)")
        return Actuator(self.rate if self.lags else other.rate, self.delay + other.delay)

    def __eq__(self, other) -> bool:
        return isinstance(other, Actuator) and self.delay == other.delay and np.array_equal(self.rate, other.rate)

    def __repr__(self) -> str:
        parts = []
        if self.lags:
            rate = self.rate.item() if self.rate.ndim == 0 else self.rate.tolist()
            parts.append(f"FirstOrderLag({rate!r})")
        if self.delay:
            parts.append(f"Delay({self.delay})")
        return " + ".join(parts) or "Actuator()"

    def rates(self, level: str, nq: int) -> np.ndarray:
        """The lag rate per joint for a layer at ``level``; a lag at the acceleration level is refused."""
        if self.lags and level != "velocity":
            raise InvalidParameterError(f"{self!r}: FirstOrderLag is a velocity-level actuator "
                                        f"(v+ = v + rate (u - v)), but the layer's level is {level!r}; at the "
                                        "acceleration level declare Delay only")
        if self.rate.ndim == 1 and self.rate.size != nq:
            raise InvalidParameterError(f"FirstOrderLag rate has {self.rate.size} values, the layer has {nq} joints")
        return np.broadcast_to(self.rate, (nq,)).copy()


class FirstOrderLag(Actuator):
    """``v+ = v + rate (u - v)`` per sample: the applied velocity follows the command with rate in (0, 1]."""

    def __init__(self, rate):
        super().__init__(rate=rate)


class Delay(Actuator):
    """Each command is applied ``steps`` samples after it was sent."""

    def __init__(self, steps: int):
        super().__init__(delay=steps)


class ActuatorState:
    """The commands in flight and the lag's velocity of one layer, and the state they lead to.

    ``predict`` runs the pending commands through the model from the measured state; the map
    then acts at the predicted state, on the applied velocity ``w = hold + rate u``.
    """

    def __init__(self, actuator: Actuator, level: str, nq: int, dt: float):
        self.actuator, self.level, self.dt = actuator, level, float(dt)
        self.rate = actuator.rates(level, nq)
        self.pending = np.zeros((actuator.delay, nq))  # oldest first
        self.velocity = np.zeros(nq)  # the lag's state: the velocity applied over the last interval
        self.hold = np.zeros(nq)  # (1 - rate) v^: the part of the next applied velocity the command does not set

    def share(self, pending: np.ndarray, velocity: np.ndarray) -> None:
        """Keep the commands in flight and the lag's velocity in the layer's carried memory from now on
        (flat views), so that a step that fails restores them with the rest."""
        pending[:], velocity[:] = self.pending.ravel(), self.velocity
        self.pending, self.velocity = pending.reshape(self.pending.shape), velocity

    def reset(self, dq) -> None:
        """Nothing known in flight: every pending command holds the measured velocity (zero acceleration)."""
        v = np.zeros_like(self.velocity) if dq is None or self.level != "velocity" else np.asarray(dq, float).ravel()
        self.pending[...] = v
        self.velocity[:] = v

    def predict(self, q: np.ndarray, dq: np.ndarray, x: np.ndarray, dx: np.ndarray, measured_dq: bool) -> None:
        """``(q, dq, x)`` in place: the state when the next command starts to act.

        At the velocity level ``dq``, where measured, is the lag's state (the velocity applied over the
        last interval); otherwise the layer's own prediction of it is used.
        """
        dt = self.dt
        if self.level == "velocity":
            self._now = (dq if measured_dq else self.velocity).copy()
            v = self._now
            for u in self.pending:
                v = v + self.rate * (u - v)
                q += dt * v
            self._at_effect = v
            np.multiply(1.0 - self.rate, v, out=self.hold)
        else:
            for a in self.pending:
                q += dt * dq + 0.5 * dt * dt * a
                dq += dt * a
        if x.size:
            x += self.pending.shape[0] * dt * dx

    def command(self, applied: np.ndarray) -> np.ndarray:
        """The command that makes the actuator apply ``applied`` (after :meth:`predict`); it joins the pending ones."""
        u = (applied - self.hold) / self.rate if self.level == "velocity" else applied.copy()
        if self.level == "velocity":
            acting = self.pending[0] if self.pending.shape[0] else u  # the command the plant applies now
            self.velocity[:] = self._now + self.rate * (acting - self._now)
        if self.pending.shape[0]:
            self.pending[:-1] = self.pending[1:]
            self.pending[-1] = u
        return u


@dataclass(frozen=True)
class ActuatorFit:
    """What :func:`fit_actuator` found: the model to declare and how well it explains the log."""

    actuator: Actuator
    rate: np.ndarray  # per joint
    delay: int
    time_constant: np.ndarray  # per joint, s: the lag's -dt / ln(1 - rate) (0 where rate = 1)
    residual_std: np.ndarray  # per joint, of the one-step velocity prediction, in the log's units
    r_squared: float  # of the velocity changes, all joints
    residuals: dict[int, float]  # total squared residual for every delay tried


def fit_actuator(u_log, v_log, dt: float, q_log=None, max_delay: int = MAX_FIT_DELAY) -> ActuatorFit:
    """Least-squares lag and delay from a logged trace: ``u_log[k]`` the command sent at sample ``k``,
    ``v_log[k]`` the joint velocity measured at sample ``k`` (arrays ``(steps, joints)``, or 1-D for one joint),
    and optionally ``q_log[k]`` the joint positions measured there.

    The model is the layer's: the velocity applied over ``[k, k+1]`` is
    ``w_k = v_log[k] + a (u_log[k-d] - v_log[k])``. ``w_k`` is ``(q_log[k+1] - q_log[k]) / dt`` where positions
    are given (what moves the joints, which a simulator's or a servo's end-of-sample velocity may not show),
    else ``v_log[k+1]`` (a pure lag's). For each delay ``d`` in ``0..max_delay`` the rate ``a`` (one per joint)
    is solved in closed form; the delay with the smallest residual wins. Rates above 1 (an overshooting
    servo) are clipped to 1, the declared model's limit.
    """
    u, v = (np.asarray(a, dtype=float) for a in (u_log, v_log))
    u, v = (a.reshape(-1, 1) if a.ndim == 1 else a for a in (u, v))
    if u.ndim != 2 or u.shape != v.shape:
        raise InvalidParameterError(f"u_log and v_log must have the same shape (steps, joints), got "
                                    f"{np.shape(u_log)} and {np.shape(v_log)}")
    if not (np.isfinite(u).all() and np.isfinite(v).all()):
        raise InvalidParameterError("u_log and v_log must be finite")
    if not (np.isfinite(dt) and dt > 0):
        raise InvalidParameterError(f"dt must be finite and > 0, got {shown(dt)}")
    if isinstance(max_delay, bool) or not isinstance(max_delay, numbers.Integral) or max_delay < 0:
        raise InvalidParameterError(f"max_delay must be a non-negative integer, got {max_delay!r}")
    if q_log is None:
        applied = v[1:]
    else:
        q = np.asarray(q_log, dtype=float).reshape(v.shape) if np.size(q_log) == v.size else None
        if q is None or not np.isfinite(q).all():
            raise InvalidParameterError(f"q_log must be finite, of the shape of v_log {v.shape}, got {np.shape(q_log)}")
        applied = np.diff(q, axis=0) / dt
    steps = u.shape[0]
    if steps < max_delay + 10:
        raise InvalidParameterError(f"fit_actuator needs at least max_delay + 10 = {max_delay + 10} samples, "
                                    f"got {steps}")
    change = applied[max_delay:] - v[max_delay:-1]
    best = None
    residuals = {}
    for d in range(max_delay + 1):
        gap = u[max_delay - d:steps - 1 - d] - v[max_delay:-1]
        power = np.einsum("ij,ij->j", gap, gap)
        if np.any(power <= 0):
            raise InvalidParameterError("the command never differs from the velocity on some joint: nothing to fit "
                                        "(log a trace that moves every joint)")
        rate = np.einsum("ij,ij->j", gap, change) / power
        miss = change - rate * gap
        residuals[d] = float(np.sum(miss * miss))
        if best is None or residuals[d] < residuals[best[0]]:
            best = (d, rate, miss)
    d, rate, miss = best
    total = float(np.sum((change - change.mean(axis=0)) ** 2))
    r_squared = 1.0 - residuals[d] / total if total > 0 else 1.0
    if np.any(rate <= 0) or r_squared < MIN_FIT_R_SQUARED:
        raise InvalidParameterError(f"the velocity does not follow the command as a lag and a delay (fitted rates "
                                    f"{shown(rate)}, delay {d}, R^2 {r_squared:.3g} < {MIN_FIT_R_SQUARED}): check that "
                                    "u_log and v_log are the same joints, in the same units and samples")
    rate = np.minimum(rate, 1.0)
    with np.errstate(divide="ignore"):
        tau = np.where(rate < 1.0, -float(dt) / np.log1p(-np.minimum(rate, 1.0 - 1e-15)), 0.0)
    actuator = Actuator(float(rate[0]) if rate.size == 1 else rate, d)
    return ActuatorFit(actuator, rate, d, tau, np.sqrt(np.mean(miss * miss, axis=0)), r_squared, residuals)


class ActuatorPlant:
    """A plant that executes commands through ``actuator``: the exact integrator behind the model.

    Started as the layer assumes (:meth:`ActuatorState.reset`): every pending command holds the
    start velocity (zero acceleration at the acceleration level). ``dq`` is the lag's state.
    """

    def __init__(self, actuator: Actuator, level: str, nq: int, dt: float):
        self.level, self.dt = level, float(dt)
        self.rate = actuator.rates(level, nq)
        self.pending = np.zeros((actuator.delay, nq))

    def reset(self, dq0) -> None:
        self.pending[...] = np.asarray(dq0, dtype=float).ravel() if self.level == "velocity" else 0.0

    def step(self, q: np.ndarray, dq: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        applied = u
        if self.pending.shape[0]:
            applied = self.pending[0].copy()
            self.pending[:-1] = self.pending[1:]
            self.pending[-1] = u
        dt = self.dt
        if self.level == "velocity":
            v = dq + self.rate * (applied - dq)
            return q + dt * v, v
        return q + dt * dq + 0.5 * dt * dt * applied, dq + dt * applied
