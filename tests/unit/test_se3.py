"""messages/se3.py: exp/log, adjoint, quaternions, inverse, pose_error (GTSAM conventions).

References are independent: scipy's Rotation (rotation vectors, [x, y, z, w] quaternions),
closed-form series, and gtsam's Pose3 where it is installed.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation

from messages.objects import load_object_model
from messages.se3 import (
    R_to_quat,
    adjoint,
    exp_se3,
    exp_so3,
    hat,
    inv,
    log_se3,
    log_so3,
    make_T,
    pose_error,
    quat_to_R,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle_rad,
)
from tests.support.msg_strategies import (
    FAST,
    assert_pose_close,
    assert_rigid,
    poses,
    quat_xyzw_to_R_ref,
    rotation_distance_rad,
    unit_quaternions,
)

try:
    import gtsam
except ImportError:  # the cross-check is optional; everything else is pure numpy/scipy
    gtsam = None

vec3 = hnp.arrays(np.float64, 3, elements=st.floats(-10.0, 10.0, allow_nan=False))


@st.composite
def rotvecs(draw, max_angle: float = np.pi - 1e-2) -> np.ndarray:
    """Rotation vectors with angle in [0, max_angle] (rad)."""
    axis = draw(
        hnp.arrays(np.float64, 3, elements=st.floats(-1, 1, allow_nan=False)).filter(
            lambda a: np.linalg.norm(a) > 0.1
        )
    )
    return axis / np.linalg.norm(axis) * draw(st.floats(0.0, max_angle))


@st.composite
def twists(draw, max_angle: float = np.pi - 1e-2) -> np.ndarray:
    return np.concatenate([draw(rotvecs(max_angle)), draw(vec3)])


def left_jacobian_series(w: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian as the series sum_k W^k / (k+1)! (reference, |w| <= pi)."""
    W = hat(w)
    J, term = np.eye(3), np.eye(3)
    for k in range(1, 40):
        term = term @ W / (k + 1)
        J = J + term
    return J


def _axes(n: int, seed: int) -> np.ndarray:
    a = np.random.default_rng(seed).normal(size=(n, 3))
    return a / np.linalg.norm(a, axis=1, keepdims=True)


# ---------------------------------------------------------------- basics
@FAST
@given(vec3, vec3)
def test_hat_is_cross_product(w, u):
    np.testing.assert_allclose(hat(w) @ u, np.cross(w, u), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(hat(w), -hat(w).T)


def test_elementary_rotations_are_right_handed():
    ex, ey, ez = np.eye(3)
    np.testing.assert_allclose(rot_z(np.pi / 2) @ ex, ey, atol=1e-15)
    np.testing.assert_allclose(rot_x(np.pi / 2) @ ey, ez, atol=1e-15)
    np.testing.assert_allclose(rot_y(np.pi / 2) @ ez, ex, atol=1e-15)
    for rot, axis in ((rot_x, ex), (rot_y, ey), (rot_z, ez)):
        np.testing.assert_allclose(rot(0.3), exp_so3(0.3 * axis), atol=1e-15)


def test_make_T_frame_convention():
    T_ab = make_T(rot_z(np.pi / 2), [1.0, 2.0, 3.0])
    x_b = np.array([1.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(T_ab @ x_b, [1.0, 3.0, 3.0, 1.0], atol=1e-15)  # x_a = T_ab x_b
    np.testing.assert_array_equal(make_T(), np.eye(4))
    np.testing.assert_array_equal(make_T(t=np.array([[1.0], [2.0], [3.0]]))[:3, 3], [1, 2, 3])


@FAST
@given(poses(), poses())
def test_inv(T, U):
    np.testing.assert_allclose(T @ inv(T), np.eye(4), rtol=0, atol=1e-12)
    np.testing.assert_allclose(inv(T) @ T, np.eye(4), rtol=0, atol=1e-12)
    np.testing.assert_allclose(inv(inv(T)), T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(inv(T @ U), inv(U) @ inv(T), rtol=0, atol=1e-12)
    assert_rigid(inv(T))


# ---------------------------------------------------------------- SO(3)
@FAST
@given(rotvecs(max_angle=np.pi))
def test_exp_so3_matches_scipy(w):
    R = exp_so3(w)
    np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), rtol=0, atol=1e-12)
    assert_rigid(make_T(R))


@FAST
@given(rotvecs())
def test_log_so3_inverts_exp_so3(w):
    np.testing.assert_allclose(log_so3(exp_so3(w)), w, rtol=0, atol=1e-9)


@pytest.mark.parametrize("th", [0.0, 1e-14, 1e-10, 1e-8, 1e-7, 2e-7, 1e-6, 1e-4])
def test_log_exp_so3_near_zero(th):
    for n in _axes(20, seed=1):
        w = th * n
        np.testing.assert_allclose(log_so3(exp_so3(w)), w, rtol=0, atol=1e-15 + 1e-9 * th)


@pytest.mark.parametrize("delta", [0.5, 1e-1, 1e-2])
def test_exp_log_so3_approaching_pi(delta):
    for n in _axes(50, seed=2):
        w = (np.pi - delta) * n
        np.testing.assert_allclose(log_so3(exp_so3(w)), w, rtol=0, atol=1e-9)


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1]])
def test_log_so3_at_pi_about_coordinate_axes(axis):
    R = exp_so3(np.pi * np.asarray(axis, float))
    w = log_so3(R)
    assert abs(np.linalg.norm(w) - np.pi) < 1e-12
    assert rotation_distance_rad(exp_so3(w), R) < 1e-12


@pytest.mark.parametrize("delta", [1e-3, 9.9e-5, 1e-5, 1e-6, 1e-8, 0.0])
def test_log_so3_near_pi_norm_and_axis(delta):
    """Angle and axis near pi (axis up to sign only at exactly pi)."""
    for n in _axes(50, seed=3):
        R = exp_so3((np.pi - delta) * n)
        w = log_so3(R)
        assert abs(np.linalg.norm(w) - (np.pi - delta)) < 1e-12
        u = w / np.linalg.norm(w)
        err = min(np.linalg.norm(u - n), np.linalg.norm(u + n)) if delta == 0.0 else np.linalg.norm(u - n)
        assert err < 1e-9


@pytest.mark.parametrize("delta", [1e-3, 9.9e-5, 1e-5, 1e-6, 1e-8, 0.0])
def test_exp_log_so3_near_pi_to_1e9(delta):
    for n in _axes(50, seed=3):
        R = exp_so3((np.pi - delta) * n)
        assert rotation_distance_rad(exp_so3(log_so3(R)), R) < 1e-9


@FAST
@given(unit_quaternions())
def test_exp_of_log_so3_is_identity_map(q):
    R = quat_xyzw_to_R_ref(q)
    assert rotation_distance_rad(exp_so3(log_so3(R)), R) < 1e-9


# ---------------------------------------------------------------- SE(3)
@FAST
@given(twists())
def test_log_se3_inverts_exp_se3(xi):
    np.testing.assert_allclose(log_se3(exp_se3(xi)), xi, rtol=0, atol=1e-9)


@FAST
@given(poses())
def test_exp_se3_inverts_log_se3(T):
    assert_pose_close(exp_se3(log_se3(T)), T, 1e-9, 1e-9)


@FAST
@given(twists())
def test_exp_se3_translation_is_left_jacobian_times_v(xi):
    """GTSAM Pose3.Expmap: t = J_l(omega) v, J_l from the series sum (W^k / (k+1)!)."""
    w, v = xi[:3], xi[3:]
    T = exp_se3(xi)
    np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], left_jacobian_series(w) @ v, rtol=0, atol=1e-9)


def test_exp_se3_is_right_perturbation_in_rotation_translation_order():
    T_hat = make_T(rot_z(np.pi / 2), [1.0, 0.0, 0.0])
    # xi = [0, 0, 0, 0.1, 0, 0]: move 0.1 m along the BODY x axis (= base y here)
    T = T_hat @ exp_se3([0, 0, 0, 0.1, 0, 0])
    np.testing.assert_allclose(T[:3, 3], [1.0, 0.1, 0.0], atol=1e-15)
    # xi = [0.2, 0, 0, 0, 0, 0]: rotate about the body x axis, origin fixed
    T = T_hat @ exp_se3([0.2, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(T[:3, :3], rot_z(np.pi / 2) @ rot_x(0.2), atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], [1.0, 0.0, 0.0], atol=1e-15)


@pytest.mark.parametrize("th", [0.0, 1e-12, 1e-10, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2])
def test_exp_se3_small_rotation_matches_series(th):
    for n, v in zip(_axes(20, 4), _axes(20, 5), strict=True):
        t_ref = left_jacobian_series(th * n) @ v
        np.testing.assert_allclose(exp_se3(np.r_[th * n, v])[:3, 3], t_ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize("th", [3e-9, 1e-8])
def test_exp_se3_tiny_rotation_matches_series(th):
    for n, v in zip(_axes(20, 4), _axes(20, 5), strict=True):  # |v| = 1 m
        t_ref = left_jacobian_series(th * n) @ v
        np.testing.assert_allclose(exp_se3(np.r_[th * n, v])[:3, 3], t_ref, rtol=0, atol=1e-10)


@FAST
@given(poses(), twists())
def test_adjoint_identity(T, xi):
    """T exp(xi) T^-1 == exp(Ad(T) xi)  (GTSAM [rotation, translation] order)."""
    lhs = T @ exp_se3(xi) @ inv(T)
    rhs = exp_se3(adjoint(T) @ xi)
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-9 * (1 + np.abs(T[:3, 3]).max()))


@FAST
@given(poses(), poses())
def test_adjoint_is_a_homomorphism(T, U):
    np.testing.assert_allclose(adjoint(T @ U), adjoint(T) @ adjoint(U), rtol=0, atol=1e-9)
    np.testing.assert_allclose(adjoint(inv(T)), np.linalg.inv(adjoint(T)), rtol=0, atol=1e-9)


# ---------------------------------------------------------------- against GTSAM itself
@pytest.mark.skipif(gtsam is None, reason="gtsam not installed")
@FAST
@given(twists(), poses())
def test_matches_gtsam_pose3(xi, T):
    np.testing.assert_allclose(exp_se3(xi), gtsam.Pose3.Expmap(xi).matrix(), rtol=0, atol=1e-9)
    P = gtsam.Pose3(T)
    np.testing.assert_allclose(adjoint(T), P.AdjointMap(), rtol=0, atol=1e-12)
    if np.pi - rotation_angle_rad(T[:3, :3]) > 1e-2:
        np.testing.assert_allclose(log_se3(T), gtsam.Pose3.Logmap(P), rtol=0, atol=1e-9)


# ---------------------------------------------------------------- quaternions
@FAST
@given(unit_quaternions())
def test_quat_to_R_matches_scipy_xyzw(q):
    np.testing.assert_allclose(quat_to_R(q), Rotation.from_quat(q).as_matrix(), atol=1e-12)


@FAST
@given(unit_quaternions())
def test_quaternion_roundtrip(q):
    q2 = R_to_quat(quat_to_R(q))
    assert abs(np.linalg.norm(q2) - 1.0) < 1e-15
    assert q2[3] >= 0.0
    assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-9  # q and -q are one rotation
    if q[3] > 1e-6:
        np.testing.assert_allclose(q2, q, rtol=0, atol=1e-9)


@FAST
@given(poses())
def test_R_to_quat_roundtrip(T):
    R = T[:3, :3]
    assert rotation_distance_rad(quat_to_R(R_to_quat(R)), R) < 1e-12


@pytest.mark.parametrize(
    "R",
    [
        np.eye(3),
        rot_x(3.0),
        rot_y(3.0),
        rot_z(3.0),
        rot_x(np.pi),
        rot_y(np.pi),
        rot_z(np.pi),
        exp_so3(np.pi * np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)),
    ],
    ids=["trace>0", "x~pi", "y~pi", "z~pi", "x=pi", "y=pi", "z=pi", "xy=pi"],
)
def test_R_to_quat_every_branch(R):
    q = R_to_quat(R)
    assert q[3] >= 0.0
    assert abs(np.linalg.norm(q) - 1.0) < 1e-15
    assert rotation_distance_rad(quat_to_R(q), R) < 1e-12
    np.testing.assert_allclose(np.abs(q), np.abs(Rotation.from_matrix(R).as_quat()), atol=1e-12)


def test_known_quaternions_are_xyzw():
    s = np.sqrt(0.5)
    np.testing.assert_allclose(R_to_quat(rot_z(np.pi / 2)), [0, 0, s, s], atol=1e-15)
    np.testing.assert_allclose(R_to_quat(rot_x(np.pi / 2)), [s, 0, 0, s], atol=1e-15)
    np.testing.assert_allclose(quat_to_R([0, 0, 2 * s, 2 * s]), rot_z(np.pi / 2), atol=1e-15)


# ---------------------------------------------------------------- angles and errors
@FAST
@given(rotvecs(max_angle=np.pi))
def test_rotation_angle(w):
    assert abs(rotation_angle_rad(exp_so3(w)) - np.linalg.norm(w)) < 1e-9


@pytest.mark.parametrize("a", [1e-9, 1e-8, 1e-7])
def test_rotation_angle_small(a):
    assert abs(rotation_angle_rad(rot_z(a)) - a) < 1e-3 * a


def test_pose_error_plain():
    T = make_T(rot_z(0.4) @ rot_x(0.2), [0.5, 0.0, 0.055])
    assert pose_error(T, T) == (0.0, 0.0)
    e_t, e_r = pose_error(T, T @ make_T(rot_y(0.1), [0.003, -0.004, 0.0]))
    assert abs(e_t - 0.005) < 1e-12
    assert abs(e_r - 0.1) < 1e-12
    e_t, e_r = pose_error(T, T @ make_T(rot_z(np.pi)))
    assert e_t < 1e-15
    assert abs(e_r - np.pi) < 1e-7


def test_pose_error_with_box_symmetries():
    syms = list(load_object_model("box_a").symmetries)
    T = make_T(rot_z(0.4) @ rot_x(0.2), [0.5, 0.0, 0.055])
    for S in syms:  # each symmetric pose is indistinguishable
        e_t, e_r = pose_error(T, T @ S, syms)
        assert e_t < 1e-12
        assert e_r < 1e-7
        e_t, e_r = pose_error(T, T @ S)
        assert abs(e_r - np.pi) < 1e-7
    # symmetric pose plus a small real error: the small error is what is reported
    off = make_T(rot_x(0.05), [0.001, 0.0, 0.0])
    e_t, e_r = pose_error(T, T @ syms[2] @ off, syms)
    assert abs(e_t - 0.001) < 1e-12
    assert abs(e_r - 0.05) < 1e-9
    # a 90 deg yaw is NOT a symmetry of a 5 x 7 cm box
    e_t, e_r = pose_error(T, T @ make_T(rot_z(np.pi / 2)), syms)
    assert abs(e_r - np.pi / 2) < 1e-9


@FAST
@given(poses(), poses())
def test_pose_error_is_symmetric_in_its_arguments(T, U):
    e1 = pose_error(T, U)
    e2 = pose_error(U, T)
    assert abs(e1[0] - e2[0]) < 1e-12
    assert abs(e1[1] - e2[1]) < 1e-7


def test_nearest_symmetric_discrete_continuous_and_pose_error_modulo_a_spin():
    from messages.se3 import nearest_symmetric, pose_error, rotation_angle_rad

    rng = np.random.default_rng(3)
    R_ref = exp_so3(rng.normal(size=3))
    half = make_T(rot_x(np.pi))  # a box's half turn about x
    # discrete: the estimate is the reference turned by the half turn, plus 2 deg
    R = R_ref @ rot_x(np.pi) @ rot_z(np.deg2rad(2.0))
    G = nearest_symmetric(R, (half,), None, R_ref)
    np.testing.assert_allclose(G, half, atol=1e-12)
    assert rotation_angle_rad(R_ref.T @ R @ G[:3, :3]) == pytest.approx(np.deg2rad(2.0), abs=1e-9)
    # continuous about z: any spin is removed, a tilt is kept
    axis = np.array([0.0, 0.0, 1.0])
    R = R_ref @ rot_z(1.3) @ rot_x(0.05)
    G = nearest_symmetric(R, (), axis, R_ref)
    assert rotation_angle_rad(R_ref.T @ R @ G[:3, :3]) == pytest.approx(0.05, abs=1e-6)
    # both (a cylinder: the flip about x and any spin about z): a flipped, spun pose is found
    R = R_ref @ rot_x(np.pi) @ rot_z(-2.2)
    G = nearest_symmetric(R, (half,), axis, R_ref)
    assert rotation_angle_rad(R_ref.T @ R @ G[:3, :3]) < 1e-6
    T_a, T_b = make_T(R_ref, (0.1, 0.2, 0.3)), make_T(R, (0.1, 0.2, 0.31))
    e_t, e_r = pose_error(T_a, T_b, [half], axis)
    assert e_t == pytest.approx(0.01) and e_r < 1e-6
    assert pose_error(T_a, T_b, [half])[1] > 0.5  # without the axis the spin is an error
    np.testing.assert_allclose(nearest_symmetric(R_ref, (), None, R_ref), np.eye(4))
