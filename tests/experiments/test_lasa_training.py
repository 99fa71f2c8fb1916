"""The training settings the LASA defaults use: the lr schedule (``lr_final``) and the density
weights of the direction term (``density_radius``), both off by default."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lyapunov_policy.errors import SettingsError
from lyapunov_policy.learning.lyapunov import fit_lyapunov
from lyapunov_policy.learning.lyapunov.pairs import density_weights, prepare_pairs
from lyapunov_policy.learning.lyapunov.settings import lyapunov_settings
from lyapunov_policy.learning.lyapunov.trainer import Trainer
from tests.conftest import rosenbrock_demos

pytestmark = pytest.mark.filterwarnings("ignore:Lyapunov training ended:RuntimeWarning")
FAST = {"hidden": (16, 16), "threads": 1, "progress": False}


def _lrs(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """Record every learning rate the trainer is given."""
    seen: list[float] = []
    original = Trainer.set_lr

    def spy(self: Trainer, lr: float) -> None:
        seen.append(lr)
        original(self, lr)

    monkeypatch.setattr(Trainer, "set_lr", spy)
    return seen


def test_lr_schedule_falls_from_lr_to_lr_final_over_the_epochs(monkeypatch) -> None:
    seen = _lrs(monkeypatch)
    fit_lyapunov(rosenbrock_demos(), epochs=5, lr=1e-2, lr_final=1e-4, **FAST)
    expected = [1e-4 + 0.5 * (1e-2 - 1e-4) * (1 + math.cos(math.pi * k / 5)) for k in range(5)]
    assert seen == pytest.approx(expected, rel=1e-12)
    assert seen[0] == pytest.approx(1e-2) and all(np.diff(seen) < 0)


def test_without_lr_final_the_rate_is_never_touched(monkeypatch) -> None:
    seen = _lrs(monkeypatch)
    fit_lyapunov(rosenbrock_demos(), epochs=3, **FAST)
    assert seen == []


@pytest.mark.parametrize(
    "bad", [{"lr_final": 0.0}, {"lr_final": 1.0}, {"density_radius": -1.0}, {"density_power": 3}]
)
def test_bad_settings_are_refused(bad) -> None:
    with pytest.raises(SettingsError):
        lyapunov_settings(**bad)


def test_density_weights_favour_the_sparse_points() -> None:
    demos = rosenbrock_demos()
    lo, hi = demos.positions.min(axis=0), demos.positions.max(axis=0)
    data = prepare_pairs(demos, demos.goal, float(np.max(hi - lo)))
    w = density_weights(data, 0.05, 1.0)
    n = len(data.pair_row)
    assert w.shape == (n,) and np.all(w > 0)
    assert np.mean(w[data.direction_mask]) == pytest.approx(1.0)
    assert w.max() > 1.5 * w.min()  # the demos crowd together near the goal
    assert np.allclose(density_weights(data, 0.05, 0.0), 1.0)
    # a point where more training points crowd gets less weight
    from scipy.spatial import cKDTree

    counts = cKDTree(data.u).query_ball_point(data.u[data.pair_row], r=0.05, return_length=True)
    i, j = int(np.argmin(counts)), int(np.argmax(counts))
    assert w[i] > w[j]


def test_density_weighted_training_runs_and_differs() -> None:
    demos = rosenbrock_demos()
    a = fit_lyapunov(demos, epochs=3, **FAST)
    b = fit_lyapunov(demos, epochs=3, density_radius=0.05, **FAST)
    wa, wb = a.policy.net.arrays(), b.policy.net.arrays()
    assert not all(np.array_equal(wa[k], wb[k]) for k in wa)
    assert np.isfinite(b.history[-1]["objective"])


def test_init_gain_scales_the_first_layer_only() -> None:
    demos = rosenbrock_demos()
    a = fit_lyapunov(demos, epochs=0, **FAST).policy.net.arrays()
    b = fit_lyapunov(demos, epochs=0, init_gain=2.5, **FAST).policy.net.arrays()
    for k in a:
        factor = 2.5 if k.startswith("hidden_layers.0.") else 1.0
        assert np.allclose(b[k], factor * a[k], rtol=1e-6, atol=0), k
    with pytest.raises(SettingsError):
        lyapunov_settings(init_gain=0.0)
