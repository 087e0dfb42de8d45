"""Pure camera model: intrinsics, look-at extrinsics, GL matrices, depth buffer, noise."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from messages.camera_model import (
    CameraConfig,
    T_bc_from_look_at,
    T_from_xyz_rpy,
    extrinsic_covariance,
    intrinsics,
)
from messages.se3 import inv, rot_x, rot_y, rot_z
from robot_sim.camera import (
    backproject,
    gl_depth_to_metric,
    gl_projection_matrix,
    gl_view_matrix,
    metric_to_gl_depth,
    project,
)

CFG = CameraConfig()


def test_intrinsics_from_vertical_fov() -> None:
    K = intrinsics(CFG)
    f = 120.0 / np.tan(np.deg2rad(22.5))
    np.testing.assert_allclose(K, [[f, 0, 159.5], [0, f, 119.5], [0, 0, 1]], atol=1e-12)
    # the top edge of the image (v = -0.5) is half the FOV above the optical axis
    assert np.rad2deg(np.arctan((K[1, 2] + 0.5) / K[1, 1])) == pytest.approx(22.5, abs=1e-9)


def test_explicit_intrinsics_override_the_fov() -> None:
    K = intrinsics(CameraConfig(intrinsics_px=(610.0, 605.0, 321.7, 238.2), width_px=640, height_px=480))
    np.testing.assert_allclose(K, [[610.0, 0, 321.7], [0, 605.0, 238.2], [0, 0, 1]], atol=0.0)


@settings(max_examples=50, deadline=None)
@given(rpy=st.tuples(*[st.floats(-3.1, 3.1)] * 3), xyz=st.tuples(*[st.floats(-1.0, 1.0)] * 3))
def test_xyz_rpy_is_urdf_fixed_axis_roll_pitch_yaw(rpy: tuple, xyz: tuple) -> None:
    T = T_from_xyz_rpy(np.array(xyz), np.array(rpy))
    R = rot_z(rpy[2]) @ rot_y(rpy[1]) @ rot_x(rpy[0])
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], xyz, atol=0.0)
    np.testing.assert_allclose(T[3], [0, 0, 0, 1], atol=0.0)


def test_look_at_is_optical_frame() -> None:
    T = T_bc_from_look_at(CFG.eye_m, CFG.target_m, CFG.up)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(T[:3, 3], CFG.eye_m)
    fwd = np.subtract(CFG.target_m, CFG.eye_m)
    np.testing.assert_allclose(R[:, 2], fwd / np.linalg.norm(fwd), atol=1e-12)
    assert abs(R[:, 0] @ np.array(CFG.up)) < 1e-12  # x horizontal
    assert R[:, 1] @ np.array(CFG.up) < 0.0  # y points down
    # looking along -x of the base with z up, image right is base +y
    np.testing.assert_allclose(R[:, 0], [0.0, 1.0, 0.0], atol=1e-12)
    # the target projects onto the principal point
    K = intrinsics(CFG)
    p_c = (inv(T) @ np.r_[CFG.target_m, 1.0])[:3]
    np.testing.assert_allclose(project(p_c, K)[0], K[:2, 2], atol=1e-9)


@pytest.mark.parametrize(
    ("eye", "target", "up"),
    [((0, 0, 1), (0, 0, 1), (0, 0, 1)), ((0, 0, 1), (0, 0, 0), (0, 0, 1))],
)
def test_look_at_degenerate_raises(eye: tuple, target: tuple, up: tuple) -> None:
    with pytest.raises(ValueError, match="look-at"):
        T_bc_from_look_at(np.array(eye), np.array(target), np.array(up))


def _gl_pixel(T_bc: np.ndarray, P: np.ndarray, x_b: np.ndarray, W: int, H: int, s: float):
    """Where a rasteriser sampling pixel i at window coordinate i + s shows point x_b."""
    clip = P @ gl_view_matrix(T_bc) @ np.r_[x_b, 1.0]
    ndc = clip[:3] / clip[3]
    u = (ndc[0] + 1.0) * 0.5 * W - s  # window coords from the left edge
    row_from_bottom = (ndc[1] + 1.0) * 0.5 * H - s
    v = H - 1 - row_from_bottom  # image rows count from the top
    return np.array([u, v]), 0.5 * (ndc[2] + 1.0)


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-0.3, 0.3),
    y=st.floats(-0.3, 0.3),
    z=st.floats(0.15, 2.5),
    s=st.sampled_from([0.0, 0.5]),
    size=st.sampled_from([(320, 240), (640, 480), (101, 77)]),
)
def test_gl_matrices_reproduce_K(x: float, y: float, z: float, s: float, size: tuple) -> None:
    W, H = size
    cfg = CameraConfig(width_px=W, height_px=H)
    K = intrinsics(cfg)
    T_bc = T_bc_from_look_at(cfg.eye_m, cfg.target_m, cfg.up)
    p_c = np.array([x * z, y * z, z])
    x_b = (T_bc @ np.r_[p_c, 1.0])[:3]
    P = gl_projection_matrix(K, W, H, cfg.near_m, cfg.far_m, sample_offset_px=s)
    uv, buf = _gl_pixel(T_bc, P, x_b, W, H, s)
    np.testing.assert_allclose(uv, project(p_c, K)[0], atol=1e-7)
    z_buf = float(gl_depth_to_metric(np.array([buf]), cfg.near_m, cfg.far_m)[0])
    assert z_buf == pytest.approx(z, rel=1e-5)


def test_gl_depth_buffer_round_trip_and_background() -> None:
    near, far = 0.1, 3.0
    z = np.linspace(0.1, 2.9, 57)
    buf = metric_to_gl_depth(z, near, far)
    assert np.all(np.diff(buf) > 0) and buf[0] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(gl_depth_to_metric(buf, near, far), z, rtol=1e-6)
    out = gl_depth_to_metric(np.array([1.0, 0.5, np.nan]), near, far)
    assert np.isnan(out[0]) and np.isnan(out[2]) and np.isfinite(out[1])
    assert out.dtype == np.float32


def test_backproject_inverts_project() -> None:
    rng = np.random.default_rng(3)
    K = intrinsics(CFG)
    depth = rng.uniform(0.2, 2.0, size=(CFG.height_px, CFG.width_px)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = np.nan
    pts = backproject(depth, K)
    assert pts.shape == (int(np.isfinite(depth).sum()), 3)
    v, u = np.nonzero(np.isfinite(depth))
    np.testing.assert_allclose(project(pts, K), np.column_stack([u, v]), atol=1e-6)
    np.testing.assert_allclose(pts[:, 2], depth[v, u], rtol=1e-7)


def test_backprojected_plane_is_planar() -> None:
    """Depth of the plane z_c = 1 + 0.2 x_c rendered analytically back-projects onto it."""
    K = intrinsics(CFG)
    v, u = np.mgrid[0 : CFG.height_px, 0 : CFG.width_px]
    xn = (u - K[0, 2]) / K[0, 0]
    depth = 1.0 / (1.0 - 0.2 * xn)  # z = 1 + 0.2 x with x = xn z
    pts = backproject(depth, K)
    np.testing.assert_allclose(pts[:, 2], 1.0 + 0.2 * pts[:, 0], atol=1e-12)


def test_extrinsic_covariance_order() -> None:
    cov = extrinsic_covariance(CameraConfig(extrinsic_sigma_t_m=0.003, extrinsic_sigma_r_rad=0.01))
    np.testing.assert_allclose(np.diag(cov), [1e-4] * 3 + [9e-6] * 3)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_camera_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="near_m"):
        CameraConfig(near_m=2.0, far_m=1.0)
    with pytest.raises(ValueError, match="fov"):
        CameraConfig(fov_y_deg=0.0)
