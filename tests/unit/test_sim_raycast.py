"""Ray-cast depth: exact geometry on primitives, culling, meshes, and agreement with
PyBullet's TinyRenderer and the physics state in the simulated world."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from messages.camera_model import CameraConfig, DepthNoiseConfig, T_bc_from_look_at
from messages.se3 import exp_se3, inv, make_T, rot_x, rot_y
from robot_sim.bullet_world import ARM_JOINTS, SimWorld
from robot_sim.camera import backproject
from robot_sim.raycast import (
    CameraRays,
    RaycastRenderer,
    Shape,
    UnsupportedShape,
    box_mesh,
    load_mesh_file,
)
from tests.support.configs import sim_config

# A non-square, off-centre pinhole so the pixel-centre convention is really exercised.
K_TEST = np.array([[60.0, 0.0, 31.3], [0.0, 55.0, 24.1], [0.0, 0.0, 1.0]])
# Arm joint goal (rad) that puts the hand in the fixed camera's view (test data, from IK).
Q_ARM_IN_VIEW = np.array([0.067, 0.102, 0.225, -2.299, -0.034, 2.399, 1.101])
QUIET = CameraConfig(noise=DepthNoiseConfig.perfect())
QUIET_TINY = CameraConfig(camera_id="tiny", noise=DepthNoiseConfig.perfect(), renderer="tiny")


def _rays(near: float = 0.05, far: float = 5.0) -> CameraRays:
    return CameraRays(K_TEST, 64, 48, near, far)


def _to(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


def _points_b(depth: np.ndarray, T_bc: np.ndarray) -> np.ndarray:
    return _to(T_bc, backproject(depth, K_TEST))


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(a, b, equal_nan=True))


# ------------------------------------------------------------- exact geometry
def test_plane_at_known_distance_backprojects_onto_it() -> None:
    slab = Shape(0, "box", np.eye(4), (10.0, 10.0, 0.02))  # top face at z = +0.01 in its frame
    r = RaycastRenderer([slab], 1)
    rng = np.random.default_rng(0)
    for _ in range(5):
        T_bl = make_T(rot_x(rng.uniform(-0.5, 0.5)) @ rot_y(rng.uniform(-0.5, 0.5)), rng.normal(0, 0.3, 3))
        n_b, top_b = T_bl[:3, 2], T_bl[:3, 3] + 0.01 * T_bl[:3, 2]
        tilt = rot_x(np.pi + rng.uniform(-0.4, 0.4)) @ rot_y(rng.uniform(-0.4, 0.4))
        T_bc = T_bl @ make_T(tilt, [0.0, 0.0, 0.01 + rng.uniform(0.4, 1.2)])
        img = r.render(T_bl[None], _rays(), T_bc)
        assert np.isfinite(img.depth_m).all() and (img.slot == 0).all()
        p_b = _points_b(img.depth_m, T_bc)
        np.testing.assert_allclose((p_b - top_b) @ n_b, 0.0, atol=2e-6)
        # |cos| of the incidence angle: the unit ray against the plane normal
        d_b = (p_b - T_bc[:3, 3]) / np.linalg.norm(p_b - T_bc[:3, 3], axis=1, keepdims=True)
        np.testing.assert_allclose(img.cos_incidence.ravel(), np.abs(d_b @ n_b), atol=1e-5)
    # fronto-parallel at a known distance: the z depth is that distance at every pixel
    T_bc = make_T(rot_x(np.pi), [0.0, 0.0, 1.51])
    img = r.render(np.eye(4)[None], _rays(), T_bc)
    np.testing.assert_allclose(img.depth_m, 1.5, atol=1e-6)
    np.testing.assert_allclose(
        img.cos_incidence, np.abs(1.0 / np.linalg.norm(_rays().dirs_c, axis=2)), atol=1e-6
    )


@pytest.mark.parametrize("kind", ["sphere", "cylinder", "capsule"])
def test_curved_primitives_within_tessellation_error(kind: str) -> None:
    r_m, len_m = 0.08, 0.2
    size = (r_m,) if kind == "sphere" else (len_m, r_m)
    T_bl = make_T(rot_y(np.pi / 2), [0.0, 0.0, 0.5])  # axis along base x, 0.5 m ahead
    rend = RaycastRenderer([Shape(0, kind, np.eye(4), size)], 1)
    T_bc = np.eye(4)
    img = rend.render(T_bl[None], _rays(), T_bc)
    p_l = _to(inv(T_bl), _points_b(img.depth_m, T_bc))
    if kind == "sphere":
        dist = np.linalg.norm(p_l, axis=1)
    elif kind == "cylinder":
        dist = np.linalg.norm(p_l[:, :2], axis=1)
        side = np.abs(p_l[:, 2]) < 0.5 * len_m - 1e-4
        assert side.sum() > 50
        np.testing.assert_allclose(np.abs(p_l[~side, 2]), 0.5 * len_m, atol=1e-5)  # caps
        dist = dist[side]
    else:
        z = np.clip(p_l[:, 2], -0.5 * len_m, 0.5 * len_m)
        dist = np.linalg.norm(p_l - np.column_stack([0 * z, 0 * z, z]), axis=1)
    assert len(dist) > 100
    assert np.all(dist <= r_m + 1e-5) and np.all(dist >= r_m * (1.0 - 0.005))


def _box_obj(path: Path, extents_m: tuple[float, float, float]) -> str:
    """The same closed box as a triangle mesh file (so it goes through the BVH)."""
    V, F = box_mesh(extents_m)
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()] + [
        f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F
    ]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def _box_depth_f64(T_xc: np.ndarray, half_m: np.ndarray, cam: CameraRays) -> np.ndarray:
    """Float64 slab-method z depth of a box (frame x, camera pose T_xc); NaN = miss."""
    v, u = np.mgrid[0 : cam.height_px, 0 : cam.width_px]
    d = np.stack([(u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1], np.ones(u.shape)], -1)
    D, o = d.reshape(-1, 3) @ T_xc[:3, :3].T, T_xc[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half_m - o) / D, (half_m - o) / D
    t_in, t_out = np.fmax.reduce(np.minimum(t1, t2), 1), np.fmin.reduce(np.maximum(t1, t2), 1)
    t = np.where(t_in > 0.0, t_in, t_out)
    return np.where((t_in <= t_out) & (t_out > 0.0), t, np.nan).reshape(u.shape)


def test_box_slots_are_analytic_and_match_the_box_mesh(tmp_path: Path) -> None:
    """A slot made of a box is intersected analytically: it agrees with the BVH cast of the
    same box mesh (camera outside, inside, and the box reaching behind the camera) and is
    closer than it to a float64 ray / box intersection."""
    rng = np.random.default_rng(11)
    K = np.array([[300.0, 0.0, 159.7], [0.0, 290.0, 121.3], [0.0, 0.0, 1.0]])
    cam = CameraRays(K, 320, 240, 0.01, 10.0)
    n_hits = n_diff = 0
    for i in range(16):
        ext = tuple(rng.uniform(0.05, 1.5, 3))
        if i == 0:  # a table seen from just above it: corners behind the camera
            ext = (1.4, 1.4, 0.05)
        T_ls = exp_se3(rng.normal(0.0, 0.3, 6))
        analytic = RaycastRenderer([Shape(0, "box", T_ls, ext)], 1)
        mesh = RaycastRenderer([Shape(0, "mesh", T_ls, mesh_path=_box_obj(tmp_path / f"b{i}.obj", ext))], 1)
        T_bl = exp_se3(rng.normal(0.0, 0.5, 6))
        T_bx = T_bl @ T_ls
        if i == 0:
            T_bc = T_bx @ make_T(rot_x(-0.6 * np.pi), [0.0, 0.0, 0.15])
        elif i % 4 == 1:  # inside the box: every ray leaves through a back face
            T_bc = T_bx @ exp_se3(np.r_[rng.normal(0, 1, 3), 0.2 * rng.uniform(-1, 1, 3) * ext])
        else:
            c0 = T_bx[:3, 3]
            T_bc = T_bc_from_look_at(c0 + rng.normal(0, 1.5, 3), c0 + rng.normal(0, 0.2, 3), [0, 0, 1])
        a, b = analytic.render(T_bl[None], cam, T_bc), mesh.render(T_bl[None], cam, T_bc)
        assert _same(a.depth_m, analytic.render(T_bl[None], cam, T_bc, cull=False).depth_m)
        truth = _box_depth_f64(inv(T_bx) @ T_bc, 0.5 * np.array(ext), cam)
        fa, fb = np.isfinite(a.depth_m), np.isfinite(b.depth_m)
        n_hits, n_diff = n_hits + fa.sum(), n_diff + (fa != fb).sum()
        both = fa & fb & np.isfinite(truth)
        np.testing.assert_allclose(a.depth_m[both], b.depth_m[both], rtol=3e-5)
        np.testing.assert_allclose(a.depth_m[both], truth[both], rtol=2e-6)  # Embree: ~6e-6
        np.testing.assert_allclose(a.cos_incidence[both], b.cos_incidence[both], atol=1e-5)
        assert np.array_equal(a.slot == 0, fa)
    assert n_hits > 200_000 and n_diff <= 1e-4 * n_hits  # silhouettes: measured 0 differ


def test_concurrent_renders_equal_sequential_ones() -> None:
    rng = np.random.default_rng(5)
    shapes, T_b_links = _random_scene(rng)
    shapes.append(Shape(len(shapes), "box", np.eye(4), (3.0, 3.0, 0.05)))  # an analytic floor
    T_b_links = np.concatenate([T_b_links, make_T(None, [0.0, 0.0, -0.8])[None]])
    r = RaycastRenderer(shapes, len(T_b_links))
    cams = [T_bc_from_look_at(rng.normal(0, 1.5, 3), rng.normal(0, 0.2, 3), [0, 0, 1]) for _ in range(6)]
    sizes = [(64, 48), (96, 80), (40, 30)]
    rays = [CameraRays(K_TEST * [[w / 64], [h / 48], [1]], w, h, 0.01, 5.0) for w, h in sizes]
    jobs = [(rays[i % 3], T_bc) for i, T_bc in enumerate(cams)]
    expect = [r.render(T_b_links, c, T_bc) for c, T_bc in jobs]
    got: dict[int, list] = {}

    def work(k: int) -> None:
        got[k] = [r.render(T_b_links, c, T_bc) for _ in range(5) for c, T_bc in jobs[k::2]]

    threads = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for k in range(2):
        for img, ref in zip(got[k], expect[k::2] * 5, strict=True):
            assert _same(img.depth_m, ref.depth_m) and _same(img.cos_incidence, ref.cos_incidence)
            assert _same(img.slot, ref.slot)
    assert sum(np.isfinite(e.depth_m).sum() for e in expect) > 3000


# ----------------------------------------------------------- culling, frames
def _random_scene(rng: np.random.Generator, n: int = 6) -> tuple[list[Shape], np.ndarray]:
    shapes, poses = [], []
    kinds = [
        ("box", (0.3, 0.2, 0.1)),
        ("sphere", (0.1,)),
        ("cylinder", (0.3, 0.05)),
        ("capsule", (0.2, 0.04)),
    ]
    for i in range(n):
        kind, size = kinds[i % len(kinds)]
        T_ls = exp_se3(rng.normal(0.0, 0.3, 6) * [1, 1, 1, 0.1, 0.1, 0.1])
        shapes.append(Shape(i, kind, T_ls, size))
        poses.append(exp_se3(np.r_[rng.normal(0, 1, 3), rng.uniform(-0.6, 0.6, 3)]))
    return shapes, np.array(poses)


def test_culled_render_equals_brute_force() -> None:
    rng = np.random.default_rng(7)
    shapes, T_b_links = _random_scene(rng)
    r = RaycastRenderer(shapes, len(T_b_links))
    cams = [T_bc_from_look_at(rng.normal(0, 1.5, 3), rng.normal(0, 0.2, 3), [0, 0, 1]) for _ in range(8)]
    # cameras inside / right next to a shape's bounding box (boxes straddling z_c = 0)
    for k in range(3):
        cams.append(T_b_links[k] @ shapes[k].T_ls @ make_T(rot_x(0.3 * k), [0.0, 0.02, 0.0]))
    hits = 0
    for T_bc in cams:
        a = r.render(T_b_links, _rays(near=0.01), T_bc)
        b = r.render(T_b_links, _rays(near=0.01), T_bc, cull=False)
        assert _same(a.depth_m, b.depth_m) and _same(a.cos_incidence, b.cos_incidence)
        assert _same(a.slot, b.slot)
        hits += np.isfinite(a.depth_m).sum()
    assert hits > 3000


def test_render_is_invariant_to_moving_world_and_camera_together() -> None:
    rng = np.random.default_rng(3)
    shapes, T_b_links = _random_scene(rng)
    r = RaycastRenderer(shapes, len(T_b_links))
    c0 = T_b_links[0][:3, 3]
    T_bc = T_bc_from_look_at(c0 + [0.4, 0.15, 0.25], c0, [0, 0, 1])
    a = r.render(T_b_links, _rays(), T_bc)
    G = exp_se3(np.array([0.3, -0.2, 1.0, 0.5, -0.4, 0.2]))
    b = r.render(G @ T_b_links, _rays(), G @ T_bc)
    assert np.isfinite(a.depth_m).sum() > 300
    assert np.mean(np.isfinite(a.depth_m) == np.isfinite(b.depth_m)) > 0.998  # silhouette ulps
    both = np.isfinite(a.depth_m) & np.isfinite(b.depth_m) & (a.slot == b.slot)
    np.testing.assert_allclose(a.depth_m[both], b.depth_m[both], atol=2e-5)


def test_near_surfaces_block_and_give_no_return_far_ones_none() -> None:
    wall = Shape(0, "box", np.eye(4), (4.0, 4.0, 0.02))
    card = Shape(1, "box", np.eye(4), (0.2, 0.2, 0.002))
    r = RaycastRenderer([wall, card], 2)
    # wall 1 m ahead (face at 0.99), a card 3 cm ahead covering the left of the image
    poses = np.array([make_T(None, [0, 0, 1.0]), make_T(None, [-0.1, 0, 0.03])])
    img = r.render(poses, _rays(near=0.05), np.eye(4))
    u = np.arange(64)
    left = (u - K_TEST[0, 2]) / K_TEST[0, 0] * 0.03 < -0.001  # rays that meet the card
    right = (u - K_TEST[0, 2]) / K_TEST[0, 0] * 0.03 > 0.001
    assert np.isnan(img.depth_m[:, left]).all() and (img.slot[:, left] == -1).all()
    np.testing.assert_allclose(img.depth_m[:, right], 0.99, atol=1e-6)
    assert np.isnan(r.render(poses, _rays(far=0.9), np.eye(4)).depth_m).all()  # wall beyond far


# -------------------------------------------------------------- mesh loading
def test_obj_loader_triangulates_polygons(tmp_path: Path) -> None:
    path = tmp_path / "quad.obj"
    path.write_text(
        "o a\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n"
        "f 1/1/1 2/1/1 3/1/1 4/1/1\nl 1 2\nv 0 0 1\nf -1 -5 -4\n"
    )
    V, F = load_mesh_file(path)
    assert V.shape == (5, 3)
    np.testing.assert_array_equal(F, [[0, 1, 2], [0, 2, 3], [4, 0, 1]])
    r = RaycastRenderer([Shape(0, "mesh", np.eye(4), mesh_path=str(path), scale=(2.0, 2.0, 1.0))], 1)
    img = r.render(make_T(None, [-1.0, -1.0, 1.0])[None], _rays(), np.eye(4))
    np.testing.assert_allclose(img.depth_m[np.isfinite(img.depth_m)], 1.0, atol=1e-6)
    assert np.isfinite(img.depth_m).mean() > 0.5


def test_unreadable_visual_mesh_falls_back_to_collision_shapes(tmp_path: Path) -> None:
    dae = tmp_path / "link.dae"
    dae.write_text("<COLLADA/>")
    vis = [Shape(0, "mesh", np.eye(4), mesh_path=str(dae)), Shape(1, "sphere", np.eye(4), (0.1,))]
    col = [Shape(0, "box", make_T(None, [0.0, 0.0, 0.5]), (4.0, 4.0, 0.1))]
    r = RaycastRenderer(vis, 2, fallback=col)
    assert r.fallback_slots == (0,)
    img = r.render(
        np.array([np.eye(4), make_T(None, [0, 0, -9.0])]), _rays(), make_T(rot_x(np.pi), [0, 0, 2])
    )
    np.testing.assert_allclose(img.depth_m, 2.0 - 0.55, atol=1e-6)  # top of the box
    with pytest.raises(UnsupportedShape, match="no fallback"):
        RaycastRenderer(vis, 2)
    with pytest.raises(UnsupportedShape, match="not supported"):
        RaycastRenderer([Shape(0, "plane", np.eye(4), (0, 0, 1))], 1)
    with pytest.raises(ValueError, match="slot 3 outside"):
        RaycastRenderer([Shape(3, "sphere", np.eye(4), (0.1,))], 2)
    with pytest.raises(ValueError, match=r"must be \(2, 4, 4\)"):
        r.render(np.eye(4)[None], _rays(), np.eye(4))
    with pytest.raises(ValueError, match="near < far"):
        CameraRays(K_TEST, 64, 48, 1.0, 0.5)


# ------------------------------------------------------------ the sim world
def _move_arm(w: SimWorld, q_goal: np.ndarray, duration_s: float = 2.0) -> None:
    q_now = w.joint_state().positions[:7]
    w.start_trajectory(ARM_JOINTS, np.linspace(q_now, q_goal, 11)[1:], np.linspace(0, duration_s, 11)[1:])
    while w.trajectory_state().state == "executing":
        w.step()
    assert w.trajectory_state().state == "succeeded"


def _inner(depth: np.ndarray, jump: float = 0.05) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood is hit and spans less than ``jump`` x depth (not a
    depth edge; a grazing table changes by ~1 cm per pixel far away)."""
    z = np.pad(depth.astype(float), 1, constant_values=np.inf)
    H, W = depth.shape
    nb = np.stack([z[1 + dv : 1 + dv + H, 1 + du : 1 + du + W] for dv in (-1, 0, 1) for du in (-1, 0, 1)])
    nb = np.where(np.isnan(nb), np.inf, nb)
    with np.errstate(invalid="ignore"):
        return np.isfinite(nb).all(0) & (nb.max(0) - nb.min(0) < jump * depth)


def _robot_pixels(w: SimWorld, depth: np.ndarray, T_bc: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels whose point is neither on the table top nor near the box: the arm."""
    v, u = np.nonzero(np.isfinite(depth))
    z = depth[v, u]
    p_b = _to(T_bc, np.column_stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z]))
    near_box = np.all(np.abs(p_b - w.object_poses()["box_a"][:3, 3]) < 0.08, axis=1)
    mask = np.zeros(depth.shape, bool)
    mask[v, u] = (p_b[:, 2] > 0.01) & ~near_box
    return mask


@pytest.mark.parametrize("q_goal", [None, Q_ARM_IN_VIEW], ids=["home", "arm_in_view"])
def test_raycast_agrees_with_tiny_renderer_and_shows_the_arm(q_goal: np.ndarray | None) -> None:
    with SimWorld(sim_config(cameras=(QUIET, QUIET_TINY), settle_s=0.2)) as w:
        if q_goal is not None:
            _move_arm(w, q_goal)
        snap = w.snapshot()
        ray, tiny = w.render_depth("fixed", snap), w.render_depth("tiny", snap)
        robot = _robot_pixels(w, ray.depth_m, ray.T_bc, ray.K)
    assert ray.stamp_s == tiny.stamp_s == snap.stamp_s
    zr, zt = ray.depth_m, tiny.depth_m
    assert np.mean(np.isfinite(zr) != np.isfinite(zt)) < 0.002  # silhouettes agree
    both = _inner(zt) & np.isfinite(zr)
    assert both.sum() > 0.8 * zr.size
    assert np.max(np.abs(zr[both] - zt[both])) < 1e-4  # measured ~2 um (same rays, same meshes)
    assert robot.sum() > (5000 if q_goal is not None else 1000)  # the arm is drawn
    np.testing.assert_allclose(zr[robot & both], zt[robot & both], atol=1e-4)
    c = ray.cos_incidence
    assert np.array_equal(np.isfinite(c), np.isfinite(zr)) and np.nanmax(c) <= 1.0 and np.nanmin(c) >= 0.0
    assert tiny.cos_incidence is None


def test_frame_renders_the_snapshot_not_the_later_state() -> None:
    with SimWorld(sim_config(cameras=(QUIET,), settle_s=0.2)) as w:
        snap = w.snapshot()
        before = w.render_depth("fixed", snap)
        robot_before = _robot_pixels(w, before.depth_m, before.T_bc, before.K)
        _move_arm(w, Q_ARM_IN_VIEW)
        assert w.time_s > snap.stamp_s
        late = w.render_depth("fixed", snap)  # physics moved on; the frame is still the snapshot
        now = w.render_depth("fixed")
        robot_now = _robot_pixels(w, now.depth_m, now.T_bc, now.K)
        # a render on another thread while this thread keeps stepping the physics
        out = {}
        th = threading.Thread(target=lambda: out.setdefault("f", w.render_depth("fixed", snap)))
        th.start()
        _move_arm(w, np.asarray(w.cfg.hardware.arm.home_q_rad))
        th.join()
    assert late.stamp_s == before.stamp_s == snap.stamp_s and now.stamp_s > snap.stamp_s
    assert _same(late.depth_m, before.depth_m) and _same(out["f"].depth_m, before.depth_m)
    arm_moved_in = robot_now & ~robot_before
    assert arm_moved_in.sum() > 4000
    moved = np.abs(np.nan_to_num(now.depth_m) - np.nan_to_num(before.depth_m)) > 0.01
    assert moved[arm_moved_in].mean() > 0.95


def test_scene_shapes_collision_frames_are_in_link_frames() -> None:
    with SimWorld(sim_config(cameras=(QUIET,), settle_s=0.0)) as w:
        visual, collision, n_slots = w.scene_shapes()
        snap = w.snapshot()
    assert snap.T_b_links.shape == (n_slots, 4, 4) and not snap.T_b_links.flags.writeable
    vis_T = {s.slot: s.T_ls for s in visual if s.kind == "mesh" and "franka_panda" in s.mesh_path}
    col_T = {s.slot: s.T_ls for s in collision if s.kind == "mesh" and "franka_panda" in s.mesh_path}
    assert len(vis_T) == 11 and len(col_T) >= 11
    # panda.urdf gives visual and collision meshes the same origin in every link
    for slot, T in vis_T.items():
        np.testing.assert_allclose(col_T[slot], T, atol=1e-9)
