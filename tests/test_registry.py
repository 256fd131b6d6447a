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


def test_roscom_without_a_margin_is_the_untightened_layer_on_nominal_parameters():
    """risk="none" on roscom-ppo: ATACOM's manifold (no margin) with ROSCOM's nominal parameters."""
    from roscom_opt.experiments.registry import algorithm_spec

    bare = algorithm_spec("roscom-ppo").make_env(TrainConfig(risk="none"))
    atacom = algorithm_spec("atacom-ppo").make_env(TrainConfig())
    assert bare.parameters == "nominal" and atacom.parameters == "measured"
    np.testing.assert_array_equal(bare.layer.manifold.offsets, atacom.layer.manifold.offsets)
    tightened = algorithm_spec("roscom-ppo").make_env(TrainConfig())
    assert tightened.layer.manifold.bounds["floor"][1] < bare.layer.manifold.bounds["floor"][1]
