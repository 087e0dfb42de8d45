"""Panda joint names and the JointState helper shared by the nodes."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend.node import _JointHistory
from messages.robot import PANDA_ARM_JOINTS, PANDA_FINGER_JOINTS, arm_and_gripper
from messages.types import JointState
from messages.validate import MessageError


def _js(t: float, q: np.ndarray, w: float, order=None) -> JointState:
    names = list(PANDA_ARM_JOINTS + PANDA_FINGER_JOINTS)
    pos = list(q) + [w / 2, w / 2]
    if order is not None:
        names = [names[i] for i in order]
        pos = [pos[i] for i in order]
    z = np.zeros(len(names))
    return JointState(t, tuple(names), np.array(pos), z, z)


def test_arm_and_gripper_any_order():
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, 7)
    q2, w = arm_and_gripper(_js(0.0, q, 0.05, order=rng.permutation(9)))
    np.testing.assert_allclose(q2, q)
    assert w == pytest.approx(0.05)


def test_arm_and_gripper_missing_joint():
    js = JointState(0.0, ("panda_joint1",), np.zeros(1), np.zeros(1), np.zeros(1))
    with pytest.raises(MessageError, match="lacks Panda joints"):
        arm_and_gripper(js)


def test_joint_history_nearest_stamp_and_skew():
    h = _JointHistory(100)
    for k in range(10):
        h.add(_js(0.01 * k, np.full(7, float(k)), 0.08))
    q, w = h.nearest(0.052, max_skew_s=0.02)
    assert q[0] == 5.0 and w == pytest.approx(0.08)
    assert h.nearest(0.5, max_skew_s=0.02) is None
    # a clock reset (sim restarted) clears the history instead of mixing runs
    h.add(_js(0.0, np.full(7, 42.0), 0.0))
    q, _ = h.nearest(0.0, max_skew_s=0.02)
    assert q[0] == 42.0
