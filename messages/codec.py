"""CDR encoding of posegrasp messages through rosbags, with validation on every decode.

``encode(obj) -> bytes`` and ``decode(msgtype, raw) -> obj``; a message that fails
validation raises :class:`MessageError` with the reason.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from messages import types as m
from messages.covariance import gtsam_to_ros_cov, gtsam_to_ros_dirs, ros_to_gtsam_cov, ros_to_gtsam_dirs
from messages.se3 import R_to_quat, make_T, quat_to_R
from messages.typestore import typestore
from messages.validate import (
    FRAME_BASE,
    MessageError,
    camera_frame_id,
    check_camera_id,
    check_finite,
    check_frame_id,
    check_psd,
    check_spd,
    check_transform,
    check_unit_quaternion,
)

__all__ = ["encode", "decode", "msgtype_of", "MessageError", "MAX_IMAGE_PIXELS", "MAX_TRAJ_POINTS"]

MAX_IMAGE_PIXELS = 4096 * 4096
MAX_TRAJ_POINTS = 100_000
MAX_STRING = 4096
_INT32_MAX = 2**31 - 1
_ID_CHARS = set("abcdefghijklmnopqrstuvwxyz0123456789_")


def _T(name: str):
    return typestore().types[name]


# ---------------------------------------------------------------- primitives
def _time(stamp_s: float):
    if not math.isfinite(stamp_s) or stamp_s < 0:
        raise MessageError(f"stamp must be finite and >= 0, got {stamp_s}")
    ns = int(round(stamp_s * 1e9))
    if ns // 1_000_000_000 > _INT32_MAX:
        raise MessageError(f"stamp {stamp_s} s does not fit builtin_interfaces/Time (sec < 2^31)")
    return _T("builtin_interfaces/msg/Time")(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _uint(name: str, value, bits: int) -> int:
    """An unsigned integer field of ``bits`` bits (raises MessageError when out of range)."""
    v = int(value)
    if not 0 <= v < 2**bits:
        raise MessageError(f"{name} = {v} out of range for uint{bits}")
    return v


def _stamp(t) -> float:
    if t.nanosec >= 1_000_000_000 or t.sec < 0:
        raise MessageError(f"bad stamp sec={t.sec} nanosec={t.nanosec}")
    return t.sec + t.nanosec * 1e-9


def _header(stamp_s: float, frame_id: str):
    return _T("std_msgs/msg/Header")(stamp=_time(stamp_s), frame_id=frame_id)


def _pose(T: np.ndarray):
    T = check_transform("pose", T)
    R = T[:3, :3]
    q = R_to_quat(R)
    P = _T("geometry_msgs/msg/Pose")
    return P(
        position=_T("geometry_msgs/msg/Point")(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=_T("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def _unpose(name: str, p) -> np.ndarray:
    t = check_finite(f"{name}.position", [p.position.x, p.position.y, p.position.z])
    o = p.orientation
    q = check_unit_quaternion(f"{name}.orientation", [o.x, o.y, o.z, o.w])
    return make_T(quat_to_R(q), t)


def _pose_cov(T: np.ndarray, cov_gtsam: np.ndarray | None):
    cov = np.zeros(36) if cov_gtsam is None else gtsam_to_ros_cov(T, cov_gtsam).reshape(36)
    return _T("geometry_msgs/msg/PoseWithCovariance")(pose=_pose(T), covariance=np.ascontiguousarray(cov))


def _unpose_cov(name: str, pc, allow_unavailable: bool = False):
    T = _unpose(name, pc.pose)
    C = np.asarray(pc.covariance, dtype=float)
    if C.size != 36:
        raise MessageError(f"{name}.covariance must have 36 entries, got {C.size}")
    if allow_unavailable and np.all(C == 0.0):
        return T, None
    C = check_spd(f"{name}.covariance", C.reshape(6, 6))
    return T, ros_to_gtsam_cov(T, C)


def _check_str(name: str, s: str, ident: bool = False) -> str:
    if len(s) > MAX_STRING:
        raise MessageError(f"{name}: string too long ({len(s)})")
    if ident and (not s or not set(s) <= _ID_CHARS):
        raise MessageError(f"{name}: bad identifier {s!r}")
    return s


def _camera_from_frame(frame_id: str) -> str:
    check_frame_id("header.frame_id", frame_id, "camera")
    return frame_id[len("camera_") : -len("_optical")]


def _symmetry(sym: m.Symmetry):
    if sym.kind not in m.SYMMETRY_KINDS:
        raise MessageError(f"symmetry.kind must be one of {m.SYMMETRY_KINDS}, got {sym.kind!r}")
    if len(sym.transforms) > m.MAX_SYMMETRY_TRANSFORMS:
        raise MessageError(f"symmetry: {len(sym.transforms)} transforms > {m.MAX_SYMMETRY_TRANSFORMS}")
    if sym.kind == "none" and sym.transforms:
        raise MessageError("symmetry: kind none with transforms")
    axis = np.zeros(3)
    if sym.kind == "continuous":
        if sym.axis is None:
            raise MessageError("symmetry: kind continuous needs an axis")
        axis = check_finite("symmetry.axis", sym.axis)
        if axis.shape != (3,) or abs(float(np.linalg.norm(axis)) - 1.0) > 1e-6:
            raise MessageError(f"symmetry.axis must be a unit 3-vector, got {axis.tolist()}")
    return _T("posegrasp_msgs/msg/Symmetry")(
        kind=m.SYMMETRY_KINDS.index(sym.kind),
        axis=_T("geometry_msgs/msg/Vector3")(x=float(axis[0]), y=float(axis[1]), z=float(axis[2])),
        transforms=[_pose(S) for S in sym.transforms],
    )


def _unsymmetry(r) -> m.Symmetry:
    if r.kind >= len(m.SYMMETRY_KINDS):
        raise MessageError(f"symmetry: unknown kind {r.kind}")
    kind = m.SYMMETRY_KINDS[r.kind]
    if len(r.transforms) > m.MAX_SYMMETRY_TRANSFORMS:
        raise MessageError(f"symmetry: {len(r.transforms)} transforms > {m.MAX_SYMMETRY_TRANSFORMS}")
    if kind == "none" and r.transforms:
        raise MessageError("symmetry: kind NONE with transforms")
    transforms = tuple(_unpose(f"symmetry.transforms[{i}]", p) for i, p in enumerate(r.transforms))
    for i, S in enumerate(transforms):
        if np.allclose(S, np.eye(4), atol=1e-9):
            raise MessageError(f"symmetry.transforms[{i}] is the identity")
    axis = check_finite("symmetry.axis", [r.axis.x, r.axis.y, r.axis.z])
    if kind == "continuous":
        if abs(float(np.linalg.norm(axis)) - 1.0) > 1e-6:
            raise MessageError(f"symmetry.axis must be a unit vector for CONTINUOUS, got {axis.tolist()}")
        return m.Symmetry(kind, transforms, axis / np.linalg.norm(axis))
    if np.any(axis != 0.0):
        raise MessageError(f"symmetry.axis must be zero unless CONTINUOUS, got {axis.tolist()}")
    return m.Symmetry(kind, transforms, None)


def _diag_fraction(name: str, x: float) -> float:
    """A [0, 1] diagnostic that may be NaN (= not computed)."""
    x = float(x)
    if not (math.isnan(x) or 0.0 <= x <= 1.0):
        raise MessageError(f"{name} must be in [0, 1] or NaN (not computed), got {x}")
    return x


MAX_WEAK_DIRECTIONS = 6


def _weak_directions(T_co: np.ndarray, D: np.ndarray) -> np.ndarray:
    D = np.asarray(D, dtype=float).reshape(-1, 6)
    if len(D) > MAX_WEAK_DIRECTIONS:
        raise MessageError(f"weak_directions: {len(D)} > {MAX_WEAK_DIRECTIONS}")
    D = check_finite("weak_directions", D).reshape(-1, 6)
    if len(D) and np.any(np.abs(np.linalg.norm(D, axis=1) - 1.0) > 1e-6):
        raise MessageError("weak_directions must be unit vectors")
    return np.ascontiguousarray(gtsam_to_ros_dirs(T_co, D).reshape(-1))


def _unweak_directions(T_co: np.ndarray, flat) -> np.ndarray:
    flat = np.asarray(flat, dtype=float)
    if flat.size % 6 or flat.size > 6 * MAX_WEAK_DIRECTIONS:
        raise MessageError(
            f"weak_directions must hold K x 6 values (K <= {MAX_WEAK_DIRECTIONS}), got {flat.size}"
        )
    D = check_finite("weak_directions", flat).reshape(-1, 6)
    if len(D) and np.any(np.abs(np.linalg.norm(D, axis=1) - 1.0) > 1e-6):
        raise MessageError("weak_directions must be unit vectors")
    return ros_to_gtsam_dirs(T_co, D)


# ---------------------------------------------------------------- per type
def _enc_clock(o: m.Clock):
    return _T("rosgraph_msgs/msg/Clock")(clock=_time(o.stamp_s))


def _dec_clock(r) -> m.Clock:
    return m.Clock(stamp_s=_stamp(r.clock))


def _enc_joint_state(o: m.JointState):
    n = len(o.names)
    for nm, a in (("position", o.position), ("velocity", o.velocity), ("effort", o.effort)):
        if len(a) != n:
            raise MessageError(f"joint_state.{nm} has {len(a)} entries for {n} names")

    def f(a, dt):
        return np.ascontiguousarray(a, dtype=dt)

    return _T("sensor_msgs/msg/JointState")(
        header=_header(o.stamp_s, FRAME_BASE),
        name=list(o.names),
        position=f(o.position, float),
        velocity=f(o.velocity, float),
        effort=f(o.effort, float),
    )


def _dec_joint_state(r) -> m.JointState:
    n = len(r.name)
    if n == 0 or n > 64:
        raise MessageError(f"joint_state: bad joint count {n}")
    if len(set(r.name)) != n:
        raise MessageError("joint_state: duplicate joint names")
    out = {}
    for nm in ("position", "velocity", "effort"):
        a = np.asarray(getattr(r, nm), dtype=float)
        if len(a) != n:
            raise MessageError(f"joint_state.{nm} has {len(a)} entries for {n} names")
        out[nm] = check_finite(f"joint_state.{nm}", a)
    return m.JointState(stamp_s=_stamp(r.header.stamp), names=tuple(r.name), **out)


def _enc_depth(o: m.DepthImage):
    d = np.ascontiguousarray(o.depth_m, dtype="<f4")
    if d.ndim != 2:
        raise MessageError(f"depth image must be 2-D, got shape {d.shape}")
    h, w = d.shape
    return _T("sensor_msgs/msg/Image")(
        header=_header(o.stamp_s, camera_frame_id(o.camera_id)),
        height=h,
        width=w,
        encoding="32FC1",
        is_bigendian=0,
        step=w * 4,
        data=d.view(np.uint8).reshape(-1),
    )


def _dec_depth(r) -> m.DepthImage:
    cam = _camera_from_frame(r.header.frame_id)
    if r.encoding != "32FC1" or r.is_bigendian:
        raise MessageError(f"depth image encoding must be little-endian 32FC1, got {r.encoding!r}")
    h, w = int(r.height), int(r.width)
    if h <= 0 or w <= 0 or h * w > MAX_IMAGE_PIXELS:
        raise MessageError(f"depth image size {w}x{h} out of range")
    if r.step != w * 4 or len(r.data) != h * w * 4:
        raise MessageError(f"depth image data {len(r.data)} B / step {r.step} do not match {w}x{h}")
    d = np.frombuffer(np.asarray(r.data, dtype=np.uint8).tobytes(), dtype="<f4").reshape(h, w)
    if np.any(np.isinf(d)) or np.nanmin(d, initial=np.inf) < 0:
        raise MessageError("depth image has infinite or negative depths")
    return m.DepthImage(stamp_s=_stamp(r.header.stamp), camera_id=cam, depth_m=d)


def _enc_camera_info(o: m.CameraInfo):
    K = check_finite("K", o.K).reshape(3, 3)
    P = np.zeros((3, 4))
    P[:, :3] = K
    return _T("sensor_msgs/msg/CameraInfo")(
        header=_header(o.stamp_s, camera_frame_id(o.camera_id)),
        height=_uint("height_px", o.height_px, 32),
        width=_uint("width_px", o.width_px, 32),
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=np.ascontiguousarray(K).reshape(9),
        r=np.eye(3).reshape(9),
        p=P.reshape(12),
        binning_x=0,
        binning_y=0,
        roi=_T("sensor_msgs/msg/RegionOfInterest")(
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )


def _dec_camera_info(r) -> m.CameraInfo:
    cam = _camera_from_frame(r.header.frame_id)
    K = check_finite("camera_info.k", r.k).reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1.0 or K[1, 0] or K[2, 0] or K[2, 1]:
        raise MessageError("camera_info.k is not a valid intrinsic matrix")
    if not (0 < r.width * r.height <= MAX_IMAGE_PIXELS):
        raise MessageError(f"camera_info size {r.width}x{r.height} out of range")
    if np.any(np.asarray(r.d, dtype=float) != 0.0):
        raise MessageError("camera_info: distorted images are not supported (d != 0)")
    return m.CameraInfo(
        stamp_s=_stamp(r.header.stamp), camera_id=cam, width_px=int(r.width), height_px=int(r.height), K=K
    )


def _enc_extrinsic(o: m.CameraExtrinsic):
    # header.frame_id is the parent ("base"); the camera (child) is named by the topic.
    return _T("geometry_msgs/msg/PoseWithCovarianceStamped")(
        header=_header(o.stamp_s, FRAME_BASE), pose=_pose_cov(o.T_bc, o.cov_bc)
    )


def _dec_extrinsic(r, camera_id: str) -> m.CameraExtrinsic:
    check_camera_id("extrinsic camera_id", camera_id)
    check_frame_id("header.frame_id", r.header.frame_id, "base")
    T, C = _unpose_cov("extrinsic.pose", r.pose)
    return m.CameraExtrinsic(stamp_s=_stamp(r.header.stamp), camera_id=camera_id, T_bc=T, cov_bc=C)


def _enc_trajectory(o: m.JointTrajectory):
    P = np.asarray(o.positions, dtype=float)
    t = np.asarray(o.times_from_start_s, dtype=float)
    if P.ndim != 2 or P.shape[1] != len(o.joint_names) or len(t) != len(P):
        raise MessageError(f"trajectory shape {P.shape} / {len(t)} times / {len(o.joint_names)} names")
    V = None if o.velocities is None else np.asarray(o.velocities, dtype=float)
    if V is not None and V.shape != P.shape:
        raise MessageError(f"trajectory velocities shape {V.shape} != positions shape {P.shape}")
    check_finite("trajectory.times_from_start_s", t)
    if np.any(t < 0):
        raise MessageError("trajectory: negative time_from_start")
    t_ns = [int(round(x * 1e9)) for x in t]
    _check_traj_times(t_ns)
    Pt = _T("trajectory_msgs/msg/JointTrajectoryPoint")
    D = _T("builtin_interfaces/msg/Duration")
    pts = []
    for k in range(len(P)):
        ns = t_ns[k]
        pts.append(
            Pt(
                positions=np.ascontiguousarray(P[k]),
                velocities=np.zeros(0) if V is None else np.ascontiguousarray(V[k]),
                accelerations=np.zeros(0),
                effort=np.zeros(0),
                time_from_start=D(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
            )
        )
    return _T("trajectory_msgs/msg/JointTrajectory")(
        header=_header(o.stamp_s, FRAME_BASE), joint_names=list(o.joint_names), points=pts
    )


def _check_traj_times(t_ns: list[int]) -> None:
    """times_from_start (integer ns): >= 0, strictly increasing, seconds fit int32."""
    for k, ns in enumerate(t_ns):
        if ns < 0 or ns // 1_000_000_000 > _INT32_MAX:
            raise MessageError(f"trajectory point {k}: time_from_start {ns * 1e-9} s out of range")
        if k and ns <= t_ns[k - 1]:
            raise MessageError(
                f"trajectory point {k}: time_from_start {ns * 1e-9} s not after {t_ns[k - 1] * 1e-9} s"
                " (must be strictly increasing)"
            )


def _dec_trajectory(r) -> m.JointTrajectory:
    n = len(r.joint_names)
    if n == 0 or n > 64 or len(set(r.joint_names)) != n:
        raise MessageError(f"trajectory: bad joint names {list(r.joint_names)[:8]}")
    if not (1 <= len(r.points) <= MAX_TRAJ_POINTS):
        raise MessageError(f"trajectory: {len(r.points)} points (need 1..{MAX_TRAJ_POINTS})")
    P = np.empty((len(r.points), n))
    t = np.empty(len(r.points))
    V = np.empty((len(r.points), n))
    t_ns = []
    with_v = 0
    for k, pt in enumerate(r.points):
        if len(pt.positions) != n:
            raise MessageError(f"trajectory point {k}: {len(pt.positions)} positions for {n} joints")
        P[k] = pt.positions
        if len(pt.velocities) == n:
            V[k] = pt.velocities
            with_v += 1
        elif len(pt.velocities) != 0:
            raise MessageError(f"trajectory point {k}: {len(pt.velocities)} velocities for {n} joints")
        d = pt.time_from_start
        if not 0 <= d.nanosec < 1_000_000_000:
            raise MessageError(f"trajectory point {k}: time_from_start nanosec {d.nanosec} >= 1e9")
        t_ns.append(int(d.sec) * 1_000_000_000 + int(d.nanosec))
        t[k] = d.sec + d.nanosec * 1e-9
    _check_traj_times(t_ns)
    if 0 < with_v < len(r.points):
        raise MessageError(f"trajectory: velocities on {with_v} of {len(r.points)} points (need all or none)")
    has_v = with_v == len(r.points)
    check_finite("trajectory.positions", P)
    check_finite("trajectory.velocities", V if has_v else 0.0)
    return m.JointTrajectory(
        stamp_s=_stamp(r.header.stamp),
        joint_names=tuple(r.joint_names),
        positions=P,
        times_from_start_s=t,
        velocities=V if has_v else None,
    )


def _enc_gripper_cmd(o: m.GripperCommand):
    return _T("posegrasp_msgs/msg/GripperCommand")(
        header=_header(o.stamp_s, FRAME_BASE), width_m=float(o.width_m), max_force_n=float(o.max_force_n)
    )


def _dec_gripper_cmd(r) -> m.GripperCommand:
    w, f = check_finite("gripper_command", [r.width_m, r.max_force_n])
    if w < 0 or f <= 0:
        raise MessageError(f"gripper_command: width {w} m must be >= 0 and force {f} N > 0")
    return m.GripperCommand(stamp_s=_stamp(r.header.stamp), width_m=float(w), max_force_n=float(f))


def _enc_gripper_state(o: m.GripperState):
    return _T("posegrasp_msgs/msg/GripperState")(
        header=_header(o.stamp_s, FRAME_BASE),
        width_m=float(o.width_m),
        force_n=float(o.force_n),
        contact=bool(o.contact),
        stalled=bool(o.stalled),
        moving=bool(o.moving),
    )


def _dec_gripper_state(r) -> m.GripperState:
    w, f = check_finite("gripper_state", [r.width_m, r.force_n])
    if w < 0:
        raise MessageError(f"gripper_state: negative width {w}")
    return m.GripperState(
        stamp_s=_stamp(r.header.stamp),
        width_m=float(w),
        force_n=float(f),
        contact=bool(r.contact),
        stalled=bool(r.stalled),
        moving=bool(r.moving),
    )


def _enc_stop(o: m.RobotStop):
    return _header(o.stamp_s, FRAME_BASE)


def _dec_stop(r) -> m.RobotStop:
    return m.RobotStop(stamp_s=_stamp(r.stamp))


_COMMANDS = {"trajectory", "gripper", "stop"}
_CMD_STATES = {"accepted", "rejected", "succeeded", "aborted"}


def _enc_cmd_status(o: m.CommandStatus):
    return _T("posegrasp_msgs/msg/CommandStatus")(
        header=_header(o.stamp_s, FRAME_BASE),
        command=o.command,
        command_seq=_uint("command_seq", o.command_seq, 64),
        state=o.state,
        reason=o.reason,
    )


def _dec_cmd_status(r) -> m.CommandStatus:
    if r.command not in _COMMANDS or r.state not in _CMD_STATES:
        raise MessageError(f"command_status: unknown command {r.command!r} or state {r.state!r}")
    return m.CommandStatus(
        stamp_s=_stamp(r.header.stamp),
        command=r.command,
        command_seq=int(r.command_seq),
        state=r.state,
        reason=_check_str("reason", r.reason),
    )


def _enc_observation(o: m.PoseObservation):
    return _T("posegrasp_msgs/msg/PoseObservation")(
        header=_header(o.stamp_s, camera_frame_id(o.camera_id)),
        object_id=o.object_id,
        camera_id=o.camera_id,
        pose=_pose_cov(o.T_co, o.cov_co),
        camera_pose=_pose_cov(o.T_bc, o.cov_bc),
        fitness=float(o.fitness),
        inlier_rmse_m=float(o.inlier_rmse_m),
        correspondences=_uint("correspondences", o.correspondences, 32),
        points_used=_uint("points_used", o.points_used, 32),
        symmetry=_symmetry(o.symmetry),
        weak_directions=_weak_directions(o.T_co, o.weak_directions),
        info_eig_ratio=_diag_fraction("info_eig_ratio", o.info_eig_ratio),
        view_support=_diag_fraction("view_support", o.view_support),
        score=_score("score", o.score),
        alternative_poses=[_pose(a.T_co) for a in _bounded("alternatives", o.alternatives)],
        alternative_scores=np.array([_score("alternative score", a.score) for a in o.alternatives], float),
    )


def _bounded(name: str, items):
    if len(items) > m.MAX_HYPOTHESES:
        raise MessageError(f"{name}: {len(items)} > {m.MAX_HYPOTHESES}")
    return items


def _score(name: str, x) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise MessageError(f"{name} must be finite, got {x}")
    return x


def _probability(name: str, x) -> float:
    x = float(x)
    if not 0.0 <= x <= 1.0:  # NaN fails too
        raise MessageError(f"{name} must be in [0, 1], got {x}")
    return x


def _paired(what: str, poses, values) -> None:
    if len(poses) != len(values) or len(poses) > m.MAX_HYPOTHESES:
        raise MessageError(
            f"{what}: {len(poses)} poses and {len(values)} values (need equal counts <= {m.MAX_HYPOTHESES})"
        )


def _unalternatives(r) -> tuple[m.AlternativePose, ...]:
    _paired("alternatives", r.alternative_poses, r.alternative_scores)
    return tuple(
        m.AlternativePose(_unpose(f"alternative_poses[{k}]", p), _score(f"alternative_scores[{k}]", s))
        for k, (p, s) in enumerate(zip(r.alternative_poses, r.alternative_scores, strict=True))
    )


def _hypotheses(o: m.ObjectEstimate) -> tuple[float, list, np.ndarray]:
    p0 = _probability("probability", o.probability)
    probs = [
        _probability("hypothesis probability", h.probability) for h in _bounded("hypotheses", o.hypotheses)
    ]
    if p0 + sum(probs) > 1.0 + 1e-6:
        raise MessageError(f"estimate: probabilities sum to {p0 + sum(probs):.6f} > 1")
    return p0, [_pose(h.T_bo) for h in o.hypotheses], np.array(probs, dtype=float)


def _unhypotheses(r) -> tuple[float, tuple[m.PoseHypothesis, ...]]:
    """(the pose's probability, the other hypotheses): paired, bounded, in [0, 1], sum <= 1."""
    _paired("hypotheses", r.hypothesis_poses, r.hypothesis_probabilities)
    p0 = _probability("probability", r.probability)
    hyps = tuple(
        m.PoseHypothesis(
            _unpose(f"hypothesis_poses[{k}]", p), _probability(f"hypothesis_probabilities[{k}]", q)
        )
        for k, (p, q) in enumerate(zip(r.hypothesis_poses, r.hypothesis_probabilities, strict=True))
    )
    total = p0 + sum(h.probability for h in hyps)
    if total > 1.0 + 1e-6:
        raise MessageError(f"estimate: probabilities sum to {total:.6f} > 1")
    return p0, hyps


def _dec_observation(r) -> m.PoseObservation:
    cam = _camera_from_frame(r.header.frame_id)
    if r.camera_id != cam:
        raise MessageError(f"observation camera_id {r.camera_id!r} != frame {r.header.frame_id!r}")
    _check_str("object_id", r.object_id, ident=True)
    T_co, C_co = _unpose_cov("pose", r.pose)
    T_bc, C_bc = _unpose_cov("camera_pose", r.camera_pose)
    fit, rmse = check_finite("fitness/rmse", [r.fitness, r.inlier_rmse_m])
    if not (0.0 <= fit <= 1.0) or rmse < 0:
        raise MessageError(f"observation fitness {fit} not in [0,1] or rmse {rmse} < 0")
    if r.correspondences > r.points_used:
        raise MessageError("observation has more correspondences than points")
    return m.PoseObservation(
        stamp_s=_stamp(r.header.stamp),
        object_id=r.object_id,
        camera_id=cam,
        T_co=T_co,
        cov_co=C_co,
        T_bc=T_bc,
        cov_bc=C_bc,
        fitness=float(fit),
        inlier_rmse_m=float(rmse),
        correspondences=int(r.correspondences),
        points_used=int(r.points_used),
        symmetry=_unsymmetry(r.symmetry),
        weak_directions=_unweak_directions(T_co, r.weak_directions),
        info_eig_ratio=_diag_fraction("info_eig_ratio", r.info_eig_ratio),
        view_support=_diag_fraction("view_support", r.view_support),
        score=_score("score", r.score),
        alternatives=_unalternatives(r),
    )


def _enc_estimate(o: m.ObjectEstimate):
    p0, poses, probs = _hypotheses(o)
    return _T("posegrasp_msgs/msg/ObjectEstimate")(
        header=_header(o.stamp_s, FRAME_BASE),
        object_id=o.object_id,
        pose=_pose_cov(o.T_bo, o.cov_bo),
        covariance_status=o.covariance_status,
        status_reason=o.status_reason,
        epoch=_uint("epoch", o.epoch, 32),
        observations_fused=_uint("observations_fused", o.observations_fused, 32),
        observations_rejected=_uint("observations_rejected", o.observations_rejected, 32),
        symmetry=_symmetry(o.symmetry),
        calibration_covariance=_calibration_cov(o),
        probability=p0,
        hypothesis_poses=poses,
        hypothesis_probabilities=probs,
    )


def _calibration_cov(o: m.ObjectEstimate) -> np.ndarray:
    if o.cov_calib is None or o.cov_bo is None:
        return np.zeros(0)
    C = np.asarray(o.cov_calib, dtype=float)
    if C.shape != (6, 6) or not np.all(np.isfinite(C)):
        raise MessageError(f"estimate: cov_calib must be a finite 6x6 matrix, got shape {C.shape}")
    return np.ascontiguousarray(gtsam_to_ros_cov(o.T_bo, C).reshape(36))


def _uncalibration_cov(T: np.ndarray, C_total: np.ndarray | None, flat) -> np.ndarray | None:
    """The calibration part: empty, or a symmetric PSD 6x6 no larger than the total covariance."""
    C = np.asarray(flat, dtype=float)
    if C.size == 0:
        return None
    if C.size != 36 or C_total is None:
        raise MessageError(
            f"estimate: calibration_covariance must be empty or 36 entries with a covariance, got {C.size}"
        )
    scale = float(np.max(np.abs(C_total)))
    C = ros_to_gtsam_cov(T, check_psd("calibration_covariance", C.reshape(6, 6), scale))
    try:
        check_psd("pose.covariance - calibration_covariance", C_total - C, scale)
    except MessageError:
        raise MessageError("estimate: calibration_covariance must lie within pose.covariance") from None
    return C


def _dec_estimate(r) -> m.ObjectEstimate:
    check_frame_id("header.frame_id", r.header.frame_id, "base")
    _check_str("object_id", r.object_id, ident=True)
    if r.covariance_status not in (m.COV_OK, m.COV_UNAVAILABLE):
        raise MessageError(f"estimate: unknown covariance_status {r.covariance_status}")
    unavailable = r.covariance_status == m.COV_UNAVAILABLE
    T, C = _unpose_cov("pose", r.pose, allow_unavailable=unavailable)
    if unavailable and C is not None:
        raise MessageError("estimate: covariance_status UNAVAILABLE but a covariance is set")
    p0, hyps = _unhypotheses(r)
    return m.ObjectEstimate(
        stamp_s=_stamp(r.header.stamp),
        object_id=r.object_id,
        T_bo=T,
        cov_bo=C,
        status_reason=_check_str("status_reason", r.status_reason),
        epoch=int(r.epoch),
        observations_fused=int(r.observations_fused),
        observations_rejected=int(r.observations_rejected),
        symmetry=_unsymmetry(r.symmetry),
        cov_calib=_uncalibration_cov(T, C, r.calibration_covariance),
        probability=p0,
        hypotheses=hyps,
    )


def _enc_exec_status(o: m.ExecutorStatus):
    return _T("posegrasp_msgs/msg/ExecutorStatus")(
        header=_header(o.stamp_s, FRAME_BASE),
        state=o.state,
        attempt=_uint("attempt", o.attempt, 32),
        object_id=o.object_id,
        grasp_id=o.grasp_id,
        grasp_pose=_pose(o.T_bg),
        last_error=o.last_error,
        detail=o.detail,
    )


def _dec_exec_status(r) -> m.ExecutorStatus:
    check_frame_id("header.frame_id", r.header.frame_id, "base")
    _check_str("state", r.state, ident=True)
    for nm in ("object_id", "grasp_id", "last_error", "detail"):
        _check_str(nm, getattr(r, nm))
    return m.ExecutorStatus(
        stamp_s=_stamp(r.header.stamp),
        state=r.state,
        attempt=int(r.attempt),
        object_id=r.object_id,
        grasp_id=r.grasp_id,
        T_bg=_unpose("grasp_pose", r.grasp_pose),
        last_error=r.last_error,
        detail=r.detail,
    )


def _enc_object_poses(o: m.ObjectPoses):
    if len(o.object_ids) != len(o.T_bo):
        raise MessageError("object_poses: ids and poses differ in length")
    return _T("posegrasp_msgs/msg/ObjectPoses")(
        header=_header(o.stamp_s, FRAME_BASE), object_ids=list(o.object_ids), poses=[_pose(T) for T in o.T_bo]
    )


def _dec_object_poses(r) -> m.ObjectPoses:
    check_frame_id("header.frame_id", r.header.frame_id, "base")
    if len(r.object_ids) != len(r.poses) or len(r.poses) > 1000:
        raise MessageError("object_poses: ids and poses differ in length or too many")
    for i in r.object_ids:
        _check_str("object_id", i, ident=True)
    return m.ObjectPoses(
        stamp_s=_stamp(r.header.stamp),
        object_ids=tuple(r.object_ids),
        T_bo=tuple(_unpose(f"poses[{k}]", p) for k, p in enumerate(r.poses)),
    )


def _enc_obstacles(o: m.SceneObstacles):
    n = len(o.T_bx)
    if len(o.size_m) != n or len(o.n_points) != n or n > m.MAX_OBSTACLES:
        raise MessageError(
            f"scene_obstacles: boxes, sizes and point counts differ in length or more than {m.MAX_OBSTACLES}"
        )
    check_camera_id("camera_id", o.camera_id)
    V = _T("geometry_msgs/msg/Vector3")
    sizes = [_obstacle_size(f"sizes[{k}]", s) for k, s in enumerate(o.size_m)]
    return _T("posegrasp_msgs/msg/SceneObstacles")(
        header=_header(o.stamp_s, FRAME_BASE),
        camera_id=o.camera_id,
        boxes=[_pose(T) for T in o.T_bx],
        sizes=[V(x=s[0], y=s[1], z=s[2]) for s in sizes],
        point_counts=np.array([_uint("point_counts", c, 32) for c in o.n_points], dtype=np.uint32),
    )


def _obstacle_size(name: str, size) -> list[float]:
    s = check_finite(name, size)
    if s.shape != (3,) or np.any(s < 0.0) or np.any(s > m.MAX_OBSTACLE_SIZE_M):
        raise MessageError(
            f"{name} must be 3 edge lengths in [0, {m.MAX_OBSTACLE_SIZE_M}] m, got {s.tolist()}"
        )
    return [float(v) for v in s]


def _dec_obstacles(r) -> m.SceneObstacles:
    check_frame_id("header.frame_id", r.header.frame_id, "base")
    check_camera_id("camera_id", r.camera_id)
    n = len(r.boxes)
    if len(r.sizes) != n or len(r.point_counts) != n or n > m.MAX_OBSTACLES:
        raise MessageError(
            f"scene_obstacles: boxes, sizes and point counts differ in length or more than {m.MAX_OBSTACLES}"
        )
    return m.SceneObstacles(
        stamp_s=_stamp(r.header.stamp),
        camera_id=r.camera_id,
        T_bx=tuple(_unpose(f"boxes[{k}]", p) for k, p in enumerate(r.boxes)),
        size_m=tuple(np.array(_obstacle_size(f"sizes[{k}]", [v.x, v.y, v.z])) for k, v in enumerate(r.sizes)),
        n_points=tuple(int(c) for c in r.point_counts),
    )


# ---------------------------------------------------------------- registry
# domain class -> (ROS msgtype, encoder, decoder taking (ros_msg, camera_id|None))
_CODECS = {
    m.Clock: ("rosgraph_msgs/msg/Clock", _enc_clock, lambda r, c: _dec_clock(r)),
    m.JointState: ("sensor_msgs/msg/JointState", _enc_joint_state, lambda r, c: _dec_joint_state(r)),
    m.DepthImage: ("sensor_msgs/msg/Image", _enc_depth, lambda r, c: _dec_depth(r)),
    m.CameraInfo: ("sensor_msgs/msg/CameraInfo", _enc_camera_info, lambda r, c: _dec_camera_info(r)),
    m.CameraExtrinsic: ("geometry_msgs/msg/PoseWithCovarianceStamped", _enc_extrinsic, _dec_extrinsic),
    m.JointTrajectory: (
        "trajectory_msgs/msg/JointTrajectory",
        _enc_trajectory,
        lambda r, c: _dec_trajectory(r),
    ),
    m.GripperCommand: (
        "posegrasp_msgs/msg/GripperCommand",
        _enc_gripper_cmd,
        lambda r, c: _dec_gripper_cmd(r),
    ),
    m.GripperState: (
        "posegrasp_msgs/msg/GripperState",
        _enc_gripper_state,
        lambda r, c: _dec_gripper_state(r),
    ),
    m.RobotStop: ("std_msgs/msg/Header", _enc_stop, lambda r, c: _dec_stop(r)),
    m.CommandStatus: ("posegrasp_msgs/msg/CommandStatus", _enc_cmd_status, lambda r, c: _dec_cmd_status(r)),
    m.PoseObservation: (
        "posegrasp_msgs/msg/PoseObservation",
        _enc_observation,
        lambda r, c: _dec_observation(r),
    ),
    m.ObjectEstimate: ("posegrasp_msgs/msg/ObjectEstimate", _enc_estimate, lambda r, c: _dec_estimate(r)),
    m.ExecutorStatus: (
        "posegrasp_msgs/msg/ExecutorStatus",
        _enc_exec_status,
        lambda r, c: _dec_exec_status(r),
    ),
    m.ObjectPoses: ("posegrasp_msgs/msg/ObjectPoses", _enc_object_poses, lambda r, c: _dec_object_poses(r)),
    m.SceneObstacles: (
        "posegrasp_msgs/msg/SceneObstacles",
        _enc_obstacles,
        lambda r, c: _dec_obstacles(r),
    ),
}
_BY_MSGTYPE = {v[0]: k for k, v in _CODECS.items()}


def msgtype_of(cls) -> str:
    """ROS message type of a domain class."""
    return _CODECS[cls][0]


# What the per-type encoders and rosbags raise on values the wire types cannot hold
# (int32/uint overflow, lone surrogates, wrong shapes, non-numeric fields).
_ENCODE_ERRORS = (struct.error, OverflowError, UnicodeEncodeError, ValueError, TypeError)


def encode(obj) -> bytes:
    """Domain object -> CDR bytes (raises MessageError on a malformed object)."""
    try:
        msgtype, enc, _ = _CODECS[type(obj)]
    except KeyError:
        raise MessageError(f"no codec for {type(obj).__name__}") from None
    try:
        return bytes(typestore().serialize_cdr(enc(obj), msgtype))
    except MessageError:
        raise
    except UnicodeEncodeError as e:
        raise MessageError(f"{type(obj).__name__}: string is not encodable as UTF-8 ({e})") from None
    except _ENCODE_ERRORS as e:
        raise MessageError(f"{type(obj).__name__}: cannot encode: {type(e).__name__}: {e}") from None


def decode(cls, raw: bytes, camera_id: str | None = None):
    """CDR bytes -> validated domain object of class ``cls``.

    ``camera_id`` names the camera for per-camera topics whose message has no
    camera field (the extrinsic). Raises MessageError with the reason.
    """
    try:
        msgtype, _, dec = _CODECS[cls]
    except (KeyError, TypeError):  # TypeError: unhashable cls
        raise MessageError(f"no codec for {getattr(cls, '__name__', repr(cls))}") from None
    try:
        ros = typestore().deserialize_cdr(raw, msgtype)
    except MessageError:
        raise
    except Exception as e:  # rosbags raises assorted errors on truncated/garbage input
        raise MessageError(f"{msgtype}: CDR decode failed: {type(e).__name__}: {e}") from None
    if cls is m.CameraExtrinsic and not camera_id:
        raise MessageError("extrinsic decode needs the camera id from the topic")
    return dec(ros, camera_id)
