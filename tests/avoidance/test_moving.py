"""Modulation relative to moving obstacles: the contact guarantee in the obstacle's frame, the
step bound in the moving frame, static obstacles unchanged, and ``update`` from perception."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy.avoidance.matrix import modulate
from lyapunov_policy.avoidance.modulation import ModulatedPolicy, avoid
from lyapunov_policy.avoidance.step_bound import StepBound, bound_step, step_faces
from lyapunov_policy.errors import GeometryError
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile
from lyapunov_policy.scene.scene import Scene, load_scene, parse_scene
from tests.scenes import block_scene

BOX = '\n[[obstacles]]\nname = "box"\nbox = { center = [0.3, 0.3], size = [0.1, 0.06] }\n'


def attractor(scene: Scene) -> AttractorPolicy:
    return AttractorPolicy(scene.goal, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))


def moving_scene(motion: str) -> Scene:
    return parse_scene(block_scene() + BOX + motion, where="moving.toml")


def near_states(policy: ModulatedPolicy, rng: np.random.Generator, n: int) -> np.ndarray:
    """Positions within 0 to 3 mm of the moving box (obstacle 1)."""
    out = []
    while len(out) < n:
        x = rng.uniform(0.1, 0.5, (4000, 2))
        sd, _ = policy.distances(x)
        out += list(x[(sd[:, 1] >= 0.0) & (sd[:, 1] < 0.003) & (sd[:, 0] > 0.05)])
    return np.array(out[:n])


@pytest.mark.parametrize("omega", [0.0, 2.0])
def test_contact_normal_speed_is_never_towards_the_obstacle_in_its_frame(omega):
    """n·(ẋ − v_obs) >= −κ (sd − floor)/dt (the step bound in the moving frame) for random
    nominal velocities next to an obstacle translating (and turning) at 0.25 m/s."""
    sc = moving_scene(f"motion = {{ velocity = [0.2, 0.15], angular_velocity = {omega} }}\n")
    policy = avoid(attractor(sc), sc)
    policy.set_time(0.4)
    rng = np.random.default_rng(1)
    x = near_states(policy, rng, 200)
    u = rng.normal(size=x.shape) * 0.4
    v = policy.modulate(x, u)
    sd, normals = policy.distances(x)
    v_obs = policy._moving.velocities(x, sd, normals)[:, 1]
    rel = np.einsum("bd,bd->b", normals[:, 1], v - v_obs)
    allowed = policy.settings.kappa * np.maximum(sd[:, 1] - 1e-9, 0.0) / policy.dt
    assert np.all(rel >= -allowed - 1e-9)
    # the nearest obstacle's factor alone: relative normal speed λ_r n·(u − v) at contact
    assert np.any(np.abs(v - u) > 1e-3)


def test_one_euler_step_never_enters_a_translating_obstacle():
    sc = moving_scene("motion = { velocity = [0.25, 0.0] }\n")
    policy = avoid(attractor(sc), sc)
    rng = np.random.default_rng(2)
    t, dt = 0.3, policy.dt
    policy.set_time(t)
    x = near_states(policy, rng, 300)
    u = rng.normal(size=x.shape) * 0.5
    x1 = x + dt * policy.modulate(x, u)
    policy.set_time(t + dt)
    sd1, _ = policy.distances(x1)
    assert sd1[:, 1].min() > 0.0


def test_contact_point_lies_on_the_moved_obstacle():
    sc = moving_scene("motion = { velocity = [0.1, 0.0], angular_velocity = 1.0 }\n")
    policy = avoid(attractor(sc), sc)
    policy.set_time(0.7)
    moved = sc.at(0.7).obstacles[1].hull
    x = np.random.default_rng(3).uniform(0.0, 0.6, (200, 2))
    sd, normals = policy.distances(x)
    mv = policy._moving
    contact = mv.contacts(x, sd, normals)[:, 1]
    # on the moved obstacle's boundary, where it supports the direction n
    assert np.all(moved.contains(contact, margin=1e-9))
    assert not np.any(moved.contains(contact + 1e-6 * normals[:, 1]))
    best = np.max(normals[:, 1] @ moved.world_vertices.T, axis=1)
    np.testing.assert_allclose(np.einsum("bd,bd->b", normals[:, 1], contact), best, atol=1e-12)
    # and its velocity is the rigid motion's there
    st = mv.states
    expect = st.linear[1] + st.angular[1, 0] * np.stack(
        [-(contact[:, 1] - st.pivots[1, 1]), contact[:, 0] - st.pivots[1, 0]], axis=1
    )
    np.testing.assert_allclose(mv.velocities(x, sd, normals)[:, 1], expect, atol=1e-9)


def test_zero_obstacle_velocity_gives_the_static_modulation():
    """The relative path with every obstacle at rest agrees with the static one (to rounding),
    and the static path is the one a scene without motion takes (bit for bit)."""
    sc = load_scene("hallway")
    policy = avoid(attractor(sc), sc)
    assert policy.kernel_path == "static" and policy._moving is None
    rng = np.random.default_rng(4)
    x = sc.valid_starts(0.02)[::7]
    u = rng.normal(size=x.shape) * 0.5
    sd, normals = policy.distances(x)
    inv, dirs = policy._gamma_and_directions(x, sd)
    bound = policy.step_bound(x, sd, normals)
    s, vlim = policy.settings, policy._velocity_limit
    static = modulate(u, sd, normals, inv, s, vlim, dirs, bound)
    np.testing.assert_array_equal(policy.modulate(x, u), static)
    zero = np.zeros(normals.shape)
    bound0 = step_faces(x, sd, normals, s, sc.lower, sc.upper, policy.dt, zero[..., 0])
    rel = modulate(u, sd, normals, inv, s, vlim, dirs, bound0, zero)
    np.testing.assert_allclose(rel, static, rtol=0, atol=1e-14)


def test_bound_with_face_speeds_pushes_away_from_an_approaching_face():
    n = np.array([[[0.0, 1.0]]])
    bound = StepBound(np.array([[0.001]]), n, np.array([[True]]), 0.01, 0.5, np.array([[0.3]]))
    u = np.array([[0.2, 0.0]])
    bound_step(u, bound)
    # n·u >= n·v − κ e/dt = 0.3 − 0.05
    assert u[0, 1] == pytest.approx(0.3 - 0.5 * (0.001 - 1e-9) / 0.01)
    assert u[0, 0] == 0.2


def test_update_by_name_and_by_array_agree_and_are_exact():
    sc = load_scene("hallway")
    a, b = avoid(attractor(sc), sc), avoid(attractor(sc), sc)
    pose = {"lower_wall": [0.38, 0.33, 0.05]}
    a.update(poses=pose, velocities={"lower_wall": [0.0, 0.1, 0.2]})
    full = np.array([[*o.pivot, 0.0] for o in sc.obstacles])
    full[0] = pose["lower_wall"]
    vel = np.zeros((3, 3))
    vel[0] = [0.0, 0.1, 0.2]
    b.update(poses=full, velocities=vel)
    x = sc.valid_starts(0.05)
    np.testing.assert_array_equal(a(x), b(x))
    # the moved wall is exactly where the pose puts it
    moved = sc.obstacles[0].hull
    c = sc.obstacles[0].pivot
    rot = np.array([[np.cos(0.05), -np.sin(0.05)], [np.sin(0.05), np.cos(0.05)]])
    verts = (moved.world_vertices - c) @ rot.T + pose["lower_wall"][:2]
    replaced = parse_scene(
        sc.source.replace(
            "box = { center = [0.375, 0.35], size = [0.75, 0.12] }",
            "vertices = " + str(verts.tolist()),
        )
    )
    np.testing.assert_allclose(a.distances(x)[0], replaced.distances(x)[0], atol=1e-12)
    assert a.kernel_path in ("set_displacements", "rebuild")


def test_update_dict_orders_and_subsets_agree_bit_for_bit():
    """The fast paths of ``update`` (a dict in scene order, the trusted kernel update, the
    planar pose kernel) give exactly what a shuffled dict, an array and two partial updates do,
    and a repeated pose changes nothing."""
    sc = load_scene("hallway")
    names = [o.name for o in sc.obstacles]
    rng = np.random.default_rng(3)
    poses = np.array([[*o.pivot, 0.0] for o in sc.obstacles]) + rng.uniform(-0.01, 0.01, (3, 3))
    vels = rng.uniform(-0.1, 0.1, (3, 3))
    in_order = avoid(attractor(sc), sc)
    in_order.update(poses=dict(zip(names, poses, strict=True)),
                    velocities=dict(zip(names, vels, strict=True)))  # fmt: skip
    shuffled = avoid(attractor(sc), sc)
    perm = [2, 0, 1]
    shuffled.update(poses={names[k]: poses[k] for k in perm},
                    velocities={names[k]: list(vels[k]) for k in perm})  # fmt: skip
    arrays = avoid(attractor(sc), sc)
    arrays.update(poses=poses, velocities=vels)
    parts = avoid(attractor(sc), sc)
    parts.update(poses={names[0]: poses[0]}, velocities={names[0]: vels[0]})
    parts.update(poses={n: poses[j] for j, n in enumerate(names) if j},
                 velocities={n: vels[j] for j, n in enumerate(names) if j})  # fmt: skip
    x = sc.valid_starts(0.05)
    want = in_order(x)
    for other in (shuffled, arrays, parts):
        np.testing.assert_array_equal(other(x), want)
        np.testing.assert_array_equal(other.distances(x)[0], in_order.distances(x)[0])
    # the planar pose kernel: R(θ) pivot + t = (x, y), exact rotations
    st = in_order.obstacle_states
    np.testing.assert_allclose(
        np.einsum("jde,je->jd", st.rotations, sc.pivots) + st.translations, poses[:, :2],
        atol=1e-15,
    )  # fmt: skip
    np.testing.assert_allclose(st.rotations @ st.rotations.transpose(0, 2, 1),
                               np.broadcast_to(np.eye(2), (3, 2, 2)), atol=1e-15)  # fmt: skip
    in_order.update(poses=poses)  # the same poses again
    np.testing.assert_array_equal(in_order(x), want)
    bad = dict(zip(names, poses.tolist(), strict=True))
    bad[names[2]] = [0.1, np.inf, 0.0]
    with pytest.raises(GeometryError, match=f"{names[2]!r}.*not finite"):
        in_order.update(poses=bad)
    np.testing.assert_array_equal(in_order(x), want)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"poses": {"door": [0.0, 0.0, 0.0]}}, "unknown obstacle 'door'"),
        ({"poses": {"pillar": [0.0, 0.0]}}, "'pillar'.*3 numbers.*shape \\(2,\\)"),
        ({"velocities": {"pillar": [0.0, np.nan, 0.0]}}, "'pillar'.*not finite"),
        ({"poses": np.zeros((2, 3))}, "shape \\(3, 3\\)"),
        ({"poses": {"pillar": "up"}}, "'pillar'.*3 numbers"),
        ({"time": np.inf}, "time must be finite"),
    ],
)
def test_bad_updates_name_the_problem_and_keep_the_last_valid_state(kwargs, pattern):
    sc = load_scene("hallway")
    policy = avoid(attractor(sc), sc)
    policy.update(poses={"pillar": [0.05, 0.9, 0.1]}, velocities={"pillar": [0.1, 0.0, 0.0]})
    before = policy.obstacle_states
    x = sc.valid_starts(0.1)
    v = policy(x)
    with pytest.raises(GeometryError, match=pattern):
        policy.update(**kwargs)
    assert policy.obstacle_states is before
    np.testing.assert_array_equal(policy(x), v)


def test_rollouts_restore_the_policy_and_update_works_in_3d():
    sc = load_scene("shelf")
    policy = avoid(attractor(sc), sc)
    name = sc.obstacles[0].name
    pivot = sc.obstacles[0].pivot
    lifted = pivot + np.array([0.0, 0.0, 0.01])
    policy.update(poses={name: [*lifted, 0.0, 0.0, 0.1]})
    moved = policy.obstacle_states
    np.testing.assert_allclose(moved.pivots[0], lifted)
    np.testing.assert_allclose(moved.rotations[0] @ pivot + moved.translations[0], moved.pivots[0])
    x = sc.valid_starts(0.05)[:5]
    assert np.all(np.isfinite(policy(x)))


def test_static_only_code_refuses_moving_obstacles():
    from lyapunov_policy.errors import ExportError

    sc = load_scene("hallway")
    policy = avoid(attractor(sc), sc)
    policy.require_static("ControlStep")  # static: fine
    policy.update(poses={"pillar": [0.05, 0.9, 0.0]})
    with pytest.raises(ExportError, match=r"ControlStep.*'hallway'.*moved"):
        policy.require_static("ControlStep")
    moving = load_scene("hallway_moving")
    with pytest.raises(ExportError, match=r"export.*obstacles box move"):
        avoid(attractor(moving), moving).require_static("export")


@pytest.mark.parametrize("basis", ["reference", "normal"])
def test_single_position_twin_equals_the_batch_with_moving_obstacles(basis):
    """The plain-float B = 1 path relative to moving obstacles agrees with the batched one."""
    sc = parse_scene(
        block_scene()
        + BOX
        + "motion = { velocity = [0.2, 0.45], angular_velocity = 1.5 }\n"
        + '\n[[obstacles]]\nname = "disc"\nbox = { center = [0.7, 0.3], size = [0.08, 0.08] }\n'
    )
    policy = avoid(attractor(sc), sc, basis=basis)
    policy.set_time(0.35)
    policy.update(velocities={"disc": [-0.3, 0.1, -2.0]})
    rng = np.random.default_rng(7)
    x = np.concatenate([near_states(policy, rng, 150), rng.uniform(0.0, 1.0, (150, 2))])
    batch = policy.batch_velocity(x)
    single = np.concatenate([policy.batch_velocity(xi[None]) for xi in x])
    np.testing.assert_allclose(single, batch, rtol=0, atol=1e-12)
    assert policy._twin is not None  # the twin served the single positions
