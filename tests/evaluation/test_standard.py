"""The standard LASA definitions (evaluation/standard.py): planted values, the differences
from the library's own metrics, the Euler protocol and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy.errors import MetricsError
from lyapunov_policy.evaluation.metrics import dtw_distance, swept_error_area
from lyapunov_policy.evaluation.standard import (
    clfdm_swept_area,
    dtw_per_sample,
    euler_rollouts,
    standard_errors,
)


def _line(n: int, offset: float = 0.0) -> np.ndarray:
    t = np.linspace(0.0, 10.0, n)
    return np.stack([t, np.full(n, offset)], axis=1)


def test_dtw_per_sample_of_a_shifted_line_is_the_shift():
    a, b = _line(50, 0.3), _line(50)
    assert dtw_per_sample(a, b) == pytest.approx(0.3, rel=1e-12)
    assert dtw_per_sample(b, b) == 0.0


def test_dtw_per_sample_divides_the_path_cost_by_the_demo_length():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(30, 2)), rng.normal(size=(40, 2))
    total = dtw_distance(a, b, normalize="none")
    assert dtw_per_sample(a, b) == pytest.approx(total / 40, rel=1e-12)
    # the library's definition divides by the path length L* >= max(n, m) = N here
    assert dtw_distance(a, b) <= dtw_per_sample(a, b) + 1e-12


def test_clfdm_area_of_parallel_segments_is_length_times_gap():
    r, d = _line(11, 0.5), _line(11)
    assert clfdm_swept_area(r, d) == pytest.approx(10.0 * 0.5, rel=1e-12)
    assert clfdm_swept_area(d, d) == 0.0


def test_a_crossing_gives_the_lobe_difference_not_the_sum():
    # the rollout crosses the demo between the two samples: a bow tie
    r = np.array([[0.0, 1.0], [2.0, -0.5]])
    d = np.array([[0.0, 0.0], [2.0, 0.0]])
    lobes = swept_error_area(r, d)  # the library's: both lobes
    signed = clfdm_swept_area(r, d)
    # x at t = 2/3: lobes 1·(4/3)/2 = 2/3 and 0.5·(2/3)/2 = 1/6
    assert lobes == pytest.approx(2 / 3 + 1 / 6, rel=1e-12)
    assert signed == pytest.approx(2 / 3 - 1 / 6, rel=1e-12)


def test_clfdm_area_pads_the_shorter_curve_with_its_last_point():
    d = _line(11)
    r = np.stack([np.linspace(0, 10, 6), np.ones(6)], axis=1)  # 6 points, then stays
    padded = np.vstack([r, np.repeat(r[-1:], 5, axis=0)])
    assert clfdm_swept_area(r, d) == pytest.approx(clfdm_swept_area(padded, d), rel=1e-12)


def test_standard_errors_and_2d_only_area():
    errs = standard_errors(_line(20, 0.2), _line(20))
    assert errs["dtw_n"] == pytest.approx(0.2) and errs["frechet"] == pytest.approx(0.2)
    assert errs["swept_area"] == pytest.approx(2.0)
    three = np.zeros((5, 3))
    assert np.isnan(standard_errors(three, three)["swept_area"])
    with pytest.raises(MetricsError, match="2D only"):
        clfdm_swept_area(three, three)


def test_euler_rollouts_have_each_demo_length_and_step():
    def field(x: np.ndarray) -> np.ndarray:
        return -x  # x(t) = x0 · (1 − dt)^n under Euler

    starts = np.array([[1.0, 0.0], [0.0, 2.0]])
    runs = euler_rollouts(field, starts, [0.1, 0.2], [5, 3])
    assert [len(r) for r in runs] == [5, 3]
    np.testing.assert_allclose(runs[0][:, 0], 0.9 ** np.arange(5), rtol=1e-14)
    np.testing.assert_allclose(runs[1][:, 1], 2.0 * 0.8 ** np.arange(3), rtol=1e-14)
    np.testing.assert_array_equal(runs[0][0], starts[0])


def test_euler_rollouts_bad_input():
    def field(x: np.ndarray) -> np.ndarray:
        return x

    with pytest.raises(MetricsError, match="one dt and one length"):
        euler_rollouts(field, np.zeros((2, 2)), [0.1], [3, 3])
    with pytest.raises(MetricsError, match="dt must be > 0"):
        euler_rollouts(field, np.zeros((1, 2)), [0.0], [3])

    def bad(x: np.ndarray) -> np.ndarray:
        return np.full_like(x, np.nan)

    with pytest.raises(MetricsError, match="not finite at step 1"):
        euler_rollouts(bad, np.zeros((1, 2)), [0.1], [3])
