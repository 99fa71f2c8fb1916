"""The settings base: checked on every construction, grouped fields with flat aliases."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import pytest

from lyapunov_policy.errors import SettingsError
from lyapunov_policy.settings import Settings, build_settings, settings_dict, settings_from_dict


@dataclass(frozen=True)
class Guide(Settings):
    points: int = 0  # a count
    weight: float = 2.0  # a weight

    def validate(self) -> None:
        self.require(self.points >= 0, f"points must be >= 0, got {self.points}")
        self.positive("weight", allow_zero=True)


@dataclass(frozen=True)
class Outer(Settings):
    ALIASES: ClassVar = {"guide_points": "guide.points", "guide_weight": "guide.weight"}
    mode: Literal["a", "b"] = "a"
    hidden: tuple[int, ...] | None = None
    guide: Guide = Guide()
    lr: float = 1e-3


def test_values_are_conformed_and_aliases_reach_groups() -> None:
    s = build_settings(Outer, guide_points=5, hidden=[3, 4], lr=1)
    assert s.guide.points == 5 and s.guide_points == 5
    assert s.hidden == (3, 4)
    assert s.lr == 1.0 and type(s.lr) is float
    assert s.replace(guide_weight=3).guide == Guide(5, 3.0)
    assert build_settings(Outer, lr=None) == Outer()  # None keeps the default


def test_files_keep_the_flat_layout_and_read_both() -> None:
    s = build_settings(Outer, guide_points=5, hidden=[3, 4])
    d = settings_dict(s)
    assert d == {"mode": "a", "hidden": [3, 4], "guide_points": 5, "guide_weight": 2.0, "lr": 1e-3}
    assert settings_from_dict(Outer, d) == s
    assert Outer.from_dict({"guide": {"points": 2}}).guide_points == 2


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ({"mode": "c"}, "Outer.mode must be one of 'a', 'b', got 'c'"),
        ({"guide_points": -1}, "points must be >= 0, got -1"),
        ({"guide_weight": -1.0}, "weight must be >= 0"),
        ({"lr": "x"}, "Outer.lr must be a number"),
        ({"hidden": [1.5]}, "Outer.hidden must be a sequence"),
        ({"nope": 1}, "unknown setting"),
        ({"guide_points": True}, "Guide.points must be an integer"),
        ({"guide": 3}, "Outer.guide must be a Guide"),
    ],
)
def test_every_bad_value_raises_settings_error_naming_the_field(bad, message) -> None:
    with pytest.raises(SettingsError, match=message.replace("(", r"\(")):
        build_settings(Outer, **bad)


def test_direct_construction_and_from_dict_are_checked_too() -> None:
    with pytest.raises(SettingsError, match="mode"):
        Outer(mode="z")  # type: ignore[arg-type]
    with pytest.raises(SettingsError, match="expected a table"):
        Outer.from_dict([1, 2])  # type: ignore[arg-type]
    with pytest.raises(AttributeError):
        _ = Outer().nothing
