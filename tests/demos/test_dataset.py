"""Demonstrations dataset: validation, round trip, splitting."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import DatasetError, Demonstrations, load_demonstrations


def make(k=5, n=11, d=2, seed=0):
    rng = np.random.default_rng(seed)
    goal = np.zeros(d)
    trajs = []
    for _ in range(k):
        start = rng.uniform(-1, 1, size=d)
        s = np.linspace(0, 1, n)[:, None]
        p = (1 - s) * start + s * goal
        v = np.vstack([np.diff(p, axis=0) / 0.1, np.zeros((1, d))])
        trajs.append((p, v))
    return Demonstrations.from_trajectories(trajs, goal, 0.1, metadata={"seed": seed})


def test_round_trip(tmp_path):
    demos = make()
    path = demos.save(tmp_path / "d.npz", extra_field=np.arange(3))
    back = load_demonstrations(path)
    np.testing.assert_array_equal(back.positions, demos.positions)
    np.testing.assert_array_equal(back.lengths, demos.lengths)
    assert back.dt == demos.dt and back.metadata == {"seed": 0}
    assert not list(tmp_path.glob(".d.npz*"))  # no temp file left behind


def test_pairs_stay_within_trajectories():
    demos = make(k=3, n=4)
    x0, x1, v = demos.pairs()
    assert len(x0) == 3 * 3
    np.testing.assert_allclose(x1 - x0, v * demos.dt)


def test_split_is_by_whole_trajectories_and_seeded():
    demos = make(k=10)
    tr, va = demos.split(0.3, seed=1)
    assert tr.n_trajectories == 7 and va.n_trajectories == 3
    starts = {tuple(s) for s in demos.starts}
    assert {tuple(s) for s in tr.starts} | {tuple(s) for s in va.starts} == starts
    tr2, _ = demos.split(0.3, seed=1)
    np.testing.assert_array_equal(tr.positions, tr2.positions)
    tr3, _ = demos.split(0.3, seed=2)
    assert not np.array_equal(tr.starts, tr3.starts)


@pytest.mark.parametrize(
    ("mutate", "pattern"),
    [
        (lambda p, v, n: (p, v[:-1], n), "velocities have shape"),
        (lambda p, v, n: (p, v, n + 1), "lengths sum"),
        (lambda p, v, n: (p, np.where(np.arange(len(v))[:, None] == 3, np.nan, v), n), "row 3"),
        (lambda p, v, n: (p[:0], v[:0], n[:0]), "empty"),
        (lambda p, v, n: (p[:1], v[:1], np.array([1])), "needs >= 2"),
    ],
)
def test_invalid_datasets_raise(mutate, pattern):
    demos = make(k=2, n=5)
    p, v, n = mutate(demos.positions, demos.velocities, demos.lengths)
    with pytest.raises(DatasetError, match=pattern):
        Demonstrations(p, v, n, demos.goal, demos.dt)


def test_goal_tolerance_check():
    demos = make(k=2, n=5)
    p = demos.positions.copy()
    p[-1] += 0.5
    with pytest.raises(DatasetError, match=r"demonstration 1 ends 0\.7071"):
        Demonstrations(p, demos.velocities, demos.lengths, demos.goal, 0.1, goal_tolerance=1e-3)
    np.testing.assert_allclose(demos.end_errors(), 0.0)
    bad = Demonstrations(p, demos.velocities, demos.lengths, demos.goal, 0.1)
    np.testing.assert_allclose(bad.end_errors(), [0.0, np.sqrt(0.5)])


def test_corrupt_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="cannot read"):
        load_demonstrations(bad)
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(DatasetError, match="missing positions"):
        load_demonstrations(tmp_path / "other.npz")
