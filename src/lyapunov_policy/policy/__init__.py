"""The policy contract shared by every policy type, the speed profile, and the model file.

Every policy (the learned Lyapunov policy, SEDS, the obstacle-modulated wrapper) is a
:class:`Policy`:

* ``policy(x)`` — x of shape (B, d) or (d,), NumPy or torch — returns velocities of the same
  shape and type (m/s);
* ``policy.value(x)`` returns the Lyapunov function V, shape (B,) (or a scalar for (d,));
* ``policy.goal`` (d,) is the equilibrium, ``policy.dimension`` is d.

Subclasses implement the batched NumPy kernels :meth:`Policy.batch_velocity` and
:meth:`Policy.batch_value` (and may fuse both in :meth:`Policy.batch_velocity_and_value`);
:attr:`Policy.nominal` is the policy without obstacle avoidance. A policy file (``.lp``) is a
safetensors file: the arrays of the policy plus a JSON config in the header metadata
(``format``, ``format_version``, ``kind``, settings, library version);
:func:`load_policy` rebuilds the exact policy from it. Arrays that only training needs (the
optimiser's moments, the multipliers) are named ``train.*`` (``inner.train.*`` inside a
wrapper) with their scalars under the config key ``training``: ``save(...,
inference_only=True)`` leaves them out.

Every value read from a model file is checked before it is used or allocated (types, finiteness,
signs, shapes against the config and against documented size limits): a bad one raises
:class:`~lyapunov_policy.errors.ModelFileError` naming the file and the field (the helpers
:func:`config_number`, :func:`config_array`). A policy trained from demonstrations that carry
a scene remembers it (``trained_on``: the scene's name, dimension, goal and a geometry
:func:`scene_fingerprint`); :func:`check_scene` refuses a scene with another goal or dimension
(:class:`~lyapunov_policy.errors.SceneMismatchError`) and warns when only the geometry differs.

States are checked too: ``policy(x)``, ``policy.value(x)`` and ``policy.velocity_and_value(x)``
raise :class:`~lyapunov_policy.errors.StateError` for a NaN, infinite or complex state (naming
the first bad row) or a wrong shape. The batched kernels ``batch_velocity``, ``batch_value`` and
``batch_velocity_and_value`` are the unchecked fast path (x (B, d) float64, the caller
guarantees finite rows): rollouts and control loops that already hold clean arrays use them.
"""

from __future__ import annotations

from lyapunov_policy.policy.attractor import AttractorPolicy
from lyapunov_policy.policy.checks import (
    MAX_DIMENSION,
    FloatArray,
    check_states,
    config_array,
    config_goal,
    config_number,
)
from lyapunov_policy.policy.contract import Policy, training_scene
from lyapunov_policy.policy.file import (
    POLICY_KINDS,
    check_file_header,
    load_policy,
    policy_class,
    policy_from_state,
    read_policy_file,
    register_policy_kind,
)
from lyapunov_policy.policy.format import (
    FILE_FORMAT,
    FORMAT_VERSION,
    TRAINING_PREFIX,
    strip_training,
)
from lyapunov_policy.policy.scene_match import (
    check_scene,
    read_scene_record,
    scene_fingerprint,
    scene_record,
)
from lyapunov_policy.policy.speed import LearnedSpeed, SpeedProfile

__all__ = [
    "FILE_FORMAT",
    "FORMAT_VERSION",
    "MAX_DIMENSION",
    "POLICY_KINDS",
    "TRAINING_PREFIX",
    "AttractorPolicy",
    "FloatArray",
    "LearnedSpeed",
    "Policy",
    "SpeedProfile",
    "check_file_header",
    "check_scene",
    "check_states",
    "config_array",
    "config_goal",
    "config_number",
    "load_policy",
    "policy_class",
    "policy_from_state",
    "read_policy_file",
    "read_scene_record",
    "register_policy_kind",
    "scene_fingerprint",
    "scene_record",
    "strip_training",
    "training_scene",
]
