"""Stage 7, the arm: robot model and IK, joint-space trajectory optimisation, simulators."""
