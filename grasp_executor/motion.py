"""Joint trajectories: time parameterisation, straight-line TCP paths, joint-path checks.

Pure numpy; kinematics and collisions go through :class:`PlanningScene`. Units: rad, m, s.
"""

from __future__ import annotations

import math

import numpy as np

from grasp_executor.planning_scene import PlanningScene
from messages.se3 import exp_so3, inv, log_so3, make_T, rotation_angle_rad

__all__ = [
    "cartesian_path",
    "interpolate_pose",
    "merge_straight",
    "joint_path_collision_free",
    "time_parameterize",
    "trapezoid_duration_s",
]


def trapezoid_duration_s(v_max: float, a_max: float) -> float:
    """Time (s) of a rest-to-rest trapezoidal profile over unit distance, limits v_max, a_max."""
    if v_max * v_max / a_max >= 1.0:  # triangular: peak speed sqrt(a) below v_max
        return 2.0 / math.sqrt(a_max)
    return 1.0 / v_max + v_max / a_max


def _trapezoid_s(t: np.ndarray, v_max: float, a_max: float, T: float) -> np.ndarray:
    """Path parameter s(t) in [0, 1] of the unit rest-to-rest trapezoid of duration T."""
    t_a = min(v_max / a_max, T / 2.0)
    v = a_max * t_a  # cruise (or peak) speed
    s = np.empty_like(t)
    acc, dec = t < t_a, t > T - t_a
    cru = ~(acc | dec)
    s[acc] = 0.5 * a_max * t[acc] ** 2
    s[cru] = 0.5 * a_max * t_a**2 + v * (t[cru] - t_a)
    s[dec] = 1.0 - 0.5 * a_max * (T - t[dec]) ** 2
    return np.clip(s, 0.0, 1.0)


def time_parameterize(
    waypoints_q: np.ndarray, vmax: np.ndarray, amax: np.ndarray, rate_hz: float = 100.0
) -> tuple[np.ndarray, np.ndarray]:
    """Time-parameterise a piecewise-linear joint path, stopping at every waypoint.

    Each segment ``w_i -> w_{i+1}`` (delta d) follows ``w_i + d s(t)`` with s a rest-to-rest
    trapezoid whose limits ``V = min_j vmax_j/|d_j|``, ``A = min_j amax_j/|d_j|`` make every
    joint respect its own velocity (rad/s) and acceleration (rad/s^2) limits while all joints
    start and stop together (the time-optimal synchronised straight-line motion). Each segment
    is sampled uniformly at no more than ``1/rate_hz`` s and ends exactly on its waypoint.

    Returns ``(positions (M,7) rad, times_s (M,))`` with ``times_s[0] = 0`` and
    ``positions[0] = waypoints_q[0]``; repeated waypoints are skipped.
    """
    W = np.asarray(waypoints_q, dtype=float)
    vmax = np.asarray(vmax, dtype=float).reshape(-1)
    amax = np.asarray(amax, dtype=float).reshape(-1)
    if W.ndim != 2 or W.shape[0] < 1 or not np.all(np.isfinite(W)):
        raise ValueError(f"waypoints_q must be a finite (N, n) array, got shape {W.shape}")
    n = W.shape[1]
    if vmax.shape != (n,) or amax.shape != (n,):
        raise ValueError(f"vmax and amax must have shape ({n},)")
    if not (np.all(vmax > 0) and np.all(amax > 0)):
        raise ValueError("vmax and amax must be > 0")
    if rate_hz <= 0:
        raise ValueError("rate_hz must be > 0")
    pos, times = [W[0]], [0.0]
    t0 = 0.0
    for a, b in zip(W[:-1], W[1:], strict=True):
        d = b - a
        ad = np.abs(d)
        if np.max(ad) < 1e-12:
            continue
        moving = ad > 1e-12
        V = float(np.min(vmax[moving] / ad[moving]))
        A = float(np.min(amax[moving] / ad[moving]))
        T = trapezoid_duration_s(V, A)
        m = max(1, math.ceil(T * rate_hz - 1e-9))
        t = np.arange(1, m + 1) * (T / m)
        s = _trapezoid_s(t, V, A, T)
        s[-1] = 1.0
        seg = a[None, :] + s[:, None] * d[None, :]
        seg[-1] = b
        pos.extend(seg)
        times.extend(t0 + t)
        t0 += T
    return np.asarray(pos), np.asarray(times)


def interpolate_pose(T_a: np.ndarray, T_b: np.ndarray, s: float) -> np.ndarray:
    """Pose at fraction ``s`` of the way: linear translation, geodesic (slerp) rotation."""
    R = T_a[:3, :3] @ exp_so3(s * log_so3(T_a[:3, :3].T @ T_b[:3, :3]))
    return make_T(R, (1.0 - s) * T_a[:3, 3] + s * T_b[:3, 3])


def cartesian_path(
    scene: PlanningScene,
    T_start: np.ndarray,
    T_goal: np.ndarray,
    q_start: np.ndarray,
    step_m: float = 0.01,
    *,
    step_rad: float = math.radians(5.0),
    max_joint_step_rad: float = 0.2,
    finger_width_m: float | None = None,
    ignore_object: str | None = None,
    ik_seeds: int = 2,
    merge_tol_m: float = 0.0,
    merge_tol_rad: float = math.radians(0.5),
) -> np.ndarray | None:
    """Joint waypoints (N+1, 7) moving the TCP on the straight line ``T_start -> T_goal``.

    The segment is cut into N steps of at most ``step_m`` (m) and ``step_rad`` (rad); each
    step is solved by ``scene.ik`` seeded with the previous solution (trying at most
    ``ik_seeds`` seeds, so staying on its branch; verified by FK to the IK tolerances).
    None if a step has no IK solution, jumps by more than ``max_joint_step_rad`` in any
    joint (an IK branch change, which would leave the line between waypoints), or -- when
    ``finger_width_m`` is given -- is in collision (finger contacts on ``ignore_object``
    allowed). Row 0 is ``q_start``, which must realise
    ``T_start`` within 1 mm / 1 deg (ValueError otherwise).

    ``merge_tol_m`` > 0 then drops the waypoints the joint-space straight line between their
    neighbours can skip (:func:`merge_straight`): the trajectory, which stops at every
    waypoint, then stops only where the line needs it.
    """
    T_start, T_goal = np.asarray(T_start, float), np.asarray(T_goal, float)
    q_prev = np.asarray(q_start, dtype=float).reshape(7)
    if step_m <= 0 or step_rad <= 0:
        raise ValueError("step_m and step_rad must be > 0")
    e_t, e_r = scene.pose_error(T_start, q_prev)
    if e_t > 1e-3 or e_r > math.radians(1.0):
        raise ValueError(f"q_start is {e_t * 1e3:.2f} mm / {math.degrees(e_r):.2f} deg off T_start")
    dist = float(np.linalg.norm(T_goal[:3, 3] - T_start[:3, 3]))
    ang = rotation_angle_rad(inv(T_start)[:3, :3] @ T_goal[:3, :3])
    n = max(1, math.ceil(max(dist / step_m, ang / step_rad) - 1e-9))
    path = [q_prev]
    if finger_width_m is not None and scene.in_collision(q_prev, finger_width_m, ignore_object):
        return None
    for k in range(1, n + 1):
        q = scene.ik(interpolate_pose(T_start, T_goal, k / n), q_prev, max_seeds=ik_seeds)
        if q is None or np.max(np.abs(q - q_prev)) > max_joint_step_rad:
            return None
        if finger_width_m is not None and scene.in_collision(q, finger_width_m, ignore_object):
            return None
        path.append(q)
        q_prev = q
    path = np.asarray(path)
    if merge_tol_m > 0:
        path = merge_straight(
            scene, path, T_start, T_goal, merge_tol_m, merge_tol_rad, finger_width_m, ignore_object
        )
    return path


def merge_straight(
    scene: PlanningScene,
    path_q: np.ndarray,
    T_start: np.ndarray,
    T_goal: np.ndarray,
    tol_m: float,
    tol_rad: float,
    finger_width_m: float | None = None,
    ignore_object: str | None = None,
) -> np.ndarray:
    """The waypoints of a :func:`cartesian_path` result that the motion needs.

    Waypoint k of the N+1 realises ``interpolate_pose(T_start, T_goal, k / N)``. Greedily from
    the first, the farthest waypoint j is kept such that the joint-space segment to it stays
    within ``tol_m`` / ``tol_rad`` of the line at every skipped waypoint's place and halfway
    between them (FK of the interpolated configuration against the interpolated pose), and --
    with ``finger_width_m`` -- is collision-free there. The first and last rows are kept.
    """
    P = np.asarray(path_q, dtype=float)
    n = len(P) - 1
    if n < 2:
        return P

    def fits(i: int, j: int) -> bool:
        for k2 in range(2 * i + 1, 2 * j):  # half-waypoint steps strictly inside (i, j)
            u = 0.5 * k2
            q = P[i] + (u - i) / (j - i) * (P[j] - P[i])
            e_t, e_r = scene.pose_error(interpolate_pose(T_start, T_goal, u / n), q)
            if e_t > tol_m or e_r > tol_rad:
                return False
            if finger_width_m is not None and scene.in_collision(q, finger_width_m, ignore_object):
                return False
        return True

    keep, i = [0], 0
    while i < n:
        j = n
        while j > i + 1 and not fits(i, j):
            j -= 1
        keep.append(j)
        i = j
    return P[keep]


def joint_path_collision_free(
    scene: PlanningScene,
    q_a: np.ndarray,
    q_b: np.ndarray,
    resolution_rad: float,
    finger_width_m: float | None = None,
    ignore_object: str | None = None,
) -> bool:
    """True if the straight joint-space segment ``q_a -> q_b`` is collision-free.

    Checked at both ends and at ``ceil(max|q_b - q_a| / resolution_rad)`` evenly spaced
    configurations, all within joint limits. ``finger_width_m`` defaults to the open width.
    """
    q_a, q_b = np.asarray(q_a, float).reshape(7), np.asarray(q_b, float).reshape(7)
    if resolution_rad <= 0:
        raise ValueError("resolution_rad must be > 0")
    w = scene.cfg.gripper_open_width_m if finger_width_m is None else finger_width_m
    n = max(1, math.ceil(float(np.max(np.abs(q_b - q_a))) / resolution_rad - 1e-9))
    for s in np.linspace(0.0, 1.0, n + 1):
        q = q_a + s * (q_b - q_a)
        if not scene.within_limits(q, tol_rad=1e-9) or scene.in_collision(q, w, ignore_object):
            return False
    return True
