"""Figures (matplotlib, Agg backend). Kept out of the numerical modules."""
