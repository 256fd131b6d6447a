"""PPO-Lagrangian: PPO on the penalised advantage, with a multiplier that prices the cost limit."""
from __future__ import annotations

import numpy as np
from stable_baselines3 import PPO

from ._checks import non_negative
from .rollout import CostAwareMixin


def _standardise(values: np.ndarray) -> np.ndarray:
    return (values - values.mean()) / (values.std() + 1e-8)


class PPOLagrangian(CostAwareMixin, PPO):
    """PPO whose policy loss uses ``(A_r - lambda A_c) / (1 + lambda)``.

    Before each update the multiplier takes a projected gradient-ascent step on the
    Lagrangian: ``lambda <- max(0, lambda + lagrangian_multiplier_lr * (J_C - cost_limit))``
    with ``J_C`` the mean cost of the episodes that ended in the rollout. As in SafePO's
    ppo_lag, ``A_r`` is standardised over the rollout (``normalize_advantage``) and ``A_c``
    only centred, so that lambda weighs the cost advantage in its own units.

    :param cost_limit: the limit ``d`` on the expected episode cost.
    :param lagrangian_multiplier_lr: step size of the multiplier's ascent.
    :param lagrangian_multiplier_init: the multiplier's starting value.
    :param cost_net_arch: hidden layers of the cost critic.
    Other arguments are those of :class:`stable_baselines3.PPO`.
    """

    def __init__(self, policy, env, cost_limit: float = 25.0, lagrangian_multiplier_lr: float = 0.035,
                 lagrangian_multiplier_init: float = 0.0, normalize_advantage: bool = True,
                 cost_net_arch=(64, 64), **kwargs):
        self.lagrangian_multiplier_lr = non_negative("lagrangian_multiplier_lr", lagrangian_multiplier_lr)
        self.lagrange_multiplier = non_negative("lagrangian_multiplier_init", lagrangian_multiplier_init)
        self.normalize_reward_advantage = normalize_advantage
        # PPO's own per-minibatch normalisation would rescale the combined advantage and undo its 1/(1+lambda).
        super().__init__(policy, env, cost_limit=cost_limit, cost_net_arch=cost_net_arch,
                         normalize_advantage=False, **kwargs)

    def train(self) -> None:
        mean_cost, _ = self._episode_costs.rollout_mean()
        self.lagrange_multiplier = max(
            0.0, self.lagrange_multiplier + self.lagrangian_multiplier_lr * (mean_cost - self.cost_limit))
        buffer = self.rollout_buffer
        reward_advantages = _standardise(buffer.advantages) if self.normalize_reward_advantage else buffer.advantages
        cost_advantages = buffer.cost_advantages - buffer.cost_advantages.mean()
        lam = self.lagrange_multiplier
        buffer.advantages = ((reward_advantages - lam * cost_advantages) / (1.0 + lam)).astype(np.float32)
        super().train()
        self._fit_cost_critic(self.n_epochs, self.batch_size)
        self.logger.record("train/lagrange_multiplier", lam)
        self.logger.record("train/constraint_value", mean_cost - self.cost_limit)
