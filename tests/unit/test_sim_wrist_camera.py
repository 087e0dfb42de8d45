"""Cameras mounted on the Panda hand, configurable cameras and calibration error."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pybullet as p
import pybullet_data
import pytest
from scipy.spatial.transform import Rotation

from messages.camera_model import CameraConfig, DepthNoiseConfig, extrinsic_covariance
from messages.se3 import R_to_quat, inv, make_T
from robot_sim.bullet_world import ARM_JOINTS, SimWorld
from robot_sim.camera import backproject
from tests.support.configs import sim_config

PERFECT = DepthNoiseConfig.perfect()

BOX_HALF_M = np.array([0.025, 0.035, 0.055])
MOUNT_XYZ_M = (0.06, -0.01, 0.035)
MOUNT_RPY_RAD = (0.05, -0.1, 0.2)
ERR_XYZ_M = (0.004, -0.003, 0.006)
ERR_RPY_RAD = (0.01, -0.02, 0.015)
WRIST = CameraConfig(
    camera_id="wrist",
    mount="panda_hand",
    mount_xyz_m=MOUNT_XYZ_M,
    mount_rpy_rad=MOUNT_RPY_RAD,
    noise=PERFECT,
)
WRIST_ERR = replace(
    WRIST, camera_id="wrist_err", calib_error_xyz_m=ERR_XYZ_M, calib_error_rpy_rad=ERR_RPY_RAD
)
WRIST_TINY = replace(WRIST, camera_id="wrist_tiny", renderer="tiny")
FIXED_ERR = CameraConfig(noise=PERFECT, calib_error_xyz_m=ERR_XYZ_M, calib_error_rpy_rad=ERR_RPY_RAD)


def _T_xyz_rpy(xyz: tuple, rpy: tuple) -> np.ndarray:
    """URDF origin (fixed-axis roll, pitch, yaw) built independently with scipy."""
    return make_T(Rotation.from_euler("xyz", rpy).as_matrix(), xyz)


def _to(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


class _Kin:
    """The test's own Panda kinematics (separate pybullet client): FK of the hand, IK."""

    def __init__(self) -> None:
        self.cid = p.connect(p.DIRECT)
        urdf = f"{pybullet_data.getDataPath()}/franka_panda/panda.urdf"
        self.robot = p.loadURDF(urdf, useFixedBase=True, physicsClientId=self.cid)
        names = [p.getJointInfo(self.robot, j, physicsClientId=self.cid)[12] for j in range(12)]
        self.hand = names.index(b"panda_hand")

    def _set(self, q: np.ndarray) -> None:
        for j, qj in enumerate(q):
            p.resetJointState(self.robot, j, qj, physicsClientId=self.cid)

    def hand_pose(self, q_arm: np.ndarray) -> np.ndarray:
        self._set(q_arm)
        ls = p.getLinkState(self.robot, self.hand, computeForwardKinematics=True, physicsClientId=self.cid)
        return make_T(Rotation.from_quat(ls[5]).as_matrix(), ls[4])

    def ik_tcp(self, T_bg: np.ndarray, q_seed: np.ndarray) -> np.ndarray:
        self._set(q_seed)
        q = p.calculateInverseKinematics(
            self.robot,
            11,
            T_bg[:3, 3].tolist(),
            R_to_quat(T_bg[:3, :3]).tolist(),
            restPoses=list(q_seed) + [0.04, 0.04],
            maxNumIterations=100,
            residualThreshold=1e-5,
            physicsClientId=self.cid,
        )
        return np.array(q[:7])

    def close(self) -> None:
        p.disconnect(physicsClientId=self.cid)


@pytest.fixture
def kin() -> Iterator[_Kin]:
    k = _Kin()
    yield k
    k.close()


def _start(w: SimWorld, q_goal: np.ndarray, duration_s: float = 1.5) -> None:
    q_now = w.joint_state().positions[:7]
    w.start_trajectory(ARM_JOINTS, np.linspace(q_now, q_goal, 11)[1:], np.linspace(0, duration_s, 11)[1:])


def _finish(w: SimWorld) -> None:
    while w.trajectory_state().state == "executing":
        w.step()
    assert w.trajectory_state().state == "succeeded"


def _over_box(w: SimWorld, kin: _Kin, height_m: float = 0.30) -> None:
    """Drive the TCP (pointing down, home orientation) above the box."""
    T = w.tcp_pose()
    T[:3, 3] = w.object_poses()["box_a"][:3, 3] + [-0.05, 0.0, height_m - 0.055]
    _start(w, kin.ik_tcp(T, w.joint_state().positions[:7]))
    _finish(w)


# ---------------------------------------------------------------------------
def test_wrist_extrinsic_follows_hand_forward_kinematics(kin: _Kin) -> None:
    with SimWorld(sim_config(cameras=(WRIST, CameraConfig(noise=PERFECT)), settle_s=0.2)) as w:
        T_fixed = w.camera_calibration("fixed")[1]
        T_hc = _T_xyz_rpy(MOUNT_XYZ_M, MOUNT_RPY_RAD)
        _start(w, np.asarray(w.cfg.hardware.arm.home_q_rad) + [0.8, 0.3, -0.2, 0.3, 0.3, -0.3, 0.5])
        seen = []
        for _ in range(6):  # while the arm moves
            w.step(50)
            snap, q = w.snapshot(), w.joint_state().positions[:7]
            K, T_bc, cov = w.camera_calibration("wrist", snap)
            T_exp = kin.hand_pose(q) @ T_hc
            np.testing.assert_allclose(T_bc, T_exp, atol=1e-6)
            f = w.render_depth("wrist", snap)
            assert f.stamp_s == snap.stamp_s
            np.testing.assert_allclose(f.T_bc, T_bc, atol=1e-12)
            np.testing.assert_allclose(w.true_camera_poses(snap)["wrist"], T_bc, atol=1e-12)
            np.testing.assert_allclose(cov, extrinsic_covariance(WRIST), atol=0.0)
            np.testing.assert_allclose(w.camera_calibration("fixed", snap)[1], T_fixed, atol=0.0)
            seen.append(T_bc[:3, 3])
        assert np.linalg.norm(seen[-1] - seen[0]) > 0.1  # it did move with the hand


def test_default_mount_is_beside_the_hand_looking_along_the_approach() -> None:
    cam = CameraConfig(camera_id="wrist", mount="panda_hand", noise=PERFECT)
    with SimWorld(sim_config(cameras=(cam,), settle_s=0.1)) as w:
        T_bc, T_bg = w.camera_calibration("wrist")[1], w.tcp_pose()
        f = w.render_depth("wrist")
    np.testing.assert_allclose(T_bc[:3, 2], T_bg[:3, 2], atol=1e-9)  # optical z = approach
    off_g = inv(T_bg) @ T_bc
    np.testing.assert_allclose(off_g[:3, 3], [0.05, 0.0, 0.04 - 0.105], atol=1e-6)
    assert np.isfinite(f.depth_m).mean() > 0.95  # sees the table below, not the hand itself


def test_box_seen_from_the_wrist_backprojects_onto_its_surface(kin: _Kin) -> None:
    with SimWorld(sim_config(cameras=(WRIST, WRIST_TINY), settle_s=0.2)) as w:
        _over_box(w, kin)
        snap = w.snapshot()
        f, tiny = w.render_depth("wrist", snap), w.render_depth("wrist_tiny", snap)
        T_bo = w.object_poses()["box_a"]
    p_o = _to(inv(T_bo), _to(f.T_bc, backproject(f.depth_m, f.K)))
    on_box = np.all(np.abs(p_o) < BOX_HALF_M + 0.01, axis=1) & (_to(T_bo, p_o)[:, 2] > 0.003)
    assert on_box.sum() > 3000  # the box fills a good part of the 320 x 240 image
    q = np.abs(p_o[on_box]) - BOX_HALF_M
    sdf = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
    assert np.max(np.abs(sdf)) < 0.001
    both = np.isfinite(f.depth_m) & np.isfinite(tiny.depth_m)
    assert np.mean(np.isfinite(f.depth_m) != np.isfinite(tiny.depth_m)) < 0.002
    assert np.median(np.abs(f.depth_m[both] - tiny.depth_m[both])) < 1e-5


def test_calibration_error_moves_the_published_extrinsic_not_the_render(kin: _Kin) -> None:
    E = _T_xyz_rpy(ERR_XYZ_M, ERR_RPY_RAD)
    with SimWorld(sim_config(cameras=(WRIST, WRIST_ERR, FIXED_ERR), settle_s=0.2)) as w:
        for step in range(2):
            if step:
                _over_box(w, kin)
            snap = w.snapshot()
            truth = w.true_camera_poses(snap)
            for cid in ("wrist_err", "fixed"):
                T_pub = w.camera_calibration(cid, snap)[1]
                np.testing.assert_allclose(inv(truth[cid]) @ T_pub, E, atol=1e-12)
            np.testing.assert_allclose(truth["wrist_err"], truth["wrist"], atol=1e-12)
            a, b = w.render_depth("wrist", snap), w.render_depth("wrist_err", snap)
            assert np.array_equal(a.depth_m, b.depth_m, equal_nan=True)  # rendered at the true mount
            np.testing.assert_allclose(b.T_bc, truth["wrist"] @ E, atol=1e-12)


def test_cameras_are_configurable() -> None:
    fixed = CameraConfig(width_px=200, height_px=120, intrinsics_px=(150.0, 140.0, 90.3, 70.8), noise=PERFECT)
    tiny = replace(fixed, camera_id="tiny", renderer="tiny")
    with SimWorld(sim_config(cameras=(fixed, tiny), settle_s=0.1)) as w:
        f, t = w.render_depth("fixed"), w.render_depth("tiny")
        snap = w.snapshot()
        w.step()
        with pytest.raises(ValueError, match="tiny renderer draws the current state"):
            w.render_depth("tiny", snap)
    np.testing.assert_allclose(f.K, [[150.0, 0, 90.3], [0, 140.0, 70.8], [0, 0, 1]])
    assert f.depth_m.shape == (120, 200)
    both = np.isfinite(f.depth_m) & np.isfinite(t.depth_m)
    assert np.mean(np.isfinite(f.depth_m) != np.isfinite(t.depth_m)) < 0.002
    assert both.mean() > 0.7 and np.median(np.abs(f.depth_m[both] - t.depth_m[both])) < 1e-5
    with pytest.raises(ValueError, match="camera mount 'panda_elbow'"):
        SimWorld(sim_config(cameras=(CameraConfig(mount="panda_elbow"),)))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"renderer": "opengl"}, "renderer must be"),
        ({"intrinsics_px": (100.0, 100.0, 50.0)}, "intrinsics_px must be"),
        ({"intrinsics_px": (0.0, 100.0, 50.0, 40.0)}, "fx, fy > 0"),
        ({"mount": ""}, "camera mount"),
        ({"mount_xyz_m": (0.0, 0.0)}, "mount_xyz_m needs 3"),
        ({"calib_error_rpy_rad": (0.0, float("nan"), 0.0)}, "calib_error_rpy_rad needs 3 finite"),
    ],
)
def test_camera_config_validation(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        CameraConfig(**kwargs)
