"""Metrics: closed-form cases, O(nm) Python references, symmetry and input checks."""

from __future__ import annotations

import time
from functools import cache

import numpy as np
import pytest

from lyapunov_policy.errors import MetricsError
from lyapunov_policy.evaluation.metrics import (
    arrival_index,
    compare_trajectories,
    convergence_fraction,
    dtw_distance,
    frechet_distance,
    padded_box,
    padded_grid,
    path_length,
    quadrilateral_areas,
    spurious_attractors,
    swept_error_area,
    unit_vector_mse,
    velocity_rmse,
)


def line(n, start=(0.0, 0.0), end=(1.0, 0.0)):
    s = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - s) * np.asarray(start) + s * np.asarray(end)


# -- references: the textbook O(nm) recursions, cell by cell ------------------------------------


def dtw_reference(a, b):
    """(sum of costs, cells on the path), ties: diagonal, then (1, 0), then (0, 1)."""
    n, m = len(a), len(b)
    acc = np.full((n + 1, m + 1), np.inf)
    cells = np.zeros((n + 1, m + 1), dtype=int)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            options = [(i - 1, j - 1), (i - 1, j), (i, j - 1)]
            pi, pj = min(options, key=lambda o: acc[o])
            acc[i, j] = np.linalg.norm(a[i - 1] - b[j - 1]) + acc[pi, pj]
            cells[i, j] = cells[pi, pj] + 1
    return acc[n, m], cells[n, m]


def frechet_reference(a, b):
    @cache
    def c(i, j):
        d = float(np.linalg.norm(a[i] - b[j]))
        if i == 0 and j == 0:
            return d
        if i == 0:
            return max(c(0, j - 1), d)
        if j == 0:
            return max(c(i - 1, 0), d)
        return max(min(c(i - 1, j), c(i - 1, j - 1), c(i, j - 1)), d)

    return c(len(a) - 1, len(b) - 1)


def winding_area(quad, res=300):
    """∫ |winding number| dA of a closed quadrilateral on a res × res grid (midpoint rule)."""
    lo, hi = quad.min(axis=0), quad.max(axis=0)
    h = (hi - lo) / res
    xs = lo[0] + h[0] * (np.arange(res) + 0.5)
    ys = lo[1] + h[1] * (np.arange(res) + 0.5)
    pts = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    angle = np.zeros(len(pts))
    for k in range(4):
        u, v = quad[k] - pts, quad[(k + 1) % 4] - pts
        angle += np.arctan2(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0], np.sum(u * v, axis=1))
    return float(np.abs(np.round(angle / (2 * np.pi))).sum() * h[0] * h[1])


# -- DTW -------------------------------------------------------------------------------------


def test_dtw_identical_curves_is_zero():
    a = np.cumsum(np.random.default_rng(0).normal(size=(50, 2)), axis=0)
    assert dtw_distance(a, a) == 0.0


def test_dtw_of_shifted_line_is_the_shift():
    a = line(40)
    b = a + np.array([0.0, 0.3])  # perpendicular shift: every aligned pair is 0.3 apart
    assert dtw_distance(a, b) == pytest.approx(0.3, rel=1e-12)
    assert dtw_distance(a, b, normalize="none") == pytest.approx(40 * 0.3, rel=1e-12)


def test_dtw_normalises_by_path_length():
    # a: two points; b: the same two points with the first repeated -> path of 3 cells, cost 0.
    a = np.array([[0.0, 0.0], [1.0, 0.0]])
    b = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    assert dtw_distance(a, b) == 0.0
    # a single point against a curve: the path visits every point of b once.
    p = np.array([[0.0, 0.0]])
    c = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    assert dtw_distance(p, c) == pytest.approx(2.0)
    assert dtw_distance(p, c, normalize="none") == pytest.approx(6.0)


@pytest.mark.parametrize("seed", range(6))
def test_dtw_matches_reference_and_is_symmetric(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(int(rng.integers(1, 12)), 2))
    b = rng.normal(size=(int(rng.integers(1, 12)), 2))
    total, cells = dtw_reference(a, b)
    assert dtw_distance(a, b, normalize="none") == pytest.approx(total, rel=1e-12)
    assert dtw_distance(a, b) == pytest.approx(total / cells, rel=1e-12)
    assert dtw_distance(b, a) == pytest.approx(dtw_distance(a, b), rel=1e-12)


def test_dtw_3d_matches_reference():
    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(9, 3)), rng.normal(size=(6, 3))
    total, cells = dtw_reference(a, b)
    assert dtw_distance(a, b) == pytest.approx(total / cells, rel=1e-12)


def test_dtw_and_frechet_are_fast_on_1000_points():
    rng = np.random.default_rng(1)
    a = np.cumsum(rng.normal(size=(1000, 2)), axis=0)
    b = np.cumsum(rng.normal(size=(1000, 2)), axis=0)
    t0 = time.perf_counter()
    dtw_distance(a, b)
    frechet_distance(a, b)
    elapsed = time.perf_counter() - t0
    assert elapsed < 5.0, f"DTW + Fréchet on 1000 x 1000 took {elapsed:.2f} s"


# -- Fréchet ---------------------------------------------------------------------------------


def test_frechet_of_parallel_segments_is_their_gap():
    a = line(30)
    b = line(30) + np.array([0.0, 0.5])
    assert frechet_distance(a, b) == pytest.approx(0.5, rel=1e-12)
    # coarser sampling of the same parallel segment: between the gap and the gap plus half
    # a coarse step, and exactly what the cell-by-cell recursion gives
    coarse = line(7) + np.array([0.0, 0.5])
    f = frechet_distance(a, coarse)
    assert 0.5 < f < np.hypot(0.5, 1 / 12)
    assert f == pytest.approx(frechet_reference(a, coarse), rel=1e-12)


def test_frechet_of_reversed_curve_couples_the_endpoints():
    a = line(21)
    assert frechet_distance(a, a[::-1]) == pytest.approx(1.0)  # first with last: 1 apart
    assert frechet_distance(a, a) == 0.0


@pytest.mark.parametrize("seed", range(6))
def test_frechet_matches_reference_and_is_symmetric(seed):
    rng = np.random.default_rng(100 + seed)
    a = rng.normal(size=(int(rng.integers(1, 12)), 2))
    b = rng.normal(size=(int(rng.integers(1, 12)), 2))
    ref = frechet_reference(a, b)
    assert frechet_distance(a, b) == pytest.approx(ref, rel=1e-12)
    assert frechet_distance(b, a) == pytest.approx(ref, rel=1e-12)
    assert frechet_distance(a, b) >= max(np.linalg.norm(a[0] - b[0]), np.linalg.norm(a[-1] - b[-1]))


# -- swept error area ------------------------------------------------------------------------


def test_sea_of_rectangular_gap_is_its_area():
    a = line(11, (0.0, 0.0), (2.0, 0.0))
    b = line(11, (0.0, 0.25), (2.0, 0.25))
    assert swept_error_area(a, b) == pytest.approx(2.0 * 0.25, rel=1e-12)
    assert swept_error_area(b, a) == pytest.approx(0.5, rel=1e-12)
    assert swept_error_area(a, a) == 0.0


def test_sea_pads_the_shorter_curve_with_its_last_point():
    demo = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    rollout = np.array([[0.0, 1.0], [1.0, 1.0]])  # padded to [[0,1],[1,1],[1,1]]
    assert swept_error_area(rollout, demo) == pytest.approx(1.0)
    # a rollout stuck at its start sweeps the triangle fan to every demo point
    stuck = np.array([[0.0, 1.0]])
    fan = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert swept_error_area(stuck, fan) == pytest.approx(0.5 + 0.5)


def test_sea_counts_both_lobes_of_a_crossing():
    # rollout and demonstration cross between t0 and t1: shoelace would give 0.
    r = np.array([[0.0, 0.0], [1.0, 1.0]])
    d = np.array([[0.0, 1.0], [1.0, 0.0]])
    assert swept_error_area(r, d) == pytest.approx(0.5)
    # the connecting segments cross instead (the rollout runs the other way)
    r2 = np.array([[0.0, 0.0], [1.0, 0.0]])
    d2 = np.array([[1.0, 1.0], [0.0, 1.0]])
    assert swept_error_area(r2, d2) == pytest.approx(0.5)


def test_quadrilateral_areas_match_winding_integral():
    rng = np.random.default_rng(3)
    quads = rng.uniform(-1, 1, size=(25, 4, 2))  # convex, concave and bow-tie cases
    areas = quadrilateral_areas(quads[:, 0], quads[:, 1], quads[:, 2], quads[:, 3])
    reference = np.array([winding_area(q) for q in quads])
    np.testing.assert_allclose(areas, reference, rtol=0.03, atol=1e-3)


def test_quadrilateral_area_of_concave_shape():
    # an arrowhead: (0,0) (2,1) (0,2) (1,1) has area 1 (the triangle 2 minus the notch 1)
    q = [np.array([p]) for p in ([0.0, 0.0], [2.0, 1.0], [0.0, 2.0], [1.0, 1.0])]
    assert quadrilateral_areas(*q)[0] == pytest.approx(1.0)


def test_sea_rejects_non_2d():
    with pytest.raises(MetricsError, match="2D"):
        swept_error_area(np.zeros((3, 3)), np.zeros((3, 3)))


# -- velocity metrics ------------------------------------------------------------------------


def test_unit_vector_mse_closed_forms():
    v = np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 3.0]])
    assert unit_vector_mse(v, -v) == pytest.approx(4.0)
    assert unit_vector_mse(5 * v, v) == pytest.approx(0.0, abs=1e-15)  # scale-invariant
    perp = np.array([[0.0, 1.0]])
    assert unit_vector_mse(perp, np.array([[7.0, 0.0]])) == pytest.approx(2.0)


def test_unit_vector_mse_skips_zero_vectors():
    pred = np.array([[1.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    true = np.array([[-1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    terms = unit_vector_mse(pred, true, per_sample=True)
    assert np.isnan(terms[1]) and terms[0] == pytest.approx(4.0) and terms[2] == 0.0
    assert unit_vector_mse(pred, true) == pytest.approx(2.0)  # mean of 4 and 0
    assert np.isnan(unit_vector_mse(np.zeros((2, 2)), np.ones((2, 2))))


def test_velocity_rmse():
    true = np.zeros((4, 2))
    pred = np.array([[3.0, 4.0], [3.0, 4.0], [0.0, 0.0], [0.0, 0.0]])  # errors 5, 5, 0, 0
    assert velocity_rmse(pred, true) == pytest.approx(np.sqrt(12.5))
    assert velocity_rmse(true, true) == 0.0


def test_velocity_metrics_reject_mismatched_shapes():
    with pytest.raises(MetricsError, match="shape"):
        velocity_rmse(np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(MetricsError, match="NaN"):
        unit_vector_mse(np.array([[np.nan, 0.0]]), np.ones((1, 2)))


# -- rollouts from many starts ---------------------------------------------------------------


def test_padded_grid_covers_the_padded_box():
    pts = np.array([[0.0, 0.0], [10.0, 2.0], [4.0, -2.0]])
    lo, hi = padded_box(pts, pad=0.1)
    np.testing.assert_allclose(lo, [-1.0, -2.4])
    np.testing.assert_allclose(hi, [11.0, 2.4])
    g = padded_grid(pts, n=16, pad=0.1)
    assert g.shape == (256, 2)
    np.testing.assert_allclose(g.min(axis=0), lo)
    np.testing.assert_allclose(g.max(axis=0), hi)
    assert len(np.unique(g[:, 0])) == 16 and len(np.unique(g[:, 1])) == 16
    with pytest.raises(MetricsError, match="n must be"):
        padded_grid(pts, n=1)


def test_padded_box_of_a_flat_set_is_not_degenerate():
    lo, hi = padded_box(np.array([[0.0, 1.0], [4.0, 1.0]]), pad=0.25)
    np.testing.assert_allclose(lo, [-1.0, 0.0])
    np.testing.assert_allclose(hi, [5.0, 2.0])


def test_spurious_attractors_and_convergence():
    final = np.array([[0.0, 0.0], [0.05, 0.0], [1.0, 0.0], [0.0, -0.2]])
    vel = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, -3.0]])
    res = spurious_attractors(final, [0.0, 0.0], 0.1, final_velocities=vel, speed_tolerance=1e-3)
    assert res.count == 2 and res.fraction == 0.5
    assert res.indices.tolist() == [2, 3]
    assert res.stalled == 1  # index 2 has stopped, index 3 is still moving
    assert convergence_fraction(final, [0.0, 0.0], 0.1) == 0.5
    assert res.as_dict()["max_distance"] == pytest.approx(1.0)
    with pytest.raises(MetricsError, match="tolerance"):
        spurious_attractors(final, [0.0, 0.0], 0.0)
    with pytest.raises(MetricsError, match="target"):
        convergence_fraction(final, [0.0, 0.0, 0.0], 0.1)


def test_arrival_index_and_path_length():
    traj = line(11, (1.0, 0.0), (0.0, 0.0))  # x = 1.0, 0.9, ..., 0.0
    assert arrival_index(traj, [0.0, 0.0], 0.25) == 8  # x = 0.2 is the first within 0.25
    batch = np.stack([traj, traj + 5.0])
    assert arrival_index(batch, [0.0, 0.0], 0.25).tolist() == [8, -1]
    assert path_length(traj) == pytest.approx(1.0)


def test_compare_trajectories_bundles_the_three():
    a = line(20)
    b = a + np.array([0.0, 0.1])
    e = compare_trajectories(a, b)
    assert e.dtw == pytest.approx(0.1) and e.frechet == pytest.approx(0.1)
    assert e.swept_area == pytest.approx(0.1)
    assert set(e.as_dict()) == {"dtw", "swept_area", "frechet"}
    assert np.isnan(compare_trajectories(np.zeros((3, 3)), np.ones((3, 3))).swept_area)


def test_curve_checks_name_the_problem():
    with pytest.raises(MetricsError, match="dimension"):
        dtw_distance(np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(MetricsError, match=r"shape \(n, d\)"):
        frechet_distance(np.zeros(3), np.zeros((3, 1)))
    with pytest.raises(MetricsError, match="normalize"):
        dtw_distance(np.zeros((3, 2)), np.zeros((3, 2)), normalize="demo")
