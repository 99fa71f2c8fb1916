"""Stage 4, obstacle avoidance: modulation of a nominal policy around convex obstacles."""
