"""Cost-aware on-policy collection: SB3's rollout loop, plus each step's cost and the cost GAE.

The cost of a step is ``info["cost"]`` of its environment (0 where absent). SB3's
``collect_rollouts`` hands every step's VecEnv infos to ``_update_info_buffer``,
which :class:`CostAwareMixin` extends, so SB3's own loop (callbacks, gSDE,
progress bar, timeout bootstrapping of rewards) runs unchanged. Cost values are
evaluated in one batch once the rollout is complete: neither the policy nor the
cost critic changes during it.
"""

from collections import deque
from collections.abc import Generator, Sequence
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.utils import obs_as_tensor, safe_mean
from stable_baselines3.common.vec_env import VecNormalize

from ..errors import InvalidParameterError
from ._checks import non_negative
from .cost_critic import CostCritic


def generalized_advantage(signal: np.ndarray, values: np.ndarray, episode_starts: np.ndarray,
                          last_values: np.ndarray, dones: np.ndarray, gamma: float, gae_lambda: float) -> np.ndarray:
    """GAE(lambda) of a ``(n_steps, n_envs)`` reward or cost signal; ``episode_starts[t]`` marks a reset before t."""
    advantages = np.zeros_like(signal)
    next_values, next_non_terminal = last_values, 1.0 - dones.astype(np.float32)
    running = np.zeros_like(last_values)
    for step in reversed(range(len(signal))):
        delta = signal[step] + gamma * next_values * next_non_terminal - values[step]
        running = delta + gamma * gae_lambda * next_non_terminal * running
        advantages[step] = running
        next_values, next_non_terminal = values[step], 1.0 - episode_starts[step]
    return advantages


# This module's annotations are evaluated when defined (no `from __future__ import annotations`): a
# NamedTuple's string annotations do not resolve outside the module, and the API reference resolves them.
class CostRolloutBufferSamples(NamedTuple):
    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    old_cost_values: th.Tensor
    cost_advantages: th.Tensor
    cost_returns: th.Tensor


class CostRolloutBuffer(RolloutBuffer):
    """SB3's rollout buffer with costs, cost values and their GAE beside the rewards'.

    Rewards and costs go through the one estimator, :func:`generalized_advantage`.
    """

    COST_FIELDS = ("costs", "cost_values", "cost_advantages", "cost_returns")

    def reset(self) -> None:
        for name in self.COST_FIELDS:
            setattr(self, name, np.zeros((self.buffer_size, self.n_envs), dtype=np.float32))
        super().reset()

    def compute_returns_and_advantage(self, last_values: th.Tensor, dones: np.ndarray) -> None:
        last = last_values.clone().cpu().numpy().flatten()
        self.advantages = generalized_advantage(self.rewards, self.values, self.episode_starts, last, dones,
                                                self.gamma, self.gae_lambda)
        self.returns = self.advantages + self.values

    def compute_cost_returns_and_advantage(self, costs: np.ndarray, cost_values: np.ndarray,
                                           last_cost_values: np.ndarray, dones: np.ndarray) -> None:
        """``costs`` already carry the bootstrap of truncated episodes, as SB3's rewards do."""
        self.costs = costs.astype(np.float32)
        self.cost_values = cost_values.astype(np.float32)
        self.cost_advantages = generalized_advantage(self.costs, self.cost_values, self.episode_starts,
                                                     last_cost_values, dones, self.gamma, self.gae_lambda)
        self.cost_returns = self.cost_advantages + self.cost_values

    def get(self, batch_size: int | None = None) -> Generator[CostRolloutBufferSamples, None, None]:
        if not self.generator_ready:
            for name in self.COST_FIELDS:
                setattr(self, name, self.swap_and_flatten(getattr(self, name)))
        yield from super().get(batch_size)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> CostRolloutBufferSamples:
        cost_data = (self.cost_values[batch_inds].flatten(), self.cost_advantages[batch_inds].flatten(),
                     self.cost_returns[batch_inds].flatten())
        return CostRolloutBufferSamples(*super()._get_samples(batch_inds, env), *map(self.to_torch, cost_data))


class EpisodeCosts:
    """Costs seen during collection: per step of the rollout, per finished episode, and a logging window."""

    def __init__(self, n_envs: int, window_size: int):
        self.running_cost = np.zeros(n_envs)
        self.running_length = np.zeros(n_envs, dtype=int)
        self.window: deque[float] = deque(maxlen=window_size)
        self.start_rollout()

    def start_rollout(self) -> None:
        self.step_costs: list[np.ndarray] = []
        self.finished: list[tuple[float, int]] = []  # (cost, length) of the episodes that ended in this rollout
        self.truncations: list[tuple[int, int, Any]] = []  # (step, env, terminal observation)

    def record(self, infos: list[dict[str, Any]], dones: np.ndarray) -> None:
        costs = np.array([float(info.get("cost", 0.0)) for info in infos], dtype=np.float32)
        step = len(self.step_costs)
        self.step_costs.append(costs)
        self.running_cost += costs
        self.running_length += 1
        for env in np.flatnonzero(dones):
            info = infos[env]
            # The condition under which SB3 bootstraps the reward of a timed-out episode.
            if info.get("terminal_observation") is not None and info.get("TimeLimit.truncated", False):
                self.truncations.append((step, int(env), info["terminal_observation"]))
            self.finished.append((float(self.running_cost[env]), int(self.running_length[env])))
            self.window.append(float(self.running_cost[env]))
            self.running_cost[env] = 0.0
            self.running_length[env] = 0

    def rollout_mean(self) -> tuple[float, float]:
        """Mean cost and length of the episodes that ended in this rollout.

        With none ended (episodes longer than the rollout), those of the episodes under
        way, whose cost so far is a lower bound on their cost.
        """
        if self.finished:
            costs, lengths = zip(*self.finished)
            return float(np.mean(costs)), float(np.mean(lengths))
        under_way = self.running_length > 0
        return float(np.mean(self.running_cost[under_way])), float(np.mean(self.running_length[under_way]))


class CostAwareMixin:
    """Gives an SB3 on-policy algorithm a cost limit, a cost critic, cost GAE and episode-cost logs.

    List it before the SB3 class: ``class X(CostAwareMixin, PPO)``. After each rollout the
    buffer holds ``cost_advantages`` and ``cost_returns``, and ``self._episode_costs``
    the rollout's mean episode cost, for the subclass's ``train``.

    :param cost_limit: the limit ``d`` on the expected episode cost (the paper uses 25, and 5 in Fig. 12).
    :param cost_net_arch: hidden layers of the cost critic.
    """

    rollout_buffer: CostRolloutBuffer

    def __init__(self, *args, cost_limit: float = 25.0, cost_net_arch: Sequence[int] = (64, 64), **kwargs):
        self.cost_limit = non_negative("cost_limit", cost_limit)
        self.cost_net_arch = list(cost_net_arch)
        self.cost_critic: CostCritic | None = None
        self._episode_costs: EpisodeCosts | None = None
        super().__init__(*args, **kwargs)

    def _setup_model(self) -> None:
        if isinstance(self.observation_space, (spaces.Dict, spaces.Tuple)):
            raise InvalidParameterError(
                f"observation_space: {type(self.observation_space).__name__} observations are not supported; "
                "flatten them (gymnasium.wrappers.FlattenObservation)")
        if self.rollout_buffer_class is None:
            self.rollout_buffer_class = CostRolloutBuffer
        elif not issubclass(self.rollout_buffer_class, CostRolloutBuffer):
            raise InvalidParameterError(
                f"rollout_buffer_class must derive from CostRolloutBuffer, got {self.rollout_buffer_class.__name__}")
        super()._setup_model()
        self.cost_critic = CostCritic(self.observation_space, self.cost_net_arch, self.lr_schedule(1.0)).to(self.device)

    def _setup_learn(self, total_timesteps, callback=None, reset_num_timesteps=True, tb_log_name="run",
                     progress_bar=False):
        resets_env = reset_num_timesteps or self._last_obs is None
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if resets_env or self._episode_costs is None:
            self._episode_costs = EpisodeCosts(self.n_envs, self._stats_window_size)
        return result

    def learn(self, total_timesteps: int, callback=None, log_interval: int = 1, tb_log_name: str | None = None,
              reset_num_timesteps: bool = True, progress_bar: bool = False):
        return super().learn(total_timesteps, callback=callback, log_interval=log_interval,
                             tb_log_name=tb_log_name or type(self).__name__,
                             reset_num_timesteps=reset_num_timesteps, progress_bar=progress_bar)

    def collect_rollouts(self, env, callback, rollout_buffer: CostRolloutBuffer, n_rollout_steps: int) -> bool:
        self._episode_costs.start_rollout()
        if not super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps):
            return False
        costs = np.stack(self._episode_costs.step_costs)
        if self._episode_costs.truncations:
            steps, envs, terminal_observations = zip(*self._episode_costs.truncations)
            costs[list(steps), list(envs)] += self.gamma * self._cost_values(np.stack(terminal_observations))
        observations = rollout_buffer.observations
        cost_values = self._cost_values(observations.reshape(-1, *observations.shape[2:])).reshape(costs.shape)
        rollout_buffer.compute_cost_returns_and_advantage(costs, cost_values, self._cost_values(self._last_obs),
                                                          self._last_episode_starts)
        return True

    def _cost_values(self, observations: np.ndarray) -> np.ndarray:
        with th.no_grad():
            return self.cost_critic(obs_as_tensor(observations, self.device)).cpu().numpy()

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        super()._update_info_buffer(infos, dones)
        self._episode_costs.record(infos, dones)

    def _fit_cost_critic(self, n_epochs: int, batch_size: int) -> None:
        self._update_learning_rate(self.cost_critic.optimizer)
        losses = [self.cost_critic.fit(data.observations, data.cost_returns)
                  for _ in range(n_epochs) for data in self.rollout_buffer.get(batch_size)]
        self.logger.record("train/cost_value_loss", np.mean(losses))

    def dump_logs(self, iteration: int = 0) -> None:
        if self._episode_costs.window:
            self.logger.record("rollout/ep_cost_mean", safe_mean(list(self._episode_costs.window)))
        super().dump_logs(iteration)

    def _excluded_save_params(self) -> list[str]:
        # The critic is saved as state dicts below; the episode statistics belong to the env's run.
        return [*super()._excluded_save_params(), "cost_critic", "_episode_costs"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, tensors = super()._get_torch_save_params()
        return [*state_dicts, "cost_critic", "cost_critic.optimizer"], tensors
