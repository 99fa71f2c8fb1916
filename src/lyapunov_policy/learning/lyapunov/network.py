"""The Lyapunov network in torch: V(x) = φ((x − x_g)/s) − φ(0) + ‖(x − x_g)/s‖.

The model, its normalisation and the gradient policy are described in
:mod:`lyapunov_policy.learning.lyapunov`; this is the one torch implementation of V and ∇V
(training and autograd checks). Inference runs in NumPy (:mod:`.kernel`), its twin, pinned by
the tests to agree to 1e-12 in float64.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any, cast

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.learning.lyapunov.weights import (
    FloatArray,
    check_weights,
    checked_architecture,
    layers_from_arrays,
)

_TINY = 1e-30


class LyapunovNet(torch.nn.Module):
    """V(x) = φ((x − x_g)/s) − φ(0) + ‖(x − x_g)/s‖, φ a tanh MLP (see the package docstring).

    ``goal`` (d,) in m, ``scale`` s in m. Parameters are created in ``dtype``; :meth:`to` /
    :meth:`double` convert them as for any module. A bad goal, scale or width raises
    :class:`~lyapunov_policy.errors.TrainingError`.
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
        g, s, widths = checked_architecture(goal, scale, hidden)
        d = int(g.size)
        self.dimension = d
        self.scale = s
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

    @staticmethod
    def _value(phi: torch.Tensor, phi0: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """V = φ(u) − φ(0) + ‖u‖ (B,), exactly 0 where ‖u‖ = 0."""
        v = phi - phi0 + r
        return torch.where(r > 0, v, torch.zeros_like(v))

    def value_normalised(self, u: torch.Tensor) -> torch.Tensor:
        """V (B,) at normalised positions u (B, d), without the gradient pass."""
        r = torch.linalg.vector_norm(u, dim=-1)
        return self._value(self.phi(u), self.phi(torch.zeros_like(u[:1])), r)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """V (B,) at positions x (B, d) m, built from plain autograd-friendly operations."""
        return self.value_normalised(self.normalise(x))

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
        v = self._value(phi, phi0, r)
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
    def goal_array(self) -> FloatArray:
        """x_g (d,) m as a float64 NumPy array (a copy)."""
        return self.goal.detach().cpu().to(torch.float64).numpy().copy()

    def arrays(self) -> dict[str, FloatArray]:
        """The parameters as float64 NumPy arrays, keyed by their state-dict names."""
        return {
            k: v.detach().cpu().to(torch.float64).numpy().copy()
            for k, v in self.state_dict().items()
            if k != "goal"
        }

    def load_arrays(self, arrays: dict[str, NDArray[Any]]) -> None:
        """Set the parameters from :meth:`arrays` output; a missing, extra, misshapen or
        non-finite weight raises :class:`~lyapunov_policy.errors.ModelFileError`."""
        own = {k: v for k, v in self.state_dict().items() if k != "goal"}
        check_weights(
            arrays, {k: tuple(t.shape) for k, t in own.items()}, self.hidden, self.dimension
        )
        with torch.no_grad():
            for k, t in own.items():
                t.copy_(torch.as_tensor(np.asarray(arrays[k]), dtype=t.dtype))

    def layers(self) -> list[tuple[FloatArray, FloatArray]]:
        """[(W (in, out), b (out,)) float64] for every layer, the output layer last."""
        return layers_from_arrays(self.arrays(), len(self.hidden))
