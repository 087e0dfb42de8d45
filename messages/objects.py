"""Known object models (``assets/objects/<id>.toml`` + mesh), shared by all nodes.

The object frame ``o`` is the mesh frame. Pure numpy; no engine imports.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from messages.se3 import exp_so3, make_T

ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets" / "objects"

__all__ = ["ASSETS_DIR", "ObjectModel", "load_object_model", "load_obj_mesh", "sample_surface"]


@dataclass(frozen=True)
class ObjectModel:
    """A rigid object known to every node (units: m, kg)."""

    object_id: str
    mesh_path: Path
    extent_m: tuple[float, float, float]
    mass_kg: float
    friction: float
    symmetry: str  # "none" | "discrete"
    symmetries: tuple[np.ndarray, ...]  # 4x4 object-frame transforms, identity excluded

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices Nx3 m, triangles Mx3 int) in the object frame."""
        return load_obj_mesh(self.mesh_path)


def load_obj_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangulated Wavefront OBJ (``v`` and ``f`` lines only)."""
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            idx = [int(p.split("/")[0]) - 1 for p in parts[1:]]
            for k in range(1, len(idx) - 1):  # fan-triangulate polygons
                faces.append([idx[0], idx[k], idx[k + 1]])
    V = np.asarray(verts, dtype=float)
    F = np.asarray(faces, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or len(F) == 0 or F.max() >= len(V) or F.min() < 0:
        raise ValueError(f"{path}: not a valid triangle mesh")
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


def load_object_model(object_id: str, assets_dir: Path = ASSETS_DIR) -> ObjectModel:
    """Load ``<assets_dir>/<object_id>.toml``; raises ValueError on a bad file."""
    path = Path(assets_dir) / f"{object_id}.toml"
    if not path.is_file():
        raise ValueError(f"unknown object model {object_id!r}: no {path}")
    d = tomllib.loads(path.read_text())
    known = {"id", "mesh", "extent_m", "mass_kg", "friction", "symmetry", "symmetry_rotvecs"}
    extra = set(d) - known
    if extra:
        raise ValueError(f"{path}: unknown keys {sorted(extra)}")
    missing = [k for k in ("mesh", "extent_m", "mass_kg") if k not in d]
    if missing:
        raise ValueError(f"{path}: missing required keys {missing}")
    if d.get("id") != object_id:
        raise ValueError(f"{path}: id {d.get('id')!r} does not match file name")
    sym = d.get("symmetry", "none")
    if sym not in ("none", "discrete"):
        raise ValueError(f"{path}: symmetry must be 'none' or 'discrete', got {sym!r}")
    syms = tuple(make_T(exp_so3(np.asarray(r, float))) for r in d.get("symmetry_rotvecs", []))
    ext = tuple(float(x) for x in d["extent_m"])
    if len(ext) != 3 or min(ext) <= 0:
        raise ValueError(f"{path}: extent_m must be three positive lengths")
    return ObjectModel(
        object_id=object_id,
        mesh_path=(path.parent / d["mesh"]).resolve(),
        extent_m=ext,  # type: ignore[arg-type]
        mass_kg=float(d["mass_kg"]),
        friction=float(d.get("friction", 0.8)),
        symmetry=sym,
        symmetries=syms,
    )
