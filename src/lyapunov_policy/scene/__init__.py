"""Stage 1, the scene: convex hulls, signed distance, the exact clearance kernels, scene files.

``geometry`` holds the hulls and distance queries, ``scene`` the :class:`Scene` and its TOML
loader; ``builtin/`` the built-in scene files.
"""
