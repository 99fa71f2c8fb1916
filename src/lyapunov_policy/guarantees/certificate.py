"""The result of the certificate: leaf cells with a status and bounds of V.

:see docs/guarantees.md#certificate-what-is-proven for what each status proves and
docs/guarantees.md#region-of-attraction for ``rho`` and ``rho_sublevel``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lyapunov_policy.files import jsonable, write_text
from lyapunov_policy.numerics import FloatArray

#: Leaf statuses of a :class:`Certificate` (the codes are the indices).
STATUSES = ("certified", "refuted", "undecided", "goal", "boundary", "blocked")
CERTIFIED, REFUTED, UNDECIDED, GOAL, BOUNDARY, BLOCKED = range(6)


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
            "region_of_attraction_area": self.region_of_attraction_area,
            "region_of_attraction_fraction": (
                self.region_of_attraction_area / free if free > 0 else 0.0
            ),
            "counterexamples": len(self.counterexamples),
            "elapsed": self.elapsed,
            "settings": self.settings,
            "info": self.info,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the summary, the leaves and the counterexamples as strict JSON, atomically
        (through :func:`~lyapunov_policy.files.jsonable`: a non-finite number is ``null``)."""
        data = self.summary()
        data["leaves"] = {
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "status": [STATUSES[k] for k in self.status],
            "value_lower": self.value_lower.tolist(),
            "value_upper": self.value_upper.tolist(),
        }
        data["counterexample_points"] = [
            {"kind": str(k), "location": p.tolist()}
            for k, p in zip(self.counterexample_kinds, self.counterexamples, strict=True)
        ]
        return write_text(path, json.dumps(jsonable(data)))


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
