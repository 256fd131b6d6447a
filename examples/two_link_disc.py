"""A planar 2-link arm whose tip keeps 0.1 m off a disc: the plant-mismatch cases of docs/verification.md.

A system file (``roscom verify --constraints``). Deterministic rows (no noise), so that every
excess ``roscom verify`` reports is the layer's and the plant's, not the noise's. The plant is
exact unless the file is told otherwise; ``scripts/plant_mismatch.py`` runs it behind lagging and
delayed actuators, declared and not.

    roscom verify --constraints examples/two_link_disc.py --policy boundary --steps 20000
"""
import casadi as ca
import numpy as np

import roscom_opt as ro

q = ca.SX.sym("q", 2)
elbow = 0.5 * ca.vertcat(ca.cos(q[0]), ca.sin(q[0]))
tip = elbow + 0.5 * ca.vertcat(ca.cos(q[0] + q[1]), ca.sin(q[0] + q[1]))
centre, radius, clearance = np.array([0.55, 0.35]), 0.15, 0.1

constraints = ro.ConstraintSet(q)
constraints.add_inequality("disc", radius + clearance - ca.norm_2(tip - centre))

q0 = np.array([-0.6, 1.2])
layer_options = {"dt": 0.01, "level": "velocity", "velocity_limit": 2.0}
