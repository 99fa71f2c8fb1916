"""Lyapunov function learning and the gradient policy (the paper's Section III-B).

The model (:class:`LyapunovNet`) is

    V(x) = φ(u; θ) − φ(0; θ) + ‖u‖,        u = (x − x_g) / s,

with φ an MLP with tanh activations (Table A1: hidden widths (128, 128, 128) in 2D,
(256, 256, 256, 256) in 3D) and ``s`` a scalar length (m): the largest side of the box that
holds the demonstrations, the goal and, when the demonstrations name a scene, the scene's
limits. So u lies in [−1, 1]^d for every position of the workspace, scenes in metres and in
millimetres (LASA) train alike, and the norm term ‖u‖ is measured in the same normalised units
as φ's input (V is dimensionless). One isotropic scale (not one per axis) keeps angles intact:
the cosine term of the loss sees the same directions in u as in x. V(x_g) = 0 exactly: the
formula gives φ(0) − φ(0) + 0, and every code path returns exactly 0.0 at the goal.

The policy (:class:`LyapunovPolicy`) moves along the steepest descent of V,

    π(x) = −∇V(x) / ‖∇V(x)‖ · speed(x),

where ``speed`` is a :class:`~lyapunov_policy.policy.SpeedProfile`: the top speed, tapered
linearly to 0 inside a small radius around the goal (so a discrete-time rollout settles instead
of chattering across the goal) and clipped to the per-axis velocity limit. Only the magnitude
is changed, so V̇ = ∇V·π = −‖∇V‖·speed ≤ 0 wherever ∇V ≠ 0. The default profile is
``SpeedProfile.for_scene(scene.velocity_limit, scene.scale)`` when the demonstrations carry a
scene; without one (LASA) the top speed is the 90th percentile of the demonstrated speeds and
the taper radius 5% of the demonstrations' extent (both can be set: ``max_speed``,
``taper_radius``).

Training (:func:`fit_lyapunov`, eq. 13) minimises the direction mismatch
Σ_n (1 + cos(∇V(x_n), v_n)) subject to V(x_n) > 0 and V(x_{n+1}) ≤ (1 − ε) V(x_n) on every
consecutive pair of every demonstration, with the constraints handled by an augmented
Lagrangian (one multiplier per pair and constraint, updated every epoch) — see
:mod:`.fit` for the details. Away from the data eq. 13 says nothing, and V can have
local minima there (spurious attractors of the policy). Two optional workspace conditions rule
them out: the guide condition (``guide_points`` > 0: on fresh random points of the workspace,
V must decrease along a field that leads onto the nearest demonstration and along it to the
goal) and the older radial condition (``workspace_points`` > 0, fixed points, V increasing
along rays from the goal, which conflicts with demonstrations that move away from the goal).

Inference runs in hand-written NumPy (:class:`NumpyLyapunov`): a forward and an input-gradient
pass in float64 with preallocated buffers for a single state (a 1 kHz control loop), and a
chunked matrix-multiply path for batches (float64 by default, float32 on request for field
plots).

The modules: :mod:`.settings` (:class:`LyapunovSettings`), :mod:`.weights` (the parameter
layout), :mod:`.network` (:class:`LyapunovNet`, torch), :mod:`.kernel` (:class:`NumpyLyapunov`),
:mod:`.policy` (:class:`LyapunovPolicy`), :mod:`.pairs` (the training pairs),
:mod:`.conditions` (the workspace conditions), :mod:`.violations` (:func:`count_violations`),
:mod:`.trainer` and :mod:`.fit` (:func:`fit_lyapunov`, torch). Importing this package, or
loading a model file, does not import torch: the torch modules load on first use of
:class:`LyapunovNet` or :func:`fit_lyapunov`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from lyapunov_policy.learning.lyapunov.conditions import guide_box, guide_field, workspace_points
from lyapunov_policy.learning.lyapunov.kernel import NumpyLyapunov
from lyapunov_policy.learning.lyapunov.policy import LyapunovPolicy, TrainingState
from lyapunov_policy.learning.lyapunov.settings import (
    DEFAULT_HIDDEN,
    LyapunovSettings,
    default_hidden,
    lyapunov_settings,
)
from lyapunov_policy.learning.lyapunov.violations import count_violations

if TYPE_CHECKING:
    from lyapunov_policy.learning.lyapunov.fit import fit_lyapunov
    from lyapunov_policy.learning.lyapunov.network import LyapunovNet

# The names whose modules import torch, loaded on first use.
_LAZY = {
    "LyapunovNet": "lyapunov_policy.learning.lyapunov.network",
    "fit_lyapunov": "lyapunov_policy.learning.lyapunov.fit",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = [
    "DEFAULT_HIDDEN",
    "LyapunovNet",
    "LyapunovPolicy",
    "LyapunovSettings",
    "NumpyLyapunov",
    "TrainingState",
    "count_violations",
    "default_hidden",
    "fit_lyapunov",
    "guide_box",
    "guide_field",
    "lyapunov_settings",
    "workspace_points",
]
