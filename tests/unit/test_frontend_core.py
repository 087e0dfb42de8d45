"""FrontEnd.process on ray-cast synthetic depth frames (Open3D RaycastingScene, test only).

Scene: table top z = 0 in the base frame, box_a standing on it, the shared default camera
(eye (1.05, 0, 0.55) looking at (0.5, 0, 0.05), 320x240, 45 deg vertical FOV), seeded
Gaussian depth noise of 1 mm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as pb
import pybullet_data
import pytest

from estimator.frontend.config import (
    ClusterConfig,
    FrontendConfig,
    GateConfig,
    PlaneConfig,
    WorkspaceConfig,
)
from estimator.frontend.core import (
    REASON_EMPTY_WORKSPACE,
    REASON_NO_CLUSTER,
    REASON_NO_POINTS,
    REASON_NO_TABLE,
    REASON_TOO_FEW_POINTS,
    FrameResult,
    FrontEnd,
)
from estimator.frontend.registration import REASON_FREE_SPACE, REASON_HIGH_RMSE, REASON_LOW_FITNESS
from estimator.frontend.self_filter import PANDA_READY_Q
from messages.objects import load_obj_mesh, load_object_model
from messages.se3 import inv, make_T, quat_to_R, rot_x, rot_z
from tests.support.asserts import ROT_TOL_RAD, assert_pose_close
from tests.support.synthetic_scene import H_PX, TABLE, W_PX, box_mesh, camera, render

PANDA_URDF = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
MESH_DIR = PANDA_URDF.parent / "meshes" / "collision"


def box_pose(yaw_deg: float, x: float = 0.5, y: float = 0.0, z: float = 0.055) -> np.ndarray:
    return make_T(rot_z(np.deg2rad(yaw_deg)), (x, y, z))


@pytest.fixture(scope="module")
def model():
    return load_object_model("box_a")


@pytest.fixture(scope="module")
def frontend(model):
    return FrontEnd(FrontendConfig(), model)


def frame(model, T_bo, seed=0, table=True, extent=None):
    T_bc, K = camera()
    meshes = ([TABLE] if table else []) + [box_mesh(extent or model.extent_m, T_bo)]
    return render(meshes, T_bc, K, seed=seed), K, T_bc


@pytest.mark.parametrize(
    "yaw_deg,x,y",
    [(20, 0.5, 0.0), (35, 0.6, 0.15), (60, 0.4, -0.2), (-25, 0.55, 0.1), (120, 0.45, -0.05)]
    + [(80, 0.65, -0.15), (10, 0.5, 0.25), (0, 0.5, 0.0)],  # yaw 0: two faces edge-on
)
def test_recovers_known_poses(frontend, model, yaw_deg, x, y):
    T_bo = box_pose(yaw_deg, x, y)
    depth, K, T_bc = frame(model, T_bo, seed=int(abs(yaw_deg)))
    res = frontend.process(depth, K, T_bc)
    assert res.ok, res.reason
    obs = res.observation
    assert_pose_close(obs.T_bo, T_bo, model.symmetries)
    np.testing.assert_allclose(obs.T_bo, T_bc @ obs.T_co, atol=1e-12)
    assert obs.fitness > 0.9 and obs.correspondences > 500 and obs.view_support > 0.95
    assert obs.points_used == res.n_points["cluster"]
    np.testing.assert_allclose(obs.cov_co, obs.cov_co.T, atol=1e-15)
    assert np.linalg.eigvalsh(obs.cov_co).min() > 0
    stages = ["back_projection", "crop", "self_filter", "plane", "cluster", "init", "icp"]
    assert set(stages + ["covariance"]) <= set(res.timings_s)
    assert all(v >= 0 for v in res.timings_s.values())
    counts = [res.n_points[s] for s in stages[:5]]
    assert counts == sorted(counts, reverse=True)
    a, b, c, d = res.table_plane
    assert c > np.cos(np.deg2rad(1.0)) and abs(d) < 0.002  # the table z = 0


def test_empty_image_is_rejected(frontend, model):
    T_bc, K = camera()
    res = frontend.process(np.full((H_PX, W_PX), np.nan, np.float32), K, T_bc)
    assert res.observation is None and res.reason_code == REASON_NO_POINTS, res.reason
    # A camera looking away from the workspace: nothing survives the crop.
    cfg = FrontendConfig(workspace=WorkspaceConfig(x_min_m=2.0, x_max_m=3.0))
    depth, K, T_bc = frame(model, box_pose(30))
    res = FrontEnd(cfg, model).process(depth, K, T_bc)
    assert res.reason_code == REASON_EMPTY_WORKSPACE and res.n_points["crop"] == 0, res.reason


def test_table_without_object_has_no_cluster(frontend):
    T_bc, K = camera()
    res = frontend.process(render([TABLE], T_bc, K), K, T_bc)
    assert res.reason_code == REASON_NO_CLUSTER, res.reason
    assert res.table_plane is not None


def test_no_table_is_reported_not_guessed(model):
    depth, K, T_bc = frame(model, box_pose(30, z=0.2), table=False)
    res = FrontEnd(FrontendConfig(), model).process(depth, K, T_bc)
    assert res.reason_code == REASON_NO_TABLE and res.table_plane is None, res.reason
    # Opting out of the requirement still registers the floating box.
    cfg = FrontendConfig(plane=PlaneConfig(require_plane=False))
    res = FrontEnd(cfg, model).process(depth, K, T_bc)
    assert res.ok and res.table_plane is None, res.reason
    assert_pose_close(res.observation.T_bo, box_pose(30, z=0.2), model.symmetries)


def test_too_few_points_is_rejected(model):
    depth, K, T_bc = frame(model, box_pose(30))
    # ~8 mm spacing; the minimum not lowered for the model's size (min_points_view_fraction 0)
    cfg = FrontendConfig(
        pixel_stride=3, cluster=ClusterConfig(eps_m=0.025), gate=GateConfig(min_points_view_fraction=0.0)
    )
    res = FrontEnd(cfg, model).process(depth, K, T_bc)
    assert res.reason_code == REASON_TOO_FEW_POINTS, res.reason
    assert 30 <= res.n_points["cluster"] < cfg.gate.min_points
    # With the default fraction the minimum follows what the box covers at that stride (about
    # 1095 / 9 pixels at 0.8 m on average: 0.35 of it is below tracking's 60): it is found.
    cfg = FrontendConfig(pixel_stride=3, cluster=ClusterConfig(eps_m=0.025))
    res = FrontEnd(cfg, model).process(depth, K, T_bc)
    assert res.ok, res.reason
    assert res.n_points["cluster"] < cfg.gate.min_points
    assert_pose_close(res.observation.T_bo, box_pose(30), model.symmetries)


def test_wrong_object_fails_the_icp_gates(frontend, model):
    """A 60 mm cube passes the size check but cannot be fitted by the 50x70x110 box."""
    depth, K, T_bc = frame(model, make_T(rot_z(0.5), (0.5, 0.0, 0.03)), extent=(0.06,) * 3)
    res = frontend.process(depth, K, T_bc)
    assert res.observation is None
    # Its visible faces lie on the fitted box's faces (fitness ~1); the box's extra
    # volume is where the camera sees the table behind: a free-space violation.
    assert res.reason_code == REASON_FREE_SPACE, res.reason


def test_a_wrong_object_is_refused_whatever_the_ransac_seed(model):
    """The 60 mm cube over 16 RANSAC seeds of the global registration: never accepted. From the
    resting-pose guesses the box fitted the cube's faces lying on its side 10 mm above the table
    (3 of 60 seeds before a pose from them had to still lie on the table, init.rest_max_gap_m)."""
    fe = FrontEnd(FrontendConfig(), model)
    assert fe.cfg.init.rest_yaw_steps > 0
    depth, K, T_bc = frame(model, make_T(rot_z(0.5), (0.5, 0.0, 0.03)), extent=(0.06,) * 3)
    for k in range(16):
        fe._n_global = 7 * k
        res = fe.process(depth, K, T_bc)
        assert res.observation is None, (k, res.observation.T_bo)


def test_symmetry_follows_the_reference(frontend, model):
    T_bo = box_pose(40)
    depth, K, T_bc = frame(model, T_bo, seed=3)
    for S in (np.eye(4), *model.symmetries):
        ref = T_bo @ S @ make_T(rot_x(0.05))  # near one representative
        obs = frontend.process(depth, K, T_bc, T_bo_ref=ref).observation
        err = np.arccos(np.clip((np.trace(obs.T_bo[:3, :3].T @ (T_bo @ S)[:3, :3]) - 1) / 2, -1, 1))
        assert err < ROT_TOL_RAD
    # Without a reference: object z along base +z, then x along base +x.
    for seed in (4, 5):
        depth, K, T_bc = frame(model, box_pose(-140), seed=seed)
        R = frontend.process(depth, K, T_bc).observation.T_bo[:3, :3]
        assert R[2, 2] > 0.99 and R[0, 0] > 0


# --- a robot in the view: box held in the gripper, lifted, Panda rendered ----------------


def _panda_meshes(q_arm, finger_m):
    """Panda collision meshes placed by pybullet's own forward kinematics, frame b."""
    cid = pb.connect(pb.DIRECT)
    try:
        rid = pb.loadURDF(str(PANDA_URDF), useFixedBase=True, physicsClientId=cid)
        for j, q in enumerate(q_arm):
            pb.resetJointState(rid, j, q, physicsClientId=cid)
        for j in (9, 10):
            pb.resetJointState(rid, j, finger_m, physicsClientId=cid)
        meshes = [(*load_obj_mesh(MESH_DIR / "link0.obj"), np.eye(4))]
        names = [f"link{i}" for i in range(1, 8)] + [None, "hand", "finger", "finger"]
        frames = []
        for link, name in enumerate(names):
            st = pb.getLinkState(rid, link, computeForwardKinematics=True, physicsClientId=cid)
            T = make_T(quat_to_R(st[5]), st[4])
            frames.append(T)
            if name is not None:
                T_mesh = T @ make_T(rot_z(np.pi)) if link == 10 else T
                meshes.append((*load_obj_mesh(MESH_DIR / f"{name}.obj"), T_mesh))
        st = pb.getLinkState(rid, 11, computeForwardKinematics=True, physicsClientId=cid)
        T_b_tcp = make_T(quat_to_R(st[5]), st[4])
    finally:
        pb.disconnect(cid)
    return [(V @ T[:3, :3].T + T[:3, 3], F) for V, F, T in meshes], T_b_tcp


def _ik_top_down(tcp_xyz, yaw_rad):
    cid = pb.connect(pb.DIRECT)
    try:
        rid = pb.loadURDF(str(PANDA_URDF), useFixedBase=True, physicsClientId=cid)
        for j, q in enumerate(PANDA_READY_Q):
            pb.resetJointState(rid, j, q, physicsClientId=cid)
        quat = pb.getQuaternionFromEuler((np.pi, 0.0, yaw_rad))
        q = pb.calculateInverseKinematics(
            rid,
            11,
            tcp_xyz,
            quat,
            maxNumIterations=200,
            residualThreshold=1e-6,
            physicsClientId=cid,
        )
    finally:
        pb.disconnect(cid)
    return np.asarray(q[:7])


def test_box_held_in_gripper_survives_self_filter(frontend, model):
    width_m = 0.05  # closed on the box's 50 mm faces
    q = _ik_top_down((0.5, 0.0, 0.30), 0.3)
    robot, T_b_tcp = _panda_meshes(q, 0.5 * width_m)
    np.testing.assert_allclose(T_b_tcp[:3, 3], (0.5, 0.0, 0.30), atol=1e-3)
    # box x (50 mm) along the closing direction (tcp y), hanging 40 mm below the tcp
    T_bo = T_b_tcp @ make_T(rot_z(np.pi / 2), (0.0, 0.0, 0.04))
    T_bc, K = camera()
    depth = render([TABLE, *robot, box_mesh(model.extent_m, T_bo)], T_bc, K, seed=7)
    res: FrameResult = frontend.process(depth, K, T_bc, arm_q=q, gripper_width_m=width_m)
    assert res.ok, res.reason
    assert res.n_points["self_filter"] < res.n_points["crop"]  # robot points removed
    assert res.table_plane is not None  # lifted object: the table is still seen
    assert_pose_close(res.observation.T_bo, T_bo, model.symmetries)
    # Without the self filter the fingers and hand spoil the cluster: rejected.
    res = frontend.process(depth, K, T_bc)
    assert res.reason_code in (REASON_NO_CLUSTER, REASON_LOW_FITNESS), res.reason


def test_config_validation():
    with pytest.raises(ValueError, match="x_min_m"):
        WorkspaceConfig(x_min_m=1.0, x_max_m=0.5)
    with pytest.raises(ValueError, match="pixel_stride"):
        FrontendConfig(pixel_stride=0)
    with pytest.raises(ValueError, match="min_fitness"):
        GateConfig(min_fitness=1.5)
    with pytest.raises(ValueError, match="can never reject"):
        FrontendConfig(gate=GateConfig(max_rmse_m=0.004))  # residuals truncated at 5 mm


def test_malformed_inputs_raise(frontend):
    T_bc, K = camera()
    depth = np.ones((H_PX, W_PX), np.float32)
    with pytest.raises(ValueError, match="T_bc"):
        frontend.process(depth, K, np.eye(3))
    with pytest.raises(ValueError, match="K"):
        frontend.process(depth, np.zeros((3, 3)), T_bc)
    with pytest.raises(ValueError, match="depth_m"):
        frontend.process(np.ones(5, np.float32), K, T_bc)


def test_systematic_part_is_a_fraction_of_the_frame_covariance_in_the_camera_frame(model):
    """cov_systematic_c = b^2 Ad(T_co) cov_co Ad(T_co)^T: a right perturbation of T_bc that moves
    T_bo exactly as the fraction b of the frame's own error would."""
    from dataclasses import replace

    from messages.se3 import adjoint

    T_bo = box_pose(35, 0.6, 0.15)
    depth, K, T_bc = frame(model, T_bo, seed=3)
    for b in (0.0, 0.5):
        cfg = FrontendConfig()
        cfg = replace(cfg, covariance=replace(cfg.covariance, systematic_fraction=b))
        obs = FrontEnd(cfg, model).process(depth, K, T_bc).observation
        assert obs is not None and len(obs.weak_directions) == 0
        J = adjoint(inv(obs.T_co))  # the back end's map of a T_bc perturbation to frame o
        np.testing.assert_allclose(J @ obs.cov_systematic_c @ J.T, b * b * obs.cov_co, rtol=1e-6, atol=1e-16)


def test_a_piece_too_small_for_the_gate_is_clustered_again_with_its_neighbours(model):
    """A cluster that fits the model's size but has too few points for the gate (an object seen in
    parts: here box_a's shape as two halves 16 mm apart, at pixel stride 2) is clustered again at
    the coarser radii, which join the halves: the whole is registered."""
    R, gap = rot_z(np.deg2rad(30)), 0.016
    half = (0.110 - gap) / 2
    axis = R[:, 0]
    centre = np.array([0.5, 0.0, 0.025])
    halves = [box_mesh((half, 0.07, 0.05), make_T(R, centre + s * (gap + half) / 2 * axis)) for s in (-1, 1)]
    T_bc, K = camera()
    depth = render([TABLE, *halves], T_bc, K, seed=1)
    gate = GateConfig(min_points_view_fraction=0.0)
    alone = FrontendConfig(pixel_stride=2, cluster=ClusterConfig(coarse_eps_factors=()), gate=gate)
    res = FrontEnd(alone, model).process(depth, K, T_bc)
    assert res.reason_code == REASON_TOO_FEW_POINTS, res.reason
    res = FrontEnd(FrontendConfig(pixel_stride=2, gate=gate), model).process(depth, K, T_bc)
    assert res.ok, res.reason
    assert res.n_points["cluster"] >= gate.min_points
    np.testing.assert_allclose(res.observation.T_bo[:3, 3], centre, atol=0.01)


def test_the_first_detection_minimum_follows_the_model_size():
    """GateConfig.for_view: min_points falls to min_points_view_fraction of the pixels the model
    covers on average, never below tracking's minimum nor above min_points; the correspondences
    minimum in proportion; fraction 0 is off."""
    g = GateConfig()
    assert g.for_view(1095.0) is g  # box_a at 0.8 m: 0.35 x 1095 > 200
    small = g.for_view(337.0)  # random_urdfs 400 at 0.81 m
    assert small.min_points == int(np.ceil(0.35 * 337.0)) == 118
    assert small.min_correspondences == int(np.ceil(150 * 118 / 200))
    tiny = g.for_view(20.0)
    assert (tiny.min_points, tiny.min_correspondences) == (
        g.tracking_min_points,
        g.tracking_min_correspondences,
    )
    assert g.for_view(float("nan")) is g
    off = GateConfig(min_points_view_fraction=0.0)
    assert off.for_view(20.0) is off
    with pytest.raises(ValueError, match="min_points_view_fraction"):
        GateConfig(min_points_view_fraction=1.5)


@pytest.mark.parametrize("noise_m", [0.001, 0.002, 0.003])
def test_the_table_measures_the_frames_depth_noise(model, noise_m):
    """The table plane carries the depth error its points show along their rays: its robust std
    at the object's depth is the rendered noise (Gaussian in z, so along the ray within a few %)."""
    T_bo = box_pose(30)
    T_bc, K = camera()
    depth = render([TABLE, box_mesh(model.extent_m, T_bo)], T_bc, K, noise_m=noise_m, seed=2)
    fe = FrontEnd(FrontendConfig(), model)
    assert fe.process(depth, K, T_bc).ok
    z = (inv(T_bc) @ T_bo)[2, 3]
    assert fe._table_plane.ray_noise_std_m(z) == pytest.approx(noise_m, rel=0.12)
    assert np.isnan(fe._table_plane.ray_noise_std_m(5.0))  # no table points at that depth


def test_the_rmse_bound_follows_the_measured_depth_noise(model):
    """A good fit in a frame noisier than the fixed bound is made for (6 mm, RMSE 2.2 mm) passes
    with the bound raised to the noise the table shows; with rmse_noise_factor 0 it is rejected."""
    T_bo = box_pose(30)
    T_bc, K = camera()
    depth = render([TABLE, box_mesh(model.extent_m, T_bo)], T_bc, K, noise_m=0.006, seed=2)
    res = FrontEnd(FrontendConfig(), model).process(depth, K, T_bc)
    assert res.ok, res.reason
    assert_pose_close(res.observation.T_bo, T_bo, model.symmetries, pos_tol_m=0.006)
    off = FrontendConfig(gate=GateConfig(rmse_noise_factor=0.0))
    res = FrontEnd(off, model).process(depth, K, T_bc)
    assert res.reason_code == REASON_HIGH_RMSE, res.reason
    g = GateConfig()
    assert g.for_noise(0.0015) is g and g.for_noise(float("nan")) is g
    assert g.for_noise(0.0024).max_rmse_m == pytest.approx(0.0024)
    assert g.for_noise(0.01).max_rmse_m == g.max_rmse_noise_m
    with pytest.raises(ValueError, match="max_rmse_noise_m"):
        FrontendConfig(gate=GateConfig(max_rmse_noise_m=0.01))


def test_a_view_in_pieces_is_clustered_again_at_coarser_radii(model):
    """Neighbouring pixels further apart than the clustering radius (here a radius far below the
    pixel spacing) split the object into pieces each too small for the model: with no cluster
    fitting, the points are clustered again at coarser radii and the object is found."""
    T_bo = box_pose(30, 0.55, 0.05)
    depth, K, T_bc = frame(model, T_bo, seed=3)
    fine = ClusterConfig(eps_m=0.0015, min_core_points=3, coarse_eps_factors=())
    res = FrontEnd(FrontendConfig(cluster=fine), model).process(depth, K, T_bc)
    assert not res.ok and res.reason_code == REASON_NO_CLUSTER, res.reason
    coarse = ClusterConfig(eps_m=0.0015, min_core_points=3, coarse_eps_factors=(4.0, 7.0))
    res = FrontEnd(FrontendConfig(cluster=coarse), model).process(depth, K, T_bc)
    assert res.ok, res.reason
    assert_pose_close(res.observation.T_bo, T_bo, model.symmetries)
    with pytest.raises(ValueError, match="coarse_eps_factors"):
        ClusterConfig(coarse_eps_factors=(0.5,))
