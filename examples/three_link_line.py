"""A planar 3-link arm at the acceleration level whose tip holds a line, with an elbow floor and a wrist wall.

A system file (``roscom verify --constraints``, ``roscom codegen``): the joint velocity limit binds
often here, so it shows the velocity limits as rows of the acceleration-level step
(``roscom_opt.discrete.VelocityRows``); ``scripts/velocity_rows.py`` measures the line's drift.

    roscom verify --constraints examples/three_link_line.py --policy boundary --steps 20000
"""
import casadi as ca
import numpy as np

import roscom_opt as ro

q = ca.SX.sym("q", 3)
angles = ca.cumsum(q)
elbow = ca.vertcat(0.5 * ca.cos(angles[0]), 0.5 * ca.sin(angles[0]))
wrist = elbow + ca.vertcat(0.5 * ca.cos(angles[1]), 0.5 * ca.sin(angles[1]))
tip = wrist + ca.vertcat(0.5 * ca.cos(angles[2]), 0.5 * ca.sin(angles[2]))

constraints = ro.ConstraintSet(q)
constraints.add_equality("tip_line", tip[1] - 0.3, noise=ro.Gaussian(0.0, 0.01))  # the mean line held
constraints.add_inequality("elbow_floor", 0.25 - elbow[1])
constraints.add_inequality("wrist_wall", wrist[0] - 0.75)

q0 = np.array([1.304137502, -1.2137757869, -0.5626165887])  # tip on the line at x = 0.80
layer_options = {"dt": 0.01, "level": "acceleration", "velocity_limit": 2.0, "acceleration_limit": 20.0}
