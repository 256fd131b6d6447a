"""The registries of tasks and algorithms: the built-in names, the bare task's rescaled actions, unknown names."""
import numpy as np
import pytest

import roscom_envs  # noqa: F401  (registers the ids)
from roscom_opt.errors import InvalidParameterError
from roscom_opt.experiments import ALGORITHMS, TrainConfig, train
from roscom_opt.experiments.registry import make_bare_task, make_task

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
]


def test_registry_and_bare_task_rescaled():
    assert {"roscom-ppo", "atacom-ppo", "ppo"} <= set(ALGORITHMS)
    c = TrainConfig(algo="ppo")
    bare = make_bare_task(c)
    assert np.allclose(bare.action_space.low, -1) and np.allclose(bare.action_space.high, 1)
    assert np.allclose(make_task(c).action_space.high, 10.0)  # native accelerations
    with pytest.raises(InvalidParameterError, match="unknown algo"):
        train(TrainConfig(algo="no-such-algo"), run_dir="unused", log=None)
