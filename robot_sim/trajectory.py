"""Joint-trajectory validation and interpolation (pure numpy, no engine imports).

A trajectory is what ``trajectory_msgs/JointTrajectory`` carries: joint names, N points
of positions (rad) and their times from start (s). :func:`validate_trajectory` checks it
against the robot's limits and current state and returns a :class:`Trajectory` in the
robot's canonical joint order whose first point is at t = 0; :func:`sample_trajectory`
interpolates it linearly in time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "JointLimits",
    "Trajectory",
    "TrajectoryStatus",
    "sample_trajectory",
    "validate_trajectory",
]

MAX_POINTS = 100_000


@dataclass(frozen=True)
class JointLimits:
    """Position (rad) and velocity (rad/s) limits of the controlled joints, canonical order."""

    names: tuple[str, ...]
    lower_rad: tuple[float, ...]
    upper_rad: tuple[float, ...]
    velocity_rad_s: tuple[float, ...]

    def __post_init__(self) -> None:
        n = len(self.names)
        if not (len(self.lower_rad) == len(self.upper_rad) == len(self.velocity_rad_s) == n):
            raise ValueError("JointLimits: names and limit tuples differ in length")
        if len(set(self.names)) != n:
            raise ValueError(f"JointLimits: duplicate joint names {self.names}")


@dataclass(frozen=True)
class Trajectory:
    """A validated trajectory: ``times_s`` (M,) from 0, strictly increasing, and
    ``positions_rad`` (M, n) in the canonical joint order of the limits it was checked on."""

    times_s: np.ndarray
    positions_rad: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    @property
    def final_rad(self) -> np.ndarray:
        return self.positions_rad[-1]


@dataclass(frozen=True)
class TrajectoryStatus:
    """State of the most recent trajectory, as a controller reports it.

    ``state``: "idle" (none received yet), "executing", "succeeded" (reached the final point
    within the goal tolerance and settled), "aborted" (missed it by the goal time tolerance;
    the arm holds where it is) or "canceled" (stop() while executing). A new trajectory
    replaces the old one, whose outcome is then not reported. ``error_rad`` is the max joint
    distance to the final point when the state was decided (NaN while executing).
    """

    state: str
    trajectory_id: int
    error_rad: float


def validate_trajectory(
    joint_names: Sequence[str],
    positions: np.ndarray,
    times_from_start_s: np.ndarray,
    q_current: np.ndarray,
    limits: JointLimits,
    *,
    start_tolerance_rad: float = 0.05,
    velocity_margin: float = 1.05,
) -> Trajectory:
    """Check a trajectory and return it in canonical order, starting at t = 0.

    ``joint_names`` must be a permutation of ``limits.names`` giving the column order of
    ``positions`` (N x n, rad); ``times_from_start_s`` (N,) must be finite, strictly
    increasing and start at >= 0. If the first time is 0 the first point must be within
    ``start_tolerance_rad`` of ``q_current`` (canonical order); otherwise the current state is
    prepended at t = 0. Every point must lie within the position limits and every segment's
    implied velocity within ``velocity_margin`` x the velocity limit. Raises ValueError
    saying what was wrong.
    """
    names = tuple(str(n) for n in joint_names)
    n = len(limits.names)
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate joint names in {names}")
    if set(names) != set(limits.names):
        missing = sorted(set(limits.names) - set(names))
        unknown = sorted(set(names) - set(limits.names))
        raise ValueError(f"wrong joint names: missing {missing}, unknown {unknown}")
    pos = np.asarray(positions, dtype=np.float64)
    t = np.asarray(times_from_start_s, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != n:
        raise ValueError(f"positions must be N x {n}, got shape {pos.shape}")
    if t.ndim != 1 or t.shape[0] != pos.shape[0]:
        raise ValueError(f"times must have one entry per point: {t.shape} vs {pos.shape[0]}")
    if not 1 <= len(t) <= MAX_POINTS:
        raise ValueError(f"trajectory needs 1..{MAX_POINTS} points, got {len(t)}")
    if not np.all(np.isfinite(pos)):
        i, j = np.argwhere(~np.isfinite(pos))[0]
        raise ValueError(f"non-finite position at point {i}, joint {names[j]}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"non-finite time at point {int(np.argmax(~np.isfinite(t)))}")
    if t[0] < 0.0:
        raise ValueError(f"first time_from_start is negative: {t[0]} s")
    dt = np.diff(t)
    if np.any(dt <= 0.0):
        i = int(np.argmax(dt <= 0.0))
        raise ValueError(f"times not strictly increasing at point {i + 1}: {t[i]} -> {t[i + 1]}")

    order = [names.index(name) for name in limits.names]
    pos = pos[:, order]
    lo, hi = np.asarray(limits.lower_rad), np.asarray(limits.upper_rad)
    bad = (pos < lo) | (pos > hi)
    if np.any(bad):
        i, j = np.argwhere(bad)[0]
        raise ValueError(
            f"point {i} joint {limits.names[j]} = {pos[i, j]:.4f} rad outside limits "
            f"[{lo[j]:.4f}, {hi[j]:.4f}]"
        )

    q0 = np.asarray(q_current, dtype=np.float64).reshape(n)
    if t[0] == 0.0:
        gap = np.abs(pos[0] - q0)
        if np.any(gap > start_tolerance_rad):
            j = int(np.argmax(gap))
            raise ValueError(
                f"first point (t=0) is {gap[j]:.4f} rad from the current state at joint "
                f"{limits.names[j]} (tolerance {start_tolerance_rad} rad); start at t > 0"
            )
    else:
        pos = np.vstack([q0, pos])
        t = np.concatenate([[0.0], t])

    if len(t) > 1:
        vel = np.abs(np.diff(pos, axis=0)) / np.diff(t)[:, None]
        vmax = velocity_margin * np.asarray(limits.velocity_rad_s)
        fast = vel > vmax
        if np.any(fast):
            i, j = np.argwhere(fast)[0]
            raise ValueError(
                f"too fast: segment {i}->{i + 1} needs {vel[i, j]:.3f} rad/s at joint "
                f"{limits.names[j]} (limit {vmax[j]:.3f} rad/s incl. margin)"
            )
    pos.setflags(write=False)
    t.setflags(write=False)
    return Trajectory(times_s=t, positions_rad=pos)


def sample_trajectory(traj: Trajectory, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Linearly interpolated (positions rad, velocities rad/s) at ``t_s`` after the start.

    Before 0 the first point and after the end the last point are held (velocity 0).
    """
    times, pos = traj.times_s, traj.positions_rad
    if t_s >= times[-1]:
        return pos[-1].copy(), np.zeros(pos.shape[1])
    if t_s <= 0.0:
        return pos[0].copy(), np.zeros(pos.shape[1])
    k = int(np.searchsorted(times, t_s, side="right")) - 1
    dt = times[k + 1] - times[k]
    dq = pos[k + 1] - pos[k]
    return pos[k] + dq * ((t_s - times[k]) / dt), dq / dt
