"""Stage 5, evaluation: rollouts, the dense-grid check, trajectory metrics, ``evaluate``."""
