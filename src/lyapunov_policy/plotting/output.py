"""Writing figures: the format follows the file's suffix (PDF, SVG, PNG), atomically.

:func:`check_figure_path` is called before drawing wherever a function takes the output path,
so a typo in the suffix fails at once with :class:`MediaFormatError`, naming the accepted
suffixes; :func:`save_figure` checks again and writes through a temporary file that keeps the
suffix (matplotlib picks the format from it, and it is also passed explicitly).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from lyapunov_policy.arm.render import MediaFormatError, check_media_path

#: Figure formats by suffix (matplotlib's format names).
FIGURE_FORMATS = {".pdf": "pdf", ".svg": "svg", ".png": "png"}
#: Resolution of PNG figures, dots per inch (vector formats ignore it).
PNG_DPI = 200


def check_figure_path(path: str | os.PathLike[str]) -> str:
    """The matplotlib format of ``path`` (``pdf``, ``svg``, ``png``); raises
    :class:`MediaFormatError` for another suffix."""
    return FIGURE_FORMATS[check_media_path(path, tuple(FIGURE_FORMATS), "figure")]


def save_figure(fig: Any, path: str | os.PathLike[str], dpi: float = PNG_DPI) -> Path:
    """Save ``fig`` to ``path`` in the format of its suffix (PDF, SVG or PNG at ``dpi``),
    atomically, and close it; the path back. Raises :class:`MediaFormatError` (the figure is
    closed all the same) for another suffix."""
    import matplotlib.pyplot as plt

    from lyapunov_policy.files import atomic_path

    try:
        fmt = check_figure_path(path)
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=fmt, dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    return Path(path)


__all__ = ["FIGURE_FORMATS", "PNG_DPI", "MediaFormatError", "check_figure_path", "save_figure"]
