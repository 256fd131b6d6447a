"""The cost critic V_C(s): expected discounted cost-to-go, a network of its own beside the policy."""
from __future__ import annotations

from collections.abc import Sequence

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import FlattenExtractor, create_mlp
from torch import nn
from torch.nn import functional as F


class CostCritic(nn.Module):
    """An MLP on the flattened observation, regressed on the cost lambda-returns by its own Adam.

    Kept out of the SB3 policy so that any actor-critic policy can be used unchanged, and so
    that TRPO's Fisher matrix (taken over the policy's non-value parameters) never sees it.
    """

    def __init__(self, observation_space: spaces.Space, net_arch: Sequence[int], learning_rate: float,
                 activation_fn: type[nn.Module] = nn.Tanh):
        super().__init__()
        self.observation_space = observation_space
        self.flatten = FlattenExtractor(observation_space)
        self.net = nn.Sequential(*create_mlp(self.flatten.features_dim, 1, list(net_arch), activation_fn))
        self.optimizer = th.optim.Adam(self.parameters(), lr=learning_rate)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.net(self.flatten(preprocess_obs(observations, self.observation_space))).flatten()

    def fit(self, observations: th.Tensor, cost_returns: th.Tensor) -> float:
        """One gradient step on the squared error; returns the loss before the step."""
        loss = F.mse_loss(self(observations), cost_returns)
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return loss.item()
