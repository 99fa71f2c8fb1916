"""Settings of the Lyapunov learner: the network, the optimiser, the constraints, the speed
profile and the two optional workspace conditions, in groups under :class:`LyapunovSettings`.

Every field is also reachable by its flat name (``LyapunovSettings.ALIASES``): keyword
overrides (``fit_lyapunov(demos, guide_points=256)``), attribute reads
(``settings.guide_points``) and model files use the flat layout.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

from lyapunov_policy.errors import SettingsError
from lyapunov_policy.learning.speed import SpeedSettings
from lyapunov_policy.settings import Settings, build_settings

#: φ's hidden widths per dimension (the paper's Table A1); other dimensions use the 3D widths.
DEFAULT_HIDDEN: dict[int, tuple[int, ...]] = {2: (128, 128, 128), 3: (256, 256, 256, 256)}

#: A box of the workspace: (lower corner, upper corner), m.
Box = tuple[tuple[float, ...], tuple[float, ...]]


def default_hidden(dimension: int) -> tuple[int, ...]:
    """φ's hidden widths for a ``dimension``-D problem (Table A1)."""
    return DEFAULT_HIDDEN.get(dimension, DEFAULT_HIDDEN[3])


def checked_box(owner: str, name: str, box: Any) -> Box | None:
    """``box`` as a (lower, upper) pair of float tuples (None stays None); a bad box raises
    :class:`SettingsError` naming ``owner`` and the setting ``name``."""
    if box is None:
        return None
    try:
        lo, hi = (tuple(float(v) for v in corner) for corner in box)
    except (TypeError, ValueError):
        raise SettingsError(
            f"{owner}: {name} must be (lower, upper) corners, got {box!r}"
        ) from None
    if not (len(lo) == len(hi) > 0 and all(math.isfinite(v) for v in (*lo, *hi))):
        raise SettingsError(f"{owner}: bad {name} {box!r}")
    if not all(a < b for a, b in zip(lo, hi, strict=True)):
        raise SettingsError(f"{owner}: {name} needs lower < upper: {lo}, {hi}")
    return lo, hi


def _finite_at_least_zero(v: float) -> bool:
    return math.isfinite(v) and v >= 0


@dataclass(frozen=True)
class NetworkSettings(Settings):
    """The network φ and the precision and threads it trains with."""

    hidden: tuple[int, ...] | None = None  # φ's hidden widths; None: Table A1 for the dimension
    dtype: Literal["float32", "float64"] = "float32"  # training precision
    threads: int | None = None  # torch CPU threads while training; None: torch's current setting
    # the first layer's initial weights and biases × this (> 1: finer detail early; 1: torch's)
    init_gain: float = 1.0

    def validate(self) -> None:
        ok = self.hidden is None or (len(self.hidden) > 0 and min(self.hidden) > 0)
        self.require(ok, f"bad hidden widths {self.hidden}")
        self.require(self.threads is None or self.threads >= 1, "threads must be >= 1 or None")
        ok = math.isfinite(self.init_gain) and self.init_gain > 0
        self.require(ok, f"init_gain must be > 0, got {self.init_gain}")


@dataclass(frozen=True)
class OptimiserSettings(Settings):
    """Adam, the mini-batches and the stopping rule."""

    epochs: int = 3000  # maximum number of epochs of this call (a budget)
    time_budget: float | None = None  # s of wall time for this call; None: no time limit
    # s of this process's CPU time for this call (setup included); None: no CPU limit
    cpu_budget: float | None = None
    lr: float = 3e-3  # Adam learning rate
    # Adam's rate falls from lr to this (cosine) over the budget (epochs, time or CPU, whichever
    # is nearest its end); None: constant lr
    lr_final: float | None = None
    batch_size: int | None = None  # points per mini-batch; None: P/8 clipped to [256, 2048]
    patience: int = 50  # epochs without objective improvement > tol (while feasible) → converged
    tol: float = 1e-3  # objective improvement that counts (the objective lies in [0, 2])
    # s of wall time between checkpoints (fit_lyapunov's ``checkpoint`` file); None: none
    checkpoint_every: float | None = None
    # > 0: each pair's direction term is weighted by (n̄ / n)^density_power, n the number of
    # training points within this normalised radius of it (n̄ their mean); 0: equal weights
    density_radius: float = 0.0
    density_power: float = 1.0  # exponent of the density weights (0 ≤ p ≤ 2)

    def validate(self) -> None:
        self.require(self.epochs >= 0, f"epochs must be >= 0, got {self.epochs}")
        ok = self.time_budget is None or self.time_budget > 0
        self.require(ok, "time_budget must be > 0 s or None")
        ok = self.cpu_budget is None or self.cpu_budget > 0
        self.require(ok, "cpu_budget must be > 0 s or None")
        self.require(self.lr > 0, f"lr must be > 0, got {self.lr}")
        ok = self.lr_final is None or 0 < self.lr_final <= self.lr
        self.require(ok, f"lr_final must be in (0, lr] or None, got {self.lr_final}")
        ok = self.batch_size is None or self.batch_size >= 1
        self.require(ok, f"batch_size must be >= 1: {self.batch_size}")
        self.require(self.patience >= 1, "patience must be >= 1")
        self.require(self.tol >= 0, "tol must be >= 0")
        ok = self.checkpoint_every is None or 0 < self.checkpoint_every < math.inf
        self.require(ok, f"checkpoint_every must be > 0 s or None, got {self.checkpoint_every}")
        ok = _finite_at_least_zero(self.density_radius)
        self.require(ok, f"density_radius must be >= 0, got {self.density_radius}")
        ok = 0 <= self.density_power <= 2
        self.require(ok, f"density_power must be in [0, 2], got {self.density_power}")


@dataclass(frozen=True)
class ConstraintSettings(Settings):
    """The constraints of eq. 13 and their augmented-Lagrangian schedule."""

    epsilon: float = 1e-3  # ε of eq. 13: required relative decrease of V per demonstration step
    positivity_margin: float = 1e-3  # training asks V(x) ≥ margin·‖u‖ (checked: V(x) > 0)
    decrease_margin: float = 1e-3  # training asks V(x') ≤ (1 − ε − margin) V(x) (checked: 1 − ε)
    mu_init: float = 10.0  # initial augmented-Lagrangian penalty μ
    mu_growth: float = 2.0  # μ ← min(mu_max, mu_growth·μ) when the violation did not shrink
    mu_max: float = 1e4  # upper bound of μ
    violation_shrink: float = 0.5  # μ grows unless the max violation fell below this × the last
    goal_radius: float = 0.0  # m: pairs that start this close to the goal take no constraint
    end_tolerance: float = 0.02  # demos must end within this × s of the goal; inf: no check

    def validate(self) -> None:
        eps = self.epsilon
        self.require(0 <= eps < 1, f"epsilon must be in [0, 1), got {eps}")
        self.require(self.positivity_margin >= 0, "positivity_margin must be >= 0")
        ok = 0 <= self.decrease_margin < 1 - eps
        self.require(ok, "decrease_margin must be in [0, 1 − ε)")
        ok = self.mu_init > 0 and self.mu_max >= self.mu_init
        self.require(ok, "need 0 < mu_init <= mu_max")
        self.require(self.mu_growth >= 1, "mu_growth must be >= 1")
        ok = 0 < self.violation_shrink <= 1
        self.require(ok, "violation_shrink must be in (0, 1]")
        self.require(_finite_at_least_zero(self.goal_radius), "goal_radius must be >= 0")
        ok = self.end_tolerance >= 0
        self.require(ok, "end_tolerance must be >= 0 (inf: no check)")


@dataclass(frozen=True)
class WorkspaceSettings(Settings):
    """The radial workspace condition on fixed points (off while ``points`` is 0)."""

    points: int = 0  # radial condition on this many fixed workspace points; 0: off
    box: Box | None = None  # (lower, upper) m
    pad: float = 0.1  # no box: the data's box grown by this × its extent
    delta: float = 0.05  # training asks cos(∇V, x − x_g) ≥ δ there (checked: > 0)

    def __post_init__(self) -> None:
        # checked before the base class conforms the type, for a message naming the corners
        object.__setattr__(self, "box", checked_box(type(self).__name__, "workspace_box", self.box))
        super().__post_init__()

    def validate(self) -> None:
        ok = self.points >= 0
        self.require(ok, f"workspace_points must be >= 0, got {self.points}")
        self.require(_finite_at_least_zero(self.pad), "workspace_pad must be >= 0")
        ok = 0 <= self.delta < 1
        self.require(ok, f"workspace_delta must be in [0, 1): {self.delta}")


@dataclass(frozen=True)
class GuideSettings(Settings):
    """The guide condition on fresh random points (off while ``points`` is 0)."""

    points: int = 0  # guide condition on this many fresh random points per mini-batch; 0: off
    box: Box | None = None  # (lower, upper) m
    pad: float = 0.25  # no box: the data's box grown by this × its extent
    lookahead: float = 0.05  # × s: the guide aims this far ahead of the nearest demo point
    delta: float = 0.5  # the guide penalty asks cos(−∇V, guide) ≥ δ
    weight: float = 2.0  # weight of the guide penalty (the direction objective has 1)
    hard: int = 64  # more guide points per mini-batch, re-drawn from recently violated ones
    positivity: float = 0.05  # the guide penalty also asks V(x) ≥ this × ‖u‖ there

    def __post_init__(self) -> None:
        # checked before the base class conforms the type, for a message naming the corners
        object.__setattr__(self, "box", checked_box(type(self).__name__, "guide_box", self.box))
        super().__post_init__()

    def validate(self) -> None:
        self.require(self.points >= 0, f"guide_points must be >= 0, got {self.points}")
        self.require(self.hard >= 0, f"guide_hard must be >= 0, got {self.hard}")
        self.require(_finite_at_least_zero(self.pad), "guide_pad must be >= 0")
        self.require(_finite_at_least_zero(self.lookahead), "guide_lookahead >= 0")
        ok = -1 < self.delta < 1
        self.require(ok, f"guide_delta must be in (-1, 1), got {self.delta}")
        self.require(_finite_at_least_zero(self.weight), "guide_weight must be >= 0")
        ok = 0 <= self.positivity < 1
        self.require(ok, "guide_positivity must be in [0, 1)")


def _aliases() -> dict[str, str]:
    groups: dict[str, tuple[str, type[Settings]]] = {
        "network": ("", NetworkSettings),
        "optimiser": ("", OptimiserSettings),
        "constraints": ("", ConstraintSettings),
        "speed": ("", SpeedSettings),
        "workspace": ("workspace_", WorkspaceSettings),
        "guide": ("guide_", GuideSettings),
    }
    return {
        f"{prefix}{name}": f"{group}.{name}"
        for group, (prefix, cls) in groups.items()
        for name in (f.name for f in dataclasses.fields(cls))
    }


@dataclass(frozen=True)
class LyapunovSettings(Settings):
    """Model and training settings of :func:`~lyapunov_policy.learning.lyapunov.fit.fit_lyapunov`
    (keyword overrides by flat name, see :attr:`ALIASES`; unknown keys raise).

    The defaults are the paper's architecture (Table A1) and an augmented-Lagrangian schedule
    that reaches feasibility on the built-in scenes within their time targets.
    """

    # Every flat name of the former single-level settings -> its field in a group.
    ALIASES: ClassVar[Mapping[str, str]] = _aliases()

    # φ, its precision and threads
    network: NetworkSettings = field(default_factory=NetworkSettings)
    # Adam, the mini-batches, stopping
    optimiser: OptimiserSettings = field(default_factory=OptimiserSettings)
    # eq. 13 and its augmented Lagrangian
    constraints: ConstraintSettings = field(default_factory=ConstraintSettings)
    # the policy's speed profile
    speed: SpeedSettings = field(default_factory=SpeedSettings)
    # the radial workspace condition
    workspace: WorkspaceSettings = field(default_factory=WorkspaceSettings)
    # the guide condition
    guide: GuideSettings = field(default_factory=GuideSettings)


def lyapunov_settings(base: LyapunovSettings | None = None, **overrides: Any) -> LyapunovSettings:
    """:class:`LyapunovSettings` (or a copy of ``base``) with flat or grouped ``overrides``;
    ``None`` keeps a value, a bad or unknown setting raises :class:`SettingsError`."""
    return build_settings(LyapunovSettings, base, **overrides)
