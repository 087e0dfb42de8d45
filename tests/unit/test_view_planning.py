"""Next-best view for the wrist camera: camera convention, information model, ranking, reasons."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np
import pytest

from grasp_executor.config import ExecutorConfig
from grasp_executor.planning_scene import PlanningScene
from grasp_executor.view_planning import (
    DEFAULT_WRIST_CAMERA,
    ViewCamera,
    ViewPlanner,
    ViewPlanningConfig,
    candidate_camera_poses,
    information_matrix,
    mesh_is_convex,
    point_to_plane_jacobian,
    visible_samples,
)
from messages.objects import load_object_model
from messages.se3 import exp_se3, inv, make_T
from tests.support.configs import sim_config

BOX = load_object_model("box_a")
T_BO = make_T(None, [0.5, 0.0, 0.055])  # box_a upright, x_o = x_b
# Top-down grasps (z_g = -z_o), TCP 25 mm below the top face, closing along x_o or y_o.
T_OG_X = make_T(np.column_stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]), [0.0, 0.0, 0.03])
T_OG_Y = make_T(np.column_stack([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]), [0.0, 0.0, 0.03])
SMALL = dict(distances_m=(0.35,), elevations_deg=(40.0, 65.0), n_azimuths=8)


def _cov(sigma_t: tuple[float, float, float], sigma_r: float = 0.02) -> np.ndarray:
    return np.diag([sigma_r**2] * 3 + [s**2 for s in sigma_t])


@pytest.fixture(scope="module")
def scene() -> Iterator[PlanningScene]:
    with PlanningScene(ExecutorConfig()) as sc:
        sc.set_object("box_a", BOX, T_BO)
        yield sc


@pytest.fixture(scope="module")
def q_home(scene: PlanningScene) -> np.ndarray:
    return np.asarray(scene.cfg.home_q_rad, dtype=float)


def _axis_o(T_bc: np.ndarray) -> np.ndarray:
    return T_BO[:3, :3].T @ T_bc[:3, 2]  # optical axis in the object frame


# ------------------------------------------------------------------------- camera convention
def test_view_camera_is_the_scenario_camera_model() -> None:
    """View planning predicts with the simulator's own camera model (messages.camera_model): the
    same intrinsics, mount, depth range and depth std as the scenario's wrist camera."""
    from messages.camera_model import CameraConfig, T_from_xyz_rpy, depth_sigma_total_m, intrinsics

    sim = CameraConfig(camera_id="wrist", mount="panda_hand", fov_y_deg=58.0, mount_rpy_rad=(0.05, -0.1, 0.2))
    cam = ViewCamera.of(sim)
    assert cam.mount_link == "panda_hand" and (cam.width_px, cam.height_px) == (sim.width_px, sim.height_px)
    np.testing.assert_allclose(cam.K, intrinsics(sim), atol=1e-12)
    np.testing.assert_allclose(cam.T_link_c, T_from_xyz_rpy(sim.mount_xyz_m, sim.mount_rpy_rad), atol=1e-12)
    assert cam.min_depth_m == max(sim.near_m, sim.noise.min_range_m)
    assert cam.max_depth_m == min(sim.far_m, sim.noise.max_range_m)
    z = np.linspace(0.2, 1.5, 14)
    np.testing.assert_allclose(cam.sigma_z_m(z), depth_sigma_total_m(z, sim.noise, cam.K[0, 0]), rtol=1e-12)
    assert DEFAULT_WRIST_CAMERA.mount == "panda_hand"
    with pytest.raises(ValueError, match="fixed in the world"):
        ViewCamera.of(CameraConfig())


def test_camera_pose_and_pixel_count_match_the_simulator(scene: PlanningScene) -> None:
    """Drive the simulated arm to a planned view; render its wrist camera; count the box."""
    from messages.camera_model import CameraConfig, DepthNoiseConfig
    from robot_sim.bullet_world import ARM_JOINTS, SimWorld
    from robot_sim.camera import backproject

    cam = CameraConfig(camera_id="wrist", mount="panda_hand", noise=DepthNoiseConfig.perfect())
    exact = ViewPlanner(scene, ViewPlanningConfig(min_incidence_cos=0.0, n_surface_samples=20000, **SMALL))
    with SimWorld(sim_config(cameras=(cam,), settle_s=0.2)) as w, PlanningScene(ExecutorConfig()) as sc:
        T_bo = w.object_poses()["box_a"]
        sc.set_object("box_a", BOX, T_bo)
        vp = ViewPlanner(sc, ViewPlanningConfig(**SMALL))
        q0 = w.joint_state().positions[:7]
        np.testing.assert_allclose(vp.camera_pose(q0), w.camera_calibration("wrist")[1], atol=1e-6)
        best = vp.plan(T_bo, _cov((0.008, 0.001, 0.001)), BOX, T_OG_X, q0).best
        w.start_trajectory(ARM_JOINTS, np.linspace(q0, best.q, 11)[1:], np.linspace(0.0, 2.0, 11)[1:])
        while w.trajectory_state().state == "executing":
            w.step()
        w.step(60)
        T_bc, frame = w.camera_calibration("wrist")[1], w.render_depth("wrist")
    np.testing.assert_allclose(T_bc, best.T_bc, atol=1e-4)  # the arm went where the view said
    p_b = backproject(frame.depth_m, frame.K) @ T_bc[:3, :3].T + T_bc[:3, 3]
    p_o = (p_b - T_bo[:3, 3]) @ T_bo[:3, :3]
    on_box = np.all(np.abs(p_o) < np.asarray(BOX.extent_m) / 2 + 0.002, axis=1) & (p_b[:, 2] > 0.002)
    predicted = exact.view_information(T_bc, T_bo, BOX)[2]
    assert on_box.sum() > 2000
    assert predicted == pytest.approx(on_box.sum(), rel=0.05)


# -------------------------------------------------------------------------------- information
def test_jacobian_matches_a_numerical_derivative() -> None:
    rng = np.random.default_rng(0)
    x, n = rng.normal(size=(5, 3)) * 0.05, rng.normal(size=(5, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    q = x + 0.001 * rng.normal(size=x.shape)  # model points on the planes

    def residual(xi: np.ndarray) -> np.ndarray:  # T_co = T_hat exp(xi): x -> exp(-xi) x
        T = inv(exp_se3(xi))
        return np.einsum("ij,ij->i", n, x @ T[:3, :3].T + T[:3, 3] - q)

    h = 1e-6
    num = np.column_stack([(residual(h * e) - residual(-h * e)) / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(point_to_plane_jacobian(x, n), num, atol=1e-8)


def test_information_is_psd_and_grows_with_the_visible_samples(scene: PlanningScene) -> None:
    cfg = ViewPlanningConfig(pooled_residual=False)
    vp = ViewPlanner(scene, cfg)
    # Looking at the box centre from 0.35 m, 40 deg up, azimuth 135 deg: two side faces and the top.
    T_bc = next(
        T
        for T, p in candidate_camera_poses(T_BO[:3, 3], np.eye(3), ViewPlanningConfig(**SMALL))
        if p["elevation_rad"] < 0.8 and abs(p["azimuth_rad"] - 3.0 * np.pi / 4.0) < 1e-9
    )
    K = vp.camera.K
    prev_H, prev_n = None, None
    for width in (320, 70, 40, 20):  # crop the image around its centre: fewer samples seen
        off = (vp.camera.width_px - width) / 2.0
        cam = dataclasses.replace(
            DEFAULT_WRIST_CAMERA, width_px=width, intrinsics_px=(K[0, 0], K[1, 1], K[0, 2] - off, K[1, 2])
        )
        sub = ViewPlanner(scene, cfg, cam)
        H, n_vis, _ = sub.view_information(T_bc, T_BO, BOX)
        assert np.min(np.linalg.eigvalsh(H)) >= -1e-9 * np.max(np.abs(H))
        if prev_H is not None:
            assert n_vis < prev_n
            assert np.min(np.linalg.eigvalsh(prev_H - H)) >= -1e-9 * np.max(np.abs(prev_H))  # Loewner
        prev_H, prev_n = H, n_vis
    assert prev_n > 0
    H_full = vp.view_information(T_bc, T_BO, BOX)[0]
    assert np.linalg.matrix_rank(H_full, tol=1e-6 * np.max(H_full)) == 6  # three faces: all of SE(3)
    with pytest.raises(ValueError, match="weights"):
        information_matrix(np.zeros((2, 3)), np.zeros((2, 3)), np.array([1.0, -1.0]))


def test_self_occlusion_only_for_non_convex_meshes(scene: PlanningScene) -> None:
    mug = load_object_model("mug")
    assert mesh_is_convex(*BOX.mesh()) and not mesh_is_convex(*mug.mesh())
    vp = ViewPlanner(scene)
    x, n, a, convex = vp.samples(mug)
    assert not convex
    T_co = inv(
        make_T(np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]), [-0.35, 0.0, 0.0])
    )
    seen, _ = visible_samples(T_co, x, n, a, vp.cfg, vp.camera, convex=False)
    culled, _ = visible_samples(T_co, x, n, a, vp.cfg, vp.camera, convex=True)
    assert seen.sum() < culled.sum() and not np.any(seen & ~culled)  # the z-buffer only removes


# ------------------------------------------------------------------------------------ ranking
@pytest.mark.parametrize(("axis", "T_og"), [(0, T_OG_X), (1, T_OG_Y)])
def test_the_chosen_view_sees_the_face_that_constrains_the_uncertain_axis(
    scene: PlanningScene, q_home: np.ndarray, axis: int, T_og: np.ndarray
) -> None:
    """Seen from one side only: 8 mm along the unseen axis of o, which the grasp closes along."""
    sig = [0.001, 0.001, 0.001]
    sig[axis] = 0.008
    # info_scale shrinks one frame's information to the prior's order, so the score measures
    # how well a face is seen, not just whether it is (one full frame resolves any seen face).
    cfg = ViewPlanningConfig(info_scale=1e-4, near_best_fraction=0.0, **SMALL)
    plan = ViewPlanner(scene, cfg).plan(T_BO, _cov(tuple(sig)), BOX, T_og, q_home)
    best = plan.best
    d = _axis_o(best.T_bc)
    assert abs(d[axis]) > 0.4 and abs(d[axis]) >= abs(d[1 - axis]) - 1e-9, d
    vp = ViewPlanner(scene, cfg)
    x, n, a, _ = vp.samples(BOX)
    seen, _ = visible_samples(
        inv(best.T_bc) @ T_BO, x, n, a, cfg, ViewCamera.of(DEFAULT_WRIST_CAMERA), T_bo=T_BO
    )
    assert np.mean(np.abs(n[seen, axis]) > 0.99) > 0.25  # a good part of what it sees is that face
    assert best.std_post_g[4] < 0.5 * best.std_prior_g[4]  # y_g = the uncertain axis of o
    blind = [v for v in plan.ranked if abs(_axis_o(v.T_bc)[axis]) < 0.05]
    assert blind and all(v.std_post_g[4] > 0.9 * v.std_prior_g[4] for v in blind)  # face edge-on
    assert all(a.score >= b.score for a, b in zip(plan.ranked, plan.ranked[1:], strict=False))


def test_near_best_views_prefer_the_least_joint_travel(scene: PlanningScene, q_home: np.ndarray) -> None:
    plan = ViewPlanner(scene, ViewPlanningConfig(**SMALL)).plan(
        T_BO, _cov((0.008, 0.001, 0.001)), BOX, T_OG_X, q_home
    )
    top = plan.ranked[0].score
    near = [v for v in plan.ranked if v.score >= 0.95 * top]
    assert len(near) >= 2 and plan.best.travel_rad == min(v.travel_rad for v in near)


def test_unreachable_and_too_close_views_are_rejected_with_reasons(
    scene: PlanningScene, q_home: np.ndarray
) -> None:
    cfg = ViewPlanningConfig(distances_m=(0.15, 0.35, 1.5), elevations_deg=(-10.0, 50.0), n_azimuths=6)
    plan = ViewPlanner(scene, cfg).plan(T_BO, _cov((0.008, 0.001, 0.001)), BOX, T_OG_X, q_home)
    reasons = [v.reason for v in plan.rejected]
    assert plan.ranked and all(reasons)
    assert all(v.reason.startswith("too close") for v in plan.rejected if v.params["distance_m"] == 0.15)
    assert any("minimum range 0.20 m" in r for r in reasons)
    assert any("below the minimum height above the table" in r for r in reasons)
    far = [v.reason for v in plan.rejected if v.params["distance_m"] == 1.5 and v.params["elevation_rad"] > 0]
    assert far and all(r.startswith(("out of reach", "no IK solution", "in collision")) for r in far)
    for v in plan.ranked:  # reachable: IK verified by FK, collision-free with the fingers open
        assert v.params["distance_m"] == 0.35 and v.q is not None and not v.reason
        e_t, e_r = scene.pose_error(v.T_bg, v.q)
        assert e_t <= 1e-4 and e_r <= np.radians(0.1)
        assert not scene.in_collision(v.q, scene.cfg.gripper_open_width_m)
        np.testing.assert_allclose(ViewPlanner(scene, cfg).camera_pose(v.q), v.T_bc, atol=2e-4)


def test_deterministic_with_a_seed(scene: PlanningScene, q_home: np.ndarray) -> None:
    cov = _cov((0.008, 0.001, 0.001))

    def run(seed: int):
        return ViewPlanner(scene, ViewPlanningConfig(seed=seed, **SMALL)).plan(T_BO, cov, BOX, T_OG_X, q_home)

    a, b, c = run(3), run(3), run(4)
    assert [v.params for v in a.ranked] == [v.params for v in b.ranked]
    for u, v in zip(a.ranked + a.rejected, b.ranked + b.rejected, strict=True):
        np.testing.assert_array_equal(u.H, v.H)
        assert u.score == v.score and u.reason == v.reason
        if u.q is not None:
            np.testing.assert_array_equal(u.q, v.q)
    assert not np.array_equal(a.ranked[0].H, next(v.H for v in c.ranked if v.params == a.ranked[0].params))


def test_bad_input_is_refused(scene: PlanningScene, q_home: np.ndarray) -> None:
    vp = ViewPlanner(scene, ViewPlanningConfig(**SMALL))
    with pytest.raises(ValueError, match="positive definite"):
        vp.plan(T_BO, -_cov((0.008, 0.001, 0.001)), BOX, T_OG_X, q_home)
    with pytest.raises(ValueError, match="4x4"):
        vp.plan(np.eye(3), _cov((0.008, 0.001, 0.001)), BOX, T_OG_X, q_home)
    with pytest.raises(ValueError, match="elevations_deg"):
        ViewPlanningConfig(elevations_deg=(90.0,))
    with pytest.raises(ValueError, match="axis_weights"):
        ViewPlanningConfig(axis_weights=(0.0,) * 6)
    with pytest.raises(ValueError, match="mount link"):
        ViewPlanner(
            scene, ViewPlanningConfig(), dataclasses.replace(DEFAULT_WRIST_CAMERA, mount="panda_elbow")
        )
