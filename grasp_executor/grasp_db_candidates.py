"""Candidate grasp poses of the grasp-database generator (steps 1-2 of :mod:`grasp_executor.grasp_db`).

* :func:`closing_lines`: antipodal closing lines through surface samples (friction cone, width),
  and per resting pose level lines (the pads on edges: across a lying prism's corners).
* :func:`candidate_poses`: grasp frames on those lines: ``n_approach`` directions around each
  line (object frame), plus, for every resting pose, approaches defined in that pose (from
  straight above, tilted, from the side: ``rest_approach_tilts_rad``) and, where the open hand
  would reach into the table, the same frame backed off until its lowest point is
  ``table_clearance_m`` above the collision margin (the fingertips just above the table).
  Each candidate is marked with the resting poses it passes the table checks from
  (:func:`grasp_executor.resting_grasps.table_reasons`); one usable from none is dropped.
* :class:`GraspSymmetry`: the object's symmetries as the generator closes grasp sets under them.

Frames: o object, g grasp (z_g approach, y_g closing, origin TCP). Units m, rad. Pure numpy.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from grasp_executor.grasps import grasp_quality_factors, symmetry_group
from grasp_executor.mesh_grasps import MeshContext, cast_lines, cross3, oriented_normal
from grasp_executor.resting_grasps import pose_approach_frames, table_pullback_m, table_reasons
from messages.objects import ObjectModel, sample_surface
from messages.resting import RestingPose
from messages.se3 import exp_so3, make_T, rot_z

__all__ = ["Candidates", "GraspSymmetry", "candidate_poses", "closing_lines"]

Progress = Callable[[float, str], None]
_FLIP = make_T(rot_z(math.pi))


class GraspSymmetry:
    """Object symmetries as used for closure: ``spins`` about a continuous axis x ``discrete``."""

    def __init__(self, model: ObjectModel, n_steps: int) -> None:
        kind = model.symmetry
        self.discrete = symmetry_group(tuple(model.symmetries)) if kind != "none" else [np.eye(4)]
        self.axis = np.asarray(model.symmetry_axis, float) if kind == "continuous" else None
        self.spins = [np.eye(4)]
        if self.axis is not None:
            a = self.axis
            self.spins = [make_T(exp_so3(a * 2.0 * math.pi * k / n_steps)) for k in range(n_steps)]

    def orbit(self, T: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, bool]]:
        """All distinct ``(T', G, flipped)`` with ``T' = G @ T @ (flip if flipped)``, ``G`` a spin
        times a discrete symmetry; ``T`` itself first (``G`` the identity, not flipped).

        The set is closed under the spins, the discrete symmetries (each maps the axis onto
        itself, so it permutes the spins) and the flip. About a continuous axis the spins start
        at T's own azimuth: the copies of a grasp defined in a resting pose of a faceted prism
        declared continuous include that very grasp, not only copies turned between two facets."""
        out, seen = [], set()
        for S, flipped in itertools.product(self.discrete, (False, True)):
            X = S @ T @ (_FLIP if flipped else np.eye(4))
            for A in self.spins:
                Y = A @ X
                key = (np.round(Y[:3], 7) + 0.0).tobytes()
                if key not in seen:
                    seen.add(key)
                    out.append((Y, A @ S, flipped))
        return out


@dataclass(frozen=True, eq=False)
class Candidates:
    """Candidate grasp poses with their quality upper bounds and table labels."""

    bounds: np.ndarray  # (K,) quality upper bound of the closing line
    T_og: np.ndarray  # (K,4,4)
    pose_ok: np.ndarray  # (K, max(P, 1)) passes the table checks from resting pose r (all: no poses)


def _line_rows(
    ctx: MeshContext, P: np.ndarray, U: np.ndarray, max_normal_deg: float, pad_normal: bool, report, f0, f1
):
    """Closing lines through ``P`` along ``U`` (unit, per line) that fit the hand and whose
    extreme intersections' faces are within ``max_normal_deg`` of the line: (bound, u, centre).
    The bound takes the faces' normals, or with ``pad_normal`` the pad's (an edge or a vertex
    where the faces are off the line: the pad pushes along its own normal there,
    :func:`grasp_executor.mesh_grasps.contact_normal`)."""
    db, gc, gg = ctx.db, ctx.cfg.hardware.hand, ctx.cfg.advanced.grasp_gen
    res = [np.empty(0)] * 4
    chunk = 100
    for s in range(0, len(P), chunk):
        r = cast_lines(ctx, P[s : s + chunk], U[s : s + chunk])
        res = [np.concatenate([a, b]) for a, b in zip(res, r, strict=True)]
        report(f0 + (f1 - f0) * min(1.0, (s + chunk) / max(1, len(P))), "closing lines")
    t_lo, t_hi, i_lo, i_hi = res
    w_max = min(gc.max_width_m - gg.width_margin_m, ctx.cfg.gripper_open_width_m)
    lim = math.radians(max_normal_deg)
    rows = []
    for k in np.flatnonzero((i_lo >= 0) & (t_hi - t_lo > db.min_width_m) & (t_hi - t_lo < w_max)):
        u = U[k]
        n0, n1 = oriented_normal(ctx, int(i_lo[k]), u, -1.0), oriented_normal(ctx, int(i_hi[k]), u, 1.0)
        if max(math.acos(min(1.0, -n0 @ u)), math.acos(min(1.0, n1 @ u))) >= lim:
            continue
        contacts = np.array([P[k] + t_lo[k] * u, P[k] + t_hi[k] * u])
        normals = np.array([-u, u]) if pad_normal else np.array([n0, n1])
        fac = grasp_quality_factors(ctx.model, ctx.cfg, contacts, normals, u, 1.0, t_hi[k] - t_lo[k])
        bound = float(np.prod(list(fac.values())))
        if bound >= db.min_quality:
            rows.append((bound, u, contacts.mean(axis=0)))
    return rows


def closing_lines(
    ctx: MeshContext, report: Progress, poses: Sequence[RestingPose] = ()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quality upper bounds (L,), unit directions (L,3) and centres (L,3) of the closing lines.

    Along the surface samples' normals (both faces in the friction cone), and for every resting
    pose along the samples' normals turned level in that pose (``rest_level_lines`` of them,
    faces within ``rest_level_max_deg`` of the line): the level closing line across the corners
    of a prism lying on a side, where no face normal is level and the pads rest on edges."""
    db = ctx.db
    ok = ctx.area2 > 1e-14
    rng = np.random.default_rng(db.seed)
    P, N = sample_surface(ctx.V, ctx.F[ok], db.n_seeds, rng)
    span = 0.3 / (1 + len(poses))
    lines = _line_rows(ctx, P, N, math.degrees(math.atan(ctx.model.friction)), False, report, 0.0, span)
    for i, pose in enumerate(poses):
        if db.rest_level_lines <= 0:
            break
        n = np.asarray(pose.normal_o, float)
        H = N - np.outer(N @ n, n)
        h = np.linalg.norm(H, axis=1)
        # level directions from faces neither level already nor facing up or down
        pick = np.flatnonzero((h > 0.3) & (h < 0.999))
        pick = pick[: db.rest_level_lines]
        Uh = H[pick] / h[pick, None]
        f0, f1 = span * (i + 1), span * (i + 2)
        lines += _line_rows(ctx, P[pick], Uh, db.rest_level_max_deg, True, report, f0, f1)
    if not lines:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    return (np.array([ln[0] for ln in lines]), np.array([ln[1] for ln in lines]),
            np.array([ln[2] for ln in lines]))  # fmt: skip


def _around_lines(U: np.ndarray, C: np.ndarray, n_approach: int) -> np.ndarray:
    """``n_approach`` frames per line (L*n,4,4): z_g equally spaced perpendicular to the line,
    from the object axis least aligned with it (box faces are hit exactly)."""
    E = np.eye(3)[np.argmin(np.abs(U), axis=1)]
    A = E - np.sum(E * U, axis=1, keepdims=True) * U
    A /= np.linalg.norm(A, axis=1, keepdims=True)
    B = cross3(U, A)
    phi = 2.0 * np.pi * np.arange(n_approach) / n_approach
    Z = np.cos(phi)[None, :, None] * A[:, None] + np.sin(phi)[None, :, None] * B[:, None]
    Uk = np.broadcast_to(U[:, None], Z.shape)
    T = np.tile(np.eye(4), (len(U), n_approach, 1, 1))
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2], T[..., :3, 3] = cross3(Uk, Z), Uk, Z, C[:, None]
    return T.reshape(-1, 4, 4)


def _pose_frames(
    ctx: MeshContext, U: np.ndarray, C: np.ndarray, pose: RestingPose
) -> tuple[np.ndarray, np.ndarray]:
    """The frames defined in one resting pose and their table back-offs (frames, line index)."""
    db = ctx.db
    T, idx = pose_approach_frames(U, C, pose, db.rest_approach_tilts_rad, db.rest_max_line_tilt_rad)
    d = table_pullback_m(T, pose, ctx.cfg, ctx.pregrasp, db.table_clearance_m)
    back = np.flatnonzero((d > 0.0) & (d <= ctx.cfg.hardware.hand.pad_length_m))
    Tb = T[back].copy()
    Tb[:, :3, 3] -= d[back, None] * Tb[:, :3, 2]
    return np.concatenate([T, Tb]), np.concatenate([idx, idx[back]])


def candidate_poses(
    ctx: MeshContext, sym: GraspSymmetry, poses: Sequence[RestingPose], report: Progress
) -> Candidates:
    """Every candidate grasp frame with its line's quality bound (module docstring)."""
    bounds, U, C = closing_lines(ctx, report, poses)
    T = [_around_lines(U, C, ctx.db.n_approach)]
    idx = [np.repeat(np.arange(len(U)), ctx.db.n_approach)]
    for pose in poses:
        Tp, ip = _pose_frames(ctx, U, C, pose)
        T.append(Tp)
        idx.append(ip)
    T_all, b_all = np.concatenate(T).reshape(-1, 4, 4), bounds[np.concatenate(idx)] if len(U) else np.zeros(0)
    if len(T_all):  # the same frame from two constructions (a box's axes): once, best bound
        order = np.argsort(-b_all, kind="stable")
        _, first = np.unique(np.round(T_all[order, :3, :], 7) + 0.0, axis=0, return_index=True)
        keep = np.sort(order[first])
        T_all, b_all = T_all[keep], b_all[keep]
    if poses:
        ok = table_reasons(T_all, poses, ctx.cfg, ctx.pregrasp) == 0
        keep = np.flatnonzero(ok.any(axis=1))
        T_all, b_all, ok = T_all[keep], b_all[keep], ok[keep]
    else:
        ok = np.ones((len(T_all), 1), bool)
    return Candidates(b_all, T_all, ok)
