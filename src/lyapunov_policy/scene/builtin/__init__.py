"""Built-in scene files (TOML), loaded by name with :func:`lyapunov_policy.load_scene`."""
