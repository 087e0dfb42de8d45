"""Run evaluation against the simulator's ``sim/truth``: the only code outside tests and
benchmarks that reads ground truth. The launcher reports with it; nothing feeds it back.

Errors are modulo the object's symmetry (the representative nearest the estimate).
"""

from __future__ import annotations

import numpy as np

from messages.objects import load_object_model
from messages.se3 import inv, log_se3, pose_error
from messages.types import ObjectEstimate, ObjectPoses

__all__ = ["approach_error", "final_error"]


def final_error(est: ObjectEstimate | None, truth: ObjectPoses | None) -> tuple[float | None, float | None]:
    if est is None or truth is None or est.object_id not in truth.object_ids:
        return None, None
    T_true = truth.T_bo[truth.object_ids.index(est.object_id)]
    try:
        syms = list(load_object_model(est.object_id).symmetries)
    except ValueError:
        syms = []
    e_t, e_r = pose_error(T_true, est.T_bo, syms)
    return 1e3 * e_t, float(np.degrees(e_r))


def approach_error(detail, truth: ObjectPoses | None, object_id: str) -> dict | None:
    """The true error of the executor's final grasp command against the simulator's truth.

    ``eps = Log(T_bg_cmd^-1 T_bo_true T_og)`` (6-vector [rot rad, trans m], grasp frame g) with
    the command and T_og from ``detail["approach"]["final_command"]`` and T_bo_true from the truth
    at closing (its symmetric representative nearest the command: a discrete symmetry's
    transforms; a continuous axis is not resolved here); also the executor's predicted
    covariance of it and the NEES. None if missing.
    """
    fc = detail.get("approach", {}).get("final_command") if isinstance(detail, dict) else None
    if not isinstance(fc, dict) or truth is None or object_id not in truth.object_ids:
        return None
    try:
        T_og = np.asarray(fc["T_og"], dtype=float).reshape(4, 4)
        T_cmd = np.asarray(fc["T_bg_cmd"], dtype=float).reshape(4, 4)
        P = np.asarray(fc["predicted_true_cov_g"], dtype=float).reshape(6, 6)
    except (KeyError, TypeError, ValueError):
        return None
    T_true = truth.T_bo[truth.object_ids.index(object_id)]
    try:  # the object is defined modulo its symmetry: the representative nearest the command
        syms = [np.eye(4), *load_object_model(object_id).symmetries]
    except ValueError:
        syms = [np.eye(4)]
    eps = min((log_se3(inv(T_cmd) @ T_true @ S @ T_og) for S in syms), key=lambda e: float(e @ e))
    try:
        nees = float(eps @ np.linalg.solve(P, eps))
    except np.linalg.LinAlgError:
        nees = None
    return {
        "eps_g": np.round(eps, 7).tolist(),
        "predicted_cov_g": P.ravel().tolist(),
        "nees": None if nees is None else round(nees, 4),
    }
