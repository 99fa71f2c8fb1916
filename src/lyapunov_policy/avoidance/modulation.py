"""Obstacle avoidance by modulation of a policy's velocity (the paper's Sections II-B, III-C).

:class:`ModulatedPolicy` (built by :func:`avoid`) wraps any :class:`~lyapunov_policy.policy.
Policy` π so that its velocity is ẋ = M(x) π(x), with M the product over obstacles of eq. 15's
matrices E D E⁻¹ (:mod:`~lyapunov_policy.avoidance.matrix`). The defaults are the stuck-free
variant — reference basis with shared and wall-standing reference points
(:mod:`~lyapunov_policy.avoidance.reference`), the escape, the step bound at obstacles and
workspace faces (:mod:`~lyapunov_policy.avoidance.step_bound`), ``influence="auto"`` —
and :data:`PAPER` gives the paper's form (:mod:`~lyapunov_policy.avoidance.settings`). The
derivations, guarantees and measurements are in ``docs/modulation.md``.

Distances come from the scene's fastest exact clearance kernel (``scene.fast_clearance``:
:class:`~lyapunov_policy.scene.clearance.PlanarClearance` in 2D,
:class:`~lyapunov_policy.scene.clearance.TranslationalClearance` in 3D); both treat the robot
as translating without rotation. In 2D a single position runs through the plain-float twin
:class:`~lyapunov_policy.avoidance.single.SingleModulation`.

This module is the stage's entry point: it also re-exports the public names of the modules
above, so ``from lyapunov_policy.avoidance.modulation import ...`` keeps working.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lyapunov_policy.avoidance.matrix import (
    RHO_EPS,
    inverse_gamma,
    modulate,
    modulation_matrix,
)
from lyapunov_policy.avoidance.moving import MovingObstacles
from lyapunov_policy.avoidance.reference import reference_points
from lyapunov_policy.avoidance.settings import (
    AUTO_INFLUENCE,
    BASES,
    PAPER,
    REFERENCES,
    ModulationSettings,
)
from lyapunov_policy.avoidance.single import ObstacleMotion, SingleModulation, velocity_moving
from lyapunov_policy.avoidance.step_bound import STEP_FLOOR, StepBound, bound_step, step_faces
from lyapunov_policy.errors import (
    ExportError,
    GeometryError,
    ModelFileError,
    SceneError,
    SettingsError,
)
from lyapunov_policy.limits import MAX_SCENE_FILE_BYTES
from lyapunov_policy.policy import Policy, policy_class
from lyapunov_policy.scene.clearance import PlanarClearance
from lyapunov_policy.scene.motion import ObstacleStates
from lyapunov_policy.scene.scene import Scene, parse_scene
from lyapunov_policy.settings import build_settings, settings_dict, settings_from_dict

FloatArray = NDArray[np.float64]
DistanceFn = Callable[[FloatArray], tuple[FloatArray, FloatArray]]


def clearance_kernel(scene: Scene) -> DistanceFn:
    """The fastest exact batched distance function of ``scene``: ``scene.fast_clearance`` (built
    once per scene), or ``scene.distances`` (empty arrays) when the scene has no obstacles.

    ``f(x (B, d)) -> (sd (B, n_obs) m, normals (B, n_obs, d))``, normals from the obstacle to
    the robot.
    """
    kernel = scene.fast_clearance
    return kernel if kernel is not None else scene.distances


def _influence(settings: ModulationSettings, scene: Scene) -> float | None:
    """``settings.influence`` in m with "auto" resolved (None: eq. 15 alone)."""
    inf = settings.influence
    if inf == "auto":
        inf = AUTO_INFLUENCE * scene.scale
    assert not isinstance(inf, str)
    return None if inf is None or math.isinf(inf) else float(inf)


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
        self.trained_on = policy.trained_on
        self._distances = clearance_kernel(scene)
        self._references = reference_points(scene, self.settings.references)  # (J, d)
        self._velocity_limit = np.asarray(scene.velocity_limit, dtype=np.float64)
        self._dt = float(scene.evaluation.dt if self.settings.dt is None else self.settings.dt)
        self._influence = _influence(self.settings, scene)
        self._lower = np.asarray(scene.lower, dtype=np.float64)
        self._upper = np.asarray(scene.upper, dtype=np.float64)
        kernel = self._distances
        self._single = (
            SingleModulation(
                self.settings,
                kernel,
                self._references,
                self._influence,
                self._lower,
                self._upper,
                self._velocity_limit,
                self._dt,
            )
            if isinstance(kernel, PlanarClearance)
            else None
        )
        self._moving: MovingObstacles | None = None  # set once an obstacle leaves its home
        if scene.moving:
            self.set_states(scene.obstacle_states(0.0))

    # -- moving obstacles (docs/modulation.md#moving-obstacles) --------------------------------
    def set_states(self, states: ObstacleStates) -> None:
        if self._moving is None:
            self._moving = MovingObstacles(self.scene, self._references)
        self._moving.apply(states)
        self._distances = self._moving.kernel
        self._references = self._moving.references
        self._twin: tuple[SingleModulation, ObstacleMotion] | None = None  # built on demand

    def set_time(self, t: float) -> None:
        """Put every obstacle at its pose and velocity at time ``t`` (s) of the scene's motions
        (static obstacles at home); rollouts in a moving scene call it before each step."""
        if self.scene.obstacles:
            self.set_states(self.scene.obstacle_states(t))

    def update(
        self,
        poses: Mapping[str, ArrayLike] | ArrayLike | None = None,
        velocities: Mapping[str, ArrayLike] | ArrayLike | None = None,
        time: float | None = None,
    ) -> None:
        """Obstacle poses and velocities from perception, by name (a dict) or for every
        obstacle in scene order (an array (J, 3) in 2D, (J, 6) in 3D): 2D pose
        ``[x, y, θ]`` of the obstacle's pivot (the centroid of its home vertices; home is
        ``[pivot, 0]``), velocity ``[v_x, v_y, ω]``; 3D ``[x, y, z, roll, pitch, yaw]`` and
        ``[v, ω]`` (world axes). An obstacle not named keeps its pose and velocity. Nothing
        heavy is rebuilt where the clearance kernel can move its obstacles
        (``set_displacements``). A bad update (an unknown name, a wrong shape, NaN) raises
        :class:`~lyapunov_policy.errors.GeometryError` naming the obstacle and changes
        nothing: the policy keeps its last valid state."""
        if not self.scene.obstacles:
            raise GeometryError(f"update: scene {self.scene.name!r} has no obstacles")
        if self._moving is None:
            self._moving = MovingObstacles(self.scene, self._references)
        self.set_states(self._moving.parse_update(poses, velocities, time))

    @property
    def obstacle_states(self) -> ObstacleStates:
        """The obstacles' current poses and velocities (home and at rest until moved)."""
        if self._moving is None:
            return self.scene.obstacle_states(0.0)
        return self._moving.states

    def require_static(self, what: str) -> None:
        """Refuse (:class:`~lyapunov_policy.errors.ExportError` naming ``what``) when the
        obstacles move: the scene has motions, or :meth:`update` / :meth:`set_time` moved
        them. For code that bakes the scene-file geometry in (the compiled control step, the
        runtime bundle): those know static obstacles only."""
        if self.scene.moving or self._moving is not None:
            names = [o.name for o in self.scene.obstacles if o.motion is not None]
            which = f"obstacles {', '.join(names)} move" if names else "obstacles were moved"
            raise ExportError(
                f"{what}: the policy is modulated around scene {self.scene.name!r}, whose "
                f"{which}; {what} knows static obstacles only. Run the ModulatedPolicy itself "
                "(with update() from perception) for moving obstacles"
            )

    @property
    def kernel_path(self) -> str:
        """How the geometry follows moved obstacles: ``"static"`` (never moved),
        ``"set_displacements"`` (the kernel moves its obstacles) or ``"rebuild"`` (a new
        kernel from the moved hulls: the fallback)."""
        return "static" if self._moving is None else self._moving.path

    # -- kernels --------------------------------------------------------------------------
    @property
    def nominal(self) -> Policy:
        """The wrapped policy without modulation (unwrapped all the way down)."""
        return self.policy.nominal

    def batch_velocity(self, x: FloatArray) -> FloatArray:
        if len(x) == 1 and self._single is not None:
            return self._velocity_one(x) if self._moving is None else self._velocity_moved(x)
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
        ``batch_velocity_and_value`` (a network's gradient pass yields V for free)."""
        u, value = self.policy.batch_velocity_and_value(x)
        v, sd = self._modulated(x, u)
        return v, value, sd

    def batch_velocity_and_value(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Modulated velocities (B, d) and V (B,) at positions x (B, d), unchecked."""
        v, value, _ = self.velocity_value_and_distances(x)
        return v, value

    def _modulated(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        sd, normals = self._distances(x)
        inv, directions = self._gamma_and_directions(x, sd)
        mv = self._moving
        if mv is None or mv.still:  # the static modulation, exactly
            bound = self.step_bound(x, sd, normals)
            v = modulate(
                u, sd, normals, inv, self.settings, self._velocity_limit, directions, bound
            )
            return v, sd
        ov = mv.velocities(x, sd, normals)  # (B, J, d) m/s at the nearest points
        speeds = np.einsum("bjd,bjd->bj", normals, ov)  # (B, J) approach speed along −n
        bound = step_faces(
            x, sd, normals, self.settings, self._lower, self._upper, self._dt, speeds
        )
        v = modulate(
            u, sd, normals, inv, self.settings, self._velocity_limit, directions, bound, ov
        )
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
        """The faces the step bound acts on at x (B, d) with distances sd (B, n_obs) and normals
        (B, n_obs, d) (None: neither ``step_bound`` nor ``limits`` is on); see
        :func:`~lyapunov_policy.avoidance.step_bound.step_faces`."""
        return step_faces(x, sd, normals, self.settings, self._lower, self._upper, self._dt)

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
        return inv, diff / np.maximum(rho, RHO_EPS)[..., None]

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
        """The modulated velocity (1, 2) at one 2D position x (1, 2), through the plain-float
        twin :class:`~lyapunov_policy.avoidance.single.SingleModulation` (B = 1 control loops,
        where NumPy's per-call overhead would dominate)."""
        assert self._single is not None
        u0, u1 = self.policy.batch_velocity(x)[0].tolist()
        v0, v1 = self._single.velocity(float(x[0, 0]), float(x[0, 1]), u0, u1)
        return np.array([[v0, v1]])

    def _velocity_moved(self, x: FloatArray) -> FloatArray:
        """:meth:`_velocity_one` with the obstacles moved: the plain-float twin of the
        modulation relative to moving obstacles (:func:`~lyapunov_policy.avoidance.single.
        velocity_moving`), on the policy's own moved kernel."""
        mv = self._moving
        assert mv is not None
        if self._twin is None:
            single = SingleModulation(
                self.settings,
                mv.kernel,
                mv.references,
                self._influence,
                self._lower,
                self._upper,
                self._velocity_limit,
                self._dt,
            )
            self._twin = (single, mv.twin())
        single, motion = self._twin
        u0, u1 = self.policy.batch_velocity(x)[0].tolist()
        x0, x1 = float(x[0, 0]), float(x[0, 1])
        if mv.still:
            v0, v1 = single.velocity(x0, x1, u0, u1)
        else:
            v0, v1 = velocity_moving(single, motion, x0, x1, u0, u1)
        return np.array([[v0, v1]])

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
        """The wrapper of a model file: the inner policy (checked by its own class), the
        embedded scene (parsed and checked as a scene file) and the settings, each error a
        :class:`ModelFileError` naming the field."""
        kind = config.get("inner_kind")
        if not isinstance(kind, str):
            raise ModelFileError("config field 'inner_kind' must name a policy kind")
        try:
            inner_cls = policy_class(kind)
        except ModelFileError as exc:
            raise ModelFileError(f"the modulated policy wraps a policy of {exc}") from None
        inner_config = config.get("inner_config")
        if not isinstance(inner_config, dict):
            raise ModelFileError("config field 'inner_config' must be a table")
        inner_tensors = {
            k[len("inner.") :]: v for k, v in tensors.items() if k.startswith("inner.")
        }
        try:
            inner = inner_cls.from_state(inner_tensors, inner_config)
        except ModelFileError as exc:
            raise ModelFileError(f"inner {kind} policy: {exc}") from None
        text, where = config.get("scene"), config.get("scene_path") or "<model file>"
        if not isinstance(text, str) or not text or not isinstance(where, str):
            raise ModelFileError(
                "the modulated policy file carries no scene (config field 'scene')"
            )
        if len(text) > MAX_SCENE_FILE_BYTES:
            raise ModelFileError(
                f"config field 'scene': {len(text)} characters, the limit is {MAX_SCENE_FILE_BYTES}"
            )
        try:
            scene = parse_scene(text, where=where)
        except (SceneError, GeometryError) as exc:
            raise ModelFileError(f"config field 'scene' (the embedded scene): {exc}") from None
        raw = config.get("settings", {})
        try:
            if not isinstance(raw, dict):
                raise SettingsError("must be a table")
            settings = settings_from_dict(ModulationSettings, raw)
        except SettingsError as exc:
            raise ModelFileError(f"config field 'settings': {exc}") from None
        try:
            return cls(inner, scene, settings)
        except GeometryError as exc:
            raise ModelFileError(f"config field 'scene' (the embedded scene): {exc}") from None


def avoid(policy: Policy, scene: Scene, **settings: Any) -> ModulatedPolicy:
    """``policy`` modulated around the obstacles of ``scene``; keyword settings are the fields
    of :class:`ModulationSettings`."""
    return ModulatedPolicy(policy, scene, **settings)


__all__ = [
    "BASES",
    "PAPER",
    "REFERENCES",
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
