"""roscom_opt: safe reinforcement learning on stochastic constraint manifolds (ROSCOM)."""
from . import errors, risk
from .constraints import Constraint, ConstraintSet
from .kinematics import UrdfChain, UrdfTree
from .manifold import ConstraintManifold
from .layer import SafetyLayer
from .noise import Gaussian, NoiseModel, OnlineGaussian, Samples

__all__ = [
    "Constraint", "ConstraintSet", "ConstraintManifold", "Gaussian", "NoiseModel", "OnlineGaussian",
    "SafetyLayer", "Samples", "UrdfChain", "UrdfTree", "errors", "risk",
]
__version__ = "0.1.0"
