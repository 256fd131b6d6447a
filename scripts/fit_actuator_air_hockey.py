"""Fit a lag and a delay to the PyBullet air-hockey arm's joint tracking (ro.fit_actuator).

The raw task (no safety layer) is driven by a staircase of joint-velocity commands, each joint its
own random level held for a random 5-20 steps, within half the joint's limit; the command sent at
every sample, the joint velocity read there and the positions (whose change is the velocity applied
over the sample) are fitted by least squares. Prints the fit
and the line to declare it:

    python scripts/fit_actuator_air_hockey.py [--steps 4000] [--seed 0]
    roscom verify --env air_hockey --policy boundary --steps 20000 --lag RATE [--delay D]
"""
import argparse

import gymnasium as gym
import numpy as np

import roscom_envs  # noqa: F401  (registers the tasks)
import roscom_opt as ro


def log_tracking(steps: int, seed: int):
    env = gym.make("roscom/AirHockeyHit-v0").unwrapped
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    limit = env.velocity_limit
    u, v, q = (np.zeros((steps, limit.size)) for _ in range(3))
    level, left = np.zeros(limit.size), np.zeros(limit.size, dtype=int)
    for k in range(steps):
        state = env.manifold_state()
        q[k], v[k] = state["q"], state["dq"]
        renew = left <= 0
        level[renew] = rng.uniform(-0.5, 0.5, renew.sum()) * limit[renew]
        left[renew] = rng.integers(5, 21, renew.sum())
        left -= 1
        # steer back towards the middle of the joint range, so that the arm never sits on a stop
        u[k] = np.clip(level - 2.0 * q[k], -limit, limit)
        _, _, terminated, truncated, _ = env.step(u[k])
        if terminated or truncated:
            raise RuntimeError("the logging run ended an episode; log fewer steps")
    env.close()
    return u, v, q, env.dt


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    u, v, q, dt = log_tracking(args.steps, args.seed)
    fit = ro.fit_actuator(u, v, dt, q_log=q, max_delay=5)  # the velocity that moves the joints: from q
    np.set_printoptions(precision=3, suppress=True)
    print(f"dt {dt} s, {args.steps} samples")
    print(f"delay {fit.delay} samples; rate per joint {fit.rate}; time constants {fit.time_constant} s")
    print(f"R^2 {fit.r_squared:.4f}; one-step residual std per joint {fit.residual_std} rad/s")
    print("squared residual by delay:", {d: f"{r:.3g}" for d, r in fit.residuals.items()})
    rates = ",".join(f"{r:.4f}" for r in np.atleast_1d(fit.rate))  # per joint: a mean would declare another plant
    print(f"declare: actuator = {fit.actuator!r}   (roscom verify ... --lag {rates}"
          f"{f' --delay {fit.delay}' if fit.delay else ''})")


if __name__ == "__main__":
    main()
