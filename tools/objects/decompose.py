"""Convex decomposition for collision: the parts physics, the planning scene and grasp generation
share. The only module of the project that imports coacd.

Each closed piece of the mesh is handled on its own (a model built from overlapping primitives
stays a set of primitives): a piece whose volume is within ``convex_volume_tol`` of its convex
hull's is one part, its hull; any other is decomposed by CoACD (collision-aware approximate
convex decomposition, seeded, hulls decimated to at most ``max_hull_vertices``); each part is
then replaced by its own convex hull, so every part is convex by construction. The parts are
written as one OBJ with an ``o`` line per part (:func:`parts_obj_text`), which PyBullet turns
into one convex collision shape per part (as ``pybullet_data``'s ``mug_col.obj``). Frame o, m.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull

__all__ = ["DecompositionConfig", "convex_decomposition", "hull_part", "is_convex", "parts_obj_text"]

log = logging.getLogger(__name__)
Part = tuple[np.ndarray, np.ndarray]  # (vertices Nx3 m, triangles Mx3), outward winding


@dataclass(frozen=True)
class DecompositionConfig:
    """CoACD settings (its own names): ``threshold`` is its concavity limit (fraction of the
    bounding-box diagonal); the rest bound its search and the size of each hull."""

    threshold: float = 0.05
    max_convex_hull: int = 24  # -1: no limit
    max_hull_vertices: int = 128
    mcts_iterations: int = 100
    mcts_nodes: int = 20
    resolution: int = 2000
    preprocess_mode: str = "off"  # the input is already closed and manifold
    convex_volume_tol: float = 0.002
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold <= 1.0:
            raise ValueError(f"decomposition threshold must be in (0, 1], got {self.threshold}")
        if self.max_hull_vertices < 4 or self.mcts_iterations < 1 or self.resolution < 100:
            raise ValueError("decomposition: max_hull_vertices >= 4, mcts_iterations >= 1, resolution >= 100")


def hull_part(V: np.ndarray) -> Part:
    """The convex hull of points V as an outward-wound triangle mesh (unused points dropped)."""
    h = ConvexHull(np.asarray(V, float))
    F = h.simplices.copy()
    T = h.points[F]
    outward = np.einsum("ij,ij->i", np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), h.equations[:, :3]) > 0
    F[~outward] = F[~outward][:, ::-1]
    used = np.unique(F)
    return h.points[used], np.searchsorted(used, F)


def _signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    T = V[F]
    return float(np.einsum("ij,ij->i", T[:, 0], np.cross(T[:, 1], T[:, 2])).sum() / 6.0)


def is_convex(V: np.ndarray, F: np.ndarray, tol_m: float = 1e-6) -> bool:
    """True if every vertex lies on or inside every face plane of the closed mesh (V, F)."""
    T = V[F]
    n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    keep = np.linalg.norm(n, axis=1) > 1e-18
    n = n[keep] / np.linalg.norm(n[keep], axis=1, keepdims=True)
    d = np.einsum("ij,ij->i", n, T[keep, 0])
    return bool(np.all(V @ n.T <= d + tol_m))


def _pieces(V: np.ndarray, F: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The connected closed pieces of (V, F), each with its own vertices."""
    n = len(V)
    rows = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    cols = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    adj = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, label = connected_components(adj, directed=False)
    out = []
    for k in np.unique(label[F[:, 0]]):
        Fk = F[label[F[:, 0]] == k]
        used = np.unique(Fk)
        out.append((V[used], np.searchsorted(used, Fk)))
    return out


def convex_decomposition(V: np.ndarray, F: np.ndarray, cfg: DecompositionConfig | None = None) -> list[Part]:
    """Convex parts (module docstring) of the closed, outward-wound mesh (V, F); each closed
    piece of it (e.g. overlapping primitives) is decomposed on its own."""
    cfg = cfg or DecompositionConfig()
    parts: list[Part] = []
    for Vk, Fk in _pieces(np.asarray(V, float), np.asarray(F, np.int64)):
        hull = hull_part(Vk)
        if _signed_volume(Vk, Fk) >= (1.0 - cfg.convex_volume_tol) * _signed_volume(*hull):
            parts.append(hull)
        else:
            parts += _coacd(Vk, Fk, cfg)
    parts.sort(key=lambda p: tuple(np.round(p[0].mean(axis=0), 6)))  # a stable order
    log.info("convex decomposition: %d convex parts", len(parts))
    return parts


def _coacd(V: np.ndarray, F: np.ndarray, cfg: DecompositionConfig) -> list[Part]:
    import coacd  # heavy native module: only when a piece is concave

    coacd.set_log_level("error")
    raw = coacd.run_coacd(
        coacd.Mesh(V, F),
        threshold=cfg.threshold,
        max_convex_hull=cfg.max_convex_hull,
        preprocess_mode=cfg.preprocess_mode,
        resolution=cfg.resolution,
        mcts_nodes=cfg.mcts_nodes,
        mcts_iterations=cfg.mcts_iterations,
        decimate=True,
        max_ch_vertex=cfg.max_hull_vertices,
        seed=cfg.seed,
    )
    return [hull_part(np.asarray(pv, float)) for pv, _ in raw if len(pv) >= 4]


def parts_obj_text(parts: Sequence[Part], header: str) -> str:
    """An OBJ with one ``o part_<k>`` object per convex part (m, 6 decimals)."""
    lines = [f"# {ln}" for ln in header.splitlines()]
    base = 1
    for k, (V, F) in enumerate(parts):
        lines.append(f"o part_{k}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in F]
        base += len(V)
    return "\n".join(lines) + "\n"
