"""roscom_opt.adapt: any env gets the task interface; every value its functions return is checked."""
import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import roscom_opt as ro
from roscom_opt.errors import ActionError, InvalidParameterError, StateError

STEP, DT = 0.1, 0.05  # the slider's largest position step per env.step, and the period the user states


class Slider(gym.Env):
    """A point in the plane whose action moves it by up to STEP per step; it states no dt of its own."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = np.zeros(2)
        return self.position.copy(), {}

    def step(self, action):
        assert self.action_space.contains(action)
        self.position = self.position + STEP * np.asarray(action, dtype=float)
        return self.position.copy(), -float(np.sum(self.position ** 2)), False, False, {"cost": 0.0}


def wall_set(noise=0.02):
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_inequality("wall", q[0] - 0.5, noise=ro.Gaussian(0.0, noise))
    return cs


def adapted(env=None, **overrides):
    options = dict(constraints=wall_set(), q=lambda e: e.unwrapped.position, to_action=lambda u, e: u * DT / STEP,
                   dt=DT, velocity_limit=STEP / DT)
    return ro.adapt(env or Slider(), **{**options, **overrides})


def test_an_adapted_env_is_driven_by_the_layer_and_keeps_its_constraint():
    env = ro.make_safe_env(adapted(), risk="cvar", eta=0.99)
    assert isinstance(env, ro.SafeActionWrapper)
    env.reset(seed=0)
    env.action_space.seed(0)
    furthest = -np.inf
    for _ in range(500):
        env.step(env.action_space.sample())
        furthest = max(furthest, env.unwrapped.position[0])
    stop = 0.5 + env.layer.manifold.bounds["wall"][1]  # q0 - 0.5 <= b: the wall less the CVaR margin
    assert stop - 0.05 < furthest <= stop + 1e-9
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env)


def test_the_adapter_states_the_task_interface():
    env = adapted()
    assert env.command_level == "velocity" and env.dt == DT
    np.testing.assert_array_equal(env.velocity_limit, [STEP / DT] * 2)
    assert env.action_space == gym.spaces.Box(-STEP / DT, STEP / DT, (2,), np.float64)
    env.reset(seed=0)
    state = env.manifold_state()
    assert set(state) == {"q", "dq", "x", "dx", "p_measured", "p_nominal"}
    assert state["x"].size == state["p_nominal"].size == 0
    env.step(np.array([1.0, -1.0]))  # at the velocity level dq is the last command, unless dq= is given
    np.testing.assert_allclose(env.manifold_state()["dq"], [1.0, -1.0])
    np.testing.assert_allclose(env.unwrapped.position, [DT, -DT])


def test_a_wrapper_that_carries_the_interface_is_found_inside_others():
    env = gym.wrappers.TimeLimit(adapted(), max_episode_steps=7)
    safe = ro.make_safe_env(env)
    safe.reset(seed=0)
    for _ in range(7):
        *_, truncated, _ = safe.step(safe.action_space.sample())
    assert truncated


def test_a_wrapper_that_rescales_the_commands_outside_the_task_is_refused():
    env = gym.wrappers.RescaleAction(adapted(), -1.0, 1.0)
    with pytest.raises(InvalidParameterError, match="changes the action space"):
        ro.make_safe_env(env)


def test_an_env_without_the_interface_is_pointed_to_adapt():
    with pytest.raises(InvalidParameterError, match=r"Slider cannot be wrapped.*roscom_opt.adapt"):
        ro.make_safe_env(Slider())


def test_q_of_the_wrong_length_is_named():
    env = adapted(q=lambda e: np.r_[e.unwrapped.position, 0.0])
    env.reset(seed=0)
    with pytest.raises(StateError, match=r"^q returned 3 values; the constraints have 2"):
        env.manifold_state()
    with pytest.raises(StateError, match=r"^q returned"):
        ro.make_safe_env(env).reset(seed=0)


def test_an_action_outside_the_envs_space_is_named():
    env = adapted(to_action=lambda u, e: u)  # forgets to scale: 2 m/s is not an action in [-1, 1]
    env.reset(seed=0)
    with pytest.raises(ActionError, match=r"to_action returned an action outside the env's action space: element 0"):
        env.step(np.array([2.0, 0.0]))
    env.step(np.array([0.5, 0.0]))  # inside: passes


def test_round_off_at_the_bound_is_put_back_on_it():
    env = adapted(to_action=lambda u, e: u * DT / STEP * (1 + 1e-12))
    env.reset(seed=0)
    env.step(np.array([STEP / DT, -STEP / DT]))  # Slider asserts the action is in its space
    np.testing.assert_allclose(env.unwrapped.position, [STEP, -STEP])


def test_a_missing_or_contradicting_dt_is_named():
    with pytest.raises(InvalidParameterError, match=r"^dt is required: Slider does not state"):
        adapted(dt=None)
    stating = Slider()
    stating.dt = 0.02
    assert adapted(stating, dt=None).dt == 0.02
    with pytest.raises(InvalidParameterError, match=r"dt=0.05 contradicts the env's own step period"):
        adapted(stating, dt=0.05)
    with pytest.raises(InvalidParameterError, match=r"^dt must be finite and > 0"):
        adapted(dt=-1.0)


def test_limits_are_required_where_the_env_does_not_bound_the_command():
    with pytest.raises(InvalidParameterError, match=r"^velocity_limit is required: with to_action"):
        adapted(velocity_limit=None)
    native = adapted(to_action=None, velocity_limit=None)  # the env's own box is the command
    np.testing.assert_array_equal(native.velocity_limit, [1.0, 1.0])
    with pytest.raises(InvalidParameterError, match=r"^acceleration_limit is required"):
        adapted(level="acceleration", dq=lambda e: np.zeros(2))
    with pytest.raises(InvalidParameterError, match=r"^dq is required at the acceleration level"):
        adapted(level="acceleration", acceleration_limit=5.0)
    with pytest.raises(InvalidParameterError, match=r"^velocity_limit must be > 0"):
        adapted(velocity_limit=[1.0, -1.0])


def test_x_and_p_are_required_where_the_constraints_have_them():
    q, x, p = ca.SX.sym("q", 2), ca.SX.sym("x", 1), ca.SX.sym("p", 1)
    cs = ro.ConstraintSet(q, x=x, p=p)
    cs.add_inequality("wall", q[0] - x[0] - p[0])
    with pytest.raises(InvalidParameterError, match=r"have 1 x variables: give x\(env\)"):
        adapted(constraints=cs)
    with pytest.raises(InvalidParameterError, match=r"have 1 parameters: give p"):
        adapted(constraints=cs, x=lambda e: [0.1])
    env = adapted(constraints=cs, x=lambda e: [0.1], p=[0.4], p_measured=lambda e: [0.41])
    env.reset(seed=0)
    state = env.manifold_state()
    assert state["p_nominal"].tolist() == [0.4] and state["p_measured"].tolist() == [0.41]
    assert state["dx"].tolist() == [0.0]
    env = adapted(constraints=cs, x=lambda e: [0.1], p=[0.4], p_measured=lambda e: [0.4, 0.0])
    env.reset(seed=0)
    with pytest.raises(StateError, match=r"^p_measured returned 2 values"):
        env.manifold_state()


def test_bad_arguments_are_named():
    with pytest.raises(InvalidParameterError, match=r"^constraints must be a ConstraintSet"):
        adapted(constraints="wall")
    with pytest.raises(InvalidParameterError, match=r"^q must be a function of the env"):
        adapted(q=np.zeros(2))
    with pytest.raises(InvalidParameterError, match=r"^level must be one of"):
        adapted(level="torque")
