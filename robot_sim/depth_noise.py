"""Seeded depth-sensor noise model for Kinect / RealSense-class structured-light and stereo cameras.

Pure numpy, no engine imports. The model's parameters and its standard deviations
(:class:`messages.camera_model.DepthNoiseConfig`, ``depth_sigma_total_m``) are shared with the
processes that predict what a camera will measure; this module draws the noise. Applied to an
ideal z-depth image (camera optical frame ``c``, metres, float, NaN = no return) with the
per-pixel incidence cosine ``|n . r|`` between the surface normal and the viewing ray. Stages, in order (each
one can be switched off):

1. **Lateral edge noise** (Nguyen et al. 2012, sigma_L ~ 0.8 px): near a depth discontinuity each
   pixel samples the ideal image at a pixel offset ``rint(N(0, sigma_L^2))`` per axis (clipped to
   ``ceil(3 sigma_L)``) and takes that depth *only if it lies across a discontinuity*, so edges
   jitter while smooth surfaces (however slanted) are untouched. Edges with no-return pixels
   jitter both ways (a pixel may lose or gain a return).
2. **Axial noise**: ``z + N(0, sigma_z^2)`` with ``sigma_z = s0 + k (z - z0)^2`` m (Nguyen:
   0.0012 + 0.0019 (z - 0.4)^2), plus optionally Nguyen's angle term
   ``c / sqrt(z) * theta^2 / (pi/2 - theta)^2`` (theta = incidence angle, clamped).
3. **Quantisation**: ``"disparity"`` rounds the disparity ``d = f b / z`` (px, f = K[0, 0]) to
   multiples of ``disparity_subpixel_px``, so the depth step grows as ``z^2 / (f b) * subpixel``;
   ``"step"`` rounds z to multiples of ``quant_step_m``; ``"none"`` keeps it.
4. **Dropouts** (NaN): grazing incidence with a probability ramping linearly in angle from 0 at
   ``grazing_start_deg`` to 1 at ``grazing_full_deg``; independent missing returns with
   probability ``missing_prob``; speckle clusters (discs of ``speckle_radius_px`` around centres
   drawn with probability ``speckle_center_prob`` per pixel); measured depth outside
   ``[min_range_m, max_range_m]`` or <= 0.

All randomness comes from the ``numpy.random.Generator`` passed in (Gaussian draws: Box-Muller on
its float32 uniforms). The image is processed in float32, the output type: ~5 ms at 640 x 480 here.
"""

from __future__ import annotations

import math

import numpy as np

from messages.camera_model import DepthNoiseConfig, axial_sigma_clamped_m
from messages.validate import require as _check

__all__ = ["apply_depth_noise"]


def _theta_from_cos(cos_inc: np.ndarray, cfg: DepthNoiseConfig) -> np.ndarray:
    """Incidence angle (rad) from |cos|, clamped to [0, angle_term_max_deg]; NaN cos -> 0."""
    c = np.fmin(cos_inc, 1.0)  # fmin maps NaN to 1.0
    np.maximum(c, np.cos(np.deg2rad(cfg.angle_term_max_deg)), out=c)
    return np.arccos(c, out=c)


def _standard_normal(n: int, rng: np.random.Generator) -> np.ndarray:
    """n i.i.d. N(0, 1) samples (float32) by the Box-Muller transform of float32 uniforms.

    Exact in distribution up to the float32 grid (|x| <= 5.77: the uniforms are multiples of
    2^-24); ~2.5x faster here than ``rng.standard_normal(n, dtype=np.float32)`` (ziggurat).
    """
    m = (n + 1) // 2
    u = rng.random(2 * m, dtype=np.float32)
    r, a = u[:m], u[m:]
    np.subtract(np.float32(1.0), r, out=r)  # (0, 1]
    np.log(r, out=r)
    r *= np.float32(-2.0)
    np.sqrt(r, out=r)
    a *= np.float32(2.0 * np.pi)
    out = np.empty(2 * m, dtype=np.float32)
    np.cos(a, out=out[:m])
    np.sin(a, out=out[m:])
    out[:m] *= r
    out[m:] *= r
    return out[:n]


def _inverse_depth(z: np.ndarray) -> np.ndarray:
    """1 / z (float32, 1/m) with 0 for no return (NaN, inf, z < 0).

    z = 0 (or below 1 / FLT_MAX) gives +inf, which :func:`_jump` treats exactly like 0: both
    differ from every return by more than any ratio, and such pixels end as no return anyway.
    """
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        q = np.reciprocal(z, dtype=np.float32)
    return np.fmax(q, np.float32(0.0), out=q)  # fmax maps NaN to 0


def _jump(qa: np.ndarray, qb: np.ndarray, cqa: np.ndarray, cqb: np.ndarray) -> np.ndarray:
    """Depth discontinuity between inverse depths qa, qb (cq = (1 + rel) q precomputed).

    ``max(a, b) > (1 + rel) min(a, b)`` in depth is the same test in inverse depth, and a return
    next to a no-return (q = 0) always counts as a discontinuity.
    """
    j = np.greater(qa, cqb)
    j |= np.greater(qb, cqa)
    return j


def _dilate_square(mask: np.ndarray, k: int) -> np.ndarray:
    """Binary dilation by a (2k+1) x (2k+1) square (separable)."""
    out = mask.copy()
    for s in range(1, k + 1):
        out[s:] |= mask[:-s]
        out[:-s] |= mask[s:]
    rows = out.copy()
    for s in range(1, k + 1):
        out[:, s:] |= rows[:, :-s]
        out[:, :-s] |= rows[:, s:]
    return out


def _lateral_max_sigma_px(cfg: DepthNoiseConfig) -> float:
    sigma = cfg.lateral_sigma_px
    if cfg.angle_terms_enabled:
        t = np.deg2rad(cfg.angle_term_max_deg)
        sigma += cfg.lateral_angle_coeff_px * t / (0.5 * np.pi - t)
    return float(sigma)


def _lateral_edge_noise(
    z: np.ndarray, cos_inc: np.ndarray | None, cfg: DepthNoiseConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray | None]:
    """Edge-position jitter (stage 1), in place on the (private, C-contiguous) z and cos arrays."""
    h, w = z.shape
    q = _inverse_depth(z)
    cq = q * np.float32(1.0 + cfg.edge_jump_rel)
    radius = max(1, math.ceil(3.0 * _lateral_max_sigma_px(cfg)))
    jump_h = _jump(q[:, :-1], q[:, 1:], cq[:, :-1], cq[:, 1:])
    jump_v = _jump(q[:-1, :], q[1:, :], cq[:-1, :], cq[1:, :])
    edge = np.zeros(z.shape, dtype=bool)
    edge[:, :-1] = jump_h
    edge[:, 1:] |= jump_h
    edge[:-1, :] |= jump_v
    edge[1:, :] |= jump_v
    # A pixel d pixels from a jump can cross it with an offset >= d; offsets are clipped to radius.
    band = np.flatnonzero(_dilate_square(edge, radius - 1))
    if band.size == 0:
        return z, cos_inc
    vs, us = np.divmod(band, w)
    sigma = cfg.lateral_sigma_px
    if cfg.angle_terms_enabled and cos_inc is not None:
        t = _theta_from_cos(cos_inc.reshape(-1)[band], cfg)
        sigma = sigma + cfg.lateral_angle_coeff_px * t / (0.5 * np.pi - t)
    offset = _standard_normal(2 * band.size, rng).reshape(2, band.size)
    offset *= sigma
    np.rint(offset, out=offset)
    np.clip(offset, -radius, radius, out=offset)
    offset = offset.astype(np.intp)
    sv = np.clip(vs + offset[0], 0, h - 1)
    su = np.clip(us + offset[1], 0, w - 1)
    src = sv * w + su
    qf, cqf = q.reshape(-1), cq.reshape(-1)
    flip = _jump(qf[band], qf[src], cqf[band], cqf[src])
    band, src = band[flip], src[flip]
    zf = z.reshape(-1)
    zf[band] = zf[src]  # the right side is gathered before the write: sources are the ideal depths
    if cos_inc is not None:
        cf = cos_inc.reshape(-1)
        cf[band] = cf[src]
    return z, cos_inc


def _bernoulli_indices(n: int, p: float, rng: np.random.Generator) -> np.ndarray:
    """Sorted flat indices of an i.i.d. Bernoulli(p) process over n cells (geometric gaps)."""
    if p <= 0.0 or n == 0:
        return np.empty(0, dtype=np.intp)
    if p >= 1.0:
        return np.arange(n, dtype=np.intp)
    mean = n * p
    chunk = int(mean + 6.0 * math.sqrt(mean) + 16)
    idx = np.cumsum(rng.geometric(p, size=chunk)) - 1
    while idx[-1] < n:
        idx = np.concatenate([idx, idx[-1] + np.cumsum(rng.geometric(p, size=chunk))])
    return idx[idx < n].astype(np.intp)


def _disc_offsets(radius: int) -> tuple[np.ndarray, np.ndarray]:
    r = np.arange(-radius, radius + 1)
    dv, du = np.meshgrid(r, r, indexing="ij")
    inside = dv**2 + du**2 <= radius**2
    return dv[inside], du[inside]


def _check_inputs(depth: np.ndarray, cos_inc: np.ndarray | None, K: np.ndarray, rng: object) -> None:
    _check(depth.ndim == 2 and depth.size > 0, f"depth_m must be a non-empty H x W image: {depth.shape}")
    _check(np.issubdtype(depth.dtype, np.floating), f"depth_m must be floating point: {depth.dtype}")
    if cos_inc is not None:
        _check(
            cos_inc.shape == depth.shape,
            f"cos_incidence shape {cos_inc.shape} != depth shape {depth.shape}",
        )
    _check(K.shape == (3, 3), f"K must be 3x3: {K.shape}")
    _check(bool(np.isfinite(K[0, 0]) and K[0, 0] > 0.0), f"K[0, 0] (fx, px) must be > 0: {K[0, 0]}")
    _check(isinstance(rng, np.random.Generator), f"rng must be a numpy Generator: {type(rng)}")


def apply_depth_noise(
    depth_m: np.ndarray,
    cos_incidence: np.ndarray | None,
    K: np.ndarray,
    cfg: DepthNoiseConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Noisy copy (float32, H x W, m, NaN = no return) of an ideal z-depth image (camera frame c).

    ``cos_incidence`` (H x W) is ``|cos|`` of the angle between surface normal and viewing ray;
    None skips grazing dropout and the angle terms. ``K`` (3x3, px) supplies fx for disparity
    quantisation. The input arrays are not modified. Raises ValueError on bad shapes/types.
    """
    depth = np.asarray(depth_m)
    cos_in = None if cos_incidence is None else np.asarray(cos_incidence)
    K = np.asarray(K, dtype=np.float64)
    _check_inputs(depth, cos_in, K, rng)
    if not cfg.enabled:
        return depth.astype(np.float32, copy=True)
    # Work in float32 (the output type) on fresh C-contiguous copies.
    z = np.array(depth, dtype=np.float32, order="C")
    cos_inc = None
    if cos_in is not None and (cfg.grazing_enabled or cfg.angle_terms_enabled):
        cos_inc = np.abs(np.asarray(cos_in, dtype=np.float32, order="C"))  # a new C-order array
    h, w = z.shape

    # 1. Lateral edge noise.
    if cfg.lateral_sigma_px > 0.0:
        z, cos_inc = _lateral_edge_noise(z, cos_inc, cfg, rng)

    # 2. Axial noise.
    if cfg.axial_sigma0_m > 0.0 or cfg.axial_k_per_m2 > 0.0 or cfg.angle_terms_enabled:
        t = None if not (cfg.angle_terms_enabled and cos_inc is not None) else _theta_from_cos(cos_inc, cfg)
        noise = _standard_normal(z.size, rng).reshape(z.shape)
        noise *= axial_sigma_clamped_m(z, cfg, t)
        z += noise

    # 3. Quantisation: z_q = C / rint(C / z) with C = f b / subpixel (disparity levels d = k subpixel).
    with np.errstate(divide="ignore", invalid="ignore"):
        if cfg.quantisation_mode == "disparity":
            c_m = np.float32(K[0, 0] * cfg.baseline_m / cfg.disparity_subpixel_px)
            np.divide(c_m, z, out=z)
            np.rint(z, out=z)
            np.divide(c_m, z, out=z)
        elif cfg.quantisation_mode == "step":
            z /= np.float32(cfg.quant_step_m)
            np.rint(z, out=z)
            z *= np.float32(cfg.quant_step_m)

    # 4. Dropouts.
    flat = z.reshape(-1)  # z is C-contiguous: a view, writing NaN here writes z
    if cfg.grazing_enabled and cos_inc is not None:
        cand = np.flatnonzero(cos_inc < np.cos(np.deg2rad(cfg.grazing_start_deg)))
        theta_deg = np.rad2deg(np.arccos(np.clip(cos_inc.reshape(-1)[cand].astype(np.float64), 0.0, 1.0)))
        span = cfg.grazing_full_deg - cfg.grazing_start_deg
        if span > 0.0:
            p_drop = np.clip((theta_deg - cfg.grazing_start_deg) / span, 0.0, 1.0)
        else:
            p_drop = (theta_deg >= cfg.grazing_full_deg).astype(np.float64)
        flat[cand[rng.random(cand.size) < p_drop]] = np.nan
    flat[_bernoulli_indices(flat.size, cfg.missing_prob, rng)] = np.nan
    if cfg.speckle_center_prob > 0.0:
        centres = _bernoulli_indices(flat.size, cfg.speckle_center_prob, rng)
        dv, du = _disc_offsets(cfg.speckle_radius_px)
        v = (centres[:, None] // w + dv[None, :]).reshape(-1)
        u = (centres[:, None] % w + du[None, :]).reshape(-1)
        inside = (v >= 0) & (v < h) & (u >= 0) & (u < w)
        z[v[inside], u[inside]] = np.nan
    bad = (z < cfg.min_range_m) if cfg.min_range_m > 0.0 else (z <= 0.0)
    if math.isfinite(cfg.max_range_m):
        bad |= z > cfg.max_range_m
    else:
        bad |= z == np.inf  # zero disparity
    np.copyto(z, np.nan, where=bad)
    return z
