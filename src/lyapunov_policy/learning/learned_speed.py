"""Learning the speed along the path from the demonstrations (:func:`fit_learned_speed`).

The direction of a learned policy comes from its model (−∇V for the Lyapunov network); the
default speed is one law per demonstration set, max_speed · min(1, r / R)
(:func:`~lyapunov_policy.learning.speed.default_speed`). Recordings slow down and speed up
along their path, which one law cannot follow. The learned speed keeps the law's form and
multiplies it by a bounded fraction of the position,

    speed(x) = max_speed · min(1, ‖x − x_g‖ / R) · σ(x),   σ(x) ∈ [floor, 1],

σ a small tanh network (:class:`~lyapunov_policy.policy.speed.LearnedSpeed`, NumPy at run
time), fitted by least squares to the demonstrated speeds ‖v_n‖. The speed stays bounded by
max_speed (here 1.05 × the largest demonstrated speed), zero at the goal only, and positive
elsewhere (floor > 0), and the direction is untouched: V̇ = ∇V · π = −‖∇V‖ · speed(x) < 0
wherever ∇V ≠ 0, so a learned speed changes nothing in the stability argument or the
certificate of V.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch

from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import TrainingError
from lyapunov_policy.learning.speed import SpeedSettings
from lyapunov_policy.policy import SpeedProfile
from lyapunov_policy.policy.speed import LearnedSpeed

#: max_speed of a learned profile: this × the largest demonstrated speed.
HEADROOM = 1.05


def fit_learned_speed(
    demos: Demonstrations, base: SpeedProfile, settings: SpeedSettings, seed: int = 0
) -> SpeedProfile:
    """``base`` (its velocity limit) with a speed learned from ``demos``.

    Top speed ``max_speed``, else :data:`HEADROOM` × the largest demonstrated speed; taper
    radius ``taper_radius``, else ``learned_speed_taper`` × the demonstrations' extent; σ
    fitted by full-batch Adam (``learned_speed_steps`` steps, ``learned_speed_hidden``
    widths, float64, seeded, one torch thread) to minimise the mean squared speed error over
    every sample. Units: those of ``demos``."""
    x = demos.positions
    speed = np.linalg.norm(demos.velocities, axis=1)  # (M,)
    lo = np.minimum(x.min(axis=0), demos.goal)
    hi = np.maximum(x.max(axis=0), demos.goal)
    extent = float(np.max(hi - lo))
    top = settings.max_speed or (HEADROOM * float(speed.max()) if speed.size else 0.0)
    if not (extent > 0 and top > 0):
        raise TrainingError("cannot learn a speed: the demonstrations do not move")
    taper = settings.taper_radius or settings.learned_speed_taper * extent
    r = np.linalg.norm(x - demos.goal, axis=1)
    law = top * np.minimum(1.0, r / taper)  # (M,) the speed with σ = 1
    floor = settings.learned_speed_floor
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a network this small only loses time to more threads
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            layers = _fit(
                (x - demos.goal) / extent,
                law,
                speed,
                settings.learned_speed_hidden,
                floor,
                settings,
            )
    finally:
        torch.set_num_threads(threads)
    learned = LearnedSpeed(layers, extent, floor)
    pred = law * learned.fraction(x, demos.goal)
    learned.train_rmse = float(np.sqrt(np.mean((pred - speed) ** 2)))
    return SpeedProfile(top, taper, base.velocity_limit, learned)


def _fit(
    u: np.ndarray,
    law: np.ndarray,
    speed: np.ndarray,
    hidden: tuple[int, ...],
    floor: float,
    settings: SpeedSettings,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The network's (W, b) layers minimising mean((law · σ(u) − speed)²) / mean(speed²)."""
    widths = (u.shape[1], *hidden, 1)
    mods = [torch.nn.Linear(a, b, dtype=torch.float64) for a, b in itertools.pairwise(widths)]
    params = [p for m in mods for p in m.parameters()]
    ut = torch.as_tensor(u, dtype=torch.float64)
    lt = torch.as_tensor(law, dtype=torch.float64)
    st = torch.as_tensor(speed, dtype=torch.float64)
    norm = float(torch.mean(st * st)) or 1.0
    opt = torch.optim.Adam(params, lr=settings.learned_speed_lr)
    for _ in range(settings.learned_speed_steps):
        h = ut
        for m in mods[:-1]:
            h = torch.tanh(m(h))
        sigma = floor + (1.0 - floor) * torch.sigmoid(mods[-1](h)[:, 0])
        loss = torch.mean((lt * sigma - st) ** 2) / norm
        opt.zero_grad()
        loss.backward()
        opt.step()
    return [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in mods]


__all__ = ["HEADROOM", "fit_learned_speed"]
