"""Stage 10, the command-line interface: argument parsing only, one module per group of
subcommands (each defines ``register(sub)``), :mod:`lyapunov_policy.cli.main` the entry point."""
