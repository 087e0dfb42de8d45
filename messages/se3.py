"""SE(3) helpers shared by every node (pure numpy, no I/O).

Conventions (DESIGN.md, stated once here and tested in tests/unit/test_se3.py):

* ``T_ab`` is a 4x4 float64 homogeneous transform mapping coordinates in frame b
  to frame a: ``x_a = T_ab @ x_b``.
* Tangent vectors follow GTSAM's Pose3: ``xi = [omega (rad), v (m)]`` — rotation
  first — with a right (body-frame) perturbation ``T = T_hat @ exp_se3(xi)``.
* ``adjoint(T)`` is the 6x6 matrix with ``T @ exp(xi) @ inv(T) = exp(adjoint(T) @ xi)``
  in that same [rotation, translation] order.
* Quaternions are ``[x, y, z, w]`` (ROS order), unit norm.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "look_at",
    "spin_angle",
    "point_to_plane_jacobian",
    "spin_towards",
    "adjoint",
    "exp_se3",
    "exp_so3",
    "hat",
    "inv",
    "log_se3",
    "log_so3",
    "make_T",
    "quat_to_R",
    "R_to_quat",
    "rot_x",
    "rot_y",
    "rot_z",
    "rotation_angle_rad",
    "pose_error",
    "nearest_symmetric",
]


def hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix with ``hat(w) @ u == cross(w, u)``."""
    x, y, z = np.asarray(w, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def make_T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """Build a 4x4 transform from a rotation matrix and a translation (m)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (exact, no general matrix inverse)."""
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _vee_asym(R: np.ndarray) -> np.ndarray:
    """``vee(R - R^T)`` = ``2 sin(th) n`` for a rotation by ``th`` about unit axis ``n``."""
    return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def _angle_cos_sin(R: np.ndarray) -> tuple[float, float, float]:
    """(angle th in [0, pi], cos th, sin th) of a rotation matrix, accurate at 0 and pi."""
    c = (float(np.trace(R)) - 1.0) / 2.0
    s = float(np.linalg.norm(_vee_asym(R))) / 2.0
    return float(np.arctan2(s, c)), c, s


_TAYLOR_TH = 1e-4  # below this angle (rad) the Rodrigues coefficients use their series


def _rodrigues_ab(th: float) -> tuple[float, float]:
    """``(1 - cos th) / th^2`` and ``(th - sin th) / th^3``, without cancellation."""
    if th < _TAYLOR_TH:
        t2 = th * th
        return 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0
    return 2.0 * np.sin(0.5 * th) ** 2 / th**2, (th - np.sin(th)) / th**3


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation matrix of the rotation vector ``w`` (rad)."""
    w = np.asarray(w, dtype=float)
    th = float(np.linalg.norm(w))
    W = hat(w)
    sinc = 1.0 - th * th / 6.0 if th < _TAYLOR_TH else np.sin(th) / th
    a, _ = _rodrigues_ab(th)
    return np.eye(3) + sinc * W + a * W @ W


_NEAR_PI = 1e-3  # within this of pi (rad) log_so3 takes the axis from the symmetric part


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector (rad, norm in [0, pi]) of a rotation matrix; accurate near 0 and pi."""
    R = np.asarray(R, dtype=float)
    v = _vee_asym(R)
    th, c, s = _angle_cos_sin(R)
    if th < _TAYLOR_TH:
        # th / (2 sin th) = (1 + th^2 / 6 + ...) / 2
        return 0.5 * (1.0 + th * th / 6.0) * v
    if np.pi - th < _NEAR_PI:
        # (R + R^T)/2 - cos(th) I = (1 - cos th) n n^T: the axis up to sign, free of the
        # antisymmetric part; the sign comes from v = 2 sin(th) n (arbitrary at exactly pi).
        B = 0.5 * (R + R.T) - c * np.eye(3)
        k = int(np.argmax(np.diag(B)))
        n = B[:, k] / np.linalg.norm(B[:, k])
        if np.dot(n, v) < 0:
            n = -n
        return th * n
    return th / (2.0 * s) * v


def _left_jacobian_so3(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    W = hat(w)
    a, b = _rodrigues_ab(th)
    return np.eye(3) + a * W + b * W @ W


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """Exponential map of ``xi = [omega, v]`` (GTSAM Pose3.Expmap order)."""
    xi = np.asarray(xi, dtype=float).reshape(6)
    w, v = xi[:3], xi[3:]
    return make_T(exp_so3(w), _left_jacobian_so3(w) @ v)


def log_se3(T: np.ndarray) -> np.ndarray:
    """Logarithm map, inverse of :func:`exp_se3`; returns ``[omega, v]``."""
    w = log_so3(T[:3, :3])
    V = _left_jacobian_so3(w)
    return np.concatenate([w, np.linalg.solve(V, T[:3, 3])])


def adjoint(T: np.ndarray) -> np.ndarray:
    """6x6 adjoint of T in [rotation, translation] order."""
    R, t = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[3:, 3:] = R
    A[3:, :3] = hat(t) @ R
    return A


def quat_to_R(q_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``[x, y, z, w]``."""
    x, y, z, w = np.asarray(q_xyzw, dtype=float) / np.linalg.norm(q_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[x, y, z, w]`` (w >= 0) of a rotation matrix."""
    m = np.asarray(R, dtype=float)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rotation_angle_rad(R: np.ndarray) -> float:
    """Angle (rad) of a rotation matrix, in [0, pi] (atan2 form: accurate at 0 and pi)."""
    return _angle_cos_sin(np.asarray(R, dtype=float))[0]


def nearest_symmetric(
    R: np.ndarray, transforms=(), axis: np.ndarray | None = None, R_ref: np.ndarray | None = None
) -> np.ndarray:
    """The object-frame transform G (4x4) of a symmetric object's pose ``R`` (3x3 or 4x4) nearest
    ``R_ref`` in rotation: G among the identity and the discrete ``transforms`` (4x4, frame o),
    each followed, if the object also has a continuous ``axis`` (frame o), by the spin about it
    that brings ``R @ S`` nearest ``R_ref`` (:func:`spin_angle`); the largest
    ``tr(R_ref^T R G)`` wins (the first of equals). The one rule of the back end's fusion, the
    evaluation against truth and the benchmarks."""
    R = np.asarray(R, dtype=float)[:3, :3]
    R_ref = np.asarray(R_ref, dtype=float)[:3, :3]
    a = None
    if axis is not None:
        a = np.asarray(axis, dtype=float)
        a = a / np.linalg.norm(a)
    best, best_G = -np.inf, np.eye(4)
    for S in (np.eye(4), *transforms):
        G = np.asarray(S, dtype=float)
        if a is not None:
            M = R_ref.T @ R @ G[:3, :3]
            G = G @ make_T(exp_so3(spin_angle(M, a) * a))
        score = float(np.sum(R_ref * (R @ G[:3, :3])))
        if score > best:
            best, best_G = score, G
    return best_G


def pose_error(
    T_a: np.ndarray,
    T_b: np.ndarray,
    symmetries: list[np.ndarray] | None = None,
    axis: np.ndarray | None = None,
) -> tuple[float, float]:
    """(translation error m, rotation error rad) between two poses of an object.

    ``symmetries`` are object-frame transforms S with ``T @ S`` indistinguishable
    from ``T``; the smallest error over them is returned (identity always included). With a
    continuous symmetry ``axis`` (frame o) each is also turned about it to the spin nearest
    ``T_a`` (:func:`nearest_symmetric`).
    """
    cands = [np.eye(4)] + list(symmetries or [])
    if axis is not None:
        a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
        cands = [S @ make_T(exp_so3(spin_towards(T_b @ S, a, T_a) * a)) for S in cands]
    best = (np.inf, np.inf)
    for S in cands:
        T_bs = T_b @ S
        e_t = float(np.linalg.norm(T_bs[:3, 3] - T_a[:3, 3]))
        e_r = rotation_angle_rad(T_a[:3, :3].T @ T_bs[:3, :3])
        if (e_r, e_t) < (best[1], best[0]):
            best = (e_t, e_r)
    return best


def spin_angle(M: np.ndarray, axis: np.ndarray) -> float:
    """Angle phi (rad) maximising ``tr(M exp_so3(phi * a))`` for a 3x3 ``M`` and unit ``a``.

    ``tr(M exp(phi a)) = A cos(phi) + B sin(phi) + a^T M a`` with ``A = tr(M) - a^T M a`` and
    ``B = tr(M hat(a))``: maximal at ``phi = atan2(B, A)``.
    """
    a = np.asarray(axis, dtype=float)
    M = np.asarray(M, dtype=float)
    return float(np.arctan2(np.trace(M @ hat(a)), np.trace(M) - a @ M @ a))


def spin_towards(R: np.ndarray, axis: np.ndarray, R_ref: np.ndarray) -> float:
    """Angle phi (rad) about the unit ``axis`` (in the frame R rotates from) such that
    ``R @ exp_so3(phi * axis)`` is nearest ``R_ref`` in rotation angle (closed form:
    :func:`spin_angle` of ``R_ref^T R``)."""
    a = np.asarray(axis, dtype=float)
    M = np.asarray(R_ref, dtype=float)[:3, :3].T @ np.asarray(R, dtype=float)[:3, :3]
    return spin_angle(M, a / np.linalg.norm(a))


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_bc (4x4) of a camera optical frame (x right, y down, z forward) at ``eye`` looking at
    ``target``, image rows downwards with respect to ``up`` (both in frame b, m)."""
    eye, target = np.asarray(eye, dtype=float), np.asarray(target, dtype=float)
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    x = x / np.linalg.norm(x)
    return make_T(np.column_stack([x, np.cross(z, x), z]), eye)


def point_to_plane_jacobian(x_o: np.ndarray, n_o: np.ndarray) -> np.ndarray:
    """Mx6 Jacobian of point-to-plane residuals ``n_i . (x_i - q_i)`` w.r.t. ``xi`` in
    ``T_co = T_co_hat @ exp_se3(xi)`` (object body frame, GTSAM order [rotation, translation]).

    With ``x_i = T_oc_hat p_i`` (a scene point in the object frame) ``T_oc`` becomes
    ``exp(-xi) T_oc_hat``, so ``x_i -> x_i - omega x x_i - v`` and ``J_i = [(n_i x x_i)^T, -n_i^T]``.
    """
    n, x = np.asarray(n_o, dtype=float), np.asarray(x_o, dtype=float)
    J = np.empty((len(n), 6))
    J[:, 0] = n[:, 1] * x[:, 2] - n[:, 2] * x[:, 1]  # n x x, written out (np.cross is slower here)
    J[:, 1] = n[:, 2] * x[:, 0] - n[:, 0] * x[:, 2]
    J[:, 2] = n[:, 0] * x[:, 1] - n[:, 1] * x[:, 0]
    np.negative(n, out=J[:, 3:])
    return J
