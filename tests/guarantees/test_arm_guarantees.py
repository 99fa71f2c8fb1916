"""The arm task's guarantees stage (``reproduce shelf --guarantees``): refinement and the 3D
certificate of the task-space policy, on a small 3D scene."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lyapunov_policy import parse_scene
from lyapunov_policy.demos.dataset import Demonstrations
from lyapunov_policy.errors import LyapunovPolicyError
from lyapunov_policy.experiments.guarantees import ARM_CERTIFY_DEFAULTS, run_arm_guarantees
from tests.guarantees.test_certify import random_policy
from tests.scenes import block_scene

BOX3 = """
name = "box3"
dimension = 3
goal = [0.8, 0.5, 0.5]
lower = [0.0, 0.0, 0.0]
upper = [1.0, 1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
box = { center = [0.0, 0.0, 0.0], size = [0.04, 0.04, 0.04] }
[[obstacles]]
name = "block"
box = { center = [0.4, 0.5, 0.5], size = [0.2, 0.2, 0.2] }
"""


def line_demos(scene, n=50) -> Demonstrations:
    start = np.full(scene.dimension, 0.1)
    pos = start + (scene.goal - start) * np.linspace(0, 1, n)[:, None]
    vel = np.gradient(pos, 0.01, axis=0)
    return Demonstrations(pos, vel, np.array([n]), scene.goal.copy(), 0.01, scene=scene.name)


def test_the_arm_guarantees_refine_then_certify_in_3d(tmp_path):
    scene = parse_scene(BOX3)
    policy = random_policy(scene, (8,), gain=0.1)
    refined, record, files = run_arm_guarantees(
        scene, policy, line_demos(scene), tmp_path, False,
        refine={"rounds": 0}, certify={"depth": 1, "cell_size": 0.25},
    )  # fmt: skip
    assert [f.name for f in files] == ["lyapunov_refined.lp", "certificate_summary.json"]
    summary = json.loads((tmp_path / "certificate_summary.json").read_text())
    # The arm defaults under the overrides: no boundary splits, the relaxations everywhere.
    assert summary["settings"]["linear"] == ARM_CERTIFY_DEFAULTS["linear"] == "always"
    assert summary["settings"]["boundary_depth"] == 0 and summary["settings"]["depth"] == 1
    cert = record["certificate"]
    assert cert["certified_fraction"] > 0.9 and cert["rho"] > 0
    region = cert["start_region"]  # the demonstration's start, (0.1, 0.1, 0.1)
    assert region["starts"] == 1 and region["rho"] == cert["rho"]
    assert region["contained"] == (region["in_region"] == 1)
    assert region["contained"] == (region["max_value"] < cert["rho"])
    assert region["rho_free"] == cert["rho_free"]  # None (JSON's +inf): no open leaf
    assert region["contained_free"] == (region["in_free_sublevel"] == 1)
    assert record["refinement"]["status"] == "clean" and "dense" not in record
    assert set(record["wall_times_s"]) == {"refine_s", "certify_s"}
    assert refined.dimension == 3
    # The arm report renders the section as the 2D report does, with the start region.
    from lyapunov_policy.experiments.arm_report import _guarantees

    text = _guarantees(record)
    assert text.startswith("\n## Guarantees") and "lyapunov_refined.lp" in text
    assert f"Training starts in the certified region {{V < ρ}}: {region['in_region']} of 1" in text
    assert f"in S ∪ {{V < ρ}}: {region['in_invariant']} of 1" in text
    assert region["in_invariant"] >= region["in_region"]
    assert "Certified invariant set S" in text and 0 <= cert["invariant_fraction"] <= 1
    # Clean at round 0: no empty table of rounds; a tiny region is not "at least 0.00%".
    assert record["refinement"]["rounds"] == []
    assert "| round |" not in text and "No refinement round ran" in text
    tiny = json.loads(json.dumps(record))
    tiny["certificate"]["region_of_attraction_fraction"] = 2e-7
    assert "covers at least 2e-05% (ρ is small" in _guarantees(tiny)
    assert _guarantees(None) == ""


def test_the_arm_guarantees_refuse_a_2d_scene(tmp_path):
    scene = parse_scene(block_scene())
    with pytest.raises(LyapunovPolicyError, match="for 3D arm scenes; 'block' is 2D"):
        run_arm_guarantees(scene, random_policy(scene, (8,)), line_demos(scene), tmp_path, False)
