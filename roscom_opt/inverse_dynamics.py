"""Joint accelerations to actuator commands, for torque-controlled envs: ``to_action`` for :func:`~roscom_opt.adapt`.

The layer commands joint accelerations ``ddq`` at the acceleration level; a torque-controlled
env wants torques. Rigid-body inverse dynamics gives them,

    tau = M(q) ddq + b(q, dq) - f_passive(q, dq),

with ``M`` the joint-space mass matrix, ``b`` the Coriolis, centrifugal and gravity forces and
``f_passive`` the joint springs and dampers. Contact and joint-limit forces are not modelled: the
plant's miss of the commanded acceleration is what the layer's tracking margin budgets.

- :func:`mujoco_inverse_dynamics`: MuJoCo's own ``M`` (``mj_fullM``), ``qfrc_bias`` and
  ``qfrc_passive`` at the env's current state, divided by each motor's gear and gain;
- :func:`pybullet_inverse_dynamics`: PyBullet's ``calculateInverseDynamics``.

Both derive the acceleration limits that the actuators afford (:meth:`InverseDynamics.acceleration_limit`):
the largest box of accelerations whose torques, over a sample of the reachable states, stay within
the actuators' range.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Sequence

import numpy as np

from .errors import InvalidParameterError, MissingDependencyError, shown


class InverseDynamics(ABC):
    """``to_action(ddq, env)``: the env's action that produces the joint accelerations ``ddq``.

    Subclasses give the torques at a state and the states to sample; this class turns torques into
    actions and derives the acceleration limits.
    """

    joint_names: list[str]
    torque_limit: np.ndarray  # the largest torque (N m, or N for a slide joint) each joint's actuator gives

    _torque_per_action: np.ndarray  # the torque of one unit of each joint's action

    @abstractmethod
    def torques(self, ddq, env) -> np.ndarray:
        """The commanded joints' torques for the accelerations ``ddq`` at the env's current state."""

    @abstractmethod
    def _mass_and_bias(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``M`` over the commanded joints and ``b - f_passive`` on them, at the commanded joints' ``(q, dq)``."""

    @abstractmethod
    def _position_ranges(self) -> tuple[np.ndarray, np.ndarray]:
        """Each commanded joint's range of positions to sample."""

    def acceleration_limit(self, velocity_limit=0.0, samples: int = 256, seed: int = 0) -> np.ndarray:
        """Per-joint accelerations that the actuators can produce everywhere they were sampled.

        ``samples`` states are drawn uniformly: positions within each joint's range (a hinge without
        one: a full turn), velocities within ``velocity_limit``. At each, a box ``|ddq_j| <= a_j`` maps
        into the torque box when ``|M| a + |b - f_passive| <= tau_max`` row by row; the box's shape is
        ``tau_max / diag(M)`` at the middle of the ranges, its size the largest that holds at every
        sample. A state beyond the sample (faster than ``velocity_limit``, a contact) may need more.
        """
        if int(samples) < 1:
            raise InvalidParameterError(f"samples must be >= 1, got {shown(samples)}")
        n = len(self.joint_names)
        v = np.broadcast_to(np.asarray(velocity_limit, dtype=float), (n,))
        if not (np.isfinite(v).all() and (v >= 0).all()):
            raise InvalidParameterError(f"velocity_limit must be finite and >= 0, got {shown(velocity_limit)}")
        lo, hi = self._position_ranges()
        M_mid, _ = self._mass_and_bias(0.5 * (lo + hi), np.zeros(n))
        shape = self.torque_limit / np.diag(M_mid)
        rng = np.random.default_rng(seed)
        size = np.inf
        for _ in range(int(samples)):
            q, dq = rng.uniform(lo, hi), rng.uniform(-v, v)
            M, h = self._mass_and_bias(q, dq)
            room = self.torque_limit - np.abs(h)
            if (room <= 0).any():
                j = int(np.argmin(room))
                raise InvalidParameterError(
                    f"joint {self.joint_names[j]!r}: its actuator ({self.torque_limit[j]:.4g}) cannot hold the forces "
                    f"at q={shown(q)}, dq={shown(dq)} ({abs(h[j]):.4g}); lower velocity_limit or narrow the ranges")
            size = min(size, float(np.min(room / (np.abs(M) @ shape))))
        return size * shape

    def __call__(self, ddq, env) -> np.ndarray:
        return self.torques(ddq, env) / self._torque_per_action


def mujoco_inverse_dynamics(env, joints: Sequence[str | int] | None = None) -> "MujocoInverseDynamics":
    """``to_action`` for a MuJoCo env (gymnasium's ``MujocoEnv``: ``env.unwrapped.model``, ``.data``).

    ``joints``: the commanded joints, by name or id, in the order of the layer's ``q`` (default: every
    joint a motor drives, in actuator order). Each must be a hinge or slide driven by exactly one
    ``motor`` (a fixed gain, no bias, no activation dynamics); the action of its actuator is
    ``tau / (gear * gain)``, the others' actions are left at 0.
    """
    return MujocoInverseDynamics(env, joints)


class MujocoInverseDynamics(InverseDynamics):
    """``ctrl = (M ddq + qfrc_bias - qfrc_passive) / (gear * gain)`` at the env's current state."""

    def __init__(self, env, joints=None):
        mujoco = _require("mujoco", "mujoco_inverse_dynamics")
        task = env.unwrapped
        if not (hasattr(task, "model") and hasattr(task, "data")):
            raise InvalidParameterError(f"{type(task).__name__} is not a MuJoCo env (no .model and .data)")
        self._mj, self.model, self.data = mujoco, task.model, task.data
        m = self.model
        by_joint: dict[int, list[int]] = {}
        for a in range(m.nu):
            if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
                by_joint.setdefault(int(m.actuator_trnid[a, 0]), []).append(a)
        if joints is None:
            joints = list(dict.fromkeys(int(m.actuator_trnid[a, 0]) for a in range(m.nu)
                                        if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT))
            if not joints:
                raise InvalidParameterError("the model has no motor on a joint: give joints=")
        ids = [self._joint_id(j) for j in joints]
        self.joint_names = [m.joint(i).name for i in ids]
        self._dofs = np.array([m.jnt_dofadr[i] for i in ids])
        self._qpos = np.array([m.jnt_qposadr[i] for i in ids])
        self._actuators = np.array([self._motor(i, by_joint) for i in ids])
        gain = m.actuator_gear[self._actuators, 0] * m.actuator_gainprm[self._actuators, 0]
        self._torque_per_action = gain
        # Actions from the actuator control range, the torque from the force range where one is set.
        limit = np.full(len(ids), np.inf)
        for k, a in enumerate(self._actuators):
            if m.actuator_ctrllimited[a]:
                limit[k] = np.max(np.abs(m.actuator_ctrlrange[a])) * abs(gain[k])
            if m.actuator_forcelimited[a]:
                limit[k] = min(limit[k], np.max(np.abs(m.actuator_forcerange[a])))
        self.torque_limit = limit
        self._n_action = m.nu
        self._M = np.zeros((m.nv, m.nv))
        self._full_mass = self._mass_matrix_call(mujoco)
        self._scratch = mujoco.MjData(m)

    def _joint_id(self, joint) -> int:
        m, mj = self.model, self._mj
        i = mj.mj_name2id(m, int(mj.mjtObj.mjOBJ_JOINT), joint) if isinstance(joint, str) else int(joint)
        if not 0 <= i < m.njnt:
            raise InvalidParameterError(f"joints: no joint {joint!r} in the model")
        if m.jnt_type[i] not in (int(mj.mjtJoint.mjJNT_HINGE), int(mj.mjtJoint.mjJNT_SLIDE)):
            raise InvalidParameterError(f"joints: {m.joint(i).name!r} is not a hinge or slide joint")
        return i

    def _motor(self, joint: int, by_joint: dict[int, list[int]]) -> int:
        m, mj = self.model, self._mj
        name = m.joint(joint).name
        actuators = by_joint.get(joint, [])
        if len(actuators) != 1:
            raise InvalidParameterError(f"joints: {name!r} is driven by {len(actuators)} actuators; inverse dynamics "
                                        "needs exactly one")
        a = actuators[0]
        if (m.actuator_gaintype[a] != int(mj.mjtGain.mjGAIN_FIXED) or m.actuator_biastype[a] != int(mj.mjtBias.mjBIAS_NONE)
                or m.actuator_dyntype[a] != int(mj.mjtDyn.mjDYN_NONE) or m.actuator_gainprm[a, 0] == 0.0):
            raise InvalidParameterError(f"joints: the actuator of {name!r} is not a motor (fixed gain, no bias, no "
                                        "activation): its force is not proportional to its action")
        return a

    def _mass_matrix_call(self, mj):
        """``mj_fullM`` with the signature of the installed MuJoCo: ``(m, d, dst)`` from 4.0, ``(m, dst, qM)`` before."""
        probe = mj.MjData(self.model)
        try:
            mj.mj_fullM(self.model, probe, self._M)
            return lambda data: mj.mj_fullM(self.model, data, self._M)
        except TypeError:
            return lambda data: mj.mj_fullM(self.model, self._M, data.qM)

    def _dynamics_at(self, data) -> tuple[np.ndarray, np.ndarray]:
        """The full ``M`` and ``qfrc_bias - qfrc_passive`` at ``data``'s ``qpos``, ``qvel``."""
        mj = self._mj
        mj.mj_fwdPosition(self.model, data)
        mj.mj_fwdVelocity(self.model, data)
        self._full_mass(data)
        return self._M, data.qfrc_bias - data.qfrc_passive

    def torques(self, ddq, env) -> np.ndarray:
        # The data hold the state the last mj_step reached, but its M and forces are of the state before.
        M, h = self._dynamics_at(self.data)
        dofs = self._dofs
        qacc = np.zeros(self.model.nv)
        qacc[dofs] = np.asarray(ddq, dtype=float).reshape(dofs.size)
        return (M @ qacc)[dofs] + h[dofs]

    def __call__(self, ddq, env) -> np.ndarray:
        action = np.zeros(self._n_action)
        action[self._actuators] = super().__call__(ddq, env)
        return action

    def _mass_and_bias(self, q, dq):
        d, m = self._scratch, self.model
        d.qpos[:], d.qvel[:] = m.qpos0, 0.0
        d.qpos[self._qpos], d.qvel[self._dofs] = q, dq
        M, h = self._dynamics_at(d)
        return M[np.ix_(self._dofs, self._dofs)].copy(), h[self._dofs].copy()

    def _position_ranges(self):
        m = self.model
        ids = [m.joint(name).id for name in self.joint_names]
        for name, i in zip(self.joint_names, ids):
            if not m.jnt_limited[i] and m.jnt_type[i] == int(self._mj.mjtJoint.mjJNT_SLIDE):
                raise InvalidParameterError(f"joints: the slide joint {name!r} has no range to sample")
        lo = np.array([m.jnt_range[i, 0] if m.jnt_limited[i] else -np.pi for i in ids])
        hi = np.array([m.jnt_range[i, 1] if m.jnt_limited[i] else np.pi for i in ids])
        return lo, hi


def pybullet_inverse_dynamics(body: int, joints: Sequence[str | int] | None = None, client: int = 0,
                              torque_per_action=1.0, torque_limit=None) -> "PybulletInverseDynamics":
    """``to_action`` for a torque-controlled PyBullet robot: ``calculateInverseDynamics`` at its current state.

    ``body``: the robot's body id in ``client``. ``joints``: the commanded joints, by name or index, in the
    order of the layer's ``q`` (default: every revolute and prismatic joint). The joints not commanded
    are taken not to accelerate. The action is ``tau / torque_per_action`` (the env applies
    ``torque_per_action * action`` as torque; 1 for an env whose action is the torque). ``torque_limit``:
    the actuators' largest torques (default: the URDF's effort limits).
    """
    return PybulletInverseDynamics(body, joints, client, torque_per_action, torque_limit)


class PybulletInverseDynamics(InverseDynamics):
    """``tau = calculateInverseDynamics(q, dq, ddq)`` over the body's movable joints, for the commanded ones."""

    def __init__(self, body, joints=None, client=0, torque_per_action=1.0, torque_limit=None):
        p = _require("pybullet", "pybullet_inverse_dynamics")
        self._p, self.body, self.client = p, int(body), int(client)
        infos = [p.getJointInfo(self.body, j, physicsClientId=self.client)
                 for j in range(p.getNumJoints(self.body, physicsClientId=self.client))]
        movable = [info for info in infos if info[2] in (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC)]
        self._movable = [info[0] for info in movable]
        names = {info[1].decode(): info[0] for info in movable}
        if joints is None:
            joints = self._movable
        indices = []
        for j in joints:
            index = names.get(j) if isinstance(j, str) else int(j)
            if index not in self._movable:
                raise InvalidParameterError(f"joints: {j!r} is not a revolute or prismatic joint of body {body}")
            indices.append(index)
        self._commanded = np.array([self._movable.index(i) for i in indices])
        self.joint_names = [infos[i][1].decode() for i in indices]
        limit = np.array([infos[i][10] for i in indices], dtype=float) if torque_limit is None else \
            np.broadcast_to(np.asarray(torque_limit, dtype=float), (len(indices),)).copy()
        if not ((limit > 0).all() and np.isfinite(limit).all()):
            raise InvalidParameterError(f"torque_limit must be finite and > 0 for every joint, got {shown(limit)} "
                                        "(the URDF's effort limits, where not given)")
        self.torque_limit = limit
        self._ranges = np.array([(infos[i][8], infos[i][9]) if infos[i][8] < infos[i][9] else (-np.pi, np.pi)
                                 for i in indices], dtype=float)
        self._torque_per_action = np.broadcast_to(np.asarray(torque_per_action, dtype=float), (len(indices),)).copy()
        if not (np.isfinite(self._torque_per_action).all() and (self._torque_per_action != 0).all()):
            raise InvalidParameterError(f"torque_per_action must be finite and non-zero, got {shown(torque_per_action)}")

    def _state(self) -> tuple[list[float], list[float]]:
        states = self._p.getJointStates(self.body, self._movable, physicsClientId=self.client)
        return [s[0] for s in states], [s[1] for s in states]

    def _inverse(self, q, dq, ddq) -> np.ndarray:
        return np.asarray(self._p.calculateInverseDynamics(self.body, list(q), list(dq), list(ddq),
                                                           physicsClientId=self.client))

    def torques(self, ddq, env) -> np.ndarray:
        q, dq = self._state()
        acc = np.zeros(len(self._movable))
        acc[self._commanded] = np.asarray(ddq, dtype=float).reshape(self._commanded.size)
        return self._inverse(q, dq, acc)[self._commanded]

    def _mass_and_bias(self, q, dq):
        q_all, _ = self._state()
        q_all, dq_all = np.array(q_all), np.zeros(len(self._movable))
        q_all[self._commanded], dq_all[self._commanded] = q, dq
        M = np.asarray(self._p.calculateMassMatrix(self.body, list(q_all), physicsClientId=self.client))
        h = self._inverse(q_all, dq_all, np.zeros(len(self._movable)))
        c = self._commanded
        return M[np.ix_(c, c)], h[c]

    def _position_ranges(self):
        return self._ranges[:, 0].copy(), self._ranges[:, 1].copy()


def _require(module: str, caller: str):
    try:
        return __import__(module)
    except ImportError as exc:
        raise MissingDependencyError(f"{caller} needs {module} (pip install 'roscom-opt[envs]'): {exc}") from exc
