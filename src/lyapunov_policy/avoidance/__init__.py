"""Stage 4, obstacle avoidance: modulation of a nominal policy around convex obstacles.

``modulation`` is the entry point (:class:`ModulatedPolicy`, :func:`avoid`); ``settings``,
``matrix``, ``reference``, ``step_bound`` and ``single`` (the B = 1 twin) hold the parts.
"""
