"""Every figure function writes the file type its suffix names (checked by magic bytes), an
unknown suffix fails before drawing, and the animations are real GIF / MP4 files."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest

from lyapunov_policy.arm.render import MediaFormatError, write_animation
from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import LyapunovPolicyError
from lyapunov_policy.evaluation.rollout import rollout
from lyapunov_policy.plotting.animation import animate_rollouts
from lyapunov_policy.plotting.certificate import plot_certificate
from lyapunov_policy.plotting.demos import save_demonstrations_plot
from lyapunov_policy.plotting.evaluation import mse_boxplot
from lyapunov_policy.plotting.field import plot_field, rounded_ticks
from lyapunov_policy.plotting.output import check_figure_path, save_figure
from lyapunov_policy.plotting.overview import plot_scene
from lyapunov_policy.plotting.scene import new_figure
from lyapunov_policy.plotting.scene3d import ELEV, plot_paths_3d
from lyapunov_policy.policy import AttractorPolicy, SpeedProfile
from lyapunov_policy.scene.scene import load_scene, parse_scene
from tests.scenes import block_scene

MAGIC = {".pdf": (0, b"%PDF"), ".png": (0, b"\x89PNG"), ".gif": (0, b"GIF8"), ".mp4": (4, b"ftyp")}
SUFFIXES = (".pdf", ".svg", ".png")


def _is(path, suffix: str) -> bool:
    data = path.read_bytes()
    if suffix == ".svg":
        return data.lstrip().startswith((b"<?xml", b"<svg")) and b"<svg" in data[:2000]
    offset, magic = MAGIC[suffix]
    return data[offset : offset + len(magic)] == magic


@pytest.fixture(scope="module")
def block():
    scene = parse_scene(block_scene(steps=200))
    policy = AttractorPolicy(scene.goal, SpeedProfile.for_scene(scene.velocity_limit, scene.scale))
    runs = rollout(policy, scene, scene.valid_starts()[::8], steps=200)
    return scene, policy, runs


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_field_scene_and_3d_figures_follow_the_suffix(block, tmp_path, suffix) -> None:
    scene, policy, runs = block
    fig, ax = new_figure(scene)
    plot_field(policy, scene, ax=ax, rollouts=runs, resolution=24, density=0.5)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("d_safe" in t for t in labels) and any("grown" in t for t in labels)
    assert any("rollout start" in t for t in labels) and any("rollout," in t for t in labels)
    save_figure(fig, tmp_path / f"field{suffix}")
    plot_scene(scene, tmp_path / f"scene{suffix}", resolution=24)
    shelf = load_scene("shelf")
    plot_scene(shelf, tmp_path / f"shelf{suffix}", step=0.06, style="cut", elev=30, azim=-120)
    path = np.linspace(shelf.lower, shelf.goal, 10)
    fig3, _ = plot_paths_3d(shelf, {"a": [path], "b": []})
    save_figure(fig3, tmp_path / f"paths{suffix}")
    fig4, _ = mse_boxplot({"block": {"lyapunov": np.array([1e-3, 2e-3, 0.0])}})
    save_figure(fig4, tmp_path / f"mse{suffix}", dpi=50)
    for name in ("field", "scene", "shelf", "paths", "mse"):
        assert _is(tmp_path / f"{name}{suffix}", suffix), name
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_figures_taking_a_path_follow_the_suffix(block, tmp_path, suffix) -> None:
    scene, _, runs = block
    assert runs.positions is not None
    reached = np.flatnonzero(runs.reached)[:3]
    assert runs.velocities is not None and len(reached)
    demos = Demonstrations.from_trajectories(
        [(runs.positions[k, : runs.steps], runs.velocities[k]) for k in reached],
        goal=scene.goal,
        dt=runs.dt,
    )
    save_demonstrations_plot(demos, tmp_path / f"demos{suffix}", scene=scene)
    assert _is(tmp_path / f"demos{suffix}", suffix)


def test_bad_suffix_fails_before_drawing(block, tmp_path, monkeypatch) -> None:
    scene, _, _ = block
    with pytest.raises(MediaFormatError, match=r"'\.jpg'.*\.pdf, \.svg, \.png"):
        check_figure_path(tmp_path / "x.jpg")
    assert issubclass(MediaFormatError, LyapunovPolicyError)

    def boom(*_a, **_k):
        raise AssertionError("drew before checking the suffix")

    monkeypatch.setattr(type(scene), "valid_starts", boom)
    with pytest.raises(MediaFormatError, match="no suffix"):
        plot_scene(scene, tmp_path / "scene")
    fig, _ = new_figure(scene)
    with pytest.raises(MediaFormatError, match=r"\.tiff"):
        save_figure(fig, tmp_path / "x.tiff")
    with pytest.raises(MediaFormatError, match=r"\.gif, \.mp4"):
        animate_rollouts(scene, None, tmp_path / "x.avi")  # type: ignore[arg-type]
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("suffix", (".gif", ".mp4"))
def test_rollout_animation_formats(block, tmp_path, suffix) -> None:
    scene, _, runs = block
    path = animate_rollouts(scene, runs, tmp_path / f"runs{suffix}", frames=4, width=240)
    assert _is(path, suffix)


def test_animation_writer_pads_odd_frames_and_checks_input(tmp_path) -> None:
    frames = [np.full((21, 33, 3), 40 * k, dtype=np.uint8) for k in range(3)]
    for suffix in (".gif", ".mp4"):
        assert _is(write_animation(frames, tmp_path / f"a{suffix}", fps=5), suffix)
    from PIL import Image

    with Image.open(tmp_path / "a.gif") as gif:
        assert gif.n_frames == 3 and gif.size == (33, 21)
    with pytest.raises(LyapunovPolicyError, match="no frames"):
        write_animation([], tmp_path / "b.gif")
    with pytest.raises(LyapunovPolicyError, match="differ"):
        write_animation([frames[0], frames[0][:10]], tmp_path / "b.mp4")


def test_plot_scene_2d_and_3d_contents(block) -> None:
    scene, _, _ = block
    fig, ax = plot_scene(scene, hull_at=3, resolution=24)
    plt.close(fig)
    assert f"{len(scene.valid_starts())} valid start cells" in ax.get_title()
    labels = {t.get_text() for t in ax.get_legend().get_texts()}
    assert {"obstacle", "goal", "valid start cell", "robot hull"} <= labels
    fig3, ax3 = plot_scene(load_scene("shelf"), hull_at=[[0.2, 0.0, 0.2]], step=0.06, azim=-100)
    plt.close(fig3)
    assert ax3.name == "3d" and (ax3.elev, ax3.azim) == (ELEV, -100)  # the chosen view


def test_rounded_ticks() -> None:
    levels = np.array([0.0, 0.00189, 0.0123, 0.217, 0.5123, 0.9871, 1.3456])
    ticks = rounded_ticks(levels, n=7)
    assert ticks.tolist() == [0.0, 0.0019, 0.012, 0.22, 0.51, 0.99, 1.3]
    assert np.all(np.diff(ticks) > 0)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_certificate_and_lasa_figures_follow_the_suffix(block, tmp_path, suffix) -> None:
    from lyapunov_policy.guarantees.certificate import Certificate
    from lyapunov_policy.guarantees.certify import CERTIFIED, GOAL, REFUTED, UNDECIDED
    from lyapunov_policy.plotting.lasa import draw_lasa_grid

    scene, policy, _ = block
    lo = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.5], [0.5, 0.5]])
    cert = Certificate(
        lower=lo, upper=lo + 0.5, status=np.array([CERTIFIED, GOAL, REFUTED, UNDECIDED]),
        value_lower=np.zeros(4), value_upper=np.ones(4), counterexamples=np.array([[0.25, 0.75]]),
        counterexample_kinds=np.array(["no_decrease"]), rho=0.3, rho_sublevel=0.2,
        goal=scene.goal, scene_name=scene.name, settings={}, elapsed=0.0,
    )  # fmt: skip
    plot_certificate(cert, scene, policy, path=str(tmp_path / f"cert{suffix}"), resolution=24)
    g = np.linspace(-10, 10, 8)
    field = np.stack(np.meshgrid(-g, -g), axis=-1)  # (8, 8, 2) towards the origin
    drawing = {
        "demos": [np.linspace([-8, 8], [0, 0], 20)], "rollouts": [np.linspace([-7, 8], [0, 0], 20)],
        "test_numbers": [1], "field": field, "grid_x": g, "grid_y": g,
        "spurious_ends": np.zeros((0, 2)), "lower": [-10, -10], "upper": [10, 10],
    }  # fmt: skip
    rows = {"Angle": {"dtw": 1.0, "spurious": 0, "grid_starts": 4}}
    draw_lasa_grid({"Angle": drawing}, rows, "lyapunov", tmp_path / f"lasa{suffix}")
    assert _is(tmp_path / f"cert{suffix}", suffix) and _is(tmp_path / f"lasa{suffix}", suffix)
    with pytest.raises(MediaFormatError):
        draw_lasa_grid({"Angle": drawing}, rows, "lyapunov", tmp_path / "lasa.eps")
