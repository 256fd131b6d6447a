"""A gymnasium task on any user's system: the plant executes the layer's command, the noise is drawn.

:func:`~roscom_opt.verify.verify` counts violations of the *true* constraints a
task reports. The built-in tasks simulate their robots; this one turns a
:class:`~roscom_opt.system_file.System` into a task, so that any constraint set
can be certified:

- the plant is exact by default (:func:`integrate`: ``q+ = q + dt u`` at the
  velocity level, the zero-order-hold double integrator at the acceleration
  level), through the actuator that ``layer_options["actuator"]`` declares, or the
  system file's ``plant``: a function ``plant(q, dq, u, dt, rng)`` or an undeclared
  :class:`~roscom_opt.actuator.Actuator` (a real servo the layer does not know of);
- ``x`` moves at the constant velocity ``dx0``;
- each step draws every constraint's noise ``eps`` from its declared model
  (Gaussian; ``Samples`` resampled; an online estimate at its current moments),
  or from a standardised law of :mod:`roscom_opt.noise_laws` with the model's
  mean and std, and reports ``expr(q, x, p0) + eps`` in ``info["constraints"]``.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np

from .actuator import Actuator, ActuatorPlant
from .constraints import ConstraintSet
from .errors import InvalidParameterError, StateError
from .noise import Samples
from .noise_laws import law as standard_law
from .system_file import System

DECLARED = "declared"


def integrate(level: str, q: np.ndarray, dq: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The exact plant of a command held for ``dt``: returns the next ``(q, dq)``."""
    if level == "velocity":
        return q + dt * u, u.copy()
    return q + dt * dq + 0.5 * dt * dt * u, dq + dt * u


class PlantTask(gym.Env):
    """The system of a system file as a task the :class:`~roscom_opt.wrappers.SafeActionWrapper` can drive.

    The observation is ``[q, dq, x]``; the reward is 0 (the task exists to be
    certified, not learned); ``info["cost"]`` is the summed excess of the true
    constraints over their limits. Episodes restart from ``q0`` after
    ``max_episode_steps``.
    """

    metadata = {"render_modes": []}

    def __init__(self, system: System, noise_law: str = DECLARED, max_episode_steps: int = 1000):
        if int(max_episode_steps) < 1:
            raise InvalidParameterError(f"max_episode_steps must be >= 1, got {max_episode_steps!r}")
        self.system = system
        m = system.manifold
        self.command_level = system.level
        self.dt = system.dt
        options = system.layer_options
        self.velocity_limit = np.broadcast_to(np.asarray(options.get("velocity_limit", np.inf), float), (m.nq,)).copy()
        command_limit = self.velocity_limit if self.command_level == "velocity" else np.broadcast_to(
            np.asarray(options.get("acceleration_limit", np.inf), float), (m.nq,))
        self.action_space = gym.spaces.Box(-command_limit, command_limit, dtype=np.float64)
        n_obs = 2 * m.nq + m.nx
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n_obs,), dtype=np.float64)
        self.max_episode_steps = int(max_episode_steps)
        self._cset = m.constraint_set
        self._values = m.functions["constraint_values"]
        self._draws = [self._sampler(c.name, c.noise, noise_law) for c in self._cset]
        self._limits = [(c.name, c.is_equality, c.tolerance) for c in self._cset]
        self._q, self._dq = system.q0.copy(), system.dq0.copy()
        self._x = system.x0.copy()
        self._steps = 0
        actuator = system.plant if isinstance(system.plant, Actuator) else \
            options.get("actuator") if system.plant is None else None
        self._actuator = ActuatorPlant(actuator, self.command_level, m.nq, self.dt) if actuator is not None else None
        if self._actuator is not None:
            self._actuator.reset(self._dq)

    @staticmethod
    def _sampler(name, noise, noise_law):
        if noise is None:
            return lambda rng: 0.0
        if noise_law == DECLARED:
            if isinstance(noise, Samples):
                values = np.asarray(noise.values, dtype=float)
                return lambda rng: float(values[rng.integers(values.size)])
            mean, std = noise.moments()
            return lambda rng: mean + std * float(rng.standard_normal())
        draw = standard_law(noise_law)
        mean, std = noise.moments()
        z = np.empty(1)

        def sample(rng):
            draw(rng, z)
            return mean + std * float(z[0])
        return sample

    # -- what the safety layer reads -----------------------------------------
    def manifold_state(self) -> dict[str, np.ndarray]:
        s = self.system
        return {"q": self._q.copy(), "dq": self._dq.copy(), "x": self._x.copy(), "dx": s.dx0.copy(),
                "p_measured": s.p0.copy(), "p_nominal": s.p0.copy()}

    def constraint_set(self) -> ConstraintSet:
        return self._cset

    # -- gymnasium -----------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        s = self.system
        self._q, self._dq, self._x = s.q0.copy(), s.dq0.copy(), s.x0.copy()
        self._steps = 0
        if self._actuator is not None:
            self._actuator.reset(self._dq)
        return self._observation(), {}

    def step(self, action):
        u = np.asarray(action, dtype=float).reshape(self._q.size)
        s = self.system
        if self._actuator is not None:
            q, dq = self._actuator.step(self._q, self._dq, u)
        elif s.plant is None:
            q, dq = integrate(self.command_level, self._q, self._dq, u, self.dt)
        else:
            q, dq = s.plant(self._q.copy(), self._dq.copy(), u.copy(), self.dt, self.np_random)
            q, dq = np.asarray(q, dtype=float).reshape(self._q.size), np.asarray(dq, dtype=float).reshape(self._q.size)
            if not (np.isfinite(q).all() and np.isfinite(dq).all()):
                raise StateError(f"{s.path}: plant() returned a non-finite state q={q!r}, dq={dq!r}")
        self._q, self._dq = q, dq
        self._x = self._x + self.dt * s.dx0
        self._steps += 1
        values = np.asarray(self._values(self._q, self._x, s.p0)).ravel()
        true = {}
        cost = 0.0
        for i, (name, is_equality, tolerance) in enumerate(self._limits):
            true[name] = float(values[i] + self._draws[i](self.np_random))
            cost += max(abs(true[name]) - tolerance, 0.0) if is_equality else max(true[name], 0.0)
        truncated = self._steps >= self.max_episode_steps
        return self._observation(), 0.0, False, truncated, {"cost": cost, "constraints": true}

    def _observation(self) -> np.ndarray:
        return np.concatenate([self._q, self._dq, self._x])
