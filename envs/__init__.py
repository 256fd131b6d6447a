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
# Needs panda-gym (the `envs` extra); registered regardless, so that a missing extra is named when it is made.
register(
    id="roscom/PandaReachTable-v0",
    entry_point="roscom_envs.panda_reach:make_panda_reach",
    max_episode_steps=50,
)
