"""The KUKA iiwa of ``pybullet_data`` among spheres, as a system file: issue 19's everyday scene.

The origins of links 3 to 7 are each kept clear of 10 spheres (their distance measured with 5 mm noise)
and every joint stays inside 95% of its range: 5 x 10 + 14 = 64 rows on 7 joints, so the map factors
``J J^T`` in its low-rank form (``compact.lowrank``). ``benchmarks/qp_anchor.py`` times this scene
(and ``scene(17, table=True)``, 100 rows) against a QP filter on the same rows; here it runs under the
exact plant, so any noise-free row past its bound would be the layer's own doing:

    roscom verify --constraints examples/kuka_clutter.py --policy boundary --steps 20000
"""
import casadi as ca
import numpy as np
import pybullet_data

import roscom_opt as ro


def scene(n_spheres: int = 10, table: bool = False, n_points: int = 5, seed: int = 0):
    """(the rows, q0): the link origins out of ``n_spheres`` random spheres, the joints in range, and with
    ``table`` the flange above a table."""
    arm = ro.UrdfChain.from_urdf(f"{pybullet_data.getDataPath()}/kuka_iiwa/model.urdf",
                                 base_link="lbr_iiwa_link_0", tip_link="lbr_iiwa_link_7")
    q = ca.SX.sym("q", arm.n_joints)
    home = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.9, 0.0])
    links = [f"lbr_iiwa_link_{i}" for i in range(8 - n_points, 8)]
    points = [arm.frame_position(q, link) for link in links]
    at_home = [np.array(v).ravel() for v in ca.Function("p", [q], points)(home)]
    rng = np.random.default_rng(seed)
    spheres = []
    while len(spheres) < n_spheres:  # clutter around the arm, none closer than 15 cm to a link point at home
        centre, radius = rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.4]), rng.uniform(0.05, 0.15)
        if min(np.linalg.norm(centre - p) for p in at_home) > radius + 0.15:
            spheres.append((centre, radius))
    cs = ro.ConstraintSet(q)
    noise = ro.Gaussian(0.0, 0.005)
    for i, point in enumerate(points):
        for j, (centre, radius) in enumerate(spheres):
            cs.add_inequality(f"{links[i]}_sphere{j}", radius - ca.norm_2(point - ca.DM(centre)), noise=noise)
    lo, hi = arm.position_limits
    for i, name in enumerate(arm.joint_names):
        cs.add_inequality(f"{name}_upper", q[i] - 0.95 * hi[i])
        cs.add_inequality(f"{name}_lower", 0.95 * lo[i] - q[i])
    if table:
        cs.add_inequality("flange_above_table", 0.1 - points[-1][2], noise=noise)
    return cs, home


constraints, q0 = scene()
layer_options = {"dt": 0.01, "velocity_limit": 1.5}
