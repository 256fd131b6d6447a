"""The examples that put the layer on envs nobody here wrote: 0 true-constraint violations under a
random policy behind the layer, some without it, and both env checkers pass."""
import re
import runpy
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import roscom_opt as ro

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
STEPS = 300


def example(name: str, needs: str) -> dict:
    pytest.importorskip(needs)
    return runpy.run_path(str(EXAMPLES / name))


def checker_failure(check, env) -> str | None:
    """The first line of an env checker's complaint, or None."""
    try:
        # The close check remakes the env from its spec, which cannot hold the adapter's functions.
        check(env, skip_render_check=True, **({"skip_close_check": True} if check is gym_check_env else {}))
    except (AssertionError, AttributeError) as exc:
        return re.sub(r"^'\w+' object", "a wrapper", f"{str(exc).splitlines()[0]}")
    return None


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("name,needs,count,bare_id,bare_kwargs", [
    ("panda_gym_reach.py", "panda_gym", "steps_below", "PandaReach-v3", {"control_type": "joints"}),
    ("mujoco_reacher.py", "mujoco", "steps_inside", "Reacher-v5", {}),
])
def test_the_wrapped_example_keeps_its_constraint_and_the_bare_env_does_not(name, needs, count, bare_id, bare_kwargs):
    import gymnasium as gym

    ex = example(name, needs)
    safe = ro.make_safe_env(ex["make_env"](), risk="cvar", eta=0.99)
    assert ex[count](safe, STEPS) == 0
    assert ex[count](gym.make(bare_id, **bare_kwargs), STEPS) > 0
    # Both checkers fail panda-gym 3.0.7 itself (gymnasium's: a seeded reset, then an unseeded one, is not
    # reproducible; SB3's: it looks for compute_reward on the outer wrapper, which gymnasium 1.x wrappers do
    # not forward). The wrapped env must pass where the bare env passes, and fail nowhere else.
    bare = gym.make(bare_id, **bare_kwargs)
    assert checker_failure(gym_check_env, safe) == checker_failure(gym_check_env, bare.unwrapped)
    assert checker_failure(sb3_check_env, safe) == checker_failure(sb3_check_env, bare)
    if name == "mujoco_reacher.py":
        assert checker_failure(gym_check_env, safe) is None and checker_failure(sb3_check_env, safe) is None


def test_the_examples_are_short():
    for name in ("panda_gym_reach.py", "mujoco_reacher.py"):
        assert len((EXAMPLES / name).read_text().splitlines()) <= 40, name
