"""Depth noise model: statistics match the configuration; perfect = identity; seeded; validated.

Statistical tolerances are a fixed number of standard errors of the estimate (binomial for
rates, ~sigma / sqrt(2N) for a standard deviation) plus, where stated, the model's own
first-order approximation error.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from messages.camera_model import (
    DepthNoiseConfig,
    axial_sigma_m,
    depth_quantisation_step_m,
    depth_sigma_total_m,
)
from robot_sim.depth_noise import apply_depth_noise

H, W = 480, 640
FX_PX = 0.5 * H / math.tan(math.radians(22.5))  # 640x480, vertical FOV 45 deg
K = np.array([[FX_PX, 0.0, W / 2 - 0.5], [0.0, FX_PX, H / 2 - 0.5], [0.0, 0.0, 1.0]])


def only(**terms) -> DepthNoiseConfig:
    """A config with every term off except ``terms``."""
    return dataclasses.replace(DepthNoiseConfig.perfect(), enabled=True, **terms)


def plane(z_m: float, h: int = H, w: int = W) -> np.ndarray:
    return np.full((h, w), z_m, dtype=np.float32)


def phi_upper(x: float) -> float:
    """P(N(0, 1) > x)."""
    return 0.5 * math.erfc(x / math.sqrt(2.0))


def scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A slanted table, a nearer box and a no-return strip; with incidence cosines."""
    v, u = np.mgrid[0:H, 0:W]
    z = (0.6 + 0.002 * v).astype(np.float32)
    cos_inc = np.clip(0.2 + 0.0015 * v, 0.0, 1.0)
    box = (np.abs(u - 320) < 60) & (np.abs(v - 250) < 80)
    z[box], cos_inc[box] = 0.5, 0.95
    z[:20] = np.nan
    return z, cos_inc


# --- perfect / identity / input handling ------------------------------------------------


def test_perfect_is_bit_exact_identity_and_draws_nothing():
    rng_data = np.random.default_rng(1)
    depth = rng_data.uniform(0.3, 3.0, (H, W)).astype(np.float32)
    depth[rng_data.random((H, W)) < 0.1] = np.nan
    cos_inc = rng_data.random((H, W))
    for cfg in (DepthNoiseConfig.perfect(), only()):  # disabled, and enabled with all terms off
        rng = np.random.default_rng(7)
        state = rng.bit_generator.state
        out = apply_depth_noise(depth, cos_inc, K, cfg, rng)
        assert out.dtype == np.float32 and out is not depth
        assert np.array_equal(out.view(np.uint32), depth.view(np.uint32))  # bit-exact, NaN too
        assert rng.bit_generator.state == state
    out64 = apply_depth_noise(depth.astype(np.float64), None, K, DepthNoiseConfig.perfect(), rng)
    assert np.array_equal(out64, depth, equal_nan=True)


def test_inputs_untouched_and_output_fresh():
    rng = np.random.default_rng(2)
    depth, cos_inc = scene(rng)
    depth_copy, cos_copy = depth.copy(), cos_inc.copy()
    cfg = DepthNoiseConfig(angle_terms_enabled=True, speckle_center_prob=1e-3)
    out = apply_depth_noise(depth, cos_inc, K, cfg, rng)
    assert np.array_equal(depth, depth_copy, equal_nan=True)
    assert np.array_equal(cos_inc, cos_copy)
    assert out.dtype == np.float32 and out.shape == depth.shape
    assert not np.shares_memory(out, depth)
    # Fortran-ordered float64 input gives the same result as C-ordered float32.
    out_f = apply_depth_noise(
        np.asfortranarray(depth, dtype=np.float64), cos_inc, K, cfg, np.random.default_rng(5)
    )
    out_c = apply_depth_noise(depth, cos_inc, K, cfg, np.random.default_rng(5))
    assert np.array_equal(out_f, out_c, equal_nan=True)


def test_reproducible_with_seed_and_different_with_another():
    depth, cos_inc = scene(np.random.default_rng(0))
    cfg = DepthNoiseConfig(angle_terms_enabled=True, speckle_center_prob=5e-4)
    a = apply_depth_noise(depth, cos_inc, K, cfg, np.random.default_rng(42))
    b = apply_depth_noise(depth, cos_inc, K, cfg, np.random.default_rng(42))
    c = apply_depth_noise(depth, cos_inc, K, cfg, np.random.default_rng(43))
    assert np.array_equal(a, b, equal_nan=True)
    assert not np.array_equal(a, c, equal_nan=True)
    both = np.isfinite(a) & np.isfinite(c)
    assert np.mean(a[both] != c[both]) > 0.5


# --- axial noise ------------------------------------------------------------------------


def test_axial_sigma_formula():
    cfg = DepthNoiseConfig()
    assert axial_sigma_m(0.4, cfg) == pytest.approx(0.0012)
    assert axial_sigma_m(1.4, cfg) == pytest.approx(0.0012 + 0.0019)
    assert np.allclose(axial_sigma_m(np.array([1.0, 2.0]), cfg), 0.0012 + 0.0019 * np.array([0.36, 2.56]))
    # The angle term only with the flag: c / sqrt(z) * t^2 / (pi/2 - t)^2; t = 60 deg -> factor 4.
    assert axial_sigma_m(1.0, cfg, math.radians(60.0)) == pytest.approx(axial_sigma_m(1.0, cfg))
    ang = dataclasses.replace(cfg, angle_terms_enabled=True)
    z = 2.25
    expect = 0.0012 + 0.0019 * (z - 0.4) ** 2 + 0.0001 / 1.5 * 4.0
    assert axial_sigma_m(z, ang, math.radians(60.0)) == pytest.approx(expect)
    assert axial_sigma_m(z, ang, 0.0) == pytest.approx(axial_sigma_m(z, cfg))
    # Clamped at angle_term_max_deg; NaN angle means no angle term.
    assert axial_sigma_m(z, ang, math.radians(89.0)) == pytest.approx(
        axial_sigma_m(z, ang, math.radians(80.0))
    )
    assert axial_sigma_m(z, ang, np.nan) == pytest.approx(axial_sigma_m(z, cfg))


@pytest.mark.parametrize("z_m", [0.5, 1.0, 2.0, 3.0])
def test_axial_std_on_flat_plane_matches_model(z_m):
    d = DepthNoiseConfig()
    cfg = only(axial_sigma0_m=d.axial_sigma0_m, axial_k_per_m2=d.axial_k_per_m2, axial_z0_m=d.axial_z0_m)
    out = apply_depth_noise(plane(z_m), np.ones((H, W)), K, cfg, np.random.default_rng(10))
    err = out.astype(np.float64) - z_m
    sigma = float(axial_sigma_m(z_m, cfg))
    n = err.size
    assert np.isfinite(err).all()
    assert abs(err.mean()) < 5.0 * sigma / math.sqrt(n)
    assert err.std() == pytest.approx(sigma, rel=5.0 / math.sqrt(2.0 * n))  # 5 SE ~ 0.6 %


def test_axial_noise_is_gaussian():
    # Shape, not just the std: the normalised errors follow N(0, 1) (Kolmogorov-Smirnov distance
    # within its 0.1 % critical value, tail masses within 5 binomial SE), independently per pixel.
    cfg = only(axial_sigma0_m=0.0012, axial_k_per_m2=0.0019)
    z_m, n = 1.0, H * W
    out = apply_depth_noise(plane(z_m), None, K, cfg, np.random.default_rng(21))
    x = np.sort((out.astype(np.float64) - z_m).ravel()) / float(axial_sigma_m(z_m, cfg))
    cdf = 0.5 * (1.0 + np.vectorize(math.erf)(x / math.sqrt(2.0)))
    ks = max(np.max(np.arange(1, n + 1) / n - cdf), np.max(cdf - np.arange(n) / n))
    assert ks < 1.95 / math.sqrt(n)
    for k in (1.0, 2.0, 3.0, 4.0):
        p = 2.0 * phi_upper(k)
        assert abs(np.mean(np.abs(x) > k) - p) <= 5.0 * math.sqrt(p * (1.0 - p) / n) + 1e-12, k
    e = (out.astype(np.float64) - z_m).reshape(H, W)
    r = np.mean(e[:, 1:] * e[:, :-1]) / np.mean(e * e)  # neighbour correlation ~ N(0, 1 / n)
    assert abs(r) < 5.0 / math.sqrt(n)


def test_axial_angle_term_in_images():
    cfg = only(axial_sigma0_m=0.0012, axial_k_per_m2=0.0019, angle_terms_enabled=True)
    theta = math.radians(60.0)
    out = apply_depth_noise(plane(1.0), np.full((H, W), math.cos(theta)), K, cfg, np.random.default_rng(3))
    sigma = float(axial_sigma_m(1.0, cfg, theta))
    assert sigma == pytest.approx(0.0012 + 0.0019 * 0.36 + 0.0004)
    assert np.std(out.astype(np.float64) - 1.0) == pytest.approx(sigma, rel=5.0 / math.sqrt(2.0 * H * W))


@pytest.mark.parametrize("z_m", [0.8, 1.5])
def test_combined_variance_is_axial_plus_quantisation(z_m):
    # Default axial model plus disparity quantisation: var = sigma^2 + step^2 / 12 (sigma >~ step/2).
    cfg = only(axial_sigma0_m=0.0012, axial_k_per_m2=0.0019, quantisation_mode="disparity")
    step = float(depth_quantisation_step_m(z_m, cfg, FX_PX))
    assert float(axial_sigma_m(z_m, cfg)) > 0.5 * step  # the regime where the formula holds
    out = apply_depth_noise(plane(z_m), None, K, cfg, np.random.default_rng(11))
    expect = float(depth_sigma_total_m(z_m, cfg, FX_PX))
    assert expect > 1.05 * float(axial_sigma_m(z_m, cfg))  # quantisation visibly adds variance
    assert np.std(out.astype(np.float64)) == pytest.approx(expect, rel=0.02)


# --- quantisation -----------------------------------------------------------------------


@pytest.mark.parametrize("z_lo_m", [0.6, 2.4])
def test_disparity_quantisation_levels(z_lo_m):
    cfg = only(quantisation_mode="disparity")
    ramp = np.linspace(z_lo_m, z_lo_m * 1.1, H * W).reshape(H, W)
    out = apply_depth_noise(ramp, None, K, cfg, np.random.default_rng(0)).astype(np.float64)
    fb = FX_PX * cfg.baseline_m
    levels = np.unique(out)
    k = fb / levels / cfg.disparity_subpixel_px  # disparity in subpixel units: integers
    assert np.max(np.abs(k - np.rint(k))) < 1e-3
    spacing = np.diff(levels)
    z_mid = 0.5 * (levels[1:] + levels[:-1])
    step = depth_quantisation_step_m(z_mid, cfg, FX_PX)
    assert np.allclose(spacing, step, rtol=0.01)  # first-order z^2 / (f b) * subpixel
    assert np.max(np.abs(out - ramp)) <= 0.51 * float(depth_quantisation_step_m(1.1 * z_lo_m, cfg, FX_PX))
    assert len(levels) > 10


def test_quantisation_step_grows_as_z_squared_and_step_mode():
    cfg = DepthNoiseConfig()
    ratio = depth_quantisation_step_m(2.4, cfg, FX_PX) / depth_quantisation_step_m(0.6, cfg, FX_PX)
    assert ratio == pytest.approx(16.0)
    assert depth_quantisation_step_m(1.0, cfg, FX_PX) == pytest.approx(1.0 / (FX_PX * 0.075) / 8.0)
    mm = only(quantisation_mode="step", quant_step_m=0.001)
    ramp = np.linspace(0.5, 1.5, H * W).reshape(H, W)
    out = apply_depth_noise(ramp, None, K, mm, np.random.default_rng(0)).astype(np.float64)
    assert np.max(np.abs(out * 1000.0 - np.rint(out * 1000.0))) < 1e-3
    assert np.max(np.abs(out - ramp)) <= 0.5e-3 + 1e-6
    assert len(np.unique(out)) == 1001
    assert float(depth_quantisation_step_m(3.0, mm, FX_PX)) == 0.001


def test_zero_disparity_is_no_return():
    cfg = only(quantisation_mode="disparity")  # max_range_m = inf
    out = apply_depth_noise(plane(1e6, 4, 4), None, K, cfg, np.random.default_rng(0))
    assert np.isnan(out).all()


# --- dropouts ---------------------------------------------------------------------------


@pytest.mark.parametrize(("start_deg", "full_deg"), [(60.0, 75.0), (70.0, 80.0), (72.0, 72.0)])
def test_grazing_dropout_follows_ramp(start_deg, full_deg):
    cfg = only(grazing_enabled=True, grazing_start_deg=start_deg, grazing_full_deg=full_deg)
    rows = 3000
    theta_deg = np.arange(0.25, 90.0, 0.5)  # one angle per column
    cos_inc = np.tile(np.cos(np.radians(theta_deg)), (rows, 1))
    out = apply_depth_noise(plane(1.0, rows, theta_deg.size), cos_inc, K, cfg, np.random.default_rng(4))
    rate = np.isnan(out).mean(axis=0)
    if full_deg > start_deg:
        ramp = np.clip((theta_deg - start_deg) / (full_deg - start_deg), 0.0, 1.0)
    else:
        ramp = (theta_deg >= full_deg).astype(float)
    tol = 5.0 * np.sqrt(ramp * (1.0 - ramp) / rows)
    assert np.all(np.abs(rate - ramp) <= tol + 1e-12)
    assert np.all(rate[theta_deg < start_deg] == 0.0) and np.all(rate[theta_deg > full_deg] == 1.0)
    # No incidence cosines: no grazing dropout.
    out_none = apply_depth_noise(plane(1.0, rows, theta_deg.size), None, K, cfg, np.random.default_rng(4))
    assert not np.isnan(out_none).any()


@pytest.mark.parametrize("p", [0.002, 0.1])
def test_missing_return_rate_matches_p(p):
    cfg = only(missing_prob=p)
    rng = np.random.default_rng(5)
    frames = [apply_depth_noise(plane(1.0), None, K, cfg, rng) for _ in range(10)]
    miss = np.isnan(np.stack(frames))
    n = miss.size
    assert abs(miss.sum() - n * p) <= 5.0 * math.sqrt(n * p * (1.0 - p))
    # Independent pixels: a missing pixel's right neighbour is missing with probability p.
    pairs = miss[:, :, :-1]
    cond = miss[:, :, 1:][pairs].mean()
    assert abs(cond - p) <= 5.0 * math.sqrt(p * (1.0 - p) / pairs.sum())
    # Finite pixels keep their depth exactly.
    assert np.all(np.stack(frames)[~miss] == np.float32(1.0))


def test_speckle_clusters_rate_and_shape():
    q, radius = 1e-3, 2
    cfg = only(speckle_center_prob=q, speckle_radius_px=radius)
    rng = np.random.default_rng(6)
    miss = np.isnan(np.stack([apply_depth_noise(plane(1.0), None, K, cfg, rng) for _ in range(10)]))
    disc_px = 13  # offsets with dv^2 + du^2 <= 4
    interior = miss[:, radius:-radius, radius:-radius]
    expect = 1.0 - (1.0 - q) ** disc_px
    # Clustered: the count's SE is ~ sqrt(#centres) * disc_px; 5 SE over 10 frames ~ 9 %.
    n_centres = q * miss.size
    assert interior.mean() == pytest.approx(expect, rel=5.0 * math.sqrt(n_centres) / n_centres)
    # No isolated dropout pixel: each has a missing 4-neighbour (discs are connected).
    pad = np.pad(miss, ((0, 0), (1, 1), (1, 1)))
    nbr = pad[:, :-2, 1:-1] | pad[:, 2:, 1:-1] | pad[:, 1:-1, :-2] | pad[:, 1:-1, 2:]
    assert np.all(nbr[miss])


def test_min_and_max_range():
    cfg = only(min_range_m=0.3, max_range_m=2.0)
    depth = np.repeat(np.array([[0.1, 0.29, 0.31, 1.0, 1.99, 2.01, 5.0]], dtype=np.float32), 8, axis=0)
    out = apply_depth_noise(depth, None, K, cfg, np.random.default_rng(0))
    assert np.array_equal(np.isnan(out[0]), [True, True, False, False, False, True, True])
    assert np.array_equal(out[:, 2:5], depth[:, 2:5])
    # With the full default model too: far outside the range, nothing returns.
    d = DepthNoiseConfig()
    for z in (0.5 * d.min_range_m, 2.0 * d.max_range_m):
        assert np.isnan(apply_depth_noise(plane(z, 32, 32), None, K, d, np.random.default_rng(1))).all()


# --- lateral edge noise -----------------------------------------------------------------


def chebyshev_band(mask: np.ndarray, k: int) -> np.ndarray:
    """Pixels within Chebyshev distance k of ``mask`` (brute force, no wrap-around)."""
    h, w = mask.shape
    pad = np.pad(mask, k)
    out = np.zeros_like(mask)
    for dv in range(2 * k + 1):
        for du in range(2 * k + 1):
            out |= pad[dv : dv + h, du : du + w]
    return out


def discontinuity_pixels(depth: np.ndarray, rel: float) -> np.ndarray:
    """Pixels with a 4-neighbour across a jump > rel x nearer depth or a return/no-return change."""
    z = depth.astype(np.float64)
    out = np.zeros(z.shape, dtype=bool)
    for a, b, sa, sb in [
        (z[:, :-1], z[:, 1:], np.s_[:, :-1], np.s_[:, 1:]),
        (z[:-1], z[1:], np.s_[:-1], np.s_[1:]),
    ]:
        with np.errstate(invalid="ignore"):
            jump = (np.isnan(a) != np.isnan(b)) | (np.abs(a - b) > rel * np.fmin(a, b))
        out[sa] |= jump
        out[sb] |= jump
    return out


def test_lateral_noise_touches_only_pixels_near_discontinuities():
    v, u = np.mgrid[0:H, 0:W]
    plane_depth = 1.0 + 0.002 * u + 0.001 * v  # smooth slanted plane (0.2 % per pixel)
    depth = plane_depth.astype(np.float32)
    depth[(u > 400) & (v > 100) & (v < 300)] = 0.7  # a nearer block: step edges
    depth[(u < 100) & (v < 100)] = np.nan  # no returns: an edge with the background
    cfg = only(lateral_sigma_px=0.8)
    out = apply_depth_noise(depth, None, K, cfg, np.random.default_rng(8))
    changed = ~((out == depth) | (np.isnan(out) & np.isnan(depth)))
    edges = discontinuity_pixels(depth, cfg.edge_jump_rel)
    assert 0.15 < changed.sum() / edges.sum() < 0.6  # ~P(N(0, 0.8^2) > 0.5) = 0.27 per edge pixel
    assert np.all(chebyshev_band(edges, 2)[changed])  # offsets <= ceil(3 sigma) = 3 px
    # Changed pixels took a value from across the edge: block depth, NaN, or a plane depth.
    took = np.isnan(out) | (out == np.float32(0.7)) | (np.abs(out - plane_depth) < 0.02)
    assert np.all(took[changed])
    # A smooth, slanted surface with no discontinuity is untouched.
    smooth = plane_depth.astype(np.float32)
    assert np.array_equal(apply_depth_noise(smooth, None, K, cfg, np.random.default_rng(8)), smooth)


@pytest.mark.parametrize("sigma_px", [0.8, 1.5])
def test_lateral_flip_fraction_matches_sigma(sigma_px):
    # A vertical step edge between columns 19 and 20: a pixel d columns from it takes the other
    # side's depth iff rint(N(0, sigma^2)) >= d, i.e. with probability P(N > (d - 1/2) / sigma),
    # and offsets are clipped at ceil(3 sigma).
    rows, cols, edge = 4000, 40, 20
    depth = np.where(np.arange(cols) < edge, 1.0, 1.5).astype(np.float32)[None, :].repeat(rows, axis=0)
    out = apply_depth_noise(depth, None, K, only(lateral_sigma_px=sigma_px), np.random.default_rng(9))
    flipped = out != depth
    assert np.all(np.isin(out, [np.float32(1.0), np.float32(1.5)]))
    radius = math.ceil(3.0 * sigma_px)
    for d in range(1, 8):
        cols_d = [edge - d, edge - 1 + d]
        n = rows * 2
        rate = flipped[:, cols_d].mean()
        p = phi_upper((d - 0.5) / sigma_px) if d <= radius else 0.0
        assert abs(rate - p) <= 5.0 * math.sqrt(p * (1.0 - p) / n) + 1e-12, (d, rate, p)


def test_lateral_angle_term_widens_edges():
    rows, cols, edge = 8000, 40, 20
    depth = np.where(np.arange(cols) < edge, 1.0, 1.5).astype(np.float32)[None, :].repeat(rows, axis=0)
    cfg = only(lateral_sigma_px=0.8, angle_terms_enabled=True, axial_angle_coeff_m_sqrtm=0.0)
    theta = math.radians(75.0)
    sigma_px = 0.8 + 0.035 * theta / (0.5 * math.pi - theta)  # Nguyen: 0.975 px at 75 deg
    out = apply_depth_noise(depth, np.full(depth.shape, math.cos(theta)), K, cfg, np.random.default_rng(12))
    rate = (out != depth)[:, [edge - 1, edge]].mean()
    p = phi_upper(0.5 / sigma_px)
    se = math.sqrt(p * (1.0 - p) / (2 * rows))
    assert abs(rate - p) <= 5.0 * se
    assert abs(rate - phi_upper(0.5 / 0.8)) > 5.0 * se  # distinguishable from the head-on sigma


# --- validation -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"axial_sigma0_m": -0.001}, "axial_sigma0_m"),
        ({"axial_k_per_m2": math.nan}, "axial_k_per_m2"),
        ({"lateral_sigma_px": -1.0}, "lateral_sigma_px"),
        ({"lateral_sigma_px": 50.0}, "lateral_sigma_px"),
        ({"edge_jump_rel": 0.0}, "edge_jump_rel"),
        ({"quantisation_mode": "mm"}, "quantisation_mode"),
        ({"baseline_m": 0.0}, "baseline_m"),
        ({"disparity_subpixel_px": -0.125}, "disparity_subpixel_px"),
        ({"quant_step_m": 0.0}, "quant_step_m"),
        ({"grazing_start_deg": 80.0, "grazing_full_deg": 70.0}, "grazing"),
        ({"grazing_full_deg": 95.0}, "grazing"),
        ({"missing_prob": 1.5}, "missing_prob"),
        ({"speckle_center_prob": -0.1}, "speckle_center_prob"),
        ({"speckle_radius_px": 2.5}, "speckle_radius_px"),
        ({"min_range_m": 2.0, "max_range_m": 1.0}, "min_range_m"),
        ({"min_range_m": -0.1}, "min_range_m"),
        ({"angle_term_max_deg": 90.0}, "angle_term_max_deg"),
        ({"enabled": 1}, "enabled"),
    ],
)
def test_invalid_config_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DepthNoiseConfig(**kwargs)


def test_invalid_inputs_rejected():
    cfg, rng = DepthNoiseConfig(), np.random.default_rng(0)
    with pytest.raises(ValueError, match="H x W"):
        apply_depth_noise(np.ones(5, dtype=np.float32), None, K, cfg, rng)
    with pytest.raises(ValueError, match="floating"):
        apply_depth_noise(np.ones((4, 4), dtype=np.uint16), None, K, cfg, rng)
    with pytest.raises(ValueError, match="cos_incidence"):
        apply_depth_noise(plane(1.0, 4, 4), np.ones((4, 5)), K, cfg, rng)
    with pytest.raises(ValueError, match="K"):
        apply_depth_noise(plane(1.0, 4, 4), None, np.eye(4), cfg, rng)
    with pytest.raises(ValueError, match="fx"):
        apply_depth_noise(plane(1.0, 4, 4), None, np.zeros((3, 3)), cfg, rng)
    with pytest.raises(ValueError, match="Generator"):
        apply_depth_noise(plane(1.0, 4, 4), None, K, cfg, np.random.RandomState(0))
