"""The CMDP baselines of the paper's comparisons, registered by name: ``ppo-lag``, ``cpo``, ``pcpo``.

They act on the bare task (no safety layer), with its action box rescaled to
[-1, 1] like plain ``ppo``, and learn from ``info["cost"]`` against
``config.cost_limit`` (the paper's delta: 25, and 5 in Fig. 12). Tables I/II
give the shared settings: learning rate 3e-4 for the critic (and for PPO-Lag's
actor), batch size 64, gamma 0.99, the horizon and the MLP; CPO and PCPO take
their step size from the trust region ``target_kl``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from .config import TrainConfig
from .registry import AlgorithmSpec, make_bare_task, ppo_kwargs, register_algorithm


def _policy_kwargs(config: TrainConfig) -> dict[str, Any]:
    return ppo_kwargs(config)["policy_kwargs"]


def _trust_region_kwargs(config: TrainConfig) -> dict[str, Any]:
    return dict(learning_rate=config.critic_lr, n_steps=config.n_steps, batch_size=config.batch_size,
                gamma=config.gamma, gae_lambda=config.gae_lambda, target_kl=config.target_kl,
                cost_limit=config.cost_limit, cost_net_arch=list(config.net_arch), seed=config.seed,
                device=config.device, verbose=0, policy_kwargs=_policy_kwargs(config))


def _make(name: str):
    def make(vec_env, config: TrainConfig):
        from ..algos import CPO, PCPO, PPOLagrangian

        if name == "ppo-lag":
            return PPOLagrangian("MlpPolicy", vec_env, cost_limit=config.cost_limit,
                                 cost_net_arch=list(config.net_arch), **ppo_kwargs(config))
        cls = CPO if name == "cpo" else PCPO
        return cls("MlpPolicy", vec_env, **_trust_region_kwargs(config))

    return make


def _load(name: str):
    def load(path: Path, config: TrainConfig):
        from ..algos import ALGORITHMS as CLASSES

        return CLASSES[name].load(str(path), device=config.device)

    return load


for _name, _description in (("ppo-lag", "PPO-Lagrangian on the bare task, cost limit config.cost_limit"),
                            ("cpo", "Constrained Policy Optimization (Achiam et al. 2017) on the bare task"),
                            ("pcpo", "Projection-based CPO (Yang et al. 2020), KL projection, on the bare task")):
    register_algorithm(AlgorithmSpec(_name, make_bare_task, _make(_name), _load(_name), _description))
