"""The robot side of the contract: Panda joint names as they travel in JointState."""

from __future__ import annotations

import numpy as np

from messages.types import JointState
from messages.validate import MessageError

__all__ = ["PANDA_ARM_JOINTS", "PANDA_FINGER_JOINTS", "arm_and_gripper"]

PANDA_ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
PANDA_FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")


def arm_and_gripper(js: JointState) -> tuple[np.ndarray, float]:
    """(arm joint positions (7,) rad, gripper width m = sum of both fingers) from a JointState."""
    idx = {n: i for i, n in enumerate(js.names)}
    missing = [n for n in PANDA_ARM_JOINTS + PANDA_FINGER_JOINTS if n not in idx]
    if missing:
        raise MessageError(f"joint state lacks Panda joints {missing}")
    q = np.array([js.position[idx[n]] for n in PANDA_ARM_JOINTS], dtype=float)
    return q, float(sum(js.position[idx[n]] for n in PANDA_FINGER_JOINTS))
