"""Scenarios: where the simulator puts its objects, and the scenario files that say so.

Pure numpy (no engine): :func:`resolve_spawns` turns the configured
:class:`~robot_sim.config.ObjectSpawn` entries into base-frame poses ``T_bo`` — seeded
random where asked, resting on the table (z from the collision mesh), footprints
non-overlapping with a clearance, clear of the robot base and on the table.
:func:`place_objects` does that for a whole :class:`~robot_sim.config.SimConfig`.
Scenario files (``scenarios/<name>.toml``) are found by :func:`runtime.config.scenario_path`.

Frames: ``b`` base (table top z = 0), ``o`` object (see ``messages.objects``). Units m, rad.
A footprint is the convex hull of the object's collision-mesh vertices projected on the
table plane; the body's centre of mass is the origin of o (as in the simulator). With
``random_face`` a spawn lies on one of the model's stable resting poses
(:meth:`messages.objects.ObjectModel.resting_poses`: hull faces of the collision mesh), drawn
uniformly; for a box-like model these are its six faces, drawn as before.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from messages.objects import ObjectDirs, ObjectModel, load_object_model
from messages.resting import RestingPose, resting_poses
from messages.scenario import ObjectSpawn
from messages.se3 import make_T, rot_x, rot_y, rot_z
from robot_sim.config import SimConfig

__all__ = [
    "PlacedObject",
    "rest_orientations",
    "footprint_xy",
    "polygon_distance",
    "resolve_spawns",
    "place_objects",
]

# The axis faces of o in the order the simulator has always drawn them (-z_o down first), so a
# seeded scenario of a box-like object lands on the same faces as before resting poses were hull
# faces; the model's other resting poses follow, most stable first.
_AXIS_ORDER = (
    (0.0, 0.0, -1.0),
    (0.0, 0.0, 1.0),
    (1.0, 0.0, 0.0),
    (-1.0, 0.0, 0.0),
    (0.0, 1.0, 0.0),
    (0.0, -1.0, 0.0),
)


class PlacedObject(NamedTuple):
    """One object to spawn: instance name, its model and the base-frame pose T_bo."""

    name: str
    model: ObjectModel
    T_bo: np.ndarray


# ---------------------------------------------------------------- 2-D geometry
def _hull_2d(P: np.ndarray) -> np.ndarray:
    """Convex hull (counter-clockwise, no repeated end point) of 2-D points (monotone chain)."""
    P = np.unique(np.round(np.asarray(P, float), 12), axis=0)
    if len(P) < 3:
        return P

    def half(points: np.ndarray) -> list[np.ndarray]:
        h: list[np.ndarray] = []
        for q in points:
            while len(h) >= 2:
                a, b = h[-2], h[-1]
                if (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0]) > 1e-15:
                    break
                h.pop()
            h.append(q)
        return h

    lower, upper = half(P), half(P[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _edge_normals(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals and offsets (n . x <= c inside) of a CCW polygon's edges."""
    E = np.roll(P, -1, axis=0) - P
    n = np.stack([E[:, 1], -E[:, 0]], axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-15)
    return n, np.einsum("ij,ij->i", n, P)


def _point_segment_distance(X: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Distances (len(X) x len(A)) from points X to segments A[j]-B[j]."""
    AB = B - A
    AX = X[:, None, :] - A[None, :, :]
    t = np.clip(np.einsum("ijk,jk->ij", AX, AB) / np.maximum(np.einsum("ij,ij->i", AB, AB), 1e-30), 0, 1)
    return np.linalg.norm(AX - t[..., None] * AB[None], axis=2)


def polygon_distance(P: np.ndarray, Q: np.ndarray) -> float:
    """Distance (m) between two convex CCW polygons (Nx2, Mx2); 0 if they overlap."""
    for A, B in ((P, Q), (Q, P)):
        if len(A) >= 3:
            n, c = _edge_normals(A)
            if np.any(np.min(B @ n.T, axis=0) > c):  # a separating axis
                break
    else:
        return 0.0
    d1 = _point_segment_distance(P, Q, np.roll(Q, -1, axis=0)).min()
    d2 = _point_segment_distance(Q, P, np.roll(P, -1, axis=0)).min()
    return float(min(d1, d2))


def footprint_xy(V_o: np.ndarray, R_bo: np.ndarray, xy_m: Sequence[float]) -> np.ndarray:
    """Footprint (CCW convex polygon, base-frame x, y in m) of vertices ``V_o`` at (R_bo, xy)."""
    return _hull_2d((V_o @ np.asarray(R_bo).T)[:, :2]) + np.asarray(xy_m, float)[:2]


# ---------------------------------------------------------------- resting faces
def _draw_order(poses: Sequence[RestingPose]) -> list[RestingPose]:
    """Resting poses in the order ``random_face`` indexes them (see ``_AXIS_ORDER``)."""

    def rank(k: int) -> tuple[int, int]:
        n = tuple(float(x) for x in poses[k].normal_o)
        return (_AXIS_ORDER.index(n), k) if n in _AXIS_ORDER else (len(_AXIS_ORDER), k)

    return [poses[k] for k in sorted(range(len(poses)), key=rank)]


def rest_orientations(V_o: np.ndarray) -> tuple[np.ndarray, ...]:
    """Rotations R_face (3x3) that put the mesh ``V_o`` (N,3, frame o; origin = centre of mass)
    on the table in each of its stable resting poses (:func:`messages.resting.resting_poses`:
    hull faces that hold the centre of mass 2 mm inside and need a 6.9 deg tilt to tip), in the
    order ``random_face`` draws them: the axis faces of o first (-z_o down, the upright pose,
    first; then +z_o, +x_o, -x_o, +y_o, -y_o), then the others, most stable first."""
    return tuple(p.R_bo for p in _draw_order(resting_poses(V_o)))


# ---------------------------------------------------------------- placement
class _Pose0(NamedTuple):
    """A spawn's orientation before yaw: R_tilt, its footprint hull about the origin, min z."""

    R_tilt: np.ndarray
    hull_xy: np.ndarray
    z_min_m: float


def _orientations(s: ObjectSpawn, model: ObjectModel, V_o: np.ndarray) -> list[_Pose0]:
    """The yaw-free orientations a spawn can take: one, or with ``random_face`` one per resting
    pose of the model (drawn uniformly)."""
    faces = tuple(p.R_bo for p in _draw_order(model.resting_poses())) if s.random_face else (np.eye(3),)
    if not faces:
        raise ValueError(f"{s.name}: random_face, but {s.object_id!r} has no stable resting pose")
    roll, pitch, _ = s.rpy_rad
    out = []
    for R_face in faces:
        R = rot_y(pitch) @ rot_x(roll) @ R_face
        Vt = V_o @ R.T
        out.append(_Pose0(R, _hull_2d(Vt[:, :2]), float(Vt[:, 2].min())))
    return out


def _keep_out_polygon(half_xy: Sequence[float]) -> np.ndarray:
    hx, hy = float(half_xy[0]), float(half_xy[1])
    return np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])


def _violation(
    fp: np.ndarray,
    placed: list[tuple[str, np.ndarray]],
    table_x: Sequence[float],
    table_y: Sequence[float],
    keep_out: np.ndarray | None,
    clearance_m: float,
) -> str:
    """Why a footprint cannot go there ("" if it can)."""
    lo, hi = fp.min(axis=0), fp.max(axis=0)
    if lo[0] < table_x[0] or hi[0] > table_x[1] or lo[1] < table_y[0] or hi[1] > table_y[1]:
        return "off the table"
    if keep_out is not None and polygon_distance(fp, keep_out) < clearance_m:
        return "in the robot-base keep-out"
    for name, other in placed:
        d = polygon_distance(fp, other)
        if d < clearance_m:
            return f"too close to {name!r}"
    return ""


def resolve_spawns(
    spawns: Sequence[ObjectSpawn],
    models: dict[str, ObjectModel],
    rng: np.random.Generator,
    table_x_range_m: Sequence[float],
    table_y_range_m: Sequence[float],
    keep_out_half_xy_m: Sequence[float] | None = (0.25, 0.25),
    clearance_m: float = 0.02,
    drop_m: float = 0.001,
    max_tries: int = 2000,
) -> list[tuple[str, str, np.ndarray]]:
    """Base-frame poses of the spawns: ``[(instance_name, object_id, T_bo)]`` in input order.

    Fixed spawns (nothing randomised) are placed first, as given; randomised ones then
    in order, each redrawn (rejection sampling, at most ``max_tries`` draws) until its
    footprint is on the table (``table_*_range_m``), at least ``clearance_m`` from every
    footprint placed so far and from the robot-base square ``|x| < keep_out_half_xy_m[0]``,
    ``|y| < keep_out_half_xy_m[1]`` (None: no keep-out). Resting spawns get the z that puts
    their lowest collision-mesh point ``drop_m`` above the table (z = 0). ``models`` maps
    object ids to models. Raises ValueError if a fixed spawn violates these rules or a
    random one cannot be placed. Draws from ``rng`` only for randomised spawns.
    """
    names = [s.name for s in spawns]
    if len(set(names)) != len(names):
        raise ValueError(f"spawn instance names must be unique: {names}")
    missing = sorted({s.object_id for s in spawns} - set(models))
    if missing:
        raise ValueError(f"no object model given for {missing}")
    if max_tries < 1 or clearance_m < 0 or drop_m < 0:
        raise ValueError("need max_tries >= 1, clearance_m >= 0 and drop_m >= 0")
    keep_out = None if keep_out_half_xy_m is None else _keep_out_polygon(keep_out_half_xy_m)
    meshes = {oid: models[oid].collision_mesh()[0] for oid in dict.fromkeys(s.object_id for s in spawns)}
    placed: list[tuple[str, np.ndarray]] = []
    out: dict[str, tuple[str, str, np.ndarray]] = {}
    order = [s for s in spawns if not s.randomized] + [s for s in spawns if s.randomized]
    for s in order:
        poses0 = _orientations(s, models[s.object_id], meshes[s.object_id])
        reasons: dict[str, int] = {}
        for _ in range(max_tries if s.randomized else 1):
            T_bo, fp = _draw(s, poses0, rng, drop_m)
            why = _violation(fp, placed, table_x_range_m, table_y_range_m, keep_out, clearance_m)
            if not why:
                break
            reasons[why] = reasons.get(why, 0) + 1
        else:
            xy = np.round(T_bo[:2, 3], 3).tolist()
            if not s.randomized:
                raise ValueError(
                    f"fixed spawn {s.name!r} at x, y = {xy} m is {why} (clearance {clearance_m} m)"
                )
            common = sorted(reasons.items(), key=lambda kv: -kv[1])[:3]
            raise ValueError(
                f"cannot place {s.name!r} ({s.object_id}) in {max_tries} draws with clearance "
                f"{clearance_m} m; most common reasons: {common}. Enlarge region_xy_m or "
                "randomize_xy_m, lower spawn_clearance_m or spawn fewer objects"
            )
        placed.append((s.name, fp))
        out[s.name] = (s.name, s.object_id, T_bo)
    return [out[n] for n in names]


def _draw(
    s: ObjectSpawn, poses0: list[_Pose0], rng: np.random.Generator, drop_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """One candidate pose T_bo of a spawn and its footprint (base-frame polygon)."""
    if s.region_xy_m:
        x0, x1, y0, y1 = s.region_xy_m
        xy = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
    else:
        xy = np.asarray(s.xyz_m[:2], float)
        if s.randomize_xy_m > 0.0:
            xy = xy + rng.uniform(-s.randomize_xy_m, s.randomize_xy_m, size=2)
    yaw = float(s.rpy_rad[2])
    if s.random_yaw:
        yaw = rng.uniform(-np.pi, np.pi)
    elif s.randomize_yaw_rad > 0.0:
        yaw += rng.uniform(-s.randomize_yaw_rad, s.randomize_yaw_rad)
    p0 = poses0[int(rng.integers(len(poses0)))] if len(poses0) > 1 else poses0[0]
    Rz = rot_z(yaw)
    z = drop_m - p0.z_min_m if s.rest_on_table else float(s.xyz_m[2])
    return make_T(Rz @ p0.R_tilt, [xy[0], xy[1], z]), p0.hull_xy @ Rz[:2, :2].T + xy


def place_objects(cfg: SimConfig, assets_dir: ObjectDirs = None) -> list[PlacedObject]:
    """The objects of a simulator config with their poses (seeded by ``cfg.scenario.seed``); models
    from ``assets_dir`` (None: the object search path, see ``messages.objects``).

    What ``SimWorld`` spawns: load each model once, resolve the spawns on the table with
    the config's clearance, keep-out and drop height.
    """
    models = {
        oid: load_object_model(oid, assets_dir)
        for oid in dict.fromkeys(o.object_id for o in cfg.scenario.objects)
    }
    poses = resolve_spawns(
        cfg.scenario.objects,
        models,
        np.random.default_rng(cfg.scenario.seed),
        cfg.hardware.table.x_range_m,
        cfg.hardware.table.y_range_m,
        keep_out_half_xy_m=cfg.advanced.spawn_keep_out_half_xy_m,
        clearance_m=cfg.scenario.spawn_clearance_m,
        drop_m=cfg.advanced.spawn_drop_m,
        max_tries=cfg.advanced.spawn_max_tries,
    )
    return [PlacedObject(name, models[oid], T) for name, oid, T in poses]
