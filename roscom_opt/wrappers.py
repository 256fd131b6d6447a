"""A gymnasium wrapper that puts a :class:`SafetyLayer` between an agent and a task.

The agent acts in the tangent space (``Box(-1, 1, (action_dim,))``); the
wrapper turns each action into the task's joint command. ``info["cost"]``
passes through untouched, and ``info["safety"]`` carries the layer's
diagnostics.

A task the wrapper can drive has, besides the gymnasium API (on the env, or on a
``gym.Wrapper`` in its chain: :func:`~roscom_opt.adapter.adapt` makes one for any env):
- ``command_level`` (``"velocity"`` or ``"acceleration"``), ``dt``, ``velocity_limit``;
- ``manifold_state()`` -> dict with ``q, dq, x, dx, p_measured, p_nominal``;
- ``constraint_set()`` -> the task's :class:`~roscom_opt.ConstraintSet` in ``q, x, p``.
Its native action space bounds the joint command.

The same class serves every method: ROSCOM tightens with known or online
noise and feeds nominal parameters; ATACOM uses ``risk="none"`` and feeds the
measured parameters, as ATACOM is used with a noisy sensor.
"""
from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np

from .errors import InvalidParameterError, shown
from .fastcall import BoundFunction
from .layer import SafetyLayer
from .noise import Gaussian, OnlineGaussian

PARAMETERS = ("nominal", "measured")
REQUIRED = ("command_level", "dt", "velocity_limit", "manifold_state", "constraint_set")


def _task(env: gym.Env):
    """The outermost env of the wrapper chain that has the task interface (an adapter, or the env itself)."""
    layer = env
    while True:
        if all(hasattr(layer, name) for name in REQUIRED):
            break
        if not isinstance(layer, gym.Wrapper):
            task = env.unwrapped
            missing = [name for name in REQUIRED if not hasattr(task, name)]
            raise InvalidParameterError(f"{type(task).__name__} cannot be wrapped: it lacks {missing}; give it the "
                                        "interface with roscom_opt.adapt(env, constraints=..., q=..., ...)")
        layer = layer.env
    if env.action_space != layer.action_space:
        # The layer's commands are in the task's units; a wrapper outside it that rescales actions would
        # change what they mean.
        raise InvalidParameterError(f"a wrapper outside {type(layer).__name__} changes the action space from "
                                    f"{layer.action_space} to {env.action_space}: wrap the task itself")
    return layer


class SafeActionWrapper(gym.Wrapper):
    """Tangent-space actions in, safe joint commands to the task.

    ``parameters``: feed the layer ``p_nominal`` (ROSCOM: the noise is in the
    margins) or ``p_measured`` (ATACOM with a noisy sensor).
    ``online``: estimate each noisy constraint's noise from the measurement
    stream (the constraint at ``p_measured`` minus at ``p_nominal``); the
    estimates persist across episodes and re-tighten the margins every
    ``retighten_every`` steps, with the declared noise as the prior until
    ``min_samples`` are seen.
    A simulator fault (a non-finite state, or joint speeds beyond
    ``fault_speed_factor`` times the limit) terminates the episode with
    ``info["safety"]["fault"]`` saying why, and a warning.
    """

    def __init__(self, env: gym.Env, layer: SafetyLayer, parameters: str = "nominal", online: bool = False,
                 window: int | None = None, min_samples: int = 30, retighten_every: int = 10,
                 fault_speed_factor: float = 10.0):
        super().__init__(env)
        if parameters not in PARAMETERS:
            raise InvalidParameterError(f"parameters must be one of {PARAMETERS}, got {parameters!r}")
        self.task = _task(env)
        self.layer = layer
        self.parameters = parameters
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(layer.action_dim,), dtype=np.float32)
        if int(retighten_every) < 1:
            raise InvalidParameterError(f"retighten_every must be >= 1, got {shown(retighten_every)}")
        self.retighten_every = int(retighten_every)
        if not fault_speed_factor > 1.0:
            raise InvalidParameterError(f"fault_speed_factor must be > 1, got {shown(fault_speed_factor)}")
        self.fault_speed_factor = float(fault_speed_factor)
        m = layer.manifold
        self._q, self._x = np.zeros(m.nq), np.zeros(m.nx)
        self._p_measured, self._p_nominal = np.zeros(m.np), np.zeros(m.np)
        self._bind_values()
        self._observed = 0
        self.estimators: dict[str, OnlineGaussian] = {}
        if online:
            for c in m.constraint_set:
                if c.noise is not None:
                    prior = c.noise if isinstance(c.noise, Gaussian) else None
                    est = OnlineGaussian(window=window, min_samples=min_samples, prior=prior)
                    self.estimators[c.name] = est
                    m.set_noise(c.name, est, retighten=False)
            m.retighten()
        self._names = m.constraint_set.names

    def _bind_values(self) -> None:
        values = self.layer.manifold.functions["constraint_values"]
        self._measured = BoundFunction(values, {"q": self._q, "x": self._x, "p": self._p_measured})
        self._nominal = BoundFunction(values, {"q": self._q, "x": self._x, "p": self._p_nominal})

    def __getstate__(self) -> dict:
        """Everything but the bound buffers (raw pointers), which a copy binds again to its own arrays."""
        return {k: v for k, v in self.__dict__.items() if k not in ("_measured", "_nominal")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind_values()

    def _state(self):
        st = self.task.manifold_state()
        p = st["p_nominal"] if self.parameters == "nominal" else st["p_measured"]
        return st, p

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        st, p = self._state()
        self.layer.reset(st["q"], st["dq"], st["x"], p)
        self._observe_noise(st)
        info["safety"] = dict(self.layer.diagnostics)
        return obs, info

    def step(self, action):
        st, p = self._state()
        command = self.layer.command(action, st["q"], st["dq"], st["x"], st["dx"], p)
        obs, reward, terminated, truncated, info = self.env.step(command.astype(self.env.action_space.dtype))
        st = self.task.manifold_state()
        fault = self._fault(st)
        if fault is None:
            self._observe_noise(st)
        info["safety"] = dict(self.layer.diagnostics, fault=fault)
        if fault is not None:
            # A simulator that blew up is the task's fault, not the agent's: end the
            # episode, say why, and keep training (the next reset starts afresh).
            warnings.warn(f"{type(self.task).__name__}: {fault}; episode terminated", RuntimeWarning)
            terminated = True
        return obs, reward, terminated, truncated, info

    def _fault(self, st) -> str | None:
        """A non-finite state, or joint speeds beyond ``fault_speed_factor`` times the limit."""
        # One sum per array: NaN and inf propagate through it, and it is cheaper than isfinite().all().
        if not np.isfinite(st["q"].sum() + st["dq"].sum() + st["x"].sum() + st["dx"].sum()):
            bad = next(key for key in ("q", "dq", "x", "dx") if not np.all(np.isfinite(st[key])))
            return f"non-finite {bad} from the simulator"
        speed = np.max(np.abs(st["dq"]) / self.layer.velocity_limit)
        if speed > self.fault_speed_factor:
            return f"joint speed at {speed:.3g}x its limit, beyond {self.fault_speed_factor:g}x"
        return None

    def _observe_noise(self, st) -> None:
        if not self.estimators:
            return
        self._q[:], self._x[:] = st["q"], st["x"]
        self._p_measured[:], self._p_nominal[:] = st["p_measured"], st["p_nominal"]
        self._measured.trigger()
        self._nominal.trigger()
        measured, nominal = self._measured.out["values"], self._nominal.out["values"]
        for i, name in enumerate(self._names):
            est = self.estimators.get(name)
            if est is not None:
                est.update(measured[i] - nominal[i])
        self._observed += 1
        # Margins move slowly with the estimate; re-tightening is numbers only, but not free.
        if self._observed % self.retighten_every == 0:
            self.layer.manifold.retighten()


METHODS = ("roscom", "atacom")


def make_safe_env(env: gym.Env | str, method: str = "roscom", risk: str = "cvar", eta: float | None = None,
                  noise: str = "known", mode: str = "nullspace", env_kwargs: dict | None = None,
                  **layer_kwargs) -> SafeActionWrapper:
    """Wrap a task for ROSCOM (``risk`` in var/cvar/cantelli/exact; ``noise`` known or online) or ATACOM.

    The layer's command limits are the task's: ``velocity_limit``, and its native
    action bounds at its command level.
    """
    if method not in METHODS:
        raise InvalidParameterError(f"method must be one of {METHODS}, got {method!r}")
    if noise not in ("known", "online"):
        raise InvalidParameterError(f"noise must be 'known' or 'online', got {noise!r}")
    if isinstance(env, str):
        env = gym.make(env, **(env_kwargs or {}))
    task = _task(env)
    eta = float(getattr(task, "eta", 0.99) if eta is None else eta)
    manifold = task.constraint_set().tighten(eta=eta, risk="none" if method == "atacom" else risk)
    limits = {"velocity_limit": task.velocity_limit}
    high = np.asarray(env.action_space.high, dtype=float)
    limits["acceleration_limit" if task.command_level == "acceleration" else "velocity_limit"] = (
        high if task.command_level == "acceleration" else np.minimum(high, task.velocity_limit))
    layer = SafetyLayer(manifold, dt=task.dt, level=task.command_level, mode=mode, **{**limits, **layer_kwargs})
    return SafeActionWrapper(env, layer, parameters="measured" if method == "atacom" else "nominal",
                             online=(noise == "online" and method == "roscom"))
