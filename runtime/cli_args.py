"""The options every posegrasp process takes: Zenoh (``--mode/--connect/--listen/--zenoh-config``),
the config (``--config/--scenario/--dump-config/--run-dir``) and the object search path
(``--objects-dir``, with the ``[scenario] objects_dirs`` key).

**Object search path of a command**, first match wins: its ``--objects-dir`` entries (relative
to the working directory), then ``[scenario] objects_dirs`` (relative to the directory of the
TOML file), then ``$POSEGRASP_OBJECTS_PATH``, then ``assets/objects/``
(``messages.objects.object_search_path``). :func:`apply_objects_dirs` puts the first two in front
of the environment variable, so every ``load_object_model(id)`` of the process (and of the
processes it starts) searches them.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterable, MutableMapping, Sequence
from pathlib import Path

from runtime.config import ConfigError, scenario_path

__all__ = [
    "DEFAULT_PORT",
    "add_config_args",
    "add_objects_dir_arg",
    "add_zenoh_args",
    "apply_objects_dirs",
    "check_object_ids",
    "config_path",
    "objects_dirs",
    "zenoh_settings",
]

#: the simulator's default loopback listener (the other nodes connect to it)
DEFAULT_PORT = 7447


def add_zenoh_args(p: argparse.ArgumentParser, listens_by_default: bool) -> None:
    g = p.add_argument_group("zenoh (default: peer on loopback, multicast scouting off, no router)")
    g.add_argument("--mode", choices=("peer", "client", "router"), default="peer")
    g.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to connect to (repeatable); default "
        f"{'none' if listens_by_default else f'tcp/127.0.0.1:{DEFAULT_PORT}'}",
    )
    g.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable); default "
        f"{f'tcp/127.0.0.1:{DEFAULT_PORT}' if listens_by_default else 'tcp/127.0.0.1:0'}",
    )
    g.add_argument("--zenoh-config", default="", metavar="FILE", help="zenoh JSON5 config file")
    g.add_argument("--domain", type=int, default=0, help="ROS domain id in the key expressions")


def zenoh_settings(args, listens_by_default: bool):
    from runtime.zenoh_io import ZenohSettings  # imports zenoh: only when a node starts

    lo = f"tcp/127.0.0.1:{DEFAULT_PORT}"
    connect = args.connect if args.connect is not None else ([] if listens_by_default else [lo])
    listen = args.listen if args.listen is not None else ([lo] if listens_by_default else ["tcp/127.0.0.1:0"])
    return ZenohSettings(
        mode=args.mode,
        connect=tuple(connect),
        listen=tuple(listen),
        config_file=args.zenoh_config,
        domain=args.domain,
    )


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="TOML file; each process reads its own table ([sim], [frontend], ...)",
    )
    p.add_argument(
        "--scenario",
        default=None,
        metavar="NAME",
        help="a scenario from scenarios/ (e.g. default, clutter5, fast) or a path; instead of --config",
    )
    p.add_argument(
        "--dump-config", action="store_true", help="print the effective config (TOML, every key) and exit"
    )
    p.add_argument(
        "--run-dir",
        default="",
        metavar="DIR",
        help="the run folder: the node writes its effective config to DIR/config/<node>.toml",
    )
    p.add_argument("--log-level", default="INFO")
    add_objects_dir_arg(p)


def add_objects_dir_arg(p: argparse.ArgumentParser) -> None:
    """``--objects-dir DIR`` (repeatable): object models searched first (``args.objects_dir``)."""
    p.add_argument(
        "--objects-dir",
        action="append",
        default=[],
        metavar="DIR",
        help="a directory of object models, searched first (repeatable); then [scenario] "
        "objects_dirs, $POSEGRASP_OBJECTS_PATH and assets/objects/",
    )


def objects_dirs(
    cli_dirs: Sequence[str | Path], scenario_dirs: Sequence[str], config_file: str | Path | None
) -> tuple[Path, ...]:
    """The directories a command puts in front of the object search path: ``cli_dirs``
    (``--objects-dir``, relative to the working directory), then ``scenario_dirs`` (``[scenario]
    objects_dirs``, relative to the directory of ``config_file``; to the working directory without
    one). Absolute, in order, duplicates dropped; ConfigError naming one that is not a directory."""
    base = Path(config_file).resolve().parent if config_file else Path.cwd()
    named = [("--objects-dir", Path(d).expanduser()) for d in cli_dirs]
    named += [("[scenario] objects_dirs", base / Path(d).expanduser()) for d in scenario_dirs]
    out: list[Path] = []
    for where, d in named:
        p = d.resolve()
        if not p.is_dir():
            raise ConfigError(f"{where}: {p} is not a directory of object models")
        if p not in out:
            out.append(p)
    return tuple(out)


def apply_objects_dirs(dirs: Sequence[Path], environ: MutableMapping[str, str] | None = None) -> None:
    """Put ``dirs`` in front of ``$POSEGRASP_OBJECTS_PATH`` in ``environ`` (default: this process's
    environment, which the processes it starts inherit); entries already there move to the front."""
    from messages.objects import OBJECTS_PATH_ENV

    env = os.environ if environ is None else environ
    old = [e for e in env.get(OBJECTS_PATH_ENV, "").split(os.pathsep) if e.strip()]
    joined = os.pathsep.join(dict.fromkeys([*(str(d) for d in dirs), *old]))
    if joined:
        env[OBJECTS_PATH_ENV] = joined


def check_object_ids(ids: Iterable[str], dirs: Sequence[Path] = (), where: str = "config") -> None:
    """ConfigError unless every object id loads from the search path with ``dirs`` in front: an
    unknown id names the known ids and the directories searched, a bad model file its problem."""
    from messages.objects import load_object_model, object_search_path

    path = object_search_path(dirs)
    for oid in dict.fromkeys(ids):
        try:
            load_object_model(oid, path)
        except ValueError as e:
            raise ConfigError(f"{where}: {e}") from None


def config_path(args) -> str | None:
    """The TOML file to read: ``--config`` or the file of ``--scenario`` (not both)."""
    scenario = getattr(args, "scenario", None)
    if scenario and args.config:
        raise ConfigError("give --config or --scenario, not both")
    if scenario:
        try:
            return str(scenario_path(scenario))
        except ValueError as e:
            raise ConfigError(str(e)) from None
    return args.config
