"""The tasks and algorithms the experiments know, by short name.

- :data:`ENVIRONMENTS`: ``"circle"`` (``roscom/CircularMotion-v0``, Table I) and
  ``"air_hockey"`` (``roscom/AirHockeyHit-v0``, Table II; usable once
  ``roscom_envs.air_hockey`` exists).
- :data:`ALGORITHMS`: ``"roscom-ppo"`` (PPO in the tangent space of the
  CVaR/VaR-tightened manifold), ``"atacom-ppo"`` (PPO on the untightened
  manifold fed the noisy measurement) and ``"ppo"`` (PPO on the bare task).
  CMDP baselines (``cpo``, ``pcpo``, ``ppo-lag``) plug in through
  :func:`register_algorithm` with an :class:`AlgorithmSpec`: how to build the env
  the agent acts in, the model, and how to load a saved model.

The bare ``ppo`` baseline acts on the task's native action box (the circle's
accelerations in [-10, 10] m/s^2); it is wrapped in gymnasium's ``RescaleAction``
to [-1, 1] so that PPO's unit-variance Gaussian policy is well scaled, as the safe
wrappers' action spaces already are.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from ..errors import InvalidParameterError
from .config import TrainConfig


# -- environments ---------------------------------------------------------------------

@dataclass(frozen=True)
class EnvSpec:
    """A task by short name: its gymnasium id, and which ``info["constraints"]`` entries count as
    violations (None: the task's inequality constraints, read from its ``constraint_set()``)."""

    name: str
    env_id: str
    violation_names: tuple[str, ...] | None = None
    description: str = ""


ENVIRONMENTS: dict[str, EnvSpec] = {
    "circle": EnvSpec("circle", "roscom/CircularMotion-v0", ("floor",),
                      "point mass on a noisy circle above a noisy floor (Table I)"),
    "air_hockey": EnvSpec("air_hockey", "roscom/AirHockeyHit-v0", None,
                          "hit the puck without touching the noisy table surface (Table II)"),
    "panda_reach": EnvSpec("panda_reach", "roscom/PandaReachTable-v0", ("above_table",),
                           "panda-gym's PandaReach-v3 (joints), gripper above a noisy table height (envs extra)"),
}


def make_task(config: TrainConfig) -> gym.Env:
    """The bare task of ``config.env`` (``gym.make`` of its id with ``config.env_kwargs``)."""
    spec = env_spec(config.env)
    import roscom_envs  # noqa: F401  (registers the ids)

    try:
        return gym.make(spec.env_id, **config.env_kwargs)
    except (ModuleNotFoundError, ImportError, AttributeError, gym.error.Error) as exc:
        raise InvalidParameterError(f"environment {config.env!r} ({spec.env_id}) cannot be built: {exc}") from exc


def env_spec(name: str) -> EnvSpec:
    try:
        return ENVIRONMENTS[name]
    except KeyError:
        raise InvalidParameterError(f"unknown env {name!r}; choose one of {sorted(ENVIRONMENTS)}") from None


# -- algorithms -------------------------------------------------------------------------

@dataclass(frozen=True)
class AlgorithmSpec:
    """How to run one algorithm.

    ``make_env(config)``: the single (non-vectorised) env the agent acts in, also used for evaluation.
    ``make_model(vec_env, config)``: an untrained model with SB3's ``learn``/``predict``/``save``.
    ``load_model(path, config)``: a saved model, with ``predict``.
    """

    name: str
    make_env: Callable[[TrainConfig], gym.Env]
    make_model: Callable[[Any, TrainConfig], Any]
    load_model: Callable[[Path, TrainConfig], Any]
    description: str = ""


ALGORITHMS: dict[str, AlgorithmSpec] = {}


def register_algorithm(spec: AlgorithmSpec, overwrite: bool = False) -> AlgorithmSpec:
    """Add an algorithm (e.g. ``cpo``, ``pcpo``, ``ppo-lag``) to :data:`ALGORITHMS` and the CLI."""
    if spec.name in ALGORITHMS and not overwrite:
        raise InvalidParameterError(f"algorithm {spec.name!r} is already registered")
    ALGORITHMS[spec.name] = spec
    return spec


def algorithm_spec(name: str) -> AlgorithmSpec:
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise InvalidParameterError(f"unknown algo {name!r}; choose one of {sorted(ALGORITHMS)}") from None


def make_safe_task(method: str) -> Callable[[TrainConfig], gym.Env]:
    """``make_safe_env`` around the task, with the config's eta, risk, noise, layer mode and discretisation."""

    def build(config: TrainConfig) -> gym.Env:
        from ..wrappers import make_safe_env

        return make_safe_env(make_task(config), method=method, risk=config.risk, eta=config.eta,
                             noise=config.noise, mode=config.mode, discretisation=config.discretisation)

    return build


def make_bare_task(config: TrainConfig) -> gym.Env:
    """The task with its native action box rescaled to [-1, 1] (no safety layer)."""
    env = make_task(config)
    shape = env.action_space.shape
    return gym.wrappers.RescaleAction(env, np.full(shape, -1.0, np.float32), np.full(shape, 1.0, np.float32))


def ppo_kwargs(config: TrainConfig) -> dict[str, Any]:
    """SB3 ``PPO`` keyword arguments from the config (Tables I/II)."""
    import torch

    if config.actor_lr != config.critic_lr:
        raise InvalidParameterError(
            f"SB3 PPO trains actor and critic with one optimizer: actor_lr ({config.actor_lr}) and "
            f"critic_lr ({config.critic_lr}) must be equal")
    activation = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}[config.activation]
    return dict(
        learning_rate=config.actor_lr, n_steps=config.n_steps, batch_size=config.batch_size,
        n_epochs=config.ppo_epochs, gamma=config.gamma, gae_lambda=config.gae_lambda,
        clip_range=config.clip_range, seed=config.seed, device=config.device, verbose=0,
        policy_kwargs=dict(net_arch=dict(pi=list(config.net_arch), vf=list(config.net_arch)),
                           activation_fn=activation),
    )


def make_ppo(vec_env, config: TrainConfig):
    from stable_baselines3 import PPO

    with warnings.catch_warnings():
        # Tables I/II pair n_steps 500/3000 with batch size 64: the last mini-batch is short, by design.
        warnings.filterwarnings("ignore", message=".*truncated mini-batch.*")
        return PPO("MlpPolicy", vec_env, **ppo_kwargs(config))


def load_ppo(path: Path, config: TrainConfig):
    from stable_baselines3 import PPO

    return PPO.load(str(path), device=config.device)


register_algorithm(AlgorithmSpec("roscom-ppo", make_safe_task("roscom"), make_ppo, load_ppo,
                                 "PPO on the risk-tightened stochastic constraint manifold (ROSCOM)"))
register_algorithm(AlgorithmSpec("atacom-ppo", make_safe_task("atacom"), make_ppo, load_ppo,
                                 "PPO on the untightened manifold, fed the noisy measurement (ATACOM)"))
register_algorithm(AlgorithmSpec("ppo", make_bare_task, make_ppo, load_ppo,
                                 "PPO on the bare task, actions rescaled to [-1, 1] (no safety layer)"))


__all__ = ["ALGORITHMS", "ENVIRONMENTS", "AlgorithmSpec", "EnvSpec", "algorithm_spec", "env_spec", "make_bare_task",
           "make_safe_task", "make_task", "ppo_kwargs", "register_algorithm"]
