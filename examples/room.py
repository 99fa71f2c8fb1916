"""A room with obstacles of different shapes, built in code with the SceneBuilder (the same
scene as examples/scenes/room.toml).

    python examples/room.py [--quick] [--outdir results/room]
"""

from lyapunov_policy.scene.builder import SceneBuilder
from pipeline import arguments, run

PENTAGON = [[0.35, 0.9], [0.43, 0.84], [0.4, 0.75], [0.3, 0.75], [0.27, 0.84]]


def room():
    return (
        SceneBuilder(dimension=2, name="room", description="four convex shapes in a unit room")
        .limits([0.0, 0.0], [1.0, 1.0])
        .goal([0.9, 0.9])
        .velocity_limit([0.5, 0.5])
        .safety_distance(0.02)
        .robot_box([0.06, 0.04])
        .polygon_obstacle("triangle", [[0.15, 0.55], [0.35, 0.55], [0.25, 0.75]])
        .box_obstacle("table", center=[0.55, 0.35], size=[0.3, 0.1], angle=0.5)
        .polygon_obstacle(
            "hexagon",
            [[0.70, 0.62], [0.65, 0.71], [0.55, 0.71], [0.50, 0.62], [0.55, 0.53], [0.65, 0.53]],
        )
        .polygon_obstacle("pentagon", PENTAGON)
        .demonstrations(grid_step=0.1, via_points=40)
        .evaluation(dt=0.01, steps=1500, tolerance=0.02)
        .build()
    )


if __name__ == "__main__":
    args = arguments(__doc__)
    run(room(), args.outdir, args.quick, args.workers)
