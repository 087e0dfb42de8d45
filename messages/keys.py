"""Every Zenoh key expression of posegrasp, in the rmw_zenoh layout.

``<domain>/<topic>/<pkg>::msg::dds_::<Type>_/RIHS01_<hash>`` — a ROS 2 node on
rmw_zenoh with the same domain id receives these topics with no bridge. Nobody
spells a key by hand: use :func:`key_for` / :func:`sub_key_for`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from messages.typestore import typestore

__all__ = [
    "Topic",
    "TOPICS",
    "topic",
    "camera_topic",
    "key_for",
    "sub_key_for",
    "liveliness_key",
    "liveliness_prefix",
    "ESTIMATE_QUERY",
    "estimate_query_key",
    "dds_type_name",
    "PRIORITIES",
    "qos_of",
]

_TOPIC_RE = re.compile(r"[a-z][a-z0-9_]*(/[a-z0-9_{}]+)*")  # used with fullmatch


@dataclass(frozen=True)
class Topic:
    name: str  # ROS topic without the leading '/'; "{camera}" stands for a camera id
    msgtype: str  # e.g. "sensor_msgs/msg/Image"
    rate: str  # nominal rate (sim time)
    publisher: str
    subscribers: str
    description: str


TOPICS: tuple[Topic, ...] = (
    Topic(
        "clock",
        "rosgraph_msgs/msg/Clock",
        "100 Hz",
        "sim",
        "frontend, backend, executor",
        "Sim time; every stamp is sim time.",
    ),
    Topic(
        "robot/joint_states",
        "sensor_msgs/msg/JointState",
        "100 Hz",
        "sim",
        "frontend, executor",
        "Panda arm (7) + finger joints (2): rad, m.",
    ),
    Topic(
        "robot/joint_trajectory",
        "trajectory_msgs/msg/JointTrajectory",
        "on demand",
        "executor",
        "sim",
        "Arm trajectory, executed with position control.",
    ),
    Topic(
        "robot/gripper/command",
        "posegrasp_msgs/msg/GripperCommand",
        "on demand",
        "executor",
        "sim",
        "Finger opening width (m) and force limit (N).",
    ),
    Topic(
        "robot/gripper/state",
        "posegrasp_msgs/msg/GripperState",
        "100 Hz",
        "sim",
        "frontend, executor",
        "Width, force, contact, stalled.",
    ),
    Topic(
        "robot/stop",
        "std_msgs/msg/Header",
        "on demand",
        "executor",
        "sim",
        "Cancel the trajectory and hold position.",
    ),
    Topic(
        "robot/command_status",
        "posegrasp_msgs/msg/CommandStatus",
        "per command",
        "sim",
        "executor",
        "Every command accepted/rejected (with reason), then succeeded/aborted.",
    ),
    Topic(
        "camera/{camera}/depth",
        "sensor_msgs/msg/Image",
        "5 Hz",
        "sim",
        "frontend",
        "Depth image, 32FC1 metres, NaN = no return.",
    ),
    Topic(
        "camera/{camera}/camera_info",
        "sensor_msgs/msg/CameraInfo",
        "5 Hz",
        "sim",
        "frontend",
        "Intrinsics of the depth image.",
    ),
    Topic(
        "camera/{camera}/extrinsic",
        "geometry_msgs/msg/PoseWithCovarianceStamped",
        "5 Hz",
        "sim",
        "frontend",
        "Calibrated T_bc (camera optical frame in base) + covariance.",
    ),
    Topic(
        "estimator/observations",
        "posegrasp_msgs/msg/PoseObservation",
        "per frame",
        "frontend",
        "backend, executor (wrist view)",
        "T_co with covariance, ICP quality, T_bc used.",
    ),
    Topic(
        "estimator/obstacles",
        "posegrasp_msgs/msg/SceneObstacles",
        "1 Hz per camera",
        "frontend",
        "executor",
        "Clusters no object model explains, as boxes on the table (unknown obstacles).",
    ),
    Topic(
        "estimator/estimates",
        "posegrasp_msgs/msg/ObjectEstimate",
        "per observation",
        "backend",
        "executor",
        "Fused T_bo with marginal covariance.",
    ),
    Topic(
        "executor/status",
        "posegrasp_msgs/msg/ExecutorStatus",
        "per state change + 2 Hz",
        "executor",
        "frontend, backend, launcher",
        "State, attempt, chosen grasp, last error.",
    ),
    Topic(
        "sim/truth",
        "posegrasp_msgs/msg/ObjectPoses",
        "10 Hz",
        "sim",
        "tests, benchmarks, launcher report only",
        "GROUND TRUTH object poses. Never read by estimator or executor code.",
    ),
)

_BY_NAME = {t.name: t for t in TOPICS}

#: Zenoh priorities used (zenoh.Priority names, highest first)
PRIORITIES = ("real_time", "interactive_high", "data", "data_low")
# The control loop's topics go ahead of bulk data and are sent without batching: a depth image
# (300 kB) queued in the sim's session must not hold back the joint states, the clock or a
# command behind it (the executor halts on joint states older than 0.25 s sim).
_CONTROL = {
    "clock",
    "robot/joint_states",
    "robot/joint_trajectory",
    "robot/gripper/command",
    "robot/gripper/state",
    "robot/stop",
    "robot/command_status",
}
_BULK = {"camera/{camera}/depth"}


def qos_of(topic_name: str) -> tuple[str, bool]:
    """(priority, express) a publisher of ``topic_name`` (a concrete camera topic too) uses:
    control topics "real_time" for robot/stop, else "interactive_high", express; depth images
    "data_low"; the rest "data". ValueError for an unknown topic."""
    topic_name = re.sub(r"^camera/[a-z][a-z0-9_]*/", "camera/{camera}/", topic_name)
    topic(topic_name)  # known topics only
    if topic_name == "robot/stop":
        return "real_time", True
    if topic_name in _CONTROL:
        return "interactive_high", True
    if topic_name in _BULK:
        return "data_low", False
    return "data", False


#: Queryable answering the back end's current estimates (late joiners).
ESTIMATE_QUERY = "posegrasp/query/estimates"


def estimate_query_key(object_id: str = "*", domain: int = 0) -> str:
    """Key of the back end's queryable: ``<domain>/posegrasp/query/estimates/<object_id>``."""
    if object_id != "*" and not re.fullmatch(r"[a-z0-9_]+", object_id):
        raise ValueError(f"bad object id {object_id!r}")
    return f"{domain}/{ESTIMATE_QUERY}/{object_id}"


def topic(name: str) -> Topic:
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown topic {name!r}") from None


def camera_topic(kind: str, camera_id: str) -> tuple[str, Topic]:
    """(concrete topic name, Topic) for a per-camera topic kind: depth|camera_info|extrinsic."""
    if not re.fullmatch(r"[a-z][a-z0-9_]*", camera_id):
        raise ValueError(f"bad camera id {camera_id!r}: lower-case letters, digits, _")
    t = topic(f"camera/{{camera}}/{kind}")
    return t.name.replace("{camera}", camera_id), t


def dds_type_name(msgtype: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs::msg::dds_::Image_`` (rmw_zenoh)."""
    pkg, mid, name = msgtype.split("/")
    return f"{pkg}::{mid}::dds_::{name}_"


def key_for(name: str, msgtype: str, domain: int = 0) -> str:
    """Full rmw_zenoh key for publishing ``name`` (no leading '/') of ``msgtype``."""
    if not _TOPIC_RE.fullmatch(name) or "{" in name:
        raise ValueError(f"bad topic name {name!r}")
    return f"{domain}/{name}/{dds_type_name(msgtype)}/{typestore().hash_rihs01(msgtype)}"


def sub_key_for(name: str, domain: int = 0) -> str:
    """Key expression that matches ``name`` whatever its type and hash."""
    if not _TOPIC_RE.fullmatch(name) or "{" in name:
        raise ValueError(f"bad topic name {name!r}")
    return f"{domain}/{name}/**"


def liveliness_prefix(domain: int = 0) -> str:
    return f"posegrasp/{domain}/node"


def liveliness_key(node_name: str, domain: int = 0) -> str:
    if not re.fullmatch(r"[a-z][a-z0-9_]*", node_name):
        raise ValueError(f"bad node name {node_name!r}")
    return f"{liveliness_prefix(domain)}/{node_name}"
