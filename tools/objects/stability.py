"""Resting poses of a rigid object on a table, and which stored grasps each one leaves usable.

The resting poses are the object model's (:mod:`messages.resting`, re-exported here): hull faces
that hold the centre of mass ``MARGIN_M`` inside the support polygon and need ``MIN_TIP_RAD``
of tilt to tip over, most stable first. ``objects add`` computes them on the repaired mesh
before the object frame exists (to choose that frame); every other user takes
:meth:`messages.objects.ObjectModel.resting_poses` (the collision mesh).

A grasp is *usable* from a resting pose by the rules of
:func:`grasp_executor.resting_grasps.table_reasons` (the executor's table-related cheap checks:
not from below, pre-grasp height, open hand clear of the table by the collision margin), the
same rules the grasp-database generator labels its grasps with. :func:`usable_grasps` counts
them, with the first failing check for the others; :func:`usable_from_labels` reads the counts
from a database's own labels.

Frames: o object (origin = centre of mass), b base (table top z = 0). Units m, rad.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from grasp_executor.config import ExecutorConfig
from grasp_executor.grasp_db import GraspDatabase
from grasp_executor.resting_grasps import table_reasons
from messages.resting import FACE_TOL_M, MARGIN_M, MIN_TIP_RAD, RestingPose, resting_poses, support_faces

__all__ = [
    "FACE_TOL_M",
    "MARGIN_M",
    "MIN_TIP_RAD",
    "RestingPose",
    "UsableCount",
    "count_reasons",
    "resting_poses",
    "support_faces",
    "usable_from_labels",
    "usable_grasps",
]


@dataclass(frozen=True)
class UsableCount:
    """Grasps of a database from one resting pose: usable, and why the others are not."""

    usable: int
    from_below: int
    pregrasp_low: int
    hand_hits_table: int
    low_contact: int = 0  # of the usable: fallback grasps, pad contact < grasp_db.min_contact_fraction


def count_reasons(codes: np.ndarray) -> UsableCount:
    """Counts of the reason codes (N,) of :func:`~grasp_executor.resting_grasps.table_reasons`."""
    n = np.bincount(np.asarray(codes, int).ravel(), minlength=4)
    return UsableCount(int(n[0]), int(n[1]), int(n[2]), int(n[3]))


def usable_grasps(
    T_og: np.ndarray, pose: RestingPose, cfg: ExecutorConfig | None = None, pregrasp_m: float | None = None
) -> UsableCount:
    """How many of the grasps ``T_og`` (N,4,4, frame o) are usable from ``pose`` (module
    docstring); the first failing check counts each rejected grasp."""
    cfg = cfg or ExecutorConfig()
    pre = float(pregrasp_m if pregrasp_m is not None else cfg.pregrasp_offset_m)
    return count_reasons(table_reasons(np.asarray(T_og, float).reshape(-1, 4, 4), [pose], cfg, pre)[:, 0])


def usable_from_labels(database: GraspDatabase, cfg: ExecutorConfig | None = None) -> list[UsableCount]:
    """Per resting pose of ``database`` (``database.resting``): the grasps its labels mark usable,
    and for the others the first table check they fail (``table_reasons``, the rule the labels
    come from)."""
    cfg = cfg or ExecutorConfig()
    if database.usable is None or not database.resting:
        return []
    T_og = np.array([g.T_og for g in database.grasps]).reshape(-1, 4, 4)
    pre = float(database.header.get("pregrasp_offset_m", cfg.pregrasp_offset_m))
    codes = table_reasons(T_og, database.resting, cfg, pre)
    low = database.factors[:, 2] < cfg.advanced.grasp_db.min_contact_fraction
    out = []
    for k in range(len(database.resting)):
        c = codes[:, k].copy()
        c[database.usable[:, k]] = 0
        n_low = int(np.count_nonzero(low & database.usable[:, k]))
        out.append(dataclasses.replace(count_reasons(c), low_contact=n_low))
    return out
