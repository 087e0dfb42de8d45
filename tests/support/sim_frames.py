"""Depth frames of one object from the simulator's own renderer, for front-end tests.

:func:`render_object` builds a :class:`robot_sim.bullet_world.SimWorld` with one object resting on
the table at a given (x, y, yaw), and one 320x240 world-mounted camera, renders it noise-free once
and returns a :class:`Frame`; :meth:`Frame.noisy` draws the simulator's depth noise
(:func:`robot_sim.depth_noise.apply_depth_noise`) on it, seeded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from messages.camera_model import CameraConfig, DepthNoiseConfig
from messages.objects import ObjectDirs
from messages.scenario import ObjectSpawn, ScenarioConfig
from robot_sim.bullet_world import SimWorld
from robot_sim.config import SimConfig
from robot_sim.depth_noise import apply_depth_noise

CAMERA_ID = "fixed"
#: eye and target (frame b, m) of the scenario's fixed camera, and of one straight above the object
FIXED_EYE, FIXED_TARGET = (1.05, 0.0, 0.55), (0.5, 0.0, 0.05)
TOP_EYE, TOP_TARGET = (0.5, 0.0, 0.62), (0.5, 0.0, 0.0)


@dataclass(frozen=True)
class Frame:
    """One noise-free rendering: z-depth (m, NaN = none), |cos incidence|, K, T_bc, the truth T_bo
    and the arm's joint positions (rad) and gripper width (m) for the self filter."""

    depth_m: np.ndarray
    cos_incidence: np.ndarray
    K: np.ndarray
    T_bc: np.ndarray
    T_bo: np.ndarray
    arm_q: np.ndarray
    gripper_width_m: float

    def noisy(self, rng: np.random.Generator, noise: DepthNoiseConfig | None = None) -> np.ndarray:
        """The depth with the simulator's noise model (default: its default noise) drawn once."""
        cfg = DepthNoiseConfig() if noise is None else noise
        return apply_depth_noise(self.depth_m, self.cos_incidence, self.K, cfg, rng)


def render_object(
    object_id: str,
    xy_m: tuple[float, float] = (0.5, 0.0),
    yaw_rad: float = 0.0,
    eye_m: tuple[float, float, float] = FIXED_EYE,
    target_m: tuple[float, float, float] = FIXED_TARGET,
    up: tuple[float, float, float] = (0.0, 0.0, 1.0),
    seed: int = 0,
    objects_dir: ObjectDirs = None,
) -> Frame:
    """``object_id`` (found in ``objects_dir`` or on the search path) upright on the table at
    ``xy_m`` turned by ``yaw_rad`` about base z, seen by a camera at ``eye_m`` looking at
    ``target_m`` (``up`` is image-up), rendered noise-free."""
    spawn = ObjectSpawn(object_id=object_id, xyz_m=(xy_m[0], xy_m[1], 0.05), rpy_rad=(0.0, 0.0, yaw_rad))
    cam = CameraConfig(
        camera_id=CAMERA_ID,
        width_px=320,
        height_px=240,
        eye_m=eye_m,
        target_m=target_m,
        up=up,
        noise=DepthNoiseConfig.perfect(),
    )
    cfg = SimConfig(scenario=ScenarioConfig(seed=seed, objects=(spawn,), cameras=(cam,)))
    with SimWorld(cfg, objects_dir) as w:
        snap = w.snapshot()
        f = w.render_depth(CAMERA_ID, snap)
        return Frame(
            depth_m=f.depth_m,
            cos_incidence=f.cos_incidence,
            K=f.K,
            T_bc=f.T_bc,
            T_bo=w.object_poses()[object_id],
            arm_q=np.asarray(w.joint_state().positions[:7], dtype=float),
            gripper_width_m=float(w.gripper_state().width_m),
        )


def write_box_model(directory, object_id: str, extent_m: tuple[float, float, float]) -> None:
    """A box of ``extent_m`` (m, centred on the origin of o) as ``<id>.obj`` + ``<id>.toml`` in
    ``directory``, its three half turns declared (a cuboid's symmetry when no two sides are equal)."""
    from pathlib import Path

    h = 0.5 * np.asarray(extent_m, dtype=float)
    V = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
    F = [[4, 6, 7], [4, 7, 5], [0, 1, 3], [0, 3, 2], [2, 3, 7], [2, 7, 6]]
    F += [[0, 4, 5], [0, 5, 1], [1, 5, 7], [1, 7, 3], [0, 2, 6], [0, 6, 4]]
    d = Path(directory)
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    (d / f"{object_id}.obj").write_text("\n".join(lines) + "\n")
    pi = "3.141592653589793"
    ext = ", ".join(str(float(e)) for e in extent_m)
    (d / f"{object_id}.toml").write_text(
        f'id = "{object_id}"\nmesh = "{object_id}.obj"\nextent_m = [{ext}]\nmass_kg = 0.1\n'
        f'symmetry = "discrete"\nsymmetry_rotvecs = [[{pi}, 0.0, 0.0], [0.0, {pi}, 0.0], [0.0, 0.0, {pi}]]\n'
    )
