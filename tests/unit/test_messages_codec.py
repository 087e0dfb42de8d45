"""Round trips of every messages.types domain type through codec.encode / codec.decode.

Poses must come back to 1e-9 (m, rad), covariances to 1e-9 relative, stamps to 1 ns; arrays
of float64 / float32 and strings exactly. Also checks what lands on the wire (ROS semantics).
"""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from messages import codec
from messages import types as m
from messages.covariance import gtsam_to_ros_cov
from messages.keys import TOPICS
from messages.se3 import make_T, rot_z
from messages.typestore import typestore
from tests.support.msg_strategies import (
    FAST,
    K_DEFAULT,
    assert_cov_close,
    assert_pose_close,
    assert_stamp_close,
    finite,
    ident,
    object_ids,
    poses,
    ros_msg_of,
    sample_objects,
    spd_covariances,
    stamps,
    texts,
    uint32,
)


def roundtrip(obj, camera_id: str | None = None):
    raw = codec.encode(obj)
    assert isinstance(raw, bytes)
    return codec.decode(type(obj), raw, camera_id=camera_id)


# ---------------------------------------------------------------- registry
def test_every_domain_type_has_a_codec_and_a_topic():
    nested = {m.Symmetry, m.AlternativePose, m.PoseHypothesis}  # fields of other messages, never sent alone
    classes = [
        c
        for _, c in inspect.getmembers(m, inspect.isclass)
        if dataclasses.is_dataclass(c) and c not in nested
    ]
    constants = {"COV_OK", "COV_UNAVAILABLE", "SYMMETRY_KINDS", "CARRYING_STATES", "MAX_HYPOTHESES"}
    assert {c.__name__ for c in classes} == set(m.__all__) - constants - {c.__name__ for c in nested}
    topic_types = {t.msgtype for t in TOPICS}
    for c in classes:
        mt = codec.msgtype_of(c)
        assert mt in typestore().types, mt
        # Every domain type travels on some named topic of keys.TOPICS.
        assert mt in topic_types, f"{c.__name__} ({mt}) is not carried by any topic"
    assert set(sample_objects()) == {c.__name__ for c in classes}


def test_encode_unknown_type_is_message_error():
    with pytest.raises(codec.MessageError, match="no codec for dict"):
        codec.encode({"stamp_s": 1.0})


# ---------------------------------------------------------------- simple types
@FAST
@given(stamps)
def test_clock_roundtrip(t):
    out = roundtrip(m.Clock(t))
    assert isinstance(out, m.Clock)
    assert_stamp_close(out.stamp_s, t)


@FAST
@given(stamps)
def test_robot_stop_roundtrip(t):
    out = roundtrip(m.RobotStop(t))
    assert isinstance(out, m.RobotStop)
    assert_stamp_close(out.stamp_s, t)


def test_stamp_at_int32_seconds_limit_roundtrips():
    t = float(2**31 - 1) + 0.25
    assert_stamp_close(roundtrip(m.Clock(t)).stamp_s, t)


@FAST
@given(
    stamps,
    st.lists(texts, min_size=1, max_size=12, unique=True).flatmap(
        lambda names: st.tuples(
            st.just(tuple(names)),
            *[hnp.arrays(np.float64, len(names), elements=finite) for _ in range(3)],
        )
    ),
)
def test_joint_state_roundtrip(t, data):
    names, pos, vel, eff = data
    out = roundtrip(m.JointState(t, names, pos, vel, eff))
    assert out.names == names
    assert_stamp_close(out.stamp_s, t)
    for a, b in ((out.position, pos), (out.velocity, vel), (out.effort, eff)):
        assert a.dtype == np.float64
        np.testing.assert_array_equal(a, b)


def test_joint_state_64_joints_is_the_limit():
    names = tuple(f"j{k}" for k in range(64))
    z = np.arange(64.0)
    assert roundtrip(m.JointState(0.0, names, z, z, z)).names == names


@FAST
@given(
    stamps,
    ident,
    hnp.arrays(
        np.float32,
        hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=9),
        elements=st.one_of(st.floats(0.0, 20.0, width=32, allow_nan=False), st.just(float("nan"))),
    ),
)
def test_depth_image_roundtrip(t, cam, depth):
    out = roundtrip(m.DepthImage(t, cam, depth))
    assert out.camera_id == cam
    assert_stamp_close(out.stamp_s, t)
    assert out.depth_m.dtype == np.float32
    assert out.depth_m.shape == depth.shape
    np.testing.assert_array_equal(out.depth_m, depth)  # NaN positions must match too


def test_depth_image_wire_is_32fc1_row_major_little_endian():
    rng = np.random.default_rng(3)
    d = rng.uniform(0.3, 2.0, size=(240, 320)).astype(np.float32)
    d[10, 20] = np.nan
    r = ros_msg_of(m.DepthImage(4.0, "front", d))
    assert (r.height, r.width, r.step, r.encoding, r.is_bigendian) == (240, 320, 1280, "32FC1", 0)
    assert r.header.frame_id == "camera_front_optical"
    assert bytes(r.data) == d.astype("<f4").tobytes()
    np.testing.assert_array_equal(roundtrip(m.DepthImage(4.0, "front", d)).depth_m, d)


def test_depth_image_from_float64_is_sent_as_float32():
    d = np.array([[0.5, 1.25], [np.nan, 3.0]])
    out = roundtrip(m.DepthImage(0.0, "front", d))
    np.testing.assert_array_equal(out.depth_m, d.astype(np.float32))


@FAST
@given(
    stamps,
    ident,
    st.integers(1, 4096),
    st.integers(1, 4096),
    st.floats(1.0, 5000.0),
    st.floats(1.0, 5000.0),
    st.floats(-100.0, 5000.0),
    st.floats(-100.0, 5000.0),
    st.floats(-1.0, 1.0),
)
def test_camera_info_roundtrip(t, cam, w, h, fx, fy, cx, cy, skew):
    K = np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    out = roundtrip(m.CameraInfo(t, cam, w, h, K))
    assert (out.camera_id, out.width_px, out.height_px) == (cam, w, h)
    assert_stamp_close(out.stamp_s, t)
    np.testing.assert_array_equal(out.K, K)


def test_camera_info_wire_has_k_row_major_and_p_equal_to_k_zero():
    r = ros_msg_of(m.CameraInfo(0.0, "front", 320, 240, K_DEFAULT))
    np.testing.assert_array_equal(np.asarray(r.k).reshape(3, 3), K_DEFAULT)
    P = np.asarray(r.p).reshape(3, 4)
    np.testing.assert_array_equal(P[:, :3], K_DEFAULT)
    np.testing.assert_array_equal(P[:, 3], 0.0)
    np.testing.assert_array_equal(np.asarray(r.r).reshape(3, 3), np.eye(3))
    assert (r.width, r.height, r.header.frame_id) == (320, 240, "camera_front_optical")


# ---------------------------------------------------------------- poses + covariances
@FAST
@given(stamps, ident, poses(), spd_covariances())
def test_camera_extrinsic_roundtrip(t, cam, T, C):
    out = roundtrip(m.CameraExtrinsic(t, cam, T, C), camera_id=cam)
    assert out.camera_id == cam
    assert_stamp_close(out.stamp_s, t)
    assert_pose_close(out.T_bc, T, 1e-9, 1e-9)
    assert_cov_close(out.cov_bc, C, 1e-9)


@FAST
@given(
    stamps,
    object_ids,
    ident,
    poses(),
    spd_covariances(),
    poses(),
    spd_covariances(),
    st.floats(0.0, 1.0),
    st.floats(0.0, 1.0),
    uint32,
    uint32,
)
def test_pose_observation_roundtrip(t, oid, cam, T_co, C_co, T_bc, C_bc, fit, rmse, a, b):
    corr, used = min(a, b), max(a, b)
    o = m.PoseObservation(t, oid, cam, T_co, C_co, T_bc, C_bc, fit, rmse, corr, used)
    out = roundtrip(o)
    assert (out.object_id, out.camera_id) == (oid, cam)
    assert_stamp_close(out.stamp_s, t)
    assert_pose_close(out.T_co, T_co, 1e-9, 1e-9)
    assert_pose_close(out.T_bc, T_bc, 1e-9, 1e-9)
    assert_cov_close(out.cov_co, C_co, 1e-9)
    assert_cov_close(out.cov_bc, C_bc, 1e-9)
    assert (out.fitness, out.inlier_rmse_m) == (fit, rmse)
    assert (out.correspondences, out.points_used) == (corr, used)


@FAST
@given(
    stamps,
    object_ids,
    poses(),
    st.one_of(st.none(), spd_covariances()),
    texts,
    uint32,
    uint32,
    uint32,
)
def test_object_estimate_roundtrip(t, oid, T, C, reason, epoch, fused, rejected):
    out = roundtrip(m.ObjectEstimate(t, oid, T, C, reason, epoch, fused, rejected))
    assert out.object_id == oid
    assert_stamp_close(out.stamp_s, t)
    assert_pose_close(out.T_bo, T, 1e-9, 1e-9)
    if C is None:
        assert out.cov_bo is None
        assert out.covariance_status == m.COV_UNAVAILABLE
    else:
        assert out.covariance_status == m.COV_OK
        assert_cov_close(out.cov_bo, C, 1e-9)
    assert (out.status_reason, out.epoch) == (reason, epoch)
    assert (out.observations_fused, out.observations_rejected) == (fused, rejected)


def test_object_estimate_without_covariance_sends_zeros_and_status_unavailable():
    r = ros_msg_of(m.ObjectEstimate(1.0, "box_a", np.eye(4), None, "no marginal yet"))
    assert r.covariance_status == 1
    np.testing.assert_array_equal(r.pose.covariance, np.zeros(36))


@FAST
@given(stamps, ident, st.integers(0, 2**32 - 1), texts, texts, poses(), texts, texts)
def test_executor_status_roundtrip(t, state, attempt, oid, gid, T, err, detail):
    out = roundtrip(m.ExecutorStatus(t, state, attempt, oid, gid, T, err, detail))
    assert (out.state, out.attempt, out.object_id, out.grasp_id) == (state, attempt, oid, gid)
    assert (out.last_error, out.detail) == (err, detail)
    assert_stamp_close(out.stamp_s, t)
    assert_pose_close(out.T_bg, T, 1e-9, 1e-9)


def test_executor_status_default_grasp_pose_is_identity():
    out = roundtrip(m.ExecutorStatus(0.0, "waiting_for_estimate"))
    assert_pose_close(out.T_bg, np.eye(4), 0.0, 0.0)
    assert (out.attempt, out.object_id, out.grasp_id, out.last_error) == (0, "", "", "")


@FAST
@given(stamps, st.lists(st.tuples(object_ids, poses()), max_size=6))
def test_object_poses_roundtrip(t, items):
    ids = tuple(i for i, _ in items)
    Ts = tuple(T for _, T in items)
    out = roundtrip(m.ObjectPoses(t, ids, Ts))
    assert out.object_ids == ids
    assert len(out.T_bo) == len(Ts)
    assert_stamp_close(out.stamp_s, t)
    for a, b in zip(out.T_bo, Ts, strict=True):
        assert_pose_close(a, b, 1e-9, 1e-9)


def test_pose_wire_is_ros_position_and_xyzw_quaternion():
    T = make_T(rot_z(np.pi / 2), [1.0, 2.0, 3.0])
    p = ros_msg_of(m.ExecutorStatus(0.0, "approach", T_bg=T)).grasp_pose
    assert (p.position.x, p.position.y, p.position.z) == (1.0, 2.0, 3.0)
    q = [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]
    np.testing.assert_allclose(q, [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-15)


def test_covariance_wire_is_ros_convention():
    T = make_T(rot_z(0.7), [0.3, -0.2, 0.5])
    C = np.diag([1e-4, 2e-4, 3e-4, 1e-6, 4e-6, 9e-6])
    r = ros_msg_of(m.CameraExtrinsic(0.0, "front", T, C))
    assert r.header.frame_id == "base"
    np.testing.assert_allclose(
        np.asarray(r.pose.covariance).reshape(6, 6), gtsam_to_ros_cov(T, C), rtol=0, atol=1e-18
    )


# ---------------------------------------------------------------- trajectories / commands
@FAST
@given(
    stamps,
    st.integers(1, 9).flatmap(
        lambda J: st.tuples(
            st.lists(ident, min_size=J, max_size=J, unique=True),
            st.integers(1, 25).flatmap(
                lambda N: st.tuples(
                    hnp.arrays(np.float64, (N, J), elements=finite),
                    st.lists(st.integers(1, 10**9), min_size=N, max_size=N),
                    st.one_of(st.none(), hnp.arrays(np.float64, (N, J), elements=finite)),
                )
            ),
        )
    ),
)
def test_joint_trajectory_roundtrip(t, data):
    names, (P, dt_ns, V) = data
    ns = np.cumsum(np.asarray(dt_ns, dtype=np.int64))
    times = (ns - ns[0]) * 1e-9  # from 0, strictly increasing, ns grid
    out = roundtrip(m.JointTrajectory(t, tuple(names), P, times, V))
    assert out.joint_names == tuple(names)
    assert_stamp_close(out.stamp_s, t)
    np.testing.assert_array_equal(out.positions, P)
    np.testing.assert_allclose(out.times_from_start_s, times, rtol=0, atol=1e-9)
    if V is None:
        assert out.velocities is None
    else:
        np.testing.assert_array_equal(out.velocities, V)


@FAST
@given(stamps, st.floats(0.0, 0.08), st.floats(1e-3, 200.0))
def test_gripper_command_roundtrip(t, w, f):
    out = roundtrip(m.GripperCommand(t, w, f))
    assert (out.width_m, out.max_force_n) == (w, f)
    assert_stamp_close(out.stamp_s, t)


@FAST
@given(stamps, st.floats(0.0, 0.08), finite, st.booleans(), st.booleans(), st.booleans())
def test_gripper_state_roundtrip(t, w, f, contact, stalled, moving):
    out = roundtrip(m.GripperState(t, w, f, contact, stalled, moving))
    assert (out.width_m, out.force_n) == (w, f)
    assert (out.contact, out.stalled, out.moving) == (contact, stalled, moving)
    assert_stamp_close(out.stamp_s, t)


@FAST
@given(
    stamps,
    st.sampled_from(["trajectory", "gripper", "stop"]),
    st.integers(0, 2**64 - 1),
    st.sampled_from(["accepted", "rejected", "succeeded", "aborted"]),
    st.text(alphabet=st.characters(codec="utf-8"), max_size=300),
)
def test_command_status_roundtrip(t, command, seq, state, reason):
    out = roundtrip(m.CommandStatus(t, command, seq, state, reason))
    assert (out.command, out.command_seq, out.state, out.reason) == (command, seq, state, reason)
    assert_stamp_close(out.stamp_s, t)


def test_command_status_reason_at_max_length():
    reason = "x" * codec.MAX_STRING
    assert roundtrip(m.CommandStatus(0.0, "stop", 1, "rejected", reason)).reason == reason


@pytest.mark.parametrize("name", sorted(sample_objects()))
def test_every_sample_object_roundtrips_to_equal_fields(name):
    """The fixed samples used by the bad-input tests are themselves valid."""
    o = sample_objects()[name]
    cam = o.camera_id if isinstance(o, m.CameraExtrinsic) else None
    out = roundtrip(o, camera_id=cam)
    assert_fields_equal(out, o)


def assert_fields_equal(out, o) -> None:
    """Field by field, recursing into nested dataclasses (e.g. Symmetry)."""
    assert type(out) is type(o)
    for f in dataclasses.fields(o):
        a, b = getattr(out, f.name), getattr(o, f.name)
        if dataclasses.is_dataclass(b):
            assert_fields_equal(a, b)
        elif isinstance(b, tuple) and b and dataclasses.is_dataclass(b[0]):
            assert len(a) == len(b), f.name
            for x, y in zip(a, b, strict=True):
                assert_fields_equal(x, y)
        elif isinstance(b, tuple) and b and isinstance(b[0], np.ndarray):
            for x, y in zip(a, b, strict=True):
                np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
        elif isinstance(b, np.ndarray):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-15)
        elif isinstance(b, float) and np.isnan(b):
            assert np.isnan(a), f.name
        elif isinstance(b, float):
            assert_stamp_close(a, b)
        else:
            assert a == b, f.name


def test_scene_obstacles_roundtrip():
    T = make_T(rot_z(0.4), (0.6, 0.1, 0.02))
    o = m.SceneObstacles(3.25, "wrist", (T, np.eye(4)), (np.array([0.08, 0.03, 0.04]), np.zeros(3)), (600, 0))
    out = roundtrip(o)
    assert out.stamp_s == pytest.approx(3.25) and out.camera_id == "wrist" and out.n_points == (600, 0)
    for a, b in zip(out.T_bx, o.T_bx, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
    for a, b in zip(out.size_m, o.size_m, strict=True):
        np.testing.assert_allclose(a, b, atol=0)
    assert roundtrip(m.SceneObstacles(1.0, "fixed")).T_bx == ()
