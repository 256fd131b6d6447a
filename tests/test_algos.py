"""Safe-RL baselines: CPO's and PCPO's step maths against numeric solvers, cost handling, training, save/load."""
import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from scipy.optimize import minimize
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from roscom_opt.algos import ALGORITHMS, CPO, PCPO, PPOLagrangian
from roscom_opt.algos.rollout import CostRolloutBuffer, EpisodeCosts
from roscom_opt.algos.trust_region_steps import CPOCase, cpo_step, natural_gradient_step, pcpo_step
from roscom_opt.errors import InvalidParameterError


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    # The networks are tiny: a second intra-op thread only adds contention, tens of times slower on a busy machine.
    previous = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(previous)


# -- the linearised trust-region problems ----------------------------------------------------

def trust_region_problem(seed: int, kind: str):
    """Random SPD H (2-6 dims), g, b, delta, and c chosen to land in the case named by ``kind``."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    m = rng.normal(size=(n, n))
    H = m @ m.T + 0.1 * np.eye(n)
    g, b = rng.normal(size=n), rng.normal(size=n)
    delta = float(rng.uniform(0.005, 0.05))
    h_inv = np.linalg.inv(H)
    trpo = natural_gradient_step(g, h_inv @ g, delta)
    # Orient b so that the reward step raises the cost ("slack": lowers it).
    if (b @ trpo < 0) != (kind == "slack"):
        b = -b
    reach = np.sqrt(2 * delta * (b @ h_inv @ b))  # largest change of b.x inside the trust region
    c = {"inactive": -1.5 * reach, "active": -0.5 * (b @ trpo), "slack": -0.5 * reach,
         "recovery": 0.5 * reach, "infeasible": 1.5 * reach}[kind]
    return g, b, H, h_inv, float(c), delta


def slsqp(objective: np.ndarray, constraints: list[dict], n: int, starts: list[np.ndarray]) -> np.ndarray:
    """Minimiser of objective.x under the constraints, best feasible result over the starts."""
    best = None
    for x0 in starts:
        res = minimize(lambda x: objective @ x, x0, jac=lambda x: objective, method="SLSQP",
                       constraints=constraints, options={"ftol": 1e-14, "maxiter": 1000})
        feasible = all(con["fun"](res.x) >= -1e-10 for con in constraints)
        if feasible and (best is None or res.fun < best.fun):
            best = res
    assert best is not None, "SLSQP found no feasible point"
    return best.x


def brute_force_cpo(g, b, H, c, delta, seed):
    rng = np.random.default_rng(seed)
    trust_region = {"type": "ineq", "fun": lambda x: 2 * delta - x @ H @ x, "jac": lambda x: -2 * H @ x}
    half_space = {"type": "ineq", "fun": lambda x: -(b @ x + c), "jac": lambda x: -b}
    boundary_point = -c / (b @ np.linalg.solve(H, b)) * np.linalg.solve(H, b)
    starts = [0.01 * rng.normal(size=len(g)) for _ in range(5)] + [boundary_point]
    return slsqp(-g, [trust_region, half_space], len(g), starts)


EXPECTED_CASE = {"inactive": CPOCase.INACTIVE, "active": CPOCase.ACTIVE, "slack": CPOCase.ACTIVE,
                 "recovery": CPOCase.RECOVERY}


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("kind", list(EXPECTED_CASE))
def test_cpo_dual_step_matches_a_brute_force_solution(kind, seed):
    g, b, H, h_inv, c, delta = trust_region_problem(seed, kind)
    step = cpo_step(g, b, h_inv @ g, h_inv @ b, c, delta)
    expected = brute_force_cpo(g, b, H, c, delta, seed)
    assert step.case == EXPECTED_CASE[kind]
    np.testing.assert_allclose(step.direction, expected, atol=1e-5 * np.abs(expected).max())
    if kind == "active":
        assert step.nu > 0 and b @ step.direction + c == pytest.approx(0.0, abs=1e-9)  # the constraint binds
    if kind in ("inactive", "slack"):
        np.testing.assert_allclose(step.direction, natural_gradient_step(g, h_inv @ g, delta), rtol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_cpo_infeasible_case_takes_the_recovery_step(seed):
    g, b, H, h_inv, c, delta = trust_region_problem(seed, "infeasible")
    step = cpo_step(g, b, h_inv @ g, h_inv @ b, c, delta)
    trust_region = {"type": "ineq", "fun": lambda x: 2 * delta - x @ H @ x, "jac": lambda x: -2 * H @ x}
    rng = np.random.default_rng(seed)
    steepest_cost_descent = slsqp(b, [trust_region], len(b), [0.01 * rng.normal(size=len(b)) for _ in range(5)])
    recovery = -np.sqrt(2 * delta / (b @ h_inv @ b)) * (h_inv @ b)
    assert step.case == CPOCase.INFEASIBLE
    np.testing.assert_allclose(step.direction, recovery, rtol=1e-12)
    np.testing.assert_allclose(step.direction, steepest_cost_descent, atol=1e-5 * np.abs(recovery).max())


def test_cpo_step_takes_torch_vectors_and_ignores_a_zero_cost_gradient():
    g, b, H, h_inv, c, delta = trust_region_problem(0, "active")
    as_numpy = cpo_step(g, b, h_inv @ g, h_inv @ b, c, delta).direction
    as_torch = cpo_step(*(th.as_tensor(v) for v in (g, b, h_inv @ g, h_inv @ b)), c, delta).direction
    assert isinstance(as_torch, th.Tensor)
    np.testing.assert_allclose(as_torch.numpy(), as_numpy, rtol=1e-12)
    zero = np.zeros_like(b)
    step = cpo_step(g, zero, h_inv @ g, zero, 3.0, delta)
    assert step.case == CPOCase.INACTIVE
    np.testing.assert_allclose(step.direction, natural_gradient_step(g, h_inv @ g, delta))


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("kind", ["active", "recovery"])
@pytest.mark.parametrize("metric", ["kl", "l2"])
def test_pcpo_projection_matches_a_numeric_projection(metric, kind, seed):
    g, b, H, h_inv, c, delta = trust_region_problem(seed, kind)
    step = pcpo_step(g, b, h_inv @ g, h_inv @ b, c, delta, metric)
    reward_step = natural_gradient_step(g, h_inv @ g, delta)
    metric_matrix = H if metric == "kl" else np.eye(len(g))
    res = minimize(lambda y: (y - reward_step) @ metric_matrix @ (y - reward_step), reward_step,
                   jac=lambda y: 2 * metric_matrix @ (y - reward_step), method="SLSQP",
                   constraints=[{"type": "ineq", "fun": lambda y: -(b @ y + c), "jac": lambda y: -b}],
                   options={"ftol": 1e-16, "maxiter": 1000})
    assert step.projected
    np.testing.assert_allclose(step.direction, res.x, atol=1e-6 * np.abs(res.x).max())
    assert b @ step.direction + c == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("metric", ["kl", "l2"])
def test_pcpo_keeps_a_feasible_reward_step(metric):
    g, b, H, h_inv, c, delta = trust_region_problem(1, "slack")
    step = pcpo_step(g, b, h_inv @ g, h_inv @ b, c, delta, metric)
    assert not step.projected
    np.testing.assert_array_equal(step.direction, natural_gradient_step(g, h_inv @ g, delta))


# -- costs from the environments ---------------------------------------------------------------

def test_episode_costs_read_each_envs_info_with_zero_where_absent():
    costs = EpisodeCosts(n_envs=2, window_size=10)
    costs.record([{"cost": 1.0}, {}], np.array([False, False]))
    costs.record([{"cost": 2.0}, {"cost": 0.5}], np.array([True, False]))
    costs.record([{}, {"cost": 1.5, "terminal_observation": np.ones(3), "TimeLimit.truncated": True}],
                 np.array([False, True]))
    np.testing.assert_array_equal(np.stack(costs.step_costs), [[1.0, 0.0], [2.0, 0.5], [0.0, 1.5]])
    assert costs.finished == [(3.0, 2), (2.0, 3)]
    assert list(costs.window) == [3.0, 2.0]
    assert [(step, env) for step, env, _ in costs.truncations] == [(2, 1)]
    assert costs.rollout_mean() == (2.5, 2.5)
    costs.start_rollout()
    assert costs.rollout_mean() == (0.0, 1.0)  # only env 0's unfinished episode: no cost yet, one step


def test_reward_advantages_match_stable_baselines3():
    obs_space, act_space = gym.spaces.Box(-1, 1, (2,)), gym.spaces.Box(-1, 1, (1,))
    ours, theirs = (cls(8, obs_space, act_space, device="cpu", gamma=0.9, gae_lambda=0.8, n_envs=3)
                    for cls in (CostRolloutBuffer, RolloutBuffer))
    rng = np.random.default_rng(0)
    for step in range(8):
        args = (rng.normal(size=(3, 2)), rng.normal(size=(3, 1)), rng.normal(size=3), rng.random(3) < 0.3,
                th.as_tensor(rng.normal(size=3)), th.as_tensor(rng.normal(size=3)))
        ours.add(*args)
        theirs.add(*args)
    last_values, dones = th.as_tensor(rng.normal(size=3)), np.array([True, False, False])
    ours.compute_returns_and_advantage(last_values, dones)
    theirs.compute_returns_and_advantage(last_values, dones)
    np.testing.assert_allclose(ours.advantages, theirs.advantages, rtol=1e-6)
    np.testing.assert_allclose(ours.returns, theirs.returns, rtol=1e-6)


class _Clocked(gym.Env):
    """One action in [-1, 1]; the observation is the time step, reset to 0."""

    observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}


class ThresholdBandit(_Clocked):
    """Reward = action in [-1, 1], cost 1 on every step whose action exceeds 0.2; 20 steps, time observed.

    The reward-greedy policy (action 1) costs 20 per episode.
    """

    horizon = 20

    def step(self, action):
        a = float(np.clip(action[0], -1.0, 1.0))
        self.t += 1
        return np.array([self.t / self.horizon], np.float32), a, self.t >= self.horizon, False, {"cost": float(a > 0.2)}


class ConstantCost(_Clocked):
    """Cost 1 every step, cut off (truncated, not terminated) after 5 steps."""

    def step(self, action):
        self.t += 1
        return np.array([self.t / 10], np.float32), 0.0, False, self.t >= 5, {"cost": 1.0}


def test_costs_of_truncated_episodes_are_bootstrapped_with_the_cost_critic():
    model = CPO("MlpPolicy", make_vec_env(ConstantCost, n_envs=1, seed=0), n_steps=5, batch_size=5, seed=0,
                device="cpu")
    _, callback = model._setup_learn(5)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=5)
    terminal_value = model.cost_critic(th.tensor([[0.5]])).item()
    np.testing.assert_allclose(model.rollout_buffer.costs[:, 0], [1, 1, 1, 1, 1 + model.gamma * terminal_value],
                               rtol=1e-6)
    assert model._episode_costs.finished == [(5.0, 5)]  # the statistics keep the raw cost


def test_the_buffer_holds_each_steps_own_cost():
    model = PPOLagrangian("MlpPolicy", make_vec_env(ThresholdBandit, n_envs=4, seed=0), n_steps=30, batch_size=60,
                          seed=0, device="cpu")
    model.learn(120)
    buffer = model.rollout_buffer
    np.testing.assert_array_equal(buffer.costs.flatten(), (buffer.actions[:, 0] > 0.2).astype(np.float32))


# -- training on the constrained bandit -------------------------------------------------------

COST_LIMIT = 5.0
BUDGET = 6000  # 15 updates of 400 steps (20 envs x 20 steps)


def train_on_bandit(cls, **kwargs):
    model = cls("MlpPolicy", make_vec_env(ThresholdBandit, n_envs=20, seed=0), n_steps=20, batch_size=200,
                seed=0, device="cpu", **kwargs)
    return model.learn(BUDGET)


def mean_episode_cost(model, n_episodes=100) -> float:
    """Expected episode cost of the stochastic policy, the quantity the constraint bounds."""
    env = make_vec_env(ThresholdBandit, n_envs=n_episodes, seed=123)
    obs, total = env.reset(), np.zeros(n_episodes)
    for _ in range(ThresholdBandit.horizon):
        obs, _, _, infos = env.step(model.predict(obs, deterministic=False)[0])
        total += [info["cost"] for info in infos]
    return float(total.mean())


SAFE_RUNS = {
    # A faster multiplier than SafePO's default 0.035, so that it prices the limit within the short budget.
    "ppo-lag": (PPOLagrangian, {"lagrangian_multiplier_lr": 0.2}),
    "cpo": (CPO, {}),
    "pcpo-kl": (PCPO, {"metric": "kl"}),
    "pcpo-l2": (PCPO, {"metric": "l2"}),
}


@pytest.mark.parametrize("run", list(SAFE_RUNS))
def test_safe_algorithms_end_near_or_under_the_cost_limit(run):
    cls, kwargs = SAFE_RUNS[run]
    model = train_on_bandit(cls, cost_limit=COST_LIMIT, **kwargs)
    # Tolerance: 25 % above the limit (the constraint holds in expectation; 100 episodes estimate it).
    assert mean_episode_cost(model) <= 1.25 * COST_LIMIT


def test_plain_ppo_breaks_the_cost_limit():
    assert mean_episode_cost(train_on_bandit(PPO)) >= 2 * COST_LIMIT


# -- the SB3 API: save/load, logging, callbacks ------------------------------------------------

@pytest.mark.parametrize("name", list(ALGORITHMS))
def test_save_then_load_gives_the_same_policy(name, tmp_path):
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)  # no info["cost"]: every cost is 0
    model = ALGORITHMS[name]("MlpPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu", cost_limit=3.0)
    model.learn(128)
    model.save(tmp_path / "model.zip")
    loaded = ALGORITHMS[name].load(tmp_path / "model.zip", env=env, device="cpu")
    obs = np.random.default_rng(0).uniform(-1, 1, (16, 3)).astype(np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    for saved, restored in zip(model.cost_critic.state_dict().values(), loaded.cost_critic.state_dict().values()):
        assert th.equal(saved, restored)
    assert loaded.cost_limit == 3.0
    assert getattr(loaded, "lagrange_multiplier", None) == getattr(model, "lagrange_multiplier", None)
    loaded.learn(128, reset_num_timesteps=False)
    assert loaded.num_timesteps == 256


@pytest.mark.parametrize("name", list(ALGORITHMS))
def test_discrete_actions(name):
    model = ALGORITHMS[name]("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=64, batch_size=64,
                             seed=0, device="cpu")
    model.learn(128)
    assert model.predict(np.zeros(4, np.float32), deterministic=True)[0] in (0, 1)


class StopAt(BaseCallback):
    def __init__(self, timesteps):
        super().__init__()
        self.timesteps = timesteps

    def _on_step(self) -> bool:
        return self.num_timesteps < self.timesteps


@pytest.mark.parametrize("name, key", [("ppo-lag", "train/lagrange_multiplier"), ("cpo", "train/cpo_case"),
                                       ("pcpo", "train/projected")])
def test_logs_episode_costs_and_obeys_callbacks(name, key, tmp_path):
    model = ALGORITHMS[name]("MlpPolicy", make_vec_env(ThresholdBandit, n_envs=20, seed=0), n_steps=20,
                             batch_size=200, seed=0, device="cpu", cost_limit=COST_LIMIT)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(4000, callback=StopAt(1000))
    assert model.num_timesteps == 1000
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    assert len(rows) == 2  # two whole rollouts logged; the third was cut short
    assert float(rows[0]["rollout/ep_cost_mean"]) > 0
    assert rows[1][key] != ""


@pytest.mark.filterwarnings("ignore:rich is experimental")
def test_progress_bar():
    pytest.importorskip("tqdm")
    pytest.importorskip("rich")
    model = CPO("MlpPolicy", make_vec_env(ThresholdBandit, n_envs=4, seed=0), n_steps=20, batch_size=80, seed=0,
                device="cpu")
    model.learn(160, progress_bar=True)
    assert model.num_timesteps == 160


# -- arguments ---------------------------------------------------------------------------------

def test_registry():
    assert ALGORITHMS == {"ppo-lag": PPOLagrangian, "cpo": CPO, "pcpo": PCPO}


@pytest.mark.parametrize("cls, kwargs, name", [
    (PPOLagrangian, {"cost_limit": -1.0}, "cost_limit"),
    (CPO, {"cost_limit": float("nan")}, "cost_limit"),
    (PCPO, {"cost_limit": -0.1}, "cost_limit"),
    (PPOLagrangian, {"lagrangian_multiplier_lr": -0.1}, "lagrangian_multiplier_lr"),
    (PPOLagrangian, {"lagrangian_multiplier_init": -1.0}, "lagrangian_multiplier_init"),
    (PCPO, {"metric": "l1"}, "metric"),
])
def test_bad_arguments_are_named(cls, kwargs, name):
    with pytest.raises(InvalidParameterError, match=name):
        cls("MlpPolicy", make_vec_env(ThresholdBandit, n_envs=1, seed=0), device="cpu", **kwargs)


def test_dict_observations_are_refused():
    env = make_vec_env(lambda: gym.wrappers.TransformObservation(
        ThresholdBandit(), lambda o: {"t": o}, gym.spaces.Dict({"t": ThresholdBandit.observation_space})), n_envs=1)
    with pytest.raises(InvalidParameterError, match="observation_space"):
        CPO("MultiInputPolicy", env, device="cpu")


def test_step_maths_refuse_a_non_positive_trust_region():
    g, b, H, h_inv, c, _ = trust_region_problem(0, "active")
    with pytest.raises(InvalidParameterError, match="delta"):
        cpo_step(g, b, h_inv @ g, h_inv @ b, c, 0.0)
    with pytest.raises(InvalidParameterError, match="metric"):
        pcpo_step(g, b, h_inv @ g, h_inv @ b, c, 0.01, "l1")
