"""The checked constraints of eq. 13 (and of the workspace condition) on a learned policy.

NumPy only: the counts come from the policy's float64 inference kernel, so they can be
recomputed on a loaded model without torch.
"""

from __future__ import annotations

import numpy as np

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.learning.lyapunov.conditions import workspace_points
from lyapunov_policy.learning.lyapunov.pairs import prepare_pairs
from lyapunov_policy.learning.lyapunov.policy import LyapunovPolicy


def count_violations(
    policy: LyapunovPolicy, demos: Demonstrations, epsilon: float | None = None
) -> dict[str, int]:
    """Checked constraints of eq. 13 on every training pair of ``demos``, in float64.

    Returns ``{"positivity": #(V(x_n) <= 0), "decrease": #(V(x_{n+1}) > (1 − ε) V(x_n)),
    "pairs": P}``, over the pairs that carry each constraint (see
    :func:`~.pairs.prepare_pairs`). When the policy's settings enable the workspace condition,
    also ``"workspace": #(∇V(x)·(x − x_g) <= 0)`` over the N points of
    :func:`~.conditions.workspace_points` and ``"workspace_points": N``. ``epsilon`` defaults
    to the policy's.
    """
    s = policy.settings
    eps = s.constraints.epsilon if epsilon is None else epsilon
    data = prepare_pairs(demos, policy.goal, policy.scale, s.constraints.goal_radius)
    v, _ = policy.kernel.batch(demos.positions, gradient=False)
    vn, vn1 = v[data.pair_row], v[data.pair_row + 1]
    out = {
        "positivity": int(np.sum(data.positivity_mask & (vn <= 0))),
        "decrease": int(np.sum(data.decrease_mask & (vn1 > (1.0 - eps) * vn))),
        "pairs": int(data.pair_row.size),
    }
    x_ws = workspace_points(demos, s)
    if len(x_ws):
        _, grad = policy.kernel.batch(x_ws)
        assert grad is not None
        radial = np.sum(grad * (x_ws - policy.goal), axis=1)  # (N,)
        out.update(workspace=int(np.sum(radial <= 0)), workspace_points=len(x_ws))
    return out
