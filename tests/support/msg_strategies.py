"""Shared helpers for the message-contract tests: pose/covariance asserts, hypothesis strategies.

Frames and units follow messages/se3.py: poses are 4x4 float64 ``T_ab`` (m), covariances are
6x6 in GTSAM order [rotation (rad), translation (m)], stamps are sim time in seconds.
The reference computations here deliberately avoid ``messages.se3`` so that they can check it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from messages import codec
from messages import types as m
from messages.typestore import typestore

#: Deterministic, deadline-free settings (the first call builds the typestore).
FAST = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
THOROUGH = settings(FAST, max_examples=100)

POSE_TOL_T_M = 1e-9
POSE_TOL_R_RAD = 1e-9
COV_REL_TOL = 1e-9
STAMP_TOL_S = 1e-9


# ---------------------------------------------------------------- asserts
def rotation_distance_rad(R1: np.ndarray, R2: np.ndarray) -> float:
    """Geodesic angle (rad) between two rotations, accurate near 0.

    Uses ||R1 - R2||_F = 2 sqrt(2) sin(theta / 2), which keeps full precision for tiny
    angles (arccos of the trace does not).
    """
    f = float(np.linalg.norm(np.asarray(R1) - np.asarray(R2)))
    return 2.0 * float(np.arcsin(min(f / (2.0 * np.sqrt(2.0)), 1.0)))


def assert_rigid(T: np.ndarray, tol: float = 1e-9) -> None:
    """T is a 4x4 rigid transform: orthonormal rotation, det +1, last row [0 0 0 1]."""
    T = np.asarray(T)
    assert T.shape == (4, 4), f"pose shape {T.shape}"
    assert np.all(np.isfinite(T)), "pose has non-finite entries"
    R = T[:3, :3]
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    assert err < tol, f"rotation not orthonormal (max |R^T R - I| = {err:.3g})"
    assert abs(np.linalg.det(R) - 1.0) < tol, f"det R = {np.linalg.det(R)}"
    assert np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0]), f"last row {T[3]}"


def assert_pose_close(
    T1: np.ndarray,
    T2: np.ndarray,
    tol_t_m: float = POSE_TOL_T_M,
    tol_r_rad: float = POSE_TOL_R_RAD,
) -> None:
    """Translation distance <= tol_t_m and rotation angle <= tol_r_rad (both rigid)."""
    assert_rigid(T1)
    assert_rigid(T2)
    e_t = float(np.linalg.norm(np.asarray(T1)[:3, 3] - np.asarray(T2)[:3, 3]))
    e_r = rotation_distance_rad(np.asarray(T1)[:3, :3], np.asarray(T2)[:3, :3])
    assert e_t <= tol_t_m, f"translation differs by {e_t:.3g} m > {tol_t_m:.3g}"
    assert e_r <= tol_r_rad, f"rotation differs by {e_r:.3g} rad > {tol_r_rad:.3g}"


def assert_cov_close(C1: np.ndarray, C2: np.ndarray, rel: float = COV_REL_TOL) -> None:
    """Frobenius ||C1 - C2|| <= rel * ||C2|| (both 6x6)."""
    C1, C2 = np.asarray(C1, dtype=float), np.asarray(C2, dtype=float)
    assert C1.shape == C2.shape == (6, 6), f"shapes {C1.shape} {C2.shape}"
    d = float(np.linalg.norm(C1 - C2))
    ref = float(np.linalg.norm(C2))
    assert d <= rel * ref, f"covariances differ by {d / ref:.3g} (relative) > {rel:.3g}"


def assert_stamp_close(a: float, b: float) -> None:
    """Stamps agree to 1 ns (plus float64 spacing at that magnitude)."""
    tol = STAMP_TOL_S + 4.0 * float(np.spacing(max(abs(a), abs(b))))
    assert abs(a - b) <= tol, f"stamps {a!r} and {b!r} differ by {abs(a - b):.3g} s"


# ---------------------------------------------------------------- reference maths
def quat_xyzw_to_R_ref(q: np.ndarray) -> np.ndarray:
    """Independent reference (Hamilton, [x, y, z, w]) for checks of messages.se3."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


def random_spd(rng: np.random.Generator, sig_rot_rad: float, sig_t_m: float) -> np.ndarray:
    """A correlated 6x6 SPD covariance in GTSAM order with the given rough sigmas."""
    A = rng.normal(size=(6, 6))
    C = A @ A.T / 6.0 + 0.5 * np.eye(6)
    d = np.array([sig_rot_rad] * 3 + [sig_t_m] * 3) * rng.uniform(0.5, 1.5, size=6)
    return d[:, None] * C * d[None, :]


# ---------------------------------------------------------------- strategies
finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)
stamps = st.one_of(
    st.floats(min_value=0.0, max_value=1e6, allow_nan=False),
    st.integers(min_value=0, max_value=10**15).map(lambda ns: ns * 1e-9),
)
ident = st.from_regex(r"[a-z][a-z0-9_]{0,15}", fullmatch=True)  # camera ids, states
object_ids = st.from_regex(r"[a-z0-9_]{1,16}", fullmatch=True)
texts = st.text(alphabet=st.characters(codec="utf-8"), max_size=64)
uint32 = st.integers(min_value=0, max_value=2**32 - 1)


@st.composite
def unit_quaternions(draw) -> np.ndarray:
    """Uniform-ish unit quaternions [x, y, z, w] (normalised 4-vectors away from 0)."""
    v = draw(
        hnp.arrays(np.float64, 4, elements=st.floats(-1.0, 1.0, allow_nan=False)).filter(
            lambda a: np.linalg.norm(a) > 0.1
        )
    )
    return v / np.linalg.norm(v)


@st.composite
def rotations(draw) -> np.ndarray:
    return quat_xyzw_to_R_ref(draw(unit_quaternions()))


@st.composite
def poses(draw, max_t_m: float = 10.0) -> np.ndarray:
    """Random rigid 4x4 T_ab: random rotation, translation in a +-max_t_m cube (m)."""
    t = draw(hnp.arrays(np.float64, 3, elements=st.floats(-max_t_m, max_t_m, allow_nan=False)))
    T = np.eye(4)
    T[:3, :3] = draw(rotations())
    T[:3, 3] = t
    return T


@st.composite
def spd_covariances(draw, min_exp: float = -8.0, max_exp: float = -1.0) -> np.ndarray:
    """Random 6x6 SPD: Q diag(10**e) Q^T, Q a random orthogonal matrix, e in [min, max]."""
    A = draw(
        hnp.arrays(np.float64, (6, 6), elements=st.floats(-1.0, 1.0, allow_nan=False)).filter(
            lambda a: np.linalg.svd(a, compute_uv=False)[-1] > 1e-3
        )
    )
    Q, _ = np.linalg.qr(A)
    e = draw(hnp.arrays(np.float64, 6, elements=st.floats(min_exp, max_exp, allow_nan=False)))
    C = Q @ np.diag(10.0**e) @ Q.T
    return 0.5 * (C + C.T)


# ---------------------------------------------------------------- wire crafting
def _make_writable(r) -> None:
    """Replace the read-only numpy views rosbags returns with writable copies (in place)."""
    for f in dataclasses.fields(r):
        v = getattr(r, f.name)
        if isinstance(v, np.ndarray):
            setattr(r, f.name, v.copy())
        elif dataclasses.is_dataclass(v):
            _make_writable(v)
        elif isinstance(v, list):
            for item in v:
                if dataclasses.is_dataclass(item):
                    _make_writable(item)


def ros_msg_of(obj):
    """The rosbags message that ``codec.encode(obj)`` puts on the wire (mutable dataclass)."""
    r = typestore().deserialize_cdr(codec.encode(obj), codec.msgtype_of(type(obj)))
    _make_writable(r)
    return r


def ros_bytes(ros_msg, cls) -> bytes:
    """Serialise a (possibly tampered) rosbags message as the wire type of ``cls``."""
    return bytes(typestore().serialize_cdr(ros_msg, codec.msgtype_of(cls)))


def tampered(obj, mutate) -> bytes:
    """Encode ``obj``, let ``mutate(ros_msg)`` change the rosbags message in place, re-encode."""
    r = ros_msg_of(obj)
    mutate(r)
    return ros_bytes(r, type(obj))


def replace(obj, **kw):
    return dataclasses.replace(obj, **kw)


# ---------------------------------------------------------------- valid samples
FLIP_Z = np.diag([-1.0, -1.0, 1.0, 1.0])  # half turn about z
FLIP_X = np.diag([1.0, -1.0, -1.0, 1.0])  # half turn about x
K_DEFAULT = np.array([[289.7, 0.0, 160.0], [0.0, 289.7, 120.0], [0.0, 0.0, 1.0]])


def sample_objects() -> dict[str, object]:
    """One valid instance of every domain type (used by bad-input and garbage tests)."""
    C = np.diag([1e-4, 2e-4, 3e-4, 1e-6, 2e-6, 3e-6])
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, 0.055]
    return {
        "Clock": m.Clock(12.5),
        "JointState": m.JointState(
            1.0, ("j1", "j2", "j3"), np.array([0.1, -0.2, 0.3]), np.zeros(3), np.ones(3)
        ),
        "DepthImage": m.DepthImage(1.0, "front", np.full((4, 5), 0.7, np.float32)),
        "CameraInfo": m.CameraInfo(1.0, "front", 320, 240, K_DEFAULT.copy()),
        "CameraExtrinsic": m.CameraExtrinsic(1.0, "front", T.copy(), C.copy()),
        "JointTrajectory": m.JointTrajectory(
            1.0,
            ("j1", "j2"),
            np.array([[0.0, 0.1], [0.2, 0.3]]),
            np.array([0.0, 0.5]),
            np.zeros((2, 2)),
        ),
        "GripperCommand": m.GripperCommand(1.0, 0.04, 20.0),
        "GripperState": m.GripperState(1.0, 0.04, 3.0, True, False, True),
        "RobotStop": m.RobotStop(2.0),
        "CommandStatus": m.CommandStatus(1.0, "gripper", 3, "accepted", "ok"),
        "PoseObservation": m.PoseObservation(
            1.0,
            "box_a",
            "front",
            T.copy(),
            C.copy(),
            T.copy(),
            C.copy(),
            0.9,
            0.001,
            10,
            20,
            symmetry=m.Symmetry("discrete", (FLIP_Z.copy(),)),
            weak_directions=np.array([[0.0, 0.0, 0.6, 0.8, 0.0, 0.0]]),
            info_eig_ratio=0.01,
            view_support=0.95,
            score=-12.5,
            alternatives=(m.AlternativePose(T @ FLIP_X, -15.25),),
        ),
        "ObjectEstimate": m.ObjectEstimate(
            1.0,
            "box_a",
            T.copy(),
            C.copy(),
            "",
            1,
            2,
            3,
            m.Symmetry("continuous", (), np.array([0.0, 0, 1])),
            probability=0.7,
            hypotheses=(m.PoseHypothesis(T @ FLIP_X, 0.25),),
        ),
        "ExecutorStatus": m.ExecutorStatus(1.0, "planning", 1, "box_a", "g0", T.copy()),
        "ObjectPoses": m.ObjectPoses(1.0, ("box_a", "box_b"), (T.copy(), np.eye(4))),
        "SceneObstacles": m.SceneObstacles(
            1.0, "fixed", (T.copy(), np.eye(4)), (np.array([0.05, 0.04, 0.03]), np.zeros(3)), (120, 30)
        ),
    }


def decode_like(obj, raw: bytes):
    """Decode ``raw`` as the type of ``obj`` (the extrinsic takes its camera from the topic)."""
    cam = obj.camera_id if isinstance(obj, m.CameraExtrinsic) else None
    return codec.decode(type(obj), raw, camera_id=cam)
