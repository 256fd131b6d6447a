"""Shared constraint sets (the paper's circle, and a planar 3-link arm with several kinds of rows), and
the trained runs and the smoke sweep that several experiments test modules read.

The experiments fixtures are session-scoped, so that they train once however many modules use them,
and import the training stack only when asked for, so that the core modules' tests do not load torch.
"""
import shutil
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import roscom_opt as ro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from _common import arm_manifold as seven_joint_arm  # noqa: E402,F401  (the 7-joint, 15-row arm of BENCHMARKS.md)

needs_cc = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")


def circle_set(std=0.05, mean=0.0):
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_equality("circle", ca.sqrt(ca.sumsqr(q)) - 1.0, noise=ro.Gaussian(mean=mean, std=std))
    cs.add_inequality("floor", -q[1] - 0.5, noise=ro.Gaussian(mean, std))
    return cs


def arm_set():
    """3-link planar arm: tip height band on a noisy surface, a moving obstacle x, a measured wall p."""
    q = ca.SX.sym("q", 3)
    x = ca.SX.sym("x", 2)      # obstacle position (uncontrollable)
    p = ca.SX.sym("p", 1)      # measured wall position
    angles = ca.cumsum(q)
    tip = ca.vertcat(ca.sum1(0.5 * ca.cos(angles)), ca.sum1(0.5 * ca.sin(angles)))
    elbow = ca.vertcat(0.5 * ca.cos(q[0]), 0.5 * ca.sin(q[0]))
    cs = ro.ConstraintSet(q, x=x, p=p)
    cs.add_equality("tip_height", tip[1] - 0.3, noise=ro.Gaussian(0.0, 0.01), tolerance=0.05)
    cs.add_inequality("wall", tip[0] - p[0], noise=ro.Gaussian(0.0, 0.02))
    cs.add_inequality("obstacle", 0.15 ** 2 - ca.sumsqr(elbow - x), noise=ro.Gaussian(0.0, 0.001))
    cs.add_inequality("joint0", q[0] ** 2 - 2.0 ** 2)
    return cs


class FixedNormals:
    """Stands in for a task's np_random: every draw returns the same standard normals."""

    def __init__(self, z):
        self.z = np.asarray(z, dtype=float)

    def standard_normal(self, out):
        out[...] = self.z
        return out


ARM_Q0 = np.array([1.82504812, -1.69617512, -0.64820888])  # tip at (0.80, 0.30)
ARM_X0 = np.array([-0.4, 0.6])
ARM_P0 = np.array([1.2])
ARM_DX = np.array([0.1, -0.05])  # the obstacle's velocity in the rollouts
CONFLICT_DX = np.array([-1.0, 0.0])  # driven at the elbow faster than the arm's box lets it give way


def conflict_obstacle(q):
    """The obstacle's start in the conflict scene (tests/test_layer.py, scripts/rollout_sensitivity.py): just
    beyond the elbow of the arm at ``q``, to be driven at it with ``CONFLICT_DX``."""
    return 0.5 * np.array([np.cos(q[0]), np.sin(q[0])]) + np.array([0.3, 0.0])


def arm_actions(kind, k, n, rng):
    """The rollouts' actions: uniform in [-1, 1] (``rng``), or a smooth sinusoid of the step ``k``."""
    if kind == "random":
        return rng.uniform(-1.0, 1.0, n)
    return np.sin(0.02 * k * (1.0 + np.arange(n)))


def arm_rollout(m, level, compiled, steps, shift=0.0, dt=0.01, velocity_limit=2.0, acceleration_limit=20.0):
    """Commands of a rollout of the 3-link arm from ARM_Q0 + shift under the exact plant: 1000 random
    actions (seeded), then 1000 smooth ones, repeated (tests/test_discrete.py, scripts/rollout_sensitivity.py)."""
    from roscom_opt.plant_task import integrate

    layer = ro.SafetyLayer(m, dt, level=level, velocity_limit=velocity_limit, acceleration_limit=acceleration_limit,
                           compiled=compiled)
    rng = np.random.default_rng(4)
    q, dq, x = ARM_Q0 + shift, np.zeros(m.nq), ARM_X0.copy()
    layer.reset(q, dq, x, ARM_P0, ARM_DX)
    us = np.empty((steps, m.nq))
    for k in range(steps):
        alpha = arm_actions("random" if k % 2000 < 1000 else "sinusoid", k, layer.action_dim, rng)
        us[k] = layer.command(alpha, q, dq, x, ARM_DX, ARM_P0)
        q, dq = integrate(level, q, dq, us[k], dt)
        x = x + dt * ARM_DX
    return us


@pytest.fixture
def circle():
    return circle_set()


@pytest.fixture
def arm():
    return arm_set()


@pytest.fixture(scope="session")
def runs(tmp_path_factory):
    """Smoke runs of the three built-in algorithms on the circle: {algo: TrainResult}."""
    from roscom_opt.experiments import TrainConfig, train

    root = tmp_path_factory.mktemp("runs")
    out = {}
    for algo in ("roscom-ppo", "atacom-ppo", "ppo"):
        # n_steps 500 (Table I), two rollouts; fewer SGD passes and eval episodes keep it quick.
        config = TrainConfig.for_env("circle", algo=algo, seed=1, total_steps=1000, ppo_epochs=3,
                                     epoch_eval_episodes=1, eval_episodes=2)
        out[algo] = train(config, root / algo, progress=False, log=None, plot=(algo == "roscom-ppo"))
    return out


@pytest.fixture(scope="session")
def smoke(tmp_path_factory):
    """``configs/smoke.toml`` (2 algorithms x 2 seeds, 2 epochs of 200 steps, bare-task algorithms so that
    each run takes seconds) swept once with the local backend: (config path, sweep folder). Tests that
    change the sweep work on copies."""
    from roscom_opt.cli import main

    tmp = tmp_path_factory.mktemp("sweep")
    config = tmp / "smoke.toml"
    config.write_text((ROOT / "configs" / "smoke.toml").read_text())
    sweep_dir = tmp / "local"
    assert main(["sweep", str(config), "--out", str(sweep_dir), "--workers", "2", "--no-plot"]) == 0
    return config, sweep_dir
