"""Bad dataset files: each is refused with a DatasetError naming the file and the problem.

Each case writes a valid dataset, edits its arrays, saves them with ``np.savez`` and asserts the
error class, the message and that the file is unchanged. Nothing is ever unpickled.
"""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from lyapunov_policy import limits
from lyapunov_policy.demos.dataset import Demonstrations, load_demonstrations
from lyapunov_policy.errors import DatasetError
from lyapunov_policy.scene.scene import load_scene


def _arrays() -> dict[str, np.ndarray]:
    s = np.linspace(0, 1, 5)[:, None]
    p = np.vstack([(1 - s) * [0.5, 0.5] + s * [0.9, 0.1], (1 - s) * [0.2, 0.8] + s * [0.9, 0.1]])
    v = np.vstack([np.diff(p[:5], axis=0) / 0.1, [[0, 0]], np.diff(p[5:], axis=0) / 0.1, [[0, 0]]])
    return {
        "positions": p,
        "velocities": v,
        "lengths": np.array([5, 5]),
        "goal": np.array([0.9, 0.1]),
        "dt": np.float64(0.1),
        "scene": np.str_(load_scene("hallway").source),
        "metadata": np.str_(json.dumps({"seed": 0})),
    }


def _edit(**changes):
    def apply(a):
        for k, v in changes.items():
            if v is None:
                a.pop(k)
            else:
                a[k] = v(a) if callable(v) else v
        return a

    return apply


CASES = [
    ("missing-positions", _edit(positions=None), "missing positions"),
    ("complex-positions", _edit(positions=lambda a: a["positions"] + 1j), "real numbers"),
    ("string-positions", _edit(positions=np.array([["a", "b"]] * 10)), "real numbers"),
    ("bool-velocities", _edit(velocities=lambda a: a["velocities"] > 0), "real numbers"),
    ("positions-1d", _edit(positions=lambda a: a["positions"].ravel()), "shape \\(M, d\\)"),
    (
        "nan-positions",
        _edit(positions=lambda a: np.where(a["positions"] > 0.85, np.nan, a["positions"])),
        "NaN",
    ),
    ("inf-velocities", _edit(velocities=lambda a: a["velocities"] + np.inf), "NaN or infinite"),
    ("huge-positions", _edit(positions=lambda a: a["positions"] * 1e300), "limit"),
    ("velocities-shape", _edit(velocities=lambda a: a["velocities"][:-1]), "velocities have shape"),
    ("lengths-float", _edit(lengths=np.array([5.0, 5.0])), "integer"),
    ("lengths-sum", _edit(lengths=np.array([5, 4])), "sum to 9"),
    ("lengths-negative", _edit(lengths=np.array([12, -2])), "12 points but there are 10 rows"),
    ("lengths-huge", _edit(lengths=np.array([2**62, 2**62])), "rows"),
    ("goal-shape", _edit(goal=np.zeros(3)), "goal has shape"),
    ("dt-zero", _edit(dt=np.float64(0.0)), "dt must be"),
    ("dt-huge", _edit(dt=np.float64(5.9e298)), "dt must be a number in"),
    ("dt-array", _edit(dt=np.array([0.1, 0.2])), "dt must be one real number"),
    ("dt-string", _edit(dt=np.str_("0.1")), "dt must be one real number"),
    ("dt-complex", _edit(dt=np.complex128(0.1 + 1j)), "dt must be one real number"),
    ("metadata-not-json", _edit(metadata=np.str_("{bad")), "not valid JSON"),
    ("metadata-list", _edit(metadata=np.str_("[1, 2]")), "JSON object"),
    ("metadata-nan", _edit(metadata=np.str_('{"a": NaN}')), "strict JSON"),
    ("metadata-deep", _edit(metadata=np.str_("[" * 100_000 + "]" * 100_000)), "nested too deeply"),
    ("metadata-array", _edit(metadata=np.array(["{}", "{}"])), "metadata must be one string"),
    ("scene-bad", _edit(scene=np.str_("dimension = 2.0")), "stored scene is not valid"),
    ("scene-3d", _edit(scene=np.str_(load_scene("shelf").source)), "2D but its stored scene"),
    ("scene-number", _edit(scene=np.float64(1.0)), "scene must be one string"),
    (
        "too-many-columns",
        _edit(
            positions=np.zeros((10, 40)),
            velocities=np.zeros((10, 40)),
            goal=np.zeros(40),
            scene=np.str_(""),
        ),
        "columns, more than the limit",
    ),
]


@pytest.mark.parametrize(("edit", "pattern"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_dataset_is_refused(tmp_path, edit, pattern):
    path = tmp_path / "d.npz"
    np.savez(path, **edit(_arrays()))
    before = path.read_bytes()
    with pytest.raises(DatasetError, match=pattern) as info:
        load_demonstrations(path)
    assert str(path) in str(info.value)
    assert path.read_bytes() == before


def test_valid_arrays_load(tmp_path):
    path = tmp_path / "d.npz"
    np.savez(path, **_arrays())
    demos = load_demonstrations(path)
    assert demos.n_trajectories == 2 and demos.metadata == {"seed": 0}


def test_pickled_object_array_is_never_unpickled(tmp_path):
    path = tmp_path / "d.npz"
    a = _arrays()
    a["positions"] = np.array([object()] * 10, dtype=object)
    np.savez(path, **a)
    with pytest.raises(DatasetError, match="cannot read"):
        load_demonstrations(path)


def test_array_larger_than_the_limit_is_refused_from_its_header(tmp_path):
    path = tmp_path / "d.npz"
    np.savez(path, **_arrays())
    # Rewrite the positions header to claim a huge shape without storing the data.
    shape = (limits.MAX_DATASET_BYTES // 8, 2)
    header = np.lib.format.header_data_from_array_1_0(np.zeros((1, 2)))
    header["shape"] = shape
    with zipfile.ZipFile(path, "a") as z:
        with z.open("big.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, header)
    # Load only picks the known names: rename by rebuilding the archive with 'positions' huge.
    out = tmp_path / "e.npz"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.namelist():
            if item == "positions.npy":
                continue
            data = src.read(item)
            dst.writestr("positions.npy" if item == "big.npy" else item, data)
    with pytest.raises(DatasetError, match="more than the limit"):
        load_demonstrations(out)


@pytest.mark.parametrize(
    ("content", "pattern"),
    [(b"not a zip", "cannot read"), (b"", "cannot read")],
    ids=["text", "empty"],
)
def test_not_an_npz(tmp_path, content, pattern):
    path = tmp_path / "d.npz"
    path.write_bytes(content)
    with pytest.raises(DatasetError, match=pattern):
        load_demonstrations(path)
    assert path.read_bytes() == content


def test_directory_and_missing_file(tmp_path):
    with pytest.raises(DatasetError, match="is a directory"):
        load_demonstrations(tmp_path)
    with pytest.raises(DatasetError, match="no such file"):
        load_demonstrations(tmp_path / "missing.npz")


def test_constructor_refuses_complex():
    a = _arrays()
    with pytest.raises(DatasetError, match="real numbers"):
        Demonstrations(a["positions"] * 1j, a["velocities"], a["lengths"], a["goal"], 0.1)
