"""The deployment runtime: load a policy file or a runtime bundle with NumPy alone.

``from lyapunov_policy.deploy.runtime import load``; ``policy = load("model.lp")`` (or a bundle
written by ``lyapunov-policy export --format npz|safetensors``) gives a
:class:`RuntimePolicy`: ``policy(x)`` (m/s), ``policy.value(x)`` and
``policy.velocity_and_value(x)`` for x (B, d) or (d,) m, exactly (bit for bit, float64) what
the full library computes, because the runtime evaluates the library's own NumPy policy
classes. Neither loading nor evaluating imports torch or CasADi (a test runs it with both made
unimportable), and 2D and 3D obstacle distances are closed-form NumPy (coal is only imported
by the scene stage's GJK reference and hull helpers, inside functions). Every state is
checked, by the one check of :class:`~lyapunov_policy.policy.Policy` (and here also in the
batched kernels): a NaN, infinite or complex component or a wrong shape raises
:class:`~lyapunov_policy.errors.StateError` instead of silently returning NaN velocities to a
robot.

A control loop::

    policy = load("lyapunov.lp")
    x = robot.position()                  # (d,) m
    while policy.value(x) > 1e-6:
        x = robot.step(policy(x), dt)     # velocity command (d,) m/s
"""

from __future__ import annotations

import os

from lyapunov_policy.deploy.bundle import is_bundle, load_bundle
from lyapunov_policy.policy import FloatArray, Policy, check_states, load_policy


class RuntimePolicy(Policy):
    """A loaded policy with every state checked (finite, shape (B, d) or (d,)).

    ``policy`` is the library's policy object the calls go to (a Lyapunov, SEDS or modulated
    policy: ``policy.kind`` names it; save that object, not the wrapper); ``source`` the file it
    came from.
    """

    def __init__(self, policy: Policy, source: str = "") -> None:
        self.policy = policy
        self.goal = policy.goal
        self.trained_on = policy.trained_on
        self.source = source

    @property
    def nominal(self) -> Policy:
        return self.policy.nominal

    # The public calls are checked by Policy._prepare; the runtime checks its kernels too (a
    # deployed policy never trusts its caller), at the cost of one more check per call.
    def batch_velocity(self, x: FloatArray) -> FloatArray:
        return self.policy.batch_velocity(check_states(x))

    def batch_value(self, x: FloatArray) -> FloatArray:
        return self.policy.batch_value(check_states(x))

    def batch_velocity_and_value(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        return self.policy.batch_velocity_and_value(check_states(x))


def load(path: str | os.PathLike[str]) -> RuntimePolicy:
    """The policy in ``path``: a ``.lp`` model file (training state, if any, is ignored) or a
    runtime bundle (``.npz`` or ``.safetensors`` from ``lyapunov-policy export``).

    Raises :class:`~lyapunov_policy.errors.ModelFileError` for a missing, corrupt or foreign
    file, an unknown policy kind or format version, or a bundle whose scene does not match its
    policy.
    """
    policy = load_bundle(path) if is_bundle(path) else load_policy(path)
    return RuntimePolicy(policy, str(path))
