"""Stage 9, experiments: ``reproduce`` for a 2D scene and for the arm, the LASA benchmark."""
