"""roscom_opt: safe reinforcement learning on stochastic constraint manifolds (ROSCOM)."""
from . import errors, risk
from .adapter import adapt
from .actuator import Actuator, Delay, FirstOrderLag, fit_actuator
from .constraints import Constraint, ConstraintSet
from .kinematics import UrdfChain, UrdfTree
from .manifold import ConstraintManifold
from .layer import SafetyLayer
from .noise import Gaussian, NoiseModel, OnlineGaussian, Samples
from .inverse_dynamics import mujoco_inverse_dynamics, pybullet_inverse_dynamics
from .version import __version__
from .wrappers import SafeActionWrapper, make_safe_env

__all__ = [
    "Actuator", "Constraint", "ConstraintSet", "ConstraintManifold", "Delay", "FirstOrderLag", "Gaussian",
    "NoiseModel", "OnlineGaussian", "SafeActionWrapper", "SafetyLayer", "Samples", "UrdfChain", "UrdfTree", "adapt",
    "errors", "fit_actuator", "make_safe_env", "mujoco_inverse_dynamics", "pybullet_inverse_dynamics", "risk",
]
