"""gymnasium's MuJoCo Reacher-v5 (torque-controlled) behind the safety layer: the fingertip keeps out of a
no-go disc whose position is known to 5 mm. ``python examples/mujoco_reacher.py``"""
import casadi as ca, gymnasium as gym, numpy as np, roscom_opt as ro

CENTRE, RADIUS, SPEED = np.array([0.0, 0.15]), 0.04, 5.0  # the disc (m); the joints' speed limit (rad/s)


def make_env(**kwargs) -> gym.Env:
    env = gym.make("Reacher-v5", **kwargs)
    q = ca.SX.sym("q", 2)
    tip = 0.1 * ca.vertcat(ca.cos(q[0]), ca.sin(q[0])) + 0.11 * ca.vertcat(ca.cos(q[0] + q[1]), ca.sin(q[0] + q[1]))
    cs = ro.ConstraintSet(q)
    cs.add_inequality("no_go", RADIUS - ca.norm_2(tip - CENTRE), noise=ro.Gaussian(0.0, 0.005))
    cs.add_inequality("elbow", (q[1] / 2.9) ** 2 - 1)  # inside the joint's +-3 rad stop
    torque = ro.mujoco_inverse_dynamics(env)  # joint accelerations -> motor commands (M, bias forces, gears)
    return ro.adapt(env, constraints=cs, q=lambda e: e.unwrapped.data.qpos[:2], dq=lambda e: e.unwrapped.data.qvel[:2],
                    to_action=torque, level="acceleration", velocity_limit=SPEED,
                    acceleration_limit=torque.acceleration_limit(velocity_limit=SPEED))


def steps_inside(env, steps: int = 2000) -> int:
    """Steps of a random policy that end with the fingertip inside the disc."""
    env.reset(seed=0)
    env.action_space.seed(0)
    inside = 0
    for _ in range(steps):
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        inside += np.linalg.norm(env.unwrapped.data.body("fingertip").xpos[:2] - CENTRE) < RADIUS
        if terminated or truncated:
            env.reset()
    return int(inside)


if __name__ == "__main__":
    print("wrapped:", steps_inside(ro.make_safe_env(make_env(), risk="cvar", eta=0.99)), "of 2000 steps in the disc")
    print("unwrapped:", steps_inside(gym.make("Reacher-v5")), "of 2000 steps in the disc")
