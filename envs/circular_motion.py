"""Circular motion with stochastic constraints (ROSCOM appendix, Eq. 28-30).

A point mass in the plane must move along the unit circle, from (-1, 0) to a
goal on the circle, without dipping below the floor ``y = -0.5``. Both the
radius and the floor offset are uncertain: at every step the world draws a true
value, against which the cost is charged, and the sensor independently reports
a measured value, which is all a controller may see.
"""
from __future__ import annotations

import math

import casadi as ca
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from roscom_opt.constraints import ConstraintSet
from roscom_opt.errors import ActionError, InvalidParameterError, StateError, shown
from roscom_opt.noise import Gaussian

from roscom_opt.noise_laws import law

NOMINAL_RADIUS = 1.0
NOMINAL_FLOOR_OFFSET = 0.5
START_Q = (-1.0, 0.0)
# Goal angles whose nominal point lies on the circle above the floor: sin >= -0.5.
GOAL_ANGLE_RANGE = (-math.pi / 6.0, 7.0 * math.pi / 6.0)

# Rows of the per-step noise draw; its columns are (radius, floor offset).
_TRUE, _MEASURED = 0, 1


class CircularMotionEnv(gym.Env):
    """Double-integrator point mass on a stochastic circle-and-floor manifold.

    Action
        The planar acceleration in m/s^2, ``Box(-a_max, a_max, (2,))``; it is
        clipped to the box. ``a_max = 10`` and ``v_max = 1`` follow the ATACOM
        circular-motion task (``acc_max=10, vel_max=1``).
    Dynamics
        Exact zero-order hold of the double integrator (exact for an action held
        over the step): ``q += dq*dt + a*dt**2/2; dq += a*dt``.
    Observation (float32, 8 entries)
        ``[q_x, q_y, dq_x, dq_y, goal_x, goal_y, measured_radius, measured_floor_offset]``,
        the measurement being ``1 + eps_r'`` and ``0.5 + eps_f'``.
    Reward
        ``exp(-||q - q_goal||)`` (Eq. 28).
    Cost (``info["cost"]``)
        ``| ||q|| - (1 + eps_r) | + C_ineq`` with ``C_ineq = |y + 0.5 + eps_f|``
        when ``y < -(0.5 + eps_f)`` (Eq. 29-30). ``eps_r`` and ``eps_f`` are
        independent draws of ``noise_mean + noise_std * z`` taken at every
        step, ``z`` standardised from ``noise_law`` (Gaussian by default; see
        ``roscom_opt.noise_laws``); the sensor's ``eps_r'`` and ``eps_f'`` are
        two further independent draws, so the measurement carries no
        information about the noise the cost is charged against.
    Termination
        Only when the state stops being finite (a NaN action, say); then
        ``info["non_finite_state"]`` is True. Episodes are otherwise truncated
        by the registration's ``max_episode_steps=500``.
    Goal
        ``(cos goal_angle, sin goal_angle)``; the default angle 0 puts it at
        (1, 0), diametrically opposite the start, as in ATACOM. With
        ``random_goal=True`` the angle is drawn at every reset uniformly from
        ``GOAL_ANGLE_RANGE``, the arc above the nominal floor.

    Every ``info`` (from ``reset`` and ``step``) holds ``"cost"``,
    ``"constraints"`` (``"circle"``, ``"floor"``, ``"speed"``: the constraint
    expressions at the true draw, the last one for reporting only),
    ``"measurement"`` and ``"non_finite_state"``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}
    command_level = "acceleration"

    def __init__(self, render_mode: str | None = None, *, goal_angle: float = 0.0,
                 random_goal: bool = False, a_max: float = 10.0, v_max: float = 1.0,
                 dt: float = 0.01, noise_mean: float = 0.0, noise_std: float = 0.05,
                 eta: float = 0.99, noise_law: str = "gaussian"):
        _require(math.isfinite(goal_angle), "goal_angle", goal_angle, "be finite")
        _require(_positive(a_max), "a_max", a_max, "be finite and > 0")
        _require(_positive(v_max), "v_max", v_max, "be finite and > 0")
        _require(_positive(dt), "dt", dt, "be finite and > 0")
        _require(math.isfinite(noise_mean), "noise_mean", noise_mean, "be finite")
        _require(math.isfinite(noise_std) and noise_std >= 0.0, "noise_std", noise_std,
                 "be finite and >= 0")
        _require(0.0 < eta < 1.0, "eta", eta, "lie in (0, 1)")
        _require(render_mode is None or render_mode in self.metadata["render_modes"],
                 "render_mode", render_mode, f"be None or one of {self.metadata['render_modes']}")

        self.render_mode = render_mode
        self.goal_angle = float(goal_angle)
        self.random_goal = bool(random_goal)
        self.a_max = float(a_max)
        self.v_max = float(v_max)
        self.velocity_limit = np.full(2, self.v_max)
        self.dt = float(dt)
        self.noise_mean = float(noise_mean)
        self.noise_std = float(noise_std)
        self.eta = float(eta)
        self.noise_law = noise_law
        self._standard_draw = law(noise_law)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.dt)}

        self.action_space = spaces.Box(-self.a_max, self.a_max, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(8,), dtype=np.float32)

        self._q = np.array(START_Q)
        self._dq = np.zeros(2)
        self._goal = _goal_point(self.goal_angle)
        self._action = np.zeros(2)
        self._noise = np.zeros((2, 2))
        self._measurement = np.zeros(2)
        self._obs = np.zeros(8, dtype=np.float32)
        self._p_nominal = np.array([NOMINAL_RADIUS, NOMINAL_FLOOR_OFFSET])
        self._frame = None

    # -- gymnasium interface -------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._q[:] = START_Q
        self._dq[:] = 0.0
        if self.random_goal:
            self._goal[:] = _goal_point(self.np_random.uniform(*GOAL_ANGLE_RANGE))
        self._draw_noise()
        if self.render_mode == "human":
            self.render()
        return self._observation(), self._info(non_finite=False)

    def step(self, action):
        if np.shape(action) != (2,):
            # np.clip would broadcast a scalar or a 1-vector to both axes silently.
            raise ActionError(f"CircularMotionEnv.step: action must have shape (2,), got {np.shape(action)}")
        a = np.clip(action, -self.a_max, self.a_max, out=self._action)
        self._q += self.dt * self._dq + (0.5 * self.dt ** 2) * a
        self._dq += self.dt * a
        self._draw_noise()

        q_goal = self._q - self._goal
        reward = math.exp(-math.hypot(q_goal[0], q_goal[1]))
        non_finite = not (np.isfinite(self._q).all() and np.isfinite(self._dq).all())
        if self.render_mode == "human":
            self.render()
        return self._observation(), reward, non_finite, False, self._info(non_finite)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode to the constructor.")
            return None
        if self._frame is None:
            # Imported on first use: training runs that never render skip matplotlib.
            from ._render import CircleFrame

            self._frame = CircleFrame(NOMINAL_RADIUS, NOMINAL_FLOOR_OFFSET,
                                      interactive=self.render_mode == "human")
        self._frame.update(self._q, self._goal, self._measurement)
        if self.render_mode == "rgb_array":
            return self._frame.rgb_array()
        self._frame.show(1.0 / self.metadata["render_fps"])
        return None

    def close(self):
        if self._frame is not None:
            self._frame.close()
            self._frame = None

    # -- what the safety layer reads -----------------------------------------

    def manifold_state(self) -> dict[str, np.ndarray]:
        """Copies of the state the safety layer needs; safe to keep across steps.

        ``p_measured`` is the latest ``[measured radius, measured floor offset]``,
        ``p_nominal`` is ``[1.0, 0.5]``. There is no uncontrollable state, so
        ``x`` and ``dx`` are empty.
        """
        return {
            "q": self._q.copy(),
            "dq": self._dq.copy(),
            "x": np.zeros(0),
            "dx": np.zeros(0),
            "p_measured": self._measurement.copy(),
            "p_nominal": self._p_nominal.copy(),
        }

    def constraint_set(self) -> ConstraintSet:
        """The task's constraints, symbolic in ``q`` and ``p = [radius, floor offset]``.

        ``circle``: ``||q|| - p[0] = 0``; ``floor``: ``-q_y - p[1] <= 0``. The
        true constraint is ``||q|| - (1 + eps)``, so the noise *added* to the
        expression is ``-eps``, of mean ``-noise_mean``. The speed limit is not
        here: the safety layer enforces ``velocity_limit`` by action scaling.
        """
        q = ca.SX.sym("q", 2)
        p = ca.SX.sym("p", 2)
        cs = ConstraintSet(q, p=p)
        cs.add_equality("circle", ca.sqrt(ca.sumsqr(q)) - p[0],
                        noise=Gaussian(mean=-self.noise_mean, std=self.noise_std))
        cs.add_inequality("floor", -q[1] - p[1],
                          noise=Gaussian(mean=-self.noise_mean, std=self.noise_std))
        return cs

    def set_state(self, q, dq) -> None:
        """Place the mass at ``q`` with velocity ``dq`` (tests, demos, curricula).

        The noise is not redrawn: the next ``step`` charges its cost against a
        fresh draw, as any step does.
        """
        self._q[:] = _finite_pair(q, "q")
        self._dq[:] = _finite_pair(dq, "dq")

    # -- internals -----------------------------------------------------------

    def _draw_noise(self) -> None:
        self._standard_draw(self.np_random, self._noise)
        self._noise *= self.noise_std
        self._noise += self.noise_mean
        self._measurement[:] = self._p_nominal + self._noise[_MEASURED]

    def _observation(self) -> np.ndarray:
        self._obs[0:2] = self._q
        self._obs[2:4] = self._dq
        self._obs[4:6] = self._goal
        self._obs[6:8] = self._measurement
        return self._obs.copy()

    def _info(self, non_finite: bool) -> dict:
        eps_r, eps_f = self._noise[_TRUE]
        circle = math.hypot(self._q[0], self._q[1]) - (NOMINAL_RADIUS + eps_r)
        floor = -self._q[1] - (NOMINAL_FLOOR_OFFSET + eps_f)
        speed = math.hypot(self._dq[0], self._dq[1]) - self.v_max
        # Eq. 30's |y + 0.5 + eps| when y < -(0.5 + eps) is exactly the positive part of `floor`.
        cost = abs(circle) + max(floor, 0.0)
        return {
            "cost": float(cost),
            "constraints": {"circle": float(circle), "floor": float(floor), "speed": float(speed)},
            "measurement": self._measurement.copy(),
            "non_finite_state": non_finite,
        }


def _goal_point(angle: float) -> np.ndarray:
    return NOMINAL_RADIUS * np.array([math.cos(angle), math.sin(angle)])


def _positive(value: float) -> bool:
    return math.isfinite(value) and value > 0.0


def _require(ok: bool, name: str, value, condition: str) -> None:
    if not ok:
        raise InvalidParameterError(f"CircularMotionEnv: {name} must {condition}, got {shown(value)}")


def _finite_pair(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (2,) or not np.isfinite(arr).all():
        raise StateError(f"CircularMotionEnv.set_state: {name} must be 2 finite numbers, got {shown(value)}")
    return arr
