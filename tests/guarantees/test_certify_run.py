"""The certificate's run: streamed to a run directory, resumable, within a memory budget, on a
process pool or a Dask cluster with the same result."""

from __future__ import annotations

import json

import numpy as np
import pytest

import lyapunov_policy.guarantees.certify as certify_module
from lyapunov_policy import parse_scene
from lyapunov_policy.errors import CertificateError, SettingsError
from lyapunov_policy.guarantees.certify import certify
from lyapunov_policy.guarantees.store import MANIFEST
from tests.guarantees.test_certify import random_policy
from tests.scenes import block_scene

#: Small batches, so that a level has many of them (an interruption falls inside a level).
RUN = {"depth": 3, "cell_size": 0.125, "cell_batch": 16}


@pytest.fixture(scope="module")
def scene():
    return parse_scene(block_scene(), where="test:block")


@pytest.fixture(scope="module")
def policy(scene):
    return random_policy(scene, (16, 16), gain=0.3)


@pytest.fixture(scope="module")
def reference(policy, scene):
    return certify(policy, scene, **RUN)


def assert_same(a, b) -> None:
    for name in ("lower", "upper", "status", "value_lower", "value_upper", "counterexamples"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert list(a.counterexample_kinds) == list(b.counterexample_kinds)
    assert (a.rho, a.rho_sublevel) == (b.rho, b.rho_sublevel)


def counting(monkeypatch, stop_after=None):
    """Count the batches decided; raise KeyboardInterrupt at batch ``stop_after``."""
    real = certify_module.decide_batch
    calls = []

    def decide(run, level, cells):
        calls.append(level)
        if stop_after is not None and len(calls) > stop_after:
            raise KeyboardInterrupt
        return real(run, level, cells)

    monkeypatch.setattr(certify_module, "decide_batch", decide)
    return calls


def test_an_interrupted_run_resumes_to_the_same_certificate(policy, scene, reference, tmp_path,
                                                            monkeypatch):  # fmt: skip
    run_dir = tmp_path / "run"
    first = counting(monkeypatch, stop_after=40)
    with pytest.raises(KeyboardInterrupt):
        certify(policy, scene, run_dir=run_dir, **RUN)
    assert len(list(run_dir.glob("level_*/batch_*.npz"))) == 40  # every decided batch is kept
    assert not list(run_dir.glob("**/.*tmp*"))  # and no half-written one
    monkeypatch.undo()
    second = counting(monkeypatch)
    resumed = certify(policy, scene, run_dir=run_dir, **RUN)
    assert_same(resumed, reference)
    assert len(first) == 41 and len(second) > 0
    # Resuming decides only the batches that were not on disk.
    monkeypatch.undo()
    fresh = counting(monkeypatch)
    certify(policy, scene, run_dir=tmp_path / "fresh", **RUN)
    assert len(second) == len(fresh) - 40
    # A complete run directory gives the certificate again without deciding anything.
    monkeypatch.undo()
    again = counting(monkeypatch)
    assert_same(certify(policy, scene, run_dir=run_dir, **RUN), reference)
    assert again == []


def test_a_run_directory_of_another_run_is_refused(policy, scene, tmp_path):
    run_dir = tmp_path / "run"
    certify(policy, scene, run_dir=run_dir, depth=1, cell_size=0.25)
    manifest = json.loads((run_dir / MANIFEST).read_text())
    assert manifest["key"]["depth"] == 1 and set(manifest["levels"]) == {"0", "1", "2", "3"}
    with pytest.raises(CertificateError, match=r"holds another run \(depth: 1 there, 2 now\)"):
        certify(policy, scene, run_dir=run_dir, depth=2, cell_size=0.25)
    other = random_policy(scene, (16, 16), gain=0.3, seed=5)
    with pytest.raises(CertificateError, match=r"holds another run \(policy"):
        certify(other, scene, run_dir=run_dir, depth=1, cell_size=0.25)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(CertificateError, match=r"not empty and holds no run\.json"):
        certify(policy, scene, run_dir=tmp_path / "busy", depth=1)
    assert (tmp_path / "busy" / "notes.txt").read_text() == "mine"  # nothing was touched


def test_a_run_over_the_memory_budget_is_refused_before_any_work(policy, scene, monkeypatch):
    calls = counting(monkeypatch)
    with pytest.raises(CertificateError, match=r"max_cells 2,000,000\): about .* GB, over"):
        certify(policy, scene, depth=12, boundary_depth=8, max_memory_gb=0.5)
    assert calls == []

    # The estimate follows max_cells: the same depth within fewer cells fits.
    def estimate(**kw):
        s = certify_module.certify_settings(**kw)
        return certify_module.memory_estimate(certify_module._Run.start(policy, scene, s))

    assert estimate(depth=6, max_cells=10_000) < 0.5e9 < estimate(depth=6)


def test_a_policy_of_another_dimension_is_refused(scene):
    scene3 = parse_scene(
        """
name = "box3"
dimension = 3
goal = [0.8, 0.5, 0.5]
lower = [0.0, 0.0, 0.0]
upper = [1.0, 1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
box = { center = [0.0, 0.0, 0.0], size = [0.04, 0.04, 0.04] }
"""
    )
    with pytest.raises(CertificateError, match="the policy is 3D but scene 'block' is 2D"):
        certify(random_policy(scene3, (8,)), scene, depth=1)


def test_the_budget_stop_and_the_level_records_survive_a_resume(policy, scene, tmp_path):
    run_dir = tmp_path / "run"
    a = certify(policy, scene, run_dir=run_dir, max_cells=600, **RUN)
    b = certify(policy, scene, run_dir=run_dir, max_cells=600, **RUN)
    assert a.info["stopped_at_max_cells"] and b.info["stopped_at_max_cells"]
    assert_same(a, b)
    assert a.info["cells_evaluated"] == b.info["cells_evaluated"] <= 600


def test_a_dask_cluster_of_two_workers_gives_the_same_certificate(policy, scene, reference,
                                                                  tmp_path):  # fmt: skip
    """``workers=2`` runs the batches on a local Dask cluster of 2 processes, through a Client
    as a given ``scheduler`` is used."""
    pytest.importorskip("distributed")
    assert_same(certify(policy, scene, workers=2, **RUN), reference)


def test_in_region_is_the_certified_sublevel_set(reference):
    cert = reference
    centre = 0.5 * (cert.lower + cert.upper)
    deep = (cert.status == 0) & (cert.value_upper < cert.rho)
    assert deep.any() and cert.in_region(centre[deep]).all()
    assert not cert.in_region(centre[cert.status != 0]).any()  # not in a certified leaf
    values = cert.value_upper[deep]
    assert cert.in_region(centre[deep], values).all()
    assert not cert.in_region(centre[deep], np.full(deep.sum(), cert.rho)).any()


def test_a_run_stopped_by_its_budget_goes_on_with_a_larger_one(policy, scene, reference,
                                                              tmp_path):  # fmt: skip
    run_dir = tmp_path / "run"
    small = certify(policy, scene, run_dir=run_dir, max_cells=600, **RUN)
    assert small.info["stopped_at_max_cells"]
    assert_same(certify(policy, scene, run_dir=run_dir, **RUN), reference)


def test_undecided_cells_near_the_goal_are_split_goal_depth_further(scene):
    pol = random_policy(scene, (16, 16), seed=2, gain=2.0)
    kw = {"depth": 2, "cell_size": 0.125, "boundary_depth": 0}
    flat = certify(pol, scene, goal_depth=0, **kw)
    deep = certify(pol, scene, **kw)  # goal_depth 2
    zone = flat.settings["goal_radius"] + pol.speed.taper_radius

    def near(c):
        lo, hi = c.lower - c.goal, c.upper - c.goal
        return np.linalg.norm(np.clip(0.0, lo, hi), axis=1) <= zone

    size = lambda c: (c.upper - c.lower)[:, 0]  # noqa: E731
    assert size(deep)[near(deep)].min() == size(flat)[near(flat)].min() / 4
    # Away from the goal (farther than a base cell beyond the zone) the leaves are the same.
    far = lambda c: np.linalg.norm(0.5 * (c.lower + c.upper) - c.goal, axis=1) > zone + 0.2  # noqa: E731
    np.testing.assert_array_equal(deep.lower[far(deep)], flat.lower[far(flat)])
    np.testing.assert_array_equal(deep.status[far(deep)], flat.status[far(flat)])
    assert deep.certified_fraction >= flat.certified_fraction
    with pytest.raises(SettingsError, match="goal_depth"):
        certify(pol, scene, goal_depth=9)


def test_rho_free_bounds_v_on_every_free_leaf_left_open(scene):
    pol = random_policy(scene, (16, 16), seed=2, gain=2.0)
    cert = certify(pol, scene, depth=2, cell_size=0.125)
    open_ = (cert.status == 1) | (cert.status == 2)  # refuted, undecided
    assert open_.any() and cert.rho_free == max(cert.value_lower[open_].min(), 0.0)
    assert cert.rho_free >= cert.rho_sublevel and cert.summary()["rho_free"] == cert.rho_free
    centre = 0.5 * (cert.lower + cert.upper)
    low = (cert.status == 0) & (cert.value_upper < cert.rho_free)
    assert cert.in_region(centre[low], level="rho_free").all()
    assert not cert.in_region(centre[open_], level="rho_free").any()
