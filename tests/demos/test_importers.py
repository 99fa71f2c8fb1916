"""Importers of recorded trajectories: arrays with per-trajectory dt, CSV, LASA .mat, HDF5.

Every file is written here (CSV by hand, .mat with scipy.io.savemat, HDF5 with h5py in the
robomimic layout) from planted trajectories, and read back: the positions round-trip exactly,
the velocities are the segment velocities of each trajectory's own time step (0 on the last
row), and ``metadata["dt_per_demo"]`` keeps each step.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io

from lyapunov_policy.demos import importers
from lyapunov_policy.demos.dataset import Demonstrations, load_demonstrations
from lyapunov_policy.errors import DatasetError
from lyapunov_policy.scene.scene import parse_scene
from tests.scenes import block_scene

GOAL = np.array([0.9, 0.5])
DTS = (0.1, 0.05, 0.2)


def planted() -> list[np.ndarray]:
    """Three 2D trajectories of different lengths ending at GOAL."""
    out = []
    for k, n in enumerate((5, 8, 4)):
        s = np.linspace(0.0, 1.0, n)[:, None]
        start = np.array([0.1 + 0.1 * k, 0.2 + 0.2 * k])
        out.append(start + s * (GOAL - start) + 0.05 * np.sin(np.pi * s) * np.array([0, 1]))
    return out


def segment_velocities(p: np.ndarray, dt: float) -> np.ndarray:
    v = np.zeros_like(p)
    v[:-1] = np.diff(p, axis=0) / dt
    return v


def check_planted(d: Demonstrations, dts=DTS) -> None:
    trajs = planted()
    assert d.n_trajectories == len(trajs)
    for k, p in enumerate(trajs):
        pos, vel = d.trajectory(k)
        np.testing.assert_allclose(pos, p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(vel, segment_velocities(p, dts[k]), rtol=1e-9, atol=1e-12)
        assert np.all(vel[-1] == 0.0)
    np.testing.assert_allclose(d.metadata["dt_per_demo"], dts, rtol=1e-12)
    assert d.dt == pytest.approx(np.mean(dts))


# -- arrays -------------------------------------------------------------------------------------


def test_per_trajectory_dt_gives_each_its_own_segment_velocities() -> None:
    d = importers.from_trajectories(Demonstrations, planted(), GOAL, list(DTS))
    check_planted(d)
    np.testing.assert_array_equal(d.goal, GOAL)


def test_times_equal_per_trajectory_dt_and_nonuniform_times_divide_by_each_step() -> None:
    trajs = planted()
    times = [np.arange(len(p)) * h for p, h in zip(trajs, DTS, strict=True)]
    check_planted(importers.from_trajectories(Demonstrations, trajs, GOAL, times=times))
    t = np.array([0.0, 0.1, 0.3, 0.35, 0.6])
    d = importers.from_trajectories(Demonstrations, trajs[:1], GOAL, times=[t])
    _, vel = d.trajectory(0)
    np.testing.assert_allclose(vel[:-1], np.diff(trajs[0], axis=0) / np.diff(t)[:, None])
    assert d.metadata["dt_per_demo"] == [pytest.approx(0.15)]


def test_one_dt_keeps_the_old_contract() -> None:
    """(positions, velocities) pairs and one dt, as Demonstrations.from_trajectories took."""
    trajs = [(p, segment_velocities(p, 0.1)) for p in planted()]
    d = importers.from_trajectories(Demonstrations, trajs, GOAL, 0.1, "", {"seed": 3})
    assert d.dt == 0.1 and d.metadata == {"seed": 3}
    for k, (p, v) in enumerate(trajs):
        np.testing.assert_array_equal(d.trajectory(k)[0], p)
        np.testing.assert_array_equal(d.trajectory(k)[1], v)


def test_goal_defaults_to_the_scene_then_the_mean_end_and_snapping() -> None:
    scene = parse_scene(block_scene(), where="<block>")
    d = importers.from_trajectories(Demonstrations, planted(), dt=0.1, scene=scene)
    np.testing.assert_array_equal(d.goal, scene.goal)
    assert d.scene == scene.source
    noisy = [p + np.array([0.0, 1e-3 * k]) for k, p in enumerate(planted())]
    d = importers.from_trajectories(Demonstrations, noisy, dt=0.1)
    np.testing.assert_allclose(d.goal, GOAL + np.array([0, 1e-3]))  # mean of the ends
    with pytest.raises(DatasetError, match="do not end at the goal"):
        importers.from_trajectories(Demonstrations, noisy, GOAL, 0.1, goal_tolerance=1e-4)
    d = importers.from_trajectories(Demonstrations, noisy, GOAL, 0.1, snap_to_goal=True)
    assert d.end_errors().max() == 0.0
    assert noisy[2][-1, 1] != GOAL[1]  # the caller's arrays are not changed


def test_recorded_velocities_are_used_with_the_last_row_zero() -> None:
    trajs = planted()
    rec = [np.full_like(p, 0.3) for p in trajs]
    d = importers.from_trajectories(Demonstrations, trajs, GOAL, 0.1, velocities=rec)
    _, vel = d.trajectory(1)
    assert np.all(vel[:-1] == 0.3) and np.all(vel[-1] == 0.0)
    assert np.all(rec[1] == 0.3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dt": [0.1, 0.2]}, "2 time steps for 3 trajectories"),
        ({"dt": [0.1, -1.0, 0.2]}, "trajectory 1: dt must be a positive number"),
        ({}, "exactly one of dt"),
        ({"dt": 0.1, "times": [[0, 1]] * 3}, "exactly one of dt"),
        ({"times": [np.zeros(5), np.zeros(8), np.zeros(4)]}, "trajectory 0: times must increase"),
        ({"dt": 0.1, "velocities": [np.zeros((2, 2))] * 3}, "trajectory 0: velocities"),
    ],
)
def test_bad_arguments_raise_dataset_errors(kwargs, match) -> None:
    with pytest.raises(DatasetError, match=match):
        importers.from_trajectories(Demonstrations, planted(), GOAL, **kwargs)


def test_bad_shapes_name_the_trajectory() -> None:
    with pytest.raises(DatasetError, match="trajectory 1: positions have shape"):
        importers.from_trajectories(Demonstrations, [np.zeros((3, 2)), np.zeros((3, 3))], dt=1)
    with pytest.raises(DatasetError, match="no trajectories"):
        importers.from_trajectories(Demonstrations, [], GOAL, 0.1)


def test_an_imported_dataset_saves_and_loads(tmp_path: Path) -> None:
    d = importers.from_trajectories(Demonstrations, planted(), GOAL, list(DTS))
    check_planted(load_demonstrations(d.save(tmp_path / "d.npz")))


# -- CSV ------------------------------------------------------------------------------------------


def write_csv(path: Path, header: list[str], rows: list[list[float]], comment: str = "") -> Path:
    lines = ([f"# {comment}"] if comment else []) + [",".join(header)]
    lines += [",".join(repr(float(v)) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_csv_one_file_with_ids_and_time_stamps(tmp_path: Path) -> None:
    rows = []
    for k, (p, h) in enumerate(zip(planted(), DTS, strict=True)):
        rows += [[k, n * h, *x] for n, x in enumerate(p)]
    f = write_csv(tmp_path / "all.csv", ["trajectory", "t", "x", "y"], rows, "recorded")
    d = importers.from_csv(Demonstrations, f, goal=GOAL)
    check_planted(d)
    assert d.metadata["source"] == [str(f)]


def test_csv_one_file_per_trajectory_with_a_dt_column(tmp_path: Path) -> None:
    for k, (p, h) in enumerate(zip(planted(), DTS, strict=True)):
        rows = [[*x, h] for x in p]
        write_csv(tmp_path / f"demo_{k}.csv", ["x", "y", "dt"], rows)
    check_planted(importers.from_csv(Demonstrations, tmp_path, goal=GOAL))
    files = sorted(tmp_path.glob("*.csv"))
    check_planted(importers.from_csv(Demonstrations, files, goal=GOAL))


def test_csv_named_columns_velocities_and_a_dt_argument(tmp_path: Path) -> None:
    p = planted()[0]
    rows = [[9.0, *x, 1.0, 2.0] for x in p]
    f = write_csv(tmp_path / "one.csv", ["junk", "px", "py", "vx", "vy"], rows)
    d = importers.from_csv(
        Demonstrations, f, position_columns=["px", "py"], velocity_columns=["vx", "vy"], dt=0.1
    )
    pos, vel = d.trajectory(0)
    np.testing.assert_array_equal(pos, p)
    assert np.all(vel[:-1] == [1.0, 2.0]) and np.all(vel[-1] == 0)
    assert d.dt == pytest.approx(0.1)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("x,y\n0,0\n1,1\n", "no time information"),
        ("x,y,t\n0,0,0\n1,oops,1\n", "line 3: not all fields are numbers"),
        ("x,y,t\n0,0,0\n1,1\n", "line 3 has 2 fields"),
        ("x,y,t\n0,0,0\n1,nan,1\n", "line 3: NaN"),
        ("x,y,t\n0,0,0\n", "1 row\\(s\\); a trajectory needs >= 2"),
        ("# only a comment\n", "needs a header line"),
        ("x,x,t\n0,0,0\n1,1,1\n", "repeated column names"),
        ("x,y,t\n0,0,0\n1,1,0\n", "times must increase"),
        ("trajectory,x,y,t\n0,0,0,0\n0,1,1,1\n1,1,1,2\n", "trajectory 1: 1 row"),
        ("x,y,dt\n0,0,0.1\n1,1,0.2\n", "'dt' is not constant"),
    ],
)
def test_bad_csv_files_name_the_file_and_the_problem(tmp_path: Path, text, match) -> None:
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(DatasetError, match=match) as info:
        importers.from_csv(Demonstrations, f)
    assert str(f) in str(info.value)


def test_csv_missing_files_and_columns(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such CSV file"):
        importers.from_csv(Demonstrations, tmp_path / "none.csv")
    with pytest.raises(DatasetError, match=r"holds no \.csv files"):
        importers.from_csv(Demonstrations, tmp_path)
    f = write_csv(tmp_path / "a.csv", ["x", "y", "t"], [[0, 0, 0], [1, 1, 1]])
    with pytest.raises(DatasetError, match="no column 'z'"):
        importers.from_csv(Demonstrations, f, position_columns=["x", "z"])


# -- the LASA .mat layout -------------------------------------------------------------------------


def write_mat(path: Path, with_vel: bool = True) -> Path:
    """The LASA layout: demos = 1×K cell of structs {pos (2, L), t (1, L), vel, dt}."""
    cells = np.empty((1, 3), dtype=object)
    for k, (p, h) in enumerate(zip(planted(), DTS, strict=True)):
        s = {"pos": p.T, "t": np.arange(len(p))[None] * h, "dt": h}
        if with_vel:
            s["vel"] = segment_velocities(p, h).T
        cells[0, k] = s
    scipy.io.savemat(path, {"demos": cells, "dt": np.mean(DTS)})
    return path


@pytest.mark.parametrize("with_vel", [True, False])
def test_lasa_mat_round_trip(tmp_path: Path, with_vel: bool) -> None:
    d = importers.from_lasa_mat(Demonstrations, write_mat(tmp_path / "s.mat", with_vel))
    check_planted(d)
    assert d.metadata["layout"] == "LASA .mat"


def test_lasa_mat_reads_the_real_file_like_load_lasa() -> None:
    from lyapunov_policy.demos.lasa import _dataset_module, load_lasa

    module = _dataset_module()
    f = Path(module.__file__).parent / "resources/LASAHandwritingDataset/DataSet/Angle.mat"
    d = importers.from_lasa_mat(Demonstrations, f, goal=[0.0, 0.0], snap_to_goal=True)
    ref = load_lasa("Angle")
    np.testing.assert_array_equal(d.positions, ref.positions)
    np.testing.assert_allclose(d.velocities, ref.velocities, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d.metadata["dt_per_demo"], ref.metadata["dt_per_demo"])


def test_bad_mat_files(tmp_path: Path) -> None:
    f = tmp_path / "x.mat"
    f.write_text("not a mat file")
    with pytest.raises(DatasetError, match="cannot read as a MATLAB file"):
        importers.from_lasa_mat(Demonstrations, f)
    scipy.io.savemat(f, {"other": np.zeros(3)})
    with pytest.raises(DatasetError, match="no 'demos' cell array"):
        importers.from_lasa_mat(Demonstrations, f)
    cells = np.empty((1, 1), dtype=object)
    cells[0, 0] = {"pos": np.zeros((2, 4))}
    scipy.io.savemat(f, {"demos": cells})
    with pytest.raises(DatasetError, match=r"demos\{1\}: needs 't'"):
        importers.from_lasa_mat(Demonstrations, f)


# -- robomimic HDF5 -------------------------------------------------------------------------------


def write_hdf5(path: Path, control_freq: float | None = 10.0) -> Path:
    """robomimic's layout: data/demo_k/obs/robot0_eef_pos (T, 3), actions (T, 7), the mask."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        if control_freq is not None:
            env = {"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": control_freq}}
            data.attrs["env_args"] = json.dumps(env)
        for k, p in enumerate(planted()):
            p3 = np.column_stack([p, np.full(len(p), 0.8)])
            g = data.create_group(f"demo_{[0, 1, 10][k]}")  # numeric, not lexical, order
            g.create_dataset("obs/robot0_eef_pos", data=p3)
            g.create_dataset("obs/object", data=np.zeros((len(p), 10)))
            g.create_dataset("actions", data=np.full((len(p), 7), 0.5))
            g.attrs["num_samples"] = len(p)
        f.create_dataset("mask/train", data=np.array([b"demo_0", b"demo_10"]))
    return path


def test_hdf5_round_trip_with_control_freq_and_filter_key(tmp_path: Path) -> None:
    f = write_hdf5(tmp_path / "low_dim.hdf5")
    d = importers.from_hdf5(Demonstrations, f, goal=[*GOAL, 0.8])
    assert d.metadata["demos"] == ["demo_0", "demo_1", "demo_10"]
    assert d.dt == pytest.approx(0.1) and d.dimension == 3
    for k, p in enumerate(planted()):
        np.testing.assert_array_equal(d.trajectory(k)[0][:, :2], p)
        np.testing.assert_allclose(d.trajectory(k)[1][:, :2], segment_velocities(p, 0.1))
    train = importers.from_hdf5(Demonstrations, f, filter_key="train")
    assert train.metadata["demos"] == ["demo_0", "demo_10"]
    acts = importers.from_hdf5(Demonstrations, f, velocity_key="actions", dt=0.05)
    assert acts.dt == 0.05 and np.all(acts.trajectory(0)[1][:-1] == 0.5)


def test_bad_hdf5_files(tmp_path: Path) -> None:
    f = write_hdf5(tmp_path / "nofreq.hdf5", control_freq=None)
    with pytest.raises(DatasetError, match=r"no time step.*pass dt="):
        importers.from_hdf5(Demonstrations, f)
    with pytest.raises(DatasetError, match=r"no observation 'eef' \(obs holds: object"):
        importers.from_hdf5(Demonstrations, f, position_key="eef", dt=0.1)
    with pytest.raises(DatasetError, match="no filter key 'mask/valid'"):
        importers.from_hdf5(Demonstrations, f, dt=0.1, filter_key="valid")
    bad = tmp_path / "bad.hdf5"
    bad.write_text("plain text")
    with pytest.raises(DatasetError, match="cannot read as HDF5") as info:
        importers.from_hdf5(Demonstrations, bad)
    assert str(bad) in str(info.value)
    with h5py.File(bad, "w") as h:
        h.create_group("other")
    with pytest.raises(DatasetError, match="no group 'data'"):
        importers.from_hdf5(Demonstrations, bad)
