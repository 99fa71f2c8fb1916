"""Obstacle avoidance by modulation of a policy's velocity (the paper's Sections II-B, III-C).

The modulated velocity is ẋ = M(x) π(x) with, for one obstacle,

    M = E D E⁻¹,  E = [r, e₁, …, e_{d−1}],  D = diag(λ_r, λ_e, …, λ_e),
    λ_r = 1 − 1/Γ,  λ_e = 1 + 1/Γ,
    Γ = ‖A_ref − B_ref‖ / (‖A_ref − B_ref‖ − sd(A, B))                        (eq. 15)

where A is the robot (reference: its frame origin, i.e. the position x), B the obstacle
(reference point B_ref, see :func:`reference_points`), sd their signed distance and n the unit
normal between the closest points, from the obstacle to the robot. With r = n (the paper's
``basis="normal"``) E is orthonormal, E⁻¹ = Eᵀ and M = λ_e I + (λ_r − λ_e) n nᵀ, which needs no
tangent basis at all. With ρ = ‖A_ref − B_ref‖, 1/Γ = 1 − sd/ρ, so λ_r = sd/ρ: the normal speed
falls linearly to 0 at contact and changes sign inside. ``basis="reference"`` takes
r = (x − B_ref)/ρ with E's other columns still tangent to the surface (Huber et al. 2019):
M = λ_e I + (λ_r − λ_e) r nᵀ/(nᵀr), still n·(M u) = λ_r n·u, but a flat face's stable
stagnation point (π straight into it) becomes a saddle. ``influence`` fades 1/Γ out smoothly.

Several obstacles (the paper leaves this open; see ``docs/modulation.md``): the per-obstacle
matrices are multiplied in the order of decreasing distance, the nearest obstacle applied last,
so the obstacle the robot touches always gets an exact zero normal speed. The *tail effect* is
removed as in Khansari-Zadeh & Billard (2012): M_j = I wherever n_j·u ≥ 0.

The defaults are the **stuck-free variant** (issue 10; :data:`PAPER` gives the paper's form):

* reference basis, with reference points shared by overlapping hulls and moved onto the
  workspace border for obstacles standing on it (:func:`reference_points`);
* *escape*: where a factor would leave the robot with (almost) no tangential speed — π pointing
  straight into a face, the paper's stuck configuration — it keeps ``escape_speed`` times the
  normal speed it removed, along π's tangential part (deterministic tie-break: the first
  tangent vector; in 2D counter-clockwise); inside an obstacle the robot gets an outward speed
  of at least ``escape_speed``·‖π‖ (:func:`_escape`, :func:`_leave`);
* *step bound*: n_k·ẋ ≥ −κ (e_k − floor)/dt for every obstacle and every face of the
  workspace box (e_k: distance above the margin), enforced on the normal components only
  (:func:`bound_step`). The signed distance of a convex set is convex, so an Euler step of any
  length h ≤ dt keeps e_k ≥ min(e_k(x), floor) at every point along it: no step crosses into an
  obstacle or out of the workspace (``docs/modulation.md`` states the assumptions);
* ``influence="auto"``: the modulation fades out over 10% of the scene's size.

Distances come from an exact, vectorised point-to-polygon kernel in 2D (:class:`PlanarClearance`)
and from :class:`~lyapunov_policy.scene.geometry.TranslationalClearance` in 3D; both treat the robot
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

from lyapunov_policy.errors import GeometryError, ModelFileError
from lyapunov_policy.policy import Policy, policy_class
from lyapunov_policy.scene.scene import Scene, parse_scene
from lyapunov_policy.settings import build_settings, settings_dict, settings_from_dict

FloatArray = NDArray[np.float64]

#: Below this, a reference distance ρ counts as zero (the references coincide), m.
_RHO_EPS = 1e-12
#: ``basis="reference"`` falls back to the normal where n·r is below this (deep inside only:
#: outside, n·r >= (sd + depth of x_ref in the obstacle) / ρ > 0).
_MIN_ALIGNMENT = 1e-2
#: Choices of the first basis vector of E (see :class:`ModulationSettings`).
BASES = ("normal", "reference")
#: ``influence="auto"``: the modulation fades out over this share of the scene's size.
AUTO_INFLUENCE = 0.1
#: Choices of the obstacles' reference points (see :func:`reference_points`).
REFERENCES = ("auto", "centroid")
#: The step bound keeps every distance at least this far above the margin, m: it absorbs the
#: rounding of x + dt·ẋ (~1e-16 m a step), which would otherwise let a robot sliding along a
#: face with sd → margin read sd = margin − 1e-17.
STEP_FLOOR = 1e-9
#: Rounding slack of the step bound's final check, relative to the speed (m/s per m/s).
_BOUND_SLACK = 1e-12
#: Sweeps of cyclic projection in :func:`bound_step` before its final (always feasible) scaling.
_BOUND_SWEEPS = 3
#: Below this share of the speed a tangential velocity has no usable direction (escape).
_TINY = 1e-9


@dataclass(frozen=True)
class ModulationSettings:
    """How :class:`ModulatedPolicy` turns π(x) into M(x) π(x).

    The defaults are the stuck-free variant (``docs/modulation.md``); :data:`PAPER` holds the
    overrides that give the paper's modulation as this library first implemented it
    (``avoid(policy, scene, **PAPER)`` or ``ModulationSettings.paper()``).
    """

    margin: float = 0.0  # m; obstacles are grown by this much: Γ = 1 (contact) at sd = margin
    basis: str = "reference"  # E's first vector: "reference" (x − x_ref) or "normal" (the paper)
    # m; fade 1/Γ to 0 at sd − margin = influence; "auto": 10% of the scene's size; math.inf
    # (or None): never, eq. 15 alone
    influence: float | str | None = "auto"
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
    references: str = "auto"  # obstacles' reference points: "auto" (shared, on walls), "centroid"

    def __post_init__(self) -> None:
        if self.basis not in BASES:
            raise GeometryError(
                f"modulation basis must be one of {', '.join(BASES)}, got {self.basis!r}"
            )
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise GeometryError(
                f"modulation margin must be a finite number >= 0, got {self.margin}"
            )
        if isinstance(self.influence, str):
            if self.influence != "auto":
                raise GeometryError(
                    f"influence must be a distance in m, 'auto' or None, got {self.influence!r}"
                )
        elif self.influence is not None and not (self.influence > 0):
            raise GeometryError(f"influence must be a distance > 0, got {self.influence}")
        if not (math.isfinite(self.max_inverse_gamma) and self.max_inverse_gamma >= 1.0):
            raise GeometryError(
                f"max_inverse_gamma must be a finite number >= 1, got {self.max_inverse_gamma}"
            )
        if not (math.isfinite(self.escape_speed) and self.escape_speed > 0):
            raise GeometryError(
                f"escape_speed must be a finite number > 0, got {self.escape_speed}"
            )
        if not (math.isfinite(self.kappa) and 0 < self.kappa <= 1):
            raise GeometryError(f"kappa must be in (0, 1], got {self.kappa}")
        if self.references not in REFERENCES:
            raise GeometryError(
                f"modulation references must be one of {', '.join(REFERENCES)}, "
                f"got {self.references!r}"
            )
        if self.dt is not None and not (math.isfinite(self.dt) and self.dt > 0):
            raise GeometryError(f"the step bound's dt must be a time > 0 in s, got {self.dt}")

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


# --------------------------------------------------------------------------------------------
# Distances
# --------------------------------------------------------------------------------------------


class PlanarClearance:
    """Exact batched signed distance of a translating 2D robot to convex obstacles.

    Same result as :class:`~lyapunov_policy.scene.geometry.TranslationalClearance` (the point x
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


def reference_points(scene: Scene, rule: str = "auto") -> FloatArray:
    """(J, d) reference points of the obstacles of ``scene`` for eq. 15 and the basis, m.

    ``"centroid"``: each hull's own reference (:attr:`ConvexHull.world_reference`, the centroid
    of its vertices unless the scene gives one). ``"auto"`` moves the centroids — never a
    reference the scene gives explicitly — as Huber, Billard & Slotine (2019) do for obstacles
    that intersect or stand on a wall, where the radial direction of a centroid leads into
    a dead end:

    1. hulls whose C-space obstacles
    (:class:`~lyapunov_policy.scene.geometry.TranslationalClearance`
       Minkowski differences) overlap form a cluster; if the whole cluster has a common
       interior, every hull of it takes the point deepest inside all of them (Chebyshev
       centre, a small LP), so the union is star-shaped about one point;
    2. a hull or cluster whose C-space obstacle reaches a face of the workspace box moves its
       reference towards that face (onto the face, or as far as it stays inside every hull of
       the cluster), so that "around the obstacle" means round its free end. An axis whose
       two faces are both reached (a wall across the workspace) is left alone.
    """
    hulls = scene.obstacle_hulls
    refs = np.array([h.world_reference for h in hulls], dtype=np.float64).reshape(
        -1, scene.dimension
    )
    if rule == "centroid" or not hulls:
        return refs
    if rule not in REFERENCES:
        raise GeometryError(f"reference rule must be one of {', '.join(REFERENCES)}, got {rule!r}")
    clearance = scene.clearance
    assert clearance is not None
    polys = [(c.facet_normals, c.facet_offsets) for c in clearance.minkowski]
    explicit = [not np.allclose(h.reference, h.vertices.mean(axis=0)) for h in hulls]
    tol = 1e-9 * scene.scale
    n_obs, d = len(hulls), scene.dimension
    parent = list(range(n_obs))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(n_obs):
        for j in range(i + 1, n_obs):
            depth, _ = _chebyshev([polys[i], polys[j]], d)
            if depth > tol:
                parent[root(j)] = root(i)
    clusters: dict[int, list[int]] = {}
    for i in range(n_obs):
        clusters.setdefault(root(i), []).append(i)
    verts = [c.vertices for c in clearance.minkowski]
    for members in clusters.values():
        group = [polys[i] for i in members]
        if len(members) > 1:
            depth, centre = _chebyshev(group, d)
            if depth <= tol:
                continue  # no common interior: keep each centroid
            start = centre
        else:
            start = refs[members[0]]
        target = start.copy()
        for k in range(d):
            low = any(verts[i][:, k].min() <= scene.lower[k] + tol for i in members)
            high = any(verts[i][:, k].max() >= scene.upper[k] - tol for i in members)
            if low and not high:
                target[k] = scene.lower[k]
            elif high and not low:
                target[k] = scene.upper[k]
        step = target - start
        reach = 1.0
        for normals, offsets in group:
            along = normals @ step  # (m,)
            room = offsets - normals @ start  # (m,) > 0 inside
            ahead = along > 0
            if ahead.any():
                reach = min(reach, float(np.min(room[ahead] / along[ahead])) * (1.0 - 1e-6))
        point = start + max(reach, 0.0) * step
        for i in members:
            if not explicit[i]:
                refs[i] = point
    return refs


def _chebyshev(polys: list[tuple[FloatArray, FloatArray]], d: int) -> tuple[float, FloatArray]:
    """(depth, centre) of the largest ball inside every polytope {N x ≤ o} of ``polys``
    (depth < 0: they have no common interior), by linear programming."""
    from scipy.optimize import linprog

    a = np.vstack([np.column_stack([nn, np.ones(len(nn))]) for nn, _ in polys])
    b = np.concatenate([o for _, o in polys])
    c = np.zeros(d + 1)
    c[-1] = -1.0  # maximise the depth t: N x + t ≤ o with unit normals
    res = linprog(c, A_ub=a, b_ub=b, bounds=[(None, None)] * d + [(None, 1e6)], method="highs")
    if res.status != 0:
        return -math.inf, np.zeros(d)
    return float(res.x[-1]), np.asarray(res.x[:d], dtype=np.float64)


DistanceFn = Callable[[FloatArray], tuple[FloatArray, FloatArray]]
_KERNELS: weakref.WeakKeyDictionary[Scene, DistanceFn] = weakref.WeakKeyDictionary()


def clearance_kernel(scene: Scene) -> DistanceFn:
    """The fastest exact batched distance function of ``scene`` (cached per scene).

    Returns ``f(x (B, d)) -> (sd (B, n_obs) m, normals (B, n_obs, d))``, normals from the
    obstacle to the robot: :class:`PlanarClearance` in 2D, the scene's
    :class:`~lyapunov_policy.scene.geometry.TranslationalClearance` in 3D, and ``scene.distances``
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
    bound: StepBound | None = None,
) -> FloatArray:
    """Modulated velocities (B, d) of nominal ``velocity`` (B, d).

    ``sd`` (B, J) signed distances in m, ``normals`` (B, J, d) unit normals n (obstacle to
    robot), ``inv_gamma`` (B, J) = 1/Γ from :func:`inverse_gamma`, ``directions`` (B, J, d)
    the unit first basis vectors r of E (None: r = n). With E = [r, tangent basis of n],

        M_j = λ_e I + (λ_r − λ_e) r nᵀ / (nᵀ r)      (= E D E⁻¹; r = n: λ_e I + (λ_r − λ_e) n nᵀ)

    so n·(M_j u) = λ_r n·u whatever r is. The matrices are applied from the farthest obstacle
    to the nearest (the loop runs over the distance rank, vectorised over the batch); with
    ``settings.escape`` each factor keeps a tangential speed of at least ``escape_speed`` times
    the normal speed it removed (:func:`_escape`). Then the guard, the step bound ``bound``
    (:func:`bound_step`; None: none) and the velocity limit act, in that order; the last two
    only scale or add outward normal components, and scaling keeps the step bound.
    """
    u = np.array(velocity, dtype=np.float64)  # (B, d), updated in place
    b, n_obs = sd.shape
    rows = np.arange(b)
    sd_m = sd - settings.margin  # (B, J): distance to the grown obstacle
    order = np.argsort(sd_m, axis=1, kind="stable")  # (B, J), nearest first
    lam_r_all = 1.0 - inv_gamma  # (B, J)
    lam_e_all = 1.0 + inv_gamma
    nominal_speed = np.sqrt(np.einsum("bd,bd->b", u, u))  # (B,) ‖π(x)‖, m/s
    speed = nominal_speed.copy()  # (B,) largest speed along the chain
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
        if settings.escape:  # the rows the factor slows down towards the obstacle, outside
            outside = (~away) & (sd_m[rows, j] >= 0.0)
            removed = np.where(outside, np.minimum(1.0 - lam_r, 1.0) * -un, 0.0)  # (B,) m/s
            slowed = np.flatnonzero(removed > 0.0)
            u_in = u[slowed]  # (S, d) the velocity before the factor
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
        if settings.escape and slowed.size:
            _escape(u, u_in, n, settings.escape_speed * removed, slowed)
        if n_obs > 1:
            np.maximum(speed, np.sqrt(np.einsum("bd,bd->b", u, u)), out=speed)
    if settings.escape and n_obs:
        _leave(u, sd_m, normals, order[:, 0], settings.escape_speed * nominal_speed)
    if settings.guard and n_obs > 1:
        _guard(u, sd_m, normals, lam_r_all, speed)
    if bound is not None:
        bound_step(u, bound)
    return _limit(u, velocity_limit, settings)


def _escape(
    u: FloatArray, u_in: FloatArray, n: FloatArray, need: FloatArray, rows: NDArray[np.intp]
) -> None:
    """Top up the tangential part of u (B, d) (tangent to the plane of n (B, d)) to ``need``
    (B,) m/s, in place, in the given ``rows`` (S,); u_in (S, d) is the velocity of those rows
    before the factor.

    The direction is that of u's own tangential part, so the flow keeps its sense (with the
    reference basis it leaves the saddle of a face the way it already leans); where u has
    none (π straight into the face: the paper's stuck configuration) it is that of u_in's
    tangential part, the direction in which V decreases along the face for a gradient policy;
    where that vanishes too (π exactly along n), the first vector of the tangent basis of n
    (in 2D n rotated by +90°: counter-clockwise round the obstacle). Each choice depends on x
    only: no memory, no hysteresis, the same result for the same inputs.
    """
    w, nn, want = u[rows], n[rows], need[rows]
    wt = w - np.einsum("bd,bd->b", w, nn)[:, None] * nn  # (S, d) tangential part
    tn = np.sqrt(np.einsum("bd,bd->b", wt, wt))
    short = tn < want
    if not short.any():
        return
    idx, w, nn, want, wt, tn = rows[short], w[short], nn[short], want[short], wt[short], tn[short]
    u_in = u_in[short]
    scale = np.maximum(np.sqrt(np.einsum("bd,bd->b", w, w)), want)
    direction = wt.copy()
    flat = tn <= _TINY * scale  # no usable direction of its own
    if flat.any():
        ui = u_in[flat]
        ut = ui - np.einsum("bd,bd->b", ui, nn[flat])[:, None] * nn[flat]
        un_t = np.sqrt(np.einsum("bd,bd->b", ut, ut))
        none = un_t <= _TINY * np.sqrt(np.einsum("bd,bd->b", ui, ui))
        fixed = _tangent_basis(nn[flat])[:, :, 0]
        direction[flat] = np.where(none[:, None], fixed, ut)
    direction /= np.sqrt(np.einsum("bd,bd->b", direction, direction))[:, None]
    # keep what is there (along its own direction) and add the rest along ``direction``
    u[idx] = w - wt + np.maximum(tn, want)[:, None] * direction


def _leave(
    u: FloatArray,
    sd_m: FloatArray,
    normals: FloatArray,
    deepest: NDArray[np.intp],
    want: FloatArray,
) -> None:
    """Inside the grown obstacle the robot is deepest in (``deepest`` (B,) its index, where
    sd_m (B, J) < 0), give u (B, d) an outward normal speed of at least ``want`` (B,) m/s, in
    place: eq. 15 alone pushes out at (sd/ρ)·|n·π|, which is slow near the surface (the robot
    would creep out over ever smaller steps) and zero where π is tangent to the face."""
    rows = np.flatnonzero(sd_m[np.arange(len(u)), deepest] < 0.0)
    if rows.size == 0:
        return
    n = normals[rows, deepest[rows]]  # (R, d)
    missing = want[rows] - np.einsum("bd,bd->b", u[rows], n)
    u[rows] += np.maximum(missing, 0.0)[:, None] * n


@dataclass(frozen=True)
class StepBound:
    """The faces that :func:`bound_step` bounds: obstacles and workspace limits alike.

    ``distances`` (B, K) m above the margin (sd − margin for an obstacle, x_i − lower_i and
    upper_i − x_i for the limits), ``normals`` (B, K, d) unit normals pointing away from the
    face (towards the free side), ``bounded`` (B, K) which faces count (an obstacle the robot
    is inside does not: its modulation pushes the robot out), ``dt`` the longest step in s,
    ``kappa`` the share of the distance one step may close.
    """

    distances: FloatArray
    normals: FloatArray
    bounded: NDArray[np.bool_]
    dt: float
    kappa: float


def bound_step(u: FloatArray, bound: StepBound) -> None:
    """Enforce n_k·u ≥ −b_k, b_k = κ·max(e_k − floor, 0)/dt, on u (B, d) in place, for every
    bounded face k (e_k = ``bound.distances``, floor = :data:`STEP_FLOOR`).

    Guarantee (``docs/modulation.md``): for a convex face set (an obstacle's Minkowski
    difference, a half-space of the box), e is convex in x with gradient n, so
    e(x + h·u) ≥ e(x) + h n·u for any h; with 0 < h ≤ dt this gives e' ≥ (1 − κ)e + κ·floor
    ≥ floor when e ≥ floor and e' ≥ e when 0 < e < floor, at every point of the step (the same
    inequality holds for every fraction of h). So no step from outside a face's margin can end
    — or pass — inside it.

    Only the normal components are changed: a violated bound gets exactly its missing normal
    speed added (the projection onto that half-space of velocities), in a few cyclic sweeps,
    the tightest face last; any bound still violated after them (concave corners) is met by
    scaling u down, which keeps all the others since b ≥ 0. Tangential motion is left alone,
    so the bound stops a robot only where u points into the corner of two bounded faces.
    """
    e, nrm, on = bound.distances, bound.normals, bound.bounded
    b = bound.kappa * np.maximum(e - STEP_FLOOR, 0.0) / bound.dt  # (B, K) m/s
    un = np.einsum("bkd,bd->bk", nrm, u)  # (B, K)
    rows = np.flatnonzero(np.any(on & (un < -b), axis=1))
    if rows.size == 0:
        return
    v, nn, bb, act = u[rows], nrm[rows], b[rows], on[rows]
    r = np.arange(len(rows))
    order = np.argsort(np.where(act, -bb, np.inf), axis=1, kind="stable")  # tightest last
    k_faces = e.shape[1]
    for _ in range(_BOUND_SWEEPS):
        for rank in range(k_faces):
            k = order[:, rank]
            n = nn[r, k]  # (R, d)
            missing = -bb[r, k] - np.einsum("bd,bd->b", v, n)
            v += np.where(act[r, k] & (missing > 0.0), missing, 0.0)[:, None] * n
    un = np.einsum("bkd,bd->bk", nn, v)
    slack = _BOUND_SLACK * np.sqrt(np.einsum("bd,bd->b", v, v))[:, None]
    bad = act & (un < -bb - slack)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(bad, bb / -un, np.inf)
    v *= np.minimum(ratio.min(axis=1), 1.0)[:, None]
    u[rows] = v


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
        self._references = reference_points(scene, self.settings.references)  # (J, d)
        self._velocity_limit = np.asarray(scene.velocity_limit, dtype=np.float64)
        planar = self._distances if isinstance(self._distances, PlanarClearance) else None
        self._planar = planar
        self._ref_xl = self._references[:, 0].tolist()
        self._ref_yl = self._references[:, 1].tolist()
        self._vlim = [float(v) for v in self._velocity_limit]
        self._dt = float(scene.evaluation.dt if self.settings.dt is None else self.settings.dt)
        inf = self.settings.influence
        if inf == "auto":
            inf = AUTO_INFLUENCE * scene.scale
        assert not isinstance(inf, str)
        self._influence: float | None = None if inf is None or math.isinf(inf) else float(inf)
        d = scene.dimension
        self._lower = np.asarray(scene.lower, dtype=np.float64)
        self._upper = np.asarray(scene.upper, dtype=np.float64)
        self._limit_normals = np.concatenate([np.eye(d), -np.eye(d)])  # (2d, d) into the box
        self._lower_l, self._upper_l = self._lower.tolist(), self._upper.tolist()

    # -- kernels --------------------------------------------------------------------------
    @property
    def nominal(self) -> Policy:
        """The wrapped policy without modulation (unwrapped all the way down)."""
        return self.policy.nominal

    def batch_velocity(self, x: FloatArray) -> FloatArray:
        if len(x) == 1 and self._planar is not None:
            return self._velocity_one(x)
        return self.velocity_and_distances(x)[0]

    def batch_value(self, x: FloatArray) -> FloatArray:
        return self.policy.batch_value(x)

    def velocity_and_distances(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Modulated velocities (B, d) and the signed distances (B, n_obs) they used, at x (B, d).

        Rollouts use the distances for their collision bookkeeping, so each step queries the
        geometry once.
        """
        u = self.policy.batch_velocity(x)
        return self._modulated(x, u)

    def velocity_value_and_distances(
        self, x: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Modulated velocities (B, d), V (B,) and signed distances (B, n_obs) at x (B, d); V and
        the nominal velocity come from one call when the inner policy offers
        ``velocity_and_value`` (a network's gradient pass yields V for free)."""
        u, value = self.policy.velocity_and_value(x)
        v, sd = self._modulated(x, u)
        return v, value, sd

    def velocity_and_value(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Modulated velocities (B, d) and V (B,) at positions x (B, d)."""
        v, value, _ = self.velocity_value_and_distances(x)
        return v, value

    def _modulated(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        sd, normals = self._distances(x)
        inv, directions = self._gamma_and_directions(x, sd)
        bound = self.step_bound(x, sd, normals)
        v = modulate(u, sd, normals, inv, self.settings, self._velocity_limit, directions, bound)
        return v, sd

    def modulate(self, x: ArrayLike, velocity: ArrayLike) -> FloatArray:
        """Any nominal velocities (B, d) at positions x (B, d), modulated as the policy's own."""
        xa = np.atleast_2d(np.asarray(x, dtype=np.float64))
        u = np.atleast_2d(np.asarray(velocity, dtype=np.float64))
        if u.shape != xa.shape:
            raise ValueError(f"positions {xa.shape} and velocities {u.shape} differ in shape")
        return self._modulated(xa, u)[0]

    @property
    def influence(self) -> float | None:
        """The influence distance in m (``settings.influence`` with "auto" resolved; None:
        eq. 15 alone)."""
        return self._influence

    @property
    def dt(self) -> float:
        """The longest Euler step (s) the step bound holds for (``settings.dt`` or the scene's)."""
        return self._dt

    def step_bound(self, x: FloatArray, sd: FloatArray, normals: FloatArray) -> StepBound | None:
        """The faces the step bound acts on at x (B, d) (None: neither ``step_bound`` nor
        ``limits`` is on): the obstacles (distances sd − margin, bounded while outside) and
        the 2d faces of the workspace box (always bounded, so a run outside cannot go on)."""
        s = self.settings
        dist, nrm, on = [], [], []
        if s.step_bound and sd.shape[1]:
            e = sd - s.margin
            dist.append(e)
            nrm.append(normals)
            on.append(e >= 0.0)
        if s.limits:
            e = np.concatenate([x - self._lower, self._upper - x], axis=1)  # (B, 2d)
            dist.append(e)
            nrm.append(np.broadcast_to(self._limit_normals, (len(x), *self._limit_normals.shape)))
            on.append(np.ones(e.shape, dtype=bool))
        if not dist:
            return None
        return StepBound(
            np.concatenate(dist, axis=1),
            np.concatenate(nrm, axis=1),
            np.concatenate(on, axis=1),
            self._dt,
            s.kappa,
        )

    def inverse_gamma(self, x: FloatArray, sd: FloatArray) -> FloatArray:
        """1/Γ (B, n_obs) at positions x (B, d) with signed distances sd (B, n_obs) (eq. 15)."""
        return self._gamma_and_directions(x, sd)[0]

    def _gamma_and_directions(
        self, x: FloatArray, sd: FloatArray
    ) -> tuple[FloatArray, FloatArray | None]:
        """1/Γ (B, J) and, for ``basis="reference"``, the unit vectors (x − x_ref)/ρ (B, J, d)."""
        if sd.shape[1] == 0:
            return np.zeros(sd.shape), None
        diff = x[:, None, :] - self._references[None]  # (B, J, d) robot ref − obstacle ref
        rho = np.sqrt(np.einsum("bjd,bjd->bj", diff, diff))  # (B, J) m
        s = self.settings
        inv = inverse_gamma(sd, rho, s.margin, s.max_inverse_gamma, self.influence)
        if s.basis == "normal":
            return inv, None
        return inv, diff / np.maximum(rho, _RHO_EPS)[..., None]

    def matrix(self, x: ArrayLike) -> FloatArray:
        """M(x) (B, d, d) at positions x (B, d) without tail removal, escape, guard, step bound
        or velocity limit."""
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
        u0, u1 = self.policy.batch_velocity(x)[0].tolist()
        x0, x1 = float(x[0, 0]), float(x[0, 1])
        contacts = self._planar.single(x0, x1)
        margin, cap, influence = s.margin, s.max_inverse_gamma, self.influence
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
        speed = nominal = math.hypot(u0, u1)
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
            i0, i1 = u0, u1
            u0, u1 = lam_e * u0 + c * rx, lam_e * u1 + c * ry
            if s.escape and sdm[j] >= 0.0:
                need = s.escape_speed * min(g, 1.0) * -un
                if need > 0.0:
                    u0, u1 = _escape_one(u0, u1, i0, i1, nx, ny, need)
            speed = max(speed, math.hypot(u0, u1))
        if s.escape and order and sdm[order[0]] < 0.0:
            k = order[0]
            missing = s.escape_speed * nominal - (u0 * nx_l[k] + u1 * ny_l[k])
            if missing > 0.0:
                u0, u1 = u0 + missing * nx_l[k], u1 + missing * ny_l[k]
        if s.guard and len(order) > 1:
            scale = 1.0
            for j in range(len(sdm)):
                if sdm[j] >= 0.0:
                    un = u0 * nx_l[j] + u1 * ny_l[j]
                    allowed = (1.0 - inv[j]) * speed
                    if un < -allowed:
                        scale = min(scale, allowed / -un)
            u0, u1 = u0 * scale, u1 * scale
        faces: list[tuple[float, float, float, bool]] = []  # (e, n_x, n_y, bounded)
        if s.step_bound:
            faces += [(e, nx, ny, e >= 0.0) for e, nx, ny in zip(sdm, nx_l, ny_l, strict=True)]
        if s.limits:
            (lo0, lo1), (up0, up1) = self._lower_l, self._upper_l
            faces += [
                (x0 - lo0, 1.0, 0.0, True),
                (x1 - lo1, 0.0, 1.0, True),
                (up0 - x0, -1.0, 0.0, True),
                (up1 - x1, 0.0, -1.0, True),
            ]
        if faces:
            u0, u1 = _bound_one(u0, u1, faces, s.kappa, self._dt)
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
        try:
            inner_cls = policy_class(kind)
        except ModelFileError as exc:
            raise ModelFileError(f"the modulated policy wraps a policy of {exc}") from None
        inner_tensors = {
            k[len("inner.") :]: v for k, v in tensors.items() if k.startswith("inner.")
        }
        inner = inner_cls.from_state(inner_tensors, config["inner_config"])
        if not config.get("scene"):
            raise ModelFileError("the modulated policy file carries no scene")
        scene = parse_scene(config["scene"], where=config.get("scene_path") or "<model file>")
        settings = settings_from_dict(ModulationSettings, config.get("settings", {}))
        return cls(inner, scene, settings)


def _escape_one(
    u0: float, u1: float, i0: float, i1: float, nx: float, ny: float, need: float
) -> tuple[float, float]:
    """:func:`_escape` for one 2D velocity (u0, u1), input (i0, i1), normal (nx, ny)."""
    wn = u0 * nx + u1 * ny
    t0, t1 = u0 - wn * nx, u1 - wn * ny
    tn = math.hypot(t0, t1)
    if tn >= need:
        return u0, u1
    if tn <= _TINY * max(math.hypot(u0, u1), need):
        inn = i0 * nx + i1 * ny
        t0, t1 = i0 - inn * nx, i1 - inn * ny
        if math.hypot(t0, t1) <= _TINY * math.hypot(i0, i1):
            t0, t1 = -ny, nx
    norm = math.hypot(t0, t1)
    keep = max(tn, need)
    return u0 - (u0 - wn * nx) + keep * t0 / norm, u1 - (u1 - wn * ny) + keep * t1 / norm


def _bound_one(
    u0: float, u1: float, faces: list[tuple[float, float, float, bool]], kappa: float, dt: float
) -> tuple[float, float]:
    """:func:`bound_step` for one 2D velocity; ``faces`` as (e, n_x, n_y, bounded)."""
    b = [kappa * max(e - STEP_FLOOR, 0.0) / dt for e, _, _, _ in faces]
    if not any(
        on and u0 * nx + u1 * ny < -bk for (_, nx, ny, on), bk in zip(faces, b, strict=True)
    ):
        return u0, u1
    order = sorted(range(len(faces)), key=lambda k: -b[k] if faces[k][3] else math.inf)
    for _ in range(_BOUND_SWEEPS):
        for k in order:
            _, nx, ny, on = faces[k]
            missing = -b[k] - (u0 * nx + u1 * ny)
            if on and missing > 0.0:
                u0, u1 = u0 + missing * nx, u1 + missing * ny
    slack = _BOUND_SLACK * math.hypot(u0, u1)
    scale = 1.0
    for (_, nx, ny, on), bk in zip(faces, b, strict=True):
        un = u0 * nx + u1 * ny
        if on and un < -bk - slack:
            scale = min(scale, bk / -un)
    return u0 * scale, u1 * scale


def avoid(policy: Policy, scene: Scene, **settings: Any) -> ModulatedPolicy:
    """``policy`` modulated around the obstacles of ``scene``; keyword settings are the fields
    of :class:`ModulationSettings`."""
    return ModulatedPolicy(policy, scene, **settings)


__all__ = [
    "PAPER",
    "STEP_FLOOR",
    "ModulatedPolicy",
    "ModulationSettings",
    "PlanarClearance",
    "StepBound",
    "avoid",
    "bound_step",
    "clearance_kernel",
    "inverse_gamma",
    "modulate",
    "modulation_matrix",
    "reference_points",
]
