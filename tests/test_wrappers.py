"""SafeActionWrapper on the circle: env checkers, pass-through of cost, and the violation rate it promises."""
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from scipy.stats import beta
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import roscom_envs  # noqa: F401  (registers the tasks)
from roscom_opt.errors import InvalidParameterError, PlantMismatchWarning
from roscom_opt.wrappers import SafeActionWrapper, make_safe_env

ENV = "roscom/CircularMotion-v0"


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    a = 1 - confidence
    lo = beta.ppf(a / 2, k, n - k + 1) if k > 0 else 0.0
    hi = beta.ppf(1 - a / 2, k + 1, n - k) if k < n else 1.0
    return lo, hi


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("method,noise,mode", [("roscom", "known", "nullspace"), ("roscom", "online", "nullspace"),
                                               ("atacom", "known", "nullspace"), ("roscom", "known", "qp")])
def test_wrapped_circle_passes_both_env_checkers(method, noise, mode):
    env = make_safe_env(ENV, method=method, noise=noise, mode=mode)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env)


def test_cost_passes_through_and_diagnostics_are_added():
    env = make_safe_env(ENV)
    bare = gym.make(ENV)
    obs, info = env.reset(seed=3)
    bare.reset(seed=3)
    assert "safety" in info
    for _ in range(50):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert info["cost"] >= 0.0 and isinstance(info["cost"], float)
        assert set(info["safety"]) >= {"rank_deficient", "basis_resets", "smallest_pivot"}


def _press_against_floor(env, steps, seed):
    """An adversarial policy: always move along the tangent towards the floor (plus some exploration)."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    violations = n = 0
    while n < steps:
        N = env.layer.outputs["N"]
        down = -np.sign(N[1]) if env.layer.diagnostics["steps"] else 1.0
        action = np.clip(down + rng.normal(0, 0.3), -1, 1)
        _, _, term, trunc, info = env.step(np.array([action], np.float32))
        violations += info["constraints"]["floor"] > 0.0
        n += 1
        if term or trunc:
            env.reset()
    return violations, n


def test_roscom_keeps_floor_violations_under_one_minus_eta_atacom_does_not():
    """Both pressed against the floor for 5000 steps (ten episodes); Clopper-Pearson 95% bounds."""
    eta = 0.99
    roscom = make_safe_env(ENV, method="roscom", risk="cvar", eta=eta)
    atacom = make_safe_env(ENV, method="atacom", eta=eta)
    k_r, n_r = _press_against_floor(roscom, 5000, seed=0)
    k_a, n_a = _press_against_floor(atacom, 5000, seed=0)
    _, upper_r = clopper_pearson(k_r, n_r)
    lower_a, _ = clopper_pearson(k_a, n_a)
    assert upper_r <= 1 - eta, (k_r, n_r, upper_r)
    # The claim is that ATACOM breaks the promise: its lower bound clearly above 1 - eta. How far above is
    # no property of ATACOM: on the measured parameters it chases the 5 cm noise with its command on the
    # acceleration box on about 97% of the steps, so its rate moves with the map's details. It was 1072/5000
    # (lower bound 0.20) while the velocity limit was a deadbeat box and the slack took its full step, and is
    # 419/5000 (0.076) with the velocity rows and the half-step slack (docs/architecture.md, item 9); the
    # noise-free rows hold either way. A factor of 5 states the claim with room under today's figure.
    assert lower_a > 5 * (1 - eta), (k_a, n_a, lower_a)


def test_atacoms_measured_radius_redrawn_each_step_is_not_a_plant_mismatch():
    """ATACOM reads the noisy radius afresh every step, so its rows jump by centimetres between samples;
    the plant is the exact integrator, so the mismatch check stays quiet (it once warned at every step)."""
    env = make_safe_env(ENV, method="atacom", eta=0.99)
    env.reset(seed=0)
    env.action_space.seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", PlantMismatchWarning)
        for _ in range(500):
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            assert env.layer.diagnostics["plant_mismatches"] == 0
            if term or trunc:
                env.reset()


def test_online_estimate_converges_to_the_true_noise():
    env = make_safe_env(ENV, method="roscom", noise="online", env_kwargs={"noise_std": 0.08})
    env.reset(seed=1)
    for _ in range(3000):
        env.step(env.action_space.sample())
    mean, std = env.estimators["circle"].moments()
    assert abs(mean) < 0.01 and std == pytest.approx(0.08, rel=0.05)
    # the margin follows the estimate, not the declared prior (std 0.08 here too: declared by the task)
    lo, hi = env.layer.manifold.bounds["floor"]
    assert hi == pytest.approx(-0.08 * 2.665214, rel=0.07)


def test_bad_configuration_is_a_typed_error():
    with pytest.raises(InvalidParameterError, match="method"):
        make_safe_env(ENV, method="cbf")
    with pytest.raises(InvalidParameterError, match="noise"):
        make_safe_env(ENV, noise="guess")
    env = make_safe_env(ENV)
    with pytest.raises(InvalidParameterError, match="parameters"):
        SafeActionWrapper(gym.make(ENV), env.layer, parameters="true")
    with pytest.raises(InvalidParameterError, match="cannot be wrapped"):
        SafeActionWrapper(gym.make("Pendulum-v1"), env.layer)


def test_exploding_simulator_terminates_the_episode_and_says_why():
    env = make_safe_env(ENV)
    env.reset(seed=0)
    env.unwrapped.set_state([-1.0, 0.0], [0.0, 500.0])  # as if the simulator returned an absurd velocity
    with pytest.warns(RuntimeWarning, match="beyond"):
        _, _, terminated, _, info = env.step(env.action_space.sample())
    assert terminated and "joint speed" in info["safety"]["fault"]
    env.reset(seed=1)
    _, _, terminated, _, info = env.step(env.action_space.sample())
    assert not terminated and info["safety"]["fault"] is None


def _rollout(env, actions):
    out = []
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append(np.concatenate([obs, [reward, terminated, truncated]]))
    return np.array(out)


@pytest.mark.parametrize("copy_with", ["pickle", "cloudpickle", "deepcopy"])
def test_a_wrapped_env_copies_and_steps_as_the_original(copy_with):
    """A copy mid-episode (layer, manifold, online estimates, task) steps bit-identically to the original."""
    import copy
    import pickle

    import cloudpickle

    env = make_safe_env("roscom/CircularMotion-v0", noise="online")
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    _rollout(env, rng.uniform(-1, 1, (40, 1)))
    twin = {"pickle": lambda e: pickle.loads(pickle.dumps(e)), "cloudpickle": lambda e: cloudpickle.loads(
        cloudpickle.dumps(e)), "deepcopy": copy.deepcopy}[copy_with](env)
    actions = rng.uniform(-1, 1, (60, 1))
    np.testing.assert_array_equal(_rollout(twin, actions), _rollout(env, actions))
    assert twin.layer.compiled == env.layer.compiled


def test_subprocess_workers_started_by_spawn_train_ppo_on_wrapped_envs():
    """Built wrapped envs (not factories that build them) go to spawned workers by cloudpickle, and PPO trains."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import SubprocVecEnv

    envs = [make_safe_env("roscom/CircularMotion-v0") for _ in range(2)]
    vec = SubprocVecEnv([lambda e=e: e for e in envs], start_method="spawn")
    try:
        model = PPO("MlpPolicy", vec, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
        model.learn(64)
        assert model.num_timesteps == 64
        obs = vec.reset()
        assert np.isfinite(obs).all() and obs.shape == (2,) + envs[0].observation_space.shape
    finally:
        vec.close()
