"""Numba, when it is installed: the ``jit`` decorator of the compiled control step.

``jit`` compiles with ``cache=True`` and ``nogil=True`` when numba imports, and returns the
function unchanged (plain Python) when it does not; :data:`HAVE_NUMBA` says which. Callers
never run the plain-Python loops on the hot path: without numba they take the library's own
NumPy path (:class:`~lyapunov_policy.deploy.fast.ControlStep` with ``compiled=False``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

numba: Any
try:
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None
    HAVE_NUMBA = False

#: Reassociation and FMA contraction only: no ``nnan``/``ninf`` (the clearance tables use inf
#: padding) — the network's sums vectorise, the geometry keeps IEEE semantics.
FAST = frozenset({"reassoc", "contract", "nsz", "arcp"})


def jit(fastmath: bool = False) -> Callable[[F], F]:
    """``numba.njit(cache=True, nogil=True)`` (with :data:`FAST` flags when ``fastmath``),
    or the identity without numba."""

    def wrap(fn: F) -> F:
        if numba is None:  # pragma: no cover
            return fn
        flags: Any = set(FAST) if fastmath else False
        compiled: F = numba.njit(cache=True, nogil=True, fastmath=flags)(fn)
        return compiled

    return wrap
