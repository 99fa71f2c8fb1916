"""lyapunov-policy: stable, collision-free motion policies through Lyapunov function learning.

The pipeline: scene → demonstrations (trajectory optimization) → learned model (Lyapunov
network or SEDS) → policy → obstacle modulation → rollout → metrics and figures.
"""

__version__ = "0.1.0"

from .dataset import Demonstrations, load_demonstrations
from .errors import (
    DatasetError,
    GeometryError,
    LyapunovPolicyError,
    ModelFileError,
    SceneError,
    TrainingError,
)
from .geometry import Contact, ConvexHull, TranslationalClearance, signed_distance
from .policy import Policy, SpeedProfile, load_policy
from .scene import Scene, load_scene, parse_scene

__all__ = [
    "Contact",
    "ConvexHull",
    "DatasetError",
    "Demonstrations",
    "GeometryError",
    "LyapunovPolicyError",
    "ModelFileError",
    "Policy",
    "Scene",
    "SceneError",
    "SpeedProfile",
    "TrainingError",
    "TranslationalClearance",
    "__version__",
    "load_demonstrations",
    "load_policy",
    "load_scene",
    "parse_scene",
    "signed_distance",
]
