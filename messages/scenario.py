"""The scenario: what is on the table, which cameras look at it, and where a picked object goes.

Shared by every node (the ``[scenario]`` table of a TOML): the simulator spawns the objects and
renders the cameras, the front end registers the target object and serves one of the cameras,
the executor picks the target and places it at the place pose. Poses are in the robot base frame
b (table top z = 0); units m, rad. The hardware itself (arm, hand, table) is
:mod:`messages.hardware`; each node's own settings are its table (``[sim]``, ``[frontend]``,
``[backend]``, ``[executor]``).

Nothing here is ground truth: a randomised spawn is drawn by the simulator at start (seeded), and
only the simulator knows where the objects came to rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from messages.camera_model import CameraConfig
from messages.validate import require as _check

__all__ = ["ObjectSpawn", "ScenarioConfig"]


@dataclass(frozen=True)
class ObjectSpawn:
    """One object instance to spawn: model ``object_id`` (``messages.objects``), pose in b.

    :func:`robot_sim.scenario.resolve_spawns` turns it into ``T_bo`` with
    ``R_bo = Rz(yaw) @ Ry(pitch) @ Rx(roll) @ R_face`` and:

    * x, y: ``xyz_m[:2]`` + U(+-randomize_xy_m) each, or, with ``region_xy_m`` =
      ``(x_min, x_max, y_min, y_max)``, the object origin uniform in that region;
    * yaw: ``rpy_rad[2]`` + U(+-randomize_yaw_rad), or U(-pi, pi) with ``random_yaw``;
    * R_face: identity, or with ``random_face`` one of the model's stable resting faces
      (the bounding-box faces it can stand on), uniformly;
    * z: with ``rest_on_table`` the lowest collision-mesh point sits ``spawn_drop_m``
      above the table (``xyz_m[2]`` is then ignored); otherwise ``xyz_m[2]``.

    A randomised spawn is redrawn until its footprint is clear of the others (see
    ``ScenarioConfig.spawn_clearance_m``). ``name`` is the instance name (default: the
    model id); it must be unique in a scenario, so one model can be spawned twice.
    """

    object_id: str = "box_a"
    name: str = ""  # "" -> object_id
    xyz_m: tuple[float, float, float] = (0.5, 0.0, 0.055)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.4)
    randomize_xy_m: float = 0.0
    randomize_yaw_rad: float = 0.0
    region_xy_m: tuple[float, ...] = ()  # () or (x_min, x_max, y_min, y_max), base frame
    random_yaw: bool = False
    random_face: bool = False
    rest_on_table: bool = True

    def __post_init__(self) -> None:
        _check(bool(self.object_id), "object_id must not be empty")
        if not self.name:
            object.__setattr__(self, "name", self.object_id)
        _check(len(self.xyz_m) == 3 and len(self.rpy_rad) == 3, "xyz_m/rpy_rad need 3 values")
        _check(
            self.randomize_xy_m >= 0.0 and self.randomize_yaw_rad >= 0.0,
            "randomisation ranges must be >= 0",
        )
        r = self.region_xy_m
        _check(len(r) in (0, 4), f"{self.name}: region_xy_m needs 4 values (x_min, x_max, y_min, y_max)")
        if r:
            _check(r[0] < r[1] and r[2] < r[3], f"{self.name}: empty region_xy_m {tuple(r)}")
            _check(
                self.randomize_xy_m == 0.0,
                f"{self.name}: region_xy_m replaces xyz_m x, y; leave randomize_xy_m at 0",
            )
        _check(
            not (self.random_yaw and self.randomize_yaw_rad > 0.0),
            f"{self.name}: random_yaw draws the whole yaw; leave randomize_yaw_rad at 0",
        )

    @property
    def randomized(self) -> bool:
        """True if any part of the pose is drawn from the seeded generator."""
        return bool(
            self.region_xy_m
            or self.randomize_xy_m > 0.0
            or self.randomize_yaw_rad > 0.0
            or self.random_yaw
            or self.random_face
        )


@dataclass(frozen=True)
class ScenarioConfig:
    """``[scenario]``: the objects (``[[scenario.objects]]``), the cameras
    (``[[scenario.cameras]]``), the object to pick and the place pose.

    ``target_object_id``: the model the front end registers and the executor picks; "" = the
    model of the first object in ``objects``. ``seed`` draws every randomised spawn and the
    cameras' sampled extrinsic errors. ``spawn_clearance_m``: randomised footprints (the convex
    hulls of the collision meshes on the table) stay this far apart, so fingers fit between
    objects. ``place_xyz_m`` / ``place_yaw_rad``: where the executor sets the picked object down
    (its centre in b; the height is its rest height). ``objects_dirs``: directories of object
    models searched before ``$POSEGRASP_OBJECTS_PATH`` and ``assets/objects/`` (after a
    command's ``--objects-dir``); a relative entry is relative to the directory of the TOML file
    that names it (see ``messages.objects`` for the search path).
    """

    seed: int = 0
    objects: tuple[ObjectSpawn, ...] = (ObjectSpawn(),)
    cameras: tuple[CameraConfig, ...] = (CameraConfig(),)
    target_object_id: str = ""
    spawn_clearance_m: float = 0.02
    place_xyz_m: tuple[float, float, float] = (0.45, -0.30, 0.055)
    place_yaw_rad: float = 0.0
    objects_dirs: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        _check(
            all(isinstance(d, str) and d.strip() for d in self.objects_dirs),
            f"objects_dirs entries must be non-empty paths, got {list(self.objects_dirs)}",
        )
        names = [o.name for o in self.objects]
        _check(len(set(names)) == len(names), f"object instance names must be unique: {names}")
        cams = [c.camera_id for c in self.cameras]
        _check(len(set(cams)) == len(cams), f"camera ids must be unique: {cams}")
        _check(self.spawn_clearance_m >= 0.0, "spawn_clearance_m must be >= 0")
        _check(
            len(self.place_xyz_m) == 3 and all(math.isfinite(v) for v in self.place_xyz_m),
            f"place_xyz_m needs 3 finite values, got {self.place_xyz_m}",
        )
        _check(math.isfinite(self.place_yaw_rad), "place_yaw_rad must be finite")
        _check(
            bool(self.target_object_id) or bool(self.objects),
            "a scenario without objects must name its target_object_id",
        )

    @property
    def target(self) -> str:
        """The model id of the object to pick (``target_object_id`` or the first object's)."""
        return self.target_object_id or self.objects[0].object_id

    @property
    def camera_ids(self) -> tuple[str, ...]:
        return tuple(c.camera_id for c in self.cameras)

    def camera(self, camera_id: str) -> CameraConfig:
        """The camera ``camera_id``; ValueError naming the known ones otherwise."""
        for c in self.cameras:
            if c.camera_id == camera_id:
                return c
        raise ValueError(f"no camera {camera_id!r} in the scenario: known are {list(self.camera_ids)}")
