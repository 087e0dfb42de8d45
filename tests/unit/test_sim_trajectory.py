"""Pure trajectory validation and interpolation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from messages.hardware import PANDA_READY_Q_RAD
from robot_sim.trajectory import JointLimits, sample_trajectory, validate_trajectory

NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
# Panda limits as in pybullet_data's panda.urdf (test data).
LIMITS = JointLimits(
    names=NAMES,
    lower_rad=(-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671),
    upper_rad=(2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671),
    velocity_rad_s=(2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61),
)
Q0 = np.array(PANDA_READY_Q_RAD)


def _validate(names, pos, t, q0=Q0, **kw):
    return validate_trajectory(names, pos, t, q0, LIMITS, **kw)


def test_reorders_columns_and_prepends_current_state() -> None:
    perm = [6, 0, 5, 1, 4, 2, 3]
    goal = Q0 + np.linspace(0.1, 0.4, 7)
    pts = np.vstack([Q0 + 0.05, goal])
    traj = _validate([NAMES[i] for i in perm], pts[:, perm], [1.0, 2.0])
    np.testing.assert_allclose(traj.times_s, [0.0, 1.0, 2.0])
    np.testing.assert_allclose(traj.positions_rad, np.vstack([Q0, pts]))
    assert traj.duration_s == 2.0
    np.testing.assert_allclose(traj.final_rad, goal)


def test_first_point_at_zero_must_match_current_state() -> None:
    pts = np.vstack([Q0 + 0.04, Q0 + 0.2])
    traj = _validate(NAMES, pts, [0.0, 1.0])
    assert len(traj.times_s) == 2  # nothing prepended
    pts[0, 3] = Q0[3] + 0.06
    with pytest.raises(ValueError, match="from the current state at joint panda_joint4"):
        _validate(NAMES, pts, [0.0, 1.0])


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda p, t: p.__setitem__((1, 2), np.nan), "non-finite position at point 1"),
        (lambda p, t: t.__setitem__(1, np.inf), "non-finite time"),
        (lambda p, t: p.__setitem__((1, 3), 0.1), "panda_joint4 = 0.1000 rad outside limits"),
        (lambda p, t: p.__setitem__((0, 1), -1.9), "panda_joint2 .* outside limits"),
        (lambda p, t: t.__setitem__(1, 0.5), "not strictly increasing at point 1"),
        (lambda p, t: t.__setitem__(1, 1.0), "not strictly increasing"),
        (lambda p, t: t.__setitem__(0, -0.1), "negative"),
        (lambda p, t: p.__setitem__((1, 0), Q0[0] + 2.5), "too fast: segment 1->2 .*panda_joint1"),
    ],
)
def test_invalid_trajectories_are_rejected_with_reason(mutate, message: str) -> None:
    pts = np.vstack([Q0 + 0.01, Q0 + 0.1])
    t = np.array([1.0, 2.0])
    mutate(pts, t)
    with pytest.raises(ValueError, match=message):
        _validate(NAMES, pts, t)


def test_first_segment_from_current_state_counts_for_speed() -> None:
    pts = (Q0 + np.r_[0, 0, 0, 0, 0, 0, 1.0])[None, :]
    with pytest.raises(ValueError, match="too fast: segment 0->1 .*panda_joint7"):
        _validate(NAMES, pts, [0.3])  # 3.33 rad/s > 2.61 * 1.05


def test_velocity_margin() -> None:
    dq = 2.175 * 1.04
    pts = (Q0 + np.r_[dq, 0, 0, 0, 0, 0, 0])[None, :]
    _validate(NAMES, pts, [1.0])  # within the 5 % margin
    with pytest.raises(ValueError, match="too fast"):
        _validate(NAMES, pts, [1.0], velocity_margin=1.0)


@pytest.mark.parametrize(
    ("names", "message"),
    [
        (NAMES[:6] + ("panda_finger_joint1",), r"missing \['panda_joint7'\], unknown"),
        (NAMES[:6] + ("panda_joint1",), "duplicate joint names"),
        (NAMES[:6], "missing"),
    ],
)
def test_wrong_joint_names(names: tuple, message: str) -> None:
    pts = np.tile(Q0 + 0.1, (2, 1))[:, : len(names)]
    with pytest.raises(ValueError, match=message):
        _validate(names, pts, [1.0, 2.0])


def test_wrong_shapes() -> None:
    with pytest.raises(ValueError, match="positions must be N x 7"):
        _validate(NAMES, Q0, [1.0])
    with pytest.raises(ValueError, match="one entry per point"):
        _validate(NAMES, np.tile(Q0, (2, 1)), [1.0])
    with pytest.raises(ValueError, match="1..100000 points"):
        _validate(NAMES, np.zeros((0, 7)), np.zeros(0))


def test_validated_arrays_are_read_only() -> None:
    traj = _validate(NAMES, (Q0 + 0.1)[None, :], [1.0])
    with pytest.raises(ValueError):
        traj.positions_rad[0, 0] = 1.0


def test_sample_is_linear_with_segment_velocity() -> None:
    pts = np.vstack([Q0 + 0.2, Q0 - 0.1])
    traj = _validate(NAMES, pts, [1.0, 3.0])
    q, qd = sample_trajectory(traj, 0.5)
    np.testing.assert_allclose(q, Q0 + 0.1)
    np.testing.assert_allclose(qd, np.full(7, 0.2))
    q, qd = sample_trajectory(traj, 2.0)
    np.testing.assert_allclose(q, Q0 + 0.05)
    np.testing.assert_allclose(qd, np.full(7, -0.15))
    for t, q_exp in [(-1.0, Q0), (0.0, Q0), (1.0, Q0 + 0.2), (3.0, Q0 - 0.1), (9.0, Q0 - 0.1)]:
        q, qd = sample_trajectory(traj, t)
        np.testing.assert_allclose(q, q_exp, atol=1e-12)
    np.testing.assert_allclose(sample_trajectory(traj, 9.0)[1], 0.0)


@settings(max_examples=100, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(1, 8),
    t=st.floats(-0.5, 10.0),
)
def test_sample_stays_within_neighbouring_points(seed: int, n: int, t: float) -> None:
    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.2, 1.0, n)
    times = np.cumsum(dt)
    steps = rng.uniform(-0.1, 0.1, (n, 7)) * dt[:, None]
    pts = np.clip(Q0 + np.cumsum(steps, axis=0), LIMITS.lower_rad, LIMITS.upper_rad)
    traj = _validate(NAMES, pts, times)
    q, qd = sample_trajectory(traj, t)
    k = int(np.clip(np.searchsorted(traj.times_s, t) - 1, 0, len(traj.times_s) - 1))
    nb = traj.positions_rad[k : k + 2]
    assert np.all(q >= nb.min(axis=0) - 1e-12) and np.all(q <= nb.max(axis=0) + 1e-12)
    assert np.all(np.abs(qd) <= 1.05 * np.asarray(LIMITS.velocity_rad_s))


def test_joint_limits_consistency() -> None:
    with pytest.raises(ValueError, match="differ in length"):
        JointLimits(names=("a", "b"), lower_rad=(0.0,), upper_rad=(1.0,), velocity_rad_s=(1.0,))
    with pytest.raises(ValueError, match="duplicate"):
        JointLimits(("a", "a"), (0.0, 0.0), (1.0, 1.0), (1.0, 1.0))
