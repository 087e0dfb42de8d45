"""SimWorld with the real PyBullet engine: spawn, rendering, arm, gripper, grasping."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
import pytest

from messages.camera_model import (
    CameraConfig,
    DepthNoiseConfig,
    T_bc_from_look_at,
    depth_sigma_total_m,
    intrinsics,
)
from messages.hardware import PANDA_READY_Q_RAD
from messages.scenario import ObjectSpawn
from messages.se3 import R_to_quat, inv, log_se3, make_T
from robot_sim.bullet_world import ARM_JOINTS, FINGER_JOINTS, SimWorld
from robot_sim.camera import backproject
from tests.support.configs import sim_config

BOX_HALF_M = np.array([0.025, 0.035, 0.055])
QUIET_CAM = CameraConfig(noise=DepthNoiseConfig.perfect())


@pytest.fixture
def world() -> Iterator[SimWorld]:
    w = SimWorld(sim_config(cameras=(QUIET_CAM,)))
    yield w
    w.close()


def _box_signed_distance(p_o: np.ndarray) -> np.ndarray:
    q = np.abs(p_o) - BOX_HALF_M
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def _to(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


def _run(w: SimWorld, q_goal: np.ndarray, duration_s: float, n: int = 10) -> str:
    q_now = w.joint_state().positions[:7]
    w.start_trajectory(
        ARM_JOINTS, np.linspace(q_now, q_goal, n + 1)[1:], np.linspace(0.0, duration_s, n + 1)[1:]
    )
    while w.trajectory_state().state == "executing":
        w.step()
    return w.trajectory_state().state


# ------------------------------------------------------------------ spawn, config
def test_box_rests_on_table_after_spawn(world: SimWorld) -> None:
    T0 = world.object_poses()["box_a"]
    assert world.time_s == 0.0
    assert T0[2, 3] == pytest.approx(0.055, abs=0.002)  # bottom face on z = 0 (+ margin)
    assert T0[2, 2] > np.cos(np.deg2rad(0.5))  # upright
    assert np.arctan2(T0[1, 0], T0[0, 0]) == pytest.approx(0.4, abs=0.01)
    world.step(240)
    xi = log_se3(inv(T0) @ world.object_poses()["box_a"])  # [rotation, translation]
    assert np.abs(xi[:3]).max() < 2e-3 and np.abs(xi[3:]).max() < 2e-4  # at rest
    assert world.time_s == pytest.approx(1.0)


def test_spawn_randomisation_is_seeded() -> None:
    spawn = ObjectSpawn(randomize_xy_m=0.05, randomize_yaw_rad=0.5)
    poses = []
    for seed in (3, 3, 4):
        with SimWorld(sim_config(seed=seed, objects=(spawn,), settle_s=0.1)) as w:
            poses.append(w.object_poses()["box_a"])
    np.testing.assert_allclose(poses[0], poses[1], atol=1e-9)
    assert np.linalg.norm(poses[0][:2, 3] - poses[2][:2, 3]) > 1e-3
    for T in poses:
        assert np.all(np.abs(T[:2, 3] - [0.5, 0.0]) <= 0.05 + 1e-3)
        assert abs(np.arctan2(T[1, 0], T[0, 0]) - 0.4) <= 0.5 + 1e-2


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="home_q_rad needs 7"):
        sim_config(home_q_rad=(0.0,) * 6)
    with pytest.raises(ValueError, match="camera ids must be unique"):
        sim_config(cameras=(CameraConfig(), CameraConfig()))
    with pytest.raises(ValueError, match="unknown object model"):
        SimWorld(sim_config(objects=(ObjectSpawn(object_id="nope"),)), assets_dir=Path("/nonexist"))


@pytest.mark.parametrize(("rolling", "rolls"), [(None, False), (0.0, True)])
def test_a_bottle_on_its_side_nudged_comes_to_rest(rolling, rolls) -> None:
    """The held-out bottle_e (24 sides) lying on its side, nudged at 60 mm/s, comes to rest within
    50 mm with the default rolling resistance; without any, Bullet's facet contacts keep it rolling,
    speeding up (the artifact the default removes: it rolled off the table after being set down)."""
    spawn = ObjectSpawn(object_id="bottle_e", xyz_m=(0.45, -0.3, 0.0), rpy_rad=(np.pi / 2, 0.0, 0.0))
    kw = {} if rolling is None else {"object_rolling_friction": rolling}
    heldout_e = Path(__file__).resolve().parents[2] / "assets" / "heldout_e"
    with SimWorld(sim_config(objects=(spawn,), settle_s=1.0, **kw), assets_dir=heldout_e) as w:
        body, cid = w._objects["bottle_e"], w._cid
        assert p.getDynamicsInfo(body, -1, physicsClientId=cid)[6] == pytest.approx(
            w.cfg.advanced.object_rolling_friction
        )
        x0 = w.object_poses()["bottle_e"][:3, 3].copy()
        p.resetBaseVelocity(body, [0.06, 0.0, 0.0], [0.0, 0.06 / 0.025, 0.0], physicsClientId=cid)
        w.step(3 * 240)
        moved = float(np.linalg.norm(w.object_poses()["bottle_e"][:2, 3] - x0[:2]))
        speed = float(np.linalg.norm(p.getBaseVelocity(body, physicsClientId=cid)[0]))
    why = f"moved {1e3 * moved:.1f} mm, at {1e3 * speed:.1f} mm/s after 3 s"
    assert (moved > 0.1 and speed > 0.03) if rolls else (moved < 0.05 and speed < 0.002), why


def test_negative_friction_is_refused() -> None:
    with pytest.raises(ValueError, match="object_rolling_friction must be >= 0"):
        sim_config(object_rolling_friction=-1e-4)


# --------------------------------------------------------------------- cameras
def test_depth_backprojects_onto_box_surface(world: SimWorld) -> None:
    f = world.render_depth("fixed")
    assert f.depth_m.shape == (240, 320) and f.depth_m.dtype == np.float32
    p_b = _to(f.T_bc, backproject(f.depth_m, f.K))
    p_o = _to(inv(world.object_poses()["box_a"]), p_b)
    near_box = np.all(np.abs(p_o) < BOX_HALF_M + 0.01, axis=1) & (p_b[:, 2] > 0.003)
    assert near_box.sum() > 1000
    assert np.max(np.abs(_box_signed_distance(p_o[near_box]))) < 0.002
    # the projected box centre is a box pixel at the right depth (orientation of the image)
    c_c = _to(inv(f.T_bc), world.object_poses()["box_a"][:3, 3][None])[0]
    u, v = np.rint(f.K @ c_c / c_c[2])[:2].astype(int)
    assert c_c[2] - 0.04 < f.depth_m[v, u] < c_c[2]  # front face, before the centre


def _table_pixels(f, cfg: CameraConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels whose ray meets the table top in an empty patch, with the analytic depth."""
    v, u = np.mgrid[0 : cfg.height_px, 0 : cfg.width_px]
    rays_c = np.stack([(u - f.K[0, 2]) / f.K[0, 0], (v - f.K[1, 2]) / f.K[1, 1], np.ones(u.shape)])
    rays_b = np.einsum("ij,jhw->ihw", f.T_bc[:3, :3], rays_c)
    s = -f.T_bc[2, 3] / rays_b[2]  # z-depth to the plane z = 0 (ray z_c component is 1)
    hit = f.T_bc[:3, 3, None, None] + s * rays_b
    empty = (hit[0] > 0.62) & (hit[0] < 0.98) & (np.abs(hit[1]) < 0.3) & (s > 0)
    return v[empty], u[empty], s[empty]


def test_table_depth_matches_ray_plane_intersection(world: SimWorld) -> None:
    f = world.render_depth("fixed")
    v, u, z = _table_pixels(f, QUIET_CAM)
    assert len(z) > 5000
    np.testing.assert_allclose(f.depth_m[v, u], z, atol=1e-4)


def test_table_depth_with_noise_matches_noise_model() -> None:
    cam = CameraConfig()
    with SimWorld(sim_config(cameras=(cam,), seed=5)) as w:
        f1, f2 = w.render_depth("fixed"), w.render_depth("fixed")
    v, u, z = _table_pixels(f1, cam)
    ok = np.isfinite(f1.depth_m[v, u])  # dropouts (grazing, missing returns) are NaN
    assert ok.mean() > 0.95
    r = f1.depth_m[v, u][ok] - z[ok]
    sig = depth_sigma_total_m(z[ok], cam.noise, f1.K[0, 0])  # axial + quantisation
    assert np.mean(r / sig) == pytest.approx(0.0, abs=4.0 / np.sqrt(ok.sum()))
    assert np.std(r / sig) == pytest.approx(1.0, abs=0.05)
    assert not np.array_equal(f1.depth_m, f2.depth_m)  # fresh noise per frame


def test_no_return_is_nan() -> None:
    sky = CameraConfig(
        camera_id="sky",
        eye_m=(0.5, 0.0, 0.8),
        target_m=(0.5, 0.0, 2.0),
        up=(1.0, 0.0, 0.0),
    )
    with SimWorld(sim_config(cameras=(QUIET_CAM, sky))) as w:
        assert np.all(np.isnan(w.render_depth("sky").depth_m))
        d = w.render_depth("fixed").depth_m
    assert 0.0 < np.mean(np.isnan(d)) < 0.2  # beyond the table end
    assert np.nanmax(d) < QUIET_CAM.far_m


def test_frame_metadata_and_calibration(world: SimWorld) -> None:
    world.step(12)
    f = world.render_depth("fixed")
    assert f.camera_id == "fixed" and f.stamp_s == pytest.approx(0.05)
    np.testing.assert_allclose(f.K, intrinsics(QUIET_CAM))
    T_exp = T_bc_from_look_at(QUIET_CAM.eye_m, QUIET_CAM.target_m, QUIET_CAM.up)
    np.testing.assert_allclose(f.T_bc, T_exp, atol=1e-12)
    K, T_bc, cov = world.camera_calibration("fixed")
    np.testing.assert_allclose(T_bc, T_exp, atol=1e-12)
    assert cov.shape == (6, 6) and world.camera_ids == ("fixed",)
    with pytest.raises(ValueError, match="unknown camera"):
        world.render_depth("nope")


def test_extrinsic_calibration_error_is_a_fixed_seeded_sample() -> None:
    cam = replace(QUIET_CAM, extrinsic_error_enabled=True)
    with SimWorld(sim_config(cameras=(cam,), seed=1, settle_s=0.0)) as w:
        T_true = w.true_camera_poses()["fixed"]
        T_pub = w.render_depth("fixed").T_bc
        np.testing.assert_allclose(w.render_depth("fixed").T_bc, T_pub)
    xi = log_se3(inv(T_true) @ T_pub)
    assert np.linalg.norm(xi) > 0.0
    assert np.all(np.abs(xi[:3]) < 5 * cam.extrinsic_sigma_r_rad)
    assert np.all(np.abs(xi[3:]) < 5 * cam.extrinsic_sigma_t_m)


# ------------------------------------------------------------------------- arm
def test_joint_state_at_home(world: SimWorld) -> None:
    js = world.joint_state()
    assert js.names == ARM_JOINTS + FINGER_JOINTS
    np.testing.assert_allclose(js.positions[:7], PANDA_READY_Q_RAD, atol=2e-3)
    np.testing.assert_allclose(js.positions[7:], [0.04, 0.04], atol=1e-3)
    assert np.max(np.abs(js.velocities)) < 1e-3 and js.efforts.shape == (9,)
    T_bg = world.tcp_pose()
    np.testing.assert_allclose(T_bg[:3, 2], [0, 0, -1], atol=1e-3)  # approach points down


def test_trajectory_tracks_and_reports_states(world: SimWorld) -> None:
    assert world.trajectory_state().state == "idle"
    q0 = world.joint_state().positions[:7]
    goal = q0 + np.array([0.3, 0.2, -0.2, 0.3, 0.2, -0.3, 0.4])
    perm = [3, 1, 6, 0, 2, 5, 4]
    tid = world.start_trajectory([ARM_JOINTS[i] for i in perm], goal[perm][None, :], [1.0])
    assert tid == 1 and world.trajectory_state().state == "executing"
    world.step(120)  # half way: on the straight line within a few mrad
    np.testing.assert_allclose(world.joint_state().positions[:7], 0.5 * (q0 + goal), atol=0.01)
    while world.trajectory_state().state == "executing":
        world.step()
    st = world.trajectory_state()
    assert (st.state, st.trajectory_id) == ("succeeded", 1) and st.error_rad < 0.01
    assert world.time_s < 1.2
    np.testing.assert_allclose(world.joint_state().positions[:7], goal, atol=0.01)


def test_preempt_and_stop(world: SimWorld) -> None:
    q0 = world.joint_state().positions[:7]
    world.start_trajectory(ARM_JOINTS, (q0 + 0.5)[None, :], [2.0])
    world.step(60)
    assert world.trajectory_state().trajectory_id == 1
    t2 = world.start_trajectory(ARM_JOINTS, (q0 - 0.2)[None, :], [2.0])
    st = world.trajectory_state()
    assert (st.state, st.trajectory_id, t2) == ("executing", 2, 2)
    world.step(120)
    world.stop()
    st = world.trajectory_state()
    assert (st.state, st.trajectory_id) == ("canceled", 2) and st.error_rad > 0.05
    q_stop = world.joint_state().positions[:7]
    world.step(240)
    np.testing.assert_allclose(world.joint_state().positions[:7], q_stop, atol=0.01)
    assert world.trajectory_state().state == "canceled"


def test_blocked_trajectory_aborts_and_holds(world: SimWorld) -> None:
    q_goal = np.array([0.8, 1.5, 0.0, -1.0, 0.0, 1.571, 0.785])  # hand below the table
    assert _run(world, q_goal, 2.0, n=1) == "aborted"
    st = world.trajectory_state()
    assert st.error_rad > world.cfg.advanced.trajectory_goal_tolerance_rad
    assert world.time_s == pytest.approx(2.0 + world.cfg.advanced.trajectory_goal_time_tolerance_s, abs=0.01)
    world.step(60)
    assert np.max(np.abs(world.joint_state().velocities[:7])) < 0.05


@pytest.mark.parametrize(
    ("kind", "message"),
    [
        ("nan", "non-finite"),
        ("limits", "outside limits"),
        ("time", "strictly increasing"),
        ("fast", "too fast"),
        ("names", "wrong joint names"),
        ("start", "from the current state"),
    ],
)
def test_world_rejects_invalid_trajectories(world: SimWorld, kind: str, message: str) -> None:
    q0 = world.joint_state().positions[:7]
    names, pts, t = list(ARM_JOINTS), np.vstack([q0 + 0.05, q0 + 0.1]), np.array([1.0, 2.0])
    if kind == "nan":
        pts[1, 4] = np.nan
    elif kind == "limits":
        pts[1, 5] = 4.0
    elif kind == "time":
        t = np.array([2.0, 1.0])
    elif kind == "fast":
        t = np.array([1.0, 1.01])  # 0.05 rad in 10 ms
    elif kind == "names":
        names[2] = "panda_joint9"
    else:
        pts[0] += 0.2
        t = np.array([0.0, 1.0])
    with pytest.raises(ValueError, match=message):
        world.start_trajectory(names, pts, t)
    assert world.trajectory_state().state == "idle"


# --------------------------------------------------------------------- gripper
def test_gripper_validation(world: SimWorld) -> None:
    for w, f in [(-0.01, 40.0), (0.081, 40.0), (np.nan, 40.0)]:
        with pytest.raises(ValueError, match="gripper width"):
            world.gripper_command(w, f)
    for f in (0.0, 70.5, np.inf):
        with pytest.raises(ValueError, match="gripper force"):
            world.gripper_command(0.04, f)


def test_gripper_closing_on_nothing(world: SimWorld) -> None:
    world.gripper_command(0.0, 40.0)
    world.step(48)
    mid = world.gripper_state()
    assert mid.moving and not mid.stalled and 0.055 < mid.width_m < 0.065  # 0.1 m/s for 0.2 s
    world.step(240)
    gs = world.gripper_state()
    assert gs.width_m < 0.002 and not gs.stalled and not gs.contact and not gs.moving
    js = world.joint_state()
    assert abs(js.positions[7] - js.positions[8]) < 1e-4  # fingers stay symmetric


# ---------------------------------------------------------------------- grasp
class _IK:
    """The test's own kinematic model (separate pybullet client, like the executor's)."""

    def __init__(self, world: SimWorld) -> None:
        self.cid = p.connect(p.DIRECT)
        urdf = f"{pybullet_data.getDataPath()}/franka_panda/panda.urdf"
        self.robot = p.loadURDF(urdf, useFixedBase=True, physicsClientId=self.cid)
        self.lim = world.joint_limits

    def solve(self, T_bg: np.ndarray, q_seed: np.ndarray) -> np.ndarray:
        for j, q in enumerate(q_seed):
            p.resetJointState(self.robot, j, q, physicsClientId=self.cid)
        q = p.calculateInverseKinematics(
            self.robot,
            11,
            T_bg[:3, 3].tolist(),
            R_to_quat(T_bg[:3, :3]).tolist(),
            lowerLimits=list(self.lim.lower_rad),
            upperLimits=list(self.lim.upper_rad),
            jointRanges=list(np.subtract(self.lim.upper_rad, self.lim.lower_rad)),
            restPoses=list(q_seed) + [0.04, 0.04],
            maxNumIterations=100,
            residualThreshold=1e-5,
            physicsClientId=self.cid,
        )
        q = np.array(q[:7])
        for j, qj in enumerate(q):  # check by forward kinematics
            p.resetJointState(self.robot, j, qj, physicsClientId=self.cid)
        ls = p.getLinkState(self.robot, 11, computeForwardKinematics=True, physicsClientId=self.cid)
        assert np.linalg.norm(np.array(ls[4]) - T_bg[:3, 3]) < 1e-3
        return q

    def close(self) -> None:
        p.disconnect(physicsClientId=self.cid)


@pytest.mark.parametrize(("yaw_rad", "depth_m"), [(0.4, 0.025), (-0.9, 0.02)])
def test_top_down_grasp_lifts_box(yaw_rad: float, depth_m: float) -> None:
    spawn = ObjectSpawn(rpy_rad=(0.0, 0.0, yaw_rad))
    with SimWorld(sim_config(objects=(spawn,), cameras=(QUIET_CAM,))) as w:
        ik = _IK(w)
        T_bo = w.object_poses()["box_a"]
        y_g = T_bo[:3, 0] / np.linalg.norm(T_bo[:3, 0])  # close along the 0.05 m side
        z_g = np.array([0.0, 0.0, -1.0])
        R = np.column_stack([np.cross(y_g, z_g), y_g, z_g])
        if R[0, 0] < 0:  # the symmetric hand yaw nearer to the home pose
            R = R @ np.diag([-1.0, -1.0, 1.0])
        T_grasp = make_T(R, T_bo[:3, 3] + [0.0, 0.0, BOX_HALF_M[2] - depth_m])
        T_pre, T_lift = T_grasp.copy(), T_grasp.copy()
        T_pre[2, 3] += 0.10
        T_lift[2, 3] += 0.15
        q_pre = ik.solve(T_pre, w.joint_state().positions[:7])
        q_grasp = ik.solve(T_grasp, q_pre)
        q_lift = ik.solve(T_lift, q_grasp)
        ik.close()

        assert _run(w, q_pre, 2.0) == "succeeded"
        assert _run(w, q_grasp, 1.5) == "succeeded"
        np.testing.assert_allclose(w.tcp_pose()[:3, 3], T_grasp[:3, 3], atol=2e-3)
        z0 = w.object_poses()["box_a"][2, 3]
        w.gripper_command(0.0, 40.0)
        w.step(144)
        gs = w.gripper_state()
        assert gs.contact and gs.stalled and not gs.moving
        assert gs.force_n == pytest.approx(40.0, rel=0.05)
        T_gb0 = inv(w.tcp_pose()) @ w.object_poses()["box_a"]
        assert _run(w, q_lift, 2.0) == "succeeded"
        w.step(240)
        gs = w.gripper_state()
        assert w.object_poses()["box_a"][2, 3] - z0 >= 0.10
        assert gs.width_m == pytest.approx(0.05, abs=0.004) and gs.contact
        # the box moved with the hand: its pose in the TCP frame is what it was at grasp
        xi = log_se3(inv(T_gb0) @ inv(w.tcp_pose()) @ w.object_poses()["box_a"])
        assert np.linalg.norm(xi[3:]) < 0.003 and np.linalg.norm(xi[:3]) < np.deg2rad(2.0)
