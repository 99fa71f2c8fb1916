"""Bad scene files and hulls: each is refused with the library's error naming the problem.

One table of bad inputs (docs/limits.md): each case edits a valid scene, asserts the error class
and a message naming the key and the problem, and that the file is unchanged. Inputs that once
hung (a sliver that made Qhull loop) run in a subprocess under a timeout.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lyapunov_policy import limits
from lyapunov_policy.errors import GeometryError, SceneError
from lyapunov_policy.scene.distance import signed_distance
from lyapunov_policy.scene.hull import ConvexHull
from lyapunov_policy.scene.scene import load_scene, parse_scene

BASE = """
name = "small"
dimension = 2
goal = [0.9, 0.1]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = [0.5, 0.5]
safety_distance = 0.02

[robot]
vertices = [[-0.04, -0.04], [0.04, -0.04], [0.04, 0.04], [-0.04, 0.04]]

[[obstacles]]
name = "wall"
box = { center = [0.5, 0.5], size = [0.4, 0.1] }

[demonstrations]
grid_step = 0.1
via_points = 50

[evaluation]
steps = 1000
"""

BASE_3D = """
dimension = 3
goal = [0.9, 0.1, 0.5]
lower = [0.0, 0.0, 0.0]
upper = [1.0, 1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02

[robot]
box = { center = [0.0, 0.0, 0.0], size = [0.05, 0.05, 0.05] }

[[obstacles]]
name = "post"
cylinder = { center = [0.5, 0.5, 0.5], radius = 0.1, height = 1.0, sides = 16 }
"""


def _polygon(n: int, r: float = 0.1, c: tuple[float, float] = (0.5, 0.5)) -> str:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pts = np.c_[c[0] + r * np.cos(a), c[1] + r * np.sin(a)]
    return "[" + ", ".join(f"[{float(x)!r}, {float(y)!r}]" for x, y in pts) + "]"


def _obstacle(table: str) -> str:
    return BASE + f'\n[[obstacles]]\nname = "extra"\n{table}\n'


SLIVER = "vertices = [[0.5, 0.5], [0.5000005, 0.5], [0.50000025, 0.5000000000007]]"

# (id, scene text, key named in the message, regex for the problem)
CASES = [
    ("dimension-float", BASE.replace("dimension = 2", "dimension = 2.0"), "dimension", "integer"),
    ("dimension-bool", BASE.replace("dimension = 2", "dimension = true"), "dimension", "2 or 3"),
    ("dimension-4", BASE.replace("dimension = 2", "dimension = 4"), "dimension", "2 or 3"),
    ("goal-string", BASE.replace("goal = [0.9, 0.1]", 'goal = "a"'), "goal", "list of 2"),
    ("goal-nan", BASE.replace("goal = [0.9, 0.1]", "goal = [nan, 0.1]"), "goal", "finite"),
    (
        "limits-1e308",
        BASE.replace("lower = [0.0, 0.0]", "lower = [-1e308, -1e308]").replace(
            "upper = [1.0, 1.0]", "upper = [1e308, 1e308]"
        ),
        "lower",
        "within ±1e\\+06",
    ),
    (
        "limits-tiny",
        BASE.replace("upper = [1.0, 1.0]", "upper = [1e-9, 1e-9]").replace(
            "lower = [0.0, 0.0]", "lower = [0.0, 0.0]"
        ),
        "upper",
        "below the limit",
    ),
    ("velocity-1e-300", BASE.replace("[0.5, 0.5]", "1e-300"), "velocity_limit", "crossing"),
    ("velocity-1e300", BASE.replace("[0.5, 0.5]", "1e300"), "velocity_limit", "within"),
    ("velocity-negative", BASE.replace("[0.5, 0.5]", "[0.5, -1]"), "velocity_limit", "> 0"),
    (
        "safety-huge",
        BASE.replace("safety_distance = 0.02", "safety_distance = 5.0"),
        "safety_distance",
        "larger than the workspace",
    ),
    (
        "grid-step-1e-5",
        BASE.replace("grid_step = 0.1", "grid_step = 1e-5"),
        "demonstrations.grid_step",
        "grid points.*limit of 1000000",
    ),
    (
        "dense-grid-step",
        BASE.replace("steps = 1000", "steps = 1000\ndense_grid_step = 1e-6"),
        "evaluation.dense_grid_step",
        "grid points",
    ),
    (
        "via-points-200000",
        BASE.replace("via_points = 50", "via_points = 200000"),
        "demonstrations.via_points",
        "via_points must be in \\[1, 10000\\]",
    ),
    (
        "via-points-float",
        BASE.replace("via_points = 50", "via_points = 50.5"),
        "demonstrations.via_points",
        "via_points",
    ),
    (
        "steps-1e18",
        BASE.replace("steps = 1000", "steps = 1000000000000000000"),
        "evaluation.steps",
        "steps must be in",
    ),
    ("steps-float", BASE.replace("steps = 1000", "steps = 1e18"), "evaluation.steps", "steps"),
    (
        "duration-huge",
        BASE.replace("via_points = 50", "via_points = 50\nduration = 1e12"),
        "demonstrations.duration",
        "duration must be <=",
    ),
    (
        "seds-components",
        BASE + "\n[seds]\ncomponents = 100000\n",
        "seds.components",
        "limit of 100",
    ),
    (
        "polygon-300-vertices",
        _obstacle(f"vertices = {_polygon(300)}"),
        "obstacles[1].vertices",
        "limit of 252",
    ),
    (
        "polygon-253-extreme",
        _obstacle(f"vertices = {_polygon(253)}"),
        "obstacles[1].vertices",
        "limit of 252",
    ),
    (
        "cylinder-255-sides",
        BASE_3D.replace("sides = 16", "sides = 255"),
        "obstacles[0].cylinder.sides",
        "limit of 252",
    ),
    (
        "sliver-5e-7x7e-13",
        _obstacle(SLIVER),
        "obstacles[1]",
        "degenerate|sliver",
    ),
    (
        "sliver-relative",
        _obstacle("vertices = [[0.0, 0.0], [1e-3, 0.0], [0.0, 1e-13]]"),
        "obstacles[1]",
        "sliver",
    ),
    (
        "huge-obstacle",
        BASE.replace("upper = [1.0, 1.0]", "upper = [1e-3, 1e-3]")
        .replace("goal = [0.9, 0.1]", "goal = [9e-4, 1e-4]")
        .replace("safety_distance = 0.02", "safety_distance = 0.0")
        .replace("grid_step = 0.1", "grid_step = 1e-4")
        .replace(
            "vertices = [[-0.04, -0.04], [0.04, -0.04], [0.04, 0.04], [-0.04, 0.04]]",
            "box = { center = [0.0, 0.0], size = [1e-5, 1e-5] }",
        )
        .replace(
            "center = [0.5, 0.5], size = [0.4, 0.1]", "center = [0.0, 5e5], size = [9e5, 9e5]"
        ),
        "obstacles[0]",
        "above the limit of 1000",
    ),
    ("name-not-string", BASE.replace('name = "wall"', "name = [1]"), "obstacles[0].name", "string"),
    ("nested-100k", BASE + "\nx = " + "[" * 100_000 + "]" * 100_000 + "\n", "", "nested|TOML"),
    ("unknown-key", "bogus = 1\n" + BASE, "bogus", "unknown key"),
    (
        "too-many-obstacles",
        BASE
        + "".join(
            f'\n[[obstacles]]\nname = "o{i}"\n'
            "box = { center = [0.1, 0.9], size = [0.01, 0.01] }\n"
            for i in range(limits.MAX_OBSTACLES)
        ),
        "obstacles",
        "limit of 1000",
    ),
]


@pytest.mark.parametrize(
    ("text", "key", "pattern"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_bad_scene_file_is_refused_with_key_and_problem(tmp_path, text, key, pattern):
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    before = path.read_bytes()
    with pytest.raises(SceneError, match=pattern) as info:
        load_scene(path)
    message = str(info.value)
    assert str(path) in message
    if key:
        assert f"key '{key}'" in message, message
    assert path.read_bytes() == before


def test_valid_base_scenes_load():
    assert parse_scene(BASE).name == "small"
    assert parse_scene(BASE_3D).dimension == 3
    assert parse_scene(_obstacle(f"vertices = {_polygon(252)}")).obstacles[
        1
    ].hull.vertices.shape == (
        252,
        2,
    )


def test_too_large_scene_file(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text(BASE + "#" * limits.MAX_SCENE_FILE_BYTES, encoding="utf-8")
    with pytest.raises(SceneError, match="bytes, more than the limit"):
        load_scene(path)


# -- hulls built in Python -----------------------------------------------------------------------
HULL_CASES = [
    ("complex", lambda: ConvexHull(np.array([[0, 0], [1, 0], [0, 1j]])), "complex"),
    ("strings", lambda: ConvexHull([["a", "b"], ["c", "d"], ["e", "f"]]), "real numbers"),
    ("collinear", lambda: ConvexHull([[0, 0], [1, 1], [2, 2]]), "degenerate"),
    ("sliver-at-1m", lambda: ConvexHull([[1, 1], [1 + 5e-7, 1], [1, 1 + 7e-17]]), "degenerate"),
    ("cylinder-sides", lambda: ConvexHull.cylinder([0, 0, 0], 1, 1, 300), "limit of 252"),
    ("nan-position", lambda: ConvexHull([[0, 0], [1, 0], [0, 1]], position=[np.nan, 0]), "finite"),
    ("complex-at", lambda: ConvexHull([[0, 0], [1, 0], [0, 1]]).at([1j, 0]), "complex"),
    (
        "coal-polygon-limit",
        lambda: ConvexHull(
            np.c_[
                np.cos(np.linspace(0, 6.28, 300, endpoint=False)),
                np.sin(np.linspace(0, 6.28, 300, endpoint=False)),
            ],
            name="disc",
        ).coal_geometry(),
        "'disc'.*limit of 252",
    ),
    (
        "nan-signed-distance",
        lambda: signed_distance(
            ConvexHull([[0, 0], [1, 0], [0, 1]]).at([np.nan, 0.0]),
            ConvexHull([[0, 0], [1, 0], [0, 1]]),
        ),
        "non-finite",
    ),
]


@pytest.mark.parametrize(
    ("make", "pattern"), [c[1:] for c in HULL_CASES], ids=[c[0] for c in HULL_CASES]
)
def test_bad_hull_raises_geometry_error(make, pattern):
    with pytest.raises(GeometryError, match=pattern):
        make()


@pytest.mark.parametrize(
    "positions",
    [[[np.nan, 0.5]], [[0.5, np.inf]], [[0.5 + 1j, 0.5]], [[0.5, 0.5, 0.5]], [["a", "b"]]],
    ids=["nan", "inf", "complex", "shape", "strings"],
)
@pytest.mark.parametrize("query", ["distances", "min_distance", "is_free", "within_limits"])
def test_clearance_api_refuses_bad_positions(positions, query):
    scene = parse_scene(BASE)
    with pytest.raises(GeometryError, match="positions"):
        getattr(scene, query)(positions)


def test_valid_distances_unchanged():
    scene = load_scene("hallway")
    x = scene.grid(0.05)
    d, n = scene.distances(x)
    d2, n2 = scene.clearance(x)
    np.testing.assert_array_equal(d, d2)
    np.testing.assert_array_equal(n, n2)


# -- scene names ---------------------------------------------------------------------------------
def test_builtin_name_wins_over_a_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "shelf").mkdir()
    (tmp_path / "hallway").write_text("not toml", encoding="utf-8")
    assert load_scene("shelf").path == "builtin:shelf"
    assert load_scene("hallway").path == "builtin:hallway"
    with pytest.raises(SceneError, match="is a directory"):
        load_scene("./shelf")
    (tmp_path / "mine.toml").write_text(BASE, encoding="utf-8")
    assert load_scene("mine.toml").name == "small"


# -- inputs that once hung: run under a timeout in a fresh process -------------------------------
HANG_SCRIPT = """
import numpy as np
from lyapunov_policy.errors import LyapunovPolicyError, SceneError
from lyapunov_policy.scene.distance import signed_distance
from lyapunov_policy.scene.hull import ConvexHull
from lyapunov_policy.scene.scene import parse_scene
import sys
text = open(sys.argv[1]).read()
try:
    parse_scene(text)
    raise SystemExit("accepted")
except SceneError as exc:
    assert "sliver" in str(exc) or "degenerate" in str(exc), exc
sliver = ConvexHull([[0.0, 0.0], [5e-7, 0.0], [2.5e-7, 7e-13]], name="sliver")
robot = ConvexHull.box([0, 0], [0.08, 0.08])
c = signed_distance(robot.at([0.2, 0.2]), sliver)
assert 0.2 < c.distance < 0.3, c
c = signed_distance(robot.at([0.0, 0.0]), sliver)
assert c.distance < 0, c
sliver.coal_geometry()
print("ok")
"""


def test_sliver_cases_finish_under_a_timeout(tmp_path):
    scene = tmp_path / "sliver.toml"
    scene.write_text(_obstacle(SLIVER), encoding="utf-8")
    script = tmp_path / "hang.py"
    script.write_text(HANG_SCRIPT, encoding="utf-8")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2] / "src"))
    out = subprocess.run(
        [sys.executable, str(script), str(scene)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=False,
    )
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr[-2000:]
