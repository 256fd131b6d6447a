"""TRPO's machinery with a linearised cost constraint: the common part of CPO and PCPO.

Per update: the reward-surrogate gradient g and cost-surrogate gradient b, their
natural gradients H^-1 g and H^-1 b by sb3-contrib's conjugate gradient and
Fisher-vector product, a step chosen by the subclass from those and
``c = J_C - cost_limit``, then a backtracking line search and the critics' fit.

Units follow Achiam's reference code: ``c`` is in episode-cost units, so the cost
surrogate ``mean(ratio * A_c)``, an average over steps, is multiplied by the mean
episode length to become the change in episode cost that ``b.x`` must match; ``A_c``
is centred, not scaled.
"""
from __future__ import annotations

import copy
import math
from functools import partial

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import TRPO
from sb3_contrib.common.utils import conjugate_gradient_solver, flat_grad
from stable_baselines3.common.distributions import kl_divergence
from stable_baselines3.common.utils import explained_variance
from torch import nn
from torch.nn import functional as F
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from .rollout import CostAwareMixin, CostRolloutBufferSamples


class _Surrogates:
    """Reward and cost surrogates of the current policy on one batch, and its KL to the rollout's policy."""

    def __init__(self, policy, data: CostRolloutBufferSamples, discrete_actions: bool, normalize_advantage: bool,
                 cost_scale: float):
        self.policy = policy
        self.observations = data.observations
        self.actions = data.actions.long().flatten() if discrete_actions else data.actions
        self.old_log_prob = data.old_log_prob
        self.reward_advantages = data.advantages
        if normalize_advantage:
            self.reward_advantages = (data.advantages - data.advantages.mean()) / (data.advantages.std() + 1e-8)
        self.cost_advantages = (data.cost_advantages - data.cost_advantages.mean()) * cost_scale
        with th.no_grad():
            self.old_distribution = copy.copy(policy.get_distribution(data.observations))

    def __call__(self) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        distribution = self.policy.get_distribution(self.observations)
        ratio = th.exp(distribution.log_prob(self.actions) - self.old_log_prob)
        kl = kl_divergence(distribution, self.old_distribution).mean()
        return (self.reward_advantages * ratio).mean(), (self.cost_advantages * ratio).mean(), kl


class ConstrainedTrustRegion(CostAwareMixin, TRPO):
    """Base of CPO and PCPO; a subclass implements :meth:`_constrained_step`.

    ``target_kl`` is the trust-region size delta. Other arguments: ``cost_limit``,
    ``cost_net_arch`` (:class:`~roscom_opt.algos.rollout.CostAwareMixin`) and those of
    :class:`sb3_contrib.TRPO`.
    """

    def _constrained_step(self, g: th.Tensor, b: th.Tensor, h_inv_g: th.Tensor, h_inv_b: th.Tensor,
                          constraint: float) -> tuple[th.Tensor, bool]:
        """The full step, and whether the line search must also see the reward surrogate improve."""
        raise NotImplementedError

    def train(self) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        mean_cost, mean_length = self._episode_costs.rollout_mean()
        constraint = mean_cost - self.cost_limit
        surrogates = _Surrogates(self.policy, self._policy_batch(), isinstance(self.action_space, spaces.Discrete),
                                 self.normalize_advantage, cost_scale=mean_length)

        reward_before, cost_before, kl = surrogates()
        actor_params, g, grad_kl, _ = self._compute_actor_grad(kl, reward_before)
        b = flat_grad(cost_before, actor_params, retain_graph=True)
        hessian_vector_product = partial(self.hessian_vector_product, actor_params, grad_kl)
        h_inv_g = conjugate_gradient_solver(hessian_vector_product, g, max_iter=self.cg_max_steps)
        h_inv_b = conjugate_gradient_solver(hessian_vector_product, b, max_iter=self.cg_max_steps)
        direction, check_reward = self._constrained_step(g, b, h_inv_g, h_inv_b, constraint)

        def changes() -> tuple[float, float, float]:
            reward, cost, new_kl = surrogates()
            return reward.item() - reward_before.item(), cost.item() - cost_before.item(), new_kl.item()

        def acceptable(reward_gain: float, cost_change: float, new_kl: float) -> bool:
            # SafePO's and Achiam's criterion: inside the trust region, the cost surrogate rising by
            # no more than the slack (falling when infeasible), the reward surrogate improving if asked.
            return (math.isfinite(new_kl) and new_kl <= self.target_kl and cost_change <= max(-constraint, 0.0)
                    and (reward_gain > 0.0 or not check_reward))

        steps_taken, (reward_gain, cost_change, new_kl) = self._line_search(actor_params, direction, changes,
                                                                            acceptable)
        self._fit_value_function(actor_params)
        self._fit_cost_critic(self.n_critic_updates, self.batch_size)

        self._n_updates += 1
        self.logger.record("train/constraint_value", constraint)
        self.logger.record("train/reward_surrogate_gain", reward_gain)
        self.logger.record("train/cost_surrogate_change", cost_change)
        self.logger.record("train/kl_divergence_loss", new_kl)
        self.logger.record("train/is_line_search_success", float(steps_taken > 0))
        self.logger.record("train/line_search_steps", steps_taken)
        self.logger.record("train/explained_variance", explained_variance(
            self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten()))
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")

    def _policy_batch(self) -> CostRolloutBufferSamples:
        data = next(self.rollout_buffer.get(batch_size=None))
        if self.sub_sampling_factor > 1:
            data = CostRolloutBufferSamples(*(field[:: self.sub_sampling_factor] for field in data))
        return data

    def _line_search(self, actor_params: list[nn.Parameter], direction: th.Tensor, changes, acceptable
                     ) -> tuple[int, tuple[float, float, float]]:
        """Backtrack along ``direction``; returns the tries to the accepted step (0: none, parameters kept)."""
        original = parameters_to_vector(actor_params).detach().clone()
        coefficient = 1.0
        with th.no_grad():
            for attempt in range(1, self.line_search_max_iter + 1):
                vector_to_parameters(original + coefficient * direction, actor_params)
                outcome = changes()
                if acceptable(*outcome):
                    return attempt, outcome
                coefficient *= self.line_search_shrinking_factor
            vector_to_parameters(original, actor_params)
        return 0, (0.0, 0.0, 0.0)

    def _fit_value_function(self, actor_params: list[nn.Parameter]) -> None:
        losses = []
        for _ in range(self.n_critic_updates):
            for data in self.rollout_buffer.get(self.batch_size):
                loss = F.mse_loss(data.returns, self.policy.predict_values(data.observations).flatten())
                self.policy.optimizer.zero_grad()
                loss.backward()
                # Parameters shared with the actor move only through the trust-region step.
                for param in actor_params:
                    param.grad = None
                self.policy.optimizer.step()
                losses.append(loss.item())
        self.logger.record("train/value_loss", np.mean(losses))
