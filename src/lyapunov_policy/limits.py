"""The documented limits on what a file or a call may ask for (``docs/limits.md``).

Each limit is a named constant with the reason it has the value it has; the readers of scene,
dataset and model files refuse anything beyond them up front, with a message that names the
file, the key, the value and the limit, instead of failing later (a raw coal error, a hang, an
exhausted memory). A core module: every stage may import it, it imports nothing of the library.
"""

from __future__ import annotations

# -- files ------------------------------------------------------------------------------------
MAX_SCENE_FILE_BYTES = 4 * 1024**2  # a scene TOML (the built-in ones are < 4 KiB)
MAX_TEXT_BYTES = 16 * 1024**2  # a text field stored in a dataset (scene TOML, metadata JSON)
MAX_DATASET_BYTES = 2 * 1024**3  # decompressed size of one dataset array (read from its header)
MAX_MEMORY_BYTES = 8 * 1024**3  # what one request may allocate (grids, batches, networks)

# -- scene geometry (metres) -------------------------------------------------------------------
MAX_COORDINATE = 1e6  # |any position, vertex, limit| in a file; coal and Qhull lose digits beyond
MIN_SCENE_SCALE = 1e-3  # m, the workspace's largest side: the kernels' tolerances are absolute
MIN_RELATIVE_WIDTH = 1e-9  # a hull's width / scene scale: thinner hulls are slivers (Qhull)
MIN_COORDINATE_WIDTH = 1e-10  # a hull's width / its largest |coordinate|: float64 cannot resolve
MAX_RELATIVE_EXTENT = 1e3  # a hull's diameter / scene scale: larger hulls are "huge"
MAX_HULL_VERTICES = 1000  # vertices per hull in a scene file (time and memory of the kernels)
MAX_HULL_POINTS = 1_000_000  # points given to one ConvexHull (C-space hulls have n_a·n_b)
MAX_VERTEX_NEIGHBORS = 254  # coal's Convex: a vertex with 255+ neighbours fails "Too many ..."
MAX_POLYGON_VERTICES = 252  # 2D: the prism's cap fan gives a vertex n + 2 neighbours in coal
MAX_CYLINDER_SIDES = 252  # the same fan on a cylinder's caps
MAX_OBSTACLES = 1000  # obstacles per scene

# -- coal's reliable range (signed_distance falls back to the exact kernel outside it) ---------
COAL_MIN_WIDTH = 5e-3  # m: below it GJK/EPA's absolute tolerances give wrong signs
COAL_MIN_ASPECT = 1e-4  # width / diameter of a hull: slivers below it
COAL_MAX_DIAMETER = 1e6  # m

# -- sampling and time ----------------------------------------------------------------------
MAX_GRID_POINTS = 1_000_000  # points of a start grid that a grid step implies
MAX_VIA_POINTS = 10_000  # N of one trajectory optimisation (IPOPT's NLP has N·d variables)
MAX_STEPS = 1_000_000  # Euler steps of one rollout (rollouts keep every step of every start)
MAX_DURATION = 1e6  # s: a trajectory, a rollout (dt·steps), the time to cross the workspace
MIN_DURATION = 1e-6  # s: the shortest time to cross the workspace at the velocity limit
MIN_DT = 1e-9  # s: the shortest time step of a dataset
MAX_SEDS_COMPONENTS = 100  # Gaussians of a SEDS model

# -- datasets and models -----------------------------------------------------------------------
MAX_DATASET_DIMENSION = 32  # columns of a dataset's positions
MAX_NETWORK_WIDTH = 4096  # hidden units per layer of a Lyapunov network in a model file
