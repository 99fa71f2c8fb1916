"""Compiled V and ∇V of the Lyapunov network: one state (the control step) and batches.

The twin of :class:`~lyapunov_policy.learning.lyapunov.kernel.NumpyLyapunov` (``single`` and
``batch``), compiled by numba (:mod:`~lyapunov_policy.deploy.fast_jit`). Weights are packed
flat by :func:`pack_network`: layer k's W (H_{k-1}, H_k) row-major at ``w_off[k]`` of ``w``,
its transpose at the same offset of ``wt``, its bias at ``b_off[k]`` of ``b``. The network
runs in the precision of ``w`` (float64 or float32); positions, the radial term and the
returned gradient are float64. In float32 tanh is a rational approximation (Eigen's, within
a few float32 ulp) that vectorises; float64 uses libm's tanh.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.deploy.fast_jit import jit

# Eigen's rational approximation of tanh on [-7.9053, 7.9053] (float32, a few ulp).
_CLAMP = np.float32(7.90531110763549805)
_A1 = np.float32(4.89352455891786e-03)
_A3 = np.float32(6.37261928875436e-04)
_A5 = np.float32(1.48572235717979e-05)
_A7 = np.float32(5.12229709037114e-08)
_A9 = np.float32(-8.60467152213735e-11)
_A11 = np.float32(2.00018790482477e-13)
_A13 = np.float32(-2.76076847742355e-16)
_B0 = np.float32(4.89352518554385e-03)
_B2 = np.float32(2.26843463243900e-03)
_B4 = np.float32(1.18534705686654e-04)
_B6 = np.float32(1.19825839466702e-06)


def pack_network(layers: list[tuple[NDArray[Any], NDArray[Any]]], dtype: str) -> dict[str, Any]:
    """Flat weights of hidden ``layers`` [(W (in, out), b (out,))] (the output layer excluded)
    in ``dtype``: w, wt, b, and the int64 tables widths (L+1,), w_off (L,), b_off (L,)."""
    dt = np.dtype(dtype)
    widths = [layers[0][0].shape[0]] + [w.shape[1] for w, _ in layers]
    w_off = np.cumsum([0] + [w.size for w, _ in layers])[:-1]
    b_off = np.cumsum([0] + [bb.size for _, bb in layers])[:-1]
    return {
        "w": np.concatenate([w.ravel() for w, _ in layers]).astype(dt),
        "wt": np.concatenate([np.ascontiguousarray(w.T).ravel() for w, _ in layers]).astype(dt),
        "b": np.concatenate([bb.ravel() for _, bb in layers]).astype(dt),
        "widths": np.asarray(widths, dtype=np.int64),
        "w_off": w_off.astype(np.int64),
        "b_off": b_off.astype(np.int64),
    }


@jit(fastmath=True)
def tanh32(h: Any) -> None:  # pragma: no cover - compiled
    """tanh of a float32 array in place (Eigen's rational approximation)."""
    flat = h.reshape(-1)
    for i in range(flat.size):
        x = min(max(flat[i], -_CLAMP), _CLAMP)
        x2 = x * x
        p = x2 * _A13 + _A11
        p = x2 * p + _A9
        p = x2 * p + _A7
        p = x2 * p + _A5
        p = x2 * p + _A3
        p = x2 * p + _A1
        q = x2 * _B6 + _B4
        q = x2 * q + _B2
        q = x2 * q + _B0
        flat[i] = x * p / q


@jit(fastmath=True)
def _activate(h: Any, fast: bool) -> None:  # pragma: no cover - compiled
    if fast:
        tanh32(h)
    else:
        for i in range(h.size):
            h[i] = math.tanh(h[i])


@jit(fastmath=True)
def _matvec(w: Any, off: int, n_in: int, n_out: int, x: Any, y: Any) -> None:
    """y (n_out,) += x (n_in,) @ W, W (n_in, n_out) row-major at ``w[off:]``; four rows per
    sweep over y (one load and store of y per four multiply-adds)."""  # pragma: no cover
    i = 0
    while i + 4 <= n_in:
        x0, x1, x2, x3 = x[i], x[i + 1], x[i + 2], x[i + 3]
        r0 = off + i * n_out
        w0 = w[r0 : r0 + n_out]
        w1 = w[r0 + n_out : r0 + 2 * n_out]
        w2 = w[r0 + 2 * n_out : r0 + 3 * n_out]
        w3 = w[r0 + 3 * n_out : r0 + 4 * n_out]
        for j in range(n_out):
            y[j] += x0 * w0[j] + x1 * w1[j] + x2 * w2[j] + x3 * w3[j]
        i += 4
    while i < n_in:
        xi = x[i]
        wi = w[off + i * n_out : off + (i + 1) * n_out]
        for j in range(n_out):
            y[j] += xi * wi[j]
        i += 1


@jit(fastmath=True)
def network_single(
    x: Any,
    goal: Any,
    inv_scale: float,
    w: Any,
    wt: Any,
    b: Any,
    w_out: Any,
    widths: Any,
    w_off: Any,
    b_off: Any,
    phi0: float,
    fast: bool,
    hbuf: Any,
    gbuf: Any,
    grad: Any,
) -> float:  # pragma: no cover - compiled
    """V at x (d,) m, with ∇V (1/m) written into ``grad`` (d,) float64 (the twin of
    ``NumpyLyapunov.single``). ``phi0`` is φ(0) less the output bias, ``fast`` the float32
    tanh; ``hbuf`` (d + ΣH_k,)
    holds u and the activations, ``gbuf`` (2 max H,) the backward pass, both in the
    network's precision."""
    d = x.size
    n_layers = widths.size - 1
    zero = np.zeros(1, dtype=w.dtype)[0]
    one = np.ones(1, dtype=w.dtype)[0]
    r2 = 0.0
    for i in range(d):
        ui = (x[i] - goal[i]) * inv_scale
        grad[i] = ui  # u, float64, until the end
        hbuf[i] = ui
        r2 += ui * ui
    at = 0  # start of the layer's input in hbuf
    for k in range(n_layers):
        n_in, n_out = widths[k], widths[k + 1]
        h = hbuf[at + n_in : at + n_in + n_out]
        for j in range(n_out):
            h[j] = b[b_off[k] + j]
        _matvec(w, w_off[k], n_in, n_out, hbuf[at : at + n_in], h)
        _activate(h, fast)
        at += n_in
    n_last = widths[n_layers]
    h = hbuf[at : at + n_last]
    half = gbuf.size // 2
    g = gbuf[:n_last]
    phi = zero
    for j in range(n_last):
        phi += h[j] * w_out[j]
        g[j] = (one - h[j] * h[j]) * w_out[j]
    cur = 0
    for k in range(n_layers - 1, -1, -1):
        n_in, n_out = widths[k], widths[k + 1]
        g = gbuf[cur * half : cur * half + n_out]
        nxt = gbuf[(1 - cur) * half : (1 - cur) * half + n_in]
        at -= n_in
        nxt[:] = zero
        _matvec(wt, w_off[k], n_out, n_in, g, nxt)
        if k > 0:
            for i in range(n_in):
                t = hbuf[at + i]
                nxt[i] *= one - t * t
        cur = 1 - cur
    g = gbuf[cur * half : cur * half + d]
    r = math.sqrt(r2)
    for i in range(d):
        if r > 0.0:
            grad[i] = (float(g[i]) + grad[i] * (1.0 / r)) * inv_scale
        else:
            grad[i] = float(g[i]) * inv_scale
    if r > 0.0:
        return float(phi) - phi0 + r
    return 0.0


@jit(fastmath=True)
def network_batch(
    x: Any,
    goal: Any,
    inv_scale: float,
    w: Any,
    wt: Any,
    b: Any,
    w_out: Any,
    widths: Any,
    w_off: Any,
    b_off: Any,
    phi0: float,
    fast: bool,
    values: Any,
    grads: Any,
) -> None:  # pragma: no cover - compiled
    """V (C,) and ∇V (C, d) (1/m) into ``values``/``grads`` (network precision) at x (C, d)
    m, ``phi0`` as in :func:`network_single`. The hidden products are BLAS (np.dot); bias,
    tanh and its derivative are fused loops."""
    c, d = x.shape
    n_layers = widths.size - 1
    zero = np.zeros(1, dtype=w.dtype)[0]
    one = np.ones(1, dtype=w.dtype)[0]
    u = np.empty((c, d), dtype=w.dtype)
    for r_ in range(c):
        for i in range(d):
            u[r_, i] = (x[r_, i] - goal[i]) * inv_scale
    n1 = widths[1]
    w0 = w[0 : d * n1].reshape(d, n1)
    h0 = np.empty((c, n1), dtype=w.dtype)
    for r_ in range(c):
        for j in range(n1):
            h0[r_, j] = b[j]
        for i in range(d):
            ui = u[r_, i]
            for j in range(n1):
                h0[r_, j] += ui * w0[i, j]
    _activate(h0.reshape(-1), fast)
    hs = [h0]
    for k in range(1, n_layers):
        n_in, n_out = widths[k], widths[k + 1]
        wk = w[w_off[k] : w_off[k] + n_in * n_out].reshape(n_in, n_out)
        hk = np.dot(hs[k - 1], wk)
        bk = b[b_off[k] : b_off[k] + n_out]
        for r_ in range(c):
            for j in range(n_out):
                hk[r_, j] += bk[j]
        _activate(hk.reshape(-1), fast)
        hs.append(hk)
    h = hs[n_layers - 1]
    n_last = widths[n_layers]
    g = np.empty((c, n_last), dtype=w.dtype)
    for r_ in range(c):
        acc = zero
        for j in range(n_last):
            acc += h[r_, j] * w_out[j]
            g[r_, j] = (one - h[r_, j] * h[r_, j]) * w_out[j]
        values[r_] = acc
    for k in range(n_layers - 1, 0, -1):
        n_in, n_out = widths[k], widths[k + 1]
        wtk = wt[w_off[k] : w_off[k] + n_in * n_out].reshape(n_out, n_in)
        gk = np.dot(g, wtk)
        t = hs[k - 1]
        for r_ in range(c):
            for i in range(n_in):
                gk[r_, i] *= one - t[r_, i] * t[r_, i]
        g = gk
    for r_ in range(c):
        r2 = zero
        for i in range(d):
            r2 += u[r_, i] * u[r_, i]
        rr = np.sqrt(r2)
        inv_r = one / rr if rr > zero else zero
        for i in range(d):
            acc = zero
            for j in range(n1):
                acc += g[r_, j] * w0[i, j]
            grads[r_, i] = (acc + u[r_, i] * inv_r) * inv_scale
        values[r_] = values[r_] - phi0 + rr if rr > 0 else zero
