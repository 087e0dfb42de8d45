"""Known object models (``assets/objects/<id>.toml`` + mesh), shared by all nodes.

The object frame ``o`` is the frame of :meth:`ObjectModel.mesh`: the mesh file's
coordinates scaled by ``mesh_scale`` (per axis), rotated by ``origin_rotvec_rad`` and
shifted by ``origin_offset_m``::

    x_o = R(origin_rotvec_rad) @ (mesh_scale * x_file) + origin_offset_m

(all default to the identity, so for a plain model such as ``box_a`` o is the mesh frame).
A simulator must apply the same transform (``T_o_mesh``) to the scaled file mesh; the
body's centre of mass is taken at the origin of o.

``mesh = "pybullet_data:objects/mug.obj"`` names a file in the ``pybullet_data`` package
(imported only for its path); any other value is relative to the TOML file.

**Search path.** Models are looked up, first match wins, in: the directories a caller names
(``--objects-dir DIR``, repeatable), then the entries of the environment variable
``POSEGRASP_OBJECTS_PATH`` (``os.pathsep``-separated, so processes started by the launcher
inherit it), then ``assets/objects/`` (:func:`object_search_path`). A model remembers the
directory it was found in (``ObjectModel.source_dir``); its grasp database lives beside it
(``grasp_executor.grasp_db.grasp_dir_for``).

**Resting poses** (:meth:`ObjectModel.resting_poses`, :mod:`messages.resting`): the stable faces
of the convex hull of the collision mesh, computed once per model instance.
Pure numpy (+ scipy's convex hull); no engine imports.
"""

from __future__ import annotations

import functools
import os
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull

from messages.resting import RestingPose, resting_poses
from messages.se3 import exp_so3, make_T

ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets" / "objects"
OBJECTS_PATH_ENV = "POSEGRASP_OBJECTS_PATH"
PYBULLET_DATA_PREFIX = "pybullet_data:"
SYMMETRY_KINDS = ("none", "discrete", "continuous")
#: where to look: one directory (only that one), several (in order), or None (the search path)
ObjectDirs = Path | str | Sequence[Path | str] | None

__all__ = [
    "ASSETS_DIR",
    "OBJECTS_PATH_ENV",
    "PYBULLET_DATA_PREFIX",
    "SYMMETRY_KINDS",
    "ObjectDirs",
    "ObjectModel",
    "UnknownObjectError",
    "find_object_models",
    "list_object_models",
    "load_object_model",
    "load_obj_mesh",
    "object_search_path",
    "resolve_mesh_path",
    "sample_surface",
]

_KNOWN_KEYS = {
    "id",
    "mesh",
    "collision_mesh",
    "mesh_scale",
    "origin_offset_m",
    "origin_rotvec_rad",
    "extent_m",
    "mass_kg",
    "friction",
    "symmetry",
    "symmetry_axis",
    "symmetry_rotvecs",
}


@dataclass(frozen=True)
class ObjectModel:
    """A rigid object known to every node (units: m, kg; vectors in the object frame o).

    ``symmetry``: "none" | "discrete" | "continuous". ``symmetries`` are the discrete
    object-frame transforms S (identity excluded) with ``T_bo @ S`` indistinguishable from
    ``T_bo``; for "continuous" any rotation about ``symmetry_axis`` (unit vector in o,
    through the origin of o) is one too, and ``symmetries`` holds the extra discrete ones
    (e.g. a cylinder's end-over-end flip).
    """

    object_id: str
    mesh_path: Path
    extent_m: tuple[float, float, float]
    mass_kg: float
    friction: float
    symmetry: str  # "none" | "discrete" | "continuous"
    symmetries: tuple[np.ndarray, ...]  # 4x4 object-frame transforms, identity excluded
    symmetry_axis: np.ndarray | None = None  # unit 3-vector in o, only for "continuous"
    collision_mesh_path: Path | None = None  # None: collide with mesh_path

    mesh_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)  # per-axis, file units -> m
    origin_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    origin_rotvec_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source_dir: Path | None = None  # the directory of the TOML it was loaded from

    @property
    def half_diagonal_m(self) -> float:
        """Half the diagonal of the axis-aligned extent (m): the model's radius for scaling."""
        return 0.5 * float(np.linalg.norm(np.asarray(self.extent_m, dtype=float)))

    @property
    def T_o_mesh(self) -> np.ndarray:
        """4x4 transform from the *scaled* file mesh frame to the object frame o."""
        return make_T(exp_so3(np.asarray(self.origin_rotvec_rad, float)), self.origin_offset_m)

    @property
    def collision_path(self) -> Path:
        """The mesh file a physics engine should collide with (same transform as the mesh)."""
        return self.collision_mesh_path or self.mesh_path

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices Nx3 m, triangles Mx3 int) in the object frame."""
        return self._to_o(*load_obj_mesh(self.mesh_path))

    def collision_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """The collision mesh (vertices Nx3 m, triangles Mx3) in the object frame."""
        return self._to_o(*load_obj_mesh(self.collision_path))

    def resting_poses(self) -> tuple[RestingPose, ...]:
        """The stable resting poses of the collision mesh on a table, most stable first
        (:func:`messages.resting.resting_poses`; empty for an object that rolls). Cached on the
        instance: the first call reads the mesh."""
        cached = self.__dict__.get("_resting_cache")
        if cached is None:
            cached = tuple(resting_poses(self.collision_mesh()[0]))
            object.__setattr__(self, "_resting_cache", cached)
        return cached

    def mean_silhouette_area_m2(self) -> float:
        """The area (m^2) of the object's silhouette averaged over all view directions: its
        convex hull's surface area / 4 (Cauchy's formula; exact for a convex object, an upper
        bound otherwise). Cached on the instance."""
        cached = self.__dict__.get("_silhouette_cache")
        if cached is None:
            cached = float(ConvexHull(self.mesh()[0]).area) / 4.0
            object.__setattr__(self, "_silhouette_cache", cached)
        return cached

    def _to_o(self, V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        T = self.T_o_mesh
        return (V * np.asarray(self.mesh_scale)) @ T[:3, :3].T + T[:3, 3], F

    def symmetry_transforms(self, n_axis_steps: int = 12) -> tuple[np.ndarray, ...]:
        """All symmetry transforms (identity excluded); a continuous axis is sampled at
        ``n_axis_steps`` equal angles and composed with the discrete ``symmetries``."""
        if self.symmetry != "continuous" or self.symmetry_axis is None:
            return self.symmetries
        if n_axis_steps < 1:
            raise ValueError(f"n_axis_steps must be >= 1, got {n_axis_steps}")
        axis = np.asarray(self.symmetry_axis, float)
        spins = [make_T(exp_so3(axis * (2.0 * np.pi * k / n_axis_steps))) for k in range(n_axis_steps)]
        out = [A @ S for S in (np.eye(4), *self.symmetries) for A in spins]
        return tuple(out[1:])  # out[0] is the identity


def resolve_mesh_path(spec: str, base_dir: Path) -> Path:
    """Absolute path of a ``mesh`` entry: ``pybullet_data:<rel>`` or relative to ``base_dir``."""
    if spec.startswith(PYBULLET_DATA_PREFIX):
        import pybullet_data  # a plain data package: only its directory is used

        return (Path(pybullet_data.getDataPath()) / spec[len(PYBULLET_DATA_PREFIX) :]).resolve()
    return (Path(base_dir) / spec).resolve()


def load_obj_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a Wavefront OBJ as (vertices Nx3, triangles Mx3 int64) in file units.

    Uses ``v`` (first three coordinates) and ``f`` lines (``a``, ``a/b``, ``a//c``,
    ``a/b/c``; negative indices count back from the last vertex so far; polygons are
    fan-triangulated); everything else (``vt``, ``vn``, ``o``, ``g``, ``s``, ``usemtl``,
    ``mtllib``, ``l``, comments) is ignored. Raises ValueError on an invalid mesh.
    """
    st = Path(path).stat() if Path(path).is_file() else None
    if st is None:
        raise ValueError(f"{path}: mesh file does not exist")
    V, F = _parse_obj(str(Path(path).resolve()), st.st_mtime_ns, st.st_size)
    return V.copy(), F.copy()


@functools.lru_cache(maxsize=64)
def _parse_obj(path: str, _mtime_ns: int, _size: int) -> tuple[np.ndarray, np.ndarray]:
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    for line in Path(path).read_text(errors="replace").splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        try:
            if parts[0] == "v":
                verts.append([float(x) for x in parts[1:4]])
            elif parts[0] == "f":
                idx = [int(p.split("/")[0]) for p in parts[1:]]
                if 0 in idx:
                    raise ValueError("OBJ indices start at 1")
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                for k in range(1, len(idx) - 1):  # fan-triangulate polygons
                    faces.append([idx[0], idx[k], idx[k + 1]])
        except ValueError as e:
            raise ValueError(f"{path}: not a valid triangle mesh ({e}: {line.strip()!r})") from None
    V = np.asarray(verts, dtype=float)
    F = np.asarray(faces, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or len(F) == 0 or F.max() >= len(V) or F.min() < 0:
        raise ValueError(f"{path}: not a valid triangle mesh")
    if not np.all(np.isfinite(V)):
        raise ValueError(f"{path}: not a valid triangle mesh (non-finite vertex)")
    V.setflags(write=False)
    F.setflags(write=False)
    return V, F


def sample_surface(
    V: np.ndarray, F: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted uniform surface samples: (points Nx3, exact face normals Nx3)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    cr = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cr, axis=1)
    normals = cr / np.maximum(2.0 * area[:, None], 1e-15)
    tri = rng.choice(len(F), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    pts = a[tri] + u[:, None] * (b[tri] - a[tri]) + v[:, None] * (c[tri] - a[tri])
    return pts, normals[tri]


class UnknownObjectError(ValueError):
    """An object id found in none of the directories searched."""


def object_search_path(objects_dirs: Sequence[Path | str] = ()) -> tuple[Path, ...]:
    """The directories searched for object models, first match wins: ``objects_dirs``, then
    the entries of ``$POSEGRASP_OBJECTS_PATH`` (os.pathsep-separated; empty entries ignored),
    then ``assets/objects/``. Resolved, duplicates dropped; a directory need not exist."""
    env = [e for e in os.environ.get(OBJECTS_PATH_ENV, "").split(os.pathsep) if e.strip()]
    out: list[Path] = []
    for d in (*objects_dirs, *env, ASSETS_DIR):
        p = Path(d).expanduser().resolve()
        if p not in out:
            out.append(p)
    return tuple(out)


def _dirs(assets_dir: ObjectDirs) -> tuple[Path, ...]:
    if assets_dir is None:
        return object_search_path()
    if isinstance(assets_dir, (str, Path)):
        return (Path(assets_dir),)
    return tuple(Path(d) for d in assets_dir)


def find_object_models(assets_dir: ObjectDirs = None) -> dict[str, Path]:
    """``{id: TOML path}`` of every model on the path (first directory that has the id wins),
    sorted by id. ``assets_dir``: None = :func:`object_search_path`, one directory = only it,
    a sequence = those directories in order."""
    found: dict[str, Path] = {}
    for d in _dirs(assets_dir):
        for p in sorted(Path(d).glob("*.toml")):
            found.setdefault(p.stem, p)
    return dict(sorted(found.items()))


def list_object_models(assets_dir: ObjectDirs = None) -> list[str]:
    """Ids of the models on the path (one ``<id>.toml`` each), sorted (see
    :func:`find_object_models` for ``assets_dir``)."""
    return list(find_object_models(assets_dir))


def _vec3(d: dict, key: str, path: Path, default: tuple[float, float, float]) -> tuple[float, ...]:
    v = d.get(key, default)
    try:
        out = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: {key} must be three numbers, got {v!r}") from None
    if len(out) != 3 or not all(np.isfinite(out)):
        raise ValueError(f"{path}: {key} must be three finite numbers, got {v!r}")
    return out


def _mesh_scale(d: dict, path: Path) -> tuple[float, float, float]:
    s = d.get("mesh_scale", 1.0)
    if isinstance(s, (int, float)) and not isinstance(s, bool):
        s = [s, s, s]
    out = _vec3({"mesh_scale": s}, "mesh_scale", path, (1.0, 1.0, 1.0))
    if min(out) <= 0.0:
        raise ValueError(f"{path}: mesh_scale must be positive, got {s!r}")
    return out  # type: ignore[return-value]


def _symmetry(d: dict, path: Path) -> tuple[str, tuple[np.ndarray, ...], np.ndarray | None]:
    sym = d.get("symmetry", "none")
    if sym not in SYMMETRY_KINDS:
        raise ValueError(f"{path}: symmetry must be one of {SYMMETRY_KINDS}, got {sym!r}")
    axis = None
    if sym == "continuous":
        if "symmetry_axis" not in d:
            raise ValueError(
                f"{path}: symmetry must be 'none' or 'discrete', got 'continuous' without "
                "symmetry_axis (a continuous symmetry needs symmetry_axis = [x, y, z])"
            )
        a = np.asarray(_vec3(d, "symmetry_axis", path, (0.0, 0.0, 1.0)))
        if abs(np.linalg.norm(a) - 1.0) > 1e-6:
            raise ValueError(f"{path}: symmetry_axis must be a unit vector, got {a.tolist()}")
        axis = a / np.linalg.norm(a)
    elif "symmetry_axis" in d:
        raise ValueError(f"{path}: symmetry_axis is only allowed with symmetry = 'continuous'")
    rv = d.get("symmetry_rotvecs", [])
    if sym == "none" and rv:
        raise ValueError(f"{path}: symmetry_rotvecs given but symmetry = 'none'")
    syms = tuple(make_T(exp_so3(np.asarray(_vec3({"r": r}, "r", path, (0, 0, 0))))) for r in rv)
    return sym, syms, axis


def load_object_model(object_id: str, assets_dir: ObjectDirs = None) -> ObjectModel:
    """Load ``<dir>/<object_id>.toml`` from the first directory that has it; ``assets_dir``:
    None = the search path (:func:`object_search_path`), one directory = only it, a
    sequence = those in order. An id found nowhere raises :class:`UnknownObjectError` naming
    the known ids and the directories searched; a bad file raises ValueError."""
    dirs = _dirs(assets_dir)
    path = next((p for p in (Path(d) / f"{object_id}.toml" for d in dirs) if p.is_file()), None)
    if path is None:
        known = ", ".join(list_object_models(dirs)) or "none"
        raise UnknownObjectError(
            f"unknown object model {object_id!r}: no {object_id}.toml in {', '.join(map(str, dirs))} "
            f"(known ids: {known}; add one with `posegrasp objects add MESH --id {object_id}`)"
        )
    d = tomllib.loads(path.read_text())
    extra = set(d) - _KNOWN_KEYS
    if extra:
        raise ValueError(f"{path}: unknown keys {sorted(extra)}")
    missing = [k for k in ("mesh", "extent_m", "mass_kg") if k not in d]
    if missing:
        raise ValueError(f"{path}: missing required keys {missing}")
    if d.get("id") != object_id:
        raise ValueError(f"{path}: id {d.get('id')!r} does not match file name")
    sym, syms, axis = _symmetry(d, path)
    ext = tuple(float(x) for x in d["extent_m"])
    if len(ext) != 3 or min(ext) <= 0:
        raise ValueError(f"{path}: extent_m must be three positive lengths")
    mass, friction = float(d["mass_kg"]), float(d.get("friction", 0.8))
    if not (mass > 0.0 and np.isfinite(mass)):
        raise ValueError(f"{path}: mass_kg must be positive, got {mass}")
    if not (friction >= 0.0 and np.isfinite(friction)):
        raise ValueError(f"{path}: friction must be >= 0, got {friction}")
    col = d.get("collision_mesh")
    return ObjectModel(
        object_id=object_id,
        mesh_path=resolve_mesh_path(d["mesh"], path.parent),
        extent_m=ext,  # type: ignore[arg-type]
        mass_kg=mass,
        friction=friction,
        symmetry=sym,
        symmetries=syms,
        symmetry_axis=axis,
        collision_mesh_path=resolve_mesh_path(col, path.parent) if col else None,
        mesh_scale=_mesh_scale(d, path),
        origin_offset_m=_vec3(d, "origin_offset_m", path, (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
        origin_rotvec_rad=_vec3(d, "origin_rotvec_rad", path, (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
        source_dir=path.parent.resolve(),
    )
