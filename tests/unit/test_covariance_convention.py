"""The covariance convention at the message boundary (messages/covariance.py), tested once.

Inside: GTSAM Pose3 order [rotation (rad), translation (m)], right perturbation
T = T_hat @ exp_se3(xi). On the wire (geometry_msgs/PoseWithCovariance): [x, y, z, rx, ry, rz]
with the position error t - t_hat and the rotation error log(R R_hat^T), in the PARENT frame.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from scipy.spatial.transform import Rotation

from messages import codec
from messages import types as m
from messages.covariance import gtsam_to_ros_cov, ros_to_gtsam_cov
from messages.se3 import adjoint, exp_se3, inv, log_se3, make_T, rot_x, rot_y, rot_z
from tests.support.msg_strategies import (
    FAST,
    assert_cov_close,
    poses,
    random_spd,
    ros_msg_of,
    spd_covariances,
)

N_SAMPLES = 20000


def perturb_right(T_hat: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """T_hat @ Exp(xi) for xi (N, 6) = [omega, v], vectorised and independent of messages.se3.

    Exp(xi) = [Exp(omega), J_l(omega) v] with the SO(3) left Jacobian (GTSAM Pose3.Expmap).
    """
    w, v = xi[:, :3], xi[:, 3:]
    th = np.linalg.norm(w, axis=1)
    assert th.min() > 1e-6  # the closed forms below are then accurate
    W = np.zeros((len(xi), 3, 3))
    W[:, 0, 1], W[:, 0, 2], W[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    W -= W.transpose(0, 2, 1)
    W2 = W @ W
    a = ((1.0 - np.cos(th)) / th**2)[:, None, None]
    b = ((th - np.sin(th)) / th**3)[:, None, None]
    J = np.eye(3) + a * W + b * W2
    out = np.tile(np.eye(4), (len(xi), 1, 1))
    out[:, :3, :3] = T_hat[:3, :3] @ Rotation.from_rotvec(w).as_matrix()
    out[:, :3, 3] = T_hat[:3, 3] + (T_hat[:3, :3] @ (J @ v[:, :, None]))[:, :, 0]
    return out


def ros_errors(T_hat: np.ndarray, Ts: np.ndarray) -> np.ndarray:
    """ROS-style errors [t - t_hat, log(R R_hat^T)] (parent frame) of poses Ts (N,4,4)."""
    out = np.empty((len(Ts), 6))
    out[:, :3] = Ts[:, :3, 3] - T_hat[:3, 3]
    out[:, 3:] = Rotation.from_matrix(Ts[:, :3, :3] @ T_hat[:3, :3].T).as_rotvec()
    return out


def whitened_deviation(C_emp: np.ndarray, C_pred: np.ndarray) -> float:
    """max |L^-1 C_emp L^-T - I| with C_pred = L L^T (scale-free comparison)."""
    L = np.linalg.cholesky(C_pred)
    Li = np.linalg.inv(L)
    return float(np.max(np.abs(Li @ C_emp @ Li.T - np.eye(6))))


# Generic, clearly non-trivial nominal poses (rotation and offset both matter).
T_HATS = {
    "generic": make_T(rot_z(0.9) @ rot_y(-0.6) @ rot_x(1.3), [0.8, -0.4, 0.6]),
    "camera_like": make_T(rot_x(-2.2) @ rot_z(1.57), [1.05, 0.0, 0.55]),
    "near_pi": make_T(rot_y(3.0), [-0.3, 1.2, 0.1]),
}


@pytest.mark.parametrize("case", sorted(T_HATS))
def test_empirical_ros_errors_match_converted_covariance(case):
    rng = np.random.default_rng(20240 + len(case))
    T_hat = T_HATS[case]
    Sigma = random_spd(rng, sig_rot_rad=0.02, sig_t_m=0.005)  # GTSAM [rot, trans], correlated
    xi = rng.multivariate_normal(np.zeros(6), Sigma, size=N_SAMPLES)
    Ts = perturb_right(T_hat, xi)
    # the vectorised reference agrees with messages.se3.exp_se3 (spot check)
    for k in range(0, N_SAMPLES, 4000):
        np.testing.assert_allclose(Ts[k], T_hat @ exp_se3(xi[k]), rtol=0, atol=1e-12)
    e = ros_errors(T_hat, Ts)
    C_emp = e.T @ e / N_SAMPLES  # errors are zero-mean by construction
    C_pred = gtsam_to_ros_cov(T_hat, Sigma)

    # Sampling error of a whitened covariance entry: sd sqrt(2/N) on the diagonal, sqrt(1/N)
    # off it (0.010 / 0.007 for N = 20000); second-order terms are O(sigma_rot^2) ~ 4e-4.
    tol = 5.0 * np.sqrt(2.0 / N_SAMPLES)
    dev = whitened_deviation(C_emp, C_pred)
    assert dev < tol, f"empirical ROS covariance deviates {dev:.3f} (whitened) > {tol:.3f}"

    # The same statistic must reject plausible wrong conventions (power of the test).
    P = np.zeros((6, 6))
    P[:3, 3:] = np.eye(3)
    P[3:, :3] = np.eye(3)
    Ad = adjoint(T_hat)
    wrong = {
        "gtsam order, no rotation": Sigma,
        "reordered but body frame": P @ Sigma @ P.T,
        "world twist Ad(T) (left perturbation)": P @ Ad @ Sigma @ Ad.T @ P.T,
    }
    for label, C_wrong in wrong.items():
        d = whitened_deviation(C_emp, C_wrong)
        assert d > 4 * tol, f"test cannot tell the convention from '{label}' ({d:.3f})"


def test_wire_covariance_matches_empirical_ros_errors():
    """End to end: what codec.encode puts on the wire is the covariance of the ROS errors."""
    rng = np.random.default_rng(7)
    T_hat = T_HATS["camera_like"]
    Sigma = random_spd(rng, sig_rot_rad=0.01, sig_t_m=0.003)
    r = ros_msg_of(m.CameraExtrinsic(3.0, "front", T_hat, Sigma))
    C_wire = np.asarray(r.pose.covariance).reshape(6, 6)
    xi = rng.multivariate_normal(np.zeros(6), Sigma, size=N_SAMPLES)
    e = ros_errors(T_hat, perturb_right(T_hat, xi))
    dev = whitened_deviation(e.T @ e / N_SAMPLES, C_wire)
    assert dev < 5.0 * np.sqrt(2.0 / N_SAMPLES), dev


@FAST
@given(poses(), spd_covariances())
def test_ros_gtsam_roundtrip(T, C):
    assert_cov_close(ros_to_gtsam_cov(T, gtsam_to_ros_cov(T, C)), C, 1e-12)
    assert_cov_close(gtsam_to_ros_cov(T, ros_to_gtsam_cov(T, C)), C, 1e-12)


@FAST
@given(poses(), spd_covariances())
def test_conversion_is_a_congruence_preserving_spd_and_trace(T, C):
    C_ros = gtsam_to_ros_cov(T, C)
    np.testing.assert_array_equal(C_ros, C_ros.T)
    w, w_ref = np.linalg.eigvalsh(C_ros), np.linalg.eigvalsh(C)
    np.testing.assert_allclose(w, w_ref, rtol=1e-9, atol=1e-12 * w_ref[-1])
    # blocks: rotation variance total and translation variance total are preserved
    assert np.isclose(np.trace(C_ros[:3, :3]), np.trace(C[3:, 3:]), rtol=1e-12)
    assert np.isclose(np.trace(C_ros[3:, 3:]), np.trace(C[:3, :3]), rtol=1e-12)


def test_identity_rotation_is_a_pure_reordering():
    T = make_T(t=[3.0, -2.0, 1.0])  # translation must not matter for this convention
    C = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])  # GTSAM: rx ry rz x y z
    np.testing.assert_array_equal(np.diag(gtsam_to_ros_cov(T, C)), [4, 5, 6, 1, 2, 3])
    np.testing.assert_array_equal(np.diag(ros_to_gtsam_cov(T, C)), [4, 5, 6, 1, 2, 3])


@pytest.mark.parametrize("case", sorted(T_HATS))
@pytest.mark.parametrize("i", range(6))
def test_gtsam_component_perturbation_maps_to_ros_error(case, i):
    """xi = eps e_i: the ROS error it causes has outer product gtsam_to_ros_cov(e_i e_i^T)."""
    T_hat = T_HATS[case]
    eps = 1e-6
    xi = np.zeros(6)
    xi[i] = eps
    e = ros_errors(T_hat, (T_hat @ exp_se3(xi))[None])[0] / eps
    E = np.zeros((6, 6))
    E[i, i] = 1.0
    np.testing.assert_allclose(np.outer(e, e), gtsam_to_ros_cov(T_hat, E), rtol=0, atol=1e-5)
    # and explicitly: rotation components only move rx..rz, translation only x..z
    R_hat = T_hat[:3, :3]
    if i < 3:
        np.testing.assert_allclose(e[:3], 0.0, atol=1e-9)
        np.testing.assert_allclose(e[3:], R_hat[:, i], atol=1e-5)
    else:
        np.testing.assert_allclose(e[:3], R_hat[:, i - 3], atol=1e-9)
        np.testing.assert_allclose(e[3:], 0.0, atol=1e-9)


@pytest.mark.parametrize("case", sorted(T_HATS))
def test_ros_x_only_maps_to_gtsam_translation(case):
    """Only x perturbed in the ROS message (parent-frame position) -> GTSAM translation part."""
    T_hat = T_HATS[case]
    eps = 1e-6
    T = T_hat.copy()
    T[0, 3] += eps
    xi = log_se3(inv(T_hat) @ T) / eps
    np.testing.assert_allclose(xi[:3], 0.0, atol=1e-12)
    np.testing.assert_allclose(xi[3:], T_hat[:3, :3].T @ [1.0, 0.0, 0.0], atol=1e-9)
    E = np.zeros((6, 6))
    E[0, 0] = 1.0
    np.testing.assert_allclose(ros_to_gtsam_cov(T_hat, E), np.outer(xi, xi), atol=1e-8)


@pytest.mark.parametrize("case", sorted(T_HATS))
def test_ros_rx_only_maps_to_gtsam_rotation(case):
    """Only rx perturbed (rotation about the parent x axis, same position) -> GTSAM rotation."""
    T_hat = T_HATS[case]
    eps = 1e-6
    T = make_T(rot_x(eps) @ T_hat[:3, :3], T_hat[:3, 3])
    xi = log_se3(inv(T_hat) @ T) / eps
    np.testing.assert_allclose(xi[:3], T_hat[:3, :3].T @ [1.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(xi[3:], 0.0, atol=1e-6)
    E = np.zeros((6, 6))
    E[3, 3] = 1.0
    np.testing.assert_allclose(ros_to_gtsam_cov(T_hat, E), np.outer(xi, xi), atol=1e-5)


def test_with_identity_pose_x_is_gtsam_index_3_and_rx_is_index_0():
    I4 = np.eye(4)
    E = np.zeros((6, 6))
    E[0, 0] = 1.0  # ROS x
    G = ros_to_gtsam_cov(I4, E)
    assert G[3, 3] == 1.0
    assert np.count_nonzero(G) == 1
    E = np.zeros((6, 6))
    E[3, 3] = 1.0  # ROS rx
    G = ros_to_gtsam_cov(I4, E)
    assert G[0, 0] == 1.0
    assert np.count_nonzero(G) == 1


def test_decoded_ros_tool_covariance_has_gtsam_meaning():
    """A ROS publisher says 'sigma_x = 1 cm in base, everything else tight'; we read body frame."""
    T_hat = make_T(rot_z(np.pi / 2), [0.5, 0.0, 0.3])  # camera x axis = base y axis
    C_ros = np.diag([1e-4, 1e-8, 1e-8, 1e-8, 1e-8, 1e-8])
    raw = ros_msg_of(m.CameraExtrinsic(0.0, "front", T_hat, ros_to_gtsam_cov(T_hat, C_ros)))
    np.testing.assert_allclose(np.asarray(raw.pose.covariance).reshape(6, 6), C_ros, atol=1e-18)
    out = codec.decode(
        m.CameraExtrinsic,
        codec.encode(m.CameraExtrinsic(0.0, "front", T_hat, ros_to_gtsam_cov(T_hat, C_ros))),
        camera_id="front",
    )
    # base x == -(body y) for a +90 deg yaw: the big variance is on GTSAM translation y (idx 4)
    assert np.argmax(np.diag(out.cov_bc)) == 4
    np.testing.assert_allclose(out.cov_bc[4, 4], 1e-4, rtol=1e-9)
