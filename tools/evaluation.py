"""Run evaluation against the simulator's ``sim/truth``: the only code outside tests and
benchmarks that reads ground truth. The launcher reports with it; nothing feeds it back.

Errors are modulo the object's symmetry (the representative nearest the estimate). Also the
outcome of every grasp the executor committed to, against the P(success) it predicted for it
(:func:`committed_grasp`, :func:`grasp_outcomes`; from its status messages, no truth needed).
"""

from __future__ import annotations

import re

import numpy as np

from messages.objects import load_object_model
from messages.se3 import inv, log_se3, nearest_symmetric, pose_error
from messages.types import ExecutorStatus, ObjectEstimate, ObjectPoses

__all__ = ["DISTURBED_M", "approach_error", "committed_grasp", "disturbed", "final_error", "grasp_outcomes"]

_P_SUCCESS = re.compile(r"P\(success\) ([0-9]*\.?[0-9]+)")
#: states after which the object was in the hand after the lift (the grasp held)
_HELD_STATES = {"placing", "verifying_place", "succeeded", "object_placed"}


def committed_grasp(status: ExecutorStatus) -> dict:
    """The executor's "pregrasp" status as a record: attempt, grasp id and the P(success) its
    detail states ("grasp ID, score S, P(success) P"; None when it does not)."""
    m = _P_SUCCESS.search(status.detail or "")
    return {"attempt": status.attempt, "grasp_id": status.grasp_id, "p_success": float(m[1]) if m else None}


def grasp_outcomes(committed: list[dict], states: list[tuple[str, int]]) -> list[dict]:
    """Each committed grasp (:func:`committed_grasp`) with its ``outcome`` from the states its
    attempt went through (``(state, attempt)`` in order): "held" (it reached the place, or
    succeeded), "not_held" (it closed the gripper but did not hold the object through the lift:
    missed, slipped, dropped, unverified), "not_closed" (the approach ended before closing)."""
    out = []
    for c in committed:
        seen = {s for s, a in states if a == c["attempt"]}
        outcome = "held" if seen & _HELD_STATES else ("not_held" if "closing" in seen else "not_closed")
        out.append({**c, "outcome": outcome})
    return out


def _symmetries(object_id: str) -> tuple[list[np.ndarray], np.ndarray | None]:
    """The model's discrete symmetry transforms and its continuous axis (None: none), or none of
    them for an id no model has."""
    try:
        m = load_object_model(object_id)
    except ValueError:
        return [], None
    axis = (
        np.asarray(m.symmetry_axis, float)
        if m.symmetry == "continuous" and m.symmetry_axis is not None
        else None
    )
    return list(m.symmetries), axis


def final_error(est: ObjectEstimate | None, truth: ObjectPoses | None) -> tuple[float | None, float | None]:
    """Translation (mm) and rotation (deg) error of ``est`` against truth, modulo the object's
    symmetry: its discrete transforms and the spin about a continuous axis."""
    if est is None or truth is None or est.object_id not in truth.object_ids:
        return None, None
    T_true = truth.T_bo[truth.object_ids.index(est.object_id)]
    syms, axis = _symmetries(est.object_id)
    e_t, e_r = pose_error(T_true, est.T_bo, syms, axis)
    return 1e3 * e_t, float(np.degrees(e_r))


def approach_error(detail, truth: ObjectPoses | None, object_id: str) -> dict | None:
    """The true error of the executor's final grasp command against the simulator's truth.

    ``eps = Log(T_bg_cmd^-1 T_bo_true T_og)`` (6-vector [rot rad, trans m], grasp frame g) with
    the command and T_og from ``detail["approach"]["final_command"]`` and T_bo_true from the truth
    at closing (its symmetric representative nearest the command: a discrete symmetry's
    transforms, then the spin about a continuous axis nearest the command's object pose
    ``T_bg_cmd T_og^-1``); also the executor's predicted covariance of it and the NEES. None if
    missing.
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
    # the object is defined modulo its symmetry: the representative nearest the command
    syms, axis = _symmetries(object_id)
    T_ref = T_cmd @ inv(T_og)  # the object pose the command assumes
    G = nearest_symmetric(T_true, syms, axis, T_ref)
    eps = log_se3(inv(T_cmd) @ T_true @ G @ T_og)
    try:
        nees = float(eps @ np.linalg.solve(P, eps))
    except np.linalg.LinAlgError:
        nees = None
    return {
        "eps_g": np.round(eps, 7).tolist(),
        "predicted_cov_g": P.ravel().tolist(),
        "nees": None if nees is None else round(nees, 4),
    }


#: an object that moved more than this while another was being picked was disturbed (m)
DISTURBED_M = 0.01


def disturbed(
    before: ObjectPoses | None, after: ObjectPoses | None, picking: str, min_m: float = DISTURBED_M
) -> list[dict]:
    """The objects other than ``picking`` that moved more than ``min_m`` (position, frame b)
    between the truths ``before`` and ``after``: ``{"during": picking, "object", "moved_mm"}``
    each; [] without both truths."""
    if before is None or after is None:
        return []
    now = dict(zip(after.object_ids, after.T_bo, strict=True))
    out = []
    for oid, T0 in zip(before.object_ids, before.T_bo, strict=True):
        if oid == picking or oid not in now:
            continue
        d = float(np.linalg.norm(now[oid][:3, 3] - T0[:3, 3]))
        if d > min_m:
            out.append({"during": picking, "object": oid, "moved_mm": round(1e3 * d, 1)})
    return out
