"""Grasp geometry on an object mesh (pure numpy): ray casting, pose evaluation and margins.

Frames: o object, g grasp (z_g approach, y_g closing, origin = TCP). Used by the grasp-database
generator (:mod:`grasp_executor.grasp_db`, whose docstring describes the whole method) and for
checking any grasp pose on a mesh:

* :func:`cast_lines`: lines against the mesh triangles (vectorised Moller-Trumbore), the extreme
  intersections of each line (the fingers come from outside).
* :func:`evaluate_grasp` (``evaluate_pose``): pad rays along y_g find where each pad stops; the TCP
  is re-centred between the pads; width, contact fraction, contact normals (a flat pad on a
  corner's edge or a curved extreme pushes along its own normal, :func:`contact_normal`),
  ``grasps.grasp_quality_factors`` and the gripper-body collision test (open fingers + palm,
  swept back by the pre-grasp).
* :func:`grasp_margins` (``eval_margins``): the :class:`~grasp_executor.uncertainty.GraspMargins`
  (pad/face overlap along x_g and z_g, depth clearance, finger lever) of an evaluated grasp.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from grasp_executor.config import ExecutorConfig, GraspDBConfig
from grasp_executor.grasps import Grasp, grasp_quality_factors
from grasp_executor.uncertainty import GraspMargins
from messages.objects import ObjectModel, sample_surface

__all__ = [
    "MeshContext",
    "PoseEval",
    "body_collides",
    "cast_lines",
    "contact_normal",
    "contact_patch",
    "cross3",
    "db_config",
    "eval_margins",
    "evaluate_grasp",
    "evaluate_pose",
    "finger_blocked",
    "grasp_margins",
    "mesh_context",
    "near_rect",
    "oriented_normal",
]


@dataclass
class PoseEval:
    T: np.ndarray
    width: float
    quality: float
    factors: np.ndarray
    contacts: np.ndarray
    normals: np.ndarray
    margins: GraspMargins | None = None


@dataclass
class MeshContext:
    model: ObjectModel  # friction replaced by mu
    cfg: ExecutorConfig
    db: GraspDBConfig
    V: np.ndarray
    F: np.ndarray
    pregrasp: float

    def __post_init__(self) -> None:
        V, F = self.V, self.F
        self.a, self.e1, self.e2 = V[F[:, 0]], V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
        cr = np.cross(self.e1, self.e2)
        self.area2 = np.linalg.norm(cr, axis=1)
        self.n = cr / np.maximum(self.area2, 1e-300)[:, None]
        self.c = self.a + (self.e1 + self.e2) / 3.0
        self.r = np.max(np.linalg.norm(np.stack([V[F[:, k]] - self.c for k in range(3)]), axis=2), axis=0)
        ok = self.area2 > 1e-14
        pts, _ = sample_surface(V, F[ok], self.db.n_body_points, np.random.default_rng(self.db.seed + 1))
        self.body_pts = np.vstack([pts, V])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Broadcasting cross product over the last axis (np.cross is slow on small batches)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def cast_lines(ctx: MeshContext, o: np.ndarray, d: np.ndarray, idx: np.ndarray | None = None):
    """Lines ``o + t d`` (all t; ``d`` one (3,) or per line (L,3)) against the mesh triangles
    ``idx`` (default all), Moller-Trumbore per component: smallest/largest hit parameter and
    the triangle there (inf / -inf and -1 where a line misses)."""
    a, e1, e2, s2 = ctx.a, ctx.e1, ctx.e2, ctx.area2
    if idx is not None:
        a, e1, e2, s2 = a[idx], e1[idx], e2[idx], s2[idx]
    n_l, shared = len(o), np.ndim(d) == 1
    out = np.full(n_l, np.inf), np.full(n_l, -np.inf), np.full(n_l, -1), np.full(n_l, -1)
    if len(a) == 0 or n_l == 0:
        return out
    A, E1, E2 = a.T, e1.T, e2.T  # (3, M) components
    step = max(1, 200_000 // len(a))
    for s in range(0, n_l, step):
        sl = slice(s, s + step)
        dd = np.asarray(d, float)[:, None, None] if shared else np.asarray(d, float)[sl].T[:, :, None]
        p = (dd[1] * E2[2] - dd[2] * E2[1], dd[2] * E2[0] - dd[0] * E2[2], dd[0] * E2[1] - dd[1] * E2[0])
        det = p[0] * E1[0] + p[1] * E1[1] + p[2] * E1[2]
        ok = np.abs(det) > 1e-9 * s2
        inv = 1.0 / np.where(ok, det, 1.0)
        sv = o[sl].T[:, :, None] - A[:, None, :]
        u = (sv[0] * p[0] + sv[1] * p[1] + sv[2] * p[2]) * inv
        q = (sv[1] * E1[2] - sv[2] * E1[1], sv[2] * E1[0] - sv[0] * E1[2], sv[0] * E1[1] - sv[1] * E1[0])
        v = (dd[0] * q[0] + dd[1] * q[1] + dd[2] * q[2]) * inv
        t = (E2[0] * q[0] + E2[1] * q[1] + E2[2] * q[2]) * inv
        hit = ok & (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1.0 + 1e-9)
        rows = np.arange(t.shape[0])
        for k, (fill, arg) in enumerate(((np.inf, np.argmin), (-np.inf, np.argmax))):
            tt = np.where(hit, t, fill)
            j = arg(tt, axis=1)
            out[k][sl] = tt[rows, j]
            out[k + 2][sl] = np.where(np.isfinite(tt[rows, j]), j, -1)
    if idx is not None:
        for k in (2, 3):
            out[k][out[k] >= 0] = idx[out[k][out[k] >= 0]]
    return out


def near_rect(
    ctx: MeshContext, p: np.ndarray, x: np.ndarray, z: np.ndarray, xr: tuple, zr: tuple
) -> np.ndarray:
    """Triangles whose projection on the plane (x, z) through ``p`` overlaps the rectangle
    ``xr`` x ``zr`` (lines along the plane's normal through the rectangle can only hit those)."""
    vx, vz = ((ctx.V - p) @ x)[ctx.F], ((ctx.V - p) @ z)[ctx.F]
    ok = np.ones(len(ctx.F), bool)
    for v, (lo, hi) in ((vx, xr), (vz, zr)):
        ok &= np.minimum(np.minimum(v[:, 0], v[:, 1]), v[:, 2]) <= hi
        ok &= np.maximum(np.maximum(v[:, 0], v[:, 1]), v[:, 2]) >= lo
    return np.flatnonzero(ok)


def oriented_normal(ctx: MeshContext, tri: int, d: np.ndarray, sign: float) -> np.ndarray:
    n = ctx.n[tri]
    return n if sign * float(n @ d) >= 0.0 else -n


def body_collides(ctx: MeshContext, T: np.ndarray) -> bool:
    """Any mesh sample inside the open fingers or palm, swept back along -z_g by the pre-grasp."""
    gc, h, db = ctx.cfg.hardware.hand, ctx.cfg.hardware.hand, ctx.db
    q = (ctx.body_pts - T[:3, 3]) @ T[:3, :3]
    x, y, z = np.abs(q[:, 0]), np.abs(q[:, 1]), q[:, 2]
    c, cp = db.finger_clearance_m, ctx.cfg.advanced.grasp_gen.palm_clearance_m
    half_w = ctx.cfg.gripper_open_width_m / 2
    finger = (x <= h.finger_width_m / 2 + c) & (y >= half_w - c) & (y <= half_w + h.finger_thickness_m + c)
    finger &= (z >= h.finger_base_z_m - ctx.pregrasp - c) & (z <= gc.tcp_to_fingertip_m + c)
    palm = (x <= h.palm_half_x_m + cp) & (y <= h.palm_half_y_m + cp) & (z <= -gc.tcp_to_palm_m + cp)
    palm &= z >= -gc.tcp_to_palm_m - h.palm_depth_m - ctx.pregrasp - cp
    return bool(np.any(finger) or np.any(palm))


_FACE_ROWS, _FACE_COLS = 6, 5  # the scan of a finger's inner face above its pad (along z_g, x_g)


def finger_blocked(ctx: MeshContext, T: np.ndarray, width: float) -> str:
    """Why a finger of the grasp ``T`` (frame o; the TCP centred between the contacts, which lie
    at +-``width`` / 2 along y_g) would meet the object above its pad before the pad touches it;
    "" when neither does.

    The pad window is what the generator evaluates, but a finger's inner face goes on, flat
    (the Panda's within 2.5 mm of the pad's plane), from the pad up to the palm: a part of the
    object wider there than between the pads (by more than ``contact_tol_m``) stops the closing
    early: the contacts, and the quality and tolerance computed for the pads, are not the grasp's
    (it may end "blocked" at that width). The face between the palm
    (``tcp_to_palm_m`` behind the TCP) and the pad's upper end is scanned along y_g on a
    6 x 5 grid across the finger's width."""
    gc, tol = ctx.cfg.hardware.hand, ctx.db.contact_tol_m
    z_top = gc.pad_center_z_m - 0.5 * gc.pad_length_m
    z_palm = -gc.tcp_to_palm_m
    if z_top <= z_palm:
        return ""
    R, t = np.asarray(T, float)[:3, :3], np.asarray(T, float)[:3, 3]
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    fz = z_palm + (z_top - z_palm) * (np.arange(_FACE_ROWS) + 0.5) / _FACE_ROWS
    fx = gc.finger_width_m * ((np.arange(_FACE_COLS) + 0.5) / _FACE_COLS - 0.5)
    zz, xx = (a.ravel() for a in np.meshgrid(fz, fx, indexing="ij"))
    origins = t + np.outer(xx, x) + np.outer(zz, z)
    s_lo, s_hi, _, _ = cast_lines(ctx, origins, y, near_rect(ctx, t, x, z, (fx[0], fx[-1]), (fz[0], fz[-1])))
    half = 0.5 * width + tol
    over = np.maximum(s_hi - half, -half - s_lo)  # past a pad's contact plane (-inf: a miss)
    k = int(np.argmax(over))
    if not over[k] > 0.0:
        return ""
    return (
        f"a finger meets the object {1e3 * (z_top - zz[k]):.0f} mm above its pad, "
        f"{1e3 * (over[k] + tol):.1f} mm before the pad touches"
    )


def contact_normal(ctx: MeshContext, tris: np.ndarray, d: np.ndarray, sign: float) -> np.ndarray:
    """Outward contact normal where a flat pad pressing along ``-sign * d`` (``d`` the closing
    direction) touches the triangles ``tris``: the direction nearest the pad's normal
    ``sign * d`` in the cone spanned by their outward normals (non-negative least squares).

    A pad rests on the object's extreme points in its window: on a face that is the face's
    normal; on a convex edge or vertex (a hexagonal prism across its corners) whose faces are
    both touched, the pad's own normal lies in their cone and the pad pushes straight along it;
    a pad edge on a slanted face gets that face's normal."""
    tris = np.unique(np.asarray(tris, int))
    tris = tris[tris >= 0]
    u = sign * np.asarray(d, float)
    if not len(tris):
        return u
    N = ctx.n[tris] * np.where(ctx.n[tris] @ u >= 0.0, 1.0, -1.0)[:, None]
    a, _ = nnls(N.T, u)
    v = N.T @ a
    nv = float(np.linalg.norm(v))
    return v / nv if nv > 1e-12 else N[int(np.argmax(N @ u))]


def _interior_extreme(s: np.ndarray, extreme: float, shape: tuple[int, int]) -> bool:
    """The pad's stopping value ``extreme`` is attained (to 1 um) at a pad sample inside the pad
    (not on its border rows or columns; a single row or column counts as inside): a local extreme
    of the surface under the pad, where the pad's normal is in the surface's normal cone."""
    at = np.abs(s.reshape(shape) - extreme) <= 1e-6
    nz, nx = shape
    rows = slice(1, nz - 1) if nz > 2 else slice(0, nz)
    cols = slice(1, nx - 1) if nx > 2 else slice(0, nx)
    return bool(np.any(at[rows, cols]))


def _pad_contact(ctx, line, on, origins, s, j, y, sign, extreme, shape):
    """Contact point and outward normal on one pad (``sign`` +1: the +y_g pad). The point: the
    closing line's end (``line`` = (origin, t, triangle, touches, through the TCP)) if the pad
    touches there,
    else the touching sample nearest the middle of the touching ones. The normal: the pad's own
    where it stops on a local extreme inside its area (a corner's edge, a curved surface), else
    :func:`contact_normal` of the touched triangles."""
    line_o, t_line, i_line, touches, line_inside = line
    tris = j[on]
    if touches:
        c, tris = line_o + t_line * y, np.append(tris, i_line)
    else:
        pts = origins[on] + s[on, None] * y
        c = pts[int(np.argmin(np.linalg.norm(pts - pts.mean(axis=0), axis=1)))]
    if (line_inside and abs(t_line - extreme) <= 1e-6) or _interior_extreme(
        np.where(np.isfinite(s), s, -sign * np.inf), extreme, shape
    ):
        return c, sign * y
    return c, contact_normal(ctx, tris, y, sign)


def evaluate_pose(ctx: MeshContext, T: np.ndarray) -> PoseEval | str:
    """Evaluate the grasp pose ``T`` (TCP anywhere on its closing line): result or reason.

    The closing line is the line along y_g through the TCP or, when that misses the object (a
    low object taken with the TCP above it, only the fingertip end of the pads on it), through
    the row of pad samples nearest the TCP that hits it."""
    gc, gg, db = ctx.cfg.hardware.hand, ctx.cfg.advanced.grasp_gen, ctx.db
    R, t = T[:3, :3], T[:3, 3]
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    nz, nx = db.pad_samples
    gz = gc.pad_center_z_m + gc.pad_length_m * ((np.arange(nz) + 0.5) / nz - 0.5)
    gx = gc.pad_width_m * ((np.arange(nx) + 0.5) / nx - 0.5)
    line_o, tcp_line = t, True  # the closing line: through the TCP, or if that misses the pad row nearest it
    t_lo, t_hi, i_lo, i_hi = (
        v[0] for v in cast_lines(ctx, t[None], y, near_rect(ctx, t, x, z, (0, 0), (0, 0)))
    )
    if i_lo < 0:
        rows = t + np.outer(gz, z)
        r_lo, r_hi, j_lo, j_hi = cast_lines(ctx, rows, y, near_rect(ctx, t, x, z, (0, 0), (gz[0], gz[-1])))
        hit = np.flatnonzero(j_lo >= 0)
        if not len(hit):
            return "closing line misses the object"
        k = int(hit[np.argmin(np.abs(gz[hit]))])
        line_o, t_lo, t_hi, i_lo, i_hi = rows[k], r_lo[k], r_hi[k], j_lo[k], j_hi[k]
        tcp_line = 0 < k < nz - 1
    T0 = T.copy()
    T0[:3, 3] = t + 0.5 * (t_lo + t_hi) * y
    if body_collides(ctx, T0):  # cheap and the most common rejection: test first
        return "gripper body collides with the object"
    zz, xx = (a.ravel() for a in np.meshgrid(gz, gx, indexing="ij"))
    origins = t + np.outer(xx, x) + np.outer(zz, z)
    s_lo, s_hi, j_lo, j_hi = cast_lines(
        ctx, origins, y, near_rect(ctx, t, x, z, (gx[0], gx[-1]), (gz[0], gz[-1]))
    )
    hit = np.isfinite(s_hi)
    if not np.any(hit):
        return "pads miss the object"
    k_hi, k_lo = int(np.argmax(np.where(hit, s_hi, -np.inf))), int(np.argmin(np.where(hit, s_lo, np.inf)))
    plus, minus = max(float(s_hi[k_hi]), t_hi), min(float(s_lo[k_lo]), t_lo)
    width = plus - minus
    if width <= db.min_width_m:
        return f"too narrow ({width * 1e3:.1f} mm)"
    if width >= min(gc.max_width_m - gg.width_margin_m, ctx.cfg.gripper_open_width_m):
        return f"too wide ({width * 1e3:.1f} mm)"
    tol = db.contact_tol_m
    frac = min(float(np.mean(hit & (s_hi >= plus - tol))), float(np.mean(hit & (s_lo <= minus + tol))))
    if frac < db.min_contact_fraction:
        return f"contact fraction {frac:.2f} < {db.min_contact_fraction}"
    # contacts: the closing line's ends where the pads touch there (flat faces), else the
    # touching pad sample nearest the middle of the touching ones (a curved face, an edge); the
    # normal: the pad's own where it stops on a local extreme inside its area, else the direction
    # nearest the pad's in the cone of the touched faces' normals (:func:`contact_normal`); the
    # antipodal test uses the line between the two contacts
    on_lo, on_hi = hit & (s_lo <= minus + tol), hit & (s_hi >= plus - tol)
    line_lo, line_hi = (
        (line_o, t_lo, i_lo, t_lo <= minus + tol, tcp_line),
        (line_o, t_hi, i_hi, t_hi >= plus - tol, tcp_line),
    )
    lo = _pad_contact(ctx, line_lo, on_lo, origins, s_lo, j_lo, y, -1.0, minus, (nz, nx))
    hi = _pad_contact(ctx, line_hi, on_hi, origins, s_hi, j_hi, y, 1.0, plus, (nz, nx))
    contacts, normals = np.array([lo[0], hi[0]]), np.array([lo[1], hi[1]])
    fac = grasp_quality_factors(ctx.model, ctx.cfg, contacts, normals, y, frac, width)
    if fac["friction"] <= 0.0:
        return "outside the friction cone"
    q = float(np.prod(list(fac.values())))
    if q < db.min_quality:
        return f"quality {q:.3f} < {db.min_quality}"
    Tc = T.copy()
    Tc[:3, 3] = t + 0.5 * (plus + minus) * y
    if np.linalg.norm(Tc[:3, 3] - T0[:3, 3]) > 1e-9 and body_collides(ctx, Tc):
        return "gripper body collides with the object"
    return PoseEval(Tc, width, min(q, 1.0), np.array(list(fac.values())), contacts, normals)


def contact_patch(ctx: MeshContext, T: np.ndarray, width: float, side: int, axis: int, contact_g: np.ndarray):
    """Extent along ``axis`` of g (0 = x, 2 = z) of the patch where the pad on ``side`` (+1: +y_g)
    touches the object, on the line through that side's contact (``contact_g``, frame g):
    2 mm scan, edges refined to 0.25 mm; (nan, nan) if the pad does not touch there."""
    R, t, tol, other = T[:3, :3], T[:3, 3], ctx.db.contact_tol_m, 2 - axis
    base = t + contact_g[other] * R[:, other]
    s = contact_g[axis] + 0.002 * np.arange(-25, 26)
    span = {axis: (s[0], s[-1]), other: (contact_g[other], contact_g[other])}
    idx = near_rect(ctx, t, R[:, 0], R[:, 2], span[0], span[2])

    def touch(s: np.ndarray) -> np.ndarray:
        s_lo, s_hi, _, _ = cast_lines(ctx, base + np.outer(s, R[:, axis]), R[:, 1], idx)
        return s_hi >= width / 2 - tol if side > 0 else s_lo <= -width / 2 + tol

    flags = touch(s)
    i0 = 25 if flags[25] else (24 if flags[24] else (26 if flags[26] else -1))
    if i0 < 0:
        return math.nan, math.nan
    ends = []
    for step in (-1, 1):
        i = i0
        while 0 <= i + step < len(s) and flags[i + step]:
            i += step
        if not 0 <= i + step < len(s):
            ends.append(float(s[i]))
            continue
        fine = np.linspace(s[i], s[i + step], 9)[1:-1]
        f = touch(fine)
        n_in = len(f) if f.all() else int(np.argmin(f))  # touching samples before the first miss
        inner = s[i] if n_in == 0 else fine[n_in - 1]
        ends.append(float(0.5 * (inner + (fine[n_in] if n_in < len(f) else s[i + step]))))
    return ends[0], ends[1]


def eval_margins(ctx: MeshContext, ev: PoseEval) -> GraspMargins:
    """:class:`GraspMargins` of an evaluated grasp (see uncertainty.py for their use)."""
    gc, h, T, w = ctx.cfg.hardware.hand, ctx.cfg.hardware.hand, ev.T, ev.width
    R, t = T[:3, :3], T[:3, 3]
    m = math.sqrt(ctx.cfg.advanced.grasp_gen.min_contact_fraction)  # per axis: the product keeps the minimum
    windows = {
        0: (-gc.pad_width_m / 2, gc.pad_width_m / 2),
        2: (gc.pad_center_z_m - gc.pad_length_m / 2, gc.pad_center_z_m + gc.pad_length_m / 2),
    }
    shifts = []
    for axis, (lp, hp) in windows.items():
        lo, hi = -math.inf, math.inf
        for side, c in ((-1, ev.contacts[0]), (1, ev.contacts[1])):
            a, b = contact_patch(ctx, T, w, side, axis, R.T @ (c - t))
            # keep m of the pad's overlap with the patch at this pose (the pad, or the patch if it
            # is smaller, when the pad lies within it; less for a low object the table keeps the
            # pad from covering)
            r = m * max(0.0, min(hp, b) - max(lp, a))
            lo, hi = max(lo, a - hp + r), min(hi, b - lp - r)
        shifts += [lo, hi]
    q = (ctx.body_pts - t) @ R
    x, y, z = np.abs(q[:, 0]), np.abs(q[:, 1]), q[:, 2]
    half_w = ctx.cfg.gripper_open_width_m / 2
    palm = (x <= h.palm_half_x_m) & (y <= h.palm_half_y_m) & (z > -gc.tcp_to_palm_m)
    tips = (x <= h.finger_width_m / 2) & (y >= half_w) & (y <= half_w + h.finger_thickness_m)
    tips &= z > gc.tcp_to_fingertip_m
    deep = min([0.05, *(z[palm] + gc.tcp_to_palm_m), *(z[tips] - gc.tcp_to_fingertip_m)])
    # lever of a finger tilt: the object's outermost layer (across y_g) along the fingers
    outer = (x <= h.finger_width_m / 2) & (y >= w / 2 - 0.003)
    outer &= (z >= h.finger_base_z_m) & (z <= gc.tcp_to_fingertip_m)
    lever = float(np.max(np.abs(z[outer]))) if np.any(outer) else gc.tcp_to_fingertip_m
    theta0 = (1.0 - ev.factors[0]) * math.atan(ctx.model.friction)
    return GraspMargins(*shifts, float(deep), lever, float(theta0), float(ctx.model.friction))


def db_config(cfg: ExecutorConfig, db: GraspDBConfig | None) -> GraspDBConfig:
    """``db`` if given, else the config's ``[executor.advanced.grasp_db]``."""
    return db or cfg.advanced.grasp_db


def mesh_context(model: ObjectModel, cfg: ExecutorConfig, db: GraspDBConfig) -> MeshContext:
    V, F = model.collision_mesh() if db.mesh_source == "collision" else model.mesh()
    mu = float(db.friction_mu or model.friction)
    pre = float(db.pregrasp_offset_m or cfg.pregrasp_offset_m)
    return MeshContext(
        dataclasses.replace(model, friction=mu), cfg, db, np.asarray(V, float), np.asarray(F), pre
    )


def evaluate_grasp(
    model: ObjectModel, T_og: np.ndarray, cfg: ExecutorConfig | None = None, db: GraspDBConfig | None = None
) -> dict | str:
    """Evaluate any grasp pose on the model's mesh, as the generator does: a dict (``T_og``
    re-centred, ``width_m``, ``quality``, ``factors``, ``contacts_o``, ``normals_o``) or the
    reason it is rejected."""
    cfg = cfg or ExecutorConfig()
    ev = evaluate_pose(mesh_context(model, cfg, db_config(cfg, db)), np.asarray(T_og, float))
    if isinstance(ev, str):
        return ev
    fac = dict(zip(("friction", "torque", "contact", "slack"), ev.factors, strict=True))
    return dict(T_og=ev.T, width_m=ev.width, quality=ev.quality, factors=fac, contacts_o=ev.contacts,
                normals_o=ev.normals)  # fmt: skip


def grasp_margins(
    model: ObjectModel, grasp: Grasp, cfg: ExecutorConfig | None = None, db: GraspDBConfig | None = None
) -> GraspMargins:
    """:class:`GraspMargins` of any grasp (e.g. from ``box_grasps``) measured on the mesh."""
    cfg = cfg or ExecutorConfig()
    ctx = mesh_context(model, cfg, db_config(cfg, db))
    ev = evaluate_pose(ctx, np.asarray(grasp.T_og, float))
    if isinstance(ev, str):
        raise ValueError(f"grasp {grasp.grasp_id} is not valid on {model.object_id}: {ev}")
    return eval_margins(ctx, ev)
