"""Collecting demonstrations: serial, process pool and Dask back ends, failures, files (the CLI's
collect and plot-demos are tested in tests/test_cli.py)."""

from __future__ import annotations

import numpy as np
import pytest

from lyapunov_policy import __version__, load_demonstrations, load_scene, parse_scene
from lyapunov_policy.demos.collect import CollectionError, collect, select_starts
from lyapunov_policy.demos.trajopt import NO_PATH, StartError, TrajOptError, get_planner
from tests.scenes import DIVIDED


def dense_clearance(scene, positions, per_segment=50):
    """Exact NumPy signed distance on dense samples of every segment."""
    t = np.linspace(0.0, 1.0, per_segment + 1)[:, None, None]
    pts = positions[:-1][None] + t * (positions[1:] - positions[:-1])[None]
    return scene.min_distance(pts.reshape(-1, scene.dimension))


@pytest.fixture(scope="module")
def hallway():
    return load_scene("hallway")


@pytest.fixture(scope="module")
def serial(hallway):
    return collect(hallway, workers=1, limit=4, progress=False)


def test_serial_collection_builds_a_verified_dataset(hallway, serial):
    n = hallway.demonstrations.via_points
    assert serial.n_trajectories == 4
    np.testing.assert_array_equal(serial.lengths, [n + 1] * 4)
    np.testing.assert_array_equal(serial.goal, hallway.goal)
    np.testing.assert_allclose(serial.starts, select_starts(hallway, None, 4))
    assert serial.scene == hallway.source
    planner = get_planner(hallway)
    assert serial.dt == pytest.approx(planner.duration_for(select_starts(hallway, None, 4)) / n)
    for pos, vel in serial.trajectories():
        np.testing.assert_allclose(pos[-1], hallway.goal)
        np.testing.assert_array_equal(vel[-1], 0.0)
        np.testing.assert_allclose(vel[:-1], np.diff(pos, axis=0) / serial.dt)
        assert dense_clearance(hallway, pos, 50).min() >= hallway.safety_distance - 1e-6
    meta = serial.metadata
    assert meta["n_starts"] == 4 and meta["n_solved"] == 4 and meta["n_failed"] == 0
    assert meta["failures"] == [] and meta["backend"] == "serial"
    assert meta["library_version"] == __version__ and meta["scene_name"] == "hallway"
    assert meta["formulation"] == "segment" and meta["settings"]["formulation"] == "segment"
    assert meta["min_clearance"] >= hallway.safety_distance - 1e-6
    assert 0 < meta["timing"]["solve_time_median"] <= meta["timing"]["wall_time"]
    assert meta["timing"]["iterations_median"] >= 1
    assert 0 < meta["timing"]["cpu_time_total"]


def test_dt_comes_from_the_longest_path_among_the_starts(hallway):
    far, near = [0.9, 1.0], [0.8, 0.1]
    planner = get_planner(hallway)
    dt_near = planner.duration_for([near]) / planner.N
    dt_both = planner.duration_for([far, near]) / planner.N
    assert dt_both > 2 * dt_near  # the top corridor is much farther from the goal


def test_process_pool_matches_serial(hallway, serial):
    pool = collect(hallway, workers=2, limit=4, progress=False)
    assert pool.metadata["backend"] == "process" and pool.metadata["workers"] == 2
    np.testing.assert_array_equal(pool.lengths, serial.lengths)
    np.testing.assert_allclose(pool.positions, serial.positions, atol=1e-9)
    assert pool.dt == serial.dt


def test_dask_local_cluster_matches_serial(hallway, serial):
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        by_address = collect(hallway, scheduler=cluster.scheduler_address, limit=4, progress=False)
        by_client = collect(hallway, scheduler=client, limit=2, progress=False)
        assert client.status == "running"  # a Client we were given stays open
    assert by_address.metadata["backend"] == "dask"
    np.testing.assert_allclose(by_address.positions, serial.positions, atol=1e-9)
    assert by_client.n_trajectories == 2


def test_failures_are_reported_not_dropped(capsys):
    scene = parse_scene(DIVIDED)
    starts = [[0.7, 0.1], [0.1, 0.5], [0.7, 0.9], [0.2, 0.2]]  # two behind the divider
    demos = collect(scene, starts=starts, workers=1, progress=False)
    assert demos.n_trajectories == 2
    meta = demos.metadata
    assert meta["n_failed"] == 2 and meta["n_solved"] == 2 and meta["n_starts"] == 4
    assert [f["start"] for f in meta["failures"]] == [[0.1, 0.5], [0.2, 0.2]]
    assert {f["status"] for f in meta["failures"]} == {NO_PATH}
    assert meta["statuses"] == {"Solve_Succeeded": 2, NO_PATH: 2}
    err = capsys.readouterr().err
    assert "2 of 4 starts failed" in err and "[0.1, 0.5]" in err and "[0.2, 0.2]" in err
    with pytest.raises(CollectionError, match="none of the 1 starts"):
        collect(scene, starts=[[0.1, 0.5]], workers=1, progress=False)


def test_an_unexpected_error_in_one_solve_does_not_end_the_collection(hallway, monkeypatch):
    from lyapunov_policy.demos.trajopt import Planner

    real_plan = Planner.plan

    def flaky(self, start, dt=None):
        if np.allclose(start, [0.1, 0.1]):
            raise RuntimeError("boom")
        return real_plan(self, start, dt)

    monkeypatch.setattr(Planner, "plan", flaky)
    demos = collect(hallway, starts=[[0.1, 0.1], [0.8, 0.2]], workers=1, progress=False)
    assert demos.n_trajectories == 1
    assert demos.metadata["failures"][0]["status"] == "Error: RuntimeError: boom"


def test_unverified_solutions_are_failures(hallway):
    # Via-point-only constraints cut the corner from this start (see test_trajopt).
    demos = collect(
        hallway, starts=[[0.9, 1.0], [0.1, 0.1]], workers=1, progress=False,
        formulation="via_points",
    )  # fmt: skip
    meta = demos.metadata
    assert meta["n_unverified"] == 1 and meta["n_solver_failed"] == 0
    assert meta["failures"][0]["start"] == [0.9, 1.0]
    assert meta["failures"][0]["reason"].startswith("verification: clearance")
    assert meta["failures"][0]["status"] == "Solve_Succeeded"


def test_bad_starts_and_arguments_raise(hallway):
    with pytest.raises(StartError, match=r"starts\[1\]: start \[0.375, 0.35\]"):
        collect(hallway, starts=[[0.1, 0.1], [0.375, 0.35]], workers=1, progress=False)
    with pytest.raises(StartError, match=r"starts\[0\].*outside the limits"):
        collect(hallway, starts=[[-0.5, 0.1]], workers=1, progress=False)
    with pytest.raises(StartError, match=r"shape \(K, 2\)"):
        collect(hallway, starts=np.zeros((2, 3)), workers=1, progress=False)
    with pytest.raises(TrajOptError, match="workers"):
        collect(hallway, workers=0, limit=1, progress=False)
    with pytest.raises(TrajOptError, match="limit"):
        collect(hallway, limit=0, progress=False)


def test_limit_spreads_the_starts(hallway):
    all_starts = hallway.valid_starts()
    picked = select_starts(hallway, None, 5)
    assert len(picked) == 5
    np.testing.assert_array_equal(picked[0], all_starts[0])
    np.testing.assert_array_equal(picked[-1], all_starts[-1])


def test_dataset_round_trip(tmp_path, hallway, serial):
    path = serial.save(tmp_path / "demos.npz")
    back = load_demonstrations(path)
    np.testing.assert_array_equal(back.positions, serial.positions)
    np.testing.assert_array_equal(back.velocities, serial.velocities)
    np.testing.assert_array_equal(back.lengths, serial.lengths)
    assert back.dt == serial.dt and back.metadata == serial.metadata
    assert parse_scene(back.scene).name == "hallway"
    train, val = back.split(0.25, seed=3)
    assert train.n_trajectories == 3 and val.n_trajectories == 1


def test_plot_without_a_stored_scene_and_3d_rejected(tmp_path, serial):
    from lyapunov_policy import DatasetError, Demonstrations
    from lyapunov_policy.plotting.demos import save_demonstrations_plot

    bare = Demonstrations(serial.positions, serial.velocities, serial.lengths, serial.goal, 0.1)
    png = save_demonstrations_plot(bare, tmp_path / "bare.png")
    assert png.read_bytes()[:4] == b"\x89PNG"
    x3 = np.column_stack([serial.positions, np.zeros(len(serial.positions))])
    flat3 = Demonstrations(x3, np.zeros_like(x3), serial.lengths, np.zeros(3), 0.1)
    with pytest.raises(DatasetError, match="2D"):
        save_demonstrations_plot(flat3, tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()
