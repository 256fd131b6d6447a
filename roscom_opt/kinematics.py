"""Symbolic forward kinematics of a URDF's kinematic tree, in CasADi.

The PyPI ``pin`` wheel ships without ``pinocchio.casadi``, so the URDF is
parsed here with :mod:`xml.etree` and composed from CasADi expressions
(``docs/architecture.md`` items 10 and 13 say why neither pinocchio nor
adam-robotics does it). A :class:`UrdfTree` holds numbers only (joint
origins, axes, limits, mimic couplings); expressions are built when a frame
is asked for, which a caller does once, at set-up, before wrapping them in a
``casadi.Function``. :class:`UrdfChain` is the serial chain between two links
of the same file, with its own, shorter ``q``.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

import casadi as ca
import numpy as np

from .errors import KinematicsError

MOVABLE_TYPES = ("revolute", "continuous", "prismatic")
SUPPORTED_TYPES = MOVABLE_TYPES + ("fixed",)
TOOL_FRAME = "tool"
# Why each joint type URDF (or PyBullet's dialect) knows is refused, for the error message.
REFUSED_TYPES = {
    "floating": "its pose is six free coordinates, not a joint angle; load the tree below it "
                "(root_link=its child) and give the child's pose as base_transform",
    "planar": "its pose is a position and a heading in a plane, not one joint angle",
    "spherical": "its configuration is a rotation, which three angles cover only with a singularity "
                 "and whose velocity is not their rate",
}


@dataclass(frozen=True)
class Mimic:
    """A joint whose angle is ``multiplier * q[joint] + offset``, ``joint`` being one that ``q`` holds."""

    joint: str
    multiplier: float
    offset: float


@dataclass(frozen=True)
class Joint:
    """One URDF joint: ``T_parent_child(q) = origin @ motion(angle)``."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray  # 4x4, parent link frame -> joint frame at q = 0
    axis: np.ndarray  # unit 3-vector in the joint frame
    lower: float
    upper: float
    velocity: float
    effort: float
    mimic: Mimic | None = None

    @property
    def is_movable(self) -> bool:
        return self.type in MOVABLE_TYPES

    @property
    def is_coordinate(self) -> bool:
        """Whether ``q`` holds this joint's angle (a movable joint that mimics none)."""
        return self.is_movable and self.mimic is None

    def motion(self, angle) -> ca.SX:
        """The joint's own motion as a 4x4 expression of its angle (or displacement)."""
        if self.type == "prismatic":
            return _homogeneous(ca.SX.eye(3), ca.DM(self.axis) * angle)
        return _homogeneous(_axis_angle(self.axis, angle), ca.SX.zeros(3, 1))


class UrdfTree:
    """Every link below ``root_link`` of a URDF, as CasADi expressions of one ``q``.

    ``q`` holds the movable joints (revolute, continuous, prismatic) that mimic
    no other, in ``joint_names`` order: depth first from the root, children in
    the file's order, which is the order PyBullet numbers them. Fixed joints
    contribute their origin; a mimic joint turns by ``multiplier * q[i] + offset``
    of the joint it mimics. ``base_transform`` places ``root_link`` in the world:
    a 4x4 array for a fixed base, or a 4x4 ``casadi.SX`` of measured parameters
    (:func:`pose_from_position_quaternion`) for a floating base whose pose the
    controller reads but does not command. Poses are world poses.
    """

    def __init__(self, joints: tuple[Joint, ...], coordinates: tuple[Joint, ...], root_link: str, source: str,
                 base_transform=None):
        self.joints = joints
        self.root_link = root_link
        self.source = source
        self.base_transform = _base_transform(base_transform, source)
        self.link_names = (root_link,) + tuple(j.child for j in joints)
        self._parent_joint = {j.child: j for j in joints}
        self.joint_names = tuple(j.name for j in coordinates)
        self._index = {name: i for i, name in enumerate(self.joint_names)}
        for joint in joints:
            if joint.mimic is not None and joint.mimic.joint not in self._index:
                raise KinematicsError(f"{source}: joint {joint.name!r} mimics joint {joint.mimic.joint!r}, "
                                      f"which is not below root_link {root_link!r}")
        self.position_limits = (np.array([j.lower for j in coordinates]), np.array([j.upper for j in coordinates]))
        self.velocity_limits = np.array([j.velocity for j in coordinates])
        self.effort_limits = np.array([j.effort for j in coordinates])

    @classmethod
    def from_urdf(cls, path, root_link: str | None = None, *, base_transform=None) -> UrdfTree:
        """Parse the file at ``path`` and keep the tree below ``root_link`` (default: the URDF's root)."""
        return cls.from_urdf_string(_read(path), root_link, source=str(path), base_transform=base_transform)

    @classmethod
    def from_urdf_string(cls, text: str, root_link: str | None = None, *, source: str = "<urdf string>",
                         base_transform=None) -> UrdfTree:
        """As :meth:`from_urdf`, from the XML text; ``source`` names it in error messages."""
        urdf = _UrdfFile(text, source)
        root_link = urdf.root_link() if root_link is None else urdf.check_link(root_link, "root_link")
        joints = tuple(urdf.joint(element) for element in urdf.subtree(root_link))
        return cls(joints, tuple(j for j in joints if j.is_coordinate), root_link, source, base_transform)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def frame_poses(self, q_sym, links) -> dict[str, ca.SX]:
        """World poses of ``links`` as 4x4 expressions of ``q_sym``, sharing the links they have in common."""
        q_sym = self._check_q(q_sym)
        links = tuple(links)
        for link in links:
            self._check_link(link)
        needed = set()
        for link in links:
            while link not in needed and link != self.root_link:
                needed.add(link)
                link = self._parent_joint[link].parent
        # A pose is held as (symbolic factor or None, numeric factor): constant transforms (the base,
        # origins, fixed joints) are multiplied in numpy and enter the graph once per movable joint.
        base = self.base_transform
        factors = {self.root_link: (base, np.eye(4)) if isinstance(base, ca.SX) else (None, base)}
        for joint in self.joints:
            if joint.child not in needed:
                continue
            symbolic, constant = factors[joint.parent]
            constant = constant @ joint.origin
            if joint.is_movable:
                step = ca.mtimes(ca.DM(constant), joint.motion(self._angle(q_sym, joint)))
                symbolic, constant = (step if symbolic is None else ca.mtimes(symbolic, step)), np.eye(4)
            factors[joint.child] = (symbolic, constant)
        return {link: ca.SX(factors[link][1]) if factors[link][0] is None
                else ca.mtimes(factors[link][0], ca.DM(factors[link][1])) for link in links}

    def frame_pose(self, q_sym, link_name: str) -> ca.SX:
        """World pose of ``link_name`` as a 4x4 homogeneous expression of ``q_sym``."""
        return self.frame_poses(q_sym, (link_name,))[link_name]

    def frame_position(self, q_sym, link_name: str, point=None) -> ca.SX:
        """World position of ``point`` (a 3-vector in ``link_name``'s frame; default its origin)."""
        return _point(self.frame_pose(q_sym, link_name), point, link_name, self.source)

    def frame_jacobian(self, q_sym, link_name: str, point=None) -> ca.SX:
        """The 6 x n geometric Jacobian of ``link_name`` at ``point``: ``[v; w] = J(q) dq``.

        ``v`` is the world velocity of the point (default the frame's origin), ``w`` the
        link's angular velocity in world axes (pinocchio's LOCAL_WORLD_ALIGNED); the base
        is taken as still.
        """
        chain = self._path(link_name)
        poses = self.frame_poses(q_sym, tuple(j.child for j in chain if j.is_movable) + (link_name,))
        position = _point(poses[link_name], point, link_name, self.source)
        jacobian = ca.SX.zeros(6, self.n_joints)
        for joint in chain:
            if not joint.is_movable:
                continue
            # The joint moves its child along or about the axis, which the motion leaves fixed:
            # in world axes it is the child's rotation applied to the axis.
            child = poses[joint.child]
            axis = ca.mtimes(child[:3, :3], ca.DM(joint.axis))
            column, gain, _ = self._drive(joint)
            if joint.type == "prismatic":
                jacobian[:3, column] += gain * axis
            else:
                jacobian[:3, column] += gain * ca.cross(axis, position - child[:3, 3])
                jacobian[3:, column] += gain * axis
        return jacobian

    def _path(self, link_name: str) -> list[Joint]:
        """The joints from the root to ``link_name``, root first."""
        self._check_link(link_name)
        path = []
        while link_name != self.root_link:
            path.append(self._parent_joint[link_name])
            link_name = path[-1].parent
        return path[::-1]

    def _drive(self, joint: Joint) -> tuple[int, float, float]:
        """The index in ``q`` that moves ``joint``: its angle is ``gain * q[index] + offset``."""
        if joint.mimic is None:
            return self._index[joint.name], 1.0, 0.0
        return self._index[joint.mimic.joint], joint.mimic.multiplier, joint.mimic.offset

    def _angle(self, q_sym: ca.SX, joint: Joint):
        index, gain, offset = self._drive(joint)
        return q_sym[index] if joint.mimic is None else gain * q_sym[index] + offset

    def _check_link(self, link_name: str) -> None:
        if link_name not in self._parent_joint and link_name != self.root_link:
            raise KinematicsError(f"{self.source}: link {link_name!r} is not below {self.root_link!r}; "
                                  f"links are {', '.join(self.link_names)}")

    def _check_q(self, q_sym) -> ca.SX:
        if not isinstance(q_sym, ca.SX) or q_sym.shape != (self.n_joints, 1):
            shape = getattr(q_sym, "shape", type(q_sym).__name__)
            raise KinematicsError(
                f"{self.source}: q_sym must be a casadi.SX column of {self.n_joints} joints "
                f"({', '.join(self.joint_names)}), got {shape}")
        return q_sym


class UrdfChain:
    """The serial chain of a URDF from ``base_link`` to ``tip_link``: a :class:`UrdfTree` of one branch.

    ``q`` holds the chain's movable joints in chain order from the base, and any
    joint one of them mimics where it is first needed; fixed joints contribute
    their origin only. Every link on the chain is a frame, and so is ``tool_name``
    when a ``tool_offset`` (a 4x4 transform from ``tip_link``) is given.
    ``base_transform`` places ``base_link`` in the world; poses are world poses.
    Joints off the chain are not read, so any type may appear there.
    """

    def __init__(self, tree: UrdfTree, tool_offset=None, tool_name: str = TOOL_FRAME):
        self.tree = tree
        self.source = tree.source
        self.tool_offset = None if tool_offset is None else _transform(tool_offset, "tool_offset", self.source)
        self.tool_name = tool_name
        if self.tool_offset is not None and tool_name in tree.link_names:
            raise KinematicsError(f"{self.source}: tool_name {tool_name!r} is already a link on the chain")

    @classmethod
    def from_urdf(cls, path, base_link: str, tip_link: str, *, base_transform=None,
                  tool_offset=None, tool_name: str = TOOL_FRAME) -> UrdfChain:
        """Parse the file at ``path`` and keep the chain ``base_link`` -> ``tip_link``."""
        return cls.from_urdf_string(_read(path), base_link, tip_link, source=str(path), base_transform=base_transform,
                                    tool_offset=tool_offset, tool_name=tool_name)

    @classmethod
    def from_urdf_string(cls, text: str, base_link: str, tip_link: str, *, source: str = "<urdf string>",
                         base_transform=None, tool_offset=None, tool_name: str = TOOL_FRAME) -> UrdfChain:
        """As :meth:`from_urdf`, from the XML text; ``source`` names it in error messages."""
        urdf = _UrdfFile(text, source)
        urdf.check_link(base_link, "base_link")
        urdf.check_link(tip_link, "tip_link")
        joints = tuple(urdf.joint(element) for element in urdf.path(base_link, tip_link))
        coordinates = {}
        for joint in joints:
            driver = joint if joint.mimic is None else urdf.joint(urdf.joint_element(joint.mimic.joint))
            if driver.is_coordinate:
                coordinates.setdefault(driver.name, driver)
        tree = UrdfTree(joints, tuple(coordinates.values()), base_link, source, base_transform)
        return cls(tree, tool_offset, tool_name)

    base_link = property(lambda self: self.tree.root_link)
    base_transform = property(lambda self: self.tree.base_transform)
    joints = property(lambda self: self.tree.joints)
    link_names = property(lambda self: self.tree.link_names)
    joint_names = property(lambda self: self.tree.joint_names)
    n_joints = property(lambda self: self.tree.n_joints)
    position_limits = property(lambda self: self.tree.position_limits)
    velocity_limits = property(lambda self: self.tree.velocity_limits)
    effort_limits = property(lambda self: self.tree.effort_limits)

    @property
    def frame_names(self) -> tuple[str, ...]:
        return self.link_names + ((self.tool_name,) if self.tool_offset is not None else ())

    def frame_pose(self, q_sym, link_name: str) -> ca.SX:
        """World pose of ``link_name`` as a 4x4 homogeneous expression of ``q_sym``."""
        if link_name not in self.frame_names:
            raise KinematicsError(
                f"{self.source}: link {link_name!r} is not on the chain {self.base_link!r} -> "
                f"{self.link_names[-1]!r}; frames are {', '.join(self.frame_names)}")
        if link_name != self.tool_name or self.tool_offset is None:
            return self.tree.frame_pose(q_sym, link_name)
        return ca.mtimes(self.tree.frame_pose(q_sym, self.link_names[-1]), ca.DM(self.tool_offset))

    def frame_position(self, q_sym, link_name: str, point=None) -> ca.SX:
        """World position of ``point`` (a 3-vector in ``link_name``'s frame; default its origin)."""
        return _point(self.frame_pose(q_sym, link_name), point, link_name, self.source)


def pose_from_position_quaternion(position, quaternion) -> ca.SX:
    """A 4x4 pose from a position and a unit quaternion ``(x, y, z, w)``, PyBullet's order.

    For a floating base: with ``p`` the measured base pose, ``base_transform =
    pose_from_position_quaternion(p[:3], p[3:7])`` makes every frame an expression of
    ``q`` and ``p``. The quaternion is normalised here, so an estimate slightly off
    the unit sphere still gives a rotation.
    """
    position, quaternion = ca.SX(position), ca.SX(quaternion)
    if position.shape != (3, 1) or quaternion.shape != (4, 1):
        raise KinematicsError(f"pose_from_position_quaternion: position must be 3 and quaternion 4 entries, "
                              f"got {position.shape} and {quaternion.shape}")
    x, y, z, w = ca.vertsplit(quaternion / ca.norm_2(quaternion))
    rotation = ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        ca.horzcat(2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        ca.horzcat(2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)))
    return _homogeneous(rotation, position)


class _UrdfFile:
    """A URDF's links and top-level joints; each joint is checked only when it is read."""

    def __init__(self, text: str, source: str):
        self.source = source
        try:
            # Some exporters pad the file with a C string's terminator (pybullet_data's humanoid).
            root = ET.fromstring(text.rstrip("\x00"))
        except ET.ParseError as exc:
            raise KinematicsError(f"{source}: not well-formed XML: {exc}") from exc
        if root.tag != "robot":
            raise KinematicsError(f"{source}: root element is <{root.tag}>, not <robot>")
        self.links = [link.get("name") for link in root.findall("link")]
        # Only <robot>'s own children: <transmission> and <gazebo> blocks hold <joint> elements too.
        self.elements = root.findall("joint")
        self.by_name, self.by_child, self.children = {}, {}, {link: [] for link in self.links}
        for element in self.elements:
            name = element.get("name")
            child, parent = self._link(element, "child"), self._link(element, "parent")
            for role, link in (("child", child), ("parent", parent)):
                if link not in self.children:
                    raise KinematicsError(f"{source}: joint {name!r} has {role} link {link!r}, which is not a link")
            if child in self.by_child:
                raise KinematicsError(f"{source}: link {child!r} is the child of joints "
                                      f"{self.by_child[child].get('name')!r} and {name!r}; a URDF is a tree")
            self.by_name[name] = self.by_child[child] = element
            self.children[parent].append(element)

    def check_link(self, link: str, role: str) -> str:
        if link not in self.children:
            raise KinematicsError(f"{self.source}: {role} {link!r} is not a link of this URDF")
        return link

    def root_link(self) -> str:
        roots = [link for link in self.links if link not in self.by_child]
        if len(roots) != 1:
            raise KinematicsError(f"{self.source}: the URDF has {len(roots)} root links ({', '.join(roots)}), "
                                  "not one; pass root_link")
        return roots[0]

    def subtree(self, root: str) -> list[ET.Element]:
        """The joints below ``root``, depth first, children in the file's order."""
        found, todo = [], list(reversed(self.children[root]))
        while todo:
            element = todo.pop()
            found.append(element)
            todo.extend(reversed(self.children[self._link(element, "child")]))
        return found

    def path(self, base: str, tip: str) -> list[ET.Element]:
        """The joints from ``base`` down to ``tip``, base first."""
        found, link = [], tip
        while link != base:
            if link not in self.by_child:
                raise KinematicsError(f"{self.source}: tip_link {tip!r} does not descend from base_link {base!r}")
            found.append(self.by_child[link])
            link = self._link(found[-1], "parent")
        return found[::-1]

    def joint_element(self, name: str) -> ET.Element:
        return self.by_name[name]

    def joint(self, element: ET.Element) -> Joint:
        """The joint ``element`` describes, a mimic resolved to the joint ``q`` holds."""
        joint = _parse_joint(element, self._link(element, "parent"), self._link(element, "child"), self.source)
        seen = [joint.name]
        mimic = joint.mimic
        while mimic is not None:
            if mimic.joint not in self.by_name:
                raise KinematicsError(f"{self.source}: joint {joint.name!r} mimics joint {mimic.joint!r}, "
                                      "which is not a joint of this URDF")
            if mimic.joint in seen:
                raise KinematicsError(f"{self.source}: joint {joint.name!r}: mimic joints form a cycle "
                                      f"({' -> '.join(seen + [mimic.joint])})")
            seen.append(mimic.joint)
            leader = self.by_name[mimic.joint]
            leader = _parse_joint(leader, self._link(leader, "parent"), self._link(leader, "child"), self.source)
            if not leader.is_movable:
                raise KinematicsError(f"{self.source}: joint {joint.name!r} mimics joint {leader.name!r}, "
                                      f"which is {leader.type}")
            if leader.mimic is None:
                break
            mimic = Mimic(leader.mimic.joint, mimic.multiplier * leader.mimic.multiplier,
                          mimic.multiplier * leader.mimic.offset + mimic.offset)
        if mimic is None:
            return joint
        return replace(joint, mimic=mimic)

    def _link(self, element: ET.Element, tag: str) -> str:
        found = element.find(tag)
        if found is None or found.get("link") is None:
            raise KinematicsError(f"{self.source}: joint {element.get('name')!r} has no <{tag} link=...>")
        return found.get("link")


def _parse_joint(element: ET.Element, parent: str, child: str, source: str) -> Joint:
    name = element.get("name")
    kind = element.get("type")
    if kind in REFUSED_TYPES:
        raise KinematicsError(f"{source}: joint {name!r} has type {kind!r}, which is not supported: "
                              f"{REFUSED_TYPES[kind]}")
    if kind not in SUPPORTED_TYPES:
        raise KinematicsError(f"{source}: joint {name!r} has type {kind!r}; supported: {', '.join(SUPPORTED_TYPES)}")
    origin = element.find("origin")
    xyz = _floats(origin, "xyz", name, source)
    rpy = _floats(origin, "rpy", name, source)
    axis = _floats(element.find("axis"), "xyz", name, source, default=(1.0, 0.0, 0.0))
    norm = float(np.linalg.norm(axis))
    if kind in MOVABLE_TYPES and not norm > 0.0:
        raise KinematicsError(f"{source}: joint {name!r} has a zero axis")
    lower, upper, velocity, effort = -math.inf, math.inf, math.inf, math.inf
    limit = element.find("limit")
    if kind in ("revolute", "prismatic"):
        # The URDF spec requires <limit> here; without it the joint range is unknown.
        if limit is None:
            raise KinematicsError(f"{source}: {kind} joint {name!r} has no <limit>")
        lower = _float(limit, "lower", name, source, 0.0)
        upper = _float(limit, "upper", name, source, 0.0)
    if limit is not None:
        velocity = _float(limit, "velocity", name, source, math.inf)
        effort = _float(limit, "effort", name, source, math.inf)
    mimic = element.find("mimic")
    if mimic is not None:
        if kind not in MOVABLE_TYPES:
            raise KinematicsError(f"{source}: joint {name!r} is {kind} and cannot mimic another")
        if mimic.get("joint") is None:
            raise KinematicsError(f"{source}: joint {name!r} has a <mimic> without joint=...")
        mimic = Mimic(mimic.get("joint"), _float(mimic, "multiplier", name, source, 1.0),
                      _float(mimic, "offset", name, source, 0.0))
    return Joint(name=name, type=kind, parent=parent, child=child,
                 origin=_homogeneous_np(_rpy_matrix(rpy), xyz), axis=axis / norm if norm > 0.0 else axis,
                 lower=lower, upper=upper, velocity=velocity, effort=effort, mimic=mimic)


def _read(path) -> str:
    try:
        return Path(path).read_text()
    except OSError as exc:
        raise KinematicsError(f"cannot read URDF {str(path)!r}: {exc.strerror or exc}") from exc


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


def _point(pose: ca.SX, point, link_name: str, source: str) -> ca.SX:
    if point is None:
        return pose[:3, 3]
    point = np.asarray(point, dtype=float)
    if point.shape != (3,) or not np.isfinite(point).all():
        raise KinematicsError(f"{source}: point on {link_name!r} must be 3 finite numbers, got {point.tolist()}")
    return ca.mtimes(pose[:3, :3], ca.DM(point)) + pose[:3, 3]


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


def _base_transform(value, source: str):
    """A numeric 4x4 (fixed base) or a 4x4 ``casadi.SX`` of the caller's parameters (floating base)."""
    if isinstance(value, ca.SX):
        if value.shape != (4, 4):
            raise KinematicsError(f"{source}: base_transform must be a 4x4 homogeneous transform, "
                                  f"got a casadi.SX of shape {value.shape}")
        return value
    if isinstance(value, ca.MX):
        raise KinematicsError(f"{source}: base_transform must be numeric or a casadi.SX, not a casadi.MX")
    return _transform(value, "base_transform", source)


def _transform(value, name: str, source: str) -> np.ndarray:
    if value is None:
        return np.eye(4)
    arr = np.asarray(value, dtype=float)
    if arr.shape != (4, 4) or not np.isfinite(arr).all() or not np.allclose(arr[3], (0.0, 0.0, 0.0, 1.0)):
        raise KinematicsError(f"{source}: {name} must be a finite 4x4 homogeneous transform, got shape {arr.shape}")
    return arr
