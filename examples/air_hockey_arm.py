"""The air-hockey arm's own constraints as a system file, under the exact plant instead of PyBullet.

Separates what the safety layer does from what the simulator does: `roscom verify --env
air_hockey` runs the same rows through PyBullet, whose joint tracking misses each command a
little; here the plant is the exact integrator, so any nominal row past its tightened bound
would be the layer's own doing.

    roscom verify --constraints examples/air_hockey_arm.py --policy boundary --steps 100000
"""
import gymnasium as gym

import roscom_envs  # noqa: F401  (registers the task)

_env = gym.make("roscom/AirHockeyHit-v0")
_env.reset(seed=0)
_task = _env.unwrapped
_state = _task.manifold_state()

constraints = _task.constraint_set()
q0 = _state["q"]
x0 = _state["x"]
p0 = _state["p_nominal"]
layer_options = {"dt": _task.dt, "level": _task.command_level, "velocity_limit": _task.velocity_limit}
_env.close()
