"""HeldObjects: a carried object's predicted pose follows the hand until the gripper opens."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend.held import OPEN_TOLERANCE_M, HeldObjects
from estimator.frontend.self_filter import PANDA_READY_Q, panda_fk
from messages.se3 import make_T, rot_z


def tcp(q, width, base=None):
    return panda_fk(q, 0.5 * width, base)["tcp"]


@pytest.mark.parametrize("base", [None, make_T(rot_z(0.4), (0.1, -0.2, 0.0))])
def test_prediction_moves_with_the_hand_and_stays_where_released(base):
    held = HeldObjects(base)
    q0 = np.asarray(PANDA_READY_Q, dtype=float)
    T_bo = tcp(q0, 0.04, base) @ make_T(rot_z(0.3), (0.0, 0.005, 0.01))  # 1 cm into the fingers
    assert held.predicted("a") is None and "a" not in held
    held.grasped("a", T_bo, q0, 0.04)
    np.testing.assert_allclose(held.predicted("a"), T_bo, atol=1e-12)
    q1 = q0 + np.array([0.3, -0.2, 0.1, 0.25, 0.0, -0.3, 0.5])
    held.update(q1, 0.04 + 0.5 * OPEN_TOLERANCE_M)  # fingers settle a little: still held
    T_ho = np.linalg.inv(tcp(q0, 0.04, base)) @ T_bo
    np.testing.assert_allclose(
        held.predicted("a"), tcp(q1, 0.04 + 0.5 * OPEN_TOLERANCE_M, base) @ T_ho, atol=1e-9
    )
    assert not held.released("a")
    held.update(q1, 0.08)  # the gripper opens: released where the hand was
    at_release = held.predicted("a")
    held.update(q0, 0.08)  # the arm retreats: the object stays
    np.testing.assert_allclose(held.predicted("a"), at_release, atol=1e-12)
    assert held.released("a")
    assert not np.allclose(at_release, T_bo)
    held.forget("a")
    assert held.predicted("a") is None


def test_a_closing_gripper_is_still_holding_and_bad_poses_are_refused():
    held = HeldObjects()
    q0 = np.asarray(PANDA_READY_Q, dtype=float)
    held.grasped("a", tcp(q0, 0.05), q0, 0.05)
    held.update(q0, 0.0)  # slipped out and closed on nothing: not a release (the width fell)
    assert not held.released("a")
    with pytest.raises(ValueError, match="finite 4x4"):
        held.grasped("b", np.full((4, 4), np.nan), q0, 0.05)
    with pytest.raises(ValueError):
        held.grasped("b", np.eye(4), q0[:6], 0.05)
    assert "b" not in held
