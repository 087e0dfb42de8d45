"""The estimator's view of the rest of the table, made into planning-scene entries (pure numpy).

The planner (:meth:`grasp_executor.planner.ScenePlanner.update_scene`) puts every other object
at its estimate with a collision margin grown from its covariance (:func:`neighbour_margin_m`)
and every unknown obstacle as a box; boxes that reach into the target's own model box are the
target's points seen off its estimate and are left out (:func:`messages.boxes.boxes_overlap`). Frames: b base,
o object; units m, rad; covariances in GTSAM order ([rotation, translation], body frame).
"""

from __future__ import annotations

import numpy as np

__all__ = ["neighbour_margin_m"]


def neighbour_margin_m(
    cov_bo: np.ndarray | None, half_diagonal_m: float, sigma_factor: float, max_m: float
) -> float:
    """The extra collision margin (m) of an object estimated with covariance ``cov_bo``:
    ``sigma_factor`` x (its position std along the least certain direction + its rotation std
    about the least certain axis x ``half_diagonal_m``, the furthest a surface point moves), at
    most ``max_m``; ``max_m`` without a covariance."""
    if cov_bo is None:
        return float(max_m)
    C = np.asarray(cov_bo, dtype=float)
    if C.shape != (6, 6) or not np.all(np.isfinite(C)):
        return float(max_m)
    s_r = float(np.sqrt(max(np.linalg.eigvalsh(0.5 * (C[:3, :3] + C[:3, :3].T))[-1], 0.0)))
    s_t = float(np.sqrt(max(np.linalg.eigvalsh(0.5 * (C[3:, 3:] + C[3:, 3:].T))[-1], 0.0)))
    return float(min(max_m, sigma_factor * (s_t + s_r * half_diagonal_m)))
