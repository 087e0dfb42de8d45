"""How well one depth frame would tell an object's near-symmetric hypotheses apart (pure numpy).

For a camera pose ``T_bc`` and two poses of the object (the estimate and one of its hypotheses,
frame b), each pose's model surface samples that the camera would measure
(:meth:`grasp_executor.view_planning.ViewPlanner.visible_points_c`, self-occlusion by a coarse
z-buffer) are
projected into image cells of about two sample spacings; per cell the nearest depth is the
pose's predicted depth there. Where both poses cover a cell, r = |z_a - z_b| / sigma_z (the
camera's depth std at that depth); where only one does, the other predicts background: r is
beyond the truncation. The expected log-likelihood ratio of the frame when one pose is true is

    sum over cells of  min(r, c)^2 / 2 * cell pixels / pixels_per_sample

in the units of the front end's pose score (:mod:`messages.near_symmetry` SCORE_*: truncated at
``c`` sigma, ``pixels_per_sample`` pixels per independent measurement), so it compares with that
score's noise margin (~3 nats): a view predicted far beyond it separates the hypotheses.
"""

from __future__ import annotations

import math

import numpy as np

from messages.near_symmetry import SCORE_PIXELS_PER_SAMPLE, SCORE_SIGMA_FLOOR_M, SCORE_TRUNCATION_SIGMA

__all__ = ["predicted_depth_cells", "separation_nats"]


def predicted_depth_cells(x_c: np.ndarray, cam, cell_px: float) -> dict[int, float]:
    """{cell index: nearest depth (m)} of the visible samples ``x_c`` (Nx3, camera frame)."""
    if not len(x_c):
        return {}
    z = x_c[:, 2]
    u = cam.K[0, 0] * x_c[:, 0] / z + cam.K[0, 2]
    v = cam.K[1, 1] * x_c[:, 1] / z + cam.K[1, 2]
    cols = int(cam.width_px / cell_px) + 2
    key = (v / cell_px).astype(np.int64) * cols + (u / cell_px).astype(np.int64)
    uniq, inv_idx = np.unique(key, return_inverse=True)
    zmin = np.full(len(uniq), np.inf)
    np.minimum.at(zmin, inv_idx, z)
    return dict(zip(uniq.tolist(), zmin.tolist(), strict=True))


def separation_nats(x_a_c: np.ndarray, x_b_c: np.ndarray, area_per_sample_m2: float, cam) -> float:
    """Expected log-likelihood ratio (nats, module docstring) of one frame between the object at
    two poses, from the model samples the camera measures at each (``x_a_c``, ``x_b_c``: Nx3,
    camera frame, m; ``area_per_sample_m2`` the area each sample stands for; ``cam`` a
    :class:`~grasp_executor.view_planning.ViewCamera`); 0 when it sees neither."""
    z_ref = float(np.median(np.concatenate([x_a_c[:, 2], x_b_c[:, 2]]))) if len(x_a_c) + len(x_b_c) else 1.0
    cell = max(2.0, 2.0 * float(cam.K[0, 0]) * math.sqrt(area_per_sample_m2) / max(z_ref, 1e-3))
    za = predicted_depth_cells(x_a_c, cam, cell)
    zb = predicted_depth_cells(x_b_c, cam, cell)
    keys = sorted(set(za) | set(zb))
    if not keys:
        return 0.0
    A = np.array([za.get(k, np.inf) for k in keys])
    B = np.array([zb.get(k, np.inf) for k in keys])
    sigma = np.maximum(cam.sigma_z_m(np.minimum(A, B)), SCORE_SIGMA_FLOOR_M)
    with np.errstate(invalid="ignore"):
        r = np.where(np.isfinite(A) & np.isfinite(B), np.abs(A - B) / sigma, np.inf)
    ll = 0.5 * np.minimum(r, SCORE_TRUNCATION_SIGMA) ** 2
    return float(ll.sum() * cell * cell / SCORE_PIXELS_PER_SAMPLE)
