"""panda-gym's PandaReach-v3 (joint control) behind the safety layer: the gripper stays 5 cm above a table
whose height is known to 1 cm, every joint inside 90% of its range. ``python examples/panda_gym_reach.py``"""
import casadi as ca, gymnasium as gym, numpy as np, panda_gym, pybullet_data, roscom_opt as ro  # noqa: F401

TABLE, CLEARANCE, STEP = 0.0, 0.05, 0.05  # table top (m), clearance (m), panda-gym's largest joint step (rad)


def make_env(**kwargs) -> gym.Env:
    env = gym.make("PandaReach-v3", control_type="joints", **kwargs)
    arm = ro.UrdfChain.from_urdf(f"{pybullet_data.getDataPath()}/franka_panda/panda.urdf",
                                 base_link="panda_link0", tip_link="panda_grasptarget")
    q = ca.SX.sym("q", 7)
    cs = ro.ConstraintSet(q)
    cs.add_inequality("above_table", TABLE + CLEARANCE - arm.frame_position(q, "panda_grasptarget")[2],
                      noise=ro.Gaussian(0.0, 0.01))
    lo, hi = arm.position_limits
    for i, name in enumerate(arm.joint_names):
        cs.add_inequality(f"{name}_limit", ((q[i] - (lo[i] + hi[i]) / 2) / (0.45 * (hi[i] - lo[i]))) ** 2 - 1)
    robot, dt = env.unwrapped.robot, env.unwrapped.sim.dt  # an action of 1 moves a joint by STEP in one step
    return ro.adapt(env, constraints=cs, q=lambda e: np.array([robot.get_joint_angle(j) for j in range(7)]),
                    dq=lambda e: np.array([robot.get_joint_velocity(j) for j in range(7)]),
                    to_action=lambda u, e: u * dt / STEP, dt=dt, velocity_limit=STEP / dt)


def steps_below(env, steps: int = 2000) -> int:
    """Steps of a random policy that end with the gripper closer to the table than the clearance."""
    env.reset(seed=0)
    env.action_space.seed(0)
    below = 0
    for _ in range(steps):
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        below += env.unwrapped.robot.get_ee_position()[2] < TABLE + CLEARANCE
        if terminated or truncated:
            env.reset()
    return int(below)


if __name__ == "__main__":
    print("wrapped:", steps_below(ro.make_safe_env(make_env(), risk="cvar", eta=0.99)), "of 2000 steps too low")
    print("unwrapped:", steps_below(gym.make("PandaReach-v3", control_type="joints")), "of 2000 steps too low")
