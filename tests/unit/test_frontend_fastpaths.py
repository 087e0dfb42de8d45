"""The front end's cheap tracking paths (commit c340be6) against the straightforward computation.

Each fast path -- cached pixel rays, the window's points filtered on the pixel grid in frame c,
the edge mask over the cluster's pixels only, view_support's facing test in frame o, the
vectorised self-filter bounds and the written-out point-to-plane Jacobian -- must give the same
result as the plain computation it replaces. Synthetic numpy data only (seeded).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from estimator.frontend import segmentation as seg
from estimator.frontend.config import FrontendConfig, SelfFilterConfig
from estimator.frontend.core import FrontEnd
from estimator.frontend.registration import _pixels_on, prepare_model_target, view_support
from estimator.frontend.self_filter import robot_boxes, self_filter_mask
from messages.objects import load_object_model
from messages.se3 import exp_se3, exp_so3, inv, look_at, make_T, point_to_plane_jacobian, rot_z

H, W = 240, 320
K_PLAIN = np.array([[290.0, 0.0, 159.5], [0.0, 290.0, 119.5], [0.0, 0.0, 1.0]])
K_SKEW = np.array([[300.0, 1.7, 160.3], [0.0, 296.0, 118.8], [0.0, 0.0, 1.0]])
# camera above the table looking down at it, rolled about its optical axis
T_BC = look_at((1.0, 0.2, 0.6), (0.5, 0.0, 0.05)) @ make_T(exp_so3([0.0, 0.0, 0.15]))
# a slightly tilted table (frame b): n . p + d = 0
TABLE_N = np.array([0.03, -0.02, 1.0]) / np.linalg.norm([0.03, -0.02, 1.0])
TABLE_D = -0.004
Q_ARM = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])


@pytest.fixture(scope="module")
def model():
    return load_object_model("box_a")


def direct_backprojection(depth, K, stride, z_min, z_max):
    """Camera-frame points and (v, u) pixels of the valid pixels of the stride grid, row-major."""
    v, u = np.meshgrid(
        np.arange(0, depth.shape[0], stride), np.arange(0, depth.shape[1], stride), indexing="ij"
    )
    z = depth[v, u].astype(np.float64)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(z) & (z >= z_min) & (z <= z_max)
    v, u, z = v[ok].astype(np.float64), u[ok].astype(np.float64), z[ok]
    fx, fy, cx, cy, s = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    y_n = (v - cy) / fy
    x = (u - cx - s * y_n) / fx * z
    return np.column_stack([x, y_n * z, z]), v, u


def project(p_c, K):
    """Sub-pixel (u, v) of camera-frame points."""
    u = K[0, 0] * p_c[:, 0] / p_c[:, 2] + K[0, 1] * p_c[:, 1] / p_c[:, 2] + K[0, 2]
    v = K[1, 1] * p_c[:, 1] / p_c[:, 2] + K[1, 2]
    return u, v


def pixel_rays(u, v, K):
    """Camera-frame rays (z = 1) through sub-pixel (u, v)."""
    y = (v - K[1, 2]) / K[1, 1]
    return np.column_stack([(u - K[0, 2] - K[0, 1] * y) / K[0, 0], y, np.ones_like(y)])


def table_depth(K, T_bc, shape=(H, W)):
    """HxW z-depth of the table plane seen by the camera."""
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    rays_b = pixel_rays(u.ravel(), v.ravel(), K) @ T_bc[:3, :3].T
    z = -(TABLE_N @ T_bc[:3, 3] + TABLE_D) / (rays_b @ TABLE_N)
    return z.reshape(shape)


def sorted_rows(p):
    return p[np.lexsort((p[:, 2], p[:, 1], p[:, 0]))]


@pytest.mark.parametrize("K", [K_PLAIN, K_SKEW], ids=["plain", "skew"])
@pytest.mark.parametrize("stride", [1, 2, 3])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_ray_grid_backprojection_matches_the_direct_pinhole_formula(K, stride, dtype):
    """ray_grid + backproject_rays equal the direct pinhole back-projection of the valid pixels."""
    rng = np.random.default_rng(1)
    shape = (121, 163)  # not multiples of the stride
    depth = rng.uniform(0.05, 3.5, shape).astype(dtype)  # some below min, some above max
    flat = depth.reshape(-1)
    idx = rng.choice(flat.size, 600, replace=False)
    flat[idx[:200]], flat[idx[200:400]], flat[idx[400:500]] = np.nan, np.inf, -np.inf
    flat[idx[500:550]], flat[idx[550:]] = 0.0, 1e6
    depth[0, 0], depth[0, stride] = 0.1, 3.0  # on the range's bounds (inclusive)
    xz, yz = seg.ray_grid(K, shape, stride)
    assert xz.shape == yz.shape == (-(-shape[0] // stride), -(-shape[1] // stride))
    sub = depth[::stride, ::stride]
    want, _, _ = direct_backprojection(depth, K, stride, 0.1, 3.0)
    got = seg.backproject_rays(sub, xz, yz, 0.1, 3.0)
    assert 0 < len(want) < sub.size and np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(seg.backproject(depth, K, stride, 0.1, 3.0), want, rtol=1e-12, atol=1e-15)
    # no upper bound: +inf (and NaN, -inf) pixels are still no return, the 1e6 m ones are kept
    want_inf, _, _ = direct_backprojection(depth, K, stride, 0.1, np.inf)
    got_inf = seg.backproject_rays(sub, xz, yz, 0.1, np.inf)
    assert np.all(np.isfinite(got_inf)) and len(got_inf) > len(got)
    np.testing.assert_allclose(got_inf, want_inf, rtol=1e-12, atol=1e-15)
    assert np.any(got_inf[:, 2] == 1e6)


def synthetic_table_scene(K, obj_px, seed):
    """Depth of the table with a bump at pixel ``obj_px`` (noise, holes), and the bump's centre (b)."""
    rng = np.random.default_rng(seed)
    depth = table_depth(K, T_BC)
    u_o, v_o = obj_px
    ray_b = T_BC[:3, :3] @ pixel_rays(np.array([float(u_o)]), np.array([float(v_o)]), K)[0]
    z_o = depth[v_o, u_o]
    centre_b = T_BC[:3, 3] + z_o * ray_b + 0.03 * TABLE_N
    v, u = np.mgrid[0:H, 0:W]
    depth -= 0.06 * np.exp(-((u - u_o) ** 2 + (v - v_o) ** 2) / (2.0 * 8.0**2))
    depth += rng.normal(0.0, 0.003, depth.shape)
    flat = depth.reshape(-1)
    idx = rng.choice(flat.size, flat.size // 20, replace=False)
    flat[idx[::3]], flat[idx[1::3]], flat[idx[2::3]] = np.nan, np.inf, 0.0
    return depth.astype(np.float32), centre_b


@pytest.mark.parametrize(
    "stride, obj_px, with_plane, max_depth_m",
    [
        (1, (160, 130), True, 3.0),
        (1, (160, 130), False, 3.0),
        (2, (150, 120), True, 3.0),
        (2, (150, 120), False, 0.8),  # the depth range cuts through the sphere
        (2, (3, 228), True, 3.0),  # window clipped by the left and bottom borders
        (3, (316, 4), True, 3.0),  # ... by the right and top borders
        (3, (90, 60), False, 3.0),
    ],
)
def test_window_points_keep_the_sphere_and_above_table_points(model, stride, obj_px, with_plane, max_depth_m):
    """_window_points returns exactly the in-sphere, above-table points of the plain back-projection."""
    cfg = dataclasses.replace(FrontendConfig(), pixel_stride=stride, max_depth_m=max_depth_m)
    fe = FrontEnd(cfg, model)
    depth, centre_b = synthetic_table_scene(K_SKEW, obj_px, seed=stride)
    T_bo_ref = make_T(rot_z(0.4), centre_b - rot_z(0.4) @ fe.target.shape.centroid)
    roi = fe._roi_window(depth.shape, K_SKEW, T_BC, T_bo_ref)
    assert roi is not None
    v0, v1, u0, u1, c_b, radius, c_c = roi
    assert v0 % stride == 0 and u0 % stride == 0  # on the whole image's stride grid
    assert 0 <= v0 < v1 <= H and 0 <= u0 < u1 <= W
    np.testing.assert_allclose(c_b, centre_b, atol=1e-12)
    np.testing.assert_allclose(seg.transform_points(T_BC, c_c[None])[0], c_b, atol=1e-12)
    plane = seg.TablePlane(normal_b=TABLE_N, offset_m=TABLE_D, n_inliers=1000) if with_plane else None
    xz, yz = fe._rays(K_SKEW, depth.shape)
    got = fe._window_points(depth, roi, xz, yz, T_BC, plane)
    # plain: back-project the whole image's stride grid, sphere test in frame b, table mask in b
    p_c, _, _ = direct_backprojection(depth, K_SKEW, stride, cfg.min_depth_m, cfg.max_depth_m)
    p_b = seg.transform_points(T_BC, p_c)
    in_sphere = np.linalg.norm(p_b - c_b, axis=1) <= radius
    keep = in_sphere.copy()
    if plane is not None:
        keep &= seg.table_keep_mask(p_b, plane, cfg.plane)
        assert np.count_nonzero(in_sphere & ~keep) > 10  # the table test removes points
    assert np.count_nonzero(keep) > 20
    if max_depth_m < 3.0:  # the range test removes points of the sphere
        p_all, _, _ = direct_backprojection(depth, K_SKEW, stride, cfg.min_depth_m, 3.0)
        assert np.count_nonzero(np.linalg.norm(seg.transform_points(T_BC, p_all) - c_b, axis=1) <= radius) > (
            np.count_nonzero(in_sphere) + 20
        )
    want = p_c[keep]
    assert got.shape == want.shape
    np.testing.assert_allclose(sorted_rows(got), sorted_rows(want), rtol=1e-12, atol=1e-12)


def edge_scene():
    """Depth with discontinuities: a near box, a strip on the bottom-left border, a hole."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    depth = 1.0 + 0.0005 * u + 0.0003 * v  # smooth background, no jump
    depth[80:160, 100:200] = 0.7  # jumps between rows 79|80, 159|160 and columns 99|100, 199|200
    depth[200:, :40] = 0.5  # touches the bottom and left borders
    depth[30:36, 250:258] = np.nan
    depth[5:8, 300:303] = np.inf
    return depth.astype(np.float32)


def _block(v0, v1, u0, u1):
    v, u = np.mgrid[v0:v1, u0:u1]
    return np.column_stack([u.ravel(), v.ravel()]).astype(np.float64)


EDGE_CASES = {
    "box_corner": _block(76, 84, 96, 104),
    "jump_at_pad_distance": _block(120, 123, 95, 98),  # jump at column 99|100: only 97 is within 2 px
    "bottom_left_border": np.vstack([_block(196, 240, 0, 6), [[-2.0, 230.0], [3.0, 241.0]]]),
    "right_top_border": _block(0, 10, 296, 320),
    "hole": _block(26, 40, 246, 262),
    "flat_interior": _block(40, 44, 40, 44),
    "single_point": np.array([[98.0, 100.0]]),
    "scattered": None,
}


@pytest.mark.parametrize("K", [K_PLAIN, K_SKEW], ids=["plain", "skew"])
@pytest.mark.parametrize("case", list(EDGE_CASES))
def test_edge_mask_over_the_points_pixels_matches_the_whole_image_mask(model, K, case):
    """_edge_mask over the points' bounding box agrees with the whole-image edge mask at their pixels."""
    rng = np.random.default_rng(3)
    cfg = FrontendConfig()
    fe = FrontEnd(cfg, model)
    depth = edge_scene()
    px = EDGE_CASES[case]
    if px is None:
        px = rng.uniform([0.0, 0.0], [W - 1.0, H - 1.0], (300, 2))
    px = px + rng.uniform(-0.3, 0.3, px.shape)  # sub-pixel, never near a rounding tie
    iu = np.clip(np.rint(px[:, 0]).astype(int), 0, W - 1)
    iv = np.clip(np.rint(px[:, 1]).astype(int), 0, H - 1)
    z = np.where(np.isfinite(depth[iv, iu]), depth[iv, iu], 0.8).astype(np.float64)
    p_c = pixel_rays(px[:, 0], px[:, 1], K) * z[:, None]
    u_chk, v_chk = project(p_c, K)
    np.testing.assert_allclose(np.column_stack([u_chk, v_chk]), px, atol=1e-9)
    c = cfg.covariance
    full = seg.depth_edge_mask(depth, c.edge_jump_rel, c.edge_radius_px)
    mask_w, K_w = fe._edge_mask(depth, K, p_c)
    np.testing.assert_array_equal(K_w[:, :2], K[:, :2])
    np.testing.assert_array_equal(K_w[2], K[2])
    if case != "scattered":
        assert mask_w.size < full.size  # the cheap path, not the whole image
    want = _pixels_on(full, p_c, K)
    got = _pixels_on(mask_w, p_c, K_w)
    np.testing.assert_array_equal(got, want)
    if case in ("box_corner", "bottom_left_border", "right_top_border", "hole", "scattered"):
        assert want.any() and not want.all()
    if case == "jump_at_pad_distance":
        np.testing.assert_array_equal(want, np.rint(px[:, 0]) >= 97)
    if case == "flat_interior":
        assert not want.any()


def view_support_reference(T_co, target, depth, K, tol, min_cos):
    """view_support written out: move every sample, facing test in c, project, compare depths."""
    p_c = target.points_o @ T_co[:3, :3].T + T_co[:3, 3]
    n_c = target.normals_o @ T_co[:3, :3].T
    cos = -np.einsum("ij,ij->i", n_c, p_c) / np.linalg.norm(p_c, axis=1)
    p_c = p_c[(cos > min_cos) & (p_c[:, 2] > 1e-6)]
    u, v = project(p_c, K)
    u, v = np.rint(u), np.rint(v)
    inside = (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
    d = depth[v[inside].astype(int), u[inside].astype(int)].astype(np.float64)
    z = p_c[inside, 2]
    with np.errstate(invalid="ignore"):
        return int(np.sum(np.abs(d - z) <= tol)), int(np.sum(d > z + tol))


def test_view_support_matches_the_reference(model):
    """view_support's facing test in frame o counts the same supported/violated samples."""
    rng = np.random.default_rng(4)
    target = prepare_model_target(model, FrontendConfig().icp)
    T_true = make_T(exp_so3([0.4, -0.7, 0.3]), (0.02, -0.01, 0.55))
    # depth: a background plane with the model's samples splatted (z-buffer) at T_true, holes
    v, u = np.mgrid[0:H, 0:W]
    depth = 0.9 + 0.0004 * u + 0.0002 * v
    p_c = target.points_o @ T_true[:3, :3].T + T_true[:3, 3]
    pu, pv = project(p_c, K_SKEW)
    pu, pv = np.rint(pu).astype(int), np.rint(pv).astype(int)
    np.minimum.at(depth, (pv, pu), p_c[:, 2])
    depth = depth.astype(np.float32)
    depth.reshape(-1)[rng.choice(depth.size, depth.size // 50, replace=False)] = np.nan
    poses = [T_true, T_true @ exp_se3([0.02, -0.01, 0.03, 0.004, -0.003, 0.006])]
    for _ in range(4):
        t = (rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.35, 0.9))
        poses.append(make_T(exp_so3(rng.normal(0.0, 1.5, 3)), t))
    poses.append(make_T(exp_so3(rng.normal(0.0, 1.5, 3)), (0.0, 0.0, 0.02)))  # straddles z = 0
    poses.append(make_T(exp_so3(rng.normal(0.0, 1.5, 3)), (0.6, 0.0, 0.5)))  # partly off the image
    poses.append(make_T(exp_so3(rng.normal(0.0, 1.5, 3)), (0.02, -0.01, -0.3)))  # behind the camera
    totals = np.zeros(2, dtype=int)
    for T_co in poses:
        for tol, min_cos in ((0.01, 0.3), (0.005, 0.0), (0.02, 0.7), (0.01, -0.2)):
            want = view_support_reference(T_co, target, depth, K_SKEW, tol, min_cos)
            assert view_support(T_co, target, depth, K_SKEW, tol, min_cos) == want
            totals += want
    assert view_support_reference(T_true, target, depth, K_SKEW, 0.01, 0.3)[0] > 100
    assert totals.min() > 0  # supported and violated samples both occur


def test_point_to_plane_jacobian_is_the_cross_product_form_and_the_derivative():
    """point_to_plane_jacobian equals [n x x, -n] and the finite-difference derivative of n.(x' - q)."""
    rng = np.random.default_rng(5)
    x = rng.normal(0.0, 0.1, (40, 3))
    n = rng.normal(size=(40, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    J = point_to_plane_jacobian(x, n)
    assert J.shape == (40, 6)
    np.testing.assert_allclose(J, np.hstack([np.cross(n, x), -n]), rtol=1e-14, atol=1e-16)
    assert point_to_plane_jacobian(np.zeros((0, 3)), np.zeros((0, 3))).shape == (0, 6)
    # x = T_oc_hat p (p fixed in frame c); T_co = T_co_hat @ exp_se3(xi) moves x
    T_co_hat = make_T(exp_so3([0.3, -0.5, 1.1]), (0.05, -0.02, 0.6))
    p_c = x @ T_co_hat[:3, :3].T + T_co_hat[:3, 3]
    q = x + rng.normal(0.0, 0.002, x.shape)

    def residual(xi):
        T_oc = inv(T_co_hat @ exp_se3(xi))
        return np.einsum("ij,ij->i", n, p_c @ T_oc[:3, :3].T + T_oc[:3, 3] - q)

    h = 1e-6
    num = np.column_stack([(residual(h * e) - residual(-h * e)) / (2.0 * h) for e in np.eye(6)])
    np.testing.assert_allclose(J, num, atol=1e-8)


def arm_points(rng, q, width, cfg):
    """Points in and around each robot box (its box frame, 3 cm beyond every face) and far away."""
    near = []
    for box in robot_boxes(q, width, cfg):
        local = rng.uniform(box.lo_m - 0.03, box.hi_m + 0.03, (400, 3))
        near.append(local @ box.T_b_box[:3, :3].T + box.T_b_box[:3, 3])
    far = rng.uniform([-1.0, -1.0, -0.2], [1.0, 1.0, 1.5], (3000, 3))
    return np.vstack(near + [far])


@pytest.mark.parametrize("width", [None, 0.0, 0.04, 0.08])
@pytest.mark.parametrize(
    "cfg",
    [SelfFilterConfig(), SelfFilterConfig(pad_m=0.03, base_xyz_m=(0.1, -0.2, 0.05), base_yaw_rad=0.7)],
    ids=["default", "moved_base"],
)
def test_self_filter_mask_matches_the_brute_force_box_test(width, cfg):
    """self_filter_mask equals ~any(box.contains) over every robot box, near the arm and far away."""
    rng = np.random.default_rng(6)
    pts = arm_points(rng, Q_ARM, width, cfg)
    boxes = robot_boxes(Q_ARM, width, cfg)
    want = ~np.any([box.contains(pts) for box in boxes], axis=0)
    got = self_filter_mask(pts, Q_ARM, width, cfg)
    np.testing.assert_array_equal(got, want)
    assert 0.1 < want.mean() < 0.95
    # a cloud away from the arm (its bounds miss every box) and a single point on the hand
    table = rng.uniform([0.3, -0.4, -0.01], [0.7, 0.4, 0.0], (500, 3)) + [0.0, 0.6, 0.0]
    assert not np.any([b.contains(table) for b in boxes])
    assert self_filter_mask(table, Q_ARM, width, cfg).all()
    hand = next(b for b in boxes if b.name == "hand")
    one = seg.transform_points(hand.T_b_box, (0.5 * (hand.lo_m + hand.hi_m))[None])
    assert not self_filter_mask(one, Q_ARM, width, cfg).any()
