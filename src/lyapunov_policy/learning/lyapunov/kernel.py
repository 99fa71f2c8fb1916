"""The NumPy inference kernel of the Lyapunov network: V and ∇V without torch.

:class:`NumpyLyapunov` is the NumPy twin of :class:`~.network.LyapunovNet` (the tests pin
them to 1e-12 in float64): a forward and an input-gradient pass in float64 with preallocated
buffers for a single state (a 1 kHz control loop), and a chunked matrix-multiply path for
batches (float64 by default, float32 on request for field plots), shared among a few threads
for large batches.
"""

from __future__ import annotations

import itertools
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.learning.lyapunov.weights import FloatArray
from lyapunov_policy.parallel import available_cpus

if TYPE_CHECKING:
    from lyapunov_policy.learning.lyapunov.network import LyapunovNet

_TINY = 1e-30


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
        self._setup(net.goal_array(), net.scale, net.layers(), chunk)

    @classmethod
    def from_layers(
        cls,
        goal: ArrayLike,
        scale: float,
        layers: list[tuple[FloatArray, FloatArray]],
        chunk: int = 2048,
    ) -> NumpyLyapunov:
        """The kernel of goal (d,) m, scale s m and [(W (in, out), b (out,))] float64 layers,
        the output layer last (:func:`~.weights.layers_from_arrays`), without torch."""
        kernel = cls.__new__(cls)
        kernel._setup(np.asarray(goal, dtype=np.float64).ravel().copy(), scale, layers, chunk)
        return kernel

    def _setup(
        self,
        goal: FloatArray,
        scale: float,
        layers: list[tuple[FloatArray, FloatArray]],
        chunk: int,
    ) -> None:
        self.goal = goal
        self.scale = float(scale)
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

    def arrays(
        self, precision: str = "float64"
    ) -> tuple[list[tuple[NDArray[Any], NDArray[Any]]], NDArray[Any], float, float, float]:
        """The weights in ``precision`` for compiled twins (:mod:`lyapunov_policy.deploy.fast`):
        hidden [(W (in, out), b (out,))], w_out (H_L,), b_out, φ(0) of :meth:`single` and φ(0)
        of :meth:`batch` (arrays are the kernel's own: do not modify)."""
        lay = self._layers[precision]
        return (
            list(zip(lay.w, lay.b, strict=True)),
            lay.w_out,
            lay.b_out,
            self._phi0_single,
            lay.phi0,
        )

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
            workers = default_workers() if n >= 8 * self.chunk else 1
        workers = max(1, min(int(workers), n // self.chunk))
        if workers == 1:
            self._run(xx, 0, n, values, grads, lay)
            return values, grads
        from threadpoolctl import threadpool_limits

        bounds = np.linspace(0, n, workers + 1).astype(int)
        with threadpool_limits(1, user_api="blas"):
            jobs = [
                thread_pool(workers).submit(self._run, xx, lo, hi, values, grads, lay)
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


def thread_pool(workers: int) -> ThreadPoolExecutor:
    pool = _POOLS.get(workers)
    if pool is None:
        pool = _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="lyapunov")
    return pool


def default_workers() -> int:
    """Threads that share a large batch: up to 4 of the CPUs this process may use."""
    return max(1, min(4, available_cpus()))
