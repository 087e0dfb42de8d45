"""Detect the rotational symmetries of a closed mesh: rotations about axes through the centre
of mass that map its surface onto itself within a tolerance.

Method (frame o, origin = centre of mass; units m, rad):

1. **Surface samples.** ``n_query`` area-weighted surface points with their normals, and a
   denser reference set of ``n_reference`` in a k-d tree (both seeded).
2. **Residual of a rotation R.** Each rotated query point's distance to the surface: the
   point-to-plane distance to the nearest of its ``k`` nearest reference samples whose normal
   agrees with the rotated normal (within 45 deg), else the distance to the nearest sample. The
   residual is the ``quantile`` (99 %) of those distances; R is a symmetry if it is at most
   ``tol_m``.
3. **Candidate axes**: the principal axes of inertia, the axes of o, the normals of the
   largest convex-hull facets and the directions to the farthest hull vertices (deduplicated
   within 1 deg).
4. **Continuous axis**: an axis whose rotations by three unrelated angles (0.29, 1.32, 2.51
   rad) all pass; then the half turn about one axis perpendicular to it is tried (a cylinder's
   end-over-end flip; with a continuous axis every perpendicular half turn is then one too).
5. **Discrete group**: the turns 2 pi / n (n = 2 ... 12) that pass about each axis generate a
   group (closure, duplicates within 1e-6 merged); every element is checked again. If the
   closure does not stay a finite, checked group (inexact axes of a mesh with rounded
   coordinates), the highest-order turn and a half turn about an axis made exactly
   perpendicular to it are tried (a dihedral group), then that turn alone (a cyclic group).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from messages.objects import sample_surface
from messages.se3 import exp_so3, log_so3

__all__ = ["SymmetryConfig", "SymmetryResult", "detect_symmetry", "symmetry_residual"]

_CONT_ANGLES_RAD = (0.2913, 1.3170, 2.5069)


@dataclass(frozen=True)
class SymmetryConfig:
    """Symmetry detection settings (module docstring); ``tol_m`` is the surface tolerance."""

    tol_m: float = 0.001
    quantile: float = 0.99
    n_query: int = 3000
    n_reference: int = 40000
    k: int = 8
    max_order: int = 12
    max_group: int = 60
    n_facet_axes: int = 12
    n_vertex_axes: int = 12
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.tol_m > 0.0 or not 0.5 <= self.quantile <= 1.0:
            raise ValueError("symmetry: tol_m must be > 0 and quantile in [0.5, 1]")
        if min(self.n_query, self.n_reference, self.k, self.max_group) < 1 or self.max_order < 2:
            raise ValueError("symmetry: sample counts, k and max_group must be >= 1, max_order >= 2")


@dataclass(frozen=True)
class SymmetryResult:
    """Proposed symmetry in the TOML's terms: ``kind`` "none" | "discrete" | "continuous",
    ``axis`` (unit, frame o) for "continuous", ``rotvecs`` the discrete rotations (identity
    excluded; for "continuous" the extra ones), ``residual_m`` the worst residual among them."""

    kind: str
    axis: np.ndarray | None = None
    rotvecs: tuple[np.ndarray, ...] = ()
    residual_m: float = 0.0
    generators: tuple[tuple[np.ndarray, int], ...] = field(default=())  # (axis, order); order 0: continuous

    def describe(self) -> str:
        """One line for a person: the kind, the axes and orders found."""
        if self.kind == "none":
            return "none"

        def ax(a: np.ndarray) -> str:
            return f"[{a[0] + 0.0:+.3f} {a[1] + 0.0:+.3f} {a[2] + 0.0:+.3f}]"

        gens = ", ".join(
            f"{'any rotation' if n == 0 else f'{n}-fold'} about {ax(a)}" for a, n in self.generators
        )
        n_rot = f"{len(self.rotvecs)} discrete rotations" if self.kind == "discrete" else "continuous"
        return f"{self.kind}: {gens} ({n_rot}, worst residual {1e3 * self.residual_m:.2f} mm)"


class _Surface:
    def __init__(self, V: np.ndarray, F: np.ndarray, cfg: SymmetryConfig) -> None:
        rng = np.random.default_rng(cfg.seed)
        cr = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        ok = np.linalg.norm(cr, axis=1) > 1e-15
        self.Q, self.NQ = sample_surface(V, F[ok], cfg.n_reference, rng)
        self.P, self.NP = sample_surface(V, F[ok], cfg.n_query, rng)
        self.tree = cKDTree(self.Q)
        self.cfg = cfg

    def residual(self, R: np.ndarray, n: int | None = None) -> float:
        P, N = self.P[:n] @ R.T, self.NP[:n] @ R.T
        dist, idx = self.tree.query(P, k=self.cfg.k)
        diff = P[:, None, :] - self.Q[idx]
        plane = np.abs(np.einsum("pkj,pkj->pk", diff, self.NQ[idx]))
        agree = np.einsum("pj,pkj->pk", N, self.NQ[idx]) > math.cos(math.radians(45.0))
        d = np.where(agree.any(axis=1), np.min(np.where(agree, plane, np.inf), axis=1), dist[:, 0])
        return float(np.quantile(d, self.cfg.quantile))

    def passes(self, R: np.ndarray) -> tuple[bool, float]:
        tol = self.cfg.tol_m
        if self.residual(R, 300) > 2.0 * tol:  # cheap screen on the first samples
            return False, math.inf
        r = self.residual(R)
        return r <= tol, r


def symmetry_residual(
    V: np.ndarray, F: np.ndarray, R: np.ndarray, cfg: SymmetryConfig | None = None
) -> float:
    """The residual (m, module docstring step 2) of rotation ``R`` on the mesh (V, F)."""
    return _Surface(np.asarray(V, float), np.asarray(F), cfg or SymmetryConfig()).residual(np.asarray(R))


def _candidate_axes(V: np.ndarray, inertia: np.ndarray | None, cfg: SymmetryConfig) -> list[np.ndarray]:
    axes: list[np.ndarray] = []
    if inertia is not None:
        axes += list(np.linalg.eigh(inertia)[1].T)
    axes += list(np.eye(3)[::-1])  # z first: a symmetry axis there is the common case
    hull = ConvexHull(V)
    T = V[hull.simplices]
    areas = np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1)
    normals = np.round(hull.equations[:, :3], 6)
    _, first, inv = np.unique(normals, axis=0, return_index=True, return_inverse=True)
    plane_area = np.bincount(inv.ravel(), weights=areas)
    axes += list(hull.equations[first[np.argsort(-plane_area)[: cfg.n_facet_axes]], :3])
    Vh = V[hull.vertices]
    far = Vh[np.argsort(-np.linalg.norm(Vh, axis=1))[: cfg.n_vertex_axes]]
    axes += [v for v in far if np.linalg.norm(v) > 1e-9]
    out: list[np.ndarray] = []
    for a in axes:
        a = np.asarray(a, float) / np.linalg.norm(a)
        if not any(abs(float(a @ b)) > math.cos(math.radians(1.0)) for b in out):
            out.append(a if a[np.argmax(np.abs(a))] > 0 else -a)
    return out


def _closure(gens: list[np.ndarray], max_size: int) -> list[np.ndarray] | None:
    group = [np.eye(3)]
    frontier = list(gens)
    while frontier:
        S = frontier.pop()
        if any(np.abs(S - G).max() < 1e-6 for G in group):
            continue
        group.append(S)
        if len(group) > max_size:
            return None
        frontier.extend(S @ G for G in list(group))
    return group


def detect_symmetry(
    V: np.ndarray, F: np.ndarray, inertia: np.ndarray | None = None, cfg: SymmetryConfig | None = None
) -> SymmetryResult:
    """The symmetries of the closed mesh (V, F) in frame o (origin = centre of mass), with
    ``inertia`` (3x3, any scale) to add its principal axes to the candidates."""
    cfg = cfg or SymmetryConfig()
    V, F = np.asarray(V, float), np.asarray(F)
    surf = _Surface(V, F, cfg)
    axes = _candidate_axes(V, inertia, cfg)
    for a in axes:  # 4. a continuous axis
        res = [surf.passes(exp_so3(a * t)) for t in _CONT_ANGLES_RAD]
        if all(ok for ok, _ in res):
            e = np.eye(3)[int(np.argmin(np.abs(a)))]
            u = (e - (e @ a) * a) / np.linalg.norm(e - (e @ a) * a)
            ok, r = surf.passes(exp_so3(math.pi * u))
            worst = max(r for _, r in res)
            if ok:
                return SymmetryResult("continuous", a, (math.pi * u,), max(worst, r), ((a, 0), (u, 2)))
            return SymmetryResult("continuous", a, (), worst, ((a, 0),))
    found: list[tuple[np.ndarray, int, float]] = []  # 5. discrete turns
    for a in axes:
        for n in range(cfg.max_order, 1, -1):
            if any(np.allclose(a, b) and m % n == 0 for b, m, _ in found):
                continue  # implied by a higher order already found about this axis
            ok, r = surf.passes(exp_so3(a * 2.0 * math.pi / n))
            if ok:
                found.append((a, n, r))
    if not found:
        return SymmetryResult("none")
    found.sort(key=lambda f: -f[1])
    group, found = _checked_group(surf, found, cfg.max_group)
    worst = max(surf.residual(G) for G in group[1:])
    rotvecs = tuple(log_so3(G) for G in group[1:])
    return SymmetryResult("discrete", None, rotvecs, worst, tuple((a, n) for a, n, _ in found))


def _checked_group(
    surf: _Surface, found: list[tuple[np.ndarray, int, float]], max_size: int
) -> tuple[list[np.ndarray], list[tuple[np.ndarray, int, float]]]:
    """The largest group, exactly closed and every element checked, of: all turns found; else
    the highest-order turn with one half turn about an axis made exactly perpendicular to it (a
    dihedral group: the axes of a mesh with rounded coordinates are a little off, and the
    closure of inexact axes does not end); else the cyclic group of the highest-order turn."""
    a, n, _ = found[0]
    tries = [found]
    perp = [f for f in found[1:] if f[1] == 2 and abs(float(f[0] @ a)) < 0.01]
    if perp:
        b = perp[0][0] - float(perp[0][0] @ a) * a
        tries.append([found[0], (b / np.linalg.norm(b), 2, perp[0][2])])
    for gens in tries:
        group = _closure([exp_so3(g * 2.0 * math.pi / m) for g, m, _ in gens], max_size)
        if group is not None and all(surf.passes(G)[0] for G in group[1:]):
            return group, gens
    return [exp_so3(a * 2.0 * math.pi * k / n) for k in range(n)], found[:1]
