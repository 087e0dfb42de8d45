"""Read a user's mesh (OBJ/STL/PLY) and make it a closed, consistently wound, outward-facing
triangle mesh, or say why it cannot be. The only module of the project that imports trimesh.

Repairs, in order (:func:`repair_mesh`): merge vertices closer than ``merge_tol_m`` (texture
and normal seams split them in most exported files), drop degenerate and duplicate triangles
and unused vertices, make the winding consistent, fill small holes (a boundary loop whose fan
patch has at most ``max_hole_area_frac`` of the surface area; a new vertex at the loop's
centroid), orient every closed piece outwards and drop loose pieces with less than
``min_piece_volume_frac`` of the volume. A mesh that still has a boundary or an edge shared by
more than two triangles is refused, naming how many and how large.

Units: metres after ``scale`` (file units x scale); vertices in the mesh file's frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from tools.objects.errors import ObjectInputError

__all__ = [
    "MESH_SUFFIXES",
    "MassProperties",
    "RepairReport",
    "mass_properties",
    "read_mesh",
    "repair_mesh",
]

MESH_SUFFIXES = (".obj", ".stl", ".ply")


@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair_mesh` changed (counts; areas and volumes as fractions)."""

    merged_vertices: int
    dropped_triangles: int  # degenerate or duplicate
    flipped_triangles: int  # winding made consistent or pieces turned outwards
    filled_holes: int
    filled_area_frac: float  # of the surface area, all filled holes together
    dropped_pieces: int
    n_pieces: int

    def summary(self) -> str:
        parts = [
            f"{self.merged_vertices} vertices merged" if self.merged_vertices else "",
            f"{self.dropped_triangles} degenerate or duplicate triangles dropped"
            if self.dropped_triangles
            else "",
            f"{self.flipped_triangles} triangles re-wound" if self.flipped_triangles else "",
            f"{self.filled_holes} holes filled ({100 * self.filled_area_frac:.2f}% of the surface)"
            if self.filled_holes
            else "",
            f"{self.dropped_pieces} loose pieces dropped" if self.dropped_pieces else "",
        ]
        done = ", ".join(p for p in parts if p)
        return (done or "nothing to repair") + f"; {self.n_pieces} closed piece(s)"


@dataclass(frozen=True)
class MassProperties:
    """Uniform-density solid: volume (m^3), centre of mass (m) and the inertia tensor per unit
    density about the centre of mass (m^5; times kg/m^3 gives kg m^2), in the mesh's frame."""

    volume_m3: float
    com_m: np.ndarray
    inertia_per_density_m5: np.ndarray


def read_mesh(path: Path | str, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(vertices Nx3 in m, triangles Mx3) of an OBJ, STL or PLY file times ``scale``; all of
    the file's pieces together. Raises ObjectInputError for a file that cannot be read."""
    path = Path(path)
    if not path.is_file():
        raise ObjectInputError(f"cannot read {path}: no such file")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ObjectInputError(
            f"cannot read {path}: unsupported format {path.suffix!r} (use one of {', '.join(MESH_SUFFIXES)})"
        )
    if not (np.isfinite(scale) and scale > 0.0):
        raise ObjectInputError(f"--scale must be a positive number, got {scale}")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types on a broken file
        raise ObjectInputError(f"cannot read {path}: {type(e).__name__}: {e}") from None
    V = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=float)
    F = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if len(F) == 0 or V.ndim != 2 or V.shape[1] != 3:
        raise ObjectInputError(f"cannot read {path}: no triangles in the file")
    if not np.all(np.isfinite(V)):
        raise ObjectInputError(f"cannot read {path}: non-finite vertex coordinates")
    used = np.unique(F)
    V, F = V[used] * scale, np.searchsorted(used, F)
    return V, F


def _boundary_loops(F: np.ndarray) -> tuple[list[list[int]], int, int]:
    """(hole loops as vertex lists in the order a filling patch must run, number of edges
    shared by more than two triangles, boundary vertices where loops touch)."""
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = np.sort(E, axis=1)
    uniq, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    n_nonmanifold = int(np.sum(counts > 2))
    boundary = E[counts[inverse.ravel()] == 1]  # directed (a, b) of the one triangle using it
    nxt: dict[int, int] = {}
    pinched = 0
    for a, b in boundary:  # the patch runs b -> a
        if int(b) in nxt:
            pinched += 1
        nxt[int(b)] = int(a)
    loops, seen = [], set()
    for start in list(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        if v == start and len(loop) >= 3:
            loops.append(loop)
    return loops, n_nonmanifold, pinched


def _fill_holes(
    V: np.ndarray, F: np.ndarray, max_area_frac: float
) -> tuple[np.ndarray, np.ndarray, int, float, list[float]]:
    """Fan-fill every hole loop whose patch area is at most ``max_area_frac`` of the surface:
    (V, F, holes filled, filled area fraction, area fractions of the holes left open)."""
    loops, _, _ = _boundary_loops(F)
    area = float(trimesh.triangles.area(V[F]).sum())
    newV, newF, filled, filled_area, left = [V], [F], 0, 0.0, []
    n = len(V)
    for loop in loops:
        P = V[loop]
        c = P.mean(axis=0)
        tri = np.stack([P, np.roll(P, -1, axis=0), np.broadcast_to(c, P.shape)], axis=1)
        frac = float(trimesh.triangles.area(tri).sum()) / max(area, 1e-300)
        if frac > max_area_frac:
            left.append(frac)
            continue
        newV.append(c[None])
        newF.append(np.array([[a, b, n] for a, b in zip(loop, np.roll(loop, -1), strict=True)]))
        n, filled, filled_area = n + 1, filled + 1, filled_area + frac
    return np.vstack(newV), np.vstack(newF), filled, filled_area, left


def repair_mesh(
    V: np.ndarray,
    F: np.ndarray,
    merge_tol_m: float = 1e-6,
    max_hole_area_frac: float = 0.02,
    min_piece_volume_frac: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray, RepairReport]:
    """Closed, consistently wound, outward-facing (V, F) plus what was done (module docstring).
    Raises ObjectInputError naming why a mesh cannot be closed."""
    n_v0, n_f0 = len(V), len(F)
    digits = max(0, int(round(-np.log10(merge_tol_m))))
    m = trimesh.Trimesh(np.asarray(V, float), np.asarray(F, np.int64), process=False, validate=False)
    m.merge_vertices(merge_tex=True, merge_norm=True, digits_vertex=digits)
    merged = n_v0 - len(m.vertices)
    m.update_faces(m.nondegenerate_faces(height=merge_tol_m * 1e-3))
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    dropped = n_f0 - len(m.faces)
    if len(m.faces) < 4:
        raise ObjectInputError(f"not closed: only {len(m.faces)} triangles are left after merging vertices")
    before = m.faces.copy()
    trimesh.repair.fix_winding(m)
    Vr, Fr, filled, filled_area, left = _fill_holes(m.vertices, m.faces, max_hole_area_frac)
    _, n_nonmanifold, pinched = _boundary_loops(Fr)
    if n_nonmanifold:
        raise ObjectInputError(
            f"not repairable: {n_nonmanifold} edges are shared by more than two triangles (non-manifold)"
        )
    m = trimesh.Trimesh(Vr, Fr, process=False, validate=False)
    if left or pinched or not m.is_watertight:
        big = f"; the largest open hole is {100 * max(left):.1f}% of the surface" if left else ""
        raise ObjectInputError(
            f"not closed: {len(left) + pinched or 1} holes remain after filling those up to "
            f"{100 * max_hole_area_frac:.0f}% of the surface{big}"
        )
    trimesh.repair.fix_winding(m)
    if not m.is_winding_consistent:
        raise ObjectInputError(
            "not repairable: the triangles cannot be wound consistently (a one-sided surface)"
        )
    Fo = np.asarray(m.faces, np.int64).copy()
    labels = trimesh.graph.connected_component_labels(m.face_adjacency, node_count=len(Fo))
    T = np.asarray(m.vertices)[Fo]
    signed = np.einsum("ij,ij->i", T[:, 0], np.cross(T[:, 1], T[:, 2])) / 6.0
    vol = np.bincount(labels, weights=signed)
    keep = np.abs(vol) >= min_piece_volume_frac * max(float(np.abs(vol).sum()), 1e-300)
    Fo[vol[labels] < 0.0] = Fo[vol[labels] < 0.0][:, ::-1]  # turn inside-out pieces outwards
    n_flip = _count_flipped(before, Fo[: len(before)])
    Fo = Fo[keep[labels]]
    used = np.unique(Fo)
    report = RepairReport(merged, dropped, n_flip, filled, filled_area, int(np.sum(~keep)), int(keep.sum()))
    return np.asarray(m.vertices, float)[used], np.searchsorted(used, Fo), report


def _count_flipped(F0: np.ndarray, F1: np.ndarray) -> int:
    """Triangles (same vertex sets, same order of rows) whose orientation differs."""

    def parity(F: np.ndarray) -> np.ndarray:
        a, b, c = F[:, 0], F[:, 1], F[:, 2]
        return ((a < b).astype(int) + (b < c) + (c < a)) % 2

    return int(np.sum(parity(F0) != parity(F1)))


def mass_properties(V: np.ndarray, F: np.ndarray) -> MassProperties:
    """Volume, centre of mass and inertia per unit density of the closed mesh (V, F)."""
    mp = trimesh.Trimesh(V, F, process=False, validate=False).mass_properties
    return MassProperties(float(mp["volume"]), np.asarray(mp["center_mass"], float),
                          np.asarray(mp["inertia"], float))  # fmt: skip
