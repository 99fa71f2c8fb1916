"""A U-shaped trap, made with the 2D helper planar_scene (the same scene as
examples/scenes/trap.toml).

    python examples/trap.py [--quick] [--outdir results/trap]
"""

from lyapunov_policy.scene.builder import planar_scene
from pipeline import arguments, run


def trap():
    def box(name, center, size):
        return {"name": name, "box": {"center": center, "size": size}}

    return planar_scene(
        limits=([0.0, 0.0], [1.0, 1.0]),
        goal=[0.9, 0.5],
        robot_size=0.05,
        obstacles=[
            box("bottom", [0.7, 0.5], [0.05, 0.5]),
            box("arm_low", [0.5, 0.275], [0.45, 0.05]),
            box("arm_high", [0.5, 0.725], [0.45, 0.05]),
        ],
        velocity_limit=0.5,
        safety_distance=0.02,
        name="trap",
        demonstrations={"grid_step": 0.1, "via_points": 40},
        evaluation={"dt": 0.01, "steps": 2000, "tolerance": 0.02},
    )


if __name__ == "__main__":
    args = arguments(__doc__)
    run(trap(), args.outdir, args.quick, args.workers)
