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
:func:`fit_lyapunov` for the details. Away from the data eq. 13 says nothing, and V can have
local minima there (spurious attractors of the policy). Two optional workspace conditions rule
them out: the guide condition (``guide_points`` > 0: on fresh random points of the workspace,
V must decrease along a field that leads onto the nearest demonstration and along it to the
goal) and the older radial condition (``workspace_points`` > 0, fixed points, V increasing
along rays from the goal, which conflicts with demonstrations that move away from the goal).

Inference runs in hand-written NumPy (:class:`NumpyLyapunov`): a forward and an input-gradient
pass in float64 with preallocated buffers for a single state (a 1 kHz control loop), and a
chunked matrix-multiply path for batches (float64 by default, float32 on request for field
plots).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import math
import os
import sys
import time
import warnings
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import DatasetError, ModelFileError, TrainingError
from lyapunov_policy.learning.result import TrainResult
from lyapunov_policy.policy import Policy, SpeedProfile, load_policy
from lyapunov_policy.settings import build_settings, settings_dict, settings_from_dict

FloatArray = NDArray[np.float64]

#: φ's hidden widths per dimension (the paper's Table A1); other dimensions use the 3D widths.
DEFAULT_HIDDEN: dict[int, tuple[int, ...]] = {2: (128, 128, 128), 3: (256, 256, 256, 256)}

#: A pair whose start lies within this normalised distance of the goal takes no constraint.
_GOAL_RADIUS = 1e-9
_TINY = 1e-30


def default_hidden(dimension: int) -> tuple[int, ...]:
    """φ's hidden widths for a ``dimension``-D problem (Table A1)."""
    return DEFAULT_HIDDEN.get(dimension, DEFAULT_HIDDEN[3])


# ---------------------------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LyapunovSettings:
    """Model and training settings of :func:`fit_lyapunov` (keyword overrides, unknown keys raise).

    The defaults are the paper's architecture (Table A1) and an augmented-Lagrangian schedule
    that reaches feasibility on the built-in scenes within their time targets.
    """

    hidden: tuple[int, ...] | None = None  # φ's hidden widths; None: Table A1 for the dimension
    epochs: int = 3000  # maximum number of epochs of this call (a budget)
    time_budget: float | None = None  # s of wall time for this call; None: no time limit
    lr: float = 3e-3  # Adam learning rate
    batch_size: int | None = None  # points per mini-batch; None: P/8 clipped to [256, 2048]
    epsilon: float = 1e-3  # ε of eq. 13: required relative decrease of V per demonstration step
    positivity_margin: float = 1e-3  # training asks V(x) ≥ margin·‖u‖ (checked: V(x) > 0)
    decrease_margin: float = 1e-3  # training asks V(x') ≤ (1 − ε − margin) V(x) (checked: 1 − ε)
    mu_init: float = 10.0  # initial augmented-Lagrangian penalty μ
    mu_growth: float = 2.0  # μ ← min(mu_max, mu_growth·μ) when the violation did not shrink
    mu_max: float = 1e4  # upper bound of μ
    violation_shrink: float = 0.5  # μ grows unless the max violation fell below this × the last
    patience: int = 50  # epochs without objective improvement > tol (while feasible) → converged
    tol: float = 1e-3  # objective improvement that counts (the objective lies in [0, 2])
    end_tolerance: float = 0.02  # demos must end within this × s of the goal; inf: no check
    max_speed: float | None = None  # m/s; None: the scene's velocity limit, else demo speeds
    taper_radius: float | None = None  # m; None: 5% of the scene / demonstration extent
    dtype: str = "float32"  # training precision ("float32" or "float64")
    threads: int | None = None  # torch CPU threads while training; None: torch's current setting
    workspace_points: int = 0  # radial condition on this many fixed workspace points; 0: off
    workspace_box: tuple[tuple[float, ...], tuple[float, ...]] | None = None  # (lower, upper) m
    workspace_pad: float = 0.1  # no workspace_box: the data's box grown by this × its extent
    workspace_delta: float = 0.05  # training asks cos(∇V, x − x_g) ≥ δ there (checked: > 0)
    goal_radius: float = 0.0  # m: pairs that start this close to the goal take no constraint
    guide_points: int = 0  # guide condition on this many fresh random points per mini-batch; 0: off
    guide_box: tuple[tuple[float, ...], tuple[float, ...]] | None = None  # (lower, upper) m
    guide_pad: float = 0.25  # no guide_box: the data's box grown by this × its extent
    guide_lookahead: float = 0.05  # × s: the guide aims this far ahead of the nearest demo point
    guide_delta: float = 0.5  # the guide penalty asks cos(−∇V, guide) ≥ δ
    guide_weight: float = 2.0  # weight of the guide penalty (the direction objective has 1)
    guide_hard: int = 64  # more guide points per mini-batch, re-drawn from recently violated ones
    guide_positivity: float = 0.05  # the guide penalty also asks V(x) ≥ this × ‖u‖ there


def _checked_box(name: str, box: Any) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``box`` as a (lower, upper) pair of float tuples, or a TrainingError naming ``name``."""
    try:
        lo, hi = (tuple(float(v) for v in corner) for corner in box)
    except (TypeError, ValueError):
        raise TrainingError(
            f"LyapunovSettings: {name} must be (lower, upper) corners, got {box!r}"
        ) from None
    if not (len(lo) == len(hi) > 0 and all(math.isfinite(v) for v in (*lo, *hi))):
        raise TrainingError(f"LyapunovSettings: bad {name} {box!r}")
    if not all(a < b for a, b in zip(lo, hi, strict=True)):
        raise TrainingError(f"LyapunovSettings: {name} needs lower < upper: {lo}, {hi}")
    return lo, hi


def _settings_with(base: LyapunovSettings | None, overrides: dict[str, Any]) -> LyapunovSettings:
    s = build_settings(LyapunovSettings, base, **overrides)
    if s.hidden is not None:
        object.__setattr__(s, "hidden", tuple(int(h) for h in s.hidden))
    for name in ("workspace_box", "guide_box"):
        box = getattr(s, name)
        if box is not None:
            object.__setattr__(s, name, _checked_box(name, box))
    checks = [
        (s.epochs >= 0, f"epochs must be >= 0, got {s.epochs}"),
        (s.time_budget is None or s.time_budget > 0, "time_budget must be > 0 s or None"),
        (s.lr > 0, f"lr must be > 0, got {s.lr}"),
        (s.batch_size is None or s.batch_size >= 1, f"batch_size must be >= 1: {s.batch_size}"),
        (0 <= s.epsilon < 1, f"epsilon must be in [0, 1), got {s.epsilon}"),
        (s.positivity_margin >= 0, "positivity_margin must be >= 0"),
        (0 <= s.decrease_margin < 1 - s.epsilon, "decrease_margin must be in [0, 1 − ε)"),
        (s.mu_init > 0 and s.mu_max >= s.mu_init, "need 0 < mu_init <= mu_max"),
        (s.mu_growth >= 1, "mu_growth must be >= 1"),
        (0 < s.violation_shrink <= 1, "violation_shrink must be in (0, 1]"),
        (s.patience >= 1, "patience must be >= 1"),
        (s.tol >= 0, "tol must be >= 0"),
        (s.end_tolerance >= 0, "end_tolerance must be >= 0 (inf: no check)"),
        (s.max_speed is None or s.max_speed > 0, "max_speed must be > 0 or None"),
        (s.taper_radius is None or s.taper_radius > 0, "taper_radius must be > 0 or None"),
        (s.dtype in ("float32", "float64"), f"dtype must be float32 or float64, got {s.dtype!r}"),
        (s.hidden is None or (len(s.hidden) > 0 and min(s.hidden) > 0), "bad hidden widths"),
        (s.threads is None or s.threads >= 1, "threads must be >= 1 or None"),
        (math.isfinite(s.goal_radius) and s.goal_radius >= 0, "goal_radius must be >= 0"),
        (s.workspace_points >= 0, f"workspace_points must be >= 0, got {s.workspace_points}"),
        (math.isfinite(s.workspace_pad) and s.workspace_pad >= 0, "workspace_pad must be >= 0"),
        (0 <= s.workspace_delta < 1, f"workspace_delta must be in [0, 1): {s.workspace_delta}"),
        (s.guide_points >= 0, f"guide_points must be >= 0, got {s.guide_points}"),
        (s.guide_hard >= 0, f"guide_hard must be >= 0, got {s.guide_hard}"),
        (math.isfinite(s.guide_pad) and s.guide_pad >= 0, "guide_pad must be >= 0"),
        (math.isfinite(s.guide_lookahead) and s.guide_lookahead >= 0, "guide_lookahead >= 0"),
        (-1 < s.guide_delta < 1, f"guide_delta must be in (-1, 1), got {s.guide_delta}"),
        (math.isfinite(s.guide_weight) and s.guide_weight >= 0, "guide_weight must be >= 0"),
        (0 <= s.guide_positivity < 1, "guide_positivity must be in [0, 1)"),
    ]
    for ok, msg in checks:
        if not ok:
            raise TrainingError(f"LyapunovSettings: {msg}")
    return s


# ---------------------------------------------------------------------------------------------
# The model
# ---------------------------------------------------------------------------------------------


class LyapunovNet(torch.nn.Module):
    """V(x) = φ((x − x_g)/s) − φ(0) + ‖(x − x_g)/s‖, φ a tanh MLP (see the module docstring).

    ``goal`` (d,) in m, ``scale`` s in m. Parameters are created in ``dtype``; :meth:`to` /
    :meth:`double` convert them as for any module.
    """

    goal: torch.Tensor

    def __init__(
        self,
        goal: ArrayLike,
        scale: float,
        hidden: Sequence[int] | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__()
        g = np.asarray(goal, dtype=np.float64).ravel()
        if g.size < 1 or not np.all(np.isfinite(g)):
            raise TrainingError(f"LyapunovNet: the goal must be a finite vector, got {g}")
        if not (math.isfinite(scale) and scale > 0):
            raise TrainingError(f"LyapunovNet: the scale must be a positive length, got {scale}")
        d = int(g.size)
        widths = default_hidden(d) if hidden is None else tuple(int(h) for h in hidden)
        if not widths or min(widths) < 1:
            raise TrainingError(f"LyapunovNet: bad hidden widths {widths}")
        self.dimension = d
        self.scale = float(scale)
        self.hidden = widths
        self.register_buffer("goal", torch.tensor(g, dtype=dtype))
        sizes = (d, *widths)
        self.hidden_layers = torch.nn.ModuleList(
            torch.nn.Linear(a, b, dtype=dtype) for a, b in itertools.pairwise(sizes)
        )
        self.output = torch.nn.Linear(sizes[-1], 1, dtype=dtype)

    # -- evaluation ----------------------------------------------------------------------------
    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        """u = (x − x_g)/s, (B, d) → (B, d)."""
        return (x - self.goal) / self.scale

    def phi(self, u: torch.Tensor) -> torch.Tensor:
        """φ(u) (B,) at normalised positions u (B, d)."""
        h = u
        for layer in self.hidden_layers:
            h = torch.tanh(layer(h))
        return self.output(h).squeeze(-1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """V (B,) at positions x (B, d) m, built from plain autograd-friendly operations."""
        u = self.normalise(x)
        r = torch.linalg.vector_norm(u, dim=-1)
        v = self.phi(u) - self.phi(torch.zeros_like(u[:1])) + r
        return torch.where(r > 0, v, torch.zeros_like(v))

    def value_and_gradient_normalised(self, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """V (B,) and ∂V/∂u (B, d) at normalised positions u (B, d).

        The input gradient is written out (a backward pass through the tanh layers) instead of
        calling autograd with ``create_graph``: the result is an ordinary differentiable
        expression of the parameters, so the training loss needs a single backward pass.
        """
        hs: list[torch.Tensor] = []
        h = u
        for layer in self.hidden_layers:
            h = torch.tanh(layer(h))
            hs.append(h)
        phi = self.output(h).squeeze(-1)  # (B,)
        phi0 = self.phi(torch.zeros_like(u[:1]))  # (1,)
        r = torch.linalg.vector_norm(u, dim=-1)  # (B,)
        v = torch.where(r > 0, phi - phi0 + r, torch.zeros_like(phi))
        g: torch.Tensor = self.output.weight  # (1, H_L): ∂φ/∂h_L
        for k in range(len(hs) - 1, -1, -1):
            w = cast(torch.nn.Linear, self.hidden_layers[k]).weight  # (H_k, H_{k-1})
            g = (g * (1.0 - hs[k] * hs[k])) @ w  # (B, H_{k-1})
        unit = u / r.clamp_min(_TINY).unsqueeze(-1)  # ∂‖u‖/∂u, 0 at the goal
        return v, g + unit

    def value_and_gradient(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """V (B,) and ∇V (B, d) in 1/m at positions x (B, d) m."""
        v, du = self.value_and_gradient_normalised(self.normalise(x))
        return v, du / self.scale

    # -- arrays --------------------------------------------------------------------------------
    def arrays(self) -> dict[str, FloatArray]:
        """The parameters as float64 NumPy arrays, keyed by their state-dict names."""
        return {
            k: v.detach().cpu().to(torch.float64).numpy().copy()
            for k, v in self.state_dict().items()
            if k != "goal"
        }

    def load_arrays(self, arrays: dict[str, NDArray[Any]]) -> None:
        """Set the parameters from :meth:`arrays` output; shapes must match."""
        own = {k: v for k, v in self.state_dict().items() if k != "goal"}
        missing = sorted(set(own) - set(arrays))
        extra = sorted(set(arrays) - set(own))
        if missing or extra:
            raise ModelFileError(
                f"network weights do not match the architecture {self.hidden} "
                f"(missing: {missing or 'none'}, unexpected: {extra or 'none'})"
            )
        with torch.no_grad():
            for k, t in own.items():
                a = np.asarray(arrays[k])
                if tuple(a.shape) != tuple(t.shape):
                    raise ModelFileError(
                        f"weight {k!r} has shape {a.shape}, the architecture {self.hidden} "
                        f"in {self.dimension}D needs {tuple(t.shape)}"
                    )
                if not np.all(np.isfinite(a)):
                    raise ModelFileError(f"weight {k!r} contains NaN or infinite values")
                t.copy_(torch.as_tensor(a, dtype=t.dtype))

    def layers(self) -> list[tuple[FloatArray, FloatArray]]:
        """[(W (in, out), b (out,)) float64] for every layer, the output layer last."""
        out = []
        for lin in [*self.hidden_layers, self.output]:
            w = lin.weight.detach().cpu().to(torch.float64).numpy().T.copy()
            b = lin.bias.detach().cpu().to(torch.float64).numpy().copy()
            out.append((w, b))
        return out


# ---------------------------------------------------------------------------------------------
# Fast NumPy inference
# ---------------------------------------------------------------------------------------------


@dataclass
class _Layers:
    """The weights of one precision: hidden (W (in, out), b (out,)) and the output layer."""

    w: list[NDArray[Any]]
    b: list[NDArray[Any]]
    w_out: NDArray[Any]  # (H_L,)
    b_out: float
    dtype: np.dtype[Any]
    phi0: float = 0.0  # φ(0) through this precision's batch path


class NumpyLyapunov:
    """V and ∇V of a :class:`LyapunovNet` in hand-written NumPy (forward + input-gradient pass).

    :meth:`single` evaluates one state with preallocated float64 buffers (tens of µs; not
    thread-safe: use one instance per thread); :meth:`batch` evaluates (B, d) states in chunks
    of ``chunk`` rows of matrix multiplies, in float64 or float32.
    """

    def __init__(self, net: LyapunovNet, chunk: int = 2048) -> None:
        layers = net.layers()
        self.goal = net.goal.detach().cpu().to(torch.float64).numpy().copy()
        self.scale = float(net.scale)
        self.inv_scale = 1.0 / self.scale
        self.dimension = int(self.goal.size)
        self.chunk = int(chunk)
        w_out, b_out = layers[-1]
        self._layers: dict[str, _Layers] = {}
        for name in ("float64", "float32"):
            dt = np.dtype(name)
            lay = _Layers(
                [np.ascontiguousarray(w, dt) for w, _ in layers[:-1]],
                [b.astype(dt) for _, b in layers[:-1]],
                np.ascontiguousarray(w_out[:, 0], dt),
                float(b_out[0]),
                dt,
            )
            phi, _ = self._chunk(np.zeros((1, self.dimension), dt), lay, False, None)
            lay.phi0 = float(phi[0])
            self._layers[name] = lay
        widths = [w.shape[1] for w, _ in layers[:-1]]
        # Single-state buffers (float64).
        self._u = np.zeros(self.dimension)
        self._h = [np.zeros(n) for n in widths]
        self._g = [np.zeros(n) for n in widths]
        self._gin = np.zeros(self.dimension)
        self._phi0_single = self._single_phi(np.zeros(self.dimension))

    # -- one state -------------------------------------------------------------------------------
    def _single_phi(self, u: FloatArray) -> float:
        lay = self._layers["float64"]
        h_prev = u
        for w, b, h in zip(lay.w, lay.b, self._h, strict=True):
            np.dot(h_prev, w, out=h)
            h += b
            np.tanh(h, out=h)
            h_prev = h
        return float(np.dot(h_prev, lay.w_out)) + lay.b_out

    def single_value(self, x: FloatArray) -> float:
        """V at one position x (d,) m (the forward pass only), float64."""
        u = self._u
        np.subtract(x, self.goal, out=u)
        u *= self.inv_scale
        r = math.sqrt(float(np.dot(u, u)))
        return self._single_phi(u) - self._phi0_single + r if r > 0.0 else 0.0

    def single(self, x: FloatArray) -> tuple[float, FloatArray]:
        """V and ∇V (d,) in 1/m at one position x (d,) m, float64.

        The returned gradient is a fresh array; the work buffers are reused between calls.
        """
        u = self._u
        np.subtract(x, self.goal, out=u)
        u *= self.inv_scale
        phi = self._single_phi(u)
        lay = self._layers["float64"]
        ws, hs, gs = lay.w, self._h, self._g
        n = len(ws)
        g = gs[n - 1]
        np.multiply(hs[n - 1], hs[n - 1], out=g)
        np.subtract(1.0, g, out=g)
        g *= lay.w_out
        for k in range(n - 1, 0, -1):
            gk = gs[k - 1]
            np.dot(ws[k], g, out=gk)  # (H_{k-1}, H_k) @ (H_k,)
            t = hs[k - 1]
            np.multiply(t, t, out=t)  # the activation is not needed any more
            np.subtract(1.0, t, out=t)
            gk *= t
            g = gk
        grad = np.dot(ws[0], g, out=self._gin)  # (d,)
        r = math.sqrt(float(np.dot(u, u)))
        if r > 0.0:
            grad = (grad + u * (1.0 / r)) * self.inv_scale
            return phi - self._phi0_single + r, grad
        return 0.0, grad * self.inv_scale

    # -- batches ---------------------------------------------------------------------------------
    @staticmethod
    def _chunk(
        u: NDArray[Any], lay: _Layers, gradient: bool, bufs: list[NDArray[Any]] | None
    ) -> tuple[NDArray[Any], NDArray[Any] | None]:
        """φ(u) (C,) and ∂φ/∂u (C, d) (None without ``gradient``) for u (C, d)."""
        c = u.shape[0]
        one = lay.dtype.type(1.0)
        hs = []
        h_prev = u
        for k, (w, b) in enumerate(zip(lay.w, lay.b, strict=True)):
            h = np.matmul(h_prev, w) if bufs is None else np.matmul(h_prev, w, out=bufs[k][:c])
            h += b
            np.tanh(h, out=h)
            hs.append(h)
            h_prev = h
        phi = h_prev @ lay.w_out + lay.dtype.type(lay.b_out)  # (C,)
        if not gradient:
            return phi, None
        g = hs[-1]
        np.multiply(g, g, out=g)
        np.subtract(one, g, out=g)
        g *= lay.w_out
        for k in range(len(lay.w) - 1, 0, -1):
            t = hs[k - 1]
            gk = np.matmul(g, lay.w[k].T)  # (C, H_{k-1})
            np.multiply(t, t, out=t)
            np.subtract(one, t, out=t)
            gk *= t
            g = gk
        return phi, g @ lay.w[0].T  # (C, d)

    def batch(
        self,
        x: ArrayLike,
        gradient: bool = True,
        precision: str = "float64",
        workers: int | None = None,
    ) -> tuple[NDArray[Any], NDArray[Any] | None]:
        """V (B,) and ∇V (B, d) in 1/m (None without ``gradient``) at positions x (B, d) m.

        ``precision`` "float64" (default) or "float32" (several times faster; for field plots).
        ``workers``: threads that share a large batch (default: up to 4 of the CPUs available,
        for batches of at least 8 chunks); while they run, BLAS is limited to one thread each
        (threadpoolctl), process-wide.
        """
        lay = self._layers.get(precision)
        if lay is None:
            raise ValueError(f"precision must be 'float64' or 'float32', got {precision!r}")
        xx = np.asarray(x, dtype=np.float64)
        if xx.ndim != 2 or xx.shape[1] != self.dimension:
            raise ValueError(f"expected positions (B, {self.dimension}), got {xx.shape}")
        n = xx.shape[0]
        values = np.empty(n, dtype=lay.dtype)
        grads = np.empty((n, self.dimension), dtype=lay.dtype) if gradient else None
        if workers is None:
            workers = _default_workers() if n >= 8 * self.chunk else 1
        workers = max(1, min(int(workers), n // self.chunk))
        if workers == 1:
            self._run(xx, 0, n, values, grads, lay)
            return values, grads
        from threadpoolctl import threadpool_limits

        bounds = np.linspace(0, n, workers + 1).astype(int)
        with threadpool_limits(1, user_api="blas"):
            jobs = [
                _thread_pool(workers).submit(self._run, xx, lo, hi, values, grads, lay)
                for lo, hi in itertools.pairwise(bounds)
            ]
            for job in jobs:
                job.result()
        return values, grads

    def _run(
        self,
        xx: FloatArray,
        lo: int,
        hi: int,
        values: NDArray[Any],
        grads: NDArray[Any] | None,
        lay: _Layers,
    ) -> None:
        """Fill values[lo:hi] (and grads[lo:hi]) chunk by chunk with this call's own buffers."""
        dt = lay.dtype
        c = min(self.chunk, max(hi - lo, 1))
        bufs = [np.empty((c, w.shape[1]), dtype=dt) for w in lay.w]
        phi0 = dt.type(lay.phi0)
        inv = dt.type(self.inv_scale)
        for i in range(lo, hi, c):
            j = min(i + c, hi)
            u = ((xx[i:j] - self.goal) * self.inv_scale).astype(dt, copy=False)
            phi, g = self._chunk(u, lay, grads is not None, bufs)
            r = np.sqrt(np.einsum("ij,ij->i", u, u))  # (C,)
            v = phi - phi0 + r
            v[r == 0] = 0.0
            values[i:j] = v
            if grads is not None and g is not None:
                g += u / np.maximum(r, _TINY)[:, None]
                g *= inv
                grads[i:j] = g


_POOLS: dict[int, ThreadPoolExecutor] = {}


def _thread_pool(workers: int) -> ThreadPoolExecutor:
    pool = _POOLS.get(workers)
    if pool is None:
        pool = _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="lyapunov")
    return pool


def _default_workers() -> int:
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        n = os.cpu_count() or 1
    return max(1, min(4, n))


def _unit(grad: NDArray[Any]) -> NDArray[Any]:
    """−grad / ‖grad‖ row-wise (B, d); 0 where the gradient vanishes."""
    n = np.sqrt(np.einsum("ij,ij->i", grad, grad))[:, None]
    return np.divide(-grad, n, out=np.zeros_like(grad), where=n > 0)


# ---------------------------------------------------------------------------------------------
# The policy
# ---------------------------------------------------------------------------------------------


@dataclass
class TrainingState:
    """What :func:`fit_lyapunov` needs to continue a run exactly where it stopped.

    The multipliers belong to the training pairs of one dataset (``fingerprint``); resuming on
    other data keeps only the weights.
    """

    epoch: int  # epochs trained so far (all calls)
    mu: float  # augmented-Lagrangian penalty
    lambda_positivity: FloatArray  # (P,) multipliers of V(x_n) > 0
    lambda_decrease: FloatArray  # (P,) multipliers of V(x_{n+1}) <= (1 − ε) V(x_n)
    last_violation: float  # max constraint violation at the last μ update
    weights: dict[str, FloatArray]  # the last iterate (the policy holds the best feasible one)
    adam: dict[str, FloatArray]  # Adam moments, keyed "exp_avg.i" / "exp_avg_sq.i"
    adam_step: int  # Adam's step count
    fingerprint: str  # sha256 of the training data
    elapsed: float = 0.0  # s of training wall time so far (all calls)
    # (N,) multipliers of the workspace condition (empty when it is off)
    lambda_workspace: FloatArray = field(default_factory=lambda: np.zeros(0))


class LyapunovPolicy(Policy):
    """π(x) = −∇V/‖∇V‖ · speed(x) for a learned :class:`LyapunovNet` (module docstring).

    ``policy(x)`` (B, d) or (d,) returns velocities in m/s, ``policy.value(x)`` returns V.
    ``direction``, ``value_and_gradient`` and ``query`` are the raw NumPy kernels.
    """

    kind = "lyapunov"

    def __init__(
        self,
        net: LyapunovNet,
        speed: SpeedProfile,
        settings: LyapunovSettings | None = None,
        training_state: TrainingState | None = None,
        info: dict[str, Any] | None = None,
    ) -> None:
        self.net = copy.deepcopy(net).to(torch.float64).eval().requires_grad_(False)
        self.goal = self.net.goal.numpy().copy()
        self.speed = speed
        self.settings = settings if settings is not None else LyapunovSettings()
        self.training_state = training_state
        self.info = dict(info or {})
        self.kernel = NumpyLyapunov(self.net)

    @property
    def scale(self) -> float:
        """s, the normalisation length (m)."""
        return self.net.scale

    # -- kernels ----------------------------------------------------------------------------------
    def value_and_gradient(
        self, x: ArrayLike, precision: str = "float64"
    ) -> tuple[FloatArray, FloatArray]:
        """V (B,) and ∇V (B, d) in 1/m at positions x (B, d) m; x (d,) gives V () and ∇V (d,).

        ``precision="float32"`` trades accuracy (~1e-6 relative) for speed on large batches.
        """
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim == 1 and arr.shape[0] == self.dimension:
            v, g = self.kernel.single(arr)
            return np.asarray(v), g
        v_b, g_b = self.kernel.batch(arr, True, precision)
        assert g_b is not None
        return v_b, g_b

    def direction(self, x: ArrayLike, precision: str = "float64") -> FloatArray:
        """Unit directions −∇V/‖∇V‖ (B, d) at positions x (B, d) (or (d,)); 0 where ∇V = 0."""
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim == 1:
            d, _ = self.query(arr)
            return d
        _, g = self.kernel.batch(arr, True, precision)
        assert g is not None
        return _unit(g)

    def query(self, x: FloatArray) -> tuple[FloatArray, float]:
        """Direction (d,) and V at one position x (d,) m: the control-loop path."""
        v, g = self.kernel.single(x)
        n = math.sqrt(float(np.dot(g, g)))
        if n > 0.0:
            return g * (-1.0 / n), v
        return np.zeros(self.dimension), v

    def batch_velocity(self, x: FloatArray) -> FloatArray:
        if x.shape[0] == 1:
            d, _ = self.query(x[0])
            direction = d[None, :]
        else:
            direction = self.direction(x)
        return self.speed.apply(direction, x, self.goal)

    def velocity_and_value(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Velocities (B, d) and V (B,) at positions x (B, d) from one network pass (the
        gradient pass yields V too); rollouts and the modulation use it."""
        if x.shape[0] == 1:
            d, v = self.query(x[0])
            return self.speed.apply(d[None, :], x, self.goal), np.array([v])
        value, g = self.kernel.batch(x, True)
        assert g is not None
        return self.speed.apply(_unit(g), x, self.goal), value

    def batch_value(self, x: FloatArray) -> FloatArray:
        if x.shape[0] == 1:
            return np.array([self.kernel.single_value(x[0])])
        v, _ = self.kernel.batch(x, False)
        return v

    # -- persistence ------------------------------------------------------------------------------
    def state(self) -> tuple[dict[str, FloatArray], dict[str, Any]]:
        tensors: dict[str, FloatArray] = {"goal": self.goal.copy()}
        tensors.update({f"net.{k}": v for k, v in self.net.arrays().items()})
        config: dict[str, Any] = {
            "dimension": self.dimension,
            "hidden": list(self.net.hidden),
            "scale": self.scale,
            "speed": self.speed.to_config(),
            "settings": settings_dict(self.settings),
            "info": _jsonable(self.info),
            "training": None,
        }
        ts = self.training_state
        if ts is not None:
            tensors["train.lambda_positivity"] = ts.lambda_positivity
            tensors["train.lambda_decrease"] = ts.lambda_decrease
            if ts.lambda_workspace.size:
                tensors["train.lambda_workspace"] = ts.lambda_workspace
            tensors.update({f"train.net.{k}": v for k, v in ts.weights.items()})
            tensors.update({f"train.adam.{k}": v for k, v in ts.adam.items()})
            config["training"] = {
                "epoch": ts.epoch,
                "mu": ts.mu,
                "last_violation": ts.last_violation,
                "adam_step": ts.adam_step,
                "fingerprint": ts.fingerprint,
                "elapsed": ts.elapsed,
            }
        return tensors, config

    @classmethod
    def from_state(cls, tensors: dict[str, FloatArray], config: dict[str, Any]) -> Policy:
        try:
            d = int(config["dimension"])
            goal = np.asarray(tensors["goal"], dtype=np.float64)
            if goal.shape != (d,):
                raise ModelFileError(f"goal has shape {goal.shape}, the config says {d}D")
            net = LyapunovNet(goal, float(config["scale"]), config["hidden"])
            net.load_arrays(
                {k[4:]: v for k, v in tensors.items() if k.startswith("net.")},
            )
            speed = SpeedProfile.from_config(config["speed"])
            settings = settings_from_dict(LyapunovSettings, config.get("settings", {}))
            ts = None
            tcfg = config.get("training")
            if tcfg is not None:
                ts = TrainingState(
                    epoch=int(tcfg["epoch"]),
                    mu=float(tcfg["mu"]),
                    lambda_positivity=np.asarray(tensors["train.lambda_positivity"]),
                    lambda_decrease=np.asarray(tensors["train.lambda_decrease"]),
                    last_violation=float(tcfg["last_violation"]),
                    weights={k[10:]: v for k, v in tensors.items() if k.startswith("train.net.")},
                    adam={k[11:]: v for k, v in tensors.items() if k.startswith("train.adam.")},
                    adam_step=int(tcfg["adam_step"]),
                    fingerprint=str(tcfg["fingerprint"]),
                    elapsed=float(tcfg.get("elapsed", 0.0)),
                    lambda_workspace=np.asarray(
                        tensors.get("train.lambda_workspace", np.zeros(0)), dtype=np.float64
                    ),
                )
        except TrainingError as exc:
            raise ModelFileError(f"the lyapunov model config is invalid: {exc}") from None
        return cls(net, speed, settings, ts, config.get("info", {}))


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float | int | str | bool) or obj is None:
        return obj
    return str(obj)


# ---------------------------------------------------------------------------------------------
# Training data
# ---------------------------------------------------------------------------------------------


@dataclass
class _PairData:
    """The training pairs of a dataset, normalised (see :func:`_prepare_pairs`)."""

    u: FloatArray  # (M, d) normalised positions
    pair_row: NDArray[np.int64]  # (P,) row of x_n (x_{n+1} is the next row)
    direction: FloatArray  # (P, d) unit demonstrated velocity (0 where dropped)
    direction_mask: NDArray[np.bool_]  # (P,) pairs in the direction term
    positivity_mask: NDArray[np.bool_]  # (P,) pairs with V(x_n) > 0
    decrease_mask: NDArray[np.bool_]  # (P,) pairs with the decrease constraint
    radius: FloatArray  # (P,) ‖u_n‖
    offsets: NDArray[np.int64]  # (K,) first row of each demonstration
    lengths: NDArray[np.int64]  # (K,)
    counts: dict[str, int] = field(default_factory=dict)


def _fingerprint(demos: Demonstrations) -> str:
    h = hashlib.sha256()
    for a in (demos.positions, demos.velocities, demos.lengths, demos.goal):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _extent_box(demos: Demonstrations) -> tuple[FloatArray, FloatArray, Any]:
    """Lower and upper corners (d,) of the data ∪ goal (∪ scene limits) box, and the scene."""
    lo = np.minimum(demos.positions.min(axis=0), demos.goal)
    hi = np.maximum(demos.positions.max(axis=0), demos.goal)
    scene = None
    if demos.scene.strip():
        from lyapunov_policy.scene.scene import parse_scene

        scene = parse_scene(demos.scene, where="<demonstrations scene>")
        if scene.dimension == demos.dimension:
            lo = np.minimum(lo, scene.lower)
            hi = np.maximum(hi, scene.upper)
    return lo, hi, scene


def _check_demos(demos: Demonstrations, settings: LyapunovSettings, scale: float) -> None:
    for name, arr in (("positions", demos.positions), ("velocities", demos.velocities)):
        if not np.all(np.isfinite(arr)):
            row = int(np.argwhere(~np.isfinite(arr))[0][0])
            raise DatasetError(f"{name} contain NaN or infinite values (first at row {row})")
    if demos.positions.shape[0] < 2:
        raise DatasetError("need at least one demonstration with two points")
    if math.isfinite(settings.end_tolerance):
        ends = demos.positions[demos.offsets + demos.lengths - 1]
        err = np.linalg.norm(ends - demos.goal, axis=1)
        bad = err > settings.end_tolerance * scale
        if bad.any():
            k = int(np.argmax(err))
            raise DatasetError(
                f"{int(bad.sum())} demonstration(s) do not end at the goal {demos.goal.tolist()}: "
                f"demonstration {k} ends {err[k]:.4g} away (allowed: end_tolerance "
                f"{settings.end_tolerance} × scale {scale:.4g}); fix the data or pass "
                "end_tolerance=math.inf to train anyway"
            )


def _prepare_pairs(
    demos: Demonstrations, goal: FloatArray, scale: float, goal_radius: float = 0.0
) -> _PairData:
    """Normalise positions and classify the consecutive pairs of every demonstration.

    Dropped (and counted): zero-length velocities from the direction term; pairs that start at
    the goal (within 1e-9 × s, or within ``goal_radius``, in the units of the data) from both
    constraints (V = 0 there; inside a small ball demonstrations may overshoot and come back,
    which no V with its minimum at the goal allows); pairs with zero displacement from the
    decrease constraint (V(x) ≤ (1 − ε) V(x) is impossible).
    """
    u = (demos.positions - goal) / scale  # (M, d)
    offsets, lengths = demos.offsets, demos.lengths
    last = offsets + lengths - 1
    mask = np.ones(len(u), dtype=bool)
    mask[last] = False
    pair_row = np.flatnonzero(mask).astype(np.int64)
    vel = demos.velocities[pair_row]
    speed = np.linalg.norm(vel, axis=1)
    top = float(speed.max()) if speed.size else 0.0
    direction_mask = speed > 1e-12 * max(top, _TINY)
    direction = np.zeros_like(vel)
    direction[direction_mask] = vel[direction_mask] / speed[direction_mask, None]
    radius = np.linalg.norm(u[pair_row], axis=1)
    step = np.linalg.norm(u[pair_row + 1] - u[pair_row], axis=1)
    positivity_mask = (radius > _GOAL_RADIUS) & (radius * scale > goal_radius)
    decrease_mask = positivity_mask & (step > _GOAL_RADIUS)
    counts = {
        "pairs": int(pair_row.size),
        "dropped_zero_velocity": int((~direction_mask).sum()),
        "dropped_at_goal": int((~positivity_mask).sum()),
        "dropped_zero_displacement": int((positivity_mask & ~decrease_mask).sum()),
    }
    if not direction_mask.any():
        raise DatasetError(
            "no usable training pairs: every demonstrated velocity has zero length "
            f"({counts['pairs']} pairs)"
        )
    return _PairData(
        u,
        pair_row,
        direction,
        direction_mask,
        positivity_mask,
        decrease_mask,
        radius,
        offsets,
        lengths,
        counts,
    )


def _default_speed(
    demos: Demonstrations, scene: Any, extent: float, settings: LyapunovSettings
) -> SpeedProfile:
    """The scene's profile when there is a scene, else one from the demonstration speeds.

    Without a scene: the top speed is the 90th percentile of the non-zero demonstrated speeds
    and the taper radius 5% of the demonstrations' extent, with no per-axis limit.
    """
    if scene is not None and scene.dimension == demos.dimension:
        base = SpeedProfile.for_scene(scene.velocity_limit, scene.scale)
    else:
        speeds = np.linalg.norm(demos.velocities, axis=1)
        speeds = speeds[speeds > 0]
        top = float(np.percentile(speeds, 90)) if speeds.size else 1.0
        base = SpeedProfile(top, 0.05 * extent, None)
    return SpeedProfile(
        settings.max_speed if settings.max_speed is not None else base.max_speed,
        settings.taper_radius if settings.taper_radius is not None else base.taper_radius,
        base.velocity_limit,
    )


def workspace_points(demos: Demonstrations, settings: LyapunovSettings) -> FloatArray:
    """The fixed points (N, d) in m where training enforces the workspace condition.

    N = ``settings.workspace_points`` points of a scrambled Sobol sequence (seed 0, so the same
    settings and data always give the same points) over ``settings.workspace_box`` or, when
    that is None, the box of the demonstrations and the goal grown by ``workspace_pad`` × its
    largest extent on every side; points within 1e-9 × s of the goal are dropped (the
    condition is void there). N = 0 gives a (0, d) array.
    """
    from scipy.stats import qmc

    d = demos.dimension
    n = int(settings.workspace_points)
    if n == 0:
        return np.zeros((0, d))
    if settings.workspace_box is not None:
        lo = np.asarray(settings.workspace_box[0], dtype=np.float64)
        hi = np.asarray(settings.workspace_box[1], dtype=np.float64)
        if lo.shape != (d,) or hi.shape != (d,):
            raise TrainingError(
                f"workspace_box has {lo.size}-D corners but the demonstrations are {d}D"
            )
    else:
        lo = np.minimum(demos.positions.min(axis=0), demos.goal)
        hi = np.maximum(demos.positions.max(axis=0), demos.goal)
        pad = settings.workspace_pad * max(float(np.max(hi - lo)), _TINY)
        lo, hi = lo - pad, hi + pad
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Sobol balance warning for N not a power of 2
        unit = qmc.Sobol(d, scramble=True, seed=0).random(n)  # (N, d) in [0, 1)
    x = lo + unit * (hi - lo)
    scale = max(float(np.max(hi - lo)), _TINY)
    return x[np.linalg.norm(x - demos.goal, axis=1) > _GOAL_RADIUS * scale]


def guide_box(demos: Demonstrations, settings: LyapunovSettings) -> tuple[FloatArray, FloatArray]:
    """Lower and upper corners (d,) m of the box the guide points are drawn from:
    ``settings.guide_box``, or the box of the demonstrations and the goal grown by
    ``guide_pad`` × its largest extent on every side."""
    d = demos.dimension
    if settings.guide_box is not None:
        lo = np.asarray(settings.guide_box[0], dtype=np.float64)
        hi = np.asarray(settings.guide_box[1], dtype=np.float64)
        if lo.shape != (d,) or hi.shape != (d,):
            raise TrainingError(
                f"guide_box has {lo.size}-D corners but the demonstrations are {d}D"
            )
        return lo, hi
    lo = np.minimum(demos.positions.min(axis=0), demos.goal)
    hi = np.maximum(demos.positions.max(axis=0), demos.goal)
    pad = settings.guide_pad * max(float(np.max(hi - lo)), _TINY)
    return lo - pad, hi + pad


class _Guide:
    """The guide field of the workspace condition, in normalised coordinates.

    For a point u, the guide is the unit vector from u to the point ``lookahead`` (normalised
    arc length) further along the demonstration point nearest to u (capped at the
    demonstration's end, the goal). Following it from anywhere leads onto a demonstration and
    along it to the goal, so a V that decreases along it has no local minimum but the goal.
    """

    def __init__(
        self, data: _PairData, lower: FloatArray, upper: FloatArray, lookahead: float
    ) -> None:
        self.points = data.u  # (M, d)
        ahead = np.empty(len(data.u), dtype=np.int64)
        for off, n in zip(data.offsets, data.lengths, strict=True):
            seg = np.linalg.norm(np.diff(data.u[off : off + n], axis=0), axis=1)
            arc = np.concatenate([[0.0], np.cumsum(seg)])  # (n,)
            j = np.searchsorted(arc, arc + lookahead, side="left")
            ahead[off : off + n] = off + np.minimum(j, n - 1)
        self.targets = data.u[ahead]  # (M, d) the lookahead point of every demonstration point
        self.lower, self.upper = lower, upper  # (d,) normalised box

    def directions(self, u: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Unit guide directions (n, d) at normalised points u (n, d) and a mask (n,) of the
        points where it is defined (not at their target: there the direction is 0)."""
        d2 = (
            np.einsum("ij,ij->i", u, u)[:, None]
            - 2.0 * u @ self.points.T
            + np.einsum("ij,ij->i", self.points, self.points)[None, :]
        )  # (n, M) squared distances
        target = self.targets[np.argmin(d2, axis=1)] - u  # (n, d)
        norm = np.linalg.norm(target, axis=1)
        ok = norm > _GOAL_RADIUS
        return np.divide(target, norm[:, None], out=np.zeros_like(target), where=ok[:, None]), ok

    def sample(self, rng: np.random.Generator, n: int) -> tuple[FloatArray, FloatArray]:
        """n uniform points u (n', d) of the box (n' <= n: points at their target dropped) and
        their unit guide directions (n', d)."""
        d = self.points.shape[1]
        u = self.lower + rng.random((n, d)) * (self.upper - self.lower)  # (n, d)
        g, ok = self.directions(u)
        return u[ok], g[ok]


def guide_field(
    demos: Demonstrations, x: ArrayLike, settings: LyapunovSettings | None = None
) -> FloatArray:
    """The guide directions g(x) (B, d) of the guide condition at positions x (B, d) m.

    g(x) is the unit vector from x to the point ``settings.guide_lookahead`` × s further along
    the demonstration that holds the demonstration point nearest to x (its end at most; s the
    normalisation length of :func:`fit_lyapunov`); 0 where x is that point.
    """
    s = _settings_with(settings, {})
    xx = np.asarray(x, dtype=np.float64)
    if xx.ndim != 2 or xx.shape[1] != demos.dimension:
        raise ValueError(f"expected positions (B, {demos.dimension}), got {xx.shape}")
    lo, hi, _ = _extent_box(demos)
    scale = float(np.max(hi - lo)) or 1.0
    data = _prepare_pairs(demos, demos.goal, scale)
    zero = np.zeros(demos.dimension)
    guide = _Guide(data, zero, zero, s.guide_lookahead)
    g, _ = guide.directions((xx - demos.goal) / scale)
    return g


def _resolve_device(device: str | torch.device) -> torch.device:
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise TrainingError(f"unknown device {device!r} (use 'cpu' or 'cuda'): {exc}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise TrainingError(
            f"device {device!r} requested but CUDA is not available to this torch "
            f"({torch.__version__}); train with device='cpu'"
        )
    if dev.type not in ("cpu", "cuda"):
        raise TrainingError(f"unsupported device {device!r} (use 'cpu' or 'cuda')")
    return dev


def _batches(
    data: _PairData, batch_size: int, rng: np.random.Generator
) -> Iterator[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]]:
    """Mini-batches of whole demonstrations in a random order.

    Yields (rows (n_b,) into u, local index of x_n (p_b,) within rows, global pair ids (p_b,)).
    """
    order = rng.permutation(data.lengths.size)
    lengths = data.lengths[order]
    offsets = data.offsets[order]
    pair_offsets = data.offsets[order] - order  # demonstration k's pairs start at offset_k − k
    ends = np.cumsum(lengths)
    start = 0
    while start < order.size:
        base = ends[start - 1] if start > 0 else 0
        stop = int(np.searchsorted(ends, base + batch_size, side="left")) + 1
        stop = min(max(stop, start + 1), order.size)
        sel = slice(start, stop)
        ln, of, po = lengths[sel], offsets[sel], pair_offsets[sel]
        local_start = np.concatenate([[0], np.cumsum(ln)[:-1]])
        rows = np.concatenate([np.arange(o, o + n) for o, n in zip(of, ln, strict=True)])
        local = np.concatenate(
            [np.arange(s, s + n - 1) for s, n in zip(local_start, ln, strict=True)]
        )
        pairs = np.concatenate([np.arange(p, p + n - 1) for p, n in zip(po, ln, strict=True)])
        yield rows, local, pairs
        start = stop


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------


class _Trainer:
    """One run of the augmented-Lagrangian training: network, Adam, multipliers and data."""

    def __init__(
        self,
        net: LyapunovNet,
        data: _PairData,
        s: LyapunovSettings,
        dev: torch.device,
        dtype: torch.dtype,
        batch_size: int,
        u_workspace: FloatArray | None = None,
        guide: _Guide | None = None,
    ) -> None:
        self.net, self.data, self.s, self.dev, self.dtype = net, data, s, dev, dtype
        self.guide = guide
        self.guide_bad = 0.0  # fraction of the last epoch's guide points with cos(−∇V, g) <= 0
        d = data.u.shape[1]
        cap = max(8 * s.guide_hard, 1)
        self.hard_u = np.zeros((cap, d))  # ring buffer of guide points that violated the hinge
        self.hard_t = np.zeros((cap, d))
        self.hard_n = 0  # points stored so far (all time)
        self.batch_size = batch_size
        self.optimizer = torch.optim.Adam(net.parameters(), lr=s.lr)
        n_pairs = data.pair_row.size
        self.lam_pos = torch.zeros(n_pairs, dtype=dtype, device=dev)  # λ of g⁺
        self.lam_dec = torch.zeros(n_pairs, dtype=dtype, device=dev)  # λ of g↓
        self.mu = s.mu_init
        self.last_violation = math.inf
        self.u = torch.as_tensor(data.u, dtype=dtype, device=dev)  # (M, d)
        self.pair_row = torch.as_tensor(data.pair_row, device=dev)  # (P,)
        self.vdir = torch.as_tensor(data.direction, dtype=dtype, device=dev)  # (P, d)
        self.m_dir = torch.as_tensor(data.direction_mask, device=dev)  # (P,)
        self.m_pos = torch.as_tensor(data.positivity_mask, device=dev)
        self.m_dec = torch.as_tensor(data.decrease_mask, device=dev)
        self.radius = torch.as_tensor(data.radius, dtype=dtype, device=dev)
        self.keep = 1.0 - s.epsilon - s.decrease_margin  # V(x_{n+1}) <= keep · V(x_n)
        uw = np.zeros((0, data.u.shape[1])) if u_workspace is None else u_workspace
        self.u_ws = torch.as_tensor(uw, dtype=dtype, device=dev)  # (N, d) workspace points
        self.r_ws = torch.linalg.vector_norm(self.u_ws, dim=-1)  # (N,)
        self.lam_ws = torch.zeros(len(uw), dtype=dtype, device=dev)  # λ of the radial condition

    # -- resuming ---------------------------------------------------------------------------------
    def restore(self, ts: TrainingState) -> None:
        """Continue from a saved training state of the same data."""
        self.net.load_arrays(ts.weights)
        self.lam_pos = torch.as_tensor(ts.lambda_positivity, dtype=self.dtype).to(self.dev)
        self.lam_dec = torch.as_tensor(ts.lambda_decrease, dtype=self.dtype).to(self.dev)
        self.mu, self.last_violation = ts.mu, ts.last_violation
        if ts.lambda_workspace.size == self.lam_ws.numel():
            self.lam_ws = torch.as_tensor(ts.lambda_workspace, dtype=self.dtype).to(self.dev)
        if not ts.adam:
            return
        params = list(self.net.parameters())
        try:
            state = {
                i: {
                    "step": torch.tensor(float(ts.adam_step)),
                    "exp_avg": torch.as_tensor(ts.adam[f"exp_avg.{i}"], dtype=self.dtype),
                    "exp_avg_sq": torch.as_tensor(ts.adam[f"exp_avg_sq.{i}"], dtype=self.dtype),
                }
                for i in range(len(params))
            }
        except KeyError as exc:
            raise ModelFileError(f"the training state lacks the Adam moment {exc}") from None
        sd = self.optimizer.state_dict()
        sd["state"] = {
            i: {k: (v.to(self.dev) if k != "step" else v) for k, v in st.items()}
            for i, st in state.items()
        }
        self.optimizer.load_state_dict(sd)

    def state(self, epoch: int, fingerprint: str, elapsed: float) -> TrainingState:
        adam: dict[str, FloatArray] = {}
        step = 0
        for i, st in self.optimizer.state_dict()["state"].items():
            adam[f"exp_avg.{i}"] = st["exp_avg"].detach().cpu().to(torch.float64).numpy()
            adam[f"exp_avg_sq.{i}"] = st["exp_avg_sq"].detach().cpu().to(torch.float64).numpy()
            step = int(float(st["step"]))
        return TrainingState(
            epoch=epoch,
            mu=float(self.mu),
            lambda_positivity=self.lam_pos.cpu().to(torch.float64).numpy(),
            lambda_decrease=self.lam_dec.cpu().to(torch.float64).numpy(),
            last_violation=float(self.last_violation),
            weights=self.net.arrays(),
            adam=adam,
            adam_step=step,
            fingerprint=fingerprint,
            elapsed=elapsed,
            lambda_workspace=self.lam_ws.cpu().to(torch.float64).numpy(),
        )

    # -- one epoch --------------------------------------------------------------------------------
    def _batch_loss(
        self, rows: torch.Tensor, local: torch.Tensor, pairs: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, int]:
        """Augmented Lagrangian of one mini-batch: (loss, objective, pairs in the objective)."""
        s, mu = self.s, self.mu
        v, grad = self.net.value_and_gradient_normalised(self.u[rows])  # (n_b,), (n_b, d)
        vn, vn1, gn = v[local], v[local + 1], grad[local]
        md = self.m_dir[pairs]
        cos = (gn * self.vdir[pairs]).sum(-1) / torch.linalg.vector_norm(gn, dim=-1).clamp_min(
            1e-12
        )
        n_dir = int(md.sum())
        objective = ((1.0 + cos) * md).sum() / max(n_dir, 1)  # eq. 13, first term
        g_pos = s.positivity_margin * self.radius[pairs] - vn  # (p_b,)
        g_dec = vn1 - self.keep * vn
        lp, ld = self.lam_pos[pairs], self.lam_dec[pairs]
        psi_pos = (torch.relu(lp + mu * g_pos) ** 2 - lp**2) * self.m_pos[pairs]
        psi_dec = (torch.relu(ld + mu * g_dec) ** 2 - ld**2) * self.m_dec[pairs]
        penalty = (psi_pos.sum() + psi_dec.sum()) / (2.0 * mu * pairs.numel())
        return objective + penalty, objective, n_dir

    def _workspace_gap(self, grad: torch.Tensor) -> torch.Tensor:
        """g_w = δ − cos(∇_uV, u) (N,) at the workspace points from ∂V/∂u (N, d)."""
        radial = (grad * self.u_ws).sum(-1)
        norm = torch.linalg.vector_norm(grad, dim=-1) * self.r_ws
        return self.s.workspace_delta - radial / norm.clamp_min(1e-12)

    def _workspace_penalty(self) -> torch.Tensor:
        """The augmented-Lagrangian term of the workspace condition, all points at once."""
        _, grad = self.net.value_and_gradient_normalised(self.u_ws)  # (N, d)
        g = self._workspace_gap(grad)
        psi = torch.relu(self.lam_ws + self.mu * g) ** 2 - self.lam_ws**2
        return psi.sum() / (2.0 * self.mu * self.lam_ws.numel())

    def _guide_sample(self, rng: np.random.Generator) -> tuple[FloatArray, FloatArray, int]:
        """Guide points (N, d) and their unit guide directions (N, d) for one mini-batch: the
        fresh ones first (how many: the int), then those re-drawn from the ring buffer."""
        assert self.guide is not None
        u, t = self.guide.sample(rng, self.s.guide_points)
        n_fresh = len(u)
        stored = min(self.hard_n, len(self.hard_u))
        if self.s.guide_hard and stored:
            pick = rng.integers(0, stored, self.s.guide_hard)
            u = np.concatenate([u, self.hard_u[pick]])
            t = np.concatenate([t, self.hard_t[pick]])
        return u, t, n_fresh

    def _guide_penalty(self, rng: np.random.Generator) -> tuple[torch.Tensor, int, int]:
        """The weighted guide penalty of one mini-batch (:meth:`_guide_sample`'s points), the
        number of fresh points and how many of them have cos(−∇V, g) <= 0. Stores the fresh
        points that miss the hinge in the ring buffer."""
        u_np, t_np, n_fresh = self._guide_sample(rng)
        u = torch.as_tensor(u_np, dtype=self.dtype, device=self.dev)
        t = torch.as_tensor(t_np, dtype=self.dtype, device=self.dev)
        v, grad = self.net.value_and_gradient_normalised(u)  # (N,), (N, d)
        cos = -(grad * t).sum(-1) / torch.linalg.vector_norm(grad, dim=-1).clamp_min(1e-12)
        if self.s.guide_hard:
            bad = np.flatnonzero(cos[:n_fresh].detach().cpu().numpy() < self.s.guide_delta)
            slots = (self.hard_n + np.arange(len(bad))) % len(self.hard_u)
            self.hard_u[slots], self.hard_t[slots] = u_np[bad], t_np[bad]
            self.hard_n += len(bad)
        ratio = v / torch.linalg.vector_norm(u, dim=-1).clamp_min(_TINY)  # V/‖u‖
        penalty = (
            torch.relu(self.s.guide_delta - cos).mean()
            + torch.relu(self.s.guide_positivity - ratio).mean()
        )
        return self.s.guide_weight * penalty, n_fresh, int((cos[:n_fresh] <= 0).sum())

    def run_epoch(
        self, rng: np.random.Generator, epoch: int, guide_rng: np.random.Generator | None = None
    ) -> tuple[float, float]:
        """One pass of Adam over the mini-batches: (mean loss, mean objective)."""
        self.net.train()
        loss_sum = obj_sum = 0.0
        n_loss = n_obj = 0
        n_guide = bad_guide = 0
        batches = _batches(self.data, self.batch_size, rng)
        for k, (rows_np, local_np, pairs_np) in enumerate(batches):
            rows = torch.as_tensor(rows_np, device=self.dev)
            local = torch.as_tensor(local_np, device=self.dev)
            pairs = torch.as_tensor(pairs_np, device=self.dev)
            loss, objective, n_dir = self._batch_loss(rows, local, pairs)
            if k == 0 and self.lam_ws.numel():
                # The workspace term joins the epoch's first mini-batch, full batch: one
                # extra network pass per epoch however many mini-batches there are.
                loss = loss + self._workspace_penalty()
            if self.guide is not None and guide_rng is not None:
                penalty, n_g, bad_g = self._guide_penalty(guide_rng)
                loss = loss + penalty
                n_guide += n_g
                bad_guide += bad_g
            value = float(loss.detach())
            if not math.isfinite(value):
                raise TrainingError(
                    f"the training loss became {value} at epoch {epoch + 1} (objective "
                    f"{float(objective.detach())}, μ {self.mu:.3g}); lower lr or check the data"
                )
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            loss_sum += value * pairs.numel()
            n_loss += pairs.numel()
            obj_sum += float(objective.detach()) * n_dir
            n_obj += n_dir
        self.guide_bad = bad_guide / max(n_guide, 1)
        return loss_sum / max(n_loss, 1), obj_sum / max(n_obj, 1)

    def check_and_update(self) -> tuple[int, int, int, float]:
        """Evaluate every constraint on the full set, then update λ and μ.

        Returns the checked violation counts (V(x_n) <= 0; V(x_{n+1}) > (1 − ε) V(x_n);
        ∇V·(x − x_g) <= 0 at the workspace points) and the largest violation of the training
        constraints (with margins).
        """
        s = self.s
        self.net.eval()
        with torch.no_grad():
            step = 65536
            v = torch.cat(
                [_phi_value(self.net, self.u[i : i + step]) for i in range(0, len(self.u), step)]
            )  # (M,)
            vn, vn1 = v[self.pair_row], v[self.pair_row + 1]  # (P,)
            g_pos = torch.where(self.m_pos, s.positivity_margin * self.radius - vn, 0.0)
            g_dec = torch.where(self.m_dec, vn1 - self.keep * vn, 0.0)
            n_pos = int((self.m_pos & (vn <= 0)).sum())
            n_dec = int((self.m_dec & (vn1 > (1.0 - s.epsilon) * vn)).sum())
            # The inequality augmented-Lagrangian update.
            self.lam_pos = torch.clamp(self.lam_pos + self.mu * g_pos, min=0.0)
            self.lam_dec = torch.clamp(self.lam_dec + self.mu * g_dec, min=0.0)
            n_ws, g_ws_max = 0, 0.0
            if self.lam_ws.numel():
                _, grad = self.net.value_and_gradient_normalised(self.u_ws)
                g_ws = self._workspace_gap(grad)
                n_ws = int((g_ws >= self.s.workspace_delta).sum())  # cos <= 0
                g_ws_max = float(g_ws.max())
                self.lam_ws = torch.clamp(self.lam_ws + self.mu * g_ws, min=0.0)
        violation = max(float(g_pos.max()), float(g_dec.max()), g_ws_max, 0.0)
        if violation > s.violation_shrink * self.last_violation:
            self.mu = min(s.mu_max, self.mu * s.mu_growth)
        self.last_violation = violation
        return n_pos, n_dec, n_ws, violation


def _phi_value(net: LyapunovNet, u: torch.Tensor) -> torch.Tensor:
    """V (B,) at normalised positions u (B, d) without the gradient pass."""
    r = torch.linalg.vector_norm(u, dim=-1)
    v = net.phi(u) - net.phi(torch.zeros_like(u[:1])) + r
    return torch.where(r > 0, v, torch.zeros_like(v))


def _resumed_policy(
    resume_from: str | Path | LyapunovPolicy, demos: Demonstrations
) -> LyapunovPolicy:
    if isinstance(resume_from, LyapunovPolicy):
        resumed = resume_from
    else:
        loaded = load_policy(resume_from)
        if not isinstance(loaded, LyapunovPolicy):
            raise ModelFileError(
                f"{resume_from}: a {loaded.kind!r} model cannot be resumed as a Lyapunov model"
            )
        resumed = loaded
    if resumed.dimension != demos.dimension:
        raise ModelFileError(
            f"the resumed model is {resumed.dimension}D but the demonstrations are "
            f"{demos.dimension}D"
        )
    if not np.allclose(resumed.goal, demos.goal, rtol=0, atol=1e-9 * resumed.scale):
        raise ModelFileError(
            f"the resumed model's goal {resumed.goal.tolist()} differs from the "
            f"demonstrations' goal {demos.goal.tolist()}"
        )
    return resumed


def fit_lyapunov(
    demos: Demonstrations,
    settings: LyapunovSettings | None = None,
    device: str = "cpu",
    seed: int = 0,
    progress: bool = True,
    resume_from: str | Path | LyapunovPolicy | None = None,
    **overrides: Any,
) -> TrainResult:
    """Learn V from ``demos`` (eq. 13) and return the gradient policy in a TrainResult.

    The problem, per training pair n (consecutive points of one demonstration):

        minimise   (1/|D|) Σ_{n∈D} (1 + cos(∇V(x_n), v_n))
        subject to g⁺_n = m⁺‖u_n‖ − V(x_n) ≤ 0,   g↓_n = V(x_{n+1}) − (1 − ε − m↓) V(x_n) ≤ 0,

    with margins m⁺ = ``positivity_margin`` and m↓ = ``decrease_margin`` so that the checked
    constraints V(x_n) > 0 and V(x_{n+1}) ≤ (1 − ε) V(x_n) hold with slack. The constraints
    enter through the augmented Lagrangian of inequality constraints (one multiplier λ ≥ 0 per
    pair and constraint, penalty μ):

        L = objective + (1/|B|) Σ_n [max(0, λ_n + μ g_n)² − λ_n²] / (2μ)   over a mini-batch B.

    Each epoch runs Adam over mini-batches of whole demonstrations (about ``batch_size``
    points), then evaluates every constraint on the full training set and updates
    λ ← max(0, λ + μ g); μ ← min(μ_max, growth·μ) when the largest violation did not shrink
    below ``violation_shrink`` × its value at the previous update.

    Workspace condition (optional, off by default: ``workspace_points`` = 0). Eq. 13 constrains
    V only at the demonstrations; away from them φ can create critical points and local minima
    of V, where −∇V/‖∇V‖ chatters in place (spurious attractors). With ``workspace_points``
    = N > 0, N fixed points x_j (:func:`workspace_points`: scrambled Sobol, seed 0, over
    ``workspace_box`` or the data's box grown by ``workspace_pad``) each carry the radial
    condition

        g_j = δ − cos(∇V(x_j), x_j − x_g) ≤ 0,   i.e.  ∇V·(x − x_g) ≥ δ ‖x − x_g‖ ‖∇V‖,

    with δ = ``workspace_delta`` in training (checked and counted: ∇V·(x_j − x_g) > 0, in
    ``violations["workspace"]``, and part of the feasibility test of the status), through the
    same augmented Lagrangian (one multiplier per point, the same μ), as one full-batch term
    added to the first mini-batch of each epoch. Where it holds, −∇V has a component towards
    the goal, so ∇V ≠ 0: the gradient flow has no critical point there but the goal, and V
    increases along every ray from the goal, so every sublevel set is star-shaped about it
    (where the condition holds everywhere). It only fixes the sign of the radial part of
    ∇V, not its size: demonstrations that move away from the goal stay compatible as long
    as they move tangentially enough (the angle between −∇V and x_g − x stays below 90°).
    It is enforced on the points only, not between them nor outside the box; the condition
    is about the continuous flow, and an Euler rollout with steps much longer than δ·‖x − x_g‖
    can still circle.

    Guide condition (optional, off by default: ``guide_points`` = 0). A weaker, data-aware
    variant of the radial condition that is compatible with the demonstrations. The guide
    field g(x) (:class:`_Guide`) is the unit vector from x to the point ``guide_lookahead`` × s
    further (in arc length) along the same demonstration as the demonstration point nearest
    to x (the demonstration's end, the goal, at most). Its flow leads from anywhere onto a
    demonstration and along it to the goal; a V that decreases along it, ∇V(x)·g(x) < 0, has
    no critical point at x, and where that holds everywhere, V has no local minimum but the
    goal. On the demonstrations g is (nearly) their own direction, so the condition agrees
    with eq. 13 there. Every mini-batch draws ``guide_points`` fresh uniform points of
    ``guide_box`` (or the data's box grown by ``guide_pad``) plus ``guide_hard`` points
    re-drawn from a ring buffer (8 × ``guide_hard``) of recent points that missed the hinge,
    and adds the soft penalty

        guide_weight · mean_j [ max(0, δ − cos(−∇V(x_j), g(x_j)))
                                + max(0, m_g − V(x_j)/‖u_j‖) ],

    δ = ``guide_delta``, m_g = ``guide_positivity`` (V > 0 off the data too). It is a penalty,
    not a constraint: g jumps where the nearest demonstration changes (e.g. between two
    branches of a shape) and no smooth V can follow it across such a seam, so a thin band of
    points always misses the hinge. The fraction of fresh points with cos ≤ 0 is in the
    history (``guide_violation_fraction``); it is not part of the status. The ring buffer is
    not part of the saved training state: a resumed run with the guide condition is not
    bit-identical to an uninterrupted one.

    ``goal_radius`` (in the units of the data, default 0) drops the constraints of pairs that
    start that close to the goal: recorded demonstrations often overshoot the goal by a
    fraction of a millimetre and come back, which no V with its minimum at the goal allows.

    Stopping: ``"converged"`` once the checked constraints hold on every pair and the epoch
    objective has not improved by more than ``tol`` for ``patience`` epochs; otherwise at the
    budget (``epochs``, ``time_budget``). The returned policy is the feasible epoch with the
    lowest objective (``"budget"``), or the last epoch when none was feasible (``"violated"``,
    with a warning and a line on stderr: such a V is not a Lyapunov function of the data).
    Violations are recounted in float64 on the returned policy.

    ``seed`` fixes the initial weights and the batch order: on CPU the same seed gives
    bit-identical results, unless ``time_budget`` stops the run. ``resume_from`` (a policy or
    a model file) continues from its weights, scale, speed profile and settings (``overrides``
    still apply); if it carries the training state of the same data (multipliers, μ, Adam
    moments, epoch), the run continues exactly where it stopped; ``epochs`` counts the epochs
    of this call.

    Bad input raises :class:`DatasetError` (non-finite values, demonstrations that do not end
    at the goal — see ``end_tolerance`` — or no usable pair); zero-length velocities are dropped
    from the direction term and counted in ``info``; a non-finite loss raises
    :class:`TrainingError`; a resumed model of another dimension, goal or architecture raises
    :class:`ModelFileError`. ``device="cuda"`` without CUDA raises :class:`TrainingError`.
    """
    from tqdm import tqdm

    t_start = time.perf_counter()
    dev = _resolve_device(device)
    resumed = None if resume_from is None else _resumed_policy(resume_from, demos)
    base = settings if settings is not None else (resumed.settings if resumed else None)
    s = _settings_with(base, overrides)

    lo, hi, scene = _extent_box(demos)
    extent = float(np.max(hi - lo))
    if resumed is not None:
        if s.hidden is not None and tuple(s.hidden) != tuple(resumed.net.hidden):
            raise ModelFileError(
                f"hidden={s.hidden} does not match the resumed model's {resumed.net.hidden}"
            )
        scale, hidden, speed = resumed.scale, resumed.net.hidden, resumed.speed
    else:
        scale = extent if extent > 0 else 1.0
        hidden = s.hidden or default_hidden(demos.dimension)
        speed = _default_speed(demos, scene, extent, s)
    _check_demos(demos, s, scale)
    data = _prepare_pairs(demos, demos.goal, scale, s.goal_radius)
    n_pairs = int(data.pair_row.size)
    fingerprint = _fingerprint(demos)
    batch_size = s.batch_size or int(np.clip(n_pairs // 8, 256, 2048))

    dtype = torch.float32 if s.dtype == "float32" else torch.float64
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = LyapunovNet(demos.goal, scale, hidden, dtype=dtype)
    info: dict[str, Any] = dict(data.counts)
    info.update(seed=seed, device=str(dev), scale=scale, batch_size=batch_size)
    x_ws = workspace_points(demos, s)  # (N, d) m
    if len(x_ws):
        info["workspace_points"] = len(x_ws)
    u_ws = (x_ws - demos.goal) / scale
    guide = None
    if s.guide_points:
        g_lo, g_hi = guide_box(demos, s)
        guide = _Guide(
            data, (g_lo - demos.goal) / scale, (g_hi - demos.goal) / scale, s.guide_lookahead
        )
    trainer = _Trainer(net.to(dev), data, s, dev, dtype, batch_size, u_ws, guide)
    epoch0, elapsed0 = 0, 0.0
    if resumed is not None:
        ts = resumed.training_state
        if ts is not None and ts.fingerprint == fingerprint and ts.lambda_decrease.size == n_pairs:
            trainer.restore(ts)
            epoch0, elapsed0 = ts.epoch, ts.elapsed
            info["resume"] = f"full training state (same data) from epoch {epoch0}"
        else:
            net.load_arrays(resumed.net.arrays())
            info["resume"] = "weights only (no training state for these data)"

    history: list[dict[str, float]] = []
    best: dict[str, Any] | None = None  # the feasible epoch with the lowest objective
    best_tracked = math.inf  # the objective level that counts as progress
    since_improvement = 0
    stop_reason = "epochs"
    epoch = epoch0
    threads_before = torch.get_num_threads()
    if s.threads is not None:
        torch.set_num_threads(s.threads)
    bar = tqdm(
        total=s.epochs,
        desc="lyapunov",
        unit="epoch",
        disable=None if progress else True,
        file=sys.stderr,
        dynamic_ncols=True,
        leave=False,
    )
    try:
        for _ in range(s.epochs):
            loss, objective = trainer.run_epoch(
                np.random.default_rng([seed, epoch]),
                epoch,
                np.random.default_rng([seed, epoch, 1]) if guide is not None else None,
            )
            n_pos, n_dec, n_ws, violation = trainer.check_and_update()
            epoch += 1
            elapsed = time.perf_counter() - t_start
            row = {
                "epoch": float(epoch),
                "loss": loss,
                "objective": objective,
                "violations_positivity": float(n_pos),
                "violations_decrease": float(n_dec),
                "max_violation": violation,
                "mu": float(trainer.mu),
                "time": elapsed,
            }
            if len(x_ws):
                row["violations_workspace"] = float(n_ws)
            if guide is not None:
                row["guide_violation_fraction"] = trainer.guide_bad
            history.append(row)
            bar.update(1)
            bar.set_postfix(
                loss=f"{loss:.4f}",
                obj=f"{objective:.4f}",
                viol=f"{n_pos}+{n_dec}+{n_ws}" if len(x_ws) else f"{n_pos}+{n_dec}",
                mu=f"{trainer.mu:.3g}",
            )
            if n_pos == 0 and n_dec == 0 and n_ws == 0:
                if "first_feasible_epoch" not in info:
                    info.update(first_feasible_epoch=epoch, time_to_feasible=elapsed)
                if best is None or objective < best["objective"]:
                    best = {"objective": objective, "epoch": epoch, "weights": net.arrays()}
                if objective < best_tracked - s.tol:
                    best_tracked, since_improvement = objective, 0
                else:
                    since_improvement += 1
                if since_improvement >= s.patience:
                    stop_reason = "converged"
                    break
            if s.time_budget is not None and elapsed >= s.time_budget:
                stop_reason = "time"
                break
    finally:
        bar.close()
        torch.set_num_threads(threads_before)

    wall = time.perf_counter() - t_start
    training_state = trainer.state(epoch, fingerprint, elapsed0 + wall)
    out_net = LyapunovNet(demos.goal, scale, hidden, dtype=torch.float64)
    out_net.load_arrays(best["weights"] if best is not None else training_state.weights)
    policy = LyapunovPolicy(out_net, speed, s, training_state)
    violations = count_violations(policy, demos, s.epsilon)
    if violations["positivity"] or violations["decrease"] or violations.get("workspace", 0):
        status = "violated"
    else:
        status = "converged" if stop_reason == "converged" else "budget"
    info.setdefault("first_feasible_epoch", None)
    info.setdefault("time_to_feasible", None)
    info.update(
        status=status,
        stop_reason=stop_reason,
        epochs=epoch - epoch0,
        total_epochs=epoch,
        best_epoch=best["epoch"] if best is not None else None,
        mu=float(trainer.mu),
    )
    policy.info = {"status": status, "violations": violations, "epochs": epoch, "seed": seed}
    if status == "violated":
        msg = (
            f"Lyapunov training ended ({stop_reason}) with {violations['positivity']} positivity "
            f"and {violations['decrease']} decrease violations on {n_pairs} training pairs"
            + (
                f" and {violations['workspace']} workspace violations on {len(x_ws)} points"
                if len(x_ws)
                else ""
            )
            + ": the learned V is NOT a valid Lyapunov function of the data (raise "
            "epochs/time_budget)"
        )
        print(f"lyapunov-policy: WARNING: {msg}", file=sys.stderr)
        warnings.warn(msg, RuntimeWarning, stacklevel=2)
    return TrainResult(policy, status, history, violations, wall, info)


def count_violations(
    policy: LyapunovPolicy, demos: Demonstrations, epsilon: float | None = None
) -> dict[str, int]:
    """Checked constraints of eq. 13 on every training pair of ``demos``, in float64.

    Returns ``{"positivity": #(V(x_n) <= 0), "decrease": #(V(x_{n+1}) > (1 − ε) V(x_n)),
    "pairs": P}``, over the pairs that carry each constraint (see :func:`_prepare_pairs`).
    When the policy's settings enable the workspace condition, also ``"workspace":
    #(∇V(x)·(x − x_g) <= 0)`` over the N points of :func:`workspace_points` and
    ``"workspace_points": N``.
    """
    eps = policy.settings.epsilon if epsilon is None else epsilon
    data = _prepare_pairs(demos, policy.goal, policy.scale, policy.settings.goal_radius)
    v, _ = policy.kernel.batch(demos.positions, gradient=False)
    vn, vn1 = v[data.pair_row], v[data.pair_row + 1]
    out = {
        "positivity": int(np.sum(data.positivity_mask & (vn <= 0))),
        "decrease": int(np.sum(data.decrease_mask & (vn1 > (1.0 - eps) * vn))),
        "pairs": int(data.pair_row.size),
    }
    x_ws = workspace_points(demos, _settings_with(policy.settings, {}))
    if len(x_ws):
        _, grad = policy.kernel.batch(x_ws)
        assert grad is not None
        radial = np.sum(grad * (x_ws - policy.goal), axis=1)  # (N,)
        out.update(workspace=int(np.sum(radial <= 0)), workspace_points=len(x_ws))
    return out
