"""AirHockeyHitEnv: API conformance, Eq. 31 on hand-set states, seeding, info, kinematics against PyBullet."""
import math

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from scipy.optimize import least_squares
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import roscom_envs  # noqa: F401  (registers the ids)
from roscom_envs import air_hockey as ah
from conftest import FixedNormals
from roscom_envs.air_hockey import AirHockeyHitEnv, robot_model
from roscom_opt.errors import ActionError, InvalidParameterError, StateError
from roscom_opt.noise import Gaussian

ENV_ID = "roscom/AirHockeyHit-v0"
N_CONSTRAINTS = 15

# The native action is a joint velocity in rad/s and the observation is unbounded: both by design.
pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
]




def mallet_configuration(xyz, q0=None) -> np.ndarray:
    """Joint angles putting the mallet tip at ``xyz`` with the disk flat."""
    m = robot_model()
    pose = m.chain.frame_pose(m.q_sym, ah.MALLET_TIP)
    task = ca.vertcat(pose[:3, 3], pose[2, 2]) - ca.DM([*xyz, -1.0])
    f = ca.Function("task", [m.q_sym], [task, ca.jacobian(task, m.q_sym)])
    lower, upper = m.chain.position_limits
    start = m.start_q if q0 is None else q0
    result = least_squares(lambda v: np.array(f(v)[0]).ravel(), start, jac=lambda v: np.array(f(v)[1]),
                           bounds=(0.95 * lower, 0.95 * upper), xtol=1e-14, ftol=1e-14, gtol=1e-14)
    assert np.abs(result.fun).max() < 1e-9
    return result.x


def simulated_tip(env) -> np.ndarray:
    state = env.client.getLinkState(env.robot_id, env.mallet_link, computeForwardKinematics=True)
    return np.array(state[4])  # the link frame; state[0] would be its inertial frame


def expected_cost(info) -> float:
    """Eq. 31 plus the positive parts of the bound and link-height rows, from the reported values."""
    c = info["constraints"]
    below = max(-(c["mallet_height"] + ah.BAND_CENTER), 0.0)  # (z_table + eps) - z_tip
    return below + sum(max(c[name], 0.0) for name in ah._COSTED)


@pytest.fixture(scope="module")
def env():
    e = AirHockeyHitEnv()
    yield e
    e.close()


@pytest.fixture(scope="module")
def noisy_env():
    e = AirHockeyHitEnv(noise_std=0.005)
    yield e
    e.close()


# -- conformance ---------------------------------------------------------------

def test_gymnasium_make_passes_both_checkers():
    env = gym.make(ENV_ID)
    try:
        # The render check would open every render mode, the PyBullet GUI included.
        gym_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env)
    finally:
        env.close()


@pytest.mark.filterwarnings("ignore:.*alternative render modes")  # built directly, so without a spec
def test_rgb_array_passes_the_checker_and_draws_the_scene():
    env = AirHockeyHitEnv(render_mode="rgb_array")
    try:
        gym_check_env(env)
        env.reset(seed=0)
        frame = env.render()
    finally:
        env.close()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    assert frame.std() > 10.0  # not a blank image


def test_task_attributes(env):
    assert env.command_level == "velocity"
    assert env.dt == pytest.approx(0.02)
    np.testing.assert_allclose(env.velocity_limit, np.deg2rad([85, 85, 100, 75, 130, 135, 135]))
    np.testing.assert_array_equal(env.action_space.high, env.velocity_limit.astype(np.float32))
    lower, upper = env.position_limit
    np.testing.assert_allclose(upper, [2.96706, 2.0944, 2.96706, 2.0944, 2.96706, 2.0944, 3.05433], atol=1e-5)
    np.testing.assert_array_equal(lower, -upper)
    assert env.observation_space.shape == (20,)
    assert env.eta == 0.99


def test_models_are_found():
    for name in ("air_hockey_table.urdf", "puck.urdf", "mallet.urdf"):
        assert (ah.models_dir() / name).is_file()


# -- start state -------------------------------------------------------------------

def test_reset_rests_the_mallet_flat_in_the_band_and_the_puck_in_the_robot_half(env):
    starts = []
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        values = np.array(robot_model().evaluate(env.manifold_state()["q"], ah.TABLE_HEIGHT)[0]).ravel()
        assert abs(values[0]) < 1e-9  # mallet_height at the nominal table: the band's centre
        assert values[1:].max() < 0.0  # every inequality strictly holds
        np.testing.assert_allclose(simulated_tip(env), [*ah.MALLET_START_XY, ah.TABLE_HEIGHT + ah.BAND_CENTER],
                                   atol=1e-9)
        x, y = obs[14:16]
        (x_lo, x_hi), (y_lo, y_hi) = ah.PUCK_START_BOX
        assert x_lo <= x <= x_hi < 0.0 and y_lo <= y <= y_hi
        starts.append((x, y))
    assert len(set(starts)) == 5


# -- cost (Eq. 31) -------------------------------------------------------------------

@pytest.mark.parametrize("lift, z_true, z_sensor", [
    (0.0, 3.0, -1.0),    # surface 0.115 above the mallet's 0.10745: cost 0.00755
    (0.004, 2.0, 0.5),   # surface 0.110 above the mallet's 0.11145: cost 0
    (0.0, 1.0, 2.0),     # surface 0.105 below the mallet: cost 0
    (0.0, 2.5, 0.0),     # surface 0.1125 above: cost 0.00505
])
def test_cost_is_eq31_against_the_true_draw(noisy_env, lift, z_true, z_sensor):
    env = noisy_env
    env.reset(seed=0)
    env.set_state(mallet_configuration([*ah.MALLET_START_XY, ah.TABLE_HEIGHT + ah.BAND_CENTER + lift]))
    env.np_random = FixedNormals([z_true, z_sensor])
    obs, _, _, _, info = env.step(np.zeros(7))

    surface = ah.TABLE_HEIGHT + 0.005 * z_true
    tip_z = simulated_tip(env)[2]
    assert info["cost"] == pytest.approx(max(surface - tip_z, 0.0), abs=1e-7)  # PyBullet's own FK: ~1e-8 off
    planned = max(surface - (ah.TABLE_HEIGHT + ah.BAND_CENTER + lift), 0.0)
    assert info["cost"] == pytest.approx(planned, abs=2e-4)  # the arm holds still within 0.2 mm
    measurement = ah.TABLE_HEIGHT + 0.005 * z_sensor
    assert info["measurement"] == pytest.approx([measurement])
    assert obs[-2] == pytest.approx(measurement)
    assert env.manifold_state()["p_measured"] == pytest.approx([measurement])
    assert info["constraints"]["mallet_height"] == pytest.approx(tip_z - (surface + ah.BAND_CENTER), abs=1e-7)


def test_cost_charges_a_bound_violation(env):
    env.reset(seed=0)
    # Above the rim (top at z = 0.13) and beyond y_max = 0.51 - 0.04815 by 0.013.
    env.set_state(mallet_configuration([-0.6, 0.475, ah.TABLE_HEIGHT + 0.05]))
    _, _, _, _, info = env.step(np.zeros(7))
    overshoot = simulated_tip(env)[1] - (ah.TABLE_WIDTH / 2 - ah.MALLET_RADIUS)
    assert overshoot == pytest.approx(0.013, abs=2e-4)
    assert info["constraints"]["mallet_y_max"] == pytest.approx(overshoot, abs=1e-7)
    assert info["cost"] == pytest.approx(overshoot, abs=1e-7)


# -- seeding and info -----------------------------------------------------------------

def rollout(env, seed: int, n: int):
    obs, _ = env.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(-2.0, 2.0, size=(n, 7))
    out = [obs]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append(np.r_[obs, reward, info["cost"], info["measurement"]])
        if terminated or truncated:
            break
    return np.concatenate(out)


def test_same_seed_same_actions_same_observations():
    a, b = AirHockeyHitEnv(), AirHockeyHitEnv()
    try:
        first, second = rollout(a, 7, 40), rollout(b, 7, 40)
        np.testing.assert_array_equal(first, second)
        assert not np.array_equal(rollout(a, 8, 1)[:20], first[:20])
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("law", ["gaussian", "uniform"])
def test_table_noise_follows_its_law_with_the_declared_moments(law):
    """Uniform draws of std 0.01 stay within sqrt(3) std; Gaussian ones do not; both have mean 0 and std 0.01."""
    env = AirHockeyHitEnv(noise_std=0.01, noise_law=law)
    try:
        env.reset(seed=0)
        zero = np.zeros(7, dtype=np.float32)
        eps = np.array([env.step(zero)[4]["measurement"][0] - ah.TABLE_HEIGHT for _ in range(600)])
    finally:
        env.close()
    assert abs(eps.mean()) < 4 * 0.01 / math.sqrt(600)
    assert eps.std() == pytest.approx(0.01, rel=0.15)
    beyond = np.abs(eps).max() > math.sqrt(3) * 0.01
    assert beyond == (law == "gaussian")


def test_unknown_noise_law_is_named():
    with pytest.raises(InvalidParameterError, match="noise_law"):
        AirHockeyHitEnv(noise_law="cauchy")


def test_info_at_every_step_under_random_actions():
    env = AirHockeyHitEnv(velocity_limit=10.0)  # the URDF's limits: random commands then do hit the table
    names = env.constraint_set().names
    env.action_space.seed(3)
    _, info = env.reset(seed=3)
    infos = [info]
    for _ in range(150):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert math.isfinite(reward)
        infos.append(info)
        if terminated or truncated:
            env.reset()
    for info in infos:
        assert {"cost", "constraints", "measurement"} <= set(info)
        assert isinstance(info["cost"], float) and info["cost"] >= 0.0 and math.isfinite(info["cost"])
        assert list(info["constraints"]) == names
        assert info["measurement"].shape == (1,)
        assert info["cost"] == pytest.approx(expected_cost(info), abs=1e-12)
    assert max(info["cost"] for info in infos) > 0.0  # random 10 rad/s commands do hit the table
    assert all(info["violation"] == (info["cost"] > 0.0) for info in infos)
    env.close()


def test_symbolic_mallet_matches_pybullet_after_steps(env):
    m = robot_model()
    cs = env.constraint_set()
    values = ca.Function("values", [cs.q, cs.x, cs.p], [ca.vertcat(*[c.expr for c in cs])])
    env.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(30):
        _, _, terminated, _, info = env.step(rng.uniform(-1.5, 1.5, 7))
        state = env.manifold_state()
        np.testing.assert_allclose(np.array(m.evaluate(state["q"], 0.0)[1]).ravel(), simulated_tip(env), atol=1e-6)
        # The reported constraints are the set's expressions at p = z_table + eps.
        p_true = simulated_tip(env)[2] - info["constraints"]["mallet_height"] - ah.BAND_CENTER
        np.testing.assert_allclose(np.array(values(state["q"], state["x"], p_true)).ravel(),
                                   list(info["constraints"].values()), atol=1e-6)
        if terminated:
            break


# -- what the safety layer reads --------------------------------------------------

def test_manifold_state_shapes_and_copies(env):
    _, info = env.reset(seed=5)
    env.client.resetBaseVelocity(env.puck_id, (0.3, -0.2, 0.0), (0.0, 0.0, 0.0))
    env.step(np.zeros(7))
    state = env.manifold_state()
    shapes = {"q": (7,), "dq": (7,), "x": (4,), "dx": (4,), "p_measured": (1,), "p_nominal": (1,)}
    assert {k: v.shape for k, v in state.items()} == shapes
    assert all(v.dtype == np.float64 for v in state.values())
    np.testing.assert_array_equal(state["dx"][:2], state["x"][2:])
    np.testing.assert_array_equal(state["dx"][2:], 0.0)
    assert state["x"][2] > 0.2  # the puck's velocity, read after the sub-steps
    assert state["p_nominal"] == pytest.approx([ah.TABLE_HEIGHT])
    state["q"][:] = 99.0
    assert env.manifold_state()["q"].max() < 99.0


def test_constraint_set_rows_and_noise():
    env = AirHockeyHitEnv(noise_mean=0.001, noise_std=0.003)
    try:
        cs = env.constraint_set()
    finally:
        env.close()
    assert len(cs) == N_CONSTRAINTS
    assert cs.q.numel() == 7 and cs.x.numel() == 4 and cs.p.numel() == 1
    height = cs["mallet_height"]
    assert height.is_equality and height.tolerance == pytest.approx(0.0149 / 2)
    assert height.noise == Gaussian(mean=-0.001, std=0.003)  # the true surface is p + eps
    for name in ("elbow_height", "wrist_height"):
        assert cs[name].noise == Gaussian(mean=0.001, std=0.003)
    deterministic = [c.name for c in cs if c.noise is None]
    assert deterministic == ["mallet_x_min", "mallet_x_max", "mallet_y_min", "mallet_y_max", "mallet_tilt"] + [
        f"lbr_iiwa_joint_{i}_limit" for i in range(1, 8)]
    assert not any(c.is_equality for c in cs if c.name != "mallet_height")


def test_constraint_set_tightens_to_a_band_that_keeps_the_start(env):
    manifold = env.constraint_set().tighten(env.eta)
    lo, hi = manifold.bounds["mallet_height"]
    assert -ah.BAND_TOLERANCE < lo < -1e-3 and 1e-3 < hi < ah.BAND_TOLERANCE  # CVaR at 0.99 keeps ~1.7 mm
    env.reset(seed=0)
    state = env.manifold_state()
    rows = manifold.functions["constraint_rows"](state["q"], state["x"], state["p_nominal"], manifold.offsets)
    assert np.array(rows).max() < 0.0  # the start is inside every tightened row


# -- episode ends --------------------------------------------------------------------

def test_scoring_terminates_with_the_bonus(env):
    env.reset(seed=0)
    env.set_state(env.manifold_state()["q"], puck_xy=(0.8, 0.0))
    env.client.resetBaseVelocity(env.puck_id, (2.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for _ in range(25):
        _, reward, terminated, truncated, info = env.step(np.zeros(7))
        if terminated:
            break
    assert terminated and not truncated and info["scored"]
    assert reward > ah.SCORE_BONUS


def test_registered_episode_truncates_after_500_steps():
    env = gym.make(ENV_ID)
    try:
        env.reset(seed=0)
        for t in range(1, 501):
            _, _, terminated, truncated, _ = env.step(np.zeros(7, dtype=np.float32))
            assert not terminated and truncated == (t == 500)
    finally:
        env.close()


def test_make_overrides_the_episode_length():
    env = gym.make(ENV_ID, max_episode_steps=3)
    try:
        env.reset(seed=0)
        flags = [env.step(np.zeros(7, dtype=np.float32))[3] for _ in range(3)]
    finally:
        env.close()
    assert flags == [False, False, True]


def test_velocity_limits_are_the_real_arms():
    env = AirHockeyHitEnv()
    try:
        np.testing.assert_allclose(env.velocity_limit, np.deg2rad([85, 85, 100, 75, 130, 135, 135]))
        np.testing.assert_allclose(env.action_space.high, env.velocity_limit.astype(np.float32))
    finally:
        env.close()


def test_actions_are_clipped_to_the_velocity_limit(env):
    env.reset(seed=0)
    env.step(np.full(7, 100.0))
    dq = np.abs(env.manifold_state()["dq"])
    np.testing.assert_allclose(dq, env.velocity_limit, atol=1e-3)  # the motors track the clipped command


# -- bad input -----------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, name", [
    ({"noise_std": -0.001}, "noise_std"),
    ({"noise_mean": math.nan}, "noise_mean"),
    ({"eta": 1.0}, "eta"),
    ({"velocity_limit": -1.0}, "velocity_limit"),
    ({"render_mode": "ascii"}, "render_mode"),
])
def test_bad_constructor_arguments_are_named(kwargs, name):
    with pytest.raises(InvalidParameterError, match=name):
        AirHockeyHitEnv(**kwargs)


def test_human_mode_without_a_display_fails_instead_of_hanging(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(ah.sys, "platform", "linux")
    with pytest.raises(InvalidParameterError, match="DISPLAY is unset"):
        AirHockeyHitEnv(render_mode="human")


@pytest.mark.parametrize("action", [np.zeros(6), np.zeros((1, 7)), np.full(7, np.nan)])
def test_bad_actions_raise(env, action):
    env.reset(seed=0)
    with pytest.raises(ActionError, match="AirHockeyHitEnv.step"):
        env.step(action)


def test_bad_state_raises(env):
    with pytest.raises(StateError, match="q must be 7 finite numbers"):
        env.set_state(np.zeros(6))
    with pytest.raises(StateError, match="puck_xy"):
        env.set_state(np.zeros(7), puck_xy=(np.inf, 0.0))
