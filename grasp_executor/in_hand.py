"""Where the held object lies in the hand, seen by the cameras, against the grasp (pure numpy).

A grasp can slip while the object is carried: a thin part pinched off its centre of mass turns
about the pads, an object slides along the fingers. Set down as planned (the hand at
``T_bo_place @ T_og``) it then lands off the place pose, or is pushed into the table on the way
down and tips over when let go (held-out rnd_875 at 509c6fa: 15 mm of slip between the lift and
the pre-place, 25-48 mm off after the release). Seen at the pre-place, the held object gives the
grasp it really is, ``T_og_seen = inv(T_bo_seen) @ T_bg``, and the descent is planned from it.

:func:`in_hand_offset` judges the sighting: "within_noise" when the object lies where the grasp
puts it within 3 standard deviations of the sighting (a correction would only add its noise);
"distrusted" when it lies further off than a slip that still holds (``max_t_m`` /
``max_r_rad``): a registration gone wrong, not a grasp, so the plan stays; else "slipped".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from messages.se3 import inv, nearest_symmetric, rotation_angle_rad

__all__ = ["InHandOffset", "in_hand_offset", "SIGNIFICANCE"]

SIGNIFICANCE = 3.0  # standard deviations of the sighting an offset must exceed to be corrected


@dataclass(frozen=True)
class InHandOffset:
    """The held object's seen pose in the hand against the planned grasp."""

    T_og_seen: np.ndarray  # the grasp as seen: inv(T_bo_seen) @ T_bg
    offset_m: float  # distance between the seen and the planned object origin
    angle_rad: float  # rotation between them
    std_t_m: float  # the sighting's largest translation std
    std_r_rad: float  # ... and rotation std
    verdict: str  # "slipped", "within_noise" or "distrusted"

    def report(self) -> dict:
        return {
            "offset_mm": round(1e3 * self.offset_m, 1),
            "offset_deg": round(math.degrees(self.angle_rad), 2),
            "std_t_mm": round(1e3 * self.std_t_m, 2),
            "verdict": self.verdict,
        }


def in_hand_offset(
    T_og_planned: np.ndarray,
    T_bg: np.ndarray,
    T_bo_seen: np.ndarray,
    cov_bo: np.ndarray,
    max_t_m: float,
    max_r_rad: float,
    symmetries: tuple[np.ndarray, ...] = (),
    axis: np.ndarray | None = None,
) -> InHandOffset:
    """The sighting ``T_bo_seen`` (covariance ``cov_bo``, 6x6 rotation first, frame o) of the
    object held at ``T_og_planned`` by the hand at ``T_bg`` (see the module docstring). For a
    symmetric object (its discrete ``symmetries``, 4x4 in frame o, and continuous ``axis``) the
    sighting is first taken to its equivalent pose nearest the grasp's: a turn that maps the
    object onto itself is no slip (and a sighting 180 deg off a symmetric one no misregistration)."""
    T_og_planned, T_bg, T_bo_seen = (np.asarray(a, dtype=float) for a in (T_og_planned, T_bg, T_bo_seen))
    cov = np.asarray(cov_bo, dtype=float)
    if cov.shape != (6, 6) or not np.all(np.isfinite(cov)):
        raise ValueError(f"cov_bo must be a finite 6x6 array, got shape {cov.shape}")
    if symmetries or axis is not None:
        T_bo_seen = T_bo_seen @ nearest_symmetric(T_bo_seen, symmetries, axis, T_bg @ inv(T_og_planned))
    T_og_seen = inv(T_bo_seen) @ T_bg
    T_go_plan, T_go_seen = inv(T_og_planned), inv(T_og_seen)
    offset = float(np.linalg.norm(T_go_seen[:3, 3] - T_go_plan[:3, 3]))
    angle = rotation_angle_rad(T_go_plan[:3, :3].T @ T_go_seen[:3, :3])
    std_r = math.sqrt(max(0.0, float(np.linalg.eigvalsh(cov[:3, :3])[-1])))
    std_t = math.sqrt(max(0.0, float(np.linalg.eigvalsh(cov[3:, 3:])[-1])))
    if offset > max_t_m or angle > max_r_rad:
        verdict = "distrusted"
    elif offset <= SIGNIFICANCE * std_t and angle <= SIGNIFICANCE * std_r:
        verdict = "within_noise"
    else:
        verdict = "slipped"
    return InHandOffset(T_og_seen, offset, angle, std_t, std_r, verdict)
