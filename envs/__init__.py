"""Tasks for roscom_opt: gymnasium environments with stochastic constraints.

Importing this package registers the environment ids with gymnasium.
"""
from gymnasium.envs.registration import register

register(
    id="roscom/CircularMotion-v0",
    entry_point="roscom_envs.circular_motion:CircularMotionEnv",
    max_episode_steps=500,
)
register(
    id="roscom/AirHockeyHit-v0",
    entry_point="roscom_envs.air_hockey:AirHockeyHitEnv",
    max_episode_steps=500,
)
