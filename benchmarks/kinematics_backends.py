"""roscom_opt's UrdfTree against adam-robotics' CasADi backend, on pybullet_data's robots.

For each robot, both build the world poses and the 6 x n world-aligned Jacobians of the same
links as CasADi Functions of the same ``q`` (``UrdfTree.joint_names`` is passed to adam as its
joint list; adam's base is the identity, its six base columns dropped). Reported per backend:

- ``build_s``: URDF file to both Functions (parse, expressions, ``ca.Function``), best of 3;
- ``fk_instr`` / ``jac_instr``: SX instructions of the pose and Jacobian Functions, built with
  the same options (no common-subexpression pass, then ``cse=True``, adam's default);
- ``fk_err`` / ``jac_err``: the largest entry-wise difference from pinocchio (double precision,
  mimic angles set by hand) over random ``q``; ``fk_err_bullet`` from PyBullet's link states,
  which are single precision (7e-8 m at the iiwa's q = 0 already), so only pinocchio can tell
  a 1e-9 agreement;
- adam only: ``M_err`` and ``h_err``, its joint-space mass matrix and bias forces (base at rest)
  against ``pinocchio.crba`` and ``pinocchio.rnea(q, dq, 0)`` on the fixed-base model.

A backend that raises is reported with its message. Needs the ``dev`` extra (pinocchio,
PyBullet) and ``pip install adam-robotics==0.5.0``:

    python benchmarks/kinematics_backends.py [--quick] [--out results/benchmarks/kinematics_backends.json]
"""
from __future__ import annotations

import time
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

from _common import parser, write_json
from roscom_opt import UrdfTree

DATA = Path(pybullet_data.getDataPath())
ROBOTS = {  # file, the links measured
    "iiwa": ("kuka_iiwa/model.urdf", ["lbr_iiwa_link_4", "lbr_iiwa_link_7"]),
    "panda": ("franka_panda/panda.urdf", ["panda_hand", "panda_leftfinger", "panda_rightfinger"]),
    "minitaur": ("quadruped/minitaur.urdf", [f"lower_leg_{s}_link" for s in (
        "front_rightR", "front_rightL", "front_leftL", "front_leftR",
        "back_rightR", "back_rightL", "back_leftL", "back_leftR")]),
    "minitaur_20": ("quadruped/minitaur_rainbow_dash_v1.urdf", [f"lower_leg_{s}_link" for s in (
        "front_rightR", "front_rightL", "front_leftL", "front_leftR",
        "back_rightR", "back_rightL", "back_leftL", "back_leftR")]),
    "xarm6_gripper": ("xarm/xarm6_with_gripper.urdf", ["link6", "left_finger", "right_finger"]),
}


def ours(path: str, joint_names):
    tree = UrdfTree.from_urdf(path)
    return (lambda q, links: list(tree.frame_poses(q, links).values()),
            lambda q, links: [tree.frame_jacobian(q, link) for link in links], None)


def adam(path: str, joint_names):
    from adam.casadi import KinDynComputations

    kd = KinDynComputations(path, list(joint_names))
    return (lambda q, links: [kd.forward_kinematics(link, ca.SX.eye(4), q) for link in links],
            lambda q, links: [kd.jacobian(link, ca.SX.eye(4), q)[:, 6:] for link in links], kd)


def built(backend, path: str, joint_names, links) -> dict:
    """Each part's Function, or the error it raised; the best-of-3 time from the file to both Functions."""
    out, best = {}, np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        try:
            poses, jacobians, out["model"] = backend(path, joint_names)
        except Exception as exc:  # a backend that cannot load the robot is a result, not a crash
            return {"error": f"load: {type(exc).__name__}: {exc}"}
        q = ca.SX.sym("q", len(joint_names))
        for part, build in (("fk", poses), ("jac", jacobians)):
            try:
                expressions = build(q, links)
            except Exception as exc:
                out[part] = f"{type(exc).__name__}: {exc}"
                continue
            out[part] = ca.Function(f"{part}_all", [q], [ca.vertcat(*expressions)])
            out[f"{part}_instr"] = (out[part].n_instructions(),
                                    ca.Function(f"{part}_all", [q], [ca.vertcat(*expressions)], {"cse": True}).n_instructions())
        best = min(best, time.perf_counter() - t0)
    out["build_s"] = best
    return out


def reference(model, data, tree: UrdfTree, q, links):
    """pinocchio's poses and LOCAL_WORLD_ALIGNED Jacobians at ``q``, mimic joints driven by hand."""
    config, columns = pin.neutral(model), np.zeros((model.nv, tree.n_joints))
    for joint in tree.joints:
        if not joint.is_movable:
            continue
        leader, gain, offset = ((joint.name, 1.0, 0.0) if joint.mimic is None else
                                (joint.mimic.joint, joint.mimic.multiplier, joint.mimic.offset))
        angle = gain * q[tree.joint_names.index(leader)] + offset
        pj = model.joints[model.getJointId(joint.name)]
        config[pj.idx_q:pj.idx_q + pj.nq] = [angle] if pj.nq == 1 else [np.cos(angle), np.sin(angle)]
        columns[pj.idx_v, tree.joint_names.index(leader)] = gain
    pin.computeJointJacobians(model, data, config)
    pin.updateFramePlacements(model, data)
    frames = [model.getFrameId(link, pin.BODY) for link in links]
    return (np.vstack([data.oMf[f].homogeneous for f in frames]),
            np.vstack([pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED) @ columns for f in frames]),
            config, columns)


def bullet_poses(client, body, tree: UrdfTree, q, links) -> np.ndarray:
    index = {client.getJointInfo(body, j)[12].decode(): j for j in range(client.getNumJoints(body))}
    names = {client.getJointInfo(body, j)[1].decode(): j for j in range(client.getNumJoints(body))}
    for joint in tree.joints:
        if joint.is_movable:
            leader, gain, offset = ((joint.name, 1.0, 0.0) if joint.mimic is None else
                                    (joint.mimic.joint, joint.mimic.multiplier, joint.mimic.offset))
            client.resetJointState(body, names[joint.name], gain * q[tree.joint_names.index(leader)] + offset)
    poses = []
    for link in links:
        state = client.getLinkState(body, index[link], computeForwardKinematics=True)
        pose = np.eye(4)
        pose[:3, :3] = np.reshape(client.getMatrixFromQuaternion(state[5]), (3, 3))
        pose[:3, 3] = state[4]
        poses.append(pose)
    return np.vstack(poses)


def measure(name: str, n_configs: int, client) -> dict:
    file, links = ROBOTS[name]
    path = DATA / file
    tree = UrdfTree.from_urdf(path)
    model = pin.buildModelFromUrdf(str(path))
    model.gravity.linear = np.array([0.0, 0.0, -9.80665])  # adam's standard gravity, not pinocchio's 9.81
    data = model.createData()
    body = client.loadURDF(str(path), useFixedBase=True)
    configs = np.random.default_rng(0).uniform(-np.pi, np.pi, size=(n_configs, tree.n_joints))
    refs = [reference(model, data, tree, q, links) for q in configs]
    bullet = [bullet_poses(client, body, tree, q, links) for q in configs]
    client.removeBody(body)
    row = {"file": file, "n_joints": tree.n_joints, "links": links}
    for label, backend in (("roscom_opt", ours), ("adam", adam)):
        out = built(backend, str(path), tree.joint_names, links)
        result = {key: value for key, value in out.items() if key in ("error", "build_s", "fk_instr", "jac_instr")}
        for part, index, rows in (("fk", 0, 4), ("jac", 1, 6)):
            if isinstance(out.get(part), str):
                result[f"{part}_error"] = out[part]
            elif part in out:
                # Per link, so that one link's fault (a mimic joint held still) does not hide the rest.
                per_link = np.max([np.abs(np.array(out[part](c)) - r[index]).reshape(len(links), rows, -1)
                                   .max(axis=(1, 2)) for c, r in zip(configs, refs)], axis=0)
                result[f"{part}_err"] = float(per_link.max())
                result[f"{part}_err_by_link"] = dict(zip(links, per_link.tolist()))
        if isinstance(out.get("fk"), ca.Function):
            result["fk_err_bullet"] = max(np.abs(np.array(out["fk"](c)) - b).max() for c, b in zip(configs, bullet))
        if out.get("model") is not None:
            result.update(adam_dynamics(out["model"], model, data, tree, configs, refs))
        row[label] = result
    return row


def adam_dynamics(kd, model, data, tree: UrdfTree, configs, refs) -> dict:
    n = tree.n_joints
    q, dq = ca.SX.sym("q", n), ca.SX.sym("dq", n)
    try:
        mass = ca.Function("M", [q], [kd.mass_matrix(ca.SX.eye(4), q)[6:, 6:]])
        bias = ca.Function("h", [q, dq], [kd.bias_force(ca.SX.eye(4), q, ca.SX.zeros(6), dq)[6:]])
    except Exception as exc:
        return {"dynamics_error": f"{type(exc).__name__}: {exc}"}
    rng = np.random.default_rng(1)
    m_err = h_err = 0.0
    for c, (_, _, config, columns) in zip(configs, refs):
        # pinocchio's dynamics in its own coordinates, mapped to q (mimic joints as rigid couplings).
        velocity = rng.uniform(-1, 1, n)
        full = pin.crba(model, data, config)  # its upper triangle
        expected_m = columns.T @ (np.triu(full) + np.triu(full, 1).T) @ columns
        expected_h = columns.T @ pin.rnea(model, data, config, columns @ velocity, np.zeros(model.nv))
        m_err = max(m_err, np.abs(np.array(mass(c)) - expected_m).max())
        h_err = max(h_err, np.abs(np.array(bias(c, velocity)).ravel() - expected_h).max())
    return {"M_err": m_err, "h_err": h_err, "M_instr": mass.n_instructions(), "h_instr": bias.n_instructions()}


def main() -> None:
    args = parser(__doc__, steps=20).parse_args()
    n_configs = 3 if args.quick else args.steps
    client = BulletClient(pybullet.DIRECT)
    results = {}
    print(f"{'robot':14s} {'n':>3s} {'backend':10s} {'build s':>8s} {'fk instr':>13s} {'jac instr':>13s} "
          f"{'fk err':>8s} {'jac err':>8s} {'vs bullet':>9s}  dynamics (adam: M, h err vs pinocchio)")
    for name in ROBOTS:
        row = results[name] = measure(name, n_configs, client)
        for label in ("roscom_opt", "adam"):
            r = row[label]
            head = f"{name:14s} {row['n_joints']:3d} {label:10s}"
            if "error" in r:
                print(f"{head} fails: {r['error'][:100]}".replace("\n", " "))
                continue
            fk = (f"{r['fk_instr'][0]:6d}/{r['fk_instr'][1]:6d}" if "fk_instr" in r else f"{'fails':>13s}")
            jac = (f"{r['jac_instr'][0]:6d}/{r['jac_instr'][1]:6d}" if "jac_instr" in r else f"{'fails':>13s}")
            errors = " ".join(f"{r[k]:8.1e}" if k in r else f"{'-':>8s}" for k in ("fk_err", "jac_err", "fk_err_bullet"))
            dyn = ""
            if label == "adam":
                dyn = r.get("dynamics_error", "")[:70].replace("\n", " ") or (
                    f"{r['M_err']:.1e}, {r['h_err']:.1e} ({r['M_instr']}, {r['h_instr']} instr)")
            print(f"{head} {r['build_s']:8.3f} {fk} {jac} {errors}  {dyn}")
            for part in ("fk", "jac"):
                if f"{part}_error" in r:
                    print(f"{'':29s}{part} raises: {r[part + '_error'][:100]}".replace("\n", " "))
                wrong = [link for link, e in r.get(f"{part}_err_by_link", {}).items() if e > 1e-9]
                if wrong:
                    print(f"{'':29s}{part} wrong (> 1e-9) on: {', '.join(wrong)}")
    client.disconnect()
    print("instr: without / with cse; errors: max abs entry over", n_configs, "random q")
    write_json("kinematics_backends", results, args.out)


if __name__ == "__main__":
    main()
