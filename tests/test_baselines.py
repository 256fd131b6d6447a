"""The CMDP baselines train through the same command and run folder as ROSCOM."""
import json

import numpy as np
import pytest

from roscom_opt.cli import main
from roscom_opt.experiments import ALGORITHMS, TrainConfig, load_run
from roscom_opt.errors import InvalidParameterError


@pytest.mark.parametrize("algo", ["cpo", "pcpo", "ppo-lag"])
def test_baseline_trains_on_the_circle_and_reloads(algo, tmp_path):
    run = tmp_path / algo
    assert main(["train", "--env", "circle", "--algo", algo, "--total-steps", "600", "--n-steps", "300",
                 "--eval-episodes", "1", "--no-progress", "--run-dir", str(run)]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["env_steps"] == 600
    assert np.isfinite(summary["c_avg"]) and summary["c_avg"] >= 0
    config, model = load_run(run)
    assert config.algo == algo and config.cost_limit == 25.0
    assert model.cost_limit == 25.0
    obs = np.zeros(8, np.float32)
    assert model.predict(obs, deterministic=True)[0].shape == (2,)


def test_registry_and_cost_limit_validation():
    assert {"cpo", "pcpo", "ppo-lag", "roscom-ppo", "atacom-ppo", "ppo"} <= set(ALGORITHMS)
    with pytest.raises(InvalidParameterError, match="cost_limit"):
        TrainConfig(cost_limit=-1.0)
