"""PlantTask: a user's system as a task: exact plant, declared noise, and both environment checkers."""
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from scipy import stats
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from roscom_opt.errors import InvalidParameterError, StateError
from roscom_opt.plant_task import PlantTask, integrate
from roscom_opt.system_file import load_system
from roscom_opt.wrappers import SafeActionWrapper

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "three_link_arm.py"


@pytest.fixture
def system():
    return load_system(EXAMPLE)


def test_integrate_is_the_exact_plant():
    q, dq, u = np.array([1.0, 2.0]), np.array([0.5, -1.0]), np.array([3.0, 4.0])
    np.testing.assert_allclose(integrate("velocity", q, dq, u, 0.1)[0], q + 0.1 * u)
    qn, dqn = integrate("acceleration", q, dq, u, 0.1)
    np.testing.assert_allclose(qn, q + 0.1 * dq + 0.005 * u)  # the zero-order hold: exact for constant u
    np.testing.assert_allclose(dqn, dq + 0.1 * u)


def test_both_checkers_pass_bare_and_wrapped(system):
    gym_check_env(PlantTask(system), skip_render_check=True)
    sb3_check_env(PlantTask(system), warn=False)
    wrapped = SafeActionWrapper(PlantTask(system), system.layer())
    gym_check_env(wrapped, skip_render_check=True)
    sb3_check_env(wrapped, warn=False)


def test_true_values_carry_the_declared_noise(system):
    """The reported wall value minus its noise-free value is N(0, 0.02^2): mean and std within their CIs."""
    task = PlantTask(system)
    task.reset(seed=0)
    values = task.system.manifold.functions["constraint_values"]
    draws = []
    for _ in range(4000):
        _, _, _, _, info = task.step(np.zeros(3))
        nominal = np.asarray(values(task.manifold_state()["q"], [], [])).ravel()
        draws.append(info["constraints"]["wall"] - nominal[1])
    draws = np.array(draws)
    n = draws.size
    assert abs(draws.mean()) < stats.norm.ppf(0.9995) * 0.02 / np.sqrt(n)
    lo, hi = (np.sqrt((n - 1) * draws.var(ddof=1) / stats.chi2.ppf(p, n - 1)) for p in (0.9995, 0.0005))
    assert lo < 0.02 < hi


def test_a_noise_law_replaces_the_gaussian_with_the_same_moments(system):
    task = PlantTask(system, noise_law="uniform")
    task.reset(seed=1)
    draws = [task.step(np.zeros(3))[4]["constraints"]["joint0"] for _ in range(10)]
    assert len(set(draws)) == 1  # joint0 is deterministic: no noise whatever the law
    walls = np.array([task.step(np.zeros(3))[4]["constraints"]["wall"] for _ in range(3000)])
    spread = walls.max() - walls.min()
    assert spread <= 2 * np.sqrt(3) * 0.02 + 1e-12  # a uniform law of std 0.02 has this support
    with pytest.raises(InvalidParameterError, match="noise_law"):
        PlantTask(system, noise_law="cauchy")


def test_a_users_plant_is_used_and_checked(tmp_path):
    text = EXAMPLE.read_text() + "\ndef plant(q, dq, u, dt, rng):\n    return q + 0.5 * dt * u, u\n"
    path = tmp_path / "slow_arm.py"
    path.write_text(text)
    task = PlantTask(load_system(path))
    task.reset(seed=0)
    q0 = task.manifold_state()["q"]
    task.step(np.ones(3))
    np.testing.assert_allclose(task.manifold_state()["q"], q0 + 0.005)
    path.write_text(EXAMPLE.read_text() + "\ndef plant(q, dq, u, dt, rng):\n    return q * float('nan'), dq\n")
    task = PlantTask(load_system(path))
    task.reset(seed=0)
    with pytest.raises(StateError, match="plant\\(\\) returned a non-finite state"):
        task.step(np.zeros(3))


def test_episodes_truncate_and_restart_at_q0(system):
    task = PlantTask(system, max_episode_steps=3)
    task.reset(seed=0)
    truncated = [task.step(np.ones(3))[3] for _ in range(3)]
    assert truncated == [False, False, True]
    task.reset()
    np.testing.assert_array_equal(task.manifold_state()["q"], system.q0)
