"""Symbolic forward kinematics of a serial chain read from a URDF, in CasADi.

The PyPI ``pin`` wheel ships without ``pinocchio.casadi``, so the chain is
parsed here with :mod:`xml.etree` and composed from CasADi expressions. A
:class:`UrdfChain` holds numbers only (joint origins, axes, limits); the
expressions are built when :meth:`UrdfChain.frame_pose` is called, which a
caller does once, at set-up, before wrapping them in a ``casadi.Function``.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .errors import KinematicsError

MOVABLE_TYPES = ("revolute", "continuous", "prismatic")
SUPPORTED_TYPES = MOVABLE_TYPES + ("fixed",)
TOOL_FRAME = "tool"



@dataclass(frozen=True)
class Joint:
    """One URDF joint on the chain: ``T_parent_child(q) = origin @ motion(q)``."""

    name: str
    type: str
    child: str
    origin: np.ndarray  # 4x4, parent link frame -> joint frame at q = 0
    axis: np.ndarray  # unit 3-vector in the joint frame
    lower: float
    upper: float
    velocity: float

    @property
    def is_movable(self) -> bool:
        return self.type in MOVABLE_TYPES

    def motion(self, qi) -> ca.SX:
        """The joint's own motion as a 4x4 expression of its coordinate ``qi``."""
        if self.type == "prismatic":
            return _homogeneous(ca.SX.eye(3), ca.DM(self.axis) * qi)
        return _homogeneous(_axis_angle(self.axis, qi), ca.SX.zeros(3, 1))


class UrdfChain:
    """The serial chain of a URDF from ``base_link`` to ``tip_link``.

    ``q`` holds the movable joints (revolute, continuous, prismatic) in chain
    order from the base; fixed joints contribute their origin only. Every link
    on the chain is a frame, and so is ``tool_name`` when a ``tool_offset`` (a
    4x4 transform from ``tip_link``) is given. ``base_transform`` places
    ``base_link`` in the world; poses are world poses.
    """

    def __init__(self, joints: tuple[Joint, ...], base_link: str, source: str,
                 base_transform=None, tool_offset=None, tool_name: str = TOOL_FRAME):
        self.joints = joints
        self.base_link = base_link
        self.source = source
        self.base_transform = _transform(base_transform, "base_transform", source)
        self.tool_offset = None if tool_offset is None else _transform(tool_offset, "tool_offset", source)
        self.tool_name = tool_name
        self.link_names = (base_link,) + tuple(j.child for j in joints)
        if self.tool_offset is not None and tool_name in self.link_names:
            raise KinematicsError(f"{source}: tool_name {tool_name!r} is already a link on the chain")
        movable = [j for j in joints if j.is_movable]
        self.joint_names = tuple(j.name for j in movable)
        self.position_limits = (np.array([j.lower for j in movable]), np.array([j.upper for j in movable]))
        self.velocity_limits = np.array([j.velocity for j in movable])

    @classmethod
    def from_urdf(cls, path, base_link: str, tip_link: str, *, base_transform=None,
                  tool_offset=None, tool_name: str = TOOL_FRAME) -> UrdfChain:
        """Parse the file at ``path`` and keep the chain ``base_link`` -> ``tip_link``."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise KinematicsError(f"cannot read URDF {str(path)!r}: {exc.strerror or exc}") from exc
        return cls.from_urdf_string(text, base_link, tip_link, source=str(path), base_transform=base_transform,
                                    tool_offset=tool_offset, tool_name=tool_name)

    @classmethod
    def from_urdf_string(cls, text: str, base_link: str, tip_link: str, *, source: str = "<urdf string>",
                         base_transform=None, tool_offset=None, tool_name: str = TOOL_FRAME) -> UrdfChain:
        """As :meth:`from_urdf`, from the XML text; ``source`` names it in error messages."""
        try:
            root = ET.fromstring(text)
        except ET.ParseError as exc:
            raise KinematicsError(f"{source}: not well-formed XML: {exc}") from exc
        if root.tag != "robot":
            raise KinematicsError(f"{source}: root element is <{root.tag}>, not <robot>")
        links = {link.get("name") for link in root.iter("link")}
        for role, link in (("base_link", base_link), ("tip_link", tip_link)):
            if link not in links:
                raise KinematicsError(f"{source}: {role} {link!r} is not a link of this URDF")
        parent_joint = {}
        for element in root.iter("joint"):
            child = _required(element, "child", source).get("link")
            parent_joint[child] = element
        chain = []
        link = tip_link
        while link != base_link:
            if link not in parent_joint:
                raise KinematicsError(
                    f"{source}: tip_link {tip_link!r} does not descend from base_link {base_link!r}")
            element = parent_joint[link]
            chain.append(_parse_joint(element, source))
            link = _required(element, "parent", source).get("link")
        return cls(tuple(reversed(chain)), base_link, source, base_transform, tool_offset, tool_name)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def frame_names(self) -> tuple[str, ...]:
        return self.link_names + ((self.tool_name,) if self.tool_offset is not None else ())

    def frame_pose(self, q_sym, link_name: str) -> ca.SX:
        """World pose of ``link_name`` as a 4x4 homogeneous expression of ``q_sym``."""
        q_sym = self._check_q(q_sym)
        if link_name not in self.frame_names:
            raise KinematicsError(
                f"{self.source}: link {link_name!r} is not on the chain {self.base_link!r} -> "
                f"{self.link_names[-1]!r}; frames are {', '.join(self.frame_names)}")
        if link_name == self.base_link:
            return ca.SX(self.base_transform)
        # Constant transforms (the base, origins, fixed joints) are multiplied in numpy and
        # enter the expression once per movable joint, which keeps the graph small.
        pose, constant = ca.SX.eye(4), self.base_transform
        i = 0
        for joint in self.joints:
            constant = constant @ joint.origin
            if joint.is_movable:
                pose = ca.mtimes(pose, ca.mtimes(ca.DM(constant), joint.motion(q_sym[i])))
                constant = np.eye(4)
                i += 1
            if joint.child == link_name:
                return ca.mtimes(pose, ca.DM(constant))
        return ca.mtimes(pose, ca.DM(constant @ self.tool_offset))

    def frame_position(self, q_sym, link_name: str) -> ca.SX:
        """World position of ``link_name``'s origin as a 3-vector expression of ``q_sym``."""
        return self.frame_pose(q_sym, link_name)[:3, 3]

    def _check_q(self, q_sym) -> ca.SX:
        if not isinstance(q_sym, ca.SX) or q_sym.shape != (self.n_joints, 1):
            shape = getattr(q_sym, "shape", type(q_sym).__name__)
            raise KinematicsError(
                f"{self.source}: q_sym must be a casadi.SX column of {self.n_joints} joints "
                f"({', '.join(self.joint_names)}), got {shape}")
        return q_sym


def _parse_joint(element: ET.Element, source: str) -> Joint:
    name = element.get("name")
    kind = element.get("type")
    if kind not in SUPPORTED_TYPES:
        raise KinematicsError(f"{source}: joint {name!r} has type {kind!r}; supported: {', '.join(SUPPORTED_TYPES)}")
    if element.find("mimic") is not None:
        raise KinematicsError(f"{source}: joint {name!r} is a mimic joint, which is not supported")
    origin = element.find("origin")
    xyz = _floats(origin, "xyz", name, source)
    rpy = _floats(origin, "rpy", name, source)
    axis = _floats(element.find("axis"), "xyz", name, source, default=(1.0, 0.0, 0.0))
    norm = float(np.linalg.norm(axis))
    if kind in MOVABLE_TYPES and not norm > 0.0:
        raise KinematicsError(f"{source}: joint {name!r} has a zero axis")
    lower, upper, velocity = -math.inf, math.inf, math.inf
    limit = element.find("limit")
    if kind in ("revolute", "prismatic"):
        # The URDF spec requires <limit> here; without it the joint range is unknown.
        if limit is None:
            raise KinematicsError(f"{source}: {kind} joint {name!r} has no <limit>")
        lower = _float(limit, "lower", name, source, 0.0)
        upper = _float(limit, "upper", name, source, 0.0)
    if limit is not None:
        velocity = _float(limit, "velocity", name, source, math.inf)
    return Joint(name=name, type=kind, child=_required(element, "child", source).get("link"),
                 origin=_homogeneous_np(_rpy_matrix(rpy), xyz), axis=axis / norm if norm > 0.0 else axis,
                 lower=lower, upper=upper, velocity=velocity)


def _required(element: ET.Element, tag: str, source: str) -> ET.Element:
    found = element.find(tag)
    if found is None or found.get("link") is None:
        raise KinematicsError(f"{source}: joint {element.get('name')!r} has no <{tag} link=...>")
    return found


def _floats(element, attribute: str, joint: str, source: str, default=(0.0, 0.0, 0.0)) -> np.ndarray:
    text = None if element is None else element.get(attribute)
    if text is None:
        return np.array(default, dtype=float)
    try:
        values = np.array([float(v) for v in text.split()])
    except ValueError:
        values = np.zeros(0)
    if values.shape != (3,) or not np.isfinite(values).all():
        raise KinematicsError(f"{source}: joint {joint!r}: {attribute}={text!r} is not 3 finite numbers")
    return values


def _float(element: ET.Element, attribute: str, joint: str, source: str, default: float) -> float:
    text = element.get(attribute)
    if text is None:
        return default
    try:
        return float(text)
    except ValueError:
        raise KinematicsError(f"{source}: joint {joint!r}: {attribute}={text!r} is not a number") from None


def _rpy_matrix(rpy) -> np.ndarray:
    """URDF's fixed-axis roll-pitch-yaw: ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    (cr, cp, cy), (sr, sp, sy) = np.cos(rpy), np.sin(rpy)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _axis_angle(axis: np.ndarray, angle) -> ca.SX:
    """Rodrigues' rotation about the unit ``axis``; constant parts stay numeric."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return ca.DM.eye(3) + ca.sin(angle) * ca.DM(k) + (1.0 - ca.cos(angle)) * ca.DM(k @ k)


def _homogeneous(rotation, translation) -> ca.SX:
    return ca.vertcat(ca.horzcat(rotation, translation), ca.DM([[0.0, 0.0, 0.0, 1.0]]))


def _homogeneous_np(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def _transform(value, name: str, source: str) -> np.ndarray:
    if value is None:
        return np.eye(4)
    arr = np.asarray(value, dtype=float)
    if arr.shape != (4, 4) or not np.isfinite(arr).all() or not np.allclose(arr[3], (0.0, 0.0, 0.0, 1.0)):
        raise KinematicsError(f"{source}: {name} must be a finite 4x4 homogeneous transform, got shape {arr.shape}")
    return arr
