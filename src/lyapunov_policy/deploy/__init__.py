"""Stage 9, deployment: a policy outside the training environment.

:mod:`.export` writes a model as an ONNX graph of its nominal policy (``state`` (B, d) →
``velocity`` (B, d), ``value`` (B,), ``gradient`` (B, d)) or as a runtime bundle (the arrays and
config a policy needs at run time, nothing of training); :mod:`.onnx_graph` builds the graphs
by hand (forward and input-gradient passes, the speed law); :mod:`.bundle` reads and writes the
bundles; :mod:`.runtime` loads a ``.lp`` file or a bundle with NumPy alone (no torch, no
CasADi) and checks every state it is given; the ``fast*`` modules hold the compiled
low-latency control step.
"""
