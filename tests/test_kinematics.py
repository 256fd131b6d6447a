"""UrdfTree and UrdfChain: CasADi forward kinematics against pinocchio and PyBullet, Jacobians, errors."""
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pybullet
import pybullet_data
import pytest
from pybullet_utils.bullet_client import BulletClient

from roscom_opt.kinematics import KinematicsError, UrdfChain, UrdfTree, pose_from_position_quaternion
from roscom_envs.air_hockey import arm_with_mallet_urdf, models_dir

DATA = Path(pybullet_data.getDataPath())
IIWA = DATA / "kuka_iiwa" / "model.urdf"
MINITAUR = DATA / "quadruped" / "minitaur.urdf"
MINITAUR_20 = DATA / "quadruped" / "minitaur_rainbow_dash_v1.urdf"  # 16 continuous + 4 prismatic joints
XARM = DATA / "xarm" / "xarm6_with_gripper.urdf"  # ROS <transmission> blocks, five mimic joints
# pinocchio computes in double precision and agrees to 1e-15; PyBullet's link states are single
# precision (7e-8 m off on the iiwa at q = 0 already), so it is held to 1e-6.
PIN_TOL, BULLET_TOL = 1e-10, 1e-6
BASE, TIP = "lbr_iiwa_link_0", "lbr_iiwa_link_7"
LINKS = ("lbr_iiwa_link_2", "lbr_iiwa_link_4", "lbr_iiwa_link_6", "lbr_iiwa_link_7")
N_CONFIGS = 20

# Every supported joint type, non-trivial origins, and an axis to normalise (as pinocchio does;
# PyBullet does not, so it gets AXIS_NORMALISED).
INERTIAL = '<inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>'
MIXED_URDF = f"""<robot name="mixed">
  <link name="base"/>
  <joint name="slide" type="prismatic">
    <parent link="base"/><child link="carriage"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.3 -0.5 1.1"/><axis xyz="1 2 2"/>
    <limit lower="-0.5" upper="0.7" velocity="1.5" effort="10"/>
  </joint>
  <link name="carriage">{INERTIAL}</link>
  <joint name="spin" type="continuous">
    <parent link="carriage"/><child link="rotor"/>
    <origin xyz="0 0.25 0" rpy="-1.2 0.4 0.2"/><axis xyz="0 1 0"/>
    <limit velocity="4" effort="10"/>
  </joint>
  <link name="rotor">{INERTIAL}</link>
  <joint name="bracket" type="fixed">
    <parent link="rotor"/><child link="arm"/>
    <origin xyz="0.05 0 0.4" rpy="0 1.5707963 0"/>
  </joint>
  <link name="arm">{INERTIAL}</link>
  <joint name="hinge" type="revolute">
    <parent link="arm"/><child link="hand"/>
    <origin xyz="0.3 0.1 -0.1" rpy="2.0 0 -0.7"/><axis xyz="0 0 -1"/>
    <limit lower="-1" upper="2" velocity="3" effort="10"/>
  </joint>
  <link name="hand">{INERTIAL}</link>
</robot>"""
AXIS_NORMALISED = ('xyz="1 2 2"', 'xyz="0.3333333333333333 0.6666666666666666 0.6666666666666666"')
MIXED_LINKS = ("carriage", "rotor", "arm", "hand")


def pose_function(chain: UrdfChain, link: str) -> ca.Function:
    q = ca.SX.sym("q", chain.n_joints)
    return ca.Function("pose", [q], [chain.frame_pose(q, link)])


def random_configs(chain: UrdfChain, seed: int = 0) -> np.ndarray:
    lower, upper = chain.position_limits
    lower, upper = np.maximum(lower, -np.pi), np.minimum(upper, np.pi)
    return np.random.default_rng(seed).uniform(lower, upper, size=(N_CONFIGS, chain.n_joints))


def pinocchio_placements(model: pin.Model, q: np.ndarray, links) -> list[np.ndarray]:
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    return [data.oMf[model.getFrameId(link)].homogeneous for link in links]


def bullet_link_poses(client: BulletClient, body: int, q: np.ndarray, links: dict[str, int]) -> dict[str, np.ndarray]:
    for j, qj in enumerate(q):
        client.resetJointState(body, j, qj)
    poses = {}
    for name, index in links.items():
        state = client.getLinkState(body, index, computeForwardKinematics=True)
        # worldLinkFrame*, not linkWorld*: the latter is the link's inertial frame.
        pose = np.eye(4)
        pose[:3, :3] = np.reshape(client.getMatrixFromQuaternion(state[5]), (3, 3))
        pose[:3, 3] = state[4]
        poses[name] = pose
    return poses


def link_indices(client: BulletClient, body: int) -> dict[str, int]:
    return {client.getJointInfo(body, j)[12].decode(): j for j in range(client.getNumJoints(body))}


@pytest.fixture(scope="module")
def iiwa() -> UrdfChain:
    return UrdfChain.from_urdf(IIWA, BASE, TIP)


@pytest.fixture(scope="module")
def bullet():
    client = BulletClient(pybullet.DIRECT)
    yield client
    client.disconnect()


# -- parsing -------------------------------------------------------------------

def test_iiwa_chain_reads_joints_and_limits(iiwa):
    assert iiwa.n_joints == 7
    assert iiwa.joint_names == tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
    lower, upper = iiwa.position_limits
    np.testing.assert_allclose(upper[:2], [2.96705972839, 2.09439510239])
    np.testing.assert_allclose(lower, -upper)
    np.testing.assert_allclose(iiwa.velocity_limits, 10.0)
    assert iiwa.link_names == (BASE,) + tuple(f"lbr_iiwa_link_{i}" for i in range(1, 8))


def test_mixed_chain_counts_only_movable_joints():
    chain = UrdfChain.from_urdf_string(MIXED_URDF, "base", "hand")
    assert chain.joint_names == ("slide", "spin", "hinge")
    lower, upper = chain.position_limits
    np.testing.assert_array_equal(lower, [-0.5, -np.inf, -1.0])
    np.testing.assert_array_equal(upper, [0.7, np.inf, 2.0])
    np.testing.assert_array_equal(chain.velocity_limits, [1.5, 4.0, 3.0])


# -- forward kinematics against pinocchio and PyBullet -------------------------

def test_iiwa_poses_match_pinocchio(iiwa):
    model = pin.buildModelFromUrdf(str(IIWA))
    functions = [pose_function(iiwa, link) for link in LINKS]
    for q in random_configs(iiwa):
        for f, expected in zip(functions, pinocchio_placements(model, q, LINKS)):
            np.testing.assert_allclose(np.array(f(q)), expected, atol=PIN_TOL)


def test_iiwa_poses_match_pybullet_with_a_placed_base(bullet):
    base = np.eye(4)
    base[:3, :3] = np.reshape(bullet.getMatrixFromQuaternion(bullet.getQuaternionFromEuler((0.1, -0.2, 0.7))), (3, 3))
    base[:3, 3] = (-1.2, 0.3, 0.05)
    chain = UrdfChain.from_urdf(IIWA, BASE, TIP, base_transform=base)
    body = bullet.loadURDF(str(IIWA), basePosition=base[:3, 3],
                           baseOrientation=bullet.getQuaternionFromEuler((0.1, -0.2, 0.7)), useFixedBase=True)
    indices = {name: i for name, i in link_indices(bullet, body).items() if name in LINKS}
    functions = {link: pose_function(chain, link) for link in LINKS}
    for q in random_configs(chain, seed=1):
        for link, expected in bullet_link_poses(bullet, body, q, indices).items():
            np.testing.assert_allclose(np.array(functions[link](q)), expected, atol=BULLET_TOL)


def test_mixed_joint_types_match_pinocchio():
    chain = UrdfChain.from_urdf_string(MIXED_URDF, "base", "hand")
    model = pin.buildModelFromXML(MIXED_URDF)
    functions = [pose_function(chain, link) for link in MIXED_LINKS]
    for q in random_configs(chain, seed=2):
        q_pin = np.array([q[0], np.cos(q[1]), np.sin(q[1]), q[2]])  # a continuous joint is (cos, sin) there
        for f, expected in zip(functions, pinocchio_placements(model, q_pin, MIXED_LINKS)):
            np.testing.assert_allclose(np.array(f(q)), expected, atol=PIN_TOL)


def test_mixed_joint_types_match_pybullet(bullet, tmp_path):
    chain = UrdfChain.from_urdf_string(MIXED_URDF, "base", "hand")
    path = tmp_path / "mixed.urdf"
    path.write_text(MIXED_URDF.replace(*AXIS_NORMALISED))
    body = bullet.loadURDF(str(path), useFixedBase=True)
    indices = {name: i for name, i in link_indices(bullet, body).items() if name in MIXED_LINKS}
    movable = [j for j in range(bullet.getNumJoints(body)) if bullet.getJointInfo(body, j)[2] != pybullet.JOINT_FIXED]
    functions = {link: pose_function(chain, link) for link in indices}
    for q in random_configs(chain, seed=2):
        for j, qj in zip(movable, q):
            bullet.resetJointState(body, j, qj)
        for link, index in indices.items():
            state = bullet.getLinkState(body, index, computeForwardKinematics=True)
            np.testing.assert_allclose(np.array(functions[link](q))[:3, 3], state[4], atol=BULLET_TOL)


def test_mallet_tip_matches_pinocchio_and_pybullet(bullet, tmp_path):
    """The mallet point as the air-hockey task builds it: arm and mallet merged into one URDF."""
    text = arm_with_mallet_urdf(IIWA, models_dir() / "mallet.urdf")
    merged = UrdfChain.from_urdf_string(text, BASE, "mallet_tip")
    assert merged.joint_names == UrdfChain.from_urdf(IIWA, BASE, TIP).joint_names
    # The same point through a tool offset read from mallet.urdf alone.
    mount = UrdfChain.from_urdf(models_dir() / "mallet.urdf", "mallet_mount", "mallet_tip")
    offset = np.array(ca.evalf(mount.frame_pose(ca.SX.sym("q", 0), "mallet_tip")))
    tooled = UrdfChain.from_urdf(IIWA, BASE, TIP, tool_offset=offset, tool_name="mallet")

    model = pin.buildModelFromXML(text)
    path = tmp_path / "iiwa_mallet.urdf"
    path.write_text(text)
    body = bullet.loadURDF(str(path), useFixedBase=True)
    tip_index = {"mallet_tip": link_indices(bullet, body)["mallet_tip"]}
    f_merged, f_tooled = pose_function(merged, "mallet_tip"), pose_function(tooled, "mallet")
    for q in random_configs(merged, seed=3):
        (expected,) = pinocchio_placements(model, q, ["mallet_tip"])
        np.testing.assert_allclose(np.array(f_merged(q)), expected, atol=PIN_TOL)
        np.testing.assert_allclose(np.array(f_tooled(q)), expected, atol=PIN_TOL)
        np.testing.assert_allclose(bullet_link_poses(bullet, body, q, tip_index)["mallet_tip"], expected, atol=BULLET_TOL)


def test_base_frame_is_the_base_transform():
    base = np.eye(4)
    base[:3, 3] = (0.5, -0.25, 1.0)
    chain = UrdfChain.from_urdf(IIWA, BASE, BASE, base_transform=base)
    assert chain.n_joints == 0
    np.testing.assert_array_equal(np.array(ca.evalf(chain.frame_pose(ca.SX.sym("q", 0), BASE))), base)


def test_frame_position_is_the_pose_translation(iiwa):
    q_sym = ca.SX.sym("q", 7)
    f = ca.Function("f", [q_sym], [iiwa.frame_position(q_sym, TIP) - iiwa.frame_pose(q_sym, TIP)[:3, 3]])
    assert np.abs(np.array(f(random_configs(iiwa)[0]))).max() == 0.0


# -- Jacobian ---------------------------------------------------------------------

def test_casadi_jacobian_matches_central_differences(iiwa):
    text = arm_with_mallet_urdf(IIWA, models_dir() / "mallet.urdf")
    chain = UrdfChain.from_urdf_string(text, BASE, "mallet_tip")
    q_sym = ca.SX.sym("q", 7)
    pose = chain.frame_pose(q_sym, "mallet_tip")
    point = ca.vertcat(pose[:3, 3], pose[:3, 2])  # position and the disk's axis
    f = ca.Function("f", [q_sym], [point, ca.jacobian(point, q_sym)])
    h = 1e-6
    for q in random_configs(chain, seed=4)[:5]:
        jac = np.array(f(q)[1])
        numeric = np.column_stack([
            (np.array(f(q + h * e)[0]) - np.array(f(q - h * e)[0])).ravel() / (2 * h) for e in np.eye(7)])
        np.testing.assert_allclose(jac, numeric, atol=1e-8)
        assert np.abs(jac).max() > 0.1


# -- bad input ----------------------------------------------------------------------

def test_missing_file_names_the_path(tmp_path):
    missing = tmp_path / "nope.urdf"
    with pytest.raises(KinematicsError, match="nope.urdf"):
        UrdfChain.from_urdf(missing, BASE, TIP)


def test_error_is_a_value_error():
    assert issubclass(KinematicsError, ValueError)


@pytest.mark.parametrize("base, tip, message", [
    ("lbr_iiwa_link_0", "gripper", "tip_link 'gripper' is not a link"),
    ("pedestal", "lbr_iiwa_link_7", "base_link 'pedestal' is not a link"),
    ("lbr_iiwa_link_4", "lbr_iiwa_link_2", "'lbr_iiwa_link_2' does not descend from base_link 'lbr_iiwa_link_4'"),
])
def test_unknown_or_unchained_links_are_named(base, tip, message):
    with pytest.raises(KinematicsError, match=message) as err:
        UrdfChain.from_urdf(IIWA, base, tip)
    assert "model.urdf" in str(err.value)


def test_frame_off_the_chain_is_named():
    chain = UrdfChain.from_urdf(IIWA, BASE, "lbr_iiwa_link_4")
    with pytest.raises(KinematicsError, match="link 'lbr_iiwa_link_6' is not on the chain"):
        chain.frame_pose(ca.SX.sym("q", 4), "lbr_iiwa_link_6")


def test_unsupported_joint_type_is_named():
    floating = MIXED_URDF.replace("</robot>", '<joint name="free" type="floating"><parent link="hand"/>'
                                  '<child link="loose"/></joint><link name="loose"/></robot>')
    UrdfChain.from_urdf_string(floating, "base", "hand")  # off the chain: no matter
    with pytest.raises(KinematicsError, match="mixed.urdf: joint 'free' has type 'floating'"):
        UrdfChain.from_urdf_string(floating, "base", "loose", source="mixed.urdf")


def test_wrong_q_size_is_named(iiwa):
    with pytest.raises(KinematicsError, match="q_sym must be a casadi.SX column of 7 joints"):
        iiwa.frame_pose(ca.SX.sym("q", 6), TIP)


@pytest.mark.parametrize("text, message", [
    ("<robot><link name='a'>", "not well-formed"),
    ("<model/>", "not <robot>"),
    ("<robot><link name='a'/><link name='b'/><joint name='j' type='revolute'><parent link='a'/>"
     "<child link='b'/></joint></robot>", "revolute joint 'j' has no <limit>"),
    ("<robot><link name='a'/><link name='b'/><joint name='j' type='fixed'><parent link='a'/>"
     "<child link='b'/><origin xyz='0 0'/></joint></robot>", "xyz='0 0' is not 3 finite numbers"),
])
def test_malformed_urdf_is_named(text, message):
    with pytest.raises(KinematicsError, match=message) as err:
        UrdfChain.from_urdf_string(text, "a", "b", source="broken.urdf")
    assert "broken.urdf" in str(err.value)


def test_bad_tool_offset_is_named():
    with pytest.raises(KinematicsError, match="tool_offset must be a finite 4x4"):
        UrdfChain.from_urdf(IIWA, BASE, TIP, tool_offset=np.zeros(3))



def test_the_library_never_imports_pinocchio():
    """pin is a dev (test) dependency only: importing the library and its tasks must not load it."""
    code = "import sys, roscom_opt, roscom_envs.air_hockey; print('pinocchio' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_urdf_chain_is_exported_from_the_package():
    import roscom_opt

    assert roscom_opt.UrdfChain is UrdfChain and "UrdfChain" in roscom_opt.__all__


# -- trees: several tips on one q -------------------------------------------------

def joint_angles(tree: UrdfTree, q: np.ndarray) -> dict[str, float]:
    """Every movable joint's angle at ``q``, mimic joints included, computed from the file's couplings."""
    angles = {}
    for joint in tree.joints:
        if joint.is_movable:
            leader = joint.name if joint.mimic is None else joint.mimic.joint
            gain, offset = (1.0, 0.0) if joint.mimic is None else (joint.mimic.multiplier, joint.mimic.offset)
            angles[joint.name] = gain * q[tree.joint_names.index(leader)] + offset
    return angles


def pinocchio_q(model: pin.Model, angles: dict[str, float]) -> np.ndarray:
    """pinocchio's configuration for these angles (built without mimic, so every joint is its own)."""
    q = pin.neutral(model)
    for jid in range(1, model.njoints):
        joint, angle = model.joints[jid], angles[model.names[jid]]
        # A continuous joint is (cos, sin) there.
        q[joint.idx_q:joint.idx_q + joint.nq] = [angle] if joint.nq == 1 else [np.cos(angle), np.sin(angle)]
    return q


def tree_poses_function(tree: UrdfTree, links) -> ca.Function:
    q = ca.SX.sym("q", tree.n_joints)
    return ca.Function("poses", [q], list(tree.frame_poses(q, links).values()))


def set_bullet_angles(client: BulletClient, body: int, angles: dict[str, float]) -> None:
    for j in range(client.getNumJoints(body)):
        name = client.getJointInfo(body, j)[1].decode()
        if name in angles:
            client.resetJointState(body, j, angles[name])


@pytest.mark.parametrize("path, n_joints", [(MINITAUR, 16), (MINITAUR_20, 20), (XARM, 7)])
def test_tree_orders_q_as_pybullet_numbers_the_joints(bullet, path, n_joints):
    tree = UrdfTree.from_urdf(path)
    body = bullet.loadURDF(str(path), useFixedBase=True)
    infos = [bullet.getJointInfo(body, j) for j in range(bullet.getNumJoints(body))]
    assert tree.n_joints == n_joints
    assert tree.joint_names == tuple(i[1].decode() for i in infos if i[1].decode() in tree.joint_names)
    assert set(tree.link_names) == {i[12].decode() for i in infos} | {tree.root_link}


@pytest.mark.parametrize("path", [MINITAUR, MINITAUR_20, XARM])
def test_every_link_of_a_tree_matches_pinocchio_and_pybullet(bullet, path):
    tree = UrdfTree.from_urdf(path)
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    body = bullet.loadURDF(str(path), useFixedBase=True)
    indices = link_indices(bullet, body)
    f = tree_poses_function(tree, indices)
    for q in np.random.default_rng(5).uniform(-np.pi, np.pi, size=(N_CONFIGS, tree.n_joints)):
        angles = joint_angles(tree, q)
        pin.forwardKinematics(model, data, pinocchio_q(model, angles))
        pin.updateFramePlacements(model, data)
        set_bullet_angles(bullet, body, angles)
        expected_bullet = bullet_link_poses(bullet, body, [], indices)
        for link, pose in zip(indices, f(q)):
            pose = np.array(pose)
            np.testing.assert_allclose(pose, data.oMf[model.getFrameId(link, pin.BODY)].homogeneous, atol=PIN_TOL)
            np.testing.assert_allclose(pose, expected_bullet[link], atol=BULLET_TOL)


def test_minitaur_feet_in_one_call_equal_the_chains_stacked_by_hand():
    tree = UrdfTree.from_urdf(MINITAUR)
    feet = [link for link in tree.link_names if link.startswith("lower_leg")]
    assert len(feet) == 8
    q = ca.SX.sym("q", tree.n_joints)
    at_once = ca.Function("feet", [q], [ca.vertcat(*[tree.frame_position(q, foot, point=(0, 0, 0.1))
                                                      for foot in feet])])
    by_hand = []
    for foot in feet:
        chain = UrdfChain.from_urdf(MINITAUR, tree.root_link, foot)
        index = [tree.joint_names.index(name) for name in chain.joint_names]
        by_hand.append(chain.frame_position(q[index], foot, point=(0, 0, 0.1)))
    stacked = ca.Function("stacked", [q], [ca.vertcat(*by_hand)])
    for qv in np.random.default_rng(6).uniform(-np.pi, np.pi, size=(5, tree.n_joints)):
        np.testing.assert_allclose(np.array(at_once(qv)), np.array(stacked(qv)), atol=1e-14)


def test_tips_share_the_links_they_have_in_common():
    """The xarm's six fingers' poses share the arm's: one graph, not six copies of it."""
    tree = UrdfTree.from_urdf(XARM)
    fingers = [link for link in tree.link_names if "finger" in link or "knuckle" in link]
    q = ca.SX.sym("q", tree.n_joints)
    together = ca.Function("together", [q], list(tree.frame_poses(q, fingers).values()))
    apart = ca.Function("apart", [q], [tree.frame_pose(q, link) for link in fingers])
    assert len(fingers) == 6
    assert together.n_instructions() < 0.5 * apart.n_instructions()


def test_limits_of_a_tree():
    tree = UrdfTree.from_urdf(XARM)
    lower, upper = tree.position_limits
    assert tree.joint_names == tuple(f"joint{i}" for i in range(1, 7)) + ("drive_joint",)
    np.testing.assert_allclose(lower[[0, 6]], [-6.28318530718, 0.0])
    np.testing.assert_allclose(upper[[0, 6]], [6.28318530718, 0.85])
    np.testing.assert_allclose(tree.velocity_limits, [3.14] * 6 + [2.0])
    np.testing.assert_allclose(tree.effort_limits, [50.0, 50.0, 32.0, 32.0, 32.0, 20.0, 50.0])


def test_root_link_keeps_the_subtree_below_it():
    tree = UrdfTree.from_urdf(XARM, root_link="link6")
    assert tree.root_link == "link6" and "link5" not in tree.link_names
    assert tree.joint_names == ("drive_joint",)


# -- transmissions and mimic joints -------------------------------------------------

def test_joints_inside_transmissions_are_not_joints():
    chain = UrdfChain.from_urdf(XARM, "link_base", "link6")
    assert chain.joint_names == tuple(f"joint{i}" for i in range(1, 7))
    assert [j.name for j in chain.joints] == [f"joint{i}" for i in range(1, 7)]


def test_a_chain_through_a_mimic_joint_holds_the_joint_it_mimics(bullet):
    chain = UrdfChain.from_urdf(XARM, "link_base", "left_finger")
    assert chain.joint_names == tuple(f"joint{i}" for i in range(1, 7)) + ("drive_joint",)
    tree = UrdfTree.from_urdf(XARM, root_link="link_base")
    q = ca.SX.sym("q", 7)
    f = ca.Function("f", [q], [chain.frame_pose(q, "left_finger") - tree.frame_pose(q, "left_finger")])
    assert np.abs(np.array(f(np.linspace(-1.0, 1.0, 7)))).max() == 0.0


MIMIC_URDF = """<robot name="mimic">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="d"/>
  <joint name="lead" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0.1 0 0.2" rpy="0.2 0 0"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" velocity="1" effort="5"/>
  </joint>
  <joint name="follow" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0.3 0 0" rpy="0 0.4 0"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" velocity="1" effort="5"/>
    <mimic joint="lead" multiplier="-0.5" offset="0.3"/>
  </joint>
  <joint name="slide" type="prismatic"><parent link="b"/><child link="c"/>
    <origin xyz="0 0.2 0"/><axis xyz="1 0 0"/><limit lower="0" upper="1" velocity="1" effort="5"/>
    <mimic joint="follow" multiplier="2" offset="-0.1"/>
  </joint>
  <joint name="own" type="continuous"><parent link="c"/><child link="d"/>
    <origin xyz="0 0 0.1" rpy="0 0 0.5"/><axis xyz="1 0 0"/>
  </joint>
  <transmission name="t"><joint name="lead"><hardwareInterface>Effort</hardwareInterface></joint></transmission>
</robot>"""


def test_mimic_joints_follow_their_leader_and_chains_of_them_compose(bullet, tmp_path):
    tree = UrdfTree.from_urdf_string(MIMIC_URDF)
    assert tree.joint_names == ("lead", "own")
    slide = next(j for j in tree.joints if j.name == "slide")
    assert (slide.mimic.joint, slide.mimic.multiplier, slide.mimic.offset) == ("lead", -1.0, 0.5)
    path = tmp_path / "mimic.urdf"
    path.write_text(MIMIC_URDF)
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    body = bullet.loadURDF(str(path), useFixedBase=True)
    indices = link_indices(bullet, body)
    f = tree_poses_function(tree, indices)
    for q in np.random.default_rng(7).uniform(-2, 2, size=(N_CONFIGS, 2)):
        angles = {"lead": q[0], "follow": -0.5 * q[0] + 0.3, "slide": 2 * (-0.5 * q[0] + 0.3) - 0.1, "own": q[1]}
        pin.forwardKinematics(model, data, pinocchio_q(model, angles))
        pin.updateFramePlacements(model, data)
        set_bullet_angles(bullet, body, angles)
        expected_bullet = bullet_link_poses(bullet, body, [], indices)
        for link, pose in zip(indices, f(q)):
            np.testing.assert_allclose(np.array(pose), data.oMf[model.getFrameId(link, pin.BODY)].homogeneous,
                                       atol=PIN_TOL)
            np.testing.assert_allclose(np.array(pose), expected_bullet[link], atol=BULLET_TOL)


# -- floating base -----------------------------------------------------------------------

def test_floating_base_pose_from_measured_parameters_matches_pybullet(bullet):
    """The minitaur's body where PyBullet puts it: base_transform an expression of p = (position, quaternion)."""
    p = ca.SX.sym("p", 7)
    tree = UrdfTree.from_urdf(MINITAUR, base_transform=pose_from_position_quaternion(p[:3], p[3:]))
    body = bullet.loadURDF(str(MINITAUR), useFixedBase=False)
    indices = link_indices(bullet, body)
    q = ca.SX.sym("q", tree.n_joints)
    f = ca.Function("f", [q, p], list(tree.frame_poses(q, [tree.root_link, *indices]).values()))
    # PyBullet places a free body's inertial frame; the URDF frame is that times the inverse local inertial pose.
    local = bullet.getDynamicsInfo(body, -1)[3:5]
    rng = np.random.default_rng(8)
    for qv in rng.uniform(-np.pi, np.pi, size=(5, tree.n_joints)):
        position, quaternion = rng.uniform(-1, 1, 3), bullet.getQuaternionFromEuler(rng.uniform(-np.pi, np.pi, 3))
        bullet.resetBasePositionAndOrientation(body, position, quaternion)
        set_bullet_angles(bullet, body, joint_angles(tree, qv))
        frame = bullet.multiplyTransforms(position, quaternion, *bullet.invertTransform(*local))
        poses = [np.array(pose) for pose in f(qv, np.concatenate([position, quaternion]))]
        np.testing.assert_allclose(poses[0][:3, 3], frame[0], atol=BULLET_TOL)
        np.testing.assert_allclose(poses[0][:3, :3], np.reshape(bullet.getMatrixFromQuaternion(frame[1]), (3, 3)),
                                   atol=BULLET_TOL)
        for link, pose in zip(indices, poses[1:]):
            np.testing.assert_allclose(pose, bullet_link_poses(bullet, body, [], {link: indices[link]})[link],
                                       atol=BULLET_TOL)
    bullet.removeBody(body)


def test_floating_base_equals_the_fixed_offset_it_is_evaluated_at():
    p = ca.SX.sym("p", 7)
    position, quaternion = np.array([0.3, -0.2, 0.5]), np.array([0.1, -0.4, 0.3, 0.8])
    floating = UrdfTree.from_urdf(IIWA, base_transform=pose_from_position_quaternion(p[:3], p[3:]))
    offset = np.array(ca.evalf(pose_from_position_quaternion(position, quaternion)))
    fixed = UrdfTree.from_urdf(IIWA, base_transform=offset)
    np.testing.assert_allclose(offset[:3, :3] @ offset[:3, :3].T, np.eye(3), atol=1e-15)  # normalised
    q = ca.SX.sym("q", 7)
    f = ca.Function("f", [q, p], [floating.frame_pose(q, TIP), fixed.frame_pose(q, TIP)])
    a, b = f(np.linspace(-1, 1, 7), np.concatenate([position, quaternion]))
    np.testing.assert_allclose(np.array(a), np.array(b), atol=1e-14)


# -- Jacobians ----------------------------------------------------------------------------------

def rotation_log(rotation: np.ndarray) -> np.ndarray:
    """The rotation vector of a small rotation (its skew part, exact to second order)."""
    return 0.5 * np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0],
                           rotation[1, 0] - rotation[0, 1]])


@pytest.mark.parametrize("path, link, point", [
    (XARM, "right_finger", (0.01, -0.02, 0.03)),  # through five mimic joints' coupling
    (MINITAUR_20, "lower_leg_back_leftL_link", (0.0, 0.0, 0.2)),  # a prismatic bracket on the way
    (IIWA, TIP, None),
])
def test_frame_jacobian_matches_central_differences(path, link, point):
    tree = UrdfTree.from_urdf(path)
    q = ca.SX.sym("q", tree.n_joints)
    f = ca.Function("f", [q], [tree.frame_position(q, link, point), tree.frame_pose(q, link)[:3, :3],
                               tree.frame_jacobian(q, link, point)])
    h = 1e-6
    for qv in np.random.default_rng(9).uniform(-1, 1, size=(5, tree.n_joints)):
        _, rotation, jac = (np.array(v) for v in f(qv))
        numeric = np.zeros((6, tree.n_joints))
        for i, e in enumerate(np.eye(tree.n_joints)):
            (p_plus, r_plus, _), (p_minus, r_minus, _) = f(qv + h * e), f(qv - h * e)
            numeric[:3, i] = (np.array(p_plus) - np.array(p_minus)).ravel() / (2 * h)
            numeric[3:, i] = rotation_log(np.array(r_plus) @ np.array(r_minus).T) / (2 * h)
        np.testing.assert_allclose(jac, numeric, atol=1e-8)
        assert np.abs(jac[3:]).max() > 0.5


def test_frame_jacobian_matches_pinocchio():
    tree = UrdfTree.from_urdf(IIWA)
    model = pin.buildModelFromUrdf(str(IIWA))
    data = model.createData()
    q = ca.SX.sym("q", 7)
    f = ca.Function("f", [q], [tree.frame_jacobian(q, "lbr_iiwa_link_6")])
    for qv in random_configs(UrdfChain.from_urdf(IIWA, BASE, TIP), seed=10)[:5]:
        expected = pin.computeFrameJacobian(model, data, qv, model.getFrameId("lbr_iiwa_link_6"),
                                            pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(np.array(f(qv)), expected, atol=PIN_TOL)


# -- trees: bad input ---------------------------------------------------------------------------------

def test_spherical_joint_is_refused_naming_joint_type_and_file():
    with pytest.raises(KinematicsError, match=r"humanoid.urdf: joint 'chest' has type 'spherical'.*rotation"):
        UrdfTree.from_urdf(DATA / "humanoid" / "humanoid.urdf")


@pytest.mark.parametrize("kind", ["planar", "floating", "screw"])
def test_other_joint_types_are_refused_in_a_tree(kind):
    text = MIXED_URDF.replace("</robot>", f'<joint name="odd" type="{kind}"><parent link="hand"/>'
                                          '<child link="loose"/></joint><link name="loose"/></robot>')
    with pytest.raises(KinematicsError, match=f"mixed.urdf: joint 'odd' has type '{kind}'"):
        UrdfTree.from_urdf_string(text, source="mixed.urdf")
    assert UrdfChain.from_urdf_string(text, "base", "hand").n_joints == 3  # a chain that avoids it loads


def test_floating_joint_error_says_how_to_load_below_it():
    text = MIXED_URDF.replace('<link name="base"/>', '<link name="world"/><link name="base"/><joint name="free" '
                              'type="floating"><parent link="world"/><child link="base"/></joint>')
    with pytest.raises(KinematicsError, match="root_link=its child"):
        UrdfTree.from_urdf_string(text)
    assert UrdfTree.from_urdf_string(text, root_link="base").joint_names == ("slide", "spin", "hinge")


@pytest.mark.parametrize("mimic, message", [
    ('<mimic joint="ghost"/>', "joint 'follow' mimics joint 'ghost', which is not a joint"),
    ('<mimic joint="follow"/>', r"mimic joints form a cycle \(follow -> follow\)"),
    ('<mimic multiplier="2"/>', "has a <mimic> without joint"),
    ('<mimic joint="lead" multiplier="two"/>', "multiplier='two' is not a number"),
])
def test_bad_mimic_is_named(mimic, message):
    text = MIMIC_URDF.replace('<mimic joint="lead" multiplier="-0.5" offset="0.3"/>', mimic)
    with pytest.raises(KinematicsError, match=message):
        UrdfTree.from_urdf_string(text, source="m.urdf")


def test_mimic_of_a_joint_above_the_root_is_named():
    with pytest.raises(KinematicsError, match="joint 'follow' mimics joint 'lead', which is not below root_link 'a'"):
        UrdfTree.from_urdf_string(MIMIC_URDF, root_link="a")


@pytest.mark.parametrize("text, message", [
    ("<robot><link name='a'/><link name='b'/></robot>", r"2 root links \(a, b\), not one; pass root_link"),
    ("<robot><link name='a'/><link name='b'/><joint name='j' type='fixed'><parent link='a'/><child link='b'/>"
     "</joint><joint name='k' type='fixed'><parent link='a'/><child link='b'/></joint></robot>",
     "link 'b' is the child of joints 'j' and 'k'"),
    ("<robot><link name='a'/><joint name='j' type='fixed'><parent link='a'/><child link='b'/></joint></robot>",
     "joint 'j' has child link 'b', which is not a link"),
])
def test_a_urdf_that_is_not_one_tree_is_named(text, message):
    with pytest.raises(KinematicsError, match=message) as err:
        UrdfTree.from_urdf_string(text, source="odd.urdf")
    assert "odd.urdf" in str(err.value)


def test_tree_names_unknown_links_points_and_q():
    tree = UrdfTree.from_urdf(XARM)
    with pytest.raises(KinematicsError, match="root_link 'nowhere' is not a link"):
        UrdfTree.from_urdf(XARM, root_link="nowhere")
    with pytest.raises(KinematicsError, match="link 'foot' is not below 'world'"):
        tree.frame_pose(ca.SX.sym("q", 7), "foot")
    with pytest.raises(KinematicsError, match="point on 'link6' must be 3 finite numbers"):
        tree.frame_position(ca.SX.sym("q", 7), "link6", point=(0, 0))
    with pytest.raises(KinematicsError, match=r"q_sym must be a casadi.SX column of 7 joints \(joint1,"):
        tree.frame_jacobian(ca.SX.sym("q", 6), "link6")
    with pytest.raises(KinematicsError, match="base_transform must be a 4x4 homogeneous transform, got a casadi.SX"):
        UrdfTree.from_urdf(XARM, base_transform=ca.SX.sym("p", 3, 3))


def test_urdf_tree_is_exported_from_the_package():
    import roscom_opt

    assert roscom_opt.UrdfTree is UrdfTree and "UrdfTree" in roscom_opt.__all__
