"""Settings of the modulation: :class:`ModulationSettings`, the paper's overrides :data:`PAPER`.

The defaults are the stuck-free variant (``docs/modulation.md#the-stuck-free-variant-the-default``);
:data:`PAPER` gives the paper's modulation as this library first implemented it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, get_args

from lyapunov_policy.settings import Settings, build_settings

#: E's first basis vector: ``"normal"`` (the paper) or ``"reference"`` (x − x_ref).
Basis = Literal["normal", "reference"]
#: Obstacles' reference points: ``"auto"`` (shared, moved onto walls) or ``"centroid"``.
ReferenceRule = Literal["auto", "centroid"]

#: Choices of the first basis vector of E (see :class:`ModulationSettings`).
BASES: tuple[str, ...] = get_args(Basis)
#: Choices of the obstacles' reference points (see
#: :func:`~lyapunov_policy.avoidance.reference.reference_points`).
REFERENCES: tuple[str, ...] = get_args(ReferenceRule)
#: ``influence="auto"``: the modulation fades out over this share of the scene's size.
AUTO_INFLUENCE = 0.1


@dataclass(frozen=True)
class ModulationSettings(Settings):
    """How :class:`~lyapunov_policy.avoidance.modulation.ModulatedPolicy` turns π(x) into
    M(x) π(x). Every bad value raises :class:`~lyapunov_policy.errors.SettingsError`.

    The defaults are the stuck-free variant (``docs/modulation.md``); :data:`PAPER` holds the
    overrides that give the paper's modulation as this library first implemented it
    (``avoid(policy, scene, **PAPER)`` or ``ModulationSettings.paper()``).
    """

    margin: float = 0.0  # m; obstacles are grown by this much: Γ = 1 (contact) at sd = margin
    basis: Basis = "reference"  # E's first vector: "reference" (x − x_ref) or "normal" (paper)
    # m; fade 1/Γ to 0 at sd − margin = influence; "auto": 10% of the scene's size; math.inf
    # (or None): never, eq. 15 alone
    influence: float | Literal["auto"] | None = "auto"
    tail_effect: bool = False  # True: modulate outside even when moving away (False: M = I then)
    guard: bool = False  # scale the speed down where the product approaches a non-nearest obstacle
    max_inverse_gamma: float = 100.0  # cap on 1/Γ (deep penetration, coinciding references)
    respect_velocity_limit: bool = True  # scale the result down (never up) to the scene's limit
    escape: bool = True  # keep moving where the modulation would stop the robot (face, inside)
    escape_speed: float = 0.25  # that tangential speed, as a share of the normal speed removed
    limits: bool = True  # bound the step at the workspace box's faces too: runs never leave it
    step_bound: bool = True  # bound the speed towards each obstacle: n·ẋ ≥ −κ (sd − margin)/dt
    kappa: float = 0.5  # κ in (0, 1]: one step may close at most this share of the distance
    dt: float | None = None  # s, the longest Euler step the bound must hold for; None: scene's
    references: ReferenceRule = "auto"  # obstacles' reference points: "auto" or "centroid"

    def validate(self) -> None:
        self.positive("margin", allow_zero=True)
        inf = self.influence
        self.require(
            inf is None or isinstance(inf, str) or inf > 0,
            f"influence must be a distance > 0 in m, 'auto' or None, got {inf}",
        )
        self.require(
            math.isfinite(self.max_inverse_gamma) and self.max_inverse_gamma >= 1.0,
            f"max_inverse_gamma must be a finite number >= 1, got {self.max_inverse_gamma}",
        )
        self.positive("escape_speed")
        self.require(0 < self.kappa <= 1, f"kappa must be in (0, 1], got {self.kappa}")
        self.positive("dt", allow_none=True)

    @classmethod
    def paper(cls, **overrides: Any) -> ModulationSettings:
        """The paper's modulation (normal basis, no escape, no step bound, limits not
        enforced) with this library's ordered product and guard; ``overrides`` on top."""
        return build_settings(cls, None, **{**PAPER, **overrides})


#: Overrides of :class:`ModulationSettings` that give the paper's modulation (eq. 15 with the
#: normal basis) as this library implemented it before the stuck-free variant: where π points
#: straight into a face the robot stops there, and only the guard protects farther obstacles.
PAPER: dict[str, Any] = {
    "basis": "normal",
    "guard": True,
    "escape": False,
    "limits": False,
    "step_bound": False,
    "references": "centroid",
    "influence": math.inf,
}
