"""Training configuration: the paper's hyper-parameters (Tables I and II) as a checked dataclass.

``TrainConfig.for_env("circle")`` gives Table I, ``TrainConfig.for_env("air_hockey")``
Table II; both share actor/critic learning rate 3e-4, batch size 64, gamma 0.99,
PPO clip 0.1, ReLU hidden layers with linear outputs and eta = 0.99. They differ in
the horizon (rollout length ``n_steps``: 500 / 3000), the number of epochs (50 / 200)
and the MLP (``[32, 32]`` / ``[64, 64]``).

One *epoch* is one PPO rollout of ``n_steps`` environment steps followed by one PPO
update, so a run takes ``epochs * n_steps`` steps unless ``total_steps`` overrides it.

The tables print a noise std of 0.5; the tasks keep their own default (0.05 for the
circle, as in the paper's Fig. 6), see ``docs/math.md``. Pass ``env_kwargs`` to change it.

Configs also load from dicts, JSON, TOML or YAML (YAML needs PyYAML). An unknown key
or a value of the wrong type raises :class:`~roscom_opt.errors.InvalidParameterError`
naming the key.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..discrete import DISCRETISATIONS
from ..errors import InvalidParameterError

RISKS = ("cvar", "var", "cantelli", "exact", "none")  # "none": the ROSCOM layer without a margin (nominal parameters)
NOISE_MODES = ("known", "online")
LAYER_MODES = ("nullspace", "qp")
ACTIVATIONS = ("relu", "tanh")

#: Per-task defaults that differ between Table I (circle) and Table II (air hockey).
TABLE_DEFAULTS: dict[str, dict[str, Any]] = {
    "circle": {"n_steps": 500, "epochs": 50, "net_arch": [32, 32]},
    "air_hockey": {"n_steps": 3000, "epochs": 200, "net_arch": [64, 64]},
    # Not from the paper: 50 epochs of 1000 steps (20 episodes of 50), what 2 cores afford per seed.
    "panda_reach": {"n_steps": 1000, "epochs": 50, "net_arch": [64, 64]},
}


@dataclass
class TrainConfig:
    """Everything one training run needs; defaults are Table I (the circle).

    PPO settings the paper does not state keep stable-baselines3's defaults:
    ``ppo_epochs`` (SGD passes over each rollout, SB3's ``n_epochs``) 10 and
    ``gae_lambda`` 0.95.
    """

    env: str = "circle"
    algo: str = "roscom-ppo"
    seed: int = 0
    # Tables I/II
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    batch_size: int = 64
    gamma: float = 0.99
    n_steps: int = 500            # the tables' "horizon": steps per rollout
    epochs: int = 50              # number of rollouts (PPO iterations)
    clip_range: float = 0.1       # the tables' "eps ppo"
    net_arch: list[int] = field(default_factory=lambda: [32, 32])
    activation: str = "relu"
    eta: float = 0.99
    # not in the tables (SB3 defaults)
    ppo_epochs: int = 10
    gae_lambda: float = 0.95
    # run length override
    total_steps: int | None = None
    # CMDP baselines (cpo, pcpo, ppo-lag): the paper's delta, 25 (5 in Fig. 12)
    cost_limit: float = 25.0
    target_kl: float = 0.01       # trust-region size of cpo/pcpo
    # safety layer
    risk: str = "cvar"
    noise: str = "known"
    mode: str = "nullspace"
    discretisation: str = "discrete"  # "euler": the paper's continuous-time map (SafetyLayer)
    # evaluation
    eval_episodes: int = 5        # final evaluation (summary.json, `roscom evaluate`)
    epoch_eval_episodes: int = 2  # deterministic episodes after every rollout (metrics.csv)
    eval_seed: int | None = None  # None: seed + 10_000
    # execution
    device: str = "cpu"
    torch_threads: int = 1
    tensorboard: bool = False     # also log to RUN/tensorboard/ (the tensorboard extra)
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        self.validate()

    # -- construction ----------------------------------------------------------

    @classmethod
    def for_env(cls, env: str = "circle", **overrides) -> "TrainConfig":
        """Table I (``"circle"``) or Table II (``"air_hockey"``) defaults, then ``overrides``."""
        return cls.from_dict({"env": env, **overrides})

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TrainConfig":
        """Build from a mapping; the task's table defaults apply to keys it leaves out."""
        if not isinstance(data, Mapping):
            raise InvalidParameterError(f"a config must be a mapping of keys to values, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            raise InvalidParameterError(
                f"unknown config key {unknown[0]!r}" + (f" (and {unknown[1:]})" if len(unknown) > 1 else "")
                + f"; known keys: {sorted(known)}")
        for key, value in data.items():
            _check_type(key, value)
        env = data.get("env", "circle")
        values = {**TABLE_DEFAULTS.get(env, {}), **data}
        if "net_arch" in values:
            values["net_arch"] = [int(v) for v in values["net_arch"]]
        if "env_kwargs" in values:
            values["env_kwargs"] = dict(values["env_kwargs"])
        return cls(**values)

    @classmethod
    def from_file(cls, path: str | Path) -> "TrainConfig":
        """Load ``.json``, ``.toml`` or ``.yaml``/``.yml`` (see :func:`read_config_file`)."""
        return cls.from_dict(read_config_file(path))

    @classmethod
    def from_run_file(cls, path: str | Path) -> "TrainConfig":
        """A run folder's ``config.json``: a key the run predates takes the value it was trained with.

        A run writes every key, so a missing one means the run is older than the key; for most keys the
        behaviour then was the default's, but not for those in :data:`RUN_DEFAULTS_BEFORE_KEY`.
        """
        data = read_config_file(path)
        return cls.from_dict({**RUN_DEFAULTS_BEFORE_KEY, **data})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **changes) -> "TrainConfig":
        """A copy with ``changes`` applied, checked like :meth:`from_dict` (no table defaults re-applied)."""
        for key, value in changes.items():
            if key not in {f.name for f in dataclasses.fields(self)}:
                raise InvalidParameterError(f"unknown config key {key!r}")
            _check_type(key, value)
        return dataclasses.replace(self, **changes)

    # -- derived ---------------------------------------------------------------

    @property
    def total_timesteps(self) -> int:
        """``total_steps`` if set, else ``epochs * n_steps``. PPO rounds up to whole rollouts."""
        return int(self.total_steps) if self.total_steps is not None else self.epochs * self.n_steps

    @property
    def n_rollouts(self) -> int:
        return -(-self.total_timesteps // self.n_steps)

    @property
    def evaluation_seed(self) -> int:
        return self.seed + 10_000 if self.eval_seed is None else self.eval_seed

    # -- checks ----------------------------------------------------------------

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            _check_type(f.name, getattr(self, f.name))
        _positive("batch_size", self.batch_size)
        _positive("n_steps", self.n_steps)
        _positive("epochs", self.epochs)
        _positive("ppo_epochs", self.ppo_epochs)
        _positive("eval_episodes", self.eval_episodes)
        if self.epoch_eval_episodes < 0:
            raise InvalidParameterError(
                f"config key 'epoch_eval_episodes' must be >= 0, got {self.epoch_eval_episodes}")
        _positive("torch_threads", self.torch_threads)
        if self.total_steps is not None:
            _positive("total_steps", self.total_steps)
        for name in ("actor_lr", "critic_lr"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidParameterError(f"config key {name!r} must be finite and > 0, got {value!r}")
        if not (0.0 < self.gamma <= 1.0):
            raise InvalidParameterError(f"config key 'gamma' must lie in (0, 1], got {self.gamma!r}")
        if not (0.0 <= self.gae_lambda <= 1.0):
            raise InvalidParameterError(f"config key 'gae_lambda' must lie in [0, 1], got {self.gae_lambda!r}")
        if not (0.0 < self.clip_range < 1.0):
            raise InvalidParameterError(f"config key 'clip_range' must lie in (0, 1), got {self.clip_range!r}")
        if not (math.isfinite(self.cost_limit) and self.cost_limit >= 0):
            raise InvalidParameterError(f"config key 'cost_limit' must be finite and >= 0, got {self.cost_limit!r}")
        if not (math.isfinite(self.target_kl) and self.target_kl > 0):
            raise InvalidParameterError(f"config key 'target_kl' must be finite and > 0, got {self.target_kl!r}")
        if not (0.0 < self.eta < 1.0):
            raise InvalidParameterError(f"config key 'eta' must lie in (0, 1), got {self.eta!r}")
        if not self.net_arch or any(int(w) <= 0 for w in self.net_arch):
            raise InvalidParameterError(
                f"config key 'net_arch' must be a non-empty list of positive layer widths, got {self.net_arch!r}")
        _choice("risk", self.risk, RISKS)
        _choice("noise", self.noise, NOISE_MODES)
        _choice("mode", self.mode, LAYER_MODES)
        _choice("discretisation", self.discretisation, DISCRETISATIONS)
        _choice("activation", self.activation, ACTIVATIONS)


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The raw mapping of a ``.json``, ``.toml`` or ``.yaml``/``.yml`` config; its keys may sit at the
    top level or under a single ``train`` table. Keys and types are checked by :meth:`TrainConfig.from_dict`."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".json", ".toml", ".yaml", ".yml"):
        raise InvalidParameterError(f"{path}: config files must end in .json, .toml, .yaml or .yml")
    try:
        text = path.read_text()
    except OSError as exc:
        raise InvalidParameterError(f"cannot read config file {path}: {exc}") from exc
    try:
        if suffix == ".json":
            data = json.loads(text)
        elif suffix == ".toml":
            import tomllib

            data = tomllib.loads(text)
        else:
            try:
                import yaml
            except ImportError as exc:  # pragma: no cover - depends on the environment
                raise InvalidParameterError(f"{path}: reading YAML needs PyYAML (pip install pyyaml)") from exc
            data = yaml.safe_load(text)
    except InvalidParameterError:
        raise
    except Exception as exc:  # a parser error: name the file
        raise InvalidParameterError(f"{path}: cannot parse config: {exc}") from exc
    if isinstance(data, Mapping) and set(data) == {"train"}:
        data = data["train"]
    if not isinstance(data, Mapping):
        raise InvalidParameterError(f"{path}: a config must be a mapping of keys to values")
    return dict(data)


# -- type checks ------------------------------------------------------------------

_INT = "int"
_FLOAT = "float"
_STR = "str"
# Runs written before these keys existed were trained with these values (the Euler map was the only one).
RUN_DEFAULTS_BEFORE_KEY = {"discretisation": "euler"}

_INT_LIST = "list[int]"
_DICT = "dict"
_BOOL = "bool"

_TYPES: dict[str, tuple[str, bool]] = {  # key -> (kind, may be None)
    "env": (_STR, False), "algo": (_STR, False), "seed": (_INT, False),
    "actor_lr": (_FLOAT, False), "critic_lr": (_FLOAT, False), "batch_size": (_INT, False),
    "gamma": (_FLOAT, False), "n_steps": (_INT, False), "epochs": (_INT, False),
    "clip_range": (_FLOAT, False), "net_arch": (_INT_LIST, False), "activation": (_STR, False),
    "eta": (_FLOAT, False), "ppo_epochs": (_INT, False), "gae_lambda": (_FLOAT, False),
    "total_steps": (_INT, True), "risk": (_STR, False), "noise": (_STR, False), "mode": (_STR, False), "discretisation": (_STR, False),
    "eval_episodes": (_INT, False), "epoch_eval_episodes": (_INT, False), "eval_seed": (_INT, True),
    "device": (_STR, False), "torch_threads": (_INT, False), "env_kwargs": (_DICT, False),
    "cost_limit": (_FLOAT, False), "target_kl": (_FLOAT, False), "tensorboard": (_BOOL, False),
}


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_type(key: str, value) -> None:
    kind, nullable = _TYPES[key]
    if value is None and nullable:
        return
    ok = {
        _INT: _is_int(value),
        _FLOAT: (_is_int(value) or isinstance(value, float)) and not isinstance(value, bool),
        _STR: isinstance(value, str),
        _INT_LIST: isinstance(value, (list, tuple)) and all(_is_int(v) for v in value),
        _DICT: isinstance(value, Mapping) and all(isinstance(k, str) for k in value),
        _BOOL: isinstance(value, bool),
    }[kind]
    if not ok:
        raise InvalidParameterError(
            f"config key {key!r} must be {'an' if kind == _INT else 'a'} {kind}{' or null' if nullable else ''}, "
            f"got {value!r} ({type(value).__name__})")


def _positive(key: str, value: int) -> None:
    if value <= 0:
        raise InvalidParameterError(f"config key {key!r} must be > 0, got {value!r}")


def _choice(key: str, value: str, choices) -> None:
    if value not in choices:
        raise InvalidParameterError(f"config key {key!r} must be one of {list(choices)}, got {value!r}")
