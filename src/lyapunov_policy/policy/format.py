"""The layout of a model file (``.lp``): its format tag and version, and the training state.

What both the contract (:meth:`~lyapunov_policy.policy.Policy.save`) and the file reader
(:mod:`lyapunov_policy.policy.file`) need; it imports no other module of the package but
:mod:`~lyapunov_policy.policy.checks` (for the array type).
"""

from __future__ import annotations

from typing import Any

from lyapunov_policy.policy.checks import FloatArray

FILE_FORMAT = "lyapunov-policy"
# The layout of the file itself (metadata keys, array naming); files without the key are 1.
FORMAT_VERSION = 1
TRAINING_PREFIX = "train."  # arrays only training needs


def strip_training(
    tensors: dict[str, FloatArray], config: dict[str, Any]
) -> tuple[dict[str, FloatArray], dict[str, Any]]:
    """(arrays, config) of a policy state without the training state.

    Drops the arrays named ``train.*`` (also below any number of ``inner.`` prefixes, the
    wrapper convention of :class:`~lyapunov_policy.avoidance.modulation.ModulatedPolicy`) and
    sets every ``training`` entry of the config (and of nested ``inner_config``) to None.
    """

    def is_training(key: str) -> bool:
        while key.startswith("inner."):
            key = key[len("inner.") :]
        return key.startswith(TRAINING_PREFIX)

    def strip_config(cfg: dict[str, Any]) -> dict[str, Any]:
        out = dict(cfg)
        if "training" in out:
            out["training"] = None
        if isinstance(out.get("inner_config"), dict):
            out["inner_config"] = strip_config(out["inner_config"])
        return out

    return {k: v for k, v in tensors.items() if not is_training(k)}, strip_config(config)
