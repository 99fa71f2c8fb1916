"""Small scene texts shared by several test modules."""

from __future__ import annotations


def block_scene(via_points: int = 20, steps: int = 400) -> str:
    """One 0.2 m block above the straight line from the left half to the goal (0.9, 0.5)."""
    return f"""
name = "block"
dimension = 2
goal = [0.9, 0.5]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02

[robot]
vertices = [[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]

[[obstacles]]
name = "block"
box = {{ center = [0.5, 0.75], size = [0.2, 0.2] }}

[demonstrations]
grid_step = 0.1
via_points = {via_points}

[evaluation]
dt = 0.01
steps = {steps}
tolerance = 0.02
"""


#: A wall from the bottom to the top splits this workspace: the left half cannot reach the goal.
DIVIDED = """
name = "divided"
dimension = 2
goal = [0.9, 0.5]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02

[robot]
vertices = [[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]

[[obstacles]]
name = "divider"
box = { center = [0.5, 0.5], size = [0.1, 1.2] }

[demonstrations]
grid_step = 0.2
via_points = 20
"""


#: One block between the starts and the goal, with tiny budgets: the end-to-end reproduce() runs.
SMALL = """
name = "small"
description = "one block between the starts and the goal"
dimension = 2
goal = [0.85, 0.2]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
velocity_limit = 0.5
safety_distance = 0.02
[robot]
vertices = [[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]
[[obstacles]]
name = "block"
box = { center = [0.5, 0.45], size = [0.2, 0.3] }
[demonstrations]
grid_step = 0.25
via_points = 20
[evaluation]
dt = 0.02
steps = 300
tolerance = 0.03
dense_grid_step = 0.2
[seds]
components = 2
"""
