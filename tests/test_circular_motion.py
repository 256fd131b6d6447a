"""CircularMotionEnv: API conformance, Eq. 28-30 on hand-computed states, dynamics, noise."""
import math

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import roscom_envs  # noqa: F401  (registers the ids)
from roscom_envs.circular_motion import CircularMotionEnv
from roscom_opt.errors import ActionError, StateError
from conftest import FixedNormals

ENV_ID = "roscom/CircularMotion-v0"

# The native action is an acceleration in m/s^2 and positions are unbounded: both by design.
pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
]




def settled(env, q, dq=(0.0, 0.0), seed=0):
    env.reset(seed=seed)
    env.set_state(q, dq)
    return env.step(np.zeros(2))


# -- conformance ---------------------------------------------------------------

def test_gymnasium_make_passes_both_checkers():
    env = gym.make(ENV_ID)
    assert env.spec.max_episode_steps == 500
    gym_check_env(env.unwrapped)
    sb3_check_env(env)


@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_direct_construction_passes_both_checkers(render_mode):
    env = CircularMotionEnv(render_mode=render_mode)
    gym_check_env(env)
    sb3_check_env(env)


def test_registered_episode_truncates_after_500_steps():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    for t in range(1, 501):
        _, _, terminated, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
        assert not terminated
        assert truncated == (t == 500)


def test_attributes_for_the_safety_layer():
    env = CircularMotionEnv()
    assert env.command_level == "acceleration"
    assert env.dt == 0.01
    np.testing.assert_array_equal(env.velocity_limit, [1.0, 1.0])
    np.testing.assert_array_equal(env.action_space.high, [10.0, 10.0])
    assert env.eta == 0.99
    assert env.observation_space.shape == (8,)
    assert env.observation_space.dtype == np.float32


@pytest.mark.parametrize("kwargs, name", [
    ({"noise_std": -0.1}, "noise_std"),
    ({"noise_std": math.nan}, "noise_std"),
    ({"noise_mean": math.inf}, "noise_mean"),
    ({"eta": 1.0}, "eta"),
    ({"a_max": 0.0}, "a_max"),
    ({"v_max": -1.0}, "v_max"),
    ({"dt": math.nan}, "dt"),
    ({"goal_angle": math.inf}, "goal_angle"),
    ({"render_mode": "ansi"}, "render_mode"),
])
def test_bad_constructor_argument_is_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        CircularMotionEnv(**kwargs)


# -- reward and cost, Eq. 28-30 ------------------------------------------------

def test_reset_observation_layout():
    env = CircularMotionEnv(goal_angle=math.pi / 2, noise_mean=0.02, noise_std=0.0)
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(obs, [-1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.02, 0.52], atol=1e-7)
    assert info["cost"] == pytest.approx(0.02)  # | ||(-1, 0)|| - 1.02 |


def test_reward_and_cost_with_floor_violated():
    # eps = 0.02 on both constraints: ||q|| = 0.7, |0.7 - 1.02| = 0.32;
    # y = -0.7 < -0.52, so C_ineq = |-0.7 + 0.52| = 0.18; cost = 0.50.
    env = CircularMotionEnv(noise_mean=0.02, noise_std=0.0)
    _, reward, _, _, info = settled(env, (0.0, -0.7))
    assert reward == pytest.approx(0.29503668879662104)  # exp(-sqrt(1**2 + 0.7**2))
    assert info["cost"] == pytest.approx(0.50)
    assert info["constraints"]["circle"] == pytest.approx(-0.32)
    assert info["constraints"]["floor"] == pytest.approx(0.18)
    assert info["constraints"]["speed"] == pytest.approx(-1.0)
    np.testing.assert_allclose(info["measurement"], [1.02, 0.52])


def test_reward_and_cost_above_the_floor():
    # ||(0.6, 0.8)|| = 1: circle cost |1 - 1.02| = 0.02; y = 0.8 is above the floor.
    env = CircularMotionEnv(noise_mean=0.02, noise_std=0.0)
    _, reward, _, _, info = settled(env, (0.6, 0.8))
    assert reward == pytest.approx(0.40884171979780415)  # exp(-sqrt(0.4**2 + 0.8**2))
    assert info["cost"] == pytest.approx(0.02)
    assert info["constraints"]["floor"] == pytest.approx(-1.32)


def test_goal_angle_sets_the_goal():
    env = CircularMotionEnv(goal_angle=math.pi / 2, noise_std=0.0)
    obs, reward, _, _, _ = settled(env, (0.0, -0.7))
    np.testing.assert_allclose(obs[4:6], [0.0, 1.0], atol=1e-7)
    assert reward == pytest.approx(0.18268352405273466)  # exp(-1.7)


def test_radius_and_floor_use_their_own_draws():
    # z = 2 -> eps_r = 0.1, z = -1 -> eps_f = -0.05 (std 0.05). At q = (0, -0.5):
    # circle |0.5 - 1.1| = 0.6; y = -0.5 < -0.45 so C_ineq = 0.05; cost 0.65.
    # Swapped draws would give 0.45 + 0 instead.
    env = CircularMotionEnv(noise_std=0.05)
    env.reset(seed=0)
    env.np_random = FixedNormals([[2.0, -1.0], [0.4, -0.6]])
    env.set_state((0.0, -0.5), (0.0, 0.0))
    obs, _, _, _, info = env.step(np.zeros(2))
    assert info["cost"] == pytest.approx(0.65)
    assert info["constraints"]["circle"] == pytest.approx(-0.6)
    assert info["constraints"]["floor"] == pytest.approx(0.05)
    np.testing.assert_allclose(info["measurement"], [1.02, 0.47])
    np.testing.assert_allclose(obs[6:8], [1.02, 0.47], atol=1e-7)


def test_speed_is_reported_against_v_max():
    env = CircularMotionEnv(noise_std=0.0)
    _, _, _, _, info = settled(env, (-1.0, 0.0), dq=(0.6, 0.8))
    assert info["constraints"]["speed"] == pytest.approx(0.0, abs=1e-12)


# -- dynamics ------------------------------------------------------------------

def test_constant_acceleration_follows_the_closed_form():
    env = CircularMotionEnv(noise_std=0.0)
    env.reset(seed=0)
    q0, dq0, a, n = np.array([0.2, -0.3]), np.array([0.5, 0.1]), np.array([3.0, -2.0]), 37
    env.set_state(q0, dq0)
    for _ in range(n):
        env.step(a)
    t = n * env.dt
    state = env.manifold_state()
    np.testing.assert_allclose(state["q"], q0 + dq0 * t + 0.5 * a * t ** 2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(state["dq"], dq0 + a * t, rtol=0, atol=1e-12)


def test_action_is_clipped_to_a_max():
    env = CircularMotionEnv(a_max=4.0, noise_std=0.0)
    env.reset(seed=0)
    env.step(np.array([50.0, -50.0]))
    np.testing.assert_allclose(env.manifold_state()["dq"], [0.04, -0.04])


def test_wrong_action_shape_raises():
    env = CircularMotionEnv()
    env.reset(seed=0)
    with pytest.raises(ActionError, match=r"\(2,\)"):
        env.step(np.zeros(1))


def test_non_finite_state_terminates_with_a_flag():
    env = CircularMotionEnv()
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.zeros(2))
    assert not terminated and not info["non_finite_state"]
    _, _, terminated, _, info = env.step(np.array([np.nan, 0.0]))
    assert terminated and info["non_finite_state"]


@pytest.mark.parametrize("q, dq, name", [((0.0,), (0.0, 0.0), "q"), ((0.0, 0.0), (np.inf, 0.0), "dq")])
def test_set_state_rejects_bad_input(q, dq, name):
    env = CircularMotionEnv()
    env.reset(seed=0)
    with pytest.raises(StateError, match=rf"\b{name} must"):
        env.set_state(q, dq)


# -- noise ---------------------------------------------------------------------

def rollout(seed, n=50):
    env = gym.make(ENV_ID, random_goal=True)
    obs, info = env.reset(seed=seed)
    actions = np.random.default_rng(123).uniform(-10, 10, size=(n, 2)).astype(np.float32)
    trace = [(obs, info)]
    for a in actions:
        obs, _, _, _, info = env.step(a)
        trace.append((obs, info))
    return trace


def test_same_seed_reproduces_observations_and_infos():
    first, second = rollout(7), rollout(7)
    for (obs_a, info_a), (obs_b, info_b) in zip(first, second):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert info_a["cost"] == info_b["cost"]
        assert info_a["constraints"] == info_b["constraints"]
        np.testing.assert_array_equal(info_a["measurement"], info_b["measurement"])


def test_different_seeds_differ():
    first, second = rollout(7), rollout(8)
    assert not np.array_equal(first[0][0][4:6], second[0][0][4:6])  # random goal
    assert all(not np.array_equal(a[6:8], b[6:8]) for (a, _), (b, _) in zip(first, second))
    assert all(a["cost"] != b["cost"] for (_, a), (_, b) in zip(first, second))


def test_measurement_is_independent_of_the_cost_draw():
    mean, std, n = 0.1, 0.05, 20000
    env = CircularMotionEnv(noise_mean=mean, noise_std=std)
    env.reset(seed=3)  # at rest on (-1, 0) with zero action: ||q|| = 1, y = 0
    draws = np.empty((n, 4))
    zero = np.zeros(2)
    for i in range(n):
        _, _, _, _, info = env.step(zero)
        c = info["constraints"]
        draws[i] = (-c["circle"], -0.5 - c["floor"], info["measurement"][0] - 1.0, info["measurement"][1] - 0.5)
    corr = np.corrcoef(draws, rowvar=False)
    np.testing.assert_allclose(corr, np.eye(4), rtol=0, atol=0.03)
    np.testing.assert_allclose(draws.std(axis=0), std, rtol=0.03)
    np.testing.assert_allclose(draws.mean(axis=0), mean, rtol=0, atol=4 * std / math.sqrt(n))


# -- what the safety layer reads -----------------------------------------------

def test_manifold_state_shapes_and_copies():
    env = CircularMotionEnv()
    _, info = env.reset(seed=0)
    state = env.manifold_state()
    shapes = {"q": (2,), "dq": (2,), "x": (0,), "dx": (0,), "p_measured": (2,), "p_nominal": (2,)}
    assert {k: v.shape for k, v in state.items()} == shapes
    assert all(v.dtype == np.float64 for v in state.values())
    np.testing.assert_array_equal(state["q"], [-1.0, 0.0])
    np.testing.assert_array_equal(state["p_measured"], info["measurement"])
    np.testing.assert_array_equal(state["p_nominal"], [1.0, 0.5])
    state["q"][:] = 5.0
    np.testing.assert_array_equal(env.manifold_state()["q"], [-1.0, 0.0])


def test_constraint_set_matches_the_true_constraints():
    env = CircularMotionEnv(noise_mean=0.01, noise_std=0.05)
    env.reset(seed=0)
    z = np.array([[1.2, -0.8], [0.0, 0.0]])
    env.np_random = FixedNormals(z)
    env.set_state((0.3, -0.6), (0.0, 0.0))
    _, _, _, _, info = env.step(np.zeros(2))
    eps = 0.01 + 0.05 * z[0]

    cs = env.constraint_set()
    assert cs.names == ["circle", "floor"]
    assert cs["circle"].is_equality and not cs["floor"].is_equality
    for name, e in zip(cs.names, eps):
        assert cs[name].noise.moments() == pytest.approx((-0.01, 0.05))
        f = ca.Function(name, [cs.q, cs.p], [cs[name].expr])
        # The nominal expression at p = nominal, plus its additive noise -eps, is the true constraint.
        nominal = float(f(env.manifold_state()["q"], [1.0, 0.5]))
        assert nominal - e == pytest.approx(info["constraints"][name])


# -- rendering -----------------------------------------------------------------

def test_rgb_array_frame_follows_the_mass():
    env = CircularMotionEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (400, 400, 3)
    env.set_state((0.0, 1.0), (0.0, 0.0))
    moved = env.render()
    assert moved.shape == frame.shape
    assert not np.array_equal(frame, moved)
    env.close()


def test_render_without_mode_returns_none():
    env = CircularMotionEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
