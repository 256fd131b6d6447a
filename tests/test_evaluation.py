"""Evaluation of a run folder: the saved model loads, predicts, and reproduces the final evaluation."""
import json

import numpy as np
import pytest

from roscom_opt.experiments import evaluate_run, load_run
from roscom_opt.experiments.metrics import deterministic_policy

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
]


@pytest.mark.parametrize("algo", ["roscom-ppo", "ppo"])
def test_saved_model_loads_predicts_and_reproduces_the_summary(runs, algo):
    d = runs[algo].run_dir
    config, model = load_run(d)
    obs = np.zeros(8, dtype=np.float32)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == ((1,) if algo != "ppo" else (2,))
    assert np.all(np.abs(action) <= 1.0)
    fast = deterministic_policy(model)
    rng = np.random.default_rng(0)
    for o in rng.normal(size=(20, 8)).astype(np.float32):
        assert np.array_equal(fast(o), model.predict(o, deterministic=True)[0])
    evaluation = evaluate_run(d)  # same episodes and seed as the final evaluation
    summary = json.loads((d / "summary.json").read_text())
    for key in ("J", "R", "c_avg", "c_max", "violation_rate"):
        assert evaluation[key] == pytest.approx(summary[key], rel=1e-9, abs=1e-12), key
    assert (d / "evaluation.json").is_file()
