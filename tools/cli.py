"""``posegrasp`` command line: one subcommand per process, plus ``up`` for all of them.

Heavy modules (pybullet, open3d, gtsam) are imported only by the subcommand that needs them.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import threading

from runtime.cli_args import (
    add_config_args,
    add_objects_dir_arg,
    add_zenoh_args,
    apply_objects_dirs,
    check_object_ids,
    config_path,
    objects_dirs,
    zenoh_settings,
)
from runtime.config import ConfigError, dump_toml
from runtime.config_report import config_line, write_effective_config
from tools.nodes import NODES, check_config_objects, load_node_config, load_spec


def _node_config(name: str, args):
    """The node's effective config: the TOML, then the command-line overrides."""
    cfg = load_node_config(name, config_path(args))
    try:
        if name == "frontend" and args.camera:
            cfg = dataclasses.replace(cfg, camera_id=args.camera)
        if name == "backend" and args.obs_log_dir:
            cfg = dataclasses.replace(cfg, obs_log=dataclasses.replace(cfg.obs_log, dir=args.obs_log_dir))
    except ValueError as e:
        raise ConfigError(str(e)) from None
    return cfg


def _apply_search_path(name: str, cfg, args) -> None:
    """The node's object search path: ``--objects-dir``, then ``[scenario] objects_dirs``, then
    $POSEGRASP_OBJECTS_PATH and assets/objects/; ConfigError for an object id found on none."""
    dirs = objects_dirs(args.objects_dir, cfg.scenario.objects_dirs, config_path(args))
    check_config_objects({name: cfg}, dirs)
    apply_objects_dirs(dirs)


def _run_node(name: str, args) -> int:
    from messages.objects import object_search_path
    from runtime.node import Node, install_stop_handlers, setup_logging

    cfg = _node_config(name, args)
    if args.dump_config:
        sys.stdout.write(dump_toml(cfg, prefix=f"{name}."))
        return 0
    _apply_search_path(name, cfg, args)
    node_name = f"frontend_{cfg.camera_id}" if name == "frontend" else name  # one front end per camera
    setup_logging(node_name, args.log_level)
    log = logging.getLogger(node_name)
    log.info("%s", config_line(cfg, name))
    log.info("object search path: %s", ", ".join(map(str, object_search_path())))
    if args.run_dir:
        log.info("effective config: %s", write_effective_config(cfg, name, args.run_dir, node_name))
    stop = threading.Event()
    install_stop_handlers(stop)
    run = load_spec(NODES[name][1])
    node = Node(node_name, zenoh_settings(args, listens_by_default=(name == "sim")), stop)
    try:
        return int(run(cfg, node) or 0)
    finally:
        node.close()


def _bench_frontend_objects(args) -> None:
    """``bench frontend --objects-dir``: search those first; without ``--objects`` run their models."""
    from messages.objects import list_object_models

    dirs = objects_dirs(args.objects_dir, (), None)
    if dirs and args.objects is None:
        args.objects = list_object_models(dirs)
        if not args.objects:
            raise ConfigError(f"--objects-dir: no object models (<id>.toml) in {', '.join(map(str, dirs))}")
    check_object_ids(args.objects or (), dirs, where="--objects")
    apply_objects_dirs(dirs)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="posegrasp",
        description="posegrasp: perception-to-grasp "
        "over Zenoh (PyBullet sim, ICP front end, GTSAM back end, executor)",
    )
    sub = ap.add_subparsers(dest="command", required=True)
    for name, (_, _, desc) in NODES.items():
        p = sub.add_parser(name, help=f"run {desc}", description=f"Run {desc} as one process.")
        add_config_args(p)
        add_zenoh_args(p, listens_by_default=(name == "sim"))
        if name == "frontend":
            p.add_argument(
                "--camera",
                default=None,
                metavar="ID",
                help="camera this front end serves (overrides [frontend] camera_id)",
            )
        if name == "backend":
            p.add_argument(
                "--obs-log-dir",
                default="",
                metavar="DIR",
                help="crash safety: log every input here (fsynced) and replay it on start; "
                "one directory per run (overrides [backend.obs_log] dir; default: no log)",
            )
    up = sub.add_parser(
        "up",
        help="run all four processes and pick one object",
        description="Start sim, frontend, backend and executor as separate "
        "processes, stream their logs, stop all on completion, "
        "Ctrl-C or when one dies. Exit 0 only on a successful pick; "
        "the last stdout line is a JSON summary.",
    )
    add_config_args(up)
    up.add_argument("--seed", type=int, default=None, help="randomise the scenario with this seed")
    up.add_argument("--timeout-s", type=float, default=240.0, help="wall-clock limit for the run")
    up.add_argument("--port", type=int, default=0, help="loopback port of the sim's listener (0 = free)")
    up.add_argument("--real-time-factor", type=float, default=None, help="override [sim] real_time_factor")
    up.add_argument(
        "--liveliness-grace-s",
        type=float,
        default=5.0,
        help="how long a running process may lose its liveliness token before the run fails",
    )
    up.add_argument("--quiet", action="store_true", help="only progress lines, not every log line")
    bench = sub.add_parser(
        "bench",
        help="benchmarks (print a table, write JSON)",
        description="Benchmarks: each prints a table and writes JSON with --json.",
    )
    bsub = bench.add_subparsers(dest="bench", required=True)
    bs = bsub.add_parser("sim", help="depth frames/s per camera and real-time factor of the simulator")
    bs.add_argument("--json", default=None, metavar="FILE", help="write the results as JSON here")
    bs.add_argument("--seconds", type=float, default=10.0, help="measurement window per case (wall s)")
    bs.add_argument("--warmup", type=float, default=2.0, help="wall s to skip after the sim is up")
    bs.add_argument("--rate-hz", type=float, default=30.0, help="requested camera rate (sim Hz)")
    bs.add_argument("--rtf", type=float, default=1.0, help="requested real-time factor")
    bs.add_argument("--cases", nargs="*", default=None, help="only these case labels")
    bf = bsub.add_parser(
        "frontend",
        help="front-end accuracy vs the Cramer-Rao bound, covariance calibration, time per stage",
        description="Objects x depth-noise levels x prior offsets on frames from the simulator's "
        "renderer: success rate, errors against the Cramer-Rao bound, covariance calibration per "
        "axis, median time per stage and frames/s.",
    )
    bf.add_argument("--json", default=None, metavar="FILE", help="write the results as JSON here")
    bf.add_argument("--png", default=None, metavar="FILE", help="plot error against predicted std here")
    bf.add_argument(
        "--calib-poses", type=int, default=None, help="calibration: poses per object (default 8, quick 1)"
    )
    bf.add_argument(
        "--calib-draws",
        type=int,
        default=None,
        help="calibration: noise draws per pose (default 20, quick 4)",
    )
    bf.add_argument("--trials", type=int, default=None, help="random poses per object (default 50, quick 2)")
    bf.add_argument(
        "--objects",
        nargs="*",
        default=None,
        help="object models (default box_a duck; with --objects-dir its models)",
    )
    add_objects_dir_arg(bf)
    bf.add_argument("--seed", type=int, default=0, help="seed of the poses, noise and prior offsets")
    bf.add_argument("--quick", action="store_true", help="smallest run (2 poses per object)")
    bb = bsub.add_parser(
        "backend",
        help="back-end fusion error vs the Cramer-Rao bound, NEES, per-update time vs baselines",
        description="Monte-Carlo observation streams (0/10/30%% gross outliers) through the back end, "
        "filterpy Kalman filters, the SE(3) mean and batch GNC: error vs N against the Cramer-Rao "
        "bound, NEES coverage and ANEES band, per-update time at 10 ... 10,000 observations.",
    )
    bb.add_argument("--json", default=None, metavar="FILE", help="write the results as JSON here")
    bb.add_argument("--png", default=None, metavar="FILE", help="plot error against N per method here")
    bb.add_argument(
        "--runs", type=int, default=None, help="Monte-Carlo runs per level (default 100, quick 10)"
    )
    bb.add_argument("--n-max", type=int, default=None, help="observations per run (default 100, quick 20)")
    bb.add_argument("--seed", type=int, default=0, help="seed of the streams")
    bb.add_argument("--quick", action="store_true", help="smoke test: few runs, short streams (seconds)")
    bp = bsub.add_parser(
        "pick",
        help="randomized picks through the real processes: closed loop vs an open-loop baseline",
        description="N randomized trials spread evenly over the object models (resting face, pose, "
        "depth noise, camera calibration error), each run by `posegrasp up` in every mode (closed_loop, "
        "open_loop) with the same parameters: per object and in total, success rate with a Wilson 95%% "
        "interval, attempts, sim time to place, failure classes, estimate error at grasp time.",
    )
    bp.add_argument("--json", default=None, metavar="FILE", help="write the results as JSON here")
    bp.add_argument("--png", default=None, metavar="FILE", help="plot success rate and time to grasp here")
    bp.add_argument(
        "--trials", type=int, default=None, help="trials per mode over all objects (default 200, quick 2)"
    )
    bp.add_argument("--quick", action="store_true", help="smallest run (2 trials per mode)")
    bp.add_argument("--seed", type=int, default=0, help="seed of the trial parameters")
    bp.add_argument(
        "--objects",
        nargs="*",
        default=None,
        help="only these object models (default: every model on the search path, or in --objects-dir)",
    )
    add_objects_dir_arg(bp)
    bp.add_argument("--modes", nargs="*", default=None, help="modes to run (default closed_loop open_loop)")
    bp.add_argument("--scenario", default=None, metavar="NAME", help="base scenario (default: built-in)")
    bp.add_argument("--timeout-s", type=float, default=90.0, help="`up --timeout-s` of each run (wall s)")
    bp.add_argument("--xy-jitter-m", type=float, default=0.08, help="x, y ~ (0.5, 0) + U(+-this) m")
    bp.add_argument("--yaw-range-rad", type=float, default=3.141592653589793, help="yaw ~ U(+-this)")
    bp.add_argument(
        "--calib-sigma-mm",
        type=float,
        default=None,
        help="fixed-camera extrinsic translation error std (default: the camera's published sigma)",
    )
    bp.add_argument(
        "--calib-sigma-deg",
        type=float,
        default=None,
        help="fixed-camera rotation error std per axis (default: the camera's published sigma)",
    )
    bp.add_argument("--real-time-factor", type=float, default=1.0, help="[sim] real_time_factor of every run")
    face = bp.add_mutually_exclusive_group()
    face.add_argument(
        "--random-face",
        dest="random_face",
        action="store_true",
        default=True,
        help="draw the resting face (the default)",
    )
    face.add_argument(
        "--upright", dest="random_face", action="store_false", help="every object on its default face"
    )
    bp.add_argument("--keep-configs", action="store_true", help="keep each run's TOML beside --json")
    bp.add_argument(
        "--keep-failed",
        action="store_true",
        help="keep the TOML and run folder (every node's log) of each trial that did not succeed, "
        "in <json stem>_failed/ beside --json",
    )
    bp.add_argument(
        "--resume",
        action="store_true",
        help="continue the interrupted run in --json (same settings, same unmodified commit): the "
        "trials it holds in every mode are kept, the rest are run",
    )
    bsel = bsub.add_parser(
        "select",
        help="grasp selection per object at seeded resting poses: found, score, time, IK solves, reasons",
        description="The executor's grasp selection (planning scene, IK, OMPL paths) in-process for "
        "every object at random resting poses drawn as the simulator draws them, with an estimate "
        "covariance: found or not (with the reasons), score, wall/CPU time, IK solves.",
    )
    from tools.bench.select import add_select_args

    add_select_args(bsel)
    bcl = bsub.add_parser(
        "clear",
        help="randomized cluttered tables cleared through the real processes (task clear)",
        description="N randomized scenes of 5 to 10 objects (random spots, yaws, resting faces; in half "
        'of them objects may touch), each cleared by `posegrasp up` with [executor] task = "clear": '
        "per scene the fraction placed and the neighbours moved > 1 cm while another was picked, per "
        "object the success rate and the sim time of its pick.",
    )
    from tools.bench.clear import add_clear_args

    add_clear_args(bcl)
    grasps = sub.add_parser("grasps", help="the offline grasp databases (assets/grasps/)")
    gsub = grasps.add_subparsers(dest="grasps", required=True)
    # tools.grasps_cli.main parses the options (--objects, --check, ...): see main()
    gsub.add_parser("generate", help="(re)generate and store the grasp database of each object mesh")
    # tools.objects_cli.main parses the options (add MESH --id ..., list, check ID): see main()
    sub.add_parser(
        "objects",
        help="bring a mesh: objects add MESH --id ID | objects list | objects check ID",
        add_help=False,
    )
    topics = sub.add_parser("topics", help="print the topic table (key, type, rate, pub, subs)")
    topics.add_argument("--domain", type=int, default=0)
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:2] == ["grasps", "generate"]:
        from tools.grasps_cli import main as grasps_main

        return grasps_main(argv[2:])
    if argv[:1] == ["objects"]:
        from tools.objects_cli import main as objects_main

        return objects_main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        if args.command in NODES:
            return _run_node(args.command, args)
        if args.command == "up":
            from tools.launcher import up

            return up(args)
        if args.command == "bench":
            if args.bench == "frontend":
                from tools.bench.frontend import run_bench_frontend

                _bench_frontend_objects(args)
                return run_bench_frontend(args)
            if args.bench == "backend":
                from tools.bench.backend import run_bench_backend

                return run_bench_backend(args)
            if args.bench == "pick":
                from tools.bench.pick import run_bench_pick

                return run_bench_pick(args)
            if args.bench == "select":
                from tools.bench.select import run_bench_select

                return run_bench_select(args)
            if args.bench == "clear":
                from tools.bench.clear import run_bench_clear

                return run_bench_clear(args)
            from tools.bench.sim import run_bench_sim

            return {"sim": run_bench_sim}[args.bench](args)
        if args.command == "topics":
            from tools.topics_table import print_topics

            return print_topics(args.domain)
    except ConfigError as e:
        logging.getLogger("posegrasp").error("configuration error: %s", e)
        print(f"posegrasp: configuration error: {e}", file=sys.stderr)
        return 2
    return 1


if __name__ == "__main__":
    sys.exit(main())
