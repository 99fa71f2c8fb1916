"""ONNX graphs of the nominal policies, built node by node with ``onnx.helper``.

Every graph maps ``state`` (B, d) m to ``velocity`` (B, d) m/s, ``value`` (B,) and
``gradient`` (B, d) (∇V, 1/m for the network, m for the quadratic V of SEDS and the attractor),
in float32 or float64, and mirrors the library's NumPy path operation by operation:

* Lyapunov network (:class:`~lyapunov_policy.learning.lyapunov.kernel.NumpyLyapunov`):
  u = (x − x_g)/s, the tanh forward pass φ(u), the input-gradient pass (∂φ/∂u by backprop
  through tanh: g ← (g Wₖᵀ) ⊙ (1 − hₖ₋₁²)), V = φ(u) − φ(0) + ‖u‖ with V = 0 where ‖u‖ = 0, and
  ∇V = (∂φ/∂u + u / max(‖u‖, 1e-30)) / s (the kernel's guard at the goal);
* SEDS (:class:`~lyapunov_policy.learning.seds.policy.SEDSPolicy`): the log-sum-exp
  responsibilities h_k(x) and f(x) = Σ_k h_k A_k (x − x*), V = ‖x − x*‖²;
* the attractor: direction x_g − x, V = ‖x − x_g‖².

The direction is the unit vector of −∇V (of f for SEDS), 0 where its norm is 0, and the speed
law is :meth:`~lyapunov_policy.policy.SpeedProfile.apply`: max_speed · min(1, ‖x − x_g‖ / taper),
then the vector scaled down so that every |v_i| ≤ velocity_limit_i.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.learning.lyapunov.policy import LyapunovPolicy
from lyapunov_policy.learning.lyapunov.weights import layers_from_arrays
from lyapunov_policy.learning.seds.policy import SEDSPolicy, gmm_factors
from lyapunov_policy.policy import AttractorPolicy, Policy, SpeedProfile

#: The oldest opset the graphs are written for (ReduceSum, Squeeze with axes as an input).
MIN_OPSET = 13
#: The default opset: supported by onnxruntime since 1.12.
DEFAULT_OPSET = 17
_TINY = 1e-30  # the kernel's guard of u / ‖u‖ at the goal
GRAPH_KINDS = ("lyapunov", "seds", "attractor")


class GraphBuilder:
    """Nodes and initialisers of one graph in one dtype; names are generated (``t0``, ``t1``)."""

    def __init__(self, dtype: np.dtype[Any], opset: int) -> None:
        from onnx import helper

        self.helper = helper
        self.dtype = np.dtype(dtype)
        self.opset = int(opset)
        self.nodes: list[Any] = []
        self.initializers: list[Any] = []
        self._count = 0

    def _name(self, prefix: str = "t") -> str:
        self._count += 1
        return f"{prefix}{self._count}"

    def const(self, value: Any, name: str | None = None, dtype: Any = None) -> str:
        """An initialiser holding ``value`` (in the graph's dtype unless ``dtype`` is given)."""
        from onnx import numpy_helper

        arr = np.ascontiguousarray(np.asarray(value, dtype=dtype or self.dtype))
        out = name or self._name("c")
        self.initializers.append(numpy_helper.from_array(arr, out))
        return out

    def axes(self, *axes: int) -> str:
        return self.const(np.array(axes, dtype=np.int64), dtype=np.int64)

    def op(self, op_type: str, *inputs: str, out: str | None = None, **attrs: Any) -> str:
        name = out or self._name()
        self.nodes.append(self.helper.make_node(op_type, list(inputs), [name], **attrs))
        return name

    def reduce(self, op_type: str, x: str, axis: int, keepdims: bool) -> str:
        """ReduceSum / ReduceMax over one axis (axes an input from opset 13 / 18 on)."""
        if op_type == "ReduceSum" or self.opset >= 18:
            return self.op(op_type, x, self.axes(axis), keepdims=int(keepdims))
        return self.op(op_type, x, axes=[axis], keepdims=int(keepdims))

    def row_norm(self, v: str) -> str:
        """‖v_b‖ (B, 1) of v (B, d)."""
        return self.op("Sqrt", self.reduce("ReduceSum", self.op("Mul", v, v), 1, True))

    def unit_rows(self, v: str) -> str:
        """v / ‖v‖ row-wise, 0 where ‖v‖ = 0 (:func:`~lyapunov_policy.numerics.unit_rows`)."""
        n = self.row_norm(v)
        zero = self.const(0.0)
        return self.op("Where", self.op("Greater", n, zero), self.op("Div", v, n), zero)

    def speed_law(self, direction: str, x: str, goal: str, speed: SpeedProfile) -> str:
        """:meth:`SpeedProfile.apply`: velocities (B, d) from unit directions (B, d)."""
        r = self.row_norm(self.op("Sub", x, goal))  # (B, 1) m
        taper = self.const(max(speed.taper_radius, 1e-12))
        ratio = self.op("Min", self.const(1.0), self.op("Div", r, taper))
        v = self.op("Mul", direction, self.op("Mul", self.const(speed.max_speed), ratio))
        if speed.velocity_limit is None:
            return v
        lim = self.const(np.asarray(speed.velocity_limit, dtype=np.float64))
        worst = self.reduce("ReduceMax", self.op("Div", self.op("Abs", v), lim), 1, True)
        return self.op("Div", v, self.op("Max", worst, self.const(1.0)))

    def quadratic_value(self, x: str, goal: str) -> tuple[str, str]:
        """V = ‖x − x_g‖² (B,) and ∇V = 2 (x − x_g) (B, d)."""
        e = self.op("Sub", x, goal)
        value = self.reduce("ReduceSum", self.op("Mul", e, e), 1, False)
        return value, self.op("Mul", self.const(2.0), e)


def build_graph(policy: Policy, b: GraphBuilder, x: str) -> tuple[str, str, str]:
    """(velocity, value, gradient) output names of the nominal ``policy`` at input ``x``."""
    goal = b.const(policy.goal[None, :])  # (1, d)
    if isinstance(policy, LyapunovPolicy):
        value, gradient = _lyapunov(policy, b, x, goal)
        direction = b.unit_rows(b.op("Neg", gradient))
    elif isinstance(policy, SEDSPolicy):
        direction = b.unit_rows(_seds_field(policy, b, x, goal))
        value, gradient = b.quadratic_value(x, goal)
    elif isinstance(policy, AttractorPolicy):
        direction = b.unit_rows(b.op("Sub", goal, x))
        value, gradient = b.quadratic_value(x, goal)
    else:
        raise TypeError(f"no ONNX graph for policy kind {policy.kind!r}")
    velocity = b.speed_law(direction, x, goal, policy.speed)
    return (
        b.op("Identity", velocity, out="velocity"),
        b.op("Identity", value, out="value"),
        b.op("Identity", gradient, out="gradient"),
    )


def _lyapunov(policy: LyapunovPolicy, b: GraphBuilder, x: str, goal: str) -> tuple[str, str]:
    """V (B,) and ∇V (B, d) of the network (the kernel's batch path, eq. of the module doc)."""
    layers = layers_from_arrays(policy.weights(), len(policy.hidden))
    *hidden, (w_out, b_out) = layers
    inv_scale = b.const(1.0 / policy.scale)
    u = b.op("Mul", b.op("Sub", x, goal), inv_scale)  # (B, d), normalised
    hs: list[str] = []
    h = u
    for w, bias in hidden:
        h = b.op("Tanh", b.op("Add", b.op("MatMul", h, b.const(w)), b.const(bias)))
        hs.append(h)
    phi = b.op("Add", b.op("MatMul", h, b.const(w_out[:, 0])), b.const(b_out[0]))  # (B,)
    one = b.const(1.0)
    g = b.op("Mul", b.op("Sub", one, b.op("Mul", hs[-1], hs[-1])), b.const(w_out[:, 0]))
    for k in range(len(hidden) - 1, 0, -1):
        t = b.op("Sub", one, b.op("Mul", hs[k - 1], hs[k - 1]))
        g = b.op("Mul", b.op("MatMul", g, b.const(hidden[k][0].T)), t)  # (B, H_{k-1})
    grad_phi = b.op("MatMul", g, b.const(hidden[0][0].T))  # (B, d)
    r_col = b.row_norm(u)  # (B, 1)
    r = b.op("Squeeze", r_col, b.axes(1))  # (B,)
    zero = b.const(0.0)
    v = b.op("Add", b.op("Sub", phi, b.const(_phi_at_zero(layers, b.dtype))), r)
    value = b.op("Where", b.op("Equal", r, zero), zero, v)
    ratio = b.op("Div", u, b.op("Max", r_col, b.const(_TINY)))
    gradient = b.op("Mul", b.op("Add", grad_phi, ratio), inv_scale)
    return value, gradient


def _phi_at_zero(layers: list[tuple[NDArray[Any], NDArray[Any]]], dtype: np.dtype[Any]) -> float:
    """φ(0) in ``dtype``, as the kernel computes it (a batch of one zero row)."""
    h = np.zeros((1, layers[0][0].shape[0]), dtype=dtype)
    for w, bias in layers[:-1]:
        h = np.tanh(h @ w.astype(dtype) + bias.astype(dtype))
    w_out, b_out = layers[-1]
    return float((h @ w_out[:, 0].astype(dtype) + dtype.type(b_out[0]))[0])


def _seds_field(policy: SEDSPolicy, b: GraphBuilder, x: str, goal: str) -> str:
    """f(x) = Σ_k h_k(x) A_k (x − x*) (B, d) m/s, h_k by log-sum-exp (``gmm_responsibilities``)."""
    k, d = policy.means.shape
    chol_inv, log_weight = gmm_factors(policy.priors, policy.covariances)
    diff = b.op("Sub", b.op("Unsqueeze", x, b.axes(1)), b.const(policy.means))  # (B, K, d)
    # z_bki = Σ_j L⁻¹_kij diff_bkj: broadcast (B, K, 1, d) ⊙ (K, d, d), sum over j
    z = b.reduce(
        "ReduceSum", b.op("Mul", b.op("Unsqueeze", diff, b.axes(2)), b.const(chol_inv)), 3, False
    )
    quad = b.reduce("ReduceSum", b.op("Mul", z, z), 2, False)  # (B, K)
    log_p = b.op("Sub", b.const(log_weight), b.op("Mul", b.const(0.5), quad))
    log_p = b.op("Sub", log_p, b.reduce("ReduceMax", log_p, 1, True))
    p = b.op("Exp", log_p)
    h = b.op("Div", p, b.reduce("ReduceSum", p, 1, True))  # (B, K)
    e = b.op("Sub", x, goal)  # (B, d)
    a_rows = b.const(policy.A_matrices.reshape(k * d, d).T)  # (d, K·d)
    ae = b.op("Reshape", b.op("MatMul", e, a_rows), b.axes(-1, k, d))  # (B, K, d)
    f = b.op("MatMul", b.op("Unsqueeze", h, b.axes(1)), ae)  # (B, 1, d)
    return b.op("Squeeze", f, b.axes(1))
