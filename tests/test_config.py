"""TrainConfig: the paper's Tables I/II as defaults, overrides, typed errors naming the key, config files."""
import json

import pytest

from roscom_opt.errors import InvalidParameterError
from roscom_opt.experiments import TrainConfig
from roscom_opt.experiments.config import read_config_file


def test_table_one_defaults_for_the_circle():
    c = TrainConfig.for_env("circle")
    assert (c.actor_lr, c.critic_lr, c.batch_size, c.gamma) == (3e-4, 3e-4, 64, 0.99)
    assert (c.n_steps, c.epochs, c.clip_range, c.net_arch, c.activation) == (500, 50, 0.1, [32, 32], "relu")
    assert c.eta == 0.99
    assert c.total_timesteps == 50 * 500
    assert TrainConfig() == c  # the plain dataclass defaults are Table I


def test_table_two_defaults_for_air_hockey_and_overrides():
    c = TrainConfig.for_env("air_hockey")
    assert (c.n_steps, c.epochs, c.net_arch) == (3000, 200, [64, 64])
    assert (c.actor_lr, c.batch_size, c.gamma, c.clip_range) == (3e-4, 64, 0.99, 0.1)
    c = TrainConfig.for_env("air_hockey", epochs=3, total_steps=7000)
    assert c.epochs == 3 and c.total_timesteps == 7000 and c.n_rollouts == 3


@pytest.mark.parametrize("data, key", [
    ({"learning_rate": 1e-3}, "learning_rate"),
    ({"batch_size": 64.0}, "batch_size"),
    ({"batch_size": True}, "batch_size"),
    ({"gamma": "0.99"}, "gamma"),
    ({"net_arch": [32, "32"]}, "net_arch"),
    ({"risk": 3}, "risk"),
    ({"total_steps": 1.5}, "total_steps"),
    ({"risk": "worst"}, "risk"),
    ({"gamma": 1.5}, "gamma"),
])
def test_bad_keys_and_types_name_the_key(data, key):
    with pytest.raises(InvalidParameterError, match=repr(key)):
        TrainConfig.from_dict(data)


def test_config_files_toml_and_json(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('[train]\nenv = "circle"\nalgo = "atacom-ppo"\nepochs = 3\nnet_arch = [16, 16]\neta = 0.9\n')
    c = TrainConfig.from_file(toml)
    assert (c.algo, c.epochs, c.net_arch, c.eta, c.n_steps) == ("atacom-ppo", 3, [16, 16], 0.9, 500)
    bad = tmp_path / "bad.toml"
    bad.write_text("epochs = 3\nhorizon = 500\n")
    with pytest.raises(InvalidParameterError, match="'horizon'"):
        TrainConfig.from_file(bad)
    js = tmp_path / "c.json"
    js.write_text(json.dumps(c.to_dict()))
    assert TrainConfig.from_file(js) == c
    assert read_config_file(js)["algo"] == "atacom-ppo"
    with pytest.raises(InvalidParameterError, match="eta"):
        TrainConfig.from_dict({**c.to_dict(), "eta": 1.0})


def test_discretisation_is_a_checked_key_and_old_runs_read_as_euler(tmp_path):
    assert TrainConfig.for_env("circle").discretisation == "discrete"
    assert TrainConfig.for_env("circle", discretisation="euler").discretisation == "euler"
    with pytest.raises(InvalidParameterError, match="discretisation"):
        TrainConfig.for_env("circle", discretisation="rk4")
    # A run folder written before the key existed was trained with the only map there was: Euler.
    data = TrainConfig.for_env("circle").to_dict()
    del data["discretisation"]
    path = tmp_path / "config.json"
    path.write_text(json.dumps(data))
    assert TrainConfig.from_run_file(path).discretisation == "euler"
    assert TrainConfig.from_file(path).discretisation == "discrete"  # a user's config: the default
