"""Obstacle avoidance by modulation of a policy's velocity (the paper's Sections II-B, III-C).

The modulated velocity is ẋ = M(x) π(x) with, for one obstacle,

    M = E D E⁻¹,  E = [r, e₁, …, e_{d−1}],  D = diag(λ_r, λ_e, …, λ_e),
    λ_r = 1 − 1/Γ,  λ_e = 1 + 1/Γ,
    Γ = ‖A_ref − B_ref‖ / (‖A_ref − B_ref‖ − sd(A, B))                        (eq. 15)

where A is the robot (reference: its frame origin, i.e. the position x), B the obstacle
(reference: the centroid of its vertices, :attr:`ConvexHull.world_reference`), sd their signed
distance and r the unit normal between the closest points, from the obstacle to the robot. E is
orthonormal (r and any orthonormal tangent basis), so E⁻¹ = Eᵀ and

    M = λ_e I + (λ_r − λ_e) r rᵀ,

which needs no tangent basis at all, in 2D and 3D alike (no basis that could flip). With
ρ = ‖A_ref − B_ref‖ this is 1/Γ = 1 − sd/ρ, so λ_r = sd/ρ: the normal speed falls linearly
to 0 at contact and changes sign inside (penetration pushes the robot out). Two options keep
that property (n·M u = λ_r n·u) and are off by default: ``basis="reference"`` takes r from the
obstacle's reference point, r = (x − B_ref)/ρ, with E's other columns still tangent to the
surface (Huber et al. 2019), which turns the stable stagnation points of flat faces into
saddles; ``influence`` fades 1/Γ out smoothly at a given distance.

Several obstacles (the paper leaves this open; see ``docs/modulation.md``): the per-obstacle
matrices are multiplied in the order of decreasing distance, the nearest obstacle applied last,
so the obstacle the robot touches always gets an exact zero normal speed; a final speed
*guard* scales the velocity down (never turns it) where the product would approach any other
obstacle faster than that obstacle's own modulation allows. The *tail effect* (slowing down
while moving away from an obstacle) is removed by default as in Khansari-Zadeh & Billard
(2012): M_j = I wherever n_j·u ≥ 0, so an outward motion is never bent, slowed or (inside an
obstacle, where λ_r < 0) turned back in.

Distances come from an exact, vectorised point-to-polygon kernel in 2D (:class:`PlanarClearance`)
and from :class:`~lyapunov_policy.geometry.TranslationalClearance` in 3D; both treat the robot
as translating without rotation.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import GeometryError, ModelFileError
from .policy import _REGISTRY, Policy
from .scene import Scene, parse_scene
from .settings import build_settings, settings_dict, settings_from_dict

FloatArray = NDArray[np.float64]

#: Below this, a reference distance ρ counts as zero (the references coincide), m.
_RHO_EPS = 1e-12
#: ``basis="reference"`` falls back to the normal where n·r is below this (deep inside only:
#: outside, n·r >= (sd + depth of x_ref in the obstacle) / ρ > 0).
_MIN_ALIGNMENT = 1e-2
#: Choices of the first basis vector of E (see :class:`ModulationSettings`).
BASES = ("normal", "reference")


@dataclass(frozen=True)
class ModulationSettings:
    """How :class:`ModulatedPolicy` turns π(x) into M(x) π(x)."""

    margin: float = 0.0  # m; obstacles are grown by this much: Γ = 1 (contact) at sd = margin
    basis: str = "normal"  # E's first vector: "normal" (the paper) or "reference" (x − x_ref)
    influence: float | None = None  # m; fade 1/Γ to 0 at sd − margin = influence (None: eq. 15)
    tail_effect: bool = False  # True: modulate outside even when moving away (False: M = I then)
    guard: bool = True  # scale the speed down where the product approaches a non-nearest obstacle
    max_inverse_gamma: float = 100.0  # cap on 1/Γ (deep penetration, coinciding references)
    respect_velocity_limit: bool = True  # scale the result down (never up) to the scene's limit

    def __post_init__(self) -> None:
        if self.basis not in BASES:
            raise GeometryError(
                f"modulation basis must be one of {', '.join(BASES)}, got {self.basis!r}"
            )
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise GeometryError(
                f"modulation margin must be a finite number >= 0, got {self.margin}"
            )
        if self.influence is not None and not (
            math.isfinite(self.influence) and self.influence > 0
        ):
            raise GeometryError(f"influence must be a finite distance > 0, got {self.influence}")
        if not (math.isfinite(self.max_inverse_gamma) and self.max_inverse_gamma >= 1.0):
            raise GeometryError(
                f"max_inverse_gamma must be a finite number >= 1, got {self.max_inverse_gamma}"
            )


# --------------------------------------------------------------------------------------------
# Distances
# --------------------------------------------------------------------------------------------


class PlanarClearance:
    """Exact batched signed distance of a translating 2D robot to convex obstacles.

    Same result as :class:`~lyapunov_policy.geometry.TranslationalClearance` (the point x
    against each Minkowski difference C_j = O_j ⊕ (−R)) at a fraction of the cost: outside a
    convex polygon, the closest boundary point lies on the edge whose supporting line is the
    most violated (if the closest point is a vertex, that edge is one of the vertex's two
    edges, because the vertex's normal cone is the arc between their normals), so one
    point-to-segment distance per obstacle is enough and no loop over obstacles is needed.
    Inside, the signed distance is the largest facet value (EPA's penetration depth). Where the
    closest point lies inside an edge the normal is that edge's normal exactly, which stays
    accurate at distances where x − p has lost its direction to rounding (≈ 1e-12 m).
    """

    def __init__(self, scene: Scene) -> None:
        if scene.dimension != 2:
            raise GeometryError(f"PlanarClearance is 2D only; scene {scene.name!r} is 3D")
        clearance = scene.clearance
        if clearance is None:
            raise GeometryError(f"scene {scene.name!r} has no obstacles")
        polys = clearance.minkowski
        n_obs = len(polys)
        m_max = max(len(c.facet_offsets) for c in polys)
        normals = np.zeros((n_obs, m_max, 2))
        offsets = np.full((n_obs, m_max), np.inf)  # padding: never the most violated facet
        p0 = np.zeros((n_obs, m_max, 2))
        p1 = np.zeros((n_obs, m_max, 2))
        for j, c in enumerate(polys):
            m = len(c.facet_offsets)
            normals[j, :m] = c.facet_normals
            offsets[j, :m] = c.facet_offsets
            seg = c.vertices[c.simplices]  # (m, 2, 2): facet k is the edge simplices[k]
            p0[j, :m], p1[j, :m] = seg[:, 0], seg[:, 1]
            p0[j, m:], p1[j, m:] = seg[0, 0], seg[0, 1]
        self.n_obstacles = n_obs
        self.facets = m_max
        self.references = np.array([o.world_reference for o in scene.obstacle_hulls])  # (J, 2)
        self._nt = normals.reshape(-1, 2).T.copy()  # (2, J·M)
        self._nx = normals[..., 0].ravel()
        self._ny = normals[..., 1].ravel()
        self._off = offsets.ravel()
        self._p0x, self._p0y = p0[..., 0].ravel(), p0[..., 1].ravel()
        e = (p1 - p0).reshape(-1, 2)
        self._ex, self._ey = e[:, 0].copy(), e[:, 1].copy()
        self._ee = np.maximum(np.einsum("kd,kd->k", e, e), 1e-300)
        self._base = np.arange(n_obs) * m_max  # (J,) first flat facet of each obstacle
        # Per obstacle: (n_x, n_y, offset, p0_x, p0_y, e_x, e_y, |e|²) of each real facet.
        flat = np.column_stack(
            [self._nx, self._ny, self._off, self._p0x, self._p0y, self._ex, self._ey, self._ee]
        )
        self._facet_lists = [
            [tuple(row) for row in flat[j * m_max : j * m_max + len(c.facet_offsets)].tolist()]
            for j, c in enumerate(polys)
        ]

    def __call__(self, positions: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Signed distances (B, J) in m and unit normals (B, J, 2), obstacle to robot."""
        x = np.atleast_2d(np.asarray(positions, dtype=np.float64))
        sd, nx, ny = self.components(x)
        return sd, np.stack([nx, ny], axis=-1)

    def components(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Signed distances (B, J) and the normal's x and y components (B, J) at x (B, 2)."""
        b = len(x)
        viol = x @ self._nt - self._off  # (B, J·M): n·x − offset per facet
        k = viol.reshape(b, self.n_obstacles, self.facets).argmax(axis=2) + self._base  # (B, J)
        mv = np.take_along_axis(viol, k, axis=1)  # (B, J) largest facet value
        x0, x1 = x[:, :1], x[:, 1:2]  # (B, 1)
        ex, ey = self._ex[k], self._ey[k]
        rx, ry = x0 - self._p0x[k], x1 - self._p0y[k]
        t = np.clip((rx * ex + ry * ey) / self._ee[k], 0.0, 1.0)
        dx, dy = rx - t * ex, ry - t * ey  # x − closest point of that edge
        dist = np.sqrt(dx * dx + dy * dy)
        # Inside, or closest to the edge's interior: the normal is exactly the facet normal
        # (x − closest point loses its direction to rounding at tiny distances).
        facet = (mv <= 0.0) | ((t > 0.0) & (t < 1.0)) | (dist < 1e-12)
        sd = np.where(mv <= 0.0, mv, dist)
        with np.errstate(invalid="ignore", divide="ignore"):
            nx = np.where(facet, self._nx[k], dx / dist)
            ny = np.where(facet, self._ny[k], dy / dist)
        return sd, nx, ny

    def single(self, x0: float, x1: float) -> list[tuple[float, float, float]]:
        """:meth:`components` for one position in plain Python floats (B = 1 control loops,
        where NumPy's per-call overhead would dominate): [(sd, n_x, n_y)] per obstacle."""
        out = []
        for facets in self._facet_lists:
            best = -math.inf
            f = facets[0]
            for g in facets:
                v = g[0] * x0 + g[1] * x1 - g[2]
                if v > best:
                    best, f = v, g
            _, _, _, px, py, ex, ey, ee = f
            rx, ry = x0 - px, x1 - py
            t = (rx * ex + ry * ey) / ee
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            dx, dy = rx - t * ex, ry - t * ey
            dist = math.sqrt(dx * dx + dy * dy)
            if best <= 0.0 or 0.0 < t < 1.0 or dist < 1e-12:
                out.append((best if best <= 0.0 else dist, f[0], f[1]))
            else:
                out.append((dist, dx / dist, dy / dist))
        return out


DistanceFn = Callable[[FloatArray], tuple[FloatArray, FloatArray]]
_KERNELS: weakref.WeakKeyDictionary[Scene, DistanceFn] = weakref.WeakKeyDictionary()


def clearance_kernel(scene: Scene) -> DistanceFn:
    """The fastest exact batched distance function of ``scene`` (cached per scene).

    Returns ``f(x (B, d)) -> (sd (B, n_obs) m, normals (B, n_obs, d))``, normals from the
    obstacle to the robot: :class:`PlanarClearance` in 2D, the scene's
    :class:`~lyapunov_policy.geometry.TranslationalClearance` in 3D, and ``scene.distances``
    (empty arrays) when the scene has no obstacles.
    """
    fn = _KERNELS.get(scene)
    if fn is None:
        if not scene.obstacles:
            fn = scene.distances
        elif scene.dimension == 2:
            fn = PlanarClearance(scene)
        else:
            clearance = scene.clearance
            assert clearance is not None
            fn = clearance
        _KERNELS[scene] = fn
    return fn


# --------------------------------------------------------------------------------------------
# Modulation
# --------------------------------------------------------------------------------------------


def inverse_gamma(
    sd: FloatArray,
    rho: FloatArray,
    margin: float = 0.0,
    cap: float = 100.0,
    influence: float | None = None,
) -> FloatArray:
    """1/Γ = (ρ − (sd − margin)) / ρ (eq. 15 inverted), clipped to [0, cap].

    Computing 1/Γ instead of Γ keeps everything finite: sd → ρ (far away) gives 1/Γ → 0, i.e.
    M → I, and coinciding references (ρ → 0, only possible deep inside an obstacle) hit the cap.
    With ``influence`` (m), 1/Γ is faded out by a smoothstep between sd − margin = 0 and
    ``influence``: 1/Γ · (1 − 3s² + 2s³), s = (sd − margin)/influence clipped to [0, 1]. Near
    contact the factor is 1 − O(s²), so λ_r = sd/ρ + O(sd²); everywhere λ_r ≤ sd (1/ρ + 3/D),
    which keeps the one-step Euler bound with ρ replaced by 1/(1/ρ + 3/D).
    """
    sd_m = sd - margin
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = (rho - sd_m) / np.maximum(rho, _RHO_EPS)
    inv = np.clip(inv, 0.0, cap)
    if influence is not None:
        t = np.clip(sd_m / influence, 0.0, 1.0)
        inv *= 1.0 - t * t * (3.0 - 2.0 * t)
    return inv


def modulate(
    velocity: FloatArray,
    sd: FloatArray,
    normals: FloatArray,
    inv_gamma: FloatArray,
    settings: ModulationSettings,
    velocity_limit: FloatArray | None = None,
    directions: FloatArray | None = None,
) -> FloatArray:
    """Modulated velocities (B, d) of nominal ``velocity`` (B, d).

    ``sd`` (B, J) signed distances in m, ``normals`` (B, J, d) unit normals n (obstacle to
    robot), ``inv_gamma`` (B, J) = 1/Γ from :func:`inverse_gamma`, ``directions`` (B, J, d)
    the unit first basis vectors r of E (None: r = n). With E = [r, tangent basis of n],

        M_j = λ_e I + (λ_r − λ_e) r nᵀ / (nᵀ r)      (= E D E⁻¹; r = n: λ_e I + (λ_r − λ_e) n nᵀ)

    so n·(M_j u) = λ_r n·u whatever r is. The matrices are applied from the farthest obstacle
    to the nearest (the loop runs over the distance rank, vectorised over the batch), then the
    guard and the velocity limit scale the result down.
    """
    u = np.array(velocity, dtype=np.float64)  # (B, d), updated in place
    b, n_obs = sd.shape
    if n_obs == 0:
        return _limit(u, velocity_limit, settings)
    rows = np.arange(b)
    sd_m = sd - settings.margin  # (B, J): distance to the grown obstacle
    order = np.argsort(sd_m, axis=1, kind="stable")  # (B, J), nearest first
    lam_r_all = 1.0 - inv_gamma  # (B, J)
    lam_e_all = 1.0 + inv_gamma
    speed = np.sqrt(np.einsum("bd,bd->b", u, u))  # (B,) largest speed along the chain
    for rank in range(n_obs - 1, -1, -1):
        j = order[:, rank]
        n = normals[rows, j]  # (B, d)
        lam_r, lam_e = lam_r_all[rows, j], lam_e_all[rows, j]
        un = np.einsum("bd,bd->b", u, n)  # (B,) normal component, > 0: moving away
        away = un >= 0.0
        if settings.tail_effect:
            away &= sd_m[rows, j] < 0.0  # never turn an outward motion inward while inside
        lam_r = np.where(away, 1.0, lam_r)  # moving away: M_j = I
        lam_e = np.where(away, 1.0, lam_e)
        u *= lam_e[:, None]
        if directions is None:
            u += ((lam_r - lam_e) * un)[:, None] * n
        else:
            r = directions[rows, j]
            nr = np.einsum("bd,bd->b", r, n)  # (B,) > 0 outside
            ok = nr >= _MIN_ALIGNMENT
            r = np.where(ok[:, None], r, n)
            a = un / np.where(ok, nr, 1.0)  # r-coordinate of u in the basis E
            u += ((lam_r - lam_e) * a)[:, None] * r
        if n_obs > 1:
            np.maximum(speed, np.sqrt(np.einsum("bd,bd->b", u, u)), out=speed)
    if settings.guard and n_obs > 1:
        _guard(u, sd_m, normals, lam_r_all, speed)
    return _limit(u, velocity_limit, settings)


def _guard(
    u: FloatArray, sd_m: FloatArray, normals: FloatArray, lam_r: FloatArray, speed: FloatArray
) -> None:
    """Scale u (B, d) in place so that n_j·u ≥ −λ_r,j · speed for every obstacle j outside.

    With sd convex, one Euler step then keeps sd_j − margin ≥ (sd_j − margin)(1 − dt·speed/ρ_j)
    > 0 for every obstacle, not only the nearest (for which the product already ensures it).
    """
    un = np.einsum("bjd,bd->bj", normals, u)  # (B, J)
    allowed = lam_r * speed[:, None]  # (B, J), ≥ 0 outside
    bad = (sd_m >= 0.0) & (un < -allowed)
    if not bad.any():
        return
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(bad, allowed / -un, np.inf)
    scale = np.minimum(ratio.min(axis=1), 1.0)  # (B,)
    u *= scale[:, None]


def _limit(
    u: FloatArray, velocity_limit: FloatArray | None, settings: ModulationSettings
) -> FloatArray:
    if velocity_limit is None or not settings.respect_velocity_limit:
        return u
    ratio = np.max(np.abs(u) / velocity_limit, axis=1)  # (B,)
    return u / np.maximum(ratio, 1.0)[:, None]


def modulation_matrix(
    normals: FloatArray,
    inv_gamma: FloatArray,
    sd: FloatArray,
    directions: FloatArray | None = None,
) -> FloatArray:
    """The combined matrix M (B, d, d) = M_nearest ⋯ M_farthest, without tail effect removal,
    guard or velocity limit (for analysis and tests; :func:`modulate` is what the policy uses).
    Arguments as in :func:`modulate`; each M_j is built as E D E⁻¹ with an explicit inverse.
    """
    b, n_obs, d = normals.shape
    m = np.broadcast_to(np.eye(d), (b, d, d)).copy()
    rows = np.arange(b)
    order = np.argsort(sd, axis=1, kind="stable")
    for rank in range(n_obs - 1, -1, -1):
        j = order[:, rank]
        n = normals[rows, j]
        r = n if directions is None else directions[rows, j]
        lam_r, lam_e = 1.0 - inv_gamma[rows, j], 1.0 + inv_gamma[rows, j]
        e = np.concatenate([r[:, :, None], _tangent_basis(n)], axis=2)  # (B, d, d) E
        dd = np.concatenate([lam_r[:, None], np.repeat(lam_e[:, None], d - 1, axis=1)], axis=1)
        mj = (e * dd[:, None, :]) @ np.linalg.inv(e)
        m = mj @ m
    return m


def _tangent_basis(n: FloatArray) -> FloatArray:
    """(B, d, d−1) orthonormal bases of the planes orthogonal to unit normals n (B, d).

    Only used to build M explicitly; :func:`modulate` never needs one (D is λ_e on the whole
    tangent plane), so no basis can flip discontinuously in the policy itself.
    """
    d = n.shape[1]
    if d == 2:
        return np.stack([-n[:, 1], n[:, 0]], axis=1)[:, :, None]  # r rotated by 90°
    # Householder reflection that maps e_k (the axis least aligned with n) to n: its other
    # columns are orthonormal and orthogonal to n.
    k = np.argmin(np.abs(n), axis=1)
    ek = np.eye(d)[k]
    w = ek - n
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    h = np.eye(d) - 2.0 * w[:, :, None] * w[:, None, :]  # (B, d, d), h e_k = n
    cols = np.array([[i for i in range(d) if i != kk] for kk in range(d)])[k]  # (B, d−1)
    return np.take_along_axis(h, cols[:, None, :], axis=2)


# --------------------------------------------------------------------------------------------
# The policy
# --------------------------------------------------------------------------------------------


class ModulatedPolicy(Policy):
    """A policy whose velocity is modulated around the obstacles of ``scene``: ẋ = M(x) π(x).

    ``policy(x)`` with x (B, d) or (d,), NumPy or torch, returns the modulated velocities
    (m/s); ``value`` is the inner policy's Lyapunov function V (unchanged: modulation keeps V
    as a function, but V need not decrease along the modulated flow); ``goal`` the inner goal.
    Settings: :class:`ModulationSettings` (keyword overrides, unknown keys raise).
    """

    kind = "modulated"

    def __init__(
        self,
        policy: Policy,
        scene: Scene,
        settings: ModulationSettings | None = None,
        **overrides: Any,
    ) -> None:
        if not isinstance(policy, Policy):
            raise TypeError(f"ModulatedPolicy wraps a Policy, got {type(policy).__name__}")
        if policy.dimension != scene.dimension:
            raise GeometryError(
                f"the policy is {policy.dimension}D but scene {scene.name!r} is {scene.dimension}D"
            )
        self.policy = policy
        self.scene = scene
        self.settings = build_settings(ModulationSettings, settings, **overrides)
        self.goal = policy.goal
        self._distances = clearance_kernel(scene)
        self._references = np.array([o.world_reference for o in scene.obstacle_hulls]).reshape(
            -1, scene.dimension
        )  # (J, d)
        self._velocity_limit = np.asarray(scene.velocity_limit, dtype=np.float64)
        planar = self._distances if isinstance(self._distances, PlanarClearance) else None
        self._planar = planar
        self._ref_xl = self._references[:, 0].tolist()
        self._ref_yl = self._references[:, 1].tolist()
        self._vlim = [float(v) for v in self._velocity_limit]

    # -- kernels --------------------------------------------------------------------------
    def _velocity(self, x: FloatArray) -> FloatArray:
        if len(x) == 1 and self._planar is not None:
            return self._velocity_one(x)
        return self.velocity_and_distances(x)[0]

    def _value(self, x: FloatArray) -> FloatArray:
        return self.policy._value(x)

    def velocity_and_distances(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Modulated velocities (B, d) and the signed distances (B, n_obs) they used, at x (B, d).

        Rollouts use the distances for their collision bookkeeping, so each step queries the
        geometry once.
        """
        u = self.policy._velocity(x)
        return self._modulated(x, u)

    def velocity_value_and_distances(
        self, x: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Modulated velocities (B, d), V (B,) and signed distances (B, n_obs) at x (B, d); V and
        the nominal velocity come from one call when the inner policy offers
        ``velocity_and_value`` (a network's gradient pass yields V for free)."""
        u, value = velocity_and_value(self.policy, x)
        v, sd = self._modulated(x, u)
        return v, value, sd

    def velocity_and_value(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Modulated velocities (B, d) and V (B,) at positions x (B, d)."""
        v, value, _ = self.velocity_value_and_distances(x)
        return v, value

    def _modulated(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        sd, normals = self._distances(x)
        if sd.shape[1] == 0:
            return _limit(u, self._velocity_limit, self.settings), sd
        inv, directions = self._gamma_and_directions(x, sd)
        v = modulate(u, sd, normals, inv, self.settings, self._velocity_limit, directions)
        return v, sd

    def modulate(self, x: ArrayLike, velocity: ArrayLike) -> FloatArray:
        """Any nominal velocities (B, d) at positions x (B, d), modulated as the policy's own."""
        xa = np.atleast_2d(np.asarray(x, dtype=np.float64))
        u = np.atleast_2d(np.asarray(velocity, dtype=np.float64))
        if u.shape != xa.shape:
            raise ValueError(f"positions {xa.shape} and velocities {u.shape} differ in shape")
        sd, normals = self._distances(xa)
        if sd.shape[1] == 0:
            return _limit(u.copy(), self._velocity_limit, self.settings)
        inv, directions = self._gamma_and_directions(xa, sd)
        return modulate(u, sd, normals, inv, self.settings, self._velocity_limit, directions)

    def inverse_gamma(self, x: FloatArray, sd: FloatArray) -> FloatArray:
        """1/Γ (B, n_obs) at positions x (B, d) with signed distances sd (B, n_obs) (eq. 15)."""
        return self._gamma_and_directions(x, sd)[0]

    def _gamma_and_directions(
        self, x: FloatArray, sd: FloatArray
    ) -> tuple[FloatArray, FloatArray | None]:
        """1/Γ (B, J) and, for ``basis="reference"``, the unit vectors (x − x_ref)/ρ (B, J, d)."""
        diff = x[:, None, :] - self._references[None]  # (B, J, d) robot ref − obstacle ref
        rho = np.sqrt(np.einsum("bjd,bjd->bj", diff, diff))  # (B, J) m
        s = self.settings
        inv = inverse_gamma(sd, rho, s.margin, s.max_inverse_gamma, s.influence)
        if s.basis == "normal":
            return inv, None
        return inv, diff / np.maximum(rho, _RHO_EPS)[..., None]

    def matrix(self, x: ArrayLike) -> FloatArray:
        """M(x) (B, d, d) at positions x (B, d) without tail removal, guard or velocity limit."""
        xa = np.atleast_2d(np.asarray(x, dtype=np.float64))
        sd, normals = self._distances(xa)
        d = self.dimension
        if sd.shape[1] == 0:
            return np.broadcast_to(np.eye(d), (len(xa), d, d)).copy()
        inv, directions = self._gamma_and_directions(xa, sd)
        return modulation_matrix(normals, inv, sd - self.settings.margin, directions)

    def distances(self, x: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Signed distances (B, n_obs) and normals (B, n_obs, d) of the robot at x (B, d)."""
        return self._distances(np.atleast_2d(np.asarray(x, dtype=np.float64)))

    def _velocity_one(self, x: FloatArray) -> FloatArray:
        """:func:`modulate` for one 2D position in plain Python floats (B = 1 control loops,
        where NumPy's per-call overhead would dominate); same arithmetic as the batched path."""
        assert self._planar is not None
        s = self.settings
        u0, u1 = self.policy._velocity(x)[0].tolist()
        x0, x1 = float(x[0, 0]), float(x[0, 1])
        contacts = self._planar.single(x0, x1)
        margin, cap, influence = s.margin, s.max_inverse_gamma, s.influence
        reference = s.basis == "reference"
        sdm, nx_l, ny_l, inv, dirs = [], [], [], [], []
        for (d, nx, ny), cx, cy in zip(contacts, self._ref_xl, self._ref_yl, strict=True):
            rx, ry = x0 - cx, x1 - cy
            rho = math.sqrt(rx * rx + ry * ry)
            g = (rho - (d - margin)) / max(rho, _RHO_EPS)
            g = 0.0 if g < 0.0 else (cap if g > cap else g)
            if influence is not None:
                t = (d - margin) / influence
                t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
                g *= 1.0 - t * t * (3.0 - 2.0 * t)
            sdm.append(d - margin)
            nx_l.append(nx)
            ny_l.append(ny)
            inv.append(g)
            if reference:
                rho = max(rho, _RHO_EPS)
                dirs.append((rx / rho, ry / rho))
        order = sorted(range(len(sdm)), key=sdm.__getitem__)  # nearest first, stable
        speed = math.hypot(u0, u1)
        for j in reversed(order):
            nx, ny, g = nx_l[j], ny_l[j], inv[j]
            lam_e = 1.0 + g
            un = u0 * nx + u1 * ny
            if un >= 0.0 and (not s.tail_effect or sdm[j] < 0.0):
                continue  # moving away: M_j = I
            lam_r = 1.0 - g
            rx, ry, a = nx, ny, un
            if reference:
                rx, ry = dirs[j]
                nr = rx * nx + ry * ny
                if nr >= _MIN_ALIGNMENT:
                    a = un / nr
                else:
                    rx, ry = nx, ny
            c = (lam_r - lam_e) * a
            u0, u1 = lam_e * u0 + c * rx, lam_e * u1 + c * ry
            speed = max(speed, math.hypot(u0, u1))
        if s.guard and len(order) > 1:
            scale = 1.0
            for j in range(len(sdm)):
                if sdm[j] >= 0.0:
                    un = u0 * nx_l[j] + u1 * ny_l[j]
                    allowed = (1.0 - inv[j]) * speed
                    if un < -allowed:
                        scale = min(scale, allowed / -un)
            u0, u1 = u0 * scale, u1 * scale
        if s.respect_velocity_limit:
            ratio = max(abs(u0) / self._vlim[0], abs(u1) / self._vlim[1])
            if ratio > 1.0:
                u0, u1 = u0 / ratio, u1 / ratio
        return np.array([[u0, u1]])

    # -- persistence --------------------------------------------------------------------------
    def state(self) -> tuple[dict[str, FloatArray], dict[str, Any]]:
        if not self.scene.source:
            raise ModelFileError(
                f"cannot save a policy modulated around scene {self.scene.name!r}: the scene "
                "has no TOML source (load it with load_scene or parse_scene)"
            )
        tensors, config = self.policy.state()
        return (
            {f"inner.{k}": v for k, v in tensors.items()},
            {
                "inner_kind": self.policy.kind,
                "inner_config": config,
                "scene": self.scene.source,
                "scene_path": self.scene.path,
                "settings": settings_dict(self.settings),
            },
        )

    @classmethod
    def from_state(cls, tensors: dict[str, FloatArray], config: dict[str, Any]) -> Policy:
        kind = config["inner_kind"]
        inner_cls = _REGISTRY.get(kind)
        if inner_cls is None:
            raise ModelFileError(
                f"the modulated policy wraps an unknown policy kind {kind!r} "
                f"(known: {', '.join(sorted(_REGISTRY))})"
            )
        inner_tensors = {
            k[len("inner.") :]: v for k, v in tensors.items() if k.startswith("inner.")
        }
        inner = inner_cls.from_state(inner_tensors, config["inner_config"])
        if not config.get("scene"):
            raise ModelFileError("the modulated policy file carries no scene")
        scene = parse_scene(config["scene"], where=config.get("scene_path") or "<model file>")
        settings = settings_from_dict(ModulationSettings, config.get("settings", {}))
        return cls(inner, scene, settings)


def velocity_and_value(policy: Policy, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Velocities (B, d) and V (B,) of ``policy`` at x (B, d), in one call where the policy
    defines ``velocity_and_value(x)`` (an optional method of the policy contract), else two."""
    both = getattr(policy, "velocity_and_value", None)
    if both is not None:
        v, value = both(x)
        return v, value
    return policy._velocity(x), policy._value(x)


def avoid(policy: Policy, scene: Scene, **settings: Any) -> ModulatedPolicy:
    """``policy`` modulated around the obstacles of ``scene``; keyword settings are the fields
    of :class:`ModulationSettings`."""
    return ModulatedPolicy(policy, scene, **settings)


__all__ = [
    "ModulatedPolicy",
    "ModulationSettings",
    "PlanarClearance",
    "avoid",
    "clearance_kernel",
    "inverse_gamma",
    "modulate",
    "modulation_matrix",
    "velocity_and_value",
]
