"""Closed triangle meshes of simple solids (pure numpy), for tests and generated object sets.

Every builder returns ``(V, F)``: vertices Nx3 in metres, triangles Mx3 wound counter-clockwise
seen from outside (outward normals), one closed manifold surface. Frames: the shape's own (z
up, as documented per builder), not centred on the centre of mass.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = [
    "box",
    "capsule",
    "extrude_polygon",
    "ngon",
    "revolve",
    "star",
    "torus_segment",
    "triangulate_polygon",
    "write_obj",
]

Mesh = tuple[np.ndarray, np.ndarray]


def _cross2(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def triangulate_polygon(P: np.ndarray) -> np.ndarray:
    """Ear-clipping triangulation (K-2, 3) of a simple polygon P (K,2), counter-clockwise."""
    P = np.asarray(P, float)
    if _signed_area(P) <= 0.0:
        raise ValueError("polygon must be counter-clockwise with positive area")
    idx, tris = list(range(len(P))), []
    while len(idx) > 3:
        for k in range(len(idx)):
            i, j, m = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            if _cross2(P[i], P[j], P[m]) <= 1e-15:
                continue  # reflex or flat corner: not an ear
            others = [q for q in idx if q not in (i, j, m)]
            if any(min(_cross2(P[i], P[j], P[q]), _cross2(P[j], P[m], P[q]), _cross2(P[m], P[i], P[q])) >= 0
                   for q in others):  # fmt: skip
                continue
            tris.append((i, j, m))
            idx.pop(k)
            break
        else:
            raise ValueError("polygon is not simple (no ear found)")
    tris.append(tuple(idx))
    return np.array(tris, np.int64)


def _signed_area(P: np.ndarray) -> float:
    x, y = P[:, 0], P[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def extrude_polygon(P: Sequence[Sequence[float]], height_m: float) -> Mesh:
    """Right prism on the simple CCW polygon P (m, in the xy-plane) from z = 0 to ``height_m``."""
    P = np.asarray(P, float)
    n = len(P)
    V = np.vstack([np.c_[P, np.zeros(n)], np.c_[P, np.full(n, height_m)]])
    cap = triangulate_polygon(P)
    sides = [[k, (k + 1) % n, n + (k + 1) % n] for k in range(n)]
    sides += [[k, n + (k + 1) % n, n + k] for k in range(n)]
    F = np.vstack([cap[:, ::-1], cap + n, np.array(sides)])
    return V, F


def ngon(n: int, circumradius_m: float, phase_rad: float = 0.0) -> np.ndarray:
    """Regular n-gon (n,2), counter-clockwise, a vertex at angle ``phase_rad``."""
    t = phase_rad + 2.0 * math.pi * np.arange(n) / n
    return circumradius_m * np.c_[np.cos(t), np.sin(t)]


def star(points: int, r_outer_m: float, r_inner_m: float) -> np.ndarray:
    """Star polygon (2 points, 2) alternating outer and inner radius, a tip on +x."""
    t = math.pi * np.arange(2 * points) / points
    r = np.where(np.arange(2 * points) % 2 == 0, r_outer_m, r_inner_m)
    return np.c_[r * np.cos(t), r * np.sin(t)]


def box(size_m: Sequence[float]) -> Mesh:
    """Axis-aligned box of ``size_m`` centred on the origin."""
    sx, sy, sz = (0.5 * float(s) for s in size_m)
    V, F = extrude_polygon([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]], 2 * sz)
    return V - [0.0, 0.0, sz], F


def revolve(profile_rz: Sequence[Sequence[float]], segments: int) -> Mesh:
    """Solid of revolution about z of the profile (r, z) from the bottom axis point up to the top
    axis point (first and last r must be 0, the others > 0)."""
    prof = np.asarray(profile_rz, float)
    if prof[0, 0] != 0.0 or prof[-1, 0] != 0.0 or np.any(prof[1:-1, 0] <= 0.0):
        raise ValueError("profile must start and end on the axis (r = 0) and stay off it between")
    ring = prof[1:-1]
    m, t = len(ring), 2.0 * math.pi * np.arange(segments) / segments
    V = [np.array([[0.0, 0.0, prof[0, 1]]])]
    V += [np.c_[r * np.cos(t), r * np.sin(t), np.full(segments, z)] for r, z in ring]
    V.append(np.array([[0.0, 0.0, prof[-1, 1]]]))
    V = np.vstack(V)
    top = len(V) - 1

    def at(i: int, k: int) -> int:
        return 1 + i * segments + k % segments

    F = [[0, at(0, k + 1), at(0, k)] for k in range(segments)]
    for i in range(m - 1):
        for k in range(segments):
            F += [[at(i, k), at(i, k + 1), at(i + 1, k + 1)], [at(i, k), at(i + 1, k + 1), at(i + 1, k)]]
    F += [[top, at(m - 1, k), at(m - 1, k + 1)] for k in range(segments)]
    return V, np.array(F, np.int64)


def capsule(radius_m: float, length_m: float, segments: int, rings: int) -> Mesh:
    """Capsule along z: a cylinder of ``length_m`` with hemispherical ends (``rings`` latitude
    steps each), ``segments`` around; centred on the origin."""
    a = np.linspace(0.0, 0.5 * math.pi, rings + 1)
    h = 0.5 * length_m
    lower = [(radius_m * math.sin(x), -h - radius_m * math.cos(x)) for x in a]
    upper = [(radius_m * math.sin(x), h + radius_m * math.cos(x)) for x in a[::-1]]
    return revolve(lower + upper, segments)


def torus_segment(
    major_m: float, minor_m: float, sweep_rad: float, major_steps: int, minor_steps: int
) -> Mesh:
    """Part of a torus about z (tube radius ``minor_m`` at ``major_m``), swept from angle 0 to
    ``sweep_rad`` (< 2 pi) with flat end caps."""
    if not 0.0 < sweep_rad < 2.0 * math.pi:
        raise ValueError("sweep_rad must be in (0, 2 pi)")
    u = np.linspace(0.0, sweep_rad, major_steps + 1)
    v = 2.0 * math.pi * np.arange(minor_steps) / minor_steps
    R = major_m + minor_m * np.cos(v)
    V = np.vstack([np.c_[R * math.cos(ui), R * math.sin(ui), minor_m * np.sin(v)] for ui in u])
    c0, c1 = len(V), len(V) + 1
    end = [major_m * math.cos(sweep_rad), major_m * math.sin(sweep_rad), 0.0]
    V = np.vstack([V, [[major_m, 0.0, 0.0], end]])

    def at(i: int, k: int) -> int:
        return i * minor_steps + k % minor_steps

    F = []
    for i in range(major_steps):
        for k in range(minor_steps):
            F += [[at(i, k), at(i + 1, k), at(i + 1, k + 1)], [at(i, k), at(i + 1, k + 1), at(i, k + 1)]]
    F += [[c0, at(0, k), at(0, k + 1)] for k in range(minor_steps)]
    F += [[c1, at(major_steps, k + 1), at(major_steps, k)] for k in range(minor_steps)]
    return V, np.array(F, np.int64)


def write_obj(path: Path | str, V: np.ndarray, F: np.ndarray, header: str = "") -> None:
    """Write (V, F) as a Wavefront OBJ (m, 6 decimals; 1-based faces)."""
    lines = [f"# {ln}" for ln in header.splitlines()]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    Path(path).write_text("\n".join(lines) + "\n")
