"""Inverse dynamics for torque-controlled envs: the commanded accelerations are the simulator's, to round-off."""
import numpy as np
import pytest

import roscom_opt as ro
from roscom_opt.errors import InvalidParameterError

mujoco = pytest.importorskip("mujoco")
gym = pytest.importorskip("gymnasium")


def reacher():
    env = gym.make("Reacher-v5")
    env.reset(seed=0)
    return env


def test_mujoco_motor_commands_produce_the_commanded_accelerations():
    env = reacher()
    task = env.unwrapped
    to_action = ro.mujoco_inverse_dynamics(env)
    assert to_action.joint_names == ["joint0", "joint1"]
    np.testing.assert_array_equal(to_action.torque_limit, [200.0, 200.0])  # gear 200 x ctrlrange 1
    rng = np.random.default_rng(0)
    for _ in range(10):
        task.data.qpos[:2], task.data.qvel[:2] = rng.uniform(-2, 2, 2), rng.uniform(-4, 4, 2)
        ddq = rng.uniform(-50, 50, 2)
        task.data.ctrl[:] = to_action(ddq, env)
        mujoco.mj_forward(task.model, task.data)  # the accelerations MuJoCo computes from those commands
        np.testing.assert_allclose(task.data.qacc[:2], ddq, rtol=1e-9, atol=1e-9)


def test_mujoco_acceleration_limits_keep_the_motors_in_range_at_every_sampled_state():
    env = reacher()
    to_action = ro.mujoco_inverse_dynamics(env)
    limit = to_action.acceleration_limit(velocity_limit=5.0, samples=64, seed=1)
    rng = np.random.default_rng(1)  # the same draws as the derivation
    lo, hi = to_action._position_ranges()
    worst = 0.0
    for _ in range(64):
        q, dq = rng.uniform(lo, hi), rng.uniform(-5.0, 5.0, 2)
        M, h = to_action._mass_and_bias(q, dq)
        for corner in ([1, 1], [1, -1], [-1, 1], [-1, -1]):
            worst = max(worst, float(np.max(np.abs(M @ (limit * corner) + h) / to_action.torque_limit)))
    assert 0.999 < worst <= 1.0 + 1e-12  # in range everywhere, and the largest box that is


def test_mujoco_joints_by_name_and_refusals():
    env = reacher()
    assert ro.mujoco_inverse_dynamics(env, joints=["joint1"]).joint_names == ["joint1"]
    with pytest.raises(InvalidParameterError, match="target_x.*driven by 0 actuators"):
        ro.mujoco_inverse_dynamics(env, joints=["target_x"])
    with pytest.raises(InvalidParameterError, match="no joint 'elbow'"):
        ro.mujoco_inverse_dynamics(env, joints=["elbow"])


def test_a_servo_is_not_taken_for_a_motor():
    model = mujoco.MjModel.from_xml_string("""<mujoco><worldbody><body><joint name="hinge" type="hinge"/>
        <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.01"/></body></worldbody>
        <actuator><position joint="hinge" kp="10"/></actuator></mujoco>""")

    class Servo:
        unwrapped = type("Task", (), {"model": model, "data": mujoco.MjData(model)})()

    with pytest.raises(InvalidParameterError, match="'hinge' is not a motor"):
        ro.mujoco_inverse_dynamics(Servo())


@pytest.fixture
def iiwa():
    import pybullet as p
    import pybullet_data

    client = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    body = p.loadURDF(f"{pybullet_data.getDataPath()}/kuka_iiwa/model.urdf", useFixedBase=True, physicsClientId=client)
    n = p.getNumJoints(body, physicsClientId=client)
    for j in range(n):  # inverse dynamics models no joint damping: the test plant has none
        p.changeDynamics(body, j, linearDamping=0, angularDamping=0, jointDamping=0, physicsClientId=client)
    # Torque control: the default velocity motors off.
    p.setJointMotorControlArray(body, list(range(n)), p.VELOCITY_CONTROL, forces=[0.0] * n, physicsClientId=client)
    yield p, client, body, n
    p.disconnect(client)


def test_pybullet_torques_produce_the_commanded_accelerations(iiwa):
    p, client, body, n = iiwa
    to_action = ro.pybullet_inverse_dynamics(body, client=client)
    assert len(to_action.joint_names) == n and (to_action.torque_limit == 300.0).all()  # the URDF's efforts
    rng = np.random.default_rng(2)
    dt = 1.0 / 240.0
    for _ in range(5):
        for j in range(n):
            p.resetJointState(body, j, rng.uniform(-1, 1), rng.uniform(-1, 1), physicsClientId=client)
        ddq = rng.uniform(-3, 3, n)
        before = np.array([s[1] for s in p.getJointStates(body, list(range(n)), physicsClientId=client)])
        p.setJointMotorControlArray(body, list(range(n)), p.TORQUE_CONTROL, forces=list(to_action(ddq, None)),
                                    physicsClientId=client)
        p.stepSimulation(physicsClientId=client)
        after = np.array([s[1] for s in p.getJointStates(body, list(range(n)), physicsClientId=client)])
        np.testing.assert_allclose((after - before) / dt, ddq, atol=1e-9)  # semi-implicit Euler: dq += dt ddq


def test_pybullet_limits_and_action_scale(iiwa):
    p, client, body, n = iiwa
    halved = ro.pybullet_inverse_dynamics(body, joints=["lbr_iiwa_joint_2"], client=client, torque_per_action=2.0)
    full = ro.pybullet_inverse_dynamics(body, joints=[1], client=client)
    np.testing.assert_allclose(halved([1.0], None), full([1.0], None) / 2.0)
    limit = full.acceleration_limit(samples=32)
    assert limit.shape == (1,) and 0.0 < limit[0] < np.inf
    with pytest.raises(InvalidParameterError, match="torque_limit must be finite and > 0"):
        ro.pybullet_inverse_dynamics(body, client=client, torque_limit=0.0)
    with pytest.raises(InvalidParameterError, match="'wrist' is not a revolute or prismatic joint"):
        ro.pybullet_inverse_dynamics(body, joints=["wrist"], client=client)
