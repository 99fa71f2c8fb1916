"""``kernel.set_displacements``: after moving the obstacles, every kernel equals a kernel built
from the moved hulls (``ConvexHull.at``); bad input is refused with the kernel unchanged;
``copy`` gives an independent kernel; the plain-Python merge equals the compiled one."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy.errors import GeometryError
from lyapunov_policy.scene import displace
from lyapunov_policy.scene.clearance import PlanarClearance, TranslationalClearance
from lyapunov_policy.scene.displace import displaced
from lyapunov_policy.scene.hull import ConvexHull, rotation_matrix
from lyapunov_policy.scene.shapes import RoundedHull

ROBOTS_2D = [
    ConvexHull.box([0.0, 0.0], [0.06, 0.04], 0.3, name="robot"),
    ConvexHull.box([0.0, 0.0], [0.06, 0.04], name="robot"),  # edges parallel to the boxes'
    RoundedHull.capsule([-0.02, 0.0], [0.02, 0.01], 0.02, "robot"),
]
OBSTACLES_2D = [
    RoundedHull.circle([0.5, 0.5], 0.1, "disc"),
    RoundedHull.capsule([0.2, 0.2], [0.4, 0.1], 0.05, "pill"),
    ConvexHull.box([0.8, 0.3], [0.1, 0.2], 0.4, name="tilted"),
    ConvexHull.box([0.3, 0.8], [0.1, 0.2], name="upright"),
    ConvexHull([[0.6, 0.9], [0.7, 0.85], [0.75, 0.95], [0.65, 1.0]], name="quad"),
]
ROBOTS_3D = [
    ConvexHull.box([0.0] * 3, [0.06, 0.04, 0.05], [0.1, 0.2, 0.3], name="robot"),
    RoundedHull.sphere([0.0] * 3, 0.03, "robot"),
]
OBSTACLES_3D = [
    RoundedHull.sphere([0.5, 0.5, 0.5], 0.1, "ball"),
    RoundedHull.capsule([0.2, 0.2, 0.1], [0.4, 0.1, 0.5], 0.05, "pill"),
    ConvexHull.box([0.8, 0.3, 0.4], [0.1, 0.2, 0.3], [0.1, 0.4, 0.0], name="box"),
]


def poses(rng: np.random.Generator, n: int, d: int, rotate: bool) -> tuple[np.ndarray, ...]:
    t = rng.uniform(-0.2, 0.2, (n, d))
    if not rotate:
        return np.broadcast_to(np.eye(d), (n, d, d)).copy(), t
    if d == 2:
        return np.stack([rotation_matrix(a, 2) for a in rng.uniform(-3, 3, n)]), t
    return np.stack([rotation_matrix(a, 3) for a in rng.uniform(-3, 3, (n, 3))]), t


def assert_matches_rebuilt(kernel: object, cls: type, robot: ConvexHull, obstacles: list,
                           rot: np.ndarray, trans: np.ndarray, x: np.ndarray) -> None:  # fmt: skip
    moved = [displaced(o, rot[j], trans[j]) for j, o in enumerate(obstacles)]
    ref = cls(robot, moved)
    sd, n = kernel(x)  # type: ignore[operator]
    sd_ref, n_ref = ref(x)
    assert np.abs(sd - sd_ref).max() < 1e-12
    assert np.abs(n - n_ref).max() < 1e-9  # ties at C-space vertices: ≈ 1e-11
    if cls is PlanarClearance:
        assert np.abs(kernel.references - ref.references).max() < 1e-15  # type: ignore[attr-defined]
        one = np.array([[c[0] for c in kernel.components_one(*xi)] for xi in x[:30]])  # type: ignore[attr-defined]
        assert np.abs(one - sd[:30]).max() < 1e-15


@pytest.mark.parametrize("robot", ROBOTS_2D, ids=["tilted_box", "box", "capsule"])
@pytest.mark.parametrize("cls", [PlanarClearance, TranslationalClearance])
def test_2d_displacements_equal_rebuilt_kernel(robot: ConvexHull, cls: type) -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.2, 1.2, (300, 2))
    kernel = cls(robot, OBSTACLES_2D)
    for rotate in (False, True, False, True):
        rot, trans = poses(rng, len(OBSTACLES_2D), 2, rotate)
        kernel.set_displacements(rot, trans)
        assert_matches_rebuilt(kernel, cls, robot, OBSTACLES_2D, rot, trans, x)
    # Back to the identity: the scene-file kernel.
    eye = np.broadcast_to(np.eye(2), (len(OBSTACLES_2D), 2, 2))
    kernel.set_displacements(eye, np.zeros((len(OBSTACLES_2D), 2)))
    sd, _ = kernel(x)
    assert np.abs(sd - cls(robot, OBSTACLES_2D)(x)[0]).max() < 1e-12


@pytest.mark.parametrize("robot", ROBOTS_3D, ids=["box", "sphere"])
def test_3d_displacements_equal_rebuilt_kernel(robot: ConvexHull) -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.2, 1.2, (200, 3))
    kernel = TranslationalClearance(robot, OBSTACLES_3D)
    for rotate in (False, True, False):
        rot, trans = poses(rng, len(OBSTACLES_3D), 3, rotate)
        kernel.set_displacements(rot, trans)
        assert_matches_rebuilt(kernel, TranslationalClearance, robot, OBSTACLES_3D, rot, trans, x)
    assert np.allclose(kernel.obstacles[0].world_core, OBSTACLES_3D[0].core + trans[0])
    assert len(kernel.minkowski) == len(OBSTACLES_3D)


@pytest.mark.parametrize("cls", [PlanarClearance, TranslationalClearance])
def test_bad_displacements_leave_the_kernel_unchanged(cls: type) -> None:
    robot = ROBOTS_2D[0]
    kernel = cls(robot, OBSTACLES_2D)
    n = len(OBSTACLES_2D)
    rot, trans = poses(np.random.default_rng(2), n, 2, True)
    kernel.set_displacements(rot, trans)
    x = np.random.default_rng(3).uniform(0, 1, (50, 2))
    before = kernel(x)[0].copy()
    shear = rot.copy()
    shear[2, 0, 1] += 1e-6
    reflect = rot.copy()
    reflect[1] = np.diag([1.0, -1.0])
    nan_t = trans.copy()
    nan_t[3, 1] = np.nan
    bad = [
        (rot[:-1], trans, "shape"),
        (rot, trans[:, :1], "shape"),
        (shear, trans, "obstacle 2: the matrix is not a rotation"),
        (reflect, trans, "obstacle 1: the matrix is not a rotation"),
        (rot, nan_t, "obstacle 3: rotation or translation is not finite"),
    ]
    for r, t, match in bad:
        with pytest.raises(GeometryError, match=match):
            kernel.set_displacements(r, t)
        assert np.array_equal(kernel(x)[0], before)


def test_copy_is_independent() -> None:
    rng = np.random.default_rng(4)
    kernel = PlanarClearance(ROBOTS_2D[0], OBSTACLES_2D)
    rot, trans = poses(rng, len(OBSTACLES_2D), 2, True)
    kernel.set_displacements(rot, trans)
    twin = kernel.copy()
    x = rng.uniform(0, 1, (100, 2))
    assert np.array_equal(twin(x)[0], kernel(x)[0])
    rot2, trans2 = poses(rng, len(OBSTACLES_2D), 2, True)
    twin.set_displacements(rot2, trans2)
    assert_matches_rebuilt(kernel, PlanarClearance, ROBOTS_2D[0], OBSTACLES_2D, rot, trans, x)
    assert_matches_rebuilt(twin, PlanarClearance, ROBOTS_2D[0], OBSTACLES_2D, rot2, trans2, x)


def test_plain_python_merge_equals_compiled() -> None:
    kernel = PlanarClearance(ROBOTS_2D[0], OBSTACLES_2D)
    rot, trans = poses(np.random.default_rng(5), len(OBSTACLES_2D), 2, True)
    kernel.set_displacements(rot, trans)
    a_v, a_n, a_m, b_v, b_n = kernel._merge  # type: ignore[misc]
    table = np.zeros_like(kernel._table)
    counts = np.zeros_like(kernel._counts)
    refs = np.zeros_like(kernel.references)
    plain = getattr(displace.merge_polygons, "py_func", displace.merge_polygons)
    plain(a_v, a_n, a_m, b_v, b_n, rot, trans, table, counts, kernel._base_references, refs)
    assert np.array_equal(table, kernel._table) and np.array_equal(counts, kernel._counts)
    assert np.array_equal(refs, kernel.references)


def test_numpy_translation_path_equals_rebuilt(monkeypatch: pytest.MonkeyPatch) -> None:
    from lyapunov_policy.scene import clearance

    monkeypatch.setattr(clearance, "HAVE_NUMBA", False)
    rng = np.random.default_rng(6)
    x = rng.uniform(-0.2, 1.2, (200, 2))
    kernel = PlanarClearance(ROBOTS_2D[1], OBSTACLES_2D)
    for rotate in (False, True, False):
        rot, trans = poses(rng, len(OBSTACLES_2D), 2, rotate)
        kernel.set_displacements(rot, trans)
        assert_matches_rebuilt(kernel, PlanarClearance, ROBOTS_2D[1], OBSTACLES_2D, rot, trans, x)


def test_pickled_kernel_keeps_moving() -> None:
    import pickle

    rng = np.random.default_rng(7)
    kernel = PlanarClearance(ROBOTS_2D[0], OBSTACLES_2D)
    kernel.set_displacements(*poses(rng, len(OBSTACLES_2D), 2, True))
    restored = pickle.loads(pickle.dumps(kernel))
    rot, trans = poses(rng, len(OBSTACLES_2D), 2, True)
    restored.set_displacements(rot, trans)
    x = rng.uniform(0, 1, (100, 2))
    assert_matches_rebuilt(restored, PlanarClearance, ROBOTS_2D[0], OBSTACLES_2D, rot, trans, x)
