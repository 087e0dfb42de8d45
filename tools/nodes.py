"""The posegrasp processes: name -> (config class, run function, description), as specs.

Specs are ``"module:name"`` strings so the CLI imports a process's heavy modules only when
that process runs.
"""

from __future__ import annotations

import importlib

__all__ = ["NODES", "load_spec"]

#: name -> (config class "module:Class", run function "module:func", description)
NODES = {
    "sim": ("robot_sim.config:SimConfig", "robot_sim.node:run", "the PyBullet robot simulator"),
    "frontend": (
        "estimator.frontend.node:FrontendNodeConfig",
        "estimator.frontend.node:run",
        "the ICP front end (depth -> pose observations)",
    ),
    "backend": (
        "estimator.backend.config:BackendConfig",
        "estimator.backend.node:run",
        "the GTSAM factor-graph back end (observations -> estimates)",
    ),
    "executor": (
        "grasp_executor.config:ExecutorConfig",
        "grasp_executor.node:run",
        "the grasp executor (estimates -> pick)",
    ),
}


def load_spec(spec: str):
    """The object a ``"module:name"`` spec (as in :data:`NODES`) names."""
    mod, name = spec.split(":")
    return getattr(importlib.import_module(mod), name)
