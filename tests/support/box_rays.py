"""box_a seen by a pinhole camera through its mesh ray-cast: each pixel's ray is intersected with
the true box, its depth perturbed along the ray with seeded noise, as a depth camera does
(front-end ray tests)."""

from __future__ import annotations

import numpy as np

from messages.se3 import inv, make_T, rot_x, rot_z

__all__ = ["K", "T_CO_TRUE", "pixel_rays", "render_box_rays"]

T_CO_TRUE = make_T(rot_x(-2.2) @ rot_z(0.6), (0.02, -0.01, 0.7))
K = np.array([[290.0, 0.0, 159.5], [0.0, 290.0, 119.5], [0.0, 0.0, 1.0]])


def pixel_rays(shape=(240, 320)) -> np.ndarray:
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]]
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], axis=-1).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def render_box_rays(target, T_co, sigma_z=0.0015, seed=0, ghosts=0):
    """(camera-frame points of the pixels whose ray hits the box, depth noise sigma_z along the
    ray; plus ``ghosts`` points on rays that just miss it at the depth of a neighbour)."""
    rng = np.random.default_rng(seed)
    d_c = pixel_rays()
    T_oc = inv(T_co)
    t_hit, _ = target.raycaster.cast(T_oc[:3, 3], d_c @ T_oc[:3, :3].T)
    hit = np.isfinite(t_hit)
    p = d_c[hit] * t_hit[hit, None]
    z = p[:, 2] + rng.normal(0.0, sigma_z, hit.sum())
    pts = p * (z / p[:, 2])[:, None]
    if ghosts:
        # rays next to the silhouette that miss the box, given the depth of the nearest hit
        h, w = 240, 320
        mask = hit.reshape(h, w)
        ring = np.zeros_like(mask)
        ring[1:, :] |= mask[:-1, :]
        ring[:-1, :] |= mask[1:, :]
        ring[:, 1:] |= mask[:, :-1]
        ring[:, :-1] |= mask[:, 1:]
        ring &= ~mask
        idx = rng.choice(np.flatnonzero(ring.ravel()), size=ghosts, replace=False)
        z_near = np.median(pts[:, 2])
        g = d_c[idx] / d_c[idx, 2:3] * z_near
        pts = np.vstack([pts, g])
    return pts
