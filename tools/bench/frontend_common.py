"""Frames and helpers shared by ``bench frontend`` and its calibration section."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from messages.camera_model import CameraConfig, DepthNoiseConfig
from messages.scenario import ObjectSpawn, ScenarioConfig
from messages.se3 import nearest_symmetric
from robot_sim.bullet_world import SimWorld
from robot_sim.config import SimConfig

__all__ = ["CAMERA_ID", "Pose", "nearest_symmetry", "random_offset", "render_pose"]

CAMERA_ID = "fixed"


@dataclass
class Pose:
    """One rendered resting pose: noise-free depth, cosines, K, truth."""

    depth_m: np.ndarray
    cos_incidence: np.ndarray
    K: np.ndarray
    T_bc: np.ndarray  # published
    T_bc_true: np.ndarray
    T_bo_true: np.ndarray
    arm_q: np.ndarray
    gripper_width_m: float


def render_pose(object_id: str, seed: int, xy_m: float) -> Pose:
    """A fresh world with one object at a random resting pose (seeded), rendered noise-free."""
    spawn = ObjectSpawn(object_id=object_id, random_yaw=True, random_face=True, randomize_xy_m=xy_m)
    cam = CameraConfig(camera_id=CAMERA_ID, width_px=320, height_px=240, noise=DepthNoiseConfig.perfect())
    with SimWorld(SimConfig(scenario=ScenarioConfig(seed=seed, objects=(spawn,), cameras=(cam,)))) as w:
        snap = w.snapshot()
        f = w.render_depth(CAMERA_ID, snap)
        return Pose(
            depth_m=f.depth_m,
            cos_incidence=f.cos_incidence,
            K=f.K,
            T_bc=f.T_bc,
            T_bc_true=w.true_camera_poses(snap)[CAMERA_ID],
            T_bo_true=w.object_poses()[object_id],
            arm_q=np.asarray(w.joint_state().positions[:7], dtype=float),
            gripper_width_m=float(w.gripper_state().width_m),
        )


def random_offset(t_m: float, r_rad: float, rng: np.random.Generator) -> np.ndarray:
    """xi = [r_rad * random unit axis, t_m * random unit direction]."""
    a, b = rng.normal(size=3), rng.normal(size=3)
    return np.r_[r_rad * a / np.linalg.norm(a), t_m * b / np.linalg.norm(b)]


def nearest_symmetry(T_true: np.ndarray, T_est: np.ndarray, syms: tuple[np.ndarray, ...]) -> np.ndarray:
    """The S in {I} + syms with ``T_est @ S`` closest to ``T_true`` in rotation."""
    return nearest_symmetric(T_est, syms, None, T_true)
