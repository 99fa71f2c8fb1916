"""Animations: rendered frames of a simulated rollout, and the one animation writer.

:func:`write_animation` writes RGB frames as a looping GIF (Pillow) or an H.264 MP4
(``imageio-ffmpeg``), chosen by the file's suffix; every animation of the library (the arm's
here, the 2D rollouts of :mod:`lyapunov_policy.plotting.animation`) goes through it. An
unknown suffix raises :class:`MediaFormatError` before anything is rendered.

Rendering is headless (MuJoCo: ``MUJOCO_GL=egl`` first, then ``osmesa``; PyBullet: its
TinyRenderer). :func:`render_rollout` renders at :data:`ARM_FRAME_SIZE` (1280×720) by default.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.arm.simulator import Simulator
from lyapunov_policy.arm.tracker import TrackResult
from lyapunov_policy.errors import MediaFormatError, SimulationError
from lyapunov_policy.files import atomic_path

#: Animation formats by suffix: the file types :func:`write_animation` writes.
ANIMATION_FORMATS = {".gif": "GIF (Pillow)", ".mp4": "MP4, H.264 (imageio-ffmpeg)"}
#: (width, height) in pixels of the arm's rendered frames.
ARM_FRAME_SIZE = (1280, 720)

Frame = NDArray[np.uint8]  # (H, W, 3) RGB


def check_media_path(path: str | os.PathLike[str], formats: Sequence[str], what: str) -> str:
    """The lower-case suffix of ``path`` when it is one of ``formats``; else raise
    :class:`MediaFormatError` naming it and the accepted ones (``what``: "figure", …)."""
    suffix = Path(path).suffix.lower()
    if suffix not in formats:
        shown = repr(suffix) if suffix else "no suffix"
        raise MediaFormatError(
            f"cannot write a {what} as {Path(path).name!r} ({shown}); "
            f"use one of {', '.join(formats)}"
        )
    return suffix


def check_animation_path(path: str | os.PathLike[str]) -> str:
    """The suffix of an animation path (``.gif`` or ``.mp4``); raises :class:`MediaFormatError`
    for another one. Call it before rendering, so a typo costs nothing."""
    return check_media_path(path, tuple(ANIMATION_FORMATS), "animation")


def write_animation(
    frames: Sequence[Frame], path: str | os.PathLike[str], fps: float = 20.0
) -> Path:
    """Write RGB frames (H, W, 3) uint8 as an animation at ``fps``, atomically, in the format of
    ``path``'s suffix (:data:`ANIMATION_FORMATS`: a looping GIF or an MP4); the path back.
    Raises :class:`MediaFormatError` for another suffix, :class:`SimulationError` for no frames
    or frames of different sizes."""
    suffix = check_animation_path(path)
    if not frames:
        raise SimulationError(f"write_animation {Path(path).name}: no frames")
    images = [np.ascontiguousarray(np.asarray(f, dtype=np.uint8)[..., :3]) for f in frames]
    if len({im.shape for im in images}) != 1:
        raise SimulationError(f"write_animation {Path(path).name}: frames differ in size")
    if suffix == ".gif":
        return _write_gif(images, path, fps)
    return _write_mp4(images, path, fps)


def write_gif(frames: Sequence[Frame], path: str | os.PathLike[str], fps: float = 20.0) -> Path:
    """Write RGB frames as a looping GIF; ``path`` must end in ``.gif`` (see
    :func:`write_animation`, which also writes MP4)."""
    if check_animation_path(path) != ".gif":
        raise MediaFormatError(f"write_gif writes .gif files, not {Path(path).name!r}")
    return write_animation(frames, path, fps)


def _write_gif(images: list[Frame], path: str | os.PathLike[str], fps: float) -> Path:
    from PIL import Image

    pil = [Image.fromarray(im) for im in images]
    with atomic_path(path, suffix=".gif") as tmp:
        pil[0].save(
            tmp,
            format="GIF",
            save_all=True,
            append_images=pil[1:],
            duration=max(1, round(1000.0 / fps)),
            loop=0,
        )
    return Path(path)


def _write_mp4(images: list[Frame], path: str | os.PathLike[str], fps: float) -> Path:
    try:
        import imageio_ffmpeg
    except ImportError:
        raise SimulationError(
            "writing MP4 needs the 'imageio-ffmpeg' package: pip install 'lyapunov-policy[video]' "
            "(or write a .gif)"
        ) from None
    h, w = images[0].shape[:2]
    # H.264 in yuv420p (what every player reads) needs even sides: pad by one edge pixel
    ph, pw = h + h % 2, w + w % 2
    with atomic_path(path, suffix=".mp4") as tmp:
        writer = imageio_ffmpeg.write_frames(
            str(tmp),
            (pw, ph),
            fps=float(fps),
            codec="libx264",
            pix_fmt_out="yuv420p",
            macro_block_size=1,
            output_params=["-movflags", "+faststart"],
            ffmpeg_log_level="error",
        )
        writer.send(None)  # start the encoder
        try:
            for im in images:
                if (ph, pw) != (h, w):
                    im = np.pad(im, ((0, ph - h), (0, pw - w), (0, 0)), mode="edge")
                writer.send(np.ascontiguousarray(im))
        finally:
            writer.close()
    return Path(path)


@contextlib.contextmanager
def _frame_size(sim: Simulator, size: tuple[int, int] | None) -> Iterator[None]:
    """Render ``sim`` at ``size`` (width, height) inside the block, then restore its own.

    Both back ends read ``width``/``height`` when they render; MuJoCo's renderer is made for
    one size, so it is released (``close`` frees only the renderer there) to be remade."""
    from lyapunov_policy.arm.mujoco import MujocoSimulator

    old = (getattr(sim, "width", None), getattr(sim, "height", None))
    if size is None or old[0] is None or old == tuple(size):
        yield
        return
    mujoco = isinstance(sim, MujocoSimulator)
    if mujoco:
        sim.close()
    sim.width, sim.height = int(size[0]), int(size[1])  # type: ignore[attr-defined]
    try:
        yield
    finally:
        if mujoco:
            sim.close()
        sim.width, sim.height = old  # type: ignore[attr-defined]


def render_rollout(
    sim: Simulator,
    result: TrackResult,
    path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]] | None = None,
    frames: int = 40,
    fps: float = 20.0,
    size: tuple[int, int] | None = ARM_FRAME_SIZE,
) -> list[Frame]:
    """Replay ``result``'s joint path in ``sim`` and render ``frames`` evenly spaced frames of
    ``size`` (width, height) pixels (None: the simulator's own), the links drawn as their
    hulls, the start marked green and the goal orange; with ``path`` (one path or several, e.g.
    ``["run.gif", "run.mp4"]``) also write them (:func:`write_animation`, format by suffix).
    Every path's suffix is checked before the first frame is rendered."""
    paths = [] if path is None else [path] if isinstance(path, str | os.PathLike) else list(path)
    for p in paths:
        check_animation_path(p)
    idx = np.unique(np.linspace(0, len(result.joints) - 1, max(frames, 2)).round().astype(int))
    markers = [(result.payload[0], "start"), (sim.scene.goal, "goal")]
    images = []
    with _frame_size(sim, size):
        for i in idx:
            sim.set_joints(result.joints[i])
            images.append(sim.render(markers))
    for p in paths:
        write_animation(images, p, fps)
    return images


__all__ = [
    "ANIMATION_FORMATS",
    "ARM_FRAME_SIZE",
    "MediaFormatError",
    "check_animation_path",
    "check_media_path",
    "render_rollout",
    "write_animation",
    "write_gif",
]
