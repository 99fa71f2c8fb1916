"""Stage 3, learning: the Lyapunov network and SEDS, and the ``train`` dispatcher."""
