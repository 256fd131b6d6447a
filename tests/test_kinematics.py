"""UrdfChain: CasADi forward kinematics against pinocchio and PyBullet, its Jacobian, its errors."""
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

from roscom_opt.kinematics import KinematicsError, UrdfChain
from roscom_envs.air_hockey import arm_with_mallet_urdf, models_dir

IIWA = Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf"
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
            np.testing.assert_allclose(np.array(f(q)), expected, atol=1e-6)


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
            np.testing.assert_allclose(np.array(functions[link](q)), expected, atol=1e-6)


def test_mixed_joint_types_match_pinocchio():
    chain = UrdfChain.from_urdf_string(MIXED_URDF, "base", "hand")
    model = pin.buildModelFromXML(MIXED_URDF)
    functions = [pose_function(chain, link) for link in MIXED_LINKS]
    for q in random_configs(chain, seed=2):
        q_pin = np.array([q[0], np.cos(q[1]), np.sin(q[1]), q[2]])  # a continuous joint is (cos, sin) there
        for f, expected in zip(functions, pinocchio_placements(model, q_pin, MIXED_LINKS)):
            np.testing.assert_allclose(np.array(f(q)), expected, atol=1e-6)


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
            np.testing.assert_allclose(np.array(functions[link](q))[:3, 3], state[4], atol=1e-6)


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
        np.testing.assert_allclose(np.array(f_merged(q)), expected, atol=1e-6)
        np.testing.assert_allclose(np.array(f_tooled(q)), expected, atol=1e-6)
        np.testing.assert_allclose(bullet_link_poses(bullet, body, q, tip_index)["mallet_tip"], expected, atol=1e-6)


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
