"""The result of the certificate: leaf cells with a status and bounds of V.

:see docs/guarantees.md#certificate-what-is-proven for what each status proves and
docs/guarantees.md#region-of-attraction for ``rho`` and ``rho_sublevel``.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.files import atomic_path, jsonable
from lyapunov_policy.numerics import FloatArray

#: Leaf statuses of a :class:`Certificate` (the codes are the indices).
STATUSES = ("certified", "refuted", "undecided", "goal", "boundary", "blocked")
CERTIFIED, REFUTED, UNDECIDED, GOAL, BOUNDARY, BLOCKED = range(6)
#: Leaves per piece of :meth:`Certificate.save` (the JSON text of one piece is in memory).
SAVE_ROWS = 65536


@dataclass(eq=False)
class Certificate:
    """Result of :func:`~lyapunov_policy.guarantees.certify.certify`: leaves, statuses, V bounds.

    ``lower``/``upper`` (N, d) m are the leaf boxes, ``status`` (N,) codes into
    :data:`STATUSES`, ``value_lower``/``value_upper`` (N,) sound bounds of V on each leaf.
    ``counterexamples`` (R, d) are the refuted leaves' centres, ``counterexample_kinds`` (R,)
    "nonpositive" or "no_decrease". ``rho``: the certified level of the region of attraction
    {x in a certified cell : V(x) < rho} (see the docs); ``rho_sublevel``: the level with
    {V < rho_sublevel} ∩ workspace ⊆ certified ∪ goal cells.
    """

    lower: FloatArray
    upper: FloatArray
    status: NDArray[np.int64]
    value_lower: FloatArray
    value_upper: FloatArray
    counterexamples: FloatArray
    counterexample_kinds: NDArray[np.str_]
    rho: float
    rho_sublevel: float
    goal: FloatArray
    scene_name: str
    settings: dict[str, Any]
    elapsed: float  # s
    info: dict[str, Any] = field(default_factory=dict)
    #: {x in a leaf proven free : V(x) < rho_free} ⊆ certified ∪ goal cells: the least lower
    #: bound of V over the refuted and undecided leaves (+inf without any)
    rho_free: float = math.inf
    #: (N,) the leaves of the certified invariant set S (docs: "Region of attraction"): every
    #: Euler rollout of the nominal policy from a point of them stays in them until it enters a
    #: goal leaf, and does; None: not computed (all False)
    invariant: NDArray[np.bool_] | None = None

    @property
    def areas(self) -> FloatArray:
        """(N,) leaf volumes (m² in 2D)."""
        return np.asarray(np.prod(self.upper - self.lower, axis=1))

    def counts(self) -> dict[str, int]:
        """Number of leaves per status."""
        return {name: int(np.sum(self.status == k)) for k, name in enumerate(STATUSES)}

    def area_by_status(self) -> dict[str, float]:
        """Leaf volume per status."""
        a = self.areas
        return {name: float(a[self.status == k].sum()) for k, name in enumerate(STATUSES)}

    @property
    def free_area(self) -> float:
        """Volume of the cells proven free (certified, refuted, undecided, goal)."""
        a = self.area_by_status()
        return a["certified"] + a["refuted"] + a["undecided"] + a["goal"]

    @property
    def certified_fraction(self) -> float:
        """Certified volume / volume proven free (the goal cells count as not certified)."""
        free = self.free_area
        return self.area_by_status()["certified"] / free if free > 0 else 0.0

    @property
    def certified_fraction_lower(self) -> float:
        """Certified volume / volume not proven blocked: a sound lower bound of the certified
        share of the true free set {sd ≥ d_safe} (boundary leaves count as free)."""
        a = self.area_by_status()
        total = self.free_area + a["boundary"]
        return a["certified"] / total if total > 0 else 0.0

    @property
    def region_of_attraction_area(self) -> float:
        """Volume of the certified leaves whose upper bound of V is below ``rho`` (a lower
        bound of the volume of the certified region of attraction)."""
        inside = (self.status == CERTIFIED) & (self.value_upper < self.rho)
        return float(self.areas[inside].sum())

    @property
    def invariant_mask(self) -> NDArray[np.bool_]:
        """(N,) the leaves of the certified invariant set S (all False where not computed)."""
        if self.invariant is None:
            return np.zeros(len(self.status), dtype=bool)
        return np.asarray(self.invariant, dtype=bool)

    @property
    def invariant_area(self) -> float:
        """Volume of the certified invariant set S (a region of attraction of the goal cells
        that need not be a sublevel set of V)."""
        return float(self.areas[self.invariant_mask].sum())

    def in_region(
        self, points: FloatArray, values: FloatArray | None = None, level: str = "rho"
    ) -> NDArray[np.bool_]:
        """(N,) whether each point (N, d) lies in {x in a certified leaf : V(x) < c}, c =
        ``rho`` (the certified region of attraction) or, with ``level="rho_free"``,
        ``rho_free``: in a certified leaf and with ``values`` (V at the points, float64) below
        c, or, without ``values``, in a certified leaf whose upper bound of V is below c
        (sound, more conservative). ``level="invariant"``: in a leaf of the certified
        invariant set S (``values`` unused); ``"attraction"``: in S or in the ρ region (the
        union of the two invariant sets, the certified region of attraction)."""
        x = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if level in ("invariant", "attraction"):
            inside = self._in_leaves(x, np.flatnonzero(self.invariant_mask))
            return inside | self.in_region(x, values) if level == "attraction" else inside
        c = {"rho": self.rho, "rho_free": self.rho_free}[level]
        cert = np.flatnonzero(self.status == CERTIFIED)
        lo, hi, v_hi = self.lower[cert], self.upper[cert], self.value_upper[cert]
        inside = np.zeros(len(x), dtype=bool)
        for i in range(0, len(x), 256):  # (256, M) comparisons at a time
            p = x[i : i + 256, None, :]
            hit = np.all((p >= lo[None]) & (p <= hi[None]), axis=2)
            ok = hit & (v_hi[None] < c) if values is None else hit
            inside[i : i + 256] = ok.any(axis=1)
        if values is not None:
            inside &= np.asarray(values, dtype=np.float64) < c
        return inside

    def _in_leaves(self, x: FloatArray, leaves: NDArray[np.intp]) -> NDArray[np.bool_]:
        """(N,) whether each point (N, d) lies in one of the (closed) ``leaves``."""
        lo, hi = self.lower[leaves], self.upper[leaves]
        inside = np.zeros(len(x), dtype=bool)
        for i in range(0, len(x), 256):
            p = x[i : i + 256, None, :]
            inside[i : i + 256] = np.all((p >= lo[None]) & (p <= hi[None]), axis=2).any(axis=1)
        return inside

    def summary(self) -> dict[str, Any]:
        """JSON-friendly counts, areas, fractions, ρ and timing."""
        free = self.free_area
        return {
            "scene": self.scene_name,
            "counts": self.counts(),
            "areas": self.area_by_status(),
            "free_area": free,
            "certified_fraction": self.certified_fraction,
            "certified_fraction_lower": self.certified_fraction_lower,
            "rho": self.rho,
            "rho_sublevel": self.rho_sublevel,
            "rho_free": self.rho_free,
            "region_of_attraction_area": self.region_of_attraction_area,
            "region_of_attraction_fraction": (
                self.region_of_attraction_area / free if free > 0 else 0.0
            ),
            "invariant_area": self.invariant_area,
            "invariant_fraction": self.invariant_area / free if free > 0 else 0.0,
            "counterexamples": len(self.counterexamples),
            "elapsed": self.elapsed,
            "settings": self.settings,
            "info": self.info,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the summary, the leaves and the counterexamples as strict JSON, atomically
        (through :func:`~lyapunov_policy.files.jsonable`: a non-finite number is ``null``).

        The leaves are written :data:`SAVE_ROWS` at a time, so a certificate of millions of
        leaves is saved without its whole JSON text in memory."""
        head = json.dumps(jsonable(self.summary()))
        cex = [
            {"kind": str(k), "location": p.tolist()}
            for k, p in zip(self.counterexample_kinds, self.counterexamples, strict=True)
        ]
        names = np.asarray(STATUSES)
        columns = {
            "lower": self.lower,
            "upper": self.upper,
            "status": names[self.status],
            "value_lower": self.value_lower,
            "value_upper": self.value_upper,
            "invariant": self.invariant_mask,
        }
        target = Path(path)
        with atomic_path(target) as tmp, open(tmp, "w", encoding="utf-8") as f:
            f.write(head[:-1] + ', "leaves": {')
            for c, (key, values) in enumerate(columns.items()):
                f.write(f'{", " if c else ""}"{key}": [')
                for i in range(0, len(values), SAVE_ROWS):
                    part = json.dumps(jsonable(values[i : i + SAVE_ROWS].tolist()))[1:-1]
                    f.write((", " if i and part else "") + part)
                f.write("]")
            f.write('}, "counterexample_points": ' + json.dumps(jsonable(cex)) + "}")
        return target


__all__ = [
    "BLOCKED",
    "BOUNDARY",
    "CERTIFIED",
    "GOAL",
    "REFUTED",
    "STATUSES",
    "UNDECIDED",
    "Certificate",
]
