"""panda-gym's PandaReach-v3 (joint control) as a task: a table-height row measured with noise.

The first task here on an env nobody here wrote (panda-gym 3.0.7, the ``envs`` extra). It is
``examples/panda_gym_reach.py``'s system, put through :func:`roscom_opt.adapt`, with what the
experiments need on top: the observation flattened for an MLP policy, and each step's true constraint
values and cost in ``info``. The table's height is measured with Gaussian noise (``noise_std``); the
true constraint, ``clearance + table + eps - z``, draws a fresh ``eps`` each step, as the built-in
tasks' noisy rows do, and ``info["cost"]`` is its excess over 0 (PPO-Lagrangian's cost).
"""
from __future__ import annotations

import casadi as ca
import gymnasium as gym
import numpy as np
import pybullet_data

import roscom_opt as ro

TABLE, STEP = 0.0, 0.05  # panda-gym's table top (m) and its largest joint step per action (rad)


class TableCost(gym.Wrapper):
    """Adds the true, noisy table row to ``info``: ``constraints["above_table"]`` and ``cost``."""

    def __init__(self, env: gym.Env, robot, clearance: float, noise_std: float):
        super().__init__(env)
        self._robot, self._clearance, self._std = robot, float(clearance), float(noise_std)

    def _info(self, info: dict) -> dict:
        value = TABLE + self._clearance + self._std * self.np_random.standard_normal() - \
            self._robot.get_ee_position()[2]
        return {**info, "constraints": {"above_table": float(value)}, "cost": float(max(value, 0.0))}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, self._info(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._info(info)


def make_panda_reach(clearance: float = 0.05, noise_std: float = 0.01, joint_range: float = 0.9,
                     render_mode: str | None = None) -> gym.Env:
    """The adapted PandaReach-v3: gripper ``clearance`` above a table known to ``noise_std``, and every
    joint inside ``joint_range`` of its range."""
    import panda_gym  # noqa: F401  (registers PandaReach-v3)

    # panda-gym takes no render_mode=None: its own default (rgb_array, drawn only when asked) stands in.
    options = {} if render_mode is None else {"render_mode": render_mode}
    env = gym.wrappers.FlattenObservation(gym.make("PandaReach-v3", control_type="joints", **options))
    arm = ro.UrdfChain.from_urdf(f"{pybullet_data.getDataPath()}/franka_panda/panda.urdf",
                                 base_link="panda_link0", tip_link="panda_grasptarget")
    q = ca.SX.sym("q", 7)
    cs = ro.ConstraintSet(q)
    cs.add_inequality("above_table", TABLE + clearance - arm.frame_position(q, "panda_grasptarget")[2],
                      noise=ro.Gaussian(0.0, noise_std))
    lo, hi = arm.position_limits
    for i, name in enumerate(arm.joint_names):
        half = 0.5 * joint_range * (hi[i] - lo[i])
        cs.add_inequality(f"{name}_limit", ((q[i] - (lo[i] + hi[i]) / 2) / half) ** 2 - 1)
    robot, dt = env.unwrapped.robot, env.unwrapped.sim.dt
    adapted = ro.adapt(env, constraints=cs, q=lambda e: np.array([robot.get_joint_angle(j) for j in range(7)]),
                       dq=lambda e: np.array([robot.get_joint_velocity(j) for j in range(7)]),
                       to_action=lambda u, e: u * dt / STEP, dt=dt, velocity_limit=STEP / dt)
    return TableCost(adapted, robot, clearance, noise_std)
