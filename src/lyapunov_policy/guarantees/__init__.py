"""Stage 6, whole-workspace guarantees: falsifier, sound certificate, refinement."""
