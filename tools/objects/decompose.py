"""Convex decomposition for collision: the parts physics, the planning scene and grasp generation
share. The only module of the project that imports coacd.

Each closed piece of the mesh is handled on its own (a model built from overlapping primitives
stays a set of primitives): a piece whose volume is within ``convex_volume_tol`` of its convex
hull's is one part, its hull; any other is decomposed by CoACD (collision-aware approximate
convex decomposition, seeded, hulls decimated to at most ``max_hull_vertices``; in a spawned
worker process, so a crash of its native code is a retry, with CoACD's own preprocessing and
another seed, then PyBullet's V-HACD, and an error naming each failure if all fail); each part is
then replaced by its own convex hull, so every part is convex by construction. The parts are
written as one OBJ with an ``o`` line per part (:func:`parts_obj_text`), which PyBullet turns
into one convex collision shape per part (as ``pybullet_data``'s ``mug_col.obj``). Frame o, m.
"""

from __future__ import annotations

import logging
import multiprocessing
import tempfile
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, TimeoutError
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull

from tools.objects.errors import ObjectInputError

__all__ = [
    "DecompositionConfig",
    "DecompositionError",
    "convex_decomposition",
    "hull_part",
    "is_convex",
    "parts_obj_text",
]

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
    with _Isolated() as worker:
        for Vk, Fk in _pieces(np.asarray(V, float), np.asarray(F, np.int64)):
            hull = hull_part(Vk)
            if _signed_volume(Vk, Fk) >= (1.0 - cfg.convex_volume_tol) * _signed_volume(*hull):
                parts.append(hull)
            else:
                parts += _decompose_piece(worker, Vk, Fk, cfg)
    parts.sort(key=lambda p: tuple(np.round(p[0].mean(axis=0), 6)))  # a stable order
    log.info("convex decomposition: %d convex parts", len(parts))
    return parts


class DecompositionError(ObjectInputError):
    """Every attempt to decompose a concave piece failed (the message says how)."""


class _Isolated:
    """A one-process pool (spawned) that runs the native decomposers: a crash of the native
    code (CoACD has segfaulted here on a repaired random mesh) kills the worker, not the caller,
    and the next call gets a fresh worker."""

    def __init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> _Isolated:
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def _stop_workers(self) -> None:
        """Shut the pool down and end its worker: one still running a timed-out decomposition
        would go on taking a core beside the next attempt and hold the caller's exit (the pool's
        shutdown does not stop a running task; set f's rnd_610 at b1c052c: the worker ran on
        after its 600 s)."""
        procs = list((getattr(self._pool, "_processes", None) or {}).values())  # CPython's pool
        self._pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
                proc.join(5.0)
                if proc.is_alive():
                    proc.kill()
                    proc.join(5.0)

    def run(self, fn, *args, timeout_s: float = 600.0):
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
        try:
            return self._pool.submit(fn, *args).result(timeout=timeout_s)
        except (BrokenProcessPool, TimeoutError) as e:
            self._stop_workers()
            self._pool = None
            raise DecompositionError("the worker died (native crash)" if isinstance(e, BrokenProcessPool)
                                     else f"no result within {timeout_s:.0f} s") from e  # fmt: skip


def _decompose_piece(worker: _Isolated, V: np.ndarray, F: np.ndarray, cfg: DecompositionConfig) -> list[Part]:
    """CoACD as configured; if its worker dies, CoACD with its own manifold preprocessing and
    another seed; then PyBullet's V-HACD. Each part replaced by its convex hull."""
    attempts = [
        ("CoACD", _coacd_raw, cfg),
        ("CoACD (preprocessed, seed + 1)", _coacd_raw, replace(cfg, preprocess_mode="on", seed=cfg.seed + 1)),
        ("V-HACD", _vhacd_raw, cfg),
    ]
    failures = []
    for name, fn, c in attempts:
        try:
            raw = worker.run(fn, V, F, c)
        except DecompositionError as e:
            log.warning("convex decomposition: %s failed on a %d-triangle piece: %s", name, len(F), e)
            failures.append(f"{name}: {e}")
            continue
        parts = [hull_part(np.asarray(pv, float)) for pv in raw if len(pv) >= 4]
        if parts:
            if failures:
                log.warning("convex decomposition: %s used instead (%s)", name, "; ".join(failures))
            return parts
        failures.append(f"{name}: no part")
    raise DecompositionError("convex decomposition failed on a concave piece: " + "; ".join(failures))


def _coacd_raw(V: np.ndarray, F: np.ndarray, cfg: DecompositionConfig) -> list[np.ndarray]:
    import coacd  # heavy native module: only when a piece is concave, in the worker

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
    return [np.asarray(pv, float) for pv, _ in raw]


def _vhacd_raw(V: np.ndarray, F: np.ndarray, cfg: DecompositionConfig) -> list[np.ndarray]:
    """PyBullet's built-in V-HACD on an OBJ written to a temporary directory: the parts' vertices."""
    import pybullet  # in the worker

    with tempfile.TemporaryDirectory() as d:
        src, out, logf = (str(Path(d) / n) for n in ("in.obj", "out.obj", "log.txt"))
        Path(src).write_text(parts_obj_text([(V, F)], "piece"))
        pybullet.vhacd(src, out, logf, resolution=100000, maxNumVerticesPerCH=cfg.max_hull_vertices)
        parts, cur = [], []
        for line in Path(out).read_text().splitlines():
            if line.startswith("o ") and cur:
                parts.append(np.array(cur, float))
                cur = []
            elif line.startswith("v "):
                cur.append([float(x) for x in line.split()[1:4]])
        if cur:
            parts.append(np.array(cur, float))
        return parts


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
