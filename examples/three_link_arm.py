"""A planar 3-link arm whose tip must stay above a noisy surface and left of a measured wall.

A system file for ``roscom verify --constraints`` and ``roscom codegen``: it
defines ``constraints`` and a start ``q0`` inside them, and fixes the layer's
control period, command level and limits in ``layer_options``.

    roscom verify --constraints examples/three_link_arm.py --policy boundary --steps 20000
"""
import casadi as ca
import numpy as np

import roscom_opt as ro

q = ca.SX.sym("q", 3)
angles = ca.cumsum(q)
tip = ca.vertcat(ca.sum1(0.5 * ca.cos(angles)), ca.sum1(0.5 * ca.sin(angles)))

constraints = ro.ConstraintSet(q)
constraints.add_equality("tip_height", tip[1] - 0.3, noise=ro.Gaussian(0.0, 0.01), tolerance=0.05)
constraints.add_inequality("wall", tip[0] - 1.1, noise=ro.Gaussian(0.0, 0.02))
constraints.add_inequality("joint0", q[0] ** 2 - 2.0 ** 2)

q0 = np.array([1.82504812, -1.69617512, -0.64820888])  # tip at (0.80, 0.30)
layer_options = {"dt": 0.01, "level": "velocity", "velocity_limit": 2.0, "K_c": 10.0}
