"""The Mecademic Meca500 R3 of the paper's Experiments 2-3, from its published kinematics.

Joint origins, axes, limits and speeds, and one box per link; the flange is at
(0.2025, 0, 0.308) m at q = 0 (checked against the manufacturer's URDF in tests/arm).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from lyapunov_policy.arm.robot import PAYLOAD_SHAPES, Joint, Payload, RobotModel
from lyapunov_policy.errors import RobotError
from lyapunov_policy.scene.geometry import ConvexHull

#: Joints of the Meca500 R3: origin in the parent frame (m), axis, limits (rad), speed (rad/s).
MECA500_JOINTS = (
    ("J1", (0.012498, 0.0, 0.091), (0.0, 0.0, 1.0), -3.05433, 3.05433, 2.61799),
    ("J2", (0.0, 0.0, 0.044), (0.0, 1.0, 0.0), -1.22173048, 1.5708, 2.61799),
    ("J3", (0.0, 0.0, 0.135), (0.0, 1.0, 0.0), -2.35619, 1.22173048, 3.14159),
    ("J4", (0.0, 0.0, 0.038), (1.0, 0.0, 0.0), -2.96706, 2.96706, 5.23599),
    ("J5", (0.12, 0.0, 0.0), (0.0, 1.0, 0.0), -2.00713, 2.00713, 5.23599),
    ("J6", (0.07, 0.0, 0.0), (1.0, 0.0, 0.0), -3.14159, 3.14159, 8.72665),
)

#: One box per link in its own frame, (lower corner, upper corner) in m, sized to enclose the
#: real link (the manufacturer's collision shapes, with about 1 mm of margin).
MECA500_LINK_BOXES = (
    ("base", (-0.0745, -0.046, 0.0), (0.0585, 0.046, 0.094)),
    ("link1", (-0.0435, -0.0525, 0.0), (0.0435, 0.051, 0.0775)),
    ("link2", (-0.041, -0.0525, -0.0325), (0.033, 0.051, 0.164)),
    ("link3", (-0.0283, -0.033, -0.0407), (0.0632, 0.037, 0.062)),
    ("link4", (0.0617, -0.0375, -0.023), (0.1434, 0.0339, 0.024)),
    ("link5", (-0.0227, -0.0245, -0.0239), (0.0705, 0.0427, 0.0231)),
    ("link6", (-0.0062, -0.0142, -0.0143), (0.0005, 0.0142, 0.0142)),
)


def meca500(
    payload_size: ArrayLike = (0.03, 0.03, 0.03),
    payload_offset: ArrayLike = (0.0165, 0.0, 0.0),
    base_position: ArrayLike = (0.0, 0.0, 0.0),
    rest: ArrayLike = (0.0, 0.3, 0.3, 0.0, -0.6, 0.0),
    payload_shape: str = "cylinder",
    free_yaw: bool | None = None,
) -> RobotModel:
    """The Mecademic Meca500 R3 holding a payload (``payload_shape`` "cylinder": an upright can
    of diameter ``payload_size[0]`` and height ``payload_size[2]``; "box": a box of those side
    lengths) centred at ``payload_offset`` in the flange frame (m), with its base frame (the
    centre of the bottom plate) at ``base_position`` (world, m).

    The payload is held at the flange orientation of q = 0 (tool axis along world +x). IK keeps
    that orientation, up to a turn about the vertical when ``free_yaw`` (default: for the
    cylinder, whose shape the turn does not change): the freedom lets the tracker pass the
    wrist singularity and work along joint limits. ``rest`` is the IK starting posture (rad).
    """
    size = np.asarray(payload_size, dtype=np.float64).reshape(3)
    offset = np.asarray(payload_offset, dtype=np.float64).reshape(3)
    if np.any(size <= 0) or not np.all(np.isfinite(size)):
        raise RobotError(f"payload size must be finite and > 0, got {size.tolist()}")
    if payload_shape not in PAYLOAD_SHAPES:
        raise RobotError(
            f"payload shape must be one of {', '.join(PAYLOAD_SHAPES)}, got {payload_shape!r}"
        )
    if payload_shape == "cylinder" and size[0] != size[1]:
        raise RobotError(
            f"a cylindrical payload has one diameter: payload_size[0] == payload_size[1], got "
            f"{size.tolist()}"
        )
    joints = [
        Joint(n, np.array(o), np.array(a), lo, hi, v) for n, o, a, lo, hi, v in MECA500_JOINTS
    ]
    links = []
    for name, lo, hi in MECA500_LINK_BOXES:
        lo_a, hi_a = np.array(lo), np.array(hi)
        links.append(ConvexHull.box((lo_a + hi_a) / 2, hi_a - lo_a, [0.0, 0.0, 0.0], name=name))
    tb = np.eye(4)
    tb[:3, 3] = np.asarray(base_position, dtype=np.float64).reshape(3)
    return RobotModel(
        "meca500",
        joints,
        links,
        Payload(size, offset, payload_shape),
        T_world_base=tb,
        payload_rotation=np.eye(3),
        rest=rest,
        free_yaw=payload_shape == "cylinder" if free_yaw is None else free_yaw,
    )


__all__ = ["MECA500_JOINTS", "MECA500_LINK_BOXES", "meca500"]
