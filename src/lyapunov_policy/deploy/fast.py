"""A control step built for latency: one compiled call per cycle, preallocated buffers.

:class:`ControlStep` turns a :class:`~lyapunov_policy.learning.lyapunov.policy.LyapunovPolicy`
or a :class:`~lyapunov_policy.avoidance.modulation.ModulatedPolicy` (2D or 3D) into
``step(x) -> velocity``, with the same semantics as ``policy(x)`` for one position
(``ModulatedPolicy.__call__`` with B = 1), computed by numba kernels
(:mod:`~lyapunov_policy.deploy.fast_network`, :mod:`~lyapunov_policy.deploy.fast_clearance`,
:mod:`~lyapunov_policy.deploy.fast_modulation`) that write into buffers allocated once.
``dtype`` picks the network's precision; the geometry and the modulation are float64 always
(a few hundred operations: float32 there would cost accuracy at contact, not time). Without
numba (or with ``compiled=False``) the step runs the library's own NumPy path.

:class:`FastLyapunov` is the batched twin for fields: V and ∇V of (B, d) states with BLAS for
the hidden products and fused, vectorised bias/tanh/derivative loops, chunked over threads.
"""

from __future__ import annotations

import itertools
import math
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.avoidance.modulation import ModulatedPolicy, clearance_kernel
from lyapunov_policy.avoidance.reference import reference_points
from lyapunov_policy.deploy.fast_clearance import planar_clearance, translational_clearance
from lyapunov_policy.deploy.fast_jit import HAVE_NUMBA
from lyapunov_policy.deploy.fast_modulation import (
    PARAMS,
    modulate_one,
    nominal_speed,
)
from lyapunov_policy.deploy.fast_network import network_batch, network_single, pack_network
from lyapunov_policy.learning.lyapunov.kernel import NumpyLyapunov, default_workers, thread_pool
from lyapunov_policy.learning.lyapunov.policy import LyapunovPolicy
from lyapunov_policy.policy import Policy
from lyapunov_policy.scene.clearance import PlanarClearance, TranslationalClearance

FloatArray = NDArray[np.float64]
Precision = Literal["float64", "float32"]


class _Network:
    """The packed weights and buffers of one network for :func:`network_single`."""

    def __init__(self, kernel: NumpyLyapunov, dtype: Precision) -> None:
        hidden, w_out, b_out, phi0_single, phi0_batch = kernel.arrays("float64")
        self.packed = pack_network(hidden, dtype)
        self.dtype = np.dtype(dtype)
        self.w_out = w_out.astype(self.dtype)
        self.b_out = b_out
        self.fast = dtype == "float32"
        # φ(0) of the precision's own path, less the output bias (the kernel sums h·w_out only)
        phi0 = phi0_single if dtype == "float64" else kernel.arrays("float32")[3]
        self.phi0 = phi0 - b_out
        self.phi0_batch = (phi0_batch if dtype == "float64" else kernel.arrays(dtype)[4]) - b_out
        self.goal = kernel.goal
        self.inv_scale = kernel.inv_scale
        widths = self.packed["widths"]
        self.hbuf = np.zeros(int(widths.sum()), dtype=self.dtype)
        self.gbuf = np.zeros(2 * int(widths.max()), dtype=self.dtype)
        self.grad = np.zeros(kernel.dimension)

    def single(self, x: FloatArray) -> float:
        """V at x (d,); ∇V into :attr:`grad`."""
        p = self.packed
        return float(
            network_single(
                x,
                self.goal,
                self.inv_scale,
                p["w"],
                p["wt"],
                p["b"],
                self.w_out,
                p["widths"],
                p["w_off"],
                p["b_off"],
                self.phi0,
                self.fast,
                self.hbuf,
                self.gbuf,
                self.grad,
            )
        )


class ControlStep:
    """``step(x (d,) m) -> velocity (d,) m/s`` of ``policy`` for one position per call.

    ``policy``: a :class:`LyapunovPolicy`, or a :class:`ModulatedPolicy` around any inner
    policy (a Lyapunov inner runs compiled; another inner's nominal velocity comes from its
    own ``batch_velocity``). ``dtype``: the network's precision, "float64" (equal to
    ``policy(x)`` to ~1e-15) or "float32" (~1e-6 relative). ``compiled``: None uses numba when
    it imports; False forces the library's NumPy path (same results, for checks and hosts
    without numba). The returned array is the step's own output buffer, overwritten by the
    next call (copy it to keep it). Not thread-safe: one instance per thread. Construction
    compiles (or loads from numba's cache) and warms up every kernel.
    """

    def __init__(
        self, policy: Policy, dtype: Precision = "float64", compiled: bool | None = None
    ) -> None:
        if dtype not in ("float64", "float32"):
            raise ValueError(f"dtype must be 'float64' or 'float32', got {dtype!r}")
        self.policy = policy
        self.dtype = dtype
        self.compiled = HAVE_NUMBA if compiled is None else bool(compiled and HAVE_NUMBA)
        d = policy.dimension
        self.dimension = d
        self.out = np.zeros(d)
        self.value: float | None = None  # V of the last compiled call (None: not computed)
        self._x = np.zeros(d)
        inner = policy.policy if isinstance(policy, ModulatedPolicy) else policy
        self._inner = inner
        self._net = _Network(inner.kernel, dtype) if isinstance(inner, LyapunovPolicy) else None
        if self._net is not None:
            assert isinstance(inner, LyapunovPolicy)
            sp = inner.speed
            if sp.learned is not None:  # no compiled twin of σ(x): the library's own path
                self.compiled = False
            self._max_speed, self._taper = sp.max_speed, sp.taper_radius
            lim = sp.velocity_limit
            self._vlim_nominal = np.zeros(0) if lim is None else np.asarray(lim, dtype=float)
        elif not isinstance(policy, ModulatedPolicy):
            raise TypeError(
                f"ControlStep needs a LyapunovPolicy or a ModulatedPolicy, got "
                f"{type(policy).__name__}"
            )
        self._mod = isinstance(policy, ModulatedPolicy)
        self._planar: tuple[FloatArray, NDArray[np.int64]] | None = None
        if self._mod:
            assert isinstance(policy, ModulatedPolicy)
            self._setup_modulation(policy)
        self(np.asarray(policy.goal, dtype=np.float64) + 0.01)  # warm-up (compiles once)

    def _setup_modulation(self, mp: ModulatedPolicy) -> None:
        mp.require_static("the compiled control step (ControlStep)")  # the tables are baked in
        s, scene, d = mp.settings, mp.scene, self.dimension
        influence = mp.influence
        values = {
            "margin": s.margin,
            "max_inverse_gamma": s.max_inverse_gamma,
            "influence": math.nan if influence is None else influence,
            "escape_speed": s.escape_speed,
            "kappa": s.kappa,
            "dt": mp.dt,
            "reference_basis": float(s.basis == "reference"),
            "tail_effect": float(s.tail_effect),
            "guard": float(s.guard),
            "escape": float(s.escape),
            "limits": float(s.limits),
            "step_bound": float(s.step_bound),
            "respect_velocity_limit": float(s.respect_velocity_limit),
        }
        self._prm = np.array([values[k] for k in PARAMS], dtype=np.float64)
        self._refs = np.ascontiguousarray(reference_points(scene, s.references), dtype=float)
        n_obs = len(self._refs)
        self._vlim = np.asarray(scene.velocity_limit, dtype=np.float64).reshape(d).copy()
        self._lower = np.asarray(scene.lower, dtype=np.float64).copy()
        self._upper = np.asarray(scene.upper, dtype=np.float64).copy()
        self._sd = np.zeros(n_obs)
        self._normals = np.zeros((n_obs, d))
        self._work = np.zeros((n_obs + 2 * d + 8) * (d + 3) + n_obs * (d + 2))
        self._order = np.zeros(n_obs + 2 * d, dtype=np.int64)
        kernel = clearance_kernel(scene)
        if any(t is not None for t in getattr(kernel, "ellipse_terms", ())):
            # Exact ellipses have no compiled twin (its tables hold polygons): the library's
            # own exact NumPy path runs the step.
            self.compiled = False
        self._features: dict[str, FloatArray] | None = None
        # Rounded shapes: the compiled tables describe the cores; subtract the radii.
        radii = getattr(kernel, "radii", None)
        self._radii = radii if radii is not None and radii.any() else None
        if isinstance(kernel, PlanarClearance):
            self._planar = kernel.facet_table()
        elif isinstance(kernel, TranslationalClearance):
            self._features = kernel.feature_tables()

    # -- the step ---------------------------------------------------------------------------
    def __call__(self, x: ArrayLike) -> FloatArray:
        """The velocity (d,) m/s at position x (d,) m (the step's output buffer)."""
        xa = self._x
        xa[:] = x
        out = self.out
        self.value = None
        if not self.compiled:
            out[:] = self.policy.batch_velocity(xa[None])[0]
            return out
        net = self._net
        if net is not None:
            self.value = net.single(xa)  # the gradient pass yields V for free
            nominal_speed(
                xa, net.goal, net.grad, self._max_speed, self._taper, self._vlim_nominal, out
            )
        else:
            out[:] = self._inner.batch_velocity(xa[None])[0]
        if self._mod:
            self._distances(xa)
            modulate_one(
                xa,
                out,
                self._sd,
                self._normals,
                self._refs,
                self._prm,
                self._vlim,
                self._lower,
                self._upper,
                self._work,
                self._order,
            )
        return out

    def _distances(self, x: FloatArray) -> None:
        if self._planar is not None:
            planar_clearance(x, self._planar[0], self._planar[1], self._sd, self._normals)
        elif self._features is not None:
            f = self._features
            translational_clearance(
                x,
                f["fn"],
                f["fo"],
                f["p0"],
                f["e"],
                f["ee"],
                f["p0e"],
                f["p0p0"],
                f["tri"],
                self._sd,
                self._normals,
            )
        if self._radii is not None:
            self._sd -= self._radii


class FastLyapunov:
    """V (B,) and ∇V (B, d) in 1/m of a :class:`LyapunovPolicy` at positions x (B, d) m,
    compiled (:func:`~lyapunov_policy.deploy.fast_network.network_batch`), in ``dtype``.

    Chunks of ``chunk`` rows; ``workers`` threads (default: the CPUs available, up to 4) share
    batches of at least 4 chunks, with BLAS held to one thread each while they run."""

    def __init__(
        self, policy: LyapunovPolicy, dtype: Precision = "float32", chunk: int = 256
    ) -> None:
        if not HAVE_NUMBA:
            raise ImportError("FastLyapunov needs numba: pip install numba")
        self._net = _Network(policy.kernel, dtype)
        self.dtype = np.dtype(dtype)
        self.chunk = int(chunk)
        self.dimension = policy.dimension
        self.value_and_gradient(np.zeros((2, self.dimension)) + policy.goal + 0.01)  # warm-up

    def value_and_gradient(
        self, x: ArrayLike, workers: int | None = None
    ) -> tuple[NDArray[Any], NDArray[Any]]:
        """V (B,) and ∇V (B, d) in :attr:`dtype` at x (B, d) float64 m."""
        xx = np.ascontiguousarray(x, dtype=np.float64)
        if xx.ndim != 2 or xx.shape[1] != self.dimension:
            raise ValueError(f"expected positions (B, {self.dimension}), got {xx.shape}")
        n = len(xx)
        values = np.empty(n, dtype=self.dtype)
        grads = np.empty((n, self.dimension), dtype=self.dtype)
        if workers is None:
            workers = default_workers() if n >= 4 * self.chunk else 1
        workers = max(1, min(int(workers), n // self.chunk))
        if workers == 1:
            self._run(xx, 0, n, values, grads)
            return values, grads
        from threadpoolctl import threadpool_limits

        bounds = np.linspace(0, n, workers + 1).astype(int)
        with threadpool_limits(1, user_api="blas"):
            jobs = [
                thread_pool(workers).submit(self._run, xx, lo, hi, values, grads)
                for lo, hi in itertools.pairwise(bounds)
            ]
            for job in jobs:
                job.result()
        return values, grads

    def _run(
        self, xx: FloatArray, lo: int, hi: int, values: NDArray[Any], grads: NDArray[Any]
    ) -> None:
        net, p = self._net, self._net.packed
        for i in range(lo, hi, self.chunk):
            j = min(i + self.chunk, hi)
            network_batch(
                xx[i:j],
                net.goal,
                net.inv_scale,
                p["w"],
                p["wt"],
                p["b"],
                net.w_out,
                p["widths"],
                p["w_off"],
                p["b_off"],
                net.phi0_batch,
                net.fast,
                values[i:j],
                grads[i:j],
            )


__all__ = ["ControlStep", "FastLyapunov"]
