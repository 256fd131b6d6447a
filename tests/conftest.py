"""Shared constraint sets: the paper's circle, and a planar 3-link arm with several kinds of rows."""
import casadi as ca
import numpy as np
import pytest

import roscom_opt as ro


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


@pytest.fixture
def circle():
    return circle_set()


@pytest.fixture
def arm():
    return arm_set()
