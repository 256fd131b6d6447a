"""Safe-RL baselines the paper compares ROSCOM against, on Stable-Baselines3 and sb3-contrib.

Each reads the step cost from ``info["cost"]`` (0 where absent) and keeps its
expected episode cost under ``cost_limit``.
"""
from .cpo import CPO
from .pcpo import PCPO
from .ppo_lagrangian import PPOLagrangian

ALGORITHMS = {"ppo-lag": PPOLagrangian, "cpo": CPO, "pcpo": PCPO}

__all__ = ["ALGORITHMS", "CPO", "PCPO", "PPOLagrangian"]
