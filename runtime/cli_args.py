"""The Zenoh options every posegrasp process takes (``--mode/--connect/--listen/--zenoh-config``)."""

from __future__ import annotations

import argparse

from runtime.config import ConfigError, scenario_path

__all__ = ["DEFAULT_PORT", "add_config_args", "add_zenoh_args", "config_path", "zenoh_settings"]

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
