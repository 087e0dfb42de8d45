"""The executor's task over several objects: pick them in a given order, or clear the table.

:func:`run_task` runs ``[executor] task`` (:mod:`grasp_executor.task_spec`) when it names more
than one object (one object: :func:`grasp_executor.attempts.run_picks`, the run as it always
was). Each object is picked by :func:`grasp_executor.attempts.pick_object` with the config
focused on it (it is the scenario's target, its place position is its own spot of
:func:`grasp_executor.task_spec.place_spots`) and its own planner over the one shared planning
scene, where every placed object stays as an obstacle. For "clear" the next object is chosen
before each pick from the estimates: the one with the fewest other estimated objects within
``clear_crowd_radius_m`` (the least hemmed in), ties by distance from the robot base (nearest
first); objects not estimated yet come last, in the scenario's order.

Status: each object's pick publishes its states with its ``object_id``; after it, state
"object_placed" or "object_failed" (detail: that object's JSON result); at the end "succeeded"
when every object was placed, else "failed"; the final detail holds
``{"objects": {id: {"result", "attempts", "reason", "sim_s"}}, "order": [...], "place_spots": {...}}``
(``sim_s``: the sim time that object's pick took).
A failed object does not end the task: the others are still picked. An object whose estimate the
back end reports lost (no frame has seen it for ``backend.lost_after_s``: taken away) is skipped
with that reason.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable

import numpy as np

from grasp_executor.attempts import pick_object, start
from grasp_executor.config import ExecutorConfig
from grasp_executor.context import PickContext
from grasp_executor.ports import Planner, Robot
from grasp_executor.task_spec import place_spots

__all__ = ["clear_order", "focused", "run_task"]

log = logging.getLogger("grasp_executor.node")

#: the back end's status_reason of an estimate no frame has observed for a while (estimator.backend)
LOST = "lost"
#: the per-object report in the final detail keeps this much of a failure reason, less when the
#: whole report would not fit an ExecutorStatus detail (DETAIL_MAX_CHARS of the 4096 it holds)
REASON_CHARS = 300
DETAIL_MAX_CHARS = 3900


def focused(cfg: ExecutorConfig, object_id: str, place_xyz_m) -> ExecutorConfig:
    """``cfg`` with ``object_id`` as the scenario's target and ``place_xyz_m`` as its place."""
    sc = dataclasses.replace(cfg.scenario, target_object_id=object_id, place_xyz_m=tuple(place_xyz_m))
    return dataclasses.replace(cfg, scenario=sc, task="")


def clear_order(left: list[str], estimates: dict, radius_m: float) -> list[str]:
    """``left`` ordered for clearing (see the module docstring) by the estimates (id ->
    ObjectEstimate) of every object."""
    pos = {k: np.asarray(e.T_bo)[:3, 3] for k, e in estimates.items()}

    def key(oid: str) -> tuple:
        if oid not in pos:
            return (1, 0, 0.0, left.index(oid))
        crowd = sum(1 for k, p in pos.items() if k != oid and np.linalg.norm(p[:2] - pos[oid][:2]) < radius_m)
        return (0, crowd, float(np.linalg.norm(pos[oid][:2])), left.index(oid))

    return sorted(left, key=key)


def run_task(cfg: ExecutorConfig, robot: Robot, planner_for: Callable[[ExecutorConfig], Planner]) -> int:
    """The whole task; 0 when every object was placed, 1 otherwise (or when stopped).
    ``planner_for(cfg_i)``: the planner of one object (sharing the planning scene)."""
    task = cfg.parsed_task
    spots = place_spots(cfg.place_xyz_m, cfg.place_region_xy_m, cfg.place_spacing_m, len(task.object_ids))
    if not start(PickContext(cfg, robot, None)):  # no planner needed to wait for the robot
        return 1
    left = list(task.object_ids)
    results: dict[str, dict] = {}
    order: list[str] = []
    used: dict[str, tuple] = {}
    free = list(spots)
    planner = None
    while left:
        if task.kind == "clear":
            robot.focus("")
            left = clear_order(left, dict(robot.scene().neighbours), cfg.clear_crowd_radius_m)
        oid = left.pop(0)
        order.append(oid)
        spot = free[0]
        cfg_i = focused(cfg, oid, spot)
        robot.focus(oid)
        if planner is not None:
            planner.clear_scene()  # the last object's view of the rest; the next one puts its own
        planner = planner_for(cfg_i)
        ex = PickContext(cfg_i, robot, planner)
        est = robot.estimate()
        if est is not None and est.status_reason.startswith(LOST):
            # the back end has not seen it for a while (taken away?): skipped, the task goes on
            results[oid] = {"result": "skipped", "attempts": 0, "reason": est.status_reason, "sim_s": 0.0}
            ex.set_state("object_failed", object_id=oid, last_error="lost", detail=est.status_reason)
            log.warning("task: %s skipped: %s", oid, est.status_reason)
            continue
        log.info("task: %s (%d of %d), place at %s", oid, len(order), len(task.object_ids), list(spot))
        t_obj = ex.now()
        outcome, info = pick_object(ex)
        sim_s = round(ex.now() - t_obj, 2)
        if outcome == "stopped":
            return 1
        if outcome == "succeeded":
            results[oid] = {"result": "placed", "attempts": ex.status.attempt, "reason": "", "sim_s": sim_s}
            used[oid] = spot
            free.pop(0)
            ex.set_state("object_placed", object_id=oid, last_error="", detail=json.dumps(info))
        else:
            results[oid] = {
                "result": "failed",
                "attempts": info["attempts"],
                "reason": f"{info['class']}: {info['reason']}"[:REASON_CHARS],
                "sim_s": sim_s,
            }
            ex.set_state("object_failed", object_id=oid, last_error=info["class"], detail=info["reason"])
    n_ok = sum(r["result"] == "placed" for r in results.values())
    report = _fitting(
        {"objects": results, "order": order, "place_spots": {k: list(v) for k, v in used.items()}}
    )
    done = n_ok == len(task.object_ids)
    last = ex.status
    summary = f"{n_ok} of {len(task.object_ids)} objects placed"
    log.info("task %s: %s (order %s)", task.kind, summary, order)
    if done:
        ex.set_state("succeeded", object_id="", last_error="", detail=json.dumps(report))
        return 0
    failed = next(r for r in results.values() if r["result"] != "placed")
    ex.set_state("failed", object_id="", last_error=failed["reason"].split(":")[0] or last.last_error,
                 detail=json.dumps(report))  # fmt: skip
    return 1


def _fitting(report: dict, max_chars: int = DETAIL_MAX_CHARS) -> dict:
    """``report`` with its failure reasons cut until its JSON fits an executor status detail."""
    n = REASON_CHARS
    while len(json.dumps(report)) > max_chars and n > 0:
        n //= 2
        for r in report["objects"].values():
            r["reason"] = r["reason"][:n]
    return report
