"""Stage 1, the scene: convex hulls, signed distance, the exact clearance kernels, scene files.

``hull`` holds :class:`ConvexHull`, ``distance`` coal's signed distance, ``clearance`` the exact
batched clearance kernels (``geometry`` re-exports all three), ``scene`` the :class:`Scene` and
its loader, ``parse`` the TOML readers; ``builtin/`` the built-in scene files.
"""
