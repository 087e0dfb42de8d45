"""Covariance convention at the message boundary (stated once, tested in test_covariance.py).

Inside posegrasp (GTSAM): a 6x6 covariance of ``xi = [omega, v]`` with the right
(body-frame) perturbation ``T = T_hat @ exp_se3(xi)``.

On the wire (geometry_msgs/PoseWithCovariance): row-major 6x6 over
``[x, y, z, rx, ry, rz]`` where ``[x, y, z]`` is the position error
``t - t_hat`` and ``[rx, ry, rz]`` the rotation error ``log(R @ R_hat^T)``, both
expressed in the pose's PARENT frame (header.frame_id) — the reading ROS tools
(rviz, robot_localization) give it.

To first order ``[dtheta, dt] = blockdiag(R_hat, R_hat) @ xi``, so the conversion
is a rotation of both blocks plus the [rotation, translation] -> [translation,
rotation] reordering.
"""

from __future__ import annotations

import numpy as np

__all__ = ["gtsam_to_ros_cov", "gtsam_to_ros_dirs", "ros_to_gtsam_cov", "ros_to_gtsam_dirs"]

_PERM = np.zeros((6, 6))
_PERM[0:3, 3:6] = np.eye(3)  # ros[0:3] (position) <- gtsam translation part
_PERM[3:6, 0:3] = np.eye(3)  # ros[3:6] (rotation) <- gtsam rotation part


def _block_rot(T: np.ndarray) -> np.ndarray:
    B = np.zeros((6, 6))
    B[:3, :3] = T[:3, :3]
    B[3:, 3:] = T[:3, :3]
    return B


def gtsam_to_ros_cov(T_hat: np.ndarray, cov_gtsam: np.ndarray) -> np.ndarray:
    """Body-frame [rot, trans] covariance of T_hat -> ROS parent-frame [x..rz]."""
    M = _PERM @ _block_rot(T_hat)
    C = M @ cov_gtsam @ M.T
    return 0.5 * (C + C.T)


def ros_to_gtsam_cov(T_hat: np.ndarray, cov_ros: np.ndarray) -> np.ndarray:
    """Inverse of :func:`gtsam_to_ros_cov`."""
    M = _PERM @ _block_rot(T_hat)
    C = M.T @ cov_ros @ M
    return 0.5 * (C + C.T)


def gtsam_to_ros_dirs(T_hat: np.ndarray, dirs_gtsam: np.ndarray) -> np.ndarray:
    """Kx6 tangent directions, body [rot, trans] -> ROS parent-frame [x..rz] (same map as the
    covariance; it is orthogonal, so unit vectors stay unit)."""
    M = _PERM @ _block_rot(T_hat)
    return np.asarray(dirs_gtsam, dtype=float).reshape(-1, 6) @ M.T


def ros_to_gtsam_dirs(T_hat: np.ndarray, dirs_ros: np.ndarray) -> np.ndarray:
    """Inverse of :func:`gtsam_to_ros_dirs`."""
    M = _PERM @ _block_rot(T_hat)
    return np.asarray(dirs_ros, dtype=float).reshape(-1, 6) @ M
