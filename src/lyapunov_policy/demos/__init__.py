"""Stage 2, demonstrations: trajectory optimisation, parallel collection, the dataset."""
