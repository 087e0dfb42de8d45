"""Depth by ray casting (Open3D ``RaycastingScene``); the only ``robot_sim`` module importing open3d.

The scene is a set of rigid *link slots* (every link of every PyBullet body, the base
included); each slot carries the triangle meshes of its visual shapes expressed in the
slot's link frame. Meshes are built once; each frame only takes the link poses
``T_b_links`` (L x 4 x 4, base/world frame ``b``). There is no pybullet call in here, so a
frame can be cast from a snapshot while the physics keeps stepping.

How a frame is cast (the fastest of the approaches measured here): one
``RaycastingScene`` per slot, built once in the link frame; per frame the camera rays are
moved into each link frame and cast only over the image rectangle that the slot's
bounding box projects to. Cast cost is per ray (~30-60 ns for a miss, ~60-150 ns for a hit
on 2 cores, weakly dependent on the triangle count), so the table, which covers most
pixels, is not cast: a slot made only of box primitives is intersected analytically
(:mod:`robot_sim._raycast_frame`: each front face is a convex polygon in the image, its
pixels take the face plane's depth; agrees with the BVH cast of the same box mesh to
Embree's float32 error, ~6e-6 relative, and is ~8x closer than it to a float64 reference).
Measured at 640 x 480 on the default scene: ~6 ms with the arm at home, ~12 ms with the
hand over the box (was ~45-65 ms casting the table too). Rebuilding one world-frame scene
per frame instead costs ~78 ms (the BVH build alone is ~42 ms for the Panda's 103k visual
triangles). Ray directions are built as outer sums (they are separable in u and v) in
per-thread scratch buffers, so concurrent renders (one thread per camera) are safe.

Rays: pixel ``(u, v)`` (OpenCV: integers are pixel centres) has the camera-frame
direction ``[(u - cx) / fx, (v - cy) / fy, 1]``; because its z component is 1 the hit
parameter *is* the z depth (m). Camera frame ``c`` is the ROS optical frame.

Note: ``cast_rays`` holds the Python GIL for its whole duration (no
``gil_scoped_release`` in Open3D 0.20's binding; measured), so casting on a worker thread
does not overlap with Python (pybullet stepping) on other threads. It does use all cores
internally (TBB).
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d

from robot_sim._raycast_frame import BITS, MIN_FRONT_Z_M, CameraRays, Frame, cast_box, inv_T

__all__ = [
    "CameraRays",
    "RaycastImage",
    "RaycastRenderer",
    "Shape",
    "UnsupportedShape",
    "box_mesh",
    "capsule_mesh",
    "cylinder_mesh",
    "load_mesh_file",
    "shape_mesh",
    "sphere_mesh",
]

SHAPE_KINDS = ("mesh", "box", "sphere", "cylinder", "capsule")
_SEGMENTS = 64  # around a cylinder / sphere: radial error r (1 - cos(pi / 64)) = 0.0012 r
# The 12 edges of a box whose corners are indexed by bits (x, y, z) = (i >> 2, i >> 1, i) & 1.
_BOX_EDGES = np.array([(a, a | b) for a in range(8) for b in (1, 2, 4) if not a & b])


class UnsupportedShape(ValueError):
    """A visual shape the ray caster cannot turn into triangles (e.g. a .dae mesh)."""


@dataclass(frozen=True)
class Shape:
    """One geometry rigidly attached to link slot ``slot``.

    ``T_ls``: 4x4 pose of the shape frame in the link frame (m). ``size`` by ``kind``:
    box: full extents (x, y, z); sphere: (radius,); cylinder / capsule: (length, radius),
    axis z, centred (capsule length excludes the hemispheres) — PyBullet's conventions.
    mesh: ``mesh_path`` (.obj read here, other formats through Open3D), ``scale`` per axis.
    """

    slot: int
    kind: str
    T_ls: np.ndarray
    size: tuple[float, ...] = ()
    mesh_path: str = ""
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class RaycastImage:
    """z depth (m, float32, H x W, NaN = no return), |cos| of the incidence angle between
    the ray and the hit triangle's normal (float32, NaN where no return) and the link slot
    hit (int32, -1 where no return)."""

    depth_m: np.ndarray
    cos_incidence: np.ndarray
    slot: np.ndarray


# ------------------------------------------------------------------- meshes
@functools.lru_cache(maxsize=64)
def _read_obj(path: str) -> tuple[np.ndarray, np.ndarray]:
    verts: list[list[float]] = []
    faces: list[tuple[int, int, int]] = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                n = len(verts)
                idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
                idx = [i - 1 if i > 0 else n + i for i in idx]
                faces.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
    V = np.array(verts, dtype=np.float64).reshape(-1, 3)
    F = np.array(faces, dtype=np.int64).reshape(-1, 3)
    if len(F) == 0 or F.min() < 0 or F.max() >= len(V):
        raise UnsupportedShape(f"{path}: no valid triangles")
    V.flags.writeable = F.flags.writeable = False
    return V, F


@functools.lru_cache(maxsize=64)
def _read_other(path: str) -> tuple[np.ndarray, np.ndarray]:
    level = o3d.utility.get_verbosity_level()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    try:
        mesh = o3d.io.read_triangle_mesh(path)
    finally:
        o3d.utility.set_verbosity_level(level)
    V, F = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, dtype=np.int64)
    if len(F) == 0:
        raise UnsupportedShape(f"{path}: Open3D reads no triangles from it")
    V.flags.writeable = F.flags.writeable = False
    return V, F


def load_mesh_file(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(V N x 3 in the file's units, F M x 3 vertex indices) of a mesh file, cached.

    Wavefront .obj is parsed here (all objects, polygons fan-triangulated, like
    PyBullet's loader); other formats go through Open3D. Raises UnsupportedShape when
    the file is missing or yields no triangles (e.g. COLLADA .dae).
    """
    p = str(path)
    if not Path(p).is_file():
        raise UnsupportedShape(f"mesh file not found: {p}")
    return _read_obj(p) if p.lower().endswith(".obj") else _read_other(p)


def box_mesh(extents_m: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Closed box with the given full extents (m), centred at the origin, outward faces."""
    e = 0.5 * np.asarray(extents_m, dtype=float).reshape(3)
    bits = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=float)
    V = (2.0 * bits - 1.0) * e
    F = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    )  # fmt: skip
    return V, F


def _revolve(profile_rz: np.ndarray, n: int = _SEGMENTS) -> tuple[np.ndarray, np.ndarray]:
    """Surface of revolution about z of a (radius, z) polyline whose end radii are 0."""
    ang = 2.0 * np.pi * np.arange(n) / n
    rings = []
    for r, z in profile_rz:
        rings.append(np.column_stack([r * np.cos(ang), r * np.sin(ang), np.full(n, z)]))
    V = np.concatenate(rings)
    F = []
    for i in range(len(profile_rz) - 1):
        a, b = i * n, (i + 1) * n
        for k in range(n):
            k1 = (k + 1) % n
            F += [(a + k, b + k, b + k1), (a + k, b + k1, a + k1)]
    F = np.array(F)
    keep = (V[F[:, 0]] != V[F[:, 1]]).any(1) & (V[F[:, 1]] != V[F[:, 2]]).any(1)
    keep &= (V[F[:, 0]] != V[F[:, 2]]).any(1)  # drop triangles collapsed at the poles
    return V, F[keep]


def cylinder_mesh(length_m: float, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed cylinder, axis z, centred, ``_SEGMENTS`` facets around."""
    h = 0.5 * length_m
    return _revolve(np.array([[0.0, -h], [radius_m, -h], [radius_m, h], [0.0, h]]))


def sphere_mesh(radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """UV sphere centred at the origin (``_SEGMENTS`` around, half as many rings)."""
    th = np.linspace(-0.5 * np.pi, 0.5 * np.pi, _SEGMENTS // 2 + 1)
    return _revolve(np.column_stack([radius_m * np.cos(th), radius_m * np.sin(th)]))


def capsule_mesh(length_m: float, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Capsule, axis z: a cylinder of ``length_m`` capped by two hemispheres."""
    th = np.linspace(0.0, 0.5 * np.pi, _SEGMENTS // 4 + 1)
    h = 0.5 * length_m
    bottom = np.column_stack([radius_m * np.sin(th), -h - radius_m * np.cos(th)])
    top = np.column_stack([radius_m * np.cos(th), h + radius_m * np.sin(th)])
    return _revolve(np.vstack([bottom, top]))


def shape_mesh(shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    """Triangles (V in the *link* frame, m; F) of one shape. Raises UnsupportedShape."""
    k = shape.kind
    if k == "mesh":
        V, F = load_mesh_file(shape.mesh_path)
        V = V * np.asarray(shape.scale, dtype=float)
    elif k == "box":
        V, F = box_mesh(shape.size[:3])
    elif k == "sphere":
        V, F = sphere_mesh(shape.size[0])
    elif k == "cylinder":
        V, F = cylinder_mesh(shape.size[0], shape.size[1])
    elif k == "capsule":
        V, F = capsule_mesh(shape.size[0], shape.size[1])
    else:
        raise UnsupportedShape(f"geometry kind {k!r} not supported (have {SHAPE_KINDS})")
    T = np.asarray(shape.T_ls, dtype=float)
    return V @ T[:3, :3].T + T[:3, 3], np.asarray(F)


# ----------------------------------------------------------------- renderer
@dataclass(frozen=True)
class _SlotScene:
    slot: int
    scene: o3d.t.geometry.RaycastingScene | None  # None: only boxes, intersected analytically
    boxes: tuple[tuple[np.ndarray, np.ndarray], ...]  # (T_lx box frame in link frame, half extents m)
    corners_l: np.ndarray  # 8 x 3 bounding-box corners in the link frame
    n_triangles: int


class RaycastRenderer:
    """Ray-cast depth of rigid link slots (see the module docstring).

    ``shapes``: visual shapes of every slot. ``fallback``: shapes (e.g. collision meshes)
    used *instead of all visual shapes of a slot* when one of that slot's visual shapes
    is unsupported. Raises UnsupportedShape when a slot has neither. Building reads the
    mesh files (cached per process) and builds one BVH per slot; a slot made only of box
    shapes (the table) is intersected analytically instead (exact, no BVH). ``nthreads``:
    threads per cast (0 = all cores). Thread-safe: frames may be rendered concurrently.
    """

    def __init__(
        self, shapes: Sequence[Shape], n_slots: int, fallback: Sequence[Shape] = (), nthreads: int = 0
    ):
        by_slot: dict[int, list[Shape]] = {}
        for s in shapes:
            if not 0 <= s.slot < n_slots:
                raise ValueError(f"shape slot {s.slot} outside [0, {n_slots})")
            by_slot.setdefault(s.slot, []).append(s)
        fb: dict[int, list[Shape]] = {}
        for s in fallback:
            fb.setdefault(s.slot, []).append(s)
        self.n_slots = int(n_slots)
        self.nthreads = int(nthreads)
        self.fallback_slots: tuple[int, ...] = ()
        self._scratch = threading.local()
        scenes = []
        for slot in sorted(by_slot):
            slot_shapes = by_slot[slot]
            try:
                meshes = [shape_mesh(s) for s in slot_shapes]
            except UnsupportedShape as e:
                if slot not in fb:
                    raise UnsupportedShape(f"link slot {slot}: {e}; no fallback shapes") from e
                slot_shapes = fb[slot]
                meshes = [shape_mesh(s) for s in slot_shapes]
                self.fallback_slots += (slot,)
            scenes.append(self._build(slot, meshes, slot_shapes))
        self._slots: tuple[_SlotScene, ...] = tuple(scenes)

    @staticmethod
    def _build(slot: int, meshes: list[tuple[np.ndarray, np.ndarray]], shapes: list[Shape]) -> _SlotScene:
        Vs, Fs, off = [], [], 0
        for V, F in meshes:
            Vs.append(V)
            Fs.append(F + off)
            off += len(V)
        V = np.ascontiguousarray(np.concatenate(Vs), dtype=np.float32)
        F = np.ascontiguousarray(np.concatenate(Fs), dtype=np.uint32)
        lo, hi = V.min(axis=0).astype(float), V.max(axis=0).astype(float)
        corners = lo + BITS * (hi - lo)
        if all(s.kind == "box" for s in shapes):
            boxes = tuple(
                (np.asarray(s.T_ls, dtype=float), 0.5 * np.abs(np.asarray(s.size[:3], dtype=float)))
                for s in shapes
            )
            return _SlotScene(slot, None, boxes, corners, len(F))
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F))
        scene.cast_rays(o3d.core.Tensor(np.zeros((1, 6), np.float32)))  # commit the BVH now
        return _SlotScene(slot, scene, (), corners, len(F))

    @property
    def n_triangles(self) -> int:
        return sum(s.n_triangles for s in self._slots)

    def _image_rect(
        self, corners_l: np.ndarray, T_cl: np.ndarray, cam: CameraRays
    ) -> tuple[int, int, int, int] | None:
        """Pixel rectangle [v0, v1) x [u0, u1) holding every ray that can hit the box."""
        c = corners_l @ T_cl[:3, :3].T + T_cl[:3, 3]
        z = c[:, 2]
        if z.max() <= MIN_FRONT_Z_M or z.min() > cam.far_m:
            return None
        if z.min() < MIN_FRONT_Z_M:  # clip the box at the plane z = MIN_FRONT_Z_M
            a, b = c[_BOX_EDGES[:, 0]], c[_BOX_EDGES[:, 1]]
            za, zb = a[:, 2] - MIN_FRONT_Z_M, b[:, 2] - MIN_FRONT_Z_M
            cross = za * zb < 0.0
            t = za[cross] / (za[cross] - zb[cross])
            c = np.vstack([c[z >= MIN_FRONT_Z_M], a[cross] + t[:, None] * (b[cross] - a[cross])])
        uv = (c[:, :2] / c[:, 2:3]) @ cam.K[:2, :2].T + cam.K[:2, 2]
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 1
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 2
        u0, v0 = max(u0, 0), max(v0, 0)
        u1, v1 = min(u1, cam.width_px), min(v1, cam.height_px)
        if u0 >= u1 or v0 >= v1:
            return None
        return int(v0), int(v1), int(u0), int(u1)

    def _cast_mesh(self, s: _SlotScene, T_cl: np.ndarray, f: Frame, cull: bool) -> None:
        cam = f.cam
        rect = self._image_rect(s.corners_l, T_cl, cam) if cull else (0, cam.height_px, 0, cam.width_px)
        if rect is None:
            return
        v0, v1, u0, u1 = rect
        T_lc = inv_T(T_cl)
        rays = f.buf("rays", (v1 - v0, u1 - u0, 6))
        rays[..., :3] = T_lc[:3, 3]
        for r in range(3):
            f.lin(T_lc[r, :3], rect, rays[..., 3 + r])
        ans = s.scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
        t = ans["t_hit"].numpy()
        if not (t < f.z[v0:v1, u0:u1]).any():
            return
        n = ans["primitive_normals"].numpy()
        d = np.multiply(n[..., 0], rays[..., 3], out=f.buf("dot", t.shape))
        d += n[..., 1] * rays[..., 4]
        d += n[..., 2] * rays[..., 5]
        np.abs(d, out=d)
        d *= cam.inv_norm[v0:v1, u0:u1]
        f.merge(rect, t, d, s.slot)

    def render(
        self, T_b_links: np.ndarray, cam: CameraRays, T_bc: np.ndarray, cull: bool = True
    ) -> RaycastImage:
        """Cast one frame: link poses ``T_b_links`` (n_slots x 4 x 4), camera pose ``T_bc``.

        ``cull=False`` casts every pixel against every slot (same result, slower; for tests).
        """
        T_b_links = np.asarray(T_b_links, dtype=np.float64)
        if T_b_links.shape != (self.n_slots, 4, 4):
            raise ValueError(f"T_b_links must be ({self.n_slots}, 4, 4), got {T_b_links.shape}")
        f = Frame(cam, self._scratch)
        T_cb = inv_T(np.asarray(T_bc, dtype=np.float64))
        for s in self._slots:
            T_cl = T_cb @ T_b_links[s.slot]
            if s.scene is not None:
                self._cast_mesh(s, T_cl, f, cull)
            for T_lx, half_m in s.boxes:
                cast_box(f, T_cl @ T_lx, half_m, s.slot, cull)
        return RaycastImage(*f.finish())
