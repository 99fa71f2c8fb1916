"""Hypothesis fuzz of the scene loader and of hull + signed distance (under a minute in CI).

* The loader: a valid scene with one value replaced by a random TOML value (numbers at the
  extremes, NaN and inf, strings, booleans, nested arrays and tables), or random text, either
  loads or raises SceneError, never anything else.
* Signed distance: random hulls at scales from 1e-9 m to 1e6 m, clearly separated (distance
  >= half the scale) or clearly overlapping; the sign must be right, whichever of coal or the
  exact kernel answers.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lyapunov_policy.errors import SceneError
from lyapunov_policy.scene.distance import signed_distance
from lyapunov_policy.scene.hull import ConvexHull
from lyapunov_policy.scene.scene import parse_scene

from .test_bad_scenes import BASE

FUZZ = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)

_NUMBERS = st.sampled_from(
    ["0", "-1", "1e308", "-1e308", "1e-300", "nan", "inf", "-inf", "2.0", "3", "1e18", "0.1"]
)
_SCALARS = st.one_of(
    _NUMBERS,
    st.integers(-(2**63), 2**63 - 1).map(str),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.booleans().map(lambda b: "true" if b else "false"),
    st.text(alphabet="abc xyz", max_size=5).map(lambda s: f'"{s}"'),
)
_VALUES = st.recursive(
    _SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4).map(lambda xs: "[" + ", ".join(xs) + "]"),
        st.dictionaries(
            st.sampled_from(["center", "size", "vertices", "x"]), inner, max_size=3
        ).map(lambda d: "{ " + ", ".join(f"{k} = {v}" for k, v in d.items()) + " }"),
    ),
    max_leaves=8,
)
_LINES = [i for i, line in enumerate(BASE.splitlines()) if " = " in line]


@FUZZ
@given(line=st.sampled_from(_LINES), value=_VALUES)
def test_loader_loads_or_raises_scene_error(line, value):
    lines = BASE.splitlines()
    key = lines[line].split(" = ")[0]
    lines[line] = f"{key} = {value}"
    try:
        parse_scene("\n".join(lines), where="fuzz.toml")
    except SceneError:
        pass


@FUZZ
@given(text=st.text(alphabet='[]{}=".,\n abdimnoest0123456789-e', max_size=200))
def test_loader_on_random_text(text):
    try:
        parse_scene(text, where="fuzz.toml")
    except SceneError:
        pass


def _hull(rng: np.random.Generator, d: int, scale: float) -> ConvexHull:
    """A random hull inside the ball of radius ``scale`` that contains the cross-polytope
    ±0.5·scale·e_i (so a ball of radius 0.5·scale/√d around its origin)."""
    pts = rng.normal(size=(8, d))
    pts *= rng.uniform(0.5, 1.0, size=(8, 1)) / np.linalg.norm(pts, axis=1, keepdims=True)
    axes = np.vstack([np.eye(d), -np.eye(d)]) * 0.5
    return ConvexHull.of_points(np.vstack([pts, axes]) * scale)


@settings(FUZZ, max_examples=200)
@given(
    seed=st.integers(0, 2**32 - 1),
    d=st.sampled_from([2, 3]),
    log_scale=st.floats(-9.0, 6.0),
    separated=st.booleans(),
)
def test_signed_distance_sign_at_every_scale(seed, d, log_scale, separated):
    rng = np.random.default_rng(seed)
    scale = 10.0**log_scale
    a, b = _hull(rng, d, scale), _hull(rng, d, scale)
    direction = rng.normal(size=d)
    direction /= np.linalg.norm(direction)
    # Separated: the hulls lie in balls of radius `scale`, so 2.5·scale apart leaves 0.5·scale.
    # Overlapping: both contain a ball of radius 0.5·scale/√d around their origins.
    offset = direction * (rng.uniform(2.5, 4.0) if separated else rng.uniform(0.0, 0.2 / d)) * scale
    centre = rng.uniform(-1, 1, size=d) * scale
    contact = signed_distance(a.at(centre + offset), b.at(centre))
    if separated:
        assert contact.distance >= 0.4 * scale, (contact, scale)
    else:
        assert contact.distance < 0.0, (contact, scale)
    assert np.isfinite(contact.normal).all() and abs(np.linalg.norm(contact.normal) - 1) < 1e-6
