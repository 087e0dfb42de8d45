"""The executor's safety rules (pure): when a moving or planning robot must be halted.

Each check returns "" when all is well, else the reason the robot is halted with; the pick
sequence (:class:`grasp_executor.context.PickContext`) stops the robot, publishes the reason and
fails the attempt. All ages and limits are in seconds of sim time, except the joint states'
wall-time age (a stalled robot also stops the sim clock, so sim time alone never sees it).
"""

from __future__ import annotations

import math

from grasp_executor.config import ExecutorConfig
from grasp_executor.ports import JointReading
from messages.types import ObjectEstimate

__all__ = [
    "COMMAND_SLACK_S",
    "JOINT_STATE_WALL_DEADLINE_S",
    "command_limit_s",
    "estimate_too_old",
    "joint_state_too_old",
    "overrun_reason",
]

JOINT_STATE_WALL_DEADLINE_S = 1.0  # wall s without any joint state while moving: halt
COMMAND_SLACK_S = 3.0  # sim s beyond a command's planned duration before it counts as lost


def joint_state_too_old(js: JointReading | None, now_s: float, deadline_s: float, what: str) -> str:
    """Why the newest joint state is too old to move on ("" if it is not): older than
    ``deadline_s`` in sim time, or none arrived for max(``deadline_s``,
    JOINT_STATE_WALL_DEADLINE_S) of wall time."""
    age = now_s - js.stamp_s if js is not None else math.inf
    wall_age = js.wall_age_s if js is not None else math.inf
    if age > deadline_s or wall_age > max(deadline_s, JOINT_STATE_WALL_DEADLINE_S):
        return (
            f"{what}: newest joint state is {age:.3f} s (sim) / {wall_age:.2f} s (wall) old, "
            f"deadline {deadline_s} s"
        )
    return ""


def estimate_too_old(e: ObjectEstimate, now_s: float, deadline_s: float, what: str) -> str:
    """Why the estimate a step relies on is too old ("" if it is within ``deadline_s``)."""
    age = now_s - e.stamp_s
    if age > deadline_s:
        return f"{what}: estimate of {e.object_id} is {age:.2f} s old > {deadline_s} s"
    return ""


def command_limit_s(kind: str, planned_s: float, cfg: ExecutorConfig) -> float:
    """Sim s to wait for command ``kind`` planned to take ``planned_s``: a trajectory still
    running after ``overrun_factor`` x planned + ``overrun_slack_s`` overran (halted); another
    command not finished within planned + COMMAND_SLACK_S is lost (the attempt fails)."""
    if kind == "trajectory":
        return cfg.overrun_factor * planned_s + cfg.overrun_slack_s
    return planned_s + COMMAND_SLACK_S


def overrun_reason(seq: int, running_s: float, planned_s: float, limit_s: float) -> str:
    """The halt reason of trajectory ``seq`` still running ``running_s`` after it started."""
    return (
        f"trajectory #{seq} still running {running_s:.2f} s after it started: "
        f"planned {planned_s:.2f} s, limit {limit_s:.2f} s"
    )
