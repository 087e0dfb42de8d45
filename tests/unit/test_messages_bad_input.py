"""Every decode validator path rejects bad wire data with a MessageError that says why.

Bad wire data is crafted at the rosbags level (typestore().types[...] + serialize_cdr), so
the tests exercise exactly what a foreign or broken publisher could send.
"""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from messages import codec
from messages import types as m
from messages.typestore import typestore
from messages.validate import (
    MessageError,
    check_camera_id,
    check_finite,
    check_frame_id,
    check_spd,
    check_unit_quaternion,
)
from tests.support.msg_strategies import FAST, THOROUGH, decode_like, replace, sample_objects, tampered

S = sample_objects()
POSE_CARRIERS = {  # type -> attribute path(s) of the geometry_msgs/Pose on the wire
    "CameraExtrinsic": [("pose", "pose")],
    "PoseObservation": [("pose", "pose"), ("camera_pose", "pose"), ("alternative_poses", 0)],
    "ObjectEstimate": [("pose", "pose"), ("hypothesis_poses", 0)],
    "ExecutorStatus": [("grasp_pose",)],
    "ObjectPoses": [("poses", 0)],
    "SceneObstacles": [("boxes", 1)],
}
COV_CARRIERS = {
    "CameraExtrinsic": [("pose",)],
    "PoseObservation": [("pose",), ("camera_pose",)],
    "ObjectEstimate": [("pose",)],
}


def _get(r, path):
    for p in path:
        r = r[p] if isinstance(p, int) else getattr(r, p)
    return r


def bad(name: str, mutate) -> bytes:
    return tampered(S[name], mutate)


def rejects(name: str, raw: bytes, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        decode_like(S[name], raw)


# ---------------------------------------------------------------- validators directly
def test_check_finite():
    np.testing.assert_array_equal(check_finite("x", [1, 2]), [1.0, 2.0])
    for v in (np.nan, np.inf, -np.inf):
        with pytest.raises(MessageError, match="x: non-finite"):
            check_finite("x", [0.0, v])


def test_check_unit_quaternion():
    np.testing.assert_allclose(check_unit_quaternion("q", [0, 0, 0, 1.0005]), [0, 0, 0, 1])
    for q in ([0, 0, 0, 0.5], [0, 0, 0, 1.01], [0, 0, 0, 0], [1, 1, 1, 1]):
        with pytest.raises(MessageError, match="q: quaternion norm .* is not 1"):
            check_unit_quaternion("q", q)
    with pytest.raises(MessageError, match="non-finite"):
        check_unit_quaternion("q", [0, 0, np.nan, 1])


def test_check_unit_quaternion_huge_components_no_overflow():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for q in ([1e200, 1e200, 0, 0], [0, 0, -1e308, 1], [0, 0, 2.5, 0]):
            with pytest.raises(MessageError, match="q: quaternion norm >= .* is not 1"):
                check_unit_quaternion("q", q)


def test_check_spd_huge_entries_no_overflow():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        C = np.diag([1e306] * 6)
        C[0, 0] = 1.7e308
        np.testing.assert_array_equal(check_spd("c", C), C)
        A = C.copy()
        A[0, 1] = 1e300
        with pytest.raises(MessageError, match="not symmetric"):
            check_spd("c", A)


def test_check_spd():
    C = np.diag([1.0, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(check_spd("c", C), C)
    with pytest.raises(MessageError, match="c: covariance must be 6x6, got \\(5, 5\\)"):
        check_spd("c", np.eye(5))
    with pytest.raises(MessageError, match="must be 6x6"):
        check_spd("c", np.ones(36))
    A = C.copy()
    A[0, 1] = 1e-3
    with pytest.raises(MessageError, match="c: covariance is not symmetric"):
        check_spd("c", A)
    N = C.copy()
    N[2, 2] = -1.0
    with pytest.raises(MessageError, match="not positive definite \\(min eigenvalue -1\\)"):
        check_spd("c", N)
    with pytest.raises(MessageError, match="not positive definite"):
        check_spd("c", np.zeros((6, 6)))
    with pytest.raises(MessageError, match="not positive definite"):
        check_spd("c", np.diag([1.0, 1, 1, 1, 1, 1e-12]))  # condition 1e12 > 1e9
    with pytest.raises(MessageError, match="non-finite"):
        check_spd("c", np.full((6, 6), np.nan))


def test_check_frame_id():
    assert check_frame_id("f", "base", "base") == "base"
    assert check_frame_id("f", "camera_front_optical", "camera") == "camera_front_optical"
    for fid in ("camera_front_optical", "base"):
        check_frame_id("f", fid, "any")
    for fid, allowed in [
        ("world", "any"),
        ("", "any"),
        ("camera_front", "camera"),
        ("camera_Front_optical", "any"),
        ("base", "camera"),
        ("camera_front_optical", "base"),
        ("/base", "base"),
    ]:
        with pytest.raises(MessageError, match=f"f: unknown frame id '{fid}'"):
            check_frame_id("f", fid, allowed)


# ---------------------------------------------------------------- poses (every carrier)
def _crafted_pose_msg(q_xyzw, t_xyz=(0.5, 0.0, 0.055)) -> bytes:
    """A PoseWithCovarianceStamped built from scratch with rosbags (not through codec)."""
    T = typestore().types
    msg = T["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="base"
        ),
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=t_xyz[0], y=t_xyz[1], z=t_xyz[2]),
                orientation=T["geometry_msgs/msg/Quaternion"](
                    x=q_xyzw[0], y=q_xyzw[1], z=q_xyzw[2], w=q_xyzw[3]
                ),
            ),
            covariance=np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4]).reshape(36),
        ),
    )
    return bytes(typestore().serialize_cdr(msg, "geometry_msgs/msg/PoseWithCovarianceStamped"))


def test_crafted_extrinsic_unit_quaternion_is_accepted():
    out = codec.decode(m.CameraExtrinsic, _crafted_pose_msg((0, 0, 0, 1.0)), camera_id="front")
    np.testing.assert_allclose(out.T_bc[:3, 3], [0.5, 0.0, 0.055])


@pytest.mark.parametrize("q", [(0, 0, 0, 0.5), (0, 0, 0, 0), (0.1, 0.2, 0.3, 1.0), (1, 1, 0, 0)])
def test_crafted_non_unit_quaternion_rejected(q):
    with pytest.raises(MessageError, match="extrinsic.pose.orientation: quaternion norm"):
        codec.decode(m.CameraExtrinsic, _crafted_pose_msg(q), camera_id="front")


@pytest.mark.parametrize("v", [np.nan, np.inf, -np.inf])
def test_crafted_nonfinite_pose_rejected(v):
    with pytest.raises(MessageError, match="extrinsic.pose.position: non-finite"):
        codec.decode(m.CameraExtrinsic, _crafted_pose_msg((0, 0, 0, 1), (0, v, 0)), "front")
    with pytest.raises(MessageError, match="extrinsic.pose.orientation: non-finite"):
        codec.decode(m.CameraExtrinsic, _crafted_pose_msg((0, 0, v, 1)), camera_id="front")


CARRIER_CASES = [(n, p) for n, ps in POSE_CARRIERS.items() for p in ps]


@pytest.mark.parametrize(("name", "path"), CARRIER_CASES)
@pytest.mark.parametrize("field", ["x", "y", "z"])
@pytest.mark.parametrize("v", [np.nan, np.inf])
def test_nonfinite_position_rejected_in_every_pose(name, path, field, v):
    raw = bad(name, lambda r: setattr(_get(r, path).position, field, v))
    rejects(name, raw, r"position: non-finite")


@pytest.mark.parametrize(("name", "path"), CARRIER_CASES)
@pytest.mark.parametrize("w", [0.0, 0.5, 1.01, 2.0, np.nan])
def test_bad_quaternion_rejected_in_every_pose(name, path, w):
    def mutate(r):
        o = _get(r, path).orientation
        o.x, o.y, o.z, o.w = 0.0, 0.0, 0.0, w

    rejects(name, bad(name, mutate), r"orientation: (quaternion norm|non-finite)")


@pytest.mark.parametrize("name", ["CameraExtrinsic", "PoseObservation", "ObjectEstimate"])
def test_encode_nonfinite_pose_is_message_error(name):
    o = S[name]
    attr = {"CameraExtrinsic": "T_bc", "PoseObservation": "T_co", "ObjectEstimate": "T_bo"}[name]
    T = getattr(o, attr).copy()
    T[1, 3] = np.nan
    with pytest.raises(MessageError, match="pose: non-finite"):
        codec.encode(replace(o, **{attr: T}))


def test_encode_nonfinite_pose_in_executor_status_and_object_poses():
    T = np.eye(4)
    T[0, 0] = np.inf
    with pytest.raises(MessageError, match="pose: non-finite"):
        codec.encode(replace(S["ExecutorStatus"], T_bg=T))
    with pytest.raises(MessageError, match="pose: non-finite"):
        codec.encode(m.ObjectPoses(0.0, ("box_a",), (T,)))


# ---------------------------------------------------------------- covariances
COV_CASES = [(n, p) for n, ps in COV_CARRIERS.items() for p in ps]


def _set_cov(path, C6):
    def mutate(r):
        _get(r, path).covariance = np.asarray(C6, dtype=float).reshape(36)

    return mutate


@pytest.mark.parametrize(("name", "path"), COV_CASES)
def test_non_spd_covariance_rejected(name, path):
    C = np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, -1e-4])
    rejects(name, bad(name, _set_cov(path, C)), r"covariance: covariance is not positive definite")


@pytest.mark.parametrize(("name", "path"), COV_CASES)
def test_singular_covariance_rejected(name, path):
    C = np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 0.0])
    rejects(name, bad(name, _set_cov(path, C)), r"not positive definite")


@pytest.mark.parametrize(("name", "path"), COV_CASES)
def test_asymmetric_covariance_rejected(name, path):
    C = np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4])
    C[0, 4] = 5e-6
    rejects(name, bad(name, _set_cov(path, C)), r"covariance: covariance is not symmetric")


@pytest.mark.parametrize(("name", "path"), COV_CASES)
@pytest.mark.parametrize("v", [np.nan, np.inf])
def test_nonfinite_covariance_rejected(name, path, v):
    C = np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4])
    C[3, 3] = v
    rejects(name, bad(name, _set_cov(path, C)), r"covariance: non-finite")


@pytest.mark.parametrize("name", ["CameraExtrinsic", "PoseObservation"])
def test_all_zero_covariance_rejected_where_required(name):
    path = COV_CARRIERS[name][0]
    rejects(name, bad(name, _set_cov(path, np.zeros((6, 6)))), r"not positive definite")


def test_wrong_size_covariance_on_the_wire_rejected():
    """A 35-entry covariance (rosbags refuses to serialise it) spliced into valid bytes."""
    raw = _crafted_pose_msg((0, 0, 0, 1))
    # covariance is the last 36 float64 of the message: drop the final one
    with pytest.raises(MessageError, match="CDR decode failed"):
        codec.decode(m.CameraExtrinsic, raw[:-8], camera_id="front")
    # and one extra float64 appended
    with pytest.raises(MessageError, match="CDR decode failed"):
        codec.decode(m.CameraExtrinsic, raw + struct.pack("<d", 0.0), camera_id="front")


def test_estimate_zero_covariance_with_status_ok_rejected():
    raw = bad("ObjectEstimate", _set_cov(("pose",), np.zeros((6, 6))))
    rejects("ObjectEstimate", raw, r"pose.covariance: covariance is not positive definite")


def test_estimate_unavailable_but_covariance_set_rejected():
    raw = bad("ObjectEstimate", lambda r: setattr(r, "covariance_status", 1))
    rejects("ObjectEstimate", raw, r"covariance_status UNAVAILABLE but a covariance is set")


def test_estimate_unknown_covariance_status_rejected():
    raw = bad("ObjectEstimate", lambda r: setattr(r, "covariance_status", 7))
    rejects("ObjectEstimate", raw, r"unknown covariance_status 7")


# ---------------------------------------------------------------- frame ids
FRAME_CASES = [
    ("DepthImage", "base"),
    ("DepthImage", "camera_Front_optical"),
    ("DepthImage", "front"),
    ("CameraInfo", "base"),
    ("CameraInfo", ""),
    ("CameraInfo", "camera_front"),
    ("PoseObservation", "base"),
    ("PoseObservation", "camera_front_optical/"),
    ("CameraExtrinsic", "world"),
    ("CameraExtrinsic", "camera_front_optical"),
    ("ObjectEstimate", "world"),
    ("ObjectEstimate", "camera_front_optical"),
    ("ExecutorStatus", "map"),
    ("ObjectPoses", "odom"),
    ("ObjectPoses", ""),
    ("SceneObstacles", "camera_fixed_optical"),
]


@pytest.mark.parametrize(("name", "frame_id"), FRAME_CASES)
def test_unknown_frame_id_rejected(name, frame_id):
    raw = bad(name, lambda r: setattr(r.header, "frame_id", frame_id))
    rejects(name, raw, rf"header.frame_id: unknown frame id '{frame_id}'")


def test_frame_id_with_trailing_newline_rejected():
    with pytest.raises(MessageError, match="unknown frame id"):
        check_frame_id("f", "camera_front_optical\n", "camera")


def test_depth_frame_id_with_trailing_newline_rejected():
    raw = bad("DepthImage", lambda r: setattr(r.header, "frame_id", "camera_front_optical\n"))
    rejects("DepthImage", raw, "unknown frame id")


def test_extrinsic_decode_needs_camera_id():
    raw = codec.encode(S["CameraExtrinsic"])
    for cam in (None, ""):
        with pytest.raises(MessageError, match="needs the camera id"):
            codec.decode(m.CameraExtrinsic, raw, camera_id=cam)


@pytest.mark.parametrize("cam", ["Front", "front/../x", "1cam", "front\n", "front ", 3])
def test_extrinsic_decode_rejects_bad_camera_id(cam):
    with pytest.raises(MessageError, match="bad camera id"):
        codec.decode(m.CameraExtrinsic, codec.encode(S["CameraExtrinsic"]), camera_id=cam)


def test_check_camera_id():
    for ok in ("front", "cam_2", "a"):
        assert check_camera_id("c", ok) == ok
    for no in ("", "Front", "2cam", "front\n", "front/x", None):
        with pytest.raises(MessageError, match="c: bad camera id"):
            check_camera_id("c", no)


# ---------------------------------------------------------------- stamps
@pytest.mark.parametrize("name", sorted(S))
def test_bad_stamp_rejected_for_every_type(name):
    def stamp_of(r):
        return r.clock if name == "Clock" else (r.stamp if name == "RobotStop" else r.header.stamp)

    rejects(
        name,
        bad(name, lambda r: setattr(stamp_of(r), "nanosec", 1_000_000_000)),
        r"bad stamp sec=\d+ nanosec=1000000000",
    )
    rejects(name, bad(name, lambda r: setattr(stamp_of(r), "sec", -3)), r"bad stamp sec=-3")


@pytest.mark.parametrize("t", [-1.0, np.nan, np.inf])
def test_encode_bad_stamp_is_message_error(t):
    with pytest.raises(MessageError, match="stamp must be finite and >= 0"):
        codec.encode(m.Clock(t))
    with pytest.raises(MessageError, match="stamp must be finite and >= 0"):
        codec.encode(replace(S["PoseObservation"], stamp_s=t))


# ---------------------------------------------------------------- depth image
@pytest.mark.parametrize("v", [-0.1, np.inf, -np.inf])
def test_depth_bad_values_rejected(v):
    d = np.full((4, 5), 0.7, np.float32)
    d[2, 3] = v
    raw = codec.encode(m.DepthImage(1.0, "front", d))
    rejects("DepthImage", raw, "infinite or negative depths")


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("step", 19, r"step 19 do not match 5x4"),
        ("step", 40, r"step 40 do not match 5x4"),
        ("width", 6, r"do not match 6x4"),
        ("height", 3, r"do not match 5x3"),
        ("width", 0, r"depth image size 0x4 out of range"),
        ("height", 0, r"depth image size 5x0 out of range"),
        ("height", 4097, r"step 20 do not match 5x4097"),
        ("encoding", "16UC1", r"little-endian 32FC1, got '16UC1'"),
        ("encoding", "mono8", r"little-endian 32FC1, got 'mono8'"),
        ("encoding", "", r"little-endian 32FC1"),
        ("is_bigendian", 1, r"little-endian 32FC1"),
    ],
)
def test_depth_bad_layout_rejected(field, value, match):
    rejects("DepthImage", bad("DepthImage", lambda r: setattr(r, field, value)), match)


def test_depth_data_length_mismatch_rejected():
    raw = bad("DepthImage", lambda r: setattr(r, "data", np.asarray(r.data)[:-4].copy()))
    rejects("DepthImage", raw, r"depth image data 76 B / step 20 do not match 5x4")


def test_depth_too_many_pixels_rejected_before_reading_data():
    def mutate(r):
        r.width, r.height, r.step = 4097, 4096, 4097 * 4

    rejects("DepthImage", bad("DepthImage", mutate), r"depth image size 4097x4096 out of range")


def test_depth_encode_rejects_non_2d():
    with pytest.raises(MessageError, match="must be 2-D, got shape \\(2, 2, 2\\)"):
        codec.encode(m.DepthImage(0.0, "front", np.zeros((2, 2, 2), np.float32)))


# ---------------------------------------------------------------- camera info
@pytest.mark.parametrize(
    ("idx", "value", "match"),
    [
        (0, 0.0, "not a valid intrinsic matrix"),
        (0, -300.0, "not a valid intrinsic matrix"),
        (4, 0.0, "not a valid intrinsic matrix"),
        (8, 2.0, "not a valid intrinsic matrix"),
        (8, 0.0, "not a valid intrinsic matrix"),
        (3, 1.0, "not a valid intrinsic matrix"),
        (6, 1.0, "not a valid intrinsic matrix"),
        (7, 1.0, "not a valid intrinsic matrix"),
        (2, np.nan, "camera_info.k: non-finite"),
        (4, np.inf, "camera_info.k: non-finite"),
    ],
)
def test_camera_info_bad_k_rejected(idx, value, match):
    def mutate(r):
        r.k[idx] = value

    rejects("CameraInfo", bad("CameraInfo", mutate), match)


@pytest.mark.parametrize(("w", "h"), [(0, 240), (320, 0), (4097, 4096)])
def test_camera_info_bad_size_rejected(w, h):
    def mutate(r):
        r.width, r.height = w, h

    rejects("CameraInfo", bad("CameraInfo", mutate), rf"camera_info size {w}x{h} out of range")


def test_camera_info_distortion_rejected():
    raw = bad("CameraInfo", lambda r: setattr(r, "d", np.array([0.1, 0, 0, 0, 0.0])))
    rejects("CameraInfo", raw, r"distorted images are not supported")


def test_camera_info_encode_nonfinite_k_is_message_error():
    K = S["CameraInfo"].K.copy()
    K[0, 0] = np.nan
    with pytest.raises(MessageError, match="K: non-finite"):
        codec.encode(replace(S["CameraInfo"], K=K))


# ---------------------------------------------------------------- joint state
@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda r: setattr(r, "name", []), r"bad joint count 0"),
        (lambda r: setattr(r, "name", [f"j{k}" for k in range(65)]), r"bad joint count 65"),
        (lambda r: setattr(r, "name", ["j1", "j1", "j3"]), r"duplicate joint names"),
        (lambda r: setattr(r, "position", np.zeros(2)), r"position has 2 entries for 3 names"),
        (lambda r: setattr(r, "velocity", np.zeros(4)), r"velocity has 4 entries for 3 names"),
        (lambda r: setattr(r, "effort", np.zeros(0)), r"effort has 0 entries for 3 names"),
        (lambda r: r.position.__setitem__(1, np.nan), r"joint_state.position: non-finite"),
        (lambda r: r.velocity.__setitem__(0, np.inf), r"joint_state.velocity: non-finite"),
        (lambda r: r.effort.__setitem__(2, -np.inf), r"joint_state.effort: non-finite"),
    ],
)
def test_joint_state_bad_rejected(mutate, match):
    rejects("JointState", bad("JointState", mutate), match)


def test_joint_state_encode_length_mismatch_is_message_error():
    with pytest.raises(MessageError, match="velocity has 2 entries for 3 names"):
        codec.encode(replace(S["JointState"], velocity=np.zeros(2)))


# ---------------------------------------------------------------- trajectory
def _pt(r, k):
    return r.points[k]


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda r: setattr(r, "joint_names", []), r"bad joint names"),
        (lambda r: setattr(r, "joint_names", ["j1", "j1"]), r"bad joint names"),
        (lambda r: setattr(r, "points", []), r"0 points \(need 1\.\.100000\)"),
        (
            lambda r: setattr(_pt(r, 1), "positions", np.zeros(3)),
            r"point 1: 3 positions for 2 joints",
        ),
        (
            lambda r: setattr(_pt(r, 0), "positions", np.zeros(0)),
            r"point 0: 0 positions for 2 joints",
        ),
        (
            lambda r: setattr(_pt(r, 1), "velocities", np.zeros(1)),
            r"point 1: 1 velocities for 2 joints",
        ),
        (lambda r: _pt(r, 1).positions.__setitem__(0, np.nan), r"trajectory.positions: non-finite"),
        (
            lambda r: _pt(r, 0).velocities.__setitem__(1, np.inf),
            r"trajectory.velocities: non-finite",
        ),
    ],
)
def test_trajectory_bad_rejected(mutate, match):
    rejects("JointTrajectory", bad("JointTrajectory", mutate), match)


def test_trajectory_too_many_points_rejected(monkeypatch):
    # The real limit (100k points) costs ~4 s of rosbags decoding; the check reads the
    # module constant at call time, so exercise the same path with a small limit.
    monkeypatch.setattr(codec, "MAX_TRAJ_POINTS", 3)
    tr = m.JointTrajectory(0.0, ("j1",), np.zeros((4, 1)), np.arange(4) * 0.1)
    rejects("JointTrajectory", codec.encode(tr), r"trajectory: 4 points \(need 1\.\.3\)")


@pytest.mark.parametrize(
    ("P", "t", "names"),
    [
        (np.zeros((3, 2)), np.zeros(2), ("a", "b")),  # times vs points
        (np.zeros((3, 2)), np.zeros(3), ("a",)),  # joints vs names
        (np.zeros(3), np.zeros(3), ("a",)),  # 1-D positions
    ],
)
def test_trajectory_encode_mismatched_lengths_is_message_error(P, t, names):
    with pytest.raises(MessageError, match="trajectory shape"):
        codec.encode(m.JointTrajectory(0.0, names, P, t))


@pytest.mark.parametrize(
    "mutate",
    [
        lambda r: setattr(r.points[1].time_from_start, "sec", -1),  # negative time
        lambda r: setattr(r.points[0].time_from_start, "sec", 5),  # 5 s then 0.5 s
        lambda r: setattr(r.points[1].time_from_start, "nanosec", 2_000_000_000),
    ],
)
def test_trajectory_bad_times_rejected(mutate):
    rejects("JointTrajectory", bad("JointTrajectory", mutate), r"time")


def test_trajectory_equal_times_rejected():
    raw = bad(
        "JointTrajectory", lambda r: setattr(r.points[1], "time_from_start", r.points[0].time_from_start)
    )
    rejects("JointTrajectory", raw, r"point 1: time_from_start .* strictly increasing")


@pytest.mark.parametrize("k", [0, 1])
def test_trajectory_velocities_on_some_points_only_rejected(k):
    raw = bad("JointTrajectory", lambda r: setattr(r.points[k], "velocities", np.zeros(0)))
    rejects("JointTrajectory", raw, r"velocities on 1 of 2 points \(need all or none\)")


@pytest.mark.parametrize(
    ("t", "match"),
    [
        ([0.0, 0.0], r"point 1: .* strictly increasing"),
        ([0.5, 0.2], r"point 1: .* strictly increasing"),
        ([0.0, 1e-10], r"point 1: .* strictly increasing"),  # equal on the ns grid
        ([-0.1, 0.5], r"negative time_from_start"),
        ([0.0, np.nan], r"times_from_start_s: non-finite"),
    ],
)
def test_trajectory_encode_bad_times_is_message_error(t, match):
    with pytest.raises(MessageError, match=match):
        codec.encode(replace(S["JointTrajectory"], times_from_start_s=np.array(t)))


def test_trajectory_encode_velocity_shape_mismatch_is_message_error():
    with pytest.raises(MessageError, match=r"velocities shape \(2, 1\) != positions shape \(2, 2\)"):
        codec.encode(replace(S["JointTrajectory"], velocities=np.zeros((2, 1))))


# ---------------------------------------------------------------- gripper
@pytest.mark.parametrize(
    ("w", "f", "match"),
    [
        (-0.001, 10.0, r"width -0.001 m must be >= 0 and force 10.0 N > 0"),
        (0.04, 0.0, r"force 0.0 N > 0"),
        (0.04, -5.0, r"force -5.0 N > 0"),
        (np.nan, 10.0, r"gripper_command: non-finite"),
        (0.04, np.inf, r"gripper_command: non-finite"),
    ],
)
def test_gripper_command_bad_rejected(w, f, match):
    rejects("GripperCommand", codec.encode(m.GripperCommand(1.0, w, f)), match)


@pytest.mark.parametrize(
    ("w", "f", "match"),
    [
        (-0.01, 1.0, r"gripper_state: negative width -0.01"),
        (0.02, np.nan, r"gripper_state: non-finite"),
        (np.inf, 1.0, r"gripper_state: non-finite"),
    ],
)
def test_gripper_state_bad_rejected(w, f, match):
    rejects("GripperState", codec.encode(m.GripperState(1.0, w, f, False, False, False)), match)


# ---------------------------------------------------------------- command status
@pytest.mark.parametrize(
    ("command", "state"),
    [
        ("trajectory", "done"),
        ("fly", "accepted"),
        ("", ""),
        ("STOP", "aborted"),
        ("gripper", "Accepted"),
    ],
)
def test_command_status_unknown_rejected(command, state):
    raw = codec.encode(m.CommandStatus(1.0, command, 1, state))
    rejects("CommandStatus", raw, rf"unknown command '{command}' or state '{state}'")


def test_command_status_reason_too_long_rejected():
    raw = codec.encode(m.CommandStatus(1.0, "stop", 1, "rejected", "x" * (codec.MAX_STRING + 1)))
    rejects("CommandStatus", raw, r"reason: string too long \(4097\)")


# ---------------------------------------------------------------- observation
@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (
            lambda r: setattr(r, "camera_id", "side"),
            r"camera_id 'side' != frame 'camera_front_optical'",
        ),
        (lambda r: setattr(r, "object_id", ""), r"object_id: bad identifier ''"),
        (lambda r: setattr(r, "object_id", "Box-A"), r"object_id: bad identifier 'Box-A'"),
        (lambda r: setattr(r, "object_id", "x" * 5000), r"object_id: string too long"),
        (lambda r: setattr(r, "fitness", 1.5), r"fitness 1.5 not in \[0,1\]"),
        (lambda r: setattr(r, "fitness", -0.1), r"fitness -0.1 not in \[0,1\]"),
        (lambda r: setattr(r, "fitness", np.nan), r"fitness/rmse: non-finite"),
        (lambda r: setattr(r, "inlier_rmse_m", -1e-3), r"rmse -0.001 < 0"),
        (lambda r: setattr(r, "inlier_rmse_m", np.inf), r"fitness/rmse: non-finite"),
        (lambda r: setattr(r, "correspondences", 21), r"more correspondences than points"),
    ],
)
def test_observation_bad_rejected(mutate, match):
    rejects("PoseObservation", bad("PoseObservation", mutate), match)


# ---------------------------------------------------------------- estimate / executor / truth
@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda r: setattr(r, "object_id", "box a"), r"object_id: bad identifier 'box a'"),
        (lambda r: setattr(r, "object_id", ""), r"object_id: bad identifier"),
        (lambda r: setattr(r, "status_reason", "y" * 4097), r"status_reason: string too long"),
    ],
)
def test_estimate_bad_rejected(mutate, match):
    rejects("ObjectEstimate", bad("ObjectEstimate", mutate), match)


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda r: setattr(r, "state", ""), r"state: bad identifier ''"),
        (lambda r: setattr(r, "state", "Planning"), r"state: bad identifier 'Planning'"),
        (lambda r: setattr(r, "detail", "d" * 4097), r"detail: string too long"),
        (lambda r: setattr(r, "last_error", "e" * 4097), r"last_error: string too long"),
        (lambda r: setattr(r, "grasp_id", "g" * 4097), r"grasp_id: string too long"),
    ],
)
def test_executor_status_bad_rejected(mutate, match):
    rejects("ExecutorStatus", bad("ExecutorStatus", mutate), match)


def _many_poses(r, n: int) -> None:
    r.poses = [r.poses[0]] * n
    r.object_ids = ["a"] * n


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda r: setattr(r, "object_ids", ["box_a"]), r"ids and poses differ in length"),
        (lambda r: setattr(r, "object_ids", ["box_a", "Box B"]), r"bad identifier 'Box B'"),
        (lambda r: _many_poses(r, 1001), r"or too many"),
    ],
)
def test_object_poses_bad_rejected(mutate, match):
    rejects("ObjectPoses", bad("ObjectPoses", mutate), match)


def test_object_poses_encode_length_mismatch_is_message_error():
    with pytest.raises(MessageError, match="ids and poses differ in length"):
        codec.encode(m.ObjectPoses(0.0, ("a", "b"), (np.eye(4),)))


# ---------------------------------------------------------------- encoder range errors
@pytest.mark.parametrize(
    ("obj", "match"),
    [
        (m.Clock(3.0e9), r"stamp 3000000000.0 s does not fit .*sec < 2\^31"),  # int32 seconds
        (m.CommandStatus(0.0, "stop", 2**64, "accepted"), r"command_seq = \d+ out of range for uint64"),
        (m.ObjectEstimate(0.0, "box_a", np.eye(4), None, epoch=-1), r"epoch = -1 out of range for uint32"),
        (m.CommandStatus(0.0, "stop", 1, "accepted", "\ud800"), r"CommandStatus: string is not encodable"),
        (m.ExecutorStatus(0.0, "planning", attempt=2**32), r"attempt = \d+ out of range for uint32"),
        (m.CameraInfo(0.0, "front", -320, 240, np.eye(3)), r"width_px = -320 out of range"),
        (
            m.JointTrajectory(0.0, ("a",), np.zeros((2, 1)), np.array([0.0, 2.2e9])),
            r"point 1: time_from_start .* out of range",
        ),
        (m.GripperCommand(0.0, "wide", 1.0), r"GripperCommand: cannot encode: ValueError"),
    ],
    ids=["stamp_int32", "seq_uint64", "epoch_negative", "surrogate", "attempt", "width", "duration", "str"],
)
def test_encode_out_of_range_is_message_error(obj, match):
    with pytest.raises(MessageError, match=match):
        codec.encode(obj)


def _bad_T(kind: str) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, 0.055]
    if kind == "scaled":
        T[:3, :3] *= 1.0 + 1e-5
    elif kind == "reflection":
        T[:3, :3] = np.diag([1.0, 1.0, -1.0])
    elif kind == "shear":
        T[0, 1] = 1e-3
    elif kind == "last_row":
        T[3, 0] = 0.1
    elif kind == "shape":
        T = T[:3]
    return T


POSE_FIELDS = {  # domain type -> the pose fields the encoder sends
    "CameraExtrinsic": ["T_bc"],
    "PoseObservation": ["T_co", "T_bc"],
    "ObjectEstimate": ["T_bo"],
    "ExecutorStatus": ["T_bg"],
}


@pytest.mark.parametrize("kind", ["scaled", "reflection", "shear", "last_row", "shape"])
@pytest.mark.parametrize(("name", "field"), [(n, f) for n, fs in POSE_FIELDS.items() for f in fs])
def test_encode_non_rigid_pose_is_message_error(name, field, kind):
    with pytest.raises(MessageError, match=r"pose (is not rigid|must be 4x4)"):
        codec.encode(replace(S[name], **{field: _bad_T(kind)}))


@pytest.mark.parametrize("kind", ["scaled", "reflection"])
def test_encode_non_rigid_object_poses_is_message_error(kind):
    with pytest.raises(MessageError, match="pose is not rigid"):
        codec.encode(m.ObjectPoses(0.0, ("a", "b"), (np.eye(4), _bad_T(kind))))


def test_encode_nearly_rigid_pose_within_tolerance_is_accepted():
    T = np.eye(4)
    T[:3, :3] += 1e-8 * np.random.default_rng(0).normal(size=(3, 3))  # |R^T R - I| ~ 3e-8 < 1e-6
    out = codec.decode(m.ObjectEstimate, codec.encode(m.ObjectEstimate(1.0, "box_a", T, None)))
    np.testing.assert_allclose(out.T_bo, np.eye(4), rtol=0, atol=1e-7)


def test_decode_unknown_class_is_message_error():
    raw = codec.encode(S["Clock"])
    with pytest.raises(MessageError, match="no codec for dict"):
        codec.decode(dict, raw)
    with pytest.raises(MessageError, match="no codec for"):
        codec.decode([], raw)  # unhashable


# ---------------------------------------------------------------- truncated / garbage bytes
@pytest.mark.parametrize("name", sorted(S))
def test_every_truncation_rejected(name):
    raw = codec.encode(S[name])
    for n in range(len(raw)):
        with pytest.raises(MessageError, match="CDR decode failed"):
            decode_like(S[name], raw[:n])


@pytest.mark.parametrize("name", sorted(S))
def test_trailing_garbage_rejected(name):
    raw = codec.encode(S[name])
    with pytest.raises(MessageError, match="CDR decode failed"):
        decode_like(S[name], raw + b"\x01\x02\x03\x04\x05\x06\x07\x08")


def _decode_or_message_error(name: str, raw: bytes) -> None:
    """Garbage must decode to a valid object of the right type or raise MessageError."""
    try:
        out = decode_like(S[name], raw)
    except MessageError as e:
        assert str(e), "MessageError without a reason"
        return
    assert type(out) is type(S[name])


# Garbage with huge finite values (quaternions, covariances) must not even warn: the validators
# range-check before any arithmetic that could overflow.
NO_RUNTIME_WARNINGS = pytest.mark.filterwarnings("error::RuntimeWarning")


@NO_RUNTIME_WARNINGS
@pytest.mark.parametrize("name", sorted(S))
@FAST
@given(raw=st.binary(max_size=600))
def test_random_garbage_only_raises_message_error(name, raw):
    _decode_or_message_error(name, raw)


@NO_RUNTIME_WARNINGS
@pytest.mark.parametrize("name", sorted(S))
@THOROUGH
@given(data=st.data())
def test_corrupted_valid_bytes_only_raise_message_error(name, data):
    raw = bytearray(codec.encode(S[name]))
    for _ in range(data.draw(st.integers(1, 4), label="n_edits")):
        i = data.draw(st.integers(0, len(raw) - 1), label="index")
        raw[i] = data.draw(st.integers(0, 255), label="byte")
    cut = data.draw(st.integers(0, len(raw)), label="cut")
    _decode_or_message_error(name, bytes(raw[:cut]) if data.draw(st.booleans()) else bytes(raw))


def test_valid_header_with_garbage_body_rejected():
    for name in sorted(S):
        with pytest.raises(MessageError):
            decode_like(S[name], b"\x00\x01\x00\x00" + b"\xff" * 7)


def test_huge_quaternion_is_message_error_even_with_warnings_as_errors():
    raw = _crafted_pose_msg((1e200, 1e200, 0.0, 0.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(MessageError, match="quaternion norm"):
            codec.decode(m.CameraExtrinsic, raw, camera_id="front")


def _sizes(r, v):
    r.sizes[0].x = v


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda r: r.sizes.pop(), r"boxes, sizes and point counts differ in length"),
        (lambda r: setattr(r, "point_counts", r.point_counts[:1]), r"differ in length"),
        (lambda r: setattr(r, "camera_id", "Fixed"), r"bad camera id"),
        (lambda r: _sizes(r, -0.01), r"sizes\[0\] must be 3 edge lengths in \[0, 5.0\] m"),
        (lambda r: _sizes(r, 5.5), r"sizes\[0\] must be 3 edge lengths"),
        (lambda r: _sizes(r, float("nan")), r"sizes\[0\]"),
        (lambda r: (r.boxes.extend([r.boxes[0]] * 63), r.sizes.extend([r.sizes[0]] * 63),
                    setattr(r, "point_counts", np.repeat(r.point_counts[:1], 65))), r"more than 64"),
    ],
)  # fmt: skip
def test_scene_obstacles_bad_rejected(mutate, match):
    rejects("SceneObstacles", bad("SceneObstacles", mutate), match)


def test_scene_obstacles_bad_encode_is_message_error():
    T = np.eye(4)
    for o, match in (
        (m.SceneObstacles(0.0, "fixed", (T,), (), (1,)), "differ in length"),
        (m.SceneObstacles(0.0, "fixed", (T,), (np.array([0.1, -0.1, 0.1]),), (1,)), "edge lengths"),
        (m.SceneObstacles(0.0, "fixed", (T,), (np.array([0.1, 0.1]),), (1,)), "edge lengths"),
        (m.SceneObstacles(0.0, "fixed", (T,), (np.ones(3) * 0.1,), (-1,)), "out of range for uint32"),
        (m.SceneObstacles(0.0, "no such", (), (), ()), "bad camera id"),
        (m.SceneObstacles(0.0, "fixed", (T,) * 65, (np.ones(3) * 0.1,) * 65, (1,) * 65), "more than 64"),
    ):
        with pytest.raises(MessageError, match=match):
            codec.encode(o)
