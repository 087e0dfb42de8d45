"""Near-symmetries of an object model: rotations that map its surface *nearly* onto itself.

A declared symmetry S (``ObjectModel.symmetries``, a continuous axis) makes ``T_bo @ S`` the same
observation as ``T_bo``. A near-symmetry N is a rigid motion in frame o that a camera can tell
apart only by a small part of the surface: a lego brick turned upside down (its studs), a mug
spun about its axis (its handle), a prism whose cross-section is almost square. Registration
may land on ``T_co @ N`` as easily as on ``T_co``; the front end therefore refines and scores
both, and the back end keeps them apart.

Method (frame o; units m, rad; pure numpy, seeded, cached per model):

1. ``n_query`` area-weighted surface samples with their face normals, and ``n_reference`` more
   (:func:`messages.objects.sample_surface`). The distance of a moved query point to the surface
   is the point-to-plane distance to its nearest reference sample when their normals agree
   (within 60 deg), else the distance to that sample; distances are capped at ``cap_m``.
2. Candidate axes through the centroid of the surface: the axes of frame o (``objects add``
   puts them on the principal axes; a hand-written model on its faces), then the principal axes
   of the samples (merged within ``axis_merge_deg``: where two principal moments are nearly
   equal, e.g. a square brick, the principal axes in their plane are arbitrary). Each candidate
   is a rotation R about an axis, followed by the translation that best re-fits the moved
   surface (point-to-plane least squares over the samples within ``cap_m``, at most
   ``refine_iterations`` times on the screen's samples).
3. Candidates: turns of 180 and +-90 deg about every axis; an axis about which a turn of
   ``spin_step_deg`` and one of 0.29 x 360 deg (commensurate with nothing) both pass is a near
   axis of revolution, and its spins k x ``spin_step_deg`` are candidates too.
4. A candidate is a near-symmetry when the ``median`` of its distances is at most
   ``median_tol_m`` and their ``high_percentile`` at most ``high_tol_m``; a cheap screen on the
   first ``screen_points`` samples (median above 1.5 x the tolerance) rejects most of the others.
5. Candidates within ``declared_tol_deg`` of the declared group (discrete and continuous) are
   the declared symmetries (20 deg: a registration started there returns into the basin of the
   primary, e.g. a hexagonal prism spun by 45 = 60 - 15 deg): dropped; of candidates within
   ``declared_tol_deg`` of each other modulo the group the first that passes is kept.

Defaults, from the shipped models (4000 samples, distances to the surface): the lego brick
turned 180 deg about x or y has a median of 1.6 mm and a 95th percentile of 5 mm (the studs),
the mug 180 deg about y 1.6 / 9.6 mm (the handle) and nearly a surface of revolution about z,
the duck 180 deg about z a median of 2.9 mm, box_a's quarter turns 7.7-13.6 mm. A median of at
most 2 mm takes the lego and the mug (and not the duck: its head and tail are 3 mm apart on
average, which every view shows); a 95th percentile of at most 12 mm admits a handle or studs
(a small part of the surface, up to 1.5 x its 8 mm reach from the body) but not a shape of
which a twentieth is further than that off.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from messages.objects import ObjectModel, sample_surface
from messages.se3 import exp_so3, make_T, rotation_angle_rad, spin_towards

__all__ = [
    "SCORE_PIXELS_PER_SAMPLE",
    "SCORE_SIGMA_FLOOR_M",
    "SCORE_TRUNCATION_SIGMA",
    "NearSymmetry",
    "NearSymmetryConfig",
    "group_distance_rad",
    "near_symmetries",
    "surface_distances_m",
]

_ODD_TURN_RAD = 0.29 * 2.0 * math.pi  # a spin commensurate with no small-order symmetry
_NORMAL_AGREE_COS = math.cos(math.radians(60.0))


# The units of a pose hypothesis' score (``PoseObservation.score``, nats): depth residuals truncated
# at this many sigma, sigma floored at this (m: the model's own error), the pixel sum divided by
# the pixels that make one independent measurement. The front end's defaults
# (estimator/frontend/hypothesis_config.py) and the executor's prediction of a view's evidence
# (grasp_executor/view_separation.py) both use them, so the two stay in one unit.
SCORE_TRUNCATION_SIGMA = 3.0
SCORE_SIGMA_FLOOR_M = 0.001
SCORE_PIXELS_PER_SAMPLE = 30.0


@dataclass(frozen=True)
class NearSymmetryConfig:
    """Near-symmetry detection (module docstring; distances m, angles deg)."""

    median_tol_m: float = 0.00125
    high_percentile: float = 95.0
    high_tol_m: float = 0.012
    spin_step_deg: float = 45.0
    n_query: int = 1500
    n_reference: int = 4000
    screen_points: int = 200
    cap_m: float = 0.02
    refine_iterations: int = 10
    declared_tol_deg: float = 20.0
    axis_merge_deg: float = 5.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not (self.median_tol_m > 0 and self.high_tol_m >= self.median_tol_m):
            raise ValueError(
                f"near_symmetry: median_tol_m must be > 0 and high_tol_m >= it, got "
                f"{self.median_tol_m}, {self.high_tol_m}"
            )
        if not 50.0 <= self.high_percentile < 100.0:
            raise ValueError(
                f"near_symmetry.high_percentile must be in [50, 100), got {self.high_percentile}"
            )
        if not 0.0 < self.spin_step_deg <= 90.0 or 360.0 / self.spin_step_deg % 1.0 > 1e-9:
            raise ValueError(
                f"near_symmetry.spin_step_deg must divide 360 and be in (0, 90], got {self.spin_step_deg}"
            )
        if min(self.n_query, self.n_reference) < 100 or not 10 <= self.screen_points <= self.n_query:
            raise ValueError("near_symmetry: n_query, n_reference >= 100 and 10 <= screen_points <= n_query")
        if not self.cap_m > self.high_tol_m:
            raise ValueError(f"near_symmetry.cap_m ({self.cap_m}) must be > high_tol_m ({self.high_tol_m})")
        if (
            self.refine_iterations < 0
            or not 0 < self.declared_tol_deg < 45
            or not 0 < self.axis_merge_deg < 45
        ):
            raise ValueError(
                "near_symmetry: refine_iterations >= 0, declared_tol_deg and axis_merge_deg in (0, 45)"
            )


@dataclass(frozen=True)
class NearSymmetry:
    """One near-symmetry of a model: ``T_bo @ N`` is the alternative pose of ``T_bo``.

    ``N`` 4x4 in frame o (a rotation by ``angle_rad`` about the unit ``axis_o`` through the
    surface centroid, then the re-fitting translation); ``kind`` "turn" (180 or +-90 deg about a
    principal axis) or "spin" (about a near axis of revolution); ``median_m`` and ``high_m`` the
    median and the configured high percentile of the surface distances (m).
    """

    N: np.ndarray
    axis_o: np.ndarray
    angle_rad: float
    kind: str
    median_m: float
    high_m: float

    def describe(self) -> str:
        a = self.axis_o
        return (
            f"{self.kind} {math.degrees(self.angle_rad):+.0f} deg about [{a[0]:+.2f} {a[1]:+.2f} {a[2]:+.2f}]"
            f" (median {1e3 * self.median_m:.2f} mm, high {1e3 * self.high_m:.2f} mm)"
        )


class _Surface:
    """The model's query and reference samples, and distances of moved query points."""

    def __init__(self, V: np.ndarray, F: np.ndarray, cfg: NearSymmetryConfig) -> None:
        rng = np.random.default_rng(cfg.seed)
        self.P, self.NP = sample_surface(V, F, cfg.n_query, rng)
        Q, NQ = sample_surface(V, F, cfg.n_reference, rng)
        self.Q, self.NQ = Q, NQ
        self.QT = np.ascontiguousarray(Q.T, dtype=np.float32)
        self.q2 = np.einsum("ij,ij->i", Q, Q).astype(np.float32)
        area = 0.5 * float(
            np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()
        )
        self.spacing_m = math.sqrt(area / cfg.n_reference)  # mean distance between reference samples
        self.cfg = cfg

    def distances(self, N: np.ndarray, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(distance m of each of the first ``n`` query points moved by N, index of its nearest
        reference sample); capped at ``cap_m``."""
        P = self.P[:n] @ N[:3, :3].T + N[:3, 3]
        NP = self.NP[:n] @ N[:3, :3].T
        d = np.empty(len(P))
        idx = np.empty(len(P), dtype=np.int64)
        for s in range(0, len(P), 512):
            d2 = P[s : s + 512].astype(np.float32) @ self.QT
            d2 *= -2.0
            d2 += self.q2  # |p - q|^2 - |p|^2: the same order along a row
            j = np.argmin(d2, axis=1)
            idx[s : s + 512] = j
            diff = P[s : s + 512] - self.Q[j]
            point2 = np.einsum("ij,ij->i", diff, diff)
            plane = np.abs(np.einsum("ij,ij->i", diff, self.NQ[j]))
            # off the sample's patch of surface (beyond a spacing along it): the rest is distance too
            slide = np.maximum(np.sqrt(np.maximum(point2 - plane * plane, 0.0)) - self.spacing_m, 0.0)
            agree = np.einsum("ij,ij->i", NP[s : s + 512], self.NQ[j]) > _NORMAL_AGREE_COS
            d[s : s + 512] = np.where(agree, np.hypot(plane, slide), np.sqrt(point2))
        return np.minimum(d, self.cfg.cap_m), idx

    def refit(self, N: np.ndarray, n: int) -> np.ndarray:
        """N with its translation re-fitted (point-to-plane least squares, samples within cap_m;
        until a step moves less than 0.05 mm)."""
        for _ in range(self.cfg.refine_iterations):
            d, j = self.distances(N, n)
            ok = d < self.cfg.cap_m
            if np.count_nonzero(ok) < 10:
                break
            P = self.P[:n][ok] @ N[:3, :3].T + N[:3, 3]
            nq = self.NQ[j[ok]]
            r = np.einsum("ij,ij->i", nq, self.Q[j[ok]] - P)
            delta = np.linalg.lstsq(nq, r, rcond=1e-3)[0]
            N = N.copy()
            N[:3, 3] += delta
            if float(np.linalg.norm(delta)) < 5e-5:
                break
        return N


def surface_distances_m(
    model: ObjectModel, N: np.ndarray, cfg: NearSymmetryConfig | None = None
) -> np.ndarray:
    """Distances (m, capped at ``cap_m``) to the model's surface of its ``n_query`` samples moved
    by the 4x4 ``N`` (frame o): how far ``T_bo @ N`` puts the surface from where ``T_bo`` has it."""
    cfg = cfg or NearSymmetryConfig()
    V, F = model.mesh()
    return _Surface(V, F, cfg).distances(np.asarray(N, dtype=float))[0]


def group_distance_rad(R: np.ndarray, transforms, axis: np.ndarray | None = None) -> float:
    """Rotation angle (rad) from ``R`` (3x3, frame o) to the nearest element of a declared group:
    the identity, ``transforms`` (4x4 or 3x3) and, with a continuous ``axis`` (unit, frame o), every
    spin about it composed with them."""
    best = math.inf
    for S in (np.eye(3), *(np.asarray(S, dtype=float)[:3, :3] for S in transforms)):
        M = S.T @ R  # R = S @ M: M must be the identity (or a spin about the axis)
        if axis is not None:
            M = M @ exp_so3(spin_towards(M, axis, np.eye(3)) * np.asarray(axis, dtype=float))
        best = min(best, rotation_angle_rad(M))
    return best


def _axes(surf: _Surface, cfg: NearSymmetryConfig) -> list[np.ndarray]:
    """The axes of frame o, then the principal axes of the surface samples (merged)."""
    c = surf.P.mean(axis=0)
    _, A = np.linalg.eigh(np.cov((surf.P - c).T))
    out: list[np.ndarray] = []
    merge = math.cos(math.radians(cfg.axis_merge_deg))
    for a in (*np.eye(3), *A.T):
        a = a / np.linalg.norm(a)
        if not any(abs(float(a @ b)) > merge for b in out):
            out.append(a if a[np.argmax(np.abs(a))] > 0 else -a)
    return out


def _passes(d: np.ndarray, cfg: NearSymmetryConfig) -> tuple[bool, float, float]:
    med, high = float(np.median(d)), float(np.percentile(d, cfg.high_percentile))
    return med <= cfg.median_tol_m and high <= cfg.high_tol_m, med, high


def _evaluate(surf: _Surface, c: np.ndarray, axis: np.ndarray, angle: float, cfg: NearSymmetryConfig):
    """(passes, N, median, high) of the turn by ``angle`` about ``axis`` through ``c``."""
    R = exp_so3(angle * axis)
    N = make_T(R, c - R @ c)
    screen = cfg.screen_points
    N = surf.refit(N, screen)  # 3 unknowns: the screen's samples fix them
    d, _ = surf.distances(N, screen)
    if float(np.median(d)) > 1.5 * cfg.median_tol_m:
        return False, N, math.inf, math.inf
    ok, med, high = _passes(surf.distances(N)[0], cfg)
    return ok, N, med, high


def _detect(model: ObjectModel, cfg: NearSymmetryConfig) -> tuple[NearSymmetry, ...]:
    V, F = model.mesh()
    surf = _Surface(V, F, cfg)
    c = surf.P.mean(axis=0)
    decl_axis = None
    if model.symmetry == "continuous" and model.symmetry_axis is not None:
        decl_axis = np.asarray(model.symmetry_axis, dtype=float)
    declared = tuple(model.symmetries)
    tol = math.radians(cfg.declared_tol_deg)
    cands: list[tuple[str, np.ndarray, float]] = []
    for a in _axes(surf, cfg):
        if decl_axis is not None and abs(float(a @ decl_axis)) > math.cos(tol):
            continue  # the declared axis: every spin about it is a symmetry
        cands += [("turn", a, math.pi), ("turn", a, math.pi / 2), ("turn", a, -math.pi / 2)]
        step = math.radians(cfg.spin_step_deg)
        if _evaluate(surf, c, a, step, cfg)[0] and _evaluate(surf, c, a, _ODD_TURN_RAD, cfg)[0]:
            n = round(2.0 * math.pi / step)
            cands += [("spin", a, (k if k <= n // 2 else k - n) * step) for k in range(1, n)]
    found: list[NearSymmetry] = []
    for kind, a, angle in cands:
        R = exp_so3(angle * a)
        if group_distance_rad(R, declared, decl_axis) < tol:
            continue  # a declared symmetry
        if any(group_distance_rad(f.N[:3, :3].T @ R, declared, decl_axis) < tol for f in found):
            continue  # equal modulo the declared group to one already kept
        ok, N, med, high = _evaluate(surf, c, a, angle, cfg)
        if ok:
            found.append(NearSymmetry(N, a, float(angle), kind, med, high))
    return tuple(sorted(found, key=lambda s: (s.median_m, s.kind, s.angle_rad)))


_CACHE: dict[tuple, tuple[NearSymmetry, ...]] = {}


def _cache_key(model: ObjectModel, cfg: NearSymmetryConfig) -> tuple:
    st = os.stat(model.mesh_path)
    decl = tuple(np.round(np.asarray(S, dtype=float), 9).tobytes() for S in model.symmetries)
    axis = None if model.symmetry_axis is None else tuple(np.round(model.symmetry_axis, 9))
    return (
        str(model.mesh_path),
        st.st_mtime_ns,
        st.st_size,
        model.mesh_scale,
        model.origin_offset_m,
        model.origin_rotvec_rad,
        model.symmetry,
        decl,
        axis,
        cfg,
    )


def near_symmetries(model: ObjectModel, cfg: NearSymmetryConfig | None = None) -> tuple[NearSymmetry, ...]:
    """The near-symmetries of ``model`` (module docstring), best (smallest median) first; empty
    when it has none beyond its declared symmetries. Cached per model file and config."""
    cfg = cfg or NearSymmetryConfig()
    key = _cache_key(model, cfg)
    if key not in _CACHE:
        _CACHE[key] = _detect(model, cfg)
    return _CACHE[key]
