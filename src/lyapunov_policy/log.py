"""The library's logging: every module logs through :func:`get_logger` (``logging.getLogger``
under the ``lyapunov_policy`` logger) and never prints.

Progress and report lines are INFO (a stage's ``progress=True`` asks for them), problems are
WARNING. The library's logger carries one default handler, :class:`StreamSplitHandler` (as
``transformers`` does): INFO and DEBUG records go to standard output, WARNING and above to
standard error, each as its bare message (``[reproduce] training lyapunov ...``), so the output
reads as it did when the library printed. The streams are looked up when a record is written,
so a redirected ``sys.stdout`` (the CLI's ``--json``, pytest's capture) is honoured.

A program that wants the records elsewhere removes the handler (:func:`use_default_handler`
with ``False``) and sets ``propagate`` back, or adds its own handler; :func:`set_level` (or the
CLI's ``--quiet``, ``-v``, ``--log-level``) changes what is written.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterator

#: The root logger of the library; every module's logger is a child of it.
LOGGER_NAME = "lyapunov_policy"
#: ``--log-level`` choices, most verbose first.
LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
#: The library logger's level unless told otherwise: progress lines are shown (when asked for).
DEFAULT_LEVEL = logging.INFO


class StreamSplitHandler(logging.Handler):
    """INFO and below to ``sys.stdout``, WARNING and above to ``sys.stderr`` (the streams of
    the moment a record is written), each record as its bare message."""

    def __init__(self) -> None:
        super().__init__()
        self.setFormatter(logging.Formatter("%(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            stream = sys.stderr if record.levelno >= logging.WARNING else sys.stdout
            stream.write(self.format(record) + "\n")
            stream.flush()
        except Exception:  # logging must never take the program down
            self.handleError(record)


def _root() -> logging.Logger:
    return logging.getLogger(LOGGER_NAME)


def use_default_handler(on: bool = True) -> None:
    """Install (``on``) or remove the library logger's :class:`StreamSplitHandler`. While it is
    installed the records do not propagate to the root logger (they are written once)."""
    logger = _root()
    mine = [h for h in logger.handlers if isinstance(h, StreamSplitHandler)]
    if on and not mine:
        logger.addHandler(StreamSplitHandler())
        if logger.level == logging.NOTSET:
            logger.setLevel(DEFAULT_LEVEL)
        logger.propagate = False
    elif not on:
        for h in mine:
            logger.removeHandler(h)
        logger.propagate = True


def get_logger(name: str) -> logging.Logger:
    """``logging.getLogger(name)`` for a module of the library (``name`` is its
    ``__name__``), with the library's default handler in place."""
    if not _root().handlers:
        use_default_handler(True)
    return logging.getLogger(name)


def set_level(level: int | str) -> None:
    """Write the library's records at ``level`` (``"INFO"``, ``logging.DEBUG``, ...) and up."""
    _root().setLevel(level)


@contextlib.contextmanager
def level(value: int | str) -> Iterator[None]:
    """:func:`set_level` for the body of a ``with`` (the previous level is back afterwards)."""
    logger = _root()
    previous = logger.level
    logger.setLevel(value)
    try:
        yield
    finally:
        logger.setLevel(previous)


__all__ = [
    "DEFAULT_LEVEL",
    "LEVELS",
    "LOGGER_NAME",
    "StreamSplitHandler",
    "get_logger",
    "level",
    "set_level",
    "use_default_handler",
]
