"""The posegrasp processes: name -> (config class, run function, description), as specs.

Specs are ``"module:name"`` strings so the CLI imports a process's heavy modules only when
that process runs.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from runtime.config import SHARED_TABLES, dumps_toml, load_config, to_dict

__all__ = [
    "NODES",
    "TABLES",
    "check_config_objects",
    "config_object_ids",
    "dump_all",
    "load_all",
    "load_node_config",
    "load_spec",
]

#: name -> (config class "module:Class", run function "module:func", description)
NODES = {
    "sim": ("robot_sim.config:SimConfig", "robot_sim.node:run", "the PyBullet robot simulator"),
    "frontend": (
        "estimator.frontend.config:FrontendNodeConfig",
        "estimator.frontend.node:run",
        "the ICP front end (depth -> pose observations)",
    ),
    "backend": (
        "estimator.backend.config:BackendNodeConfig",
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


#: every top-level table a posegrasp TOML may hold
TABLES = (*SHARED_TABLES, *NODES)


def load_node_config(name: str, path: str | Path | None):
    """The config of node ``name`` from the TOML at ``path`` (None: the defaults): the shared
    ``[hardware]`` and ``[scenario]`` plus its own table; ConfigError on an unknown table or key."""
    return load_config(load_spec(NODES[name][0]), path, section=name, known_tables=TABLES)


def load_all(path: str | Path | None) -> dict:
    """{node name: its config} of every node, from one TOML (what ``posegrasp up`` runs)."""
    return {name: load_node_config(name, path) for name in NODES}


def dump_all(cfgs: dict) -> str:
    """TOML of a whole deployment's effective config (``load_all``'s result): the shared tables
    once, then each node's own table; loading it back gives the same configs."""
    first = next(iter(cfgs.values()))
    data = {k: to_dict(getattr(first, k)) for k in SHARED_TABLES}
    for name, cfg in cfgs.items():
        d = to_dict(cfg)
        for k in SHARED_TABLES:
            d.pop(k, None)
        data[name] = d
    return dumps_toml(data)


def config_object_ids(name: str, cfg) -> dict[str, str]:
    """``{config key: object id}`` of every object model node ``name``'s config names: the
    scenario's objects and target, and a node's own ``object_ids`` (the front end's extra models)."""
    sc = cfg.scenario
    out = {f"scenario.objects[{i}].object_id": o.object_id for i, o in enumerate(sc.objects)}
    if sc.target_object_id:
        out["scenario.target_object_id"] = sc.target_object_id
    out.update({f"{name}.object_ids[{i}]": oid for i, oid in enumerate(getattr(cfg, "object_ids", ()))})
    return out


def check_config_objects(cfgs: dict, dirs=()) -> None:
    """ConfigError naming the key, the known ids and the directories searched for an object id of
    any node config (``{node name: config}``) that is on no directory of the search path with
    ``dirs`` (absolute paths) in front."""
    from runtime.cli_args import check_object_ids

    seen: set[str] = set()
    for name, cfg in cfgs.items():
        for key, oid in config_object_ids(name, cfg).items():
            if oid not in seen:
                check_object_ids([oid], dirs, where=key)
                seen.add(oid)
