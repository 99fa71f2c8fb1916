"""Obstacle modulation: exact distances, the contact / penetration / far-field guarantees of
M(x) (paper eq. 15), the multi-obstacle combination, and the policy contract."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull as QHull

from lyapunov_policy.avoidance.modulation import (
    PAPER,
    STEP_FLOOR,
    ModulatedPolicy,
    ModulationSettings,
    PlanarClearance,
    StepBound,
    avoid,
    bound_step,
    clearance_kernel,
    modulation_matrix,
    reference_points,
)
from lyapunov_policy.avoidance.single import SingleModulation
from lyapunov_policy.errors import GeometryError, SceneError, SettingsError
from lyapunov_policy.evaluation.rollout import rollout
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile, load_policy
from lyapunov_policy.scene.geometry import TranslationalClearance
from lyapunov_policy.scene.scene import Scene, load_scene, parse_scene
from tests.scenes import block_scene

BASES = ("normal", "reference")
#: The modulation matrix M(x) of eq. 15 alone (either basis): no escape, no step bound, no
#: limits, centroid references, no influence fade.
MATRIX_ONLY = {
    "escape": False,
    "step_bound": False,
    "limits": False,
    "references": "centroid",
    "influence": math.inf,
}
ROBOT_2D = "[robot]\nvertices = [[-0.03,-0.03],[0.03,-0.03],[0.03,0.03],[-0.03,0.03]]"
ROBOT_3D = "[robot]\nbox = { center = [0, 0, 0], size = [0.06, 0.06, 0.06] }"


def scene_text(goal, obstacles, dim=2, lower=0.0, upper=1.0, robot=None) -> str:
    """TOML text of a scene with polygon/polyhedron obstacles given by vertex arrays."""
    vec = ", ".join
    lines = [
        'name = "test"',
        f"dimension = {dim}",
        f"goal = [{vec(map(str, goal))}]",
        f"lower = [{vec([str(lower)] * dim)}]",
        f"upper = [{vec([str(upper)] * dim)}]",
        "velocity_limit = 0.5",
        "safety_distance = 0.01",
        robot or (ROBOT_2D if dim == 2 else ROBOT_3D),
    ]
    for j, v in enumerate(obstacles):
        pts = ", ".join(f"[{vec(map(str, p))}]" for p in np.asarray(v))
        lines.append(f'[[obstacles]]\nname = "o{j}"\nvertices = [{pts}]')
    return "\n".join(lines)


def random_scene(rng: np.random.Generator, n_obs: int, dim: int = 2) -> Scene:
    """Random convex obstacles (they may overlap: concave unions) and a free goal."""
    for _ in range(200):
        obstacles = []
        for _ in range(n_obs):
            c = rng.uniform(0.15, 0.85, dim)
            pts = c + rng.uniform(0.05, 0.2) * rng.uniform(-1, 1, (12, dim)) * rng.uniform(
                0.3, 1.0, dim
            )
            obstacles.append(pts[QHull(pts).vertices])
        try:
            return parse_scene(scene_text(rng.uniform(0.1, 0.9, dim), obstacles, dim))
        except SceneError:
            continue  # goal inside an obstacle: draw again
    raise AssertionError("could not draw a scene with a free goal")


def attractor(scene: Scene) -> AttractorPolicy:
    return AttractorPolicy(scene.goal, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))


def box_scene(dim: int = 2) -> Scene:
    """One box obstacle [0.4, 0.6]^d, goal at the far corner."""
    corners = np.array(np.meshgrid(*[[0.4, 0.6]] * dim, indexing="ij")).reshape(dim, -1).T
    return parse_scene(scene_text([0.9] * dim, [corners], dim))


def boundary_points(scene: Scene, j: int, per_edge: int = 7) -> np.ndarray:
    """Robot positions in contact (sd = 0) with obstacle j: points on the C-space boundary."""
    clearance = scene.clearance
    assert clearance is not None
    c = clearance.minkowski[j]
    seg = c.vertices[c.simplices]  # (m, 2, 2)
    t = np.linspace(0.0, 1.0, per_edge)[None, :, None]
    return (seg[:, :1] + t * (seg[:, 1:] - seg[:, :1])).reshape(-1, 2)


# -- distances ----------------------------------------------------------------------------------


def test_clearance_kernel_is_the_scenes_cached_kernel() -> None:
    scene = load_scene("cross")
    assert clearance_kernel(scene) is clearance_kernel(scene) is scene.fast_clearance
    assert isinstance(clearance_kernel(scene), PlanarClearance)
    assert isinstance(clearance_kernel(box_scene(3)), TranslationalClearance)
    empty = parse_scene(scene_text([0.9, 0.9], []))
    sd, n = clearance_kernel(empty)(np.zeros((3, 2)))
    assert sd.shape == (3, 0) and n.shape == (3, 0, 2)


# -- guarantees ---------------------------------------------------------------------------------


@pytest.mark.parametrize("basis", BASES)
@pytest.mark.parametrize(
    ("tail_effect", "influence"), [(False, math.inf), (True, math.inf), (False, 0.1)]
)
def test_contact_has_no_velocity_into_the_obstacle(
    basis: str, tail_effect: bool, influence: float | None
) -> None:
    """At sd = 0 the modulated velocity has no component into the obstacle it touches, for any
    nominal velocity, with one obstacle and with several (the nearest is applied last)."""
    rng = np.random.default_rng(3)
    for scene in (box_scene(), load_scene("hallway"), load_scene("cross")):
        inner = attractor(scene)
        m = avoid(
            inner,
            scene,
            basis=basis,
            tail_effect=tail_effect,
            influence=influence,
            respect_velocity_limit=False,
        )
        for j in range(len(scene.obstacles)):
            x = boundary_points(scene, j)
            sd, n = m.distances(x)
            x = x[np.isclose(sd[:, j], 0.0, atol=1e-12)]  # drop points inside another hull
            sd, n = m.distances(x)
            u = rng.normal(size=x.shape)
            sdm = sd[:, j][:, None]
            v = m.modulate(x, u)
            normal_speed = np.einsum("bd,bd->b", v, n[:, j])
            assert np.all(normal_speed >= -1e-9 * np.linalg.norm(u, axis=1)), (scene.name, j)
            # and the nominal did push into the obstacle somewhere: the test is not vacuous
            assert np.any(np.einsum("bd,bd->b", u, n[:, j]) < -0.1)
            assert np.all(np.abs(sdm) < 1e-12)


@pytest.mark.parametrize("basis", BASES)
def test_single_obstacle_normal_speed_is_lambda_r_times_nominal(basis: str) -> None:
    """n·(M u) = λ_r n·u = (sd/ρ) n·u whatever the basis (the property behind every guarantee)."""
    scene = box_scene()
    m = avoid(
        attractor(scene),
        scene,
        basis=basis,
        tail_effect=True,
        respect_velocity_limit=False,
        **MATRIX_ONLY,
    )
    rng = np.random.default_rng(4)
    x = rng.uniform(0.0, 1.0, (500, 2))
    x = x[scene.min_distance(x) > 0]
    u = rng.normal(size=x.shape)
    v = m.modulate(x, u)
    sd, n = m.distances(x)
    rho = np.linalg.norm(x - scene.obstacles[0].hull.world_reference, axis=1)
    un = np.einsum("bd,bd->b", u, n[:, 0])
    assert np.allclose(np.einsum("bd,bd->b", v, n[:, 0]), sd[:, 0] / rho * un, atol=1e-12)


@pytest.mark.parametrize("basis", BASES)
def test_penetration_pushes_out(basis: str) -> None:
    """sd < 0: Γ < 1, λ_r < 0, so the normal velocity points out of the obstacle (or, when the
    nominal already points out, keeps pointing out)."""
    scene = box_scene()
    m = avoid(attractor(scene), scene, basis=basis)
    rng = np.random.default_rng(5)
    x = rng.uniform(0.36, 0.64, (2000, 2))
    sd, n = m.distances(x)
    x = x[sd[:, 0] < -1e-3]
    sd, n = m.distances(x)
    assert len(x) > 100
    assert np.all(m.inverse_gamma(x, sd) > 1.0)  # Γ < 1 inside
    u = rng.normal(size=x.shape)
    v = m.modulate(x, u)
    vn = np.einsum("bd,bd->b", v, n[:, 0])
    un = np.einsum("bd,bd->b", u, n[:, 0])
    assert np.all(vn[np.abs(un) > 1e-6] > 0)


@pytest.mark.parametrize("basis", BASES)
def test_robot_started_inside_an_obstacle_leaves_it(basis: str) -> None:
    for scene in (box_scene(), load_scene("hallway")):
        m = avoid(attractor(scene), scene, basis=basis)
        rng = np.random.default_rng(6)
        x = rng.uniform(0.0, 1.0, (20000, 2))
        sd = scene.min_distance(x)
        starts = x[(sd < -0.002) & (sd > -0.02)][:200]
        assert len(starts) > 50
        r = rollout(m, scene, starts, steps=300, record=True)
        assert r.positions is not None
        final = scene.min_distance(r.positions[:, -1])
        assert np.all(final > 0.0), scene.name
        # once out, never back in
        sd_t = scene.min_distance(r.positions.reshape(-1, 2)).reshape(len(starts), -1)
        out = np.argmax(sd_t >= 0, axis=1)
        for i, k in enumerate(out):
            assert np.all(sd_t[i, k:] >= -1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_far_away_m_tends_to_identity(dim: int) -> None:
    """1/Γ = (ρ − sd)/ρ ≤ R/ρ, so ‖M − I‖ ≤ 2/Γ → 0 as the robot moves away."""
    corners = np.array(np.meshgrid(*[[-0.05, 0.05]] * dim, indexing="ij")).reshape(dim, -1).T
    scene = parse_scene(scene_text([30.0] * dim, [corners], dim, lower=-50.0, upper=50.0))
    m = avoid(attractor(scene), scene, **MATRIX_ONLY)
    direction = np.random.default_rng(7).normal(size=(20, dim))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    errs = []
    for dist in (0.5, 2.0, 8.0, 32.0):
        mat = m.matrix(dist * direction)
        errs.append(np.linalg.norm(mat - np.eye(dim), ord=2, axis=(1, 2)).max())
        bound = 2 * (0.05 + 0.03) * np.sqrt(dim) / dist
        assert errs[-1] <= bound + 1e-12
    assert errs[-1] < 0.02
    assert all(a > b for a, b in itertools.pairwise(errs))


@pytest.mark.parametrize("basis", BASES)
@pytest.mark.parametrize("dim", [2, 3])
def test_closed_form_equals_e_d_e_inverse(basis: str, dim: int) -> None:
    """The closed form used by the policy equals M = E D E⁻¹ built with an explicit tangent
    basis (2D: r rotated by 90°; 3D: Householder), and M has the eigenpairs (λ_r, r), (λ_e, t)."""
    scene = box_scene(dim) if dim == 3 else load_scene("cross")
    m = avoid(
        attractor(scene),
        scene,
        basis=basis,
        tail_effect=True,
        guard=False,
        respect_velocity_limit=False,
        **MATRIX_ONLY,
    )
    rng = np.random.default_rng(8)
    x = rng.uniform(0.0, 1.0, (300, dim))
    x = x[scene.min_distance(x) > 0][:100]
    u = rng.normal(size=x.shape)
    mat = m.matrix(x)
    assert np.allclose(np.einsum("bij,bj->bi", mat, u), m.modulate(x, u), atol=1e-12)
    if len(scene.obstacles) == 1:
        sd, n = m.distances(x)
        inv, dirs = m._gamma_and_directions(x, sd)
        r = n[:, 0] if dirs is None else dirs[:, 0]
        lam_r = 1.0 - inv[:, 0]
        assert np.allclose(np.einsum("bij,bj->bi", mat, r), lam_r[:, None] * r, atol=1e-12)
        t = rng.normal(size=x.shape)
        t -= np.einsum("bd,bd->b", t, n[:, 0])[:, None] * n[:, 0]  # tangent to the obstacle
        lam_e = 1.0 + inv[:, 0]
        assert np.allclose(np.einsum("bij,bj->bi", mat, t), lam_e[:, None] * t, atol=1e-12)


def test_3d_tangent_basis_is_orthonormal_and_continuous() -> None:
    from lyapunov_policy.avoidance.matrix import _tangent_basis

    rng = np.random.default_rng(9)
    n = rng.normal(size=(500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    e = np.concatenate([n[:, :, None], _tangent_basis(n)], axis=2)
    assert np.allclose(np.einsum("bji,bjk->bik", e, e), np.eye(3), atol=1e-12)
    # M does not depend on the tangent basis: a rotated basis gives the same matrix
    mat = modulation_matrix(n[:, None, :], np.full((500, 1), 0.4), np.zeros((500, 1)))
    closed = 1.4 * np.eye(3) + (0.6 - 1.4) * n[:, :, None] * n[:, None, :]
    assert np.allclose(mat, closed, atol=1e-12)


WEDGE = """
name = "wedge"
dimension = 2
goal = [0.9, 0.9]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.0
[robot]
vertices = [[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]
[[obstacles]]
name = "a"
box = { center = [0.5, 0.3], size = [0.6, 0.06] }
[[obstacles]]
name = "b"
box = { center = [0.35, 0.45], size = [0.6, 0.06], angle = ANGLE }
"""


@pytest.mark.parametrize("angle", [0.3, 0.785])
def test_concave_wedge_guard_keeps_every_obstacle_safe(angle: float) -> None:
    """Two bars meeting at an acute or right-ish angle form a concave wedge. The nearest hull
    is safe by the ordered product; the guard scales the speed (never turns it) so that the
    farther one is too: one Euler step from anywhere near both keeps both distances positive.
    Without the guard some steps do enter the farther bar."""
    scene = parse_scene(WEDGE.replace("ANGLE", str(angle)))
    inner = attractor(scene)
    rng = np.random.default_rng(10)
    x = rng.uniform(0.0, 1.0, (200_000, 2))
    sd0 = scene.distances(x)[0]
    near = (sd0.max(axis=1) < 0.02) & (sd0.min(axis=1) > 0)
    x, sd0 = x[near], sd0[near]
    assert len(x) > 200
    u = rng.normal(size=x.shape)
    u *= 0.5 / np.linalg.norm(u, axis=1, keepdims=True)
    entered = 0
    for basis in BASES:
        v = avoid(inner, scene, **{**PAPER, "basis": basis}).modulate(x, u)
        sd1 = scene.distances(x + 0.01 * v)[0]
        assert np.all(sd1 > 0), basis
        v0 = avoid(inner, scene, **{**PAPER, "basis": basis, "guard": False}).modulate(x, u)
        speed, speed0 = np.linalg.norm(v, axis=1), np.linalg.norm(v0, axis=1)
        cross = v[:, 0] * v0[:, 1] - v[:, 1] * v0[:, 0]
        assert np.all(np.abs(cross) <= 1e-12 * speed0**2 + 1e-300)  # parallel ...
        assert np.all(np.einsum("bd,bd->b", v, v0) >= 0)  # ... same sense ...
        assert np.all(speed <= speed0 + 1e-15)  # ... never faster
        entered += int((scene.distances(x + 0.01 * v0)[0] < 0).sum())
        # the stuck-free default has no guard: its step bound keeps both bars safe while
        # leaving the tangential motion alone, so it moves on where the guard stops
        free = avoid(inner, scene, basis=basis).modulate(x, u)
        assert np.all(scene.distances(x + 0.01 * free)[0] > 0), basis
        slow = speed < 0.05 * np.linalg.norm(u, axis=1)
        assert np.sum(np.linalg.norm(free, axis=1) < 0.05 * 0.5) < slow.sum(), basis
    assert entered > 0


def test_touching_two_hulls_at_a_concave_corner_moves_into_neither() -> None:
    scene = load_scene("cross")
    corner = np.array([0.41, 0.59])  # the robot touches both bars (upper-left inner corner)
    xc = np.repeat(corner[None], 200, axis=0)
    u = np.random.default_rng(11).normal(size=(200, 2))
    for basis in BASES:
        m = avoid(attractor(scene), scene, basis=basis)
        v = m.modulate(xc, u)
        sd, n = m.distances(xc)
        assert np.allclose(sd, 0.0, atol=1e-15)
        assert np.all(np.einsum("bjd,bd->bj", n, v) >= -1e-12)
        assert np.any(np.linalg.norm(v, axis=1) > 0.1)  # sliding out of the corner is allowed


def test_property_random_convex_obstacles_never_penetrated() -> None:
    """Seeded sweep: a straight-line attractor modulated around random convex obstacles (some
    overlapping into concave unions) never gets closer than sd = 0 − 1e-9, in 2D and 3D, for
    both bases; the margin setting keeps that distance instead."""
    rng = np.random.default_rng(11)
    hits = 0
    for trial in range(6):
        dim = 3 if trial == 5 else 2
        scene = random_scene(rng, int(rng.integers(2, 7)), dim)
        x = rng.uniform(0.0, 1.0, (500, dim))
        starts = x[scene.is_free(x, margin=0.0)][: 60 if dim == 3 else 150]
        steps = 300 if dim == 2 else 150
        plain = rollout(attractor(scene), scene, starts, steps=steps, record=False)
        hits += int(plain.collided().sum())
        for basis in BASES:
            m = avoid(attractor(scene), scene, basis=basis)
            r = rollout(m, scene, starts, steps=steps, record=False)
            assert r.closest.min() >= -1e-9, (trial, basis, r.closest.min())
    assert hits > 100  # unmodulated, the same runs do collide: the obstacles are in the way
    scene = random_scene(np.random.default_rng(12), 5)
    x = np.random.default_rng(13).uniform(0, 1, (600, 2))
    starts = x[scene.is_free(x, margin=0.05)][:150]
    r = rollout(avoid(attractor(scene), scene, margin=0.04), scene, starts, steps=300)
    assert r.closest.min() >= 0.04 - 1e-9
    r = rollout(avoid(attractor(scene), scene, influence=0.05), scene, starts, steps=300)
    assert r.closest.min() >= -1e-9


def test_influence_fades_the_modulation_out() -> None:
    """With ``influence`` the modulation is exactly I beyond that distance, unchanged to first
    order near contact (λ_r = sd/ρ + O(sd²)), and in between weaker than eq. 15 alone."""
    scene = load_scene("cross")
    plain = avoid(attractor(scene), scene, **MATRIX_ONLY)
    faded = avoid(attractor(scene), scene, **{**MATRIX_ONLY, "influence": 0.1})
    x = np.random.default_rng(18).uniform(0, 1, (3000, 2))
    sd, _ = faded.distances(x)
    far = sd.min(axis=1) > 0.1
    assert far.sum() > 100
    assert np.allclose(faded.matrix(x[far]), np.eye(2), atol=1e-15, rtol=0)
    u = np.random.default_rng(19).normal(size=x[far].shape) * 0.1
    assert np.array_equal(faded.modulate(x[far], u), u)
    assert np.all(np.linalg.norm(plain.matrix(x[far]) - np.eye(2), axis=(1, 2)) > 0.05)
    inv_p, inv_f = plain.inverse_gamma(x, sd), faded.inverse_gamma(x, sd)
    outside = sd > 0
    assert np.all(inv_f[outside] <= inv_p[outside])
    close = (sd > 0) & (sd < 0.002)
    assert close.sum() > 5
    lam_p, lam_f = 1 - inv_p[close], 1 - inv_f[close]
    assert np.all(lam_f - lam_p <= 3 * (sd[close] / 0.1) ** 2 + 1e-12)
    with pytest.raises(SettingsError, match="influence"):
        ModulationSettings(influence=0.0)


# -- the policy contract --------------------------------------------------------------------


@pytest.mark.parametrize("basis", BASES)
@pytest.mark.parametrize(
    ("tail_effect", "influence"), [(False, math.inf), (True, "auto"), (False, 0.1)]
)
@pytest.mark.parametrize("variant", ["stuck_free", "paper"])
def test_batched_equals_per_sample_loop(
    basis: str, tail_effect: bool, influence: float | str, variant: str
) -> None:
    """The batched path equals a loop of single positions (in 2D the loop takes the plain-float
    path), for the stuck-free defaults (escape, step bound, limits) and the paper's settings;
    the positions include points inside obstacles and outside the limits."""
    rng = np.random.default_rng(14)
    extra = PAPER if variant == "paper" else {}
    for scene in (load_scene("cross"), load_scene("hallway"), random_scene(rng, 6), box_scene(3)):
        m = avoid(
            attractor(scene),
            scene,
            **{**extra, "basis": basis, "tail_effect": tail_effect, "influence": influence},
        )
        x = rng.uniform(-0.05, 1.05, (64, scene.dimension))
        if scene.dimension == 2:  # and points near contact, where escape and bound act
            j = int(rng.integers(len(scene.obstacles)))
            x = np.vstack([x, boundary_points(scene, j, 5) + rng.normal(0, 1e-3, (1, 2))])
        batched = m(x)
        looped = np.array([m(xi) for xi in x])
        assert batched.shape == x.shape
        assert np.allclose(batched, looped, atol=1e-14, rtol=0)
        assert np.allclose(m.value(x), [m.value(xi) for xi in x])


@pytest.mark.parametrize(
    "variant",
    [
        {},
        PAPER,
        {"basis": "normal", "tail_effect": True},
        {"influence": 0.1, "guard": True, "margin": 0.01, "kappa": 1.0},
    ],
)
def test_single_state_twin_equals_the_batched_modulation(variant: dict) -> None:
    """:class:`SingleModulation` (plain floats, B = 1) equals the batched :func:`modulate` with
    the step bound and the velocity limit, state by state, over many random 2D states: free
    space, inside obstacles, near contact (where escape and bound act), outside the limits."""
    rng = np.random.default_rng(21)
    for scene in (load_scene("cross"), load_scene("hallway"), random_scene(rng, 6)):
        m = avoid(attractor(scene), scene, **variant)
        twin = m._single
        assert isinstance(twin, SingleModulation)
        x = rng.uniform(-0.05, 1.05, (1200, 2))
        for j in range(len(scene.obstacles)):
            near = boundary_points(scene, j, 9)
            x = np.vstack([x, near + rng.normal(0, 1e-3, near.shape)])
        u = rng.normal(size=x.shape) * 0.3
        batched = m.modulate(x, u)
        pairs = zip(x.tolist(), u.tolist(), strict=True)
        single = np.array([twin.velocity(x0, x1, u0, u1) for (x0, x1), (u0, u1) in pairs])
        assert np.allclose(single, batched, atol=1e-14, rtol=0), scene.name
        assert np.abs(batched - u).max() > 0.1  # the modulation acted: not vacuous


def test_value_goal_passthrough_velocity_limit_and_torch() -> None:
    import torch

    scene = load_scene("hallway")
    inner = attractor(scene)
    m = ModulatedPolicy(inner, scene)
    x = np.random.default_rng(15).uniform(0, 1, (200, 2))
    assert np.array_equal(m.value(x), inner.value(x))
    v_both, value_both = m.velocity_and_value(x)
    assert np.array_equal(v_both, m(x)) and np.array_equal(value_both, inner.value(x))
    assert np.array_equal(m.goal, inner.goal)
    assert m.kind == "modulated" and m.dimension == 2
    v = m(x)
    assert np.all(np.abs(v) <= scene.velocity_limit * (1 + 1e-12))
    fast = avoid(inner, scene, respect_velocity_limit=False)(x)
    assert np.any(np.abs(fast) > scene.velocity_limit)  # λ_e > 1 speeds up along obstacles
    assert np.allclose(m(scene.goal), 0.0)  # the goal stays an equilibrium
    t = torch.tensor(x[:3], dtype=torch.float32)
    out = m(t)
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32 and out.shape == (3, 2)
    assert np.allclose(out.numpy(), v[:3], atol=1e-6)
    with pytest.raises(ValueError, match="expected positions"):
        m(np.zeros((4, 3)))


def test_save_load_round_trip(tmp_path) -> None:
    scene = load_scene("cross")
    m = avoid(attractor(scene), scene, basis="reference", margin=0.01, tail_effect=True)
    path = m.save(tmp_path / "mod.lp")
    back = load_policy(path)
    assert isinstance(back, ModulatedPolicy)
    assert back.settings == m.settings
    assert back.policy.kind == "attractor"
    assert back.scene.source == scene.source
    x = np.random.default_rng(16).uniform(0, 1, (100, 2))
    assert np.array_equal(back(x), m(x))
    assert np.array_equal(back.value(x), m.value(x))
    # nested modulation round-trips too
    nested = avoid(m, load_scene("hallway"))
    back2 = load_policy(nested.save(tmp_path / "nested.lp"))
    assert np.array_equal(back2(x), nested(x))


def test_settings_are_checked() -> None:
    scene = load_scene("cross")
    with pytest.raises(SettingsError, match="unknown setting"):
        avoid(attractor(scene), scene, gain=2.0)
    with pytest.raises(SettingsError, match="basis"):
        avoid(attractor(scene), scene, basis="tangent")
    with pytest.raises(SettingsError, match="margin"):
        ModulationSettings(margin=-0.1)
    with pytest.raises(SettingsError, match="max_inverse_gamma"):
        ModulationSettings(max_inverse_gamma=0.5)
    with pytest.raises(SettingsError, match="kappa"):
        ModulationSettings(kappa=1.5)
    with pytest.raises(SettingsError, match="kappa"):
        ModulationSettings(kappa=0.0)
    with pytest.raises(SettingsError, match="dt"):
        ModulationSettings(dt=-0.01)
    with pytest.raises(SettingsError, match="escape_speed"):
        ModulationSettings(escape_speed=0.0)
    with pytest.raises(SettingsError, match="influence"):
        ModulationSettings(influence="far")
    paper = ModulationSettings.paper(margin=0.01)
    assert paper.basis == "normal" and paper.guard and paper.margin == 0.01
    assert not (paper.escape or paper.step_bound or paper.limits)
    m = avoid(attractor(scene), scene)
    assert m.influence == pytest.approx(0.1 * scene.scale) and m.dt == scene.evaluation.dt
    assert avoid(attractor(scene), scene, influence=math.inf).influence is None
    assert avoid(attractor(scene), scene, dt=0.05).dt == 0.05
    with pytest.raises(GeometryError, match="3D"):
        ModulatedPolicy(attractor(box_scene(3)), scene)
    with pytest.raises(TypeError, match="wraps a Policy"):
        ModulatedPolicy(lambda x: x, scene)  # type: ignore[arg-type]


def test_coinciding_references_and_no_obstacles_stay_finite() -> None:
    scene = box_scene()
    m = avoid(attractor(scene), scene)
    centre = scene.obstacles[0].hull.world_reference
    v = m(np.vstack([centre, centre + 1e-13]))
    assert np.all(np.isfinite(v))
    inv = m.inverse_gamma(centre[None], m.distances(centre[None])[0])
    assert inv[0, 0] == m.settings.max_inverse_gamma
    empty = parse_scene(scene_text([0.9, 0.9], []))
    inner = attractor(empty)
    x = np.random.default_rng(17).uniform(0, 1, (10, 2))
    assert np.allclose(avoid(inner, empty)(x), inner(x))
    assert np.allclose(avoid(inner, empty).matrix(x), np.eye(2))


# -- the stuck-free variant: escape, step bound, limits, reference points --------------------


def test_paper_stuck_configuration_slides_off_and_reaches_the_goal() -> None:
    """π exactly into the middle of a flat face (goal straight behind the block, start
    straight in front, on the line through the block's centroid): the paper's modulation stops
    the robot on the face for good; the escape slides it off (deterministic tie-break) and the
    reference basis carries it round the block to the goal, without touching it."""
    text = block_scene().replace("goal = [0.9, 0.5]", "goal = [0.5, 0.45]")
    scene = parse_scene(text, where="test:block-behind")
    inner = attractor(scene)
    start = np.array([[0.5, 0.97]])
    assert np.allclose(inner(start) / np.linalg.norm(inner(start)), [[0.0, -1.0]], atol=0)
    face = 0.85 + 0.03  # the block's top face, grown by the robot's half-size
    paper = rollout(avoid(inner, scene, **PAPER), scene, start, steps=600)
    assert not paper.reached[0]
    assert np.allclose(paper.final_positions[0], [0.5, face], atol=1e-6)
    assert paper.final_speed[0] < 1e-6
    for escape in (True, False):
        # without the escape the reference basis alone stops there too (exact tie)
        free = rollout(avoid(inner, scene, escape=escape), scene, start, steps=600)
        assert free.reached[0] == escape, escape
    free = rollout(avoid(inner, scene), scene, start, steps=600)
    assert free.closest[0] > 0 and not free.position_violation[0]
    assert free.positions is not None
    assert free.positions[0, :, 0].min() < 0.37  # went round the left (counter-clockwise)


def test_escape_direction_is_deterministic_and_follows_v() -> None:
    """At contact, where the reference basis's output has no tangential part (π = −r), the
    escape keeps ``escape_speed``·|n·π| along π's own tangential part (V decreases that way
    for a gradient policy); where π is exactly along −n it turns counter-clockwise (2D)."""
    scene = box_scene()
    m = avoid(attractor(scene), scene, limits=False, step_bound=False, respect_velocity_limit=False)
    ref = scene.obstacles[0].hull.world_reference  # (0.5, 0.5)
    x = np.array([[0.45, 0.63], [0.5, 0.63], [0.63, 0.55]])  # on the grown box's faces
    sd, n = m.distances(x)
    assert np.allclose(sd, 0.0, atol=1e-12)
    r = (x - ref) / np.linalg.norm(x - ref, axis=1, keepdims=True)
    u = -0.4 * r  # straight at the reference point
    v = m.modulate(x, u)
    off = avoid(attractor(scene), scene, **MATRIX_ONLY, respect_velocity_limit=False)
    assert np.allclose(off.modulate(x, u), 0.0, atol=1e-12)  # the stuck configurations
    n0 = n[:, 0]
    un = np.einsum("bd,bd->b", u, n0)
    assert np.allclose(np.einsum("bd,bd->b", v, n0), 0.0, atol=1e-12)
    assert np.allclose(np.linalg.norm(v, axis=1), 0.25 * np.abs(un), rtol=1e-12)
    ut = u - un[:, None] * n0
    assert np.einsum("bd,bd->b", v[[0, 2]], ut[[0, 2]]).min() > 0  # along π's tangential part
    assert np.allclose(v[1] / np.linalg.norm(v[1]), [-1.0, 0.0])  # n = (0, 1): +90° is −x
    again = m.modulate(x, u)
    assert np.array_equal(v, again)  # no state: the same inputs give the same output


def test_bound_step_projects_only_the_normal_part() -> None:
    """One violated face: exactly the missing normal speed is added (tangential part kept);
    several: every bound holds afterwards, satisfied inputs come back unchanged."""
    rng = np.random.default_rng(20)
    b, k = 400, 4
    nrm = rng.normal(size=(b, k, 2))
    nrm /= np.linalg.norm(nrm, axis=2, keepdims=True)
    e = rng.uniform(0.0, 0.02, (b, k))
    on = rng.uniform(size=(b, k)) < 0.8
    u = rng.normal(size=(b, 2))
    bound = StepBound(e, nrm, on, dt=0.01, kappa=0.5)
    v = u.copy()
    bound_step(v, bound)
    allowed = 0.5 * np.maximum(e - STEP_FLOOR, 0.0) / 0.01
    un = np.einsum("bkd,bd->bk", nrm, v)
    assert np.all(~on | (un >= -allowed - 1e-12 * np.linalg.norm(v, axis=1)[:, None]))
    ok = np.all(~on | (np.einsum("bkd,bd->bk", nrm, u) >= -allowed), axis=1)
    assert ok.sum() > 20 and np.array_equal(v[ok], u[ok])
    # one face only
    one = StepBound(e[:, :1], nrm[:, :1], np.ones((b, 1), bool), dt=0.01, kappa=0.5)
    w = u.copy()
    bound_step(w, one)
    n0 = nrm[:, 0]
    t0 = np.stack([-n0[:, 1], n0[:, 0]], axis=1)
    assert np.allclose(np.einsum("bd,bd->b", w, t0), np.einsum("bd,bd->b", u, t0), atol=1e-12)
    hit = np.einsum("bd,bd->b", u, n0) < -allowed[:, 0]
    assert hit.sum() > 50
    assert np.allclose(np.einsum("bd,bd->b", w[hit], n0[hit]), -allowed[hit, 0], atol=1e-12)


@pytest.mark.parametrize("basis", BASES)
def test_step_bound_no_step_crosses_into_an_obstacle_or_out_of_the_box(basis: str) -> None:
    """Seeded random scenes (convex obstacles, some overlapping), random positions near the
    obstacles and the box faces, random nominal velocities up to 20 m/s and a coarse dt: every
    point of every Euler step of length h ≤ dt (checked at 41 points along it) keeps sd above
    min(sd(x), floor) for every obstacle the robot starts outside, and stays in the box.
    Without the bound (the paper's settings) the same steps do cross."""
    rng = np.random.default_rng(21)
    dt = 0.05
    crossed = 0
    for trial in range(5):
        scene = random_scene(rng, int(rng.integers(2, 6)))
        x = rng.uniform(0.0, 1.0, (20000, 2))
        sd0 = scene.distances(x)[0]
        near = (sd0.min(axis=1) > 0) & (sd0.min(axis=1) < 0.03)
        edge = np.minimum(x, 1 - x).min(axis=1)
        x = np.vstack([x[near][:300], x[(edge > 0) & (edge < 0.02)][:100]])
        u = rng.normal(size=x.shape) * rng.uniform(0.1, 20.0, (len(x), 1))
        sd0 = scene.distances(x)[0]
        for settings in ({"basis": basis, "dt": dt}, {**PAPER, "basis": basis, "guard": False}):
            v = avoid(attractor(scene), scene, **settings).modulate(x, u)
            h = dt * rng.uniform(0.2, 1.0, (len(x), 1))
            floor = np.minimum(np.maximum(sd0, 0.0), STEP_FLOOR)
            worst_sd, out = np.inf, False
            for t in np.linspace(0.0, 1.0, 41):
                xt = x + t * h * v
                margin = scene.distances(xt)[0] - floor
                worst_sd = min(worst_sd, float(np.where(sd0 > 0, margin, np.inf).min()))
                out |= not np.all((xt >= -1e-15) & (xt <= 1 + 1e-15))
            if "step_bound" in settings:
                crossed += int(worst_sd < 0) + int(out)
            else:
                assert worst_sd >= -1e-12, (trial, worst_sd)
                assert not out, trial
    assert crossed >= 2  # the paper's modulation does cross at this dt


def test_rollouts_with_a_coarse_step_never_collide_or_leave() -> None:
    """Rollouts at dt = 0.1 s (10× the scenes' step) with the step bound set to that dt: no
    run collides or leaves the box; with the paper's settings runs do both."""
    rng = np.random.default_rng(22)
    bad_paper = 0
    for _ in range(3):
        scene = random_scene(rng, 4)
        x = rng.uniform(0.0, 1.0, (400, 2))
        starts = x[scene.is_free(x, margin=0.0)][:150]
        inner = AttractorPolicy(scene.goal, SpeedProfile(2.0, 0.05, None))  # fast: 0.2 m a step
        r = rollout(avoid(inner, scene, dt=0.1), scene, starts, dt=0.1, steps=200, record=False)
        assert r.closest.min() >= 0.0 and not r.position_violation.any()
        p = rollout(avoid(inner, scene, **PAPER), scene, starts, dt=0.1, steps=200, record=False)
        bad_paper += int(p.collided().sum() + p.position_violation.sum())
    assert bad_paper > 0


def test_limits_keep_runs_inside_the_workspace() -> None:
    """On the hallway the straight-line attractor, modulated as in the paper, leaves the box
    round the ends of the walls; with the limits bounded (default) no run does, and every run
    reaches the goal."""
    scene = load_scene("hallway")
    starts = scene.dense_starts()
    inner = attractor(scene)
    paper = rollout(avoid(inner, scene, **PAPER), scene, starts, record=False)
    assert paper.position_violation.sum() > 50
    free = rollout(avoid(inner, scene), scene, starts, record=False)
    assert not free.position_violation.any() and not free.collided().any()
    assert free.reached.all()


def test_reference_points_shared_in_clusters_and_moved_onto_walls() -> None:
    """``references="auto"``: the hallway's walls (each touching one side of the box) and the
    corner pillar get reference points on the box faces; the cross's bars keep their shared
    centre; two overlapping boxes with different centroids share a point inside both; a
    reference the scene gives explicitly is kept."""
    hall = load_scene("hallway")
    auto = reference_points(hall)
    assert np.allclose(auto, [[0.0, 0.35], [1.0, 0.68], [0.0, 1.0]], atol=1e-6)
    assert np.allclose(reference_points(hall, "centroid")[0], [0.375, 0.35])
    cross = load_scene("cross")
    assert np.allclose(reference_points(cross), [[0.5, 0.5], [0.5, 0.5]])
    ell = [
        [[0.3, 0.3], [0.6, 0.3], [0.6, 0.4], [0.3, 0.4]],
        [[0.5, 0.3], [0.6, 0.3], [0.6, 0.7], [0.5, 0.7]],
    ]
    scene = parse_scene(scene_text([0.9, 0.9], ell))
    refs = reference_points(scene)
    assert np.allclose(refs[0], refs[1])
    sd, _ = scene.distances(refs[:1])
    assert np.all(sd < -0.03)  # inside both hulls (and their robot margin)
    text = scene.source.replace('name = "o1"', 'name = "o1"\nreference = [0.55, 0.6]')
    explicit = reference_points(parse_scene(text))
    assert np.allclose(explicit[1], [0.55, 0.6]) and not np.allclose(explicit[0], [0.55, 0.6])
    with pytest.raises(SettingsError, match="references"):
        ModulationSettings(references="middle")
    with pytest.raises(GeometryError, match="reference rule"):
        reference_points(cross, "middle")


def test_robot_inside_an_obstacle_leaves_in_finite_time() -> None:
    """Inside, eq. 15 pushes out at (sd/ρ)·|n·π| and not at all where π is tangent to the face
    it is nearest: a robot just under a face, moving along it, stays inside until the face
    ends. The escape gives the deepest obstacle an outward speed of at least
    escape_speed·‖π‖, so the robot leaves within |sd| / (escape_speed·‖π‖) seconds."""
    scene = parse_scene(scene_text([0.95, 0.625], [box_scene().obstacles[0].hull.vertices]))
    inner = AttractorPolicy(scene.goal, SpeedProfile(0.5, 1e-6, None))
    starts = np.array([[0.40, 0.625], [0.45, 0.627]])  # 5 and 3 mm under the top face
    exits = {}
    # (before the velocity limit, which may scale the whole velocity down)
    loose = {"respect_velocity_limit": False}
    for label, settings in (("escape", loose), ("paper", {**PAPER, **loose}), ("limited", {})):
        r = rollout(avoid(inner, scene, **settings), scene, starts, steps=150, record=True)
        assert r.positions is not None
        sd = scene.distances(r.positions.reshape(-1, 2))[0].reshape(2, -1)
        assert sd[:, 0].max() < -0.002
        exits[label] = np.argmax(sd >= 0, axis=1)
        assert np.all(sd[np.arange(2), exits[label]] >= 0)  # it does leave
        assert np.all(sd[np.arange(2)[:, None], np.arange(sd.shape[1])] >= -0.006)
    assert np.all(exits["escape"] * 0.01 <= np.array([0.005, 0.003]) / (0.25 * 0.5) + 0.01)
    assert np.all(exits["paper"] > 4 * exits["escape"])  # the paper slides to the face's end
    assert np.all(exits["paper"] > 2 * exits["limited"])
