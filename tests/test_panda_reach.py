"""roscom/PandaReachTable-v0: panda-gym's reach with a noisy table row, as the sweep's algorithms build it."""
import numpy as np
import pytest

pytest.importorskip("panda_gym")

from roscom_opt.experiments.config import TrainConfig  # noqa: E402
from roscom_opt.experiments.registry import algorithm_spec  # noqa: E402


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("algo", ["roscom-ppo", "ppo"])
def test_each_algorithm_gets_the_task_with_its_true_noisy_row(algo):
    config = TrainConfig.for_env("panda_reach", algo=algo, seed=0)
    assert config.n_steps == 1000 and config.net_arch == [64, 64]
    env = algorithm_spec(algo).make_env(config)
    obs, info = env.reset(seed=0)
    assert obs.ndim == 1 and set(info["constraints"]) == {"above_table"}
    env.action_space.seed(0)
    costs, values = [], []
    for _ in range(60):
        obs, _, terminated, truncated, info = env.step(env.action_space.sample())
        values.append(info["constraints"]["above_table"])
        costs.append(info["cost"])
        if terminated or truncated:
            env.reset()
    assert costs == [max(v, 0.0) for v in values]
    # The row is clearance + table + eps - z: at the start z = 0.197 m, so it is about 0.05 - 0.197.
    assert -0.3 < np.median(values) < 0.0
    if algo == "roscom-ppo":
        assert env.layer.manifold.n_rows == 8 and env.action_space.shape == (env.layer.action_dim,)
