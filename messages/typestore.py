"""The one rosbags typestore: ROS 2 Jazzy standard types + posegrasp_msgs (``msg/``)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

MSG_DIR = Path(__file__).resolve().parent / "msg"
PROJECT_PACKAGE = "posegrasp_msgs"

__all__ = ["MSG_DIR", "PROJECT_PACKAGE", "typestore", "project_msg_definitions"]


def project_msg_definitions() -> dict[str, str]:
    """``{"posegrasp_msgs/msg/Name": text}`` for every ``.msg`` file in ``msg/``."""
    return {f"{PROJECT_PACKAGE}/msg/{p.stem}": p.read_text() for p in sorted(MSG_DIR.glob("*.msg"))}


@lru_cache(maxsize=1)
def typestore():
    """The shared typestore (built once per process)."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for name, text in project_msg_definitions().items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts
