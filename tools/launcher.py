"""``posegrasp up``: run the four processes, stream their logs, report one JSON line.

The launcher is the one tool besides tests and benchmarks that reads the truth
topic — only to report the final estimate's error (:mod:`tools.evaluation`); it never feeds it back.
"""

from __future__ import annotations

import ctypes
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from messages.types import ExecutorStatus, ObjectEstimate, ObjectPoses
from runtime.cli_args import apply_objects_dirs, config_path, objects_dirs
from runtime.config import check_tables, dumps_toml, read_toml, to_dict
from runtime.node import Node, setup_logging
from runtime.ports import free_port
from runtime.zenoh_io import ZenohSettings
from tools.evaluation import approach_error, committed_grasp, disturbed, final_error, grasp_outcomes
from tools.nodes import TABLES, check_config_objects, dump_all, load_all, load_node_config

__all__ = ["up", "Launcher"]

log = logging.getLogger("up")
TERMINAL = {"succeeded", "failed", "aborted"}


def _die_with_parent() -> None:  # runs in the child before exec
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


#: How far ``up --seed N`` moves the default objects (uniform, m and rad) when the config
#: does not place them itself.
SEED_RANDOMIZE_XY_M = 0.06
SEED_RANDOMIZE_YAW_RAD = 0.8


def effective_config(
    user_path: str | None,
    seed: int | None,
    rtf: float | None,
    out_dir: Path,
    cli_objects_dirs: tuple[str, ...] | list[str] = (),
) -> Path:
    """The user's TOML with the launcher's overrides (seed, real-time factor, ``--objects-dir``)
    merged in, written to ``out_dir/posegrasp.toml`` (what every node of the run reads);
    ConfigError if it is not valid or names an object model on no directory of the search path.

    ``[scenario] objects_dirs`` of the written file is ``cli_objects_dirs`` then the user's
    entries, all absolute (the nodes read the file from another directory)."""
    data = read_toml(user_path) if user_path else {}
    check_tables(data, TABLES, str(user_path))
    scenario = dict(data.get("scenario", {}))
    raw = scenario.get("objects_dirs", [])
    if isinstance(raw, list) and all(isinstance(d, str) for d in raw):  # else load_all names the type
        dirs = objects_dirs(cli_objects_dirs, raw, user_path)
        if dirs:
            scenario["objects_dirs"] = [str(d) for d in dirs]
            data["scenario"] = scenario
    if seed is not None:
        scenario["seed"] = seed
        if "objects" not in scenario:  # a seeded run randomises the default objects' poses
            from messages.scenario import ScenarioConfig

            jitter = {"randomize_xy_m": SEED_RANDOMIZE_XY_M, "randomize_yaw_rad": SEED_RANDOMIZE_YAW_RAD}
            scenario["objects"] = [{**to_dict(o), **jitter} for o in ScenarioConfig().objects]
        data["scenario"] = scenario
    if rtf is not None:
        data["sim"] = {**data.get("sim", {}), "real_time_factor": rtf}
    p = out_dir / "posegrasp.toml"
    p.write_text(dumps_toml(data))
    cfgs = load_all(p)  # fail here, with the key named, not in four processes
    check_config_objects(cfgs, [Path(d) for d in cfgs["sim"].scenario.objects_dirs])
    return p


def make_run_dir(run_dir: str) -> Path:
    """The run folder: ``run_dir`` if given, else ``runs/<UTC date-time>-<pid>`` in the working
    directory. It holds the run's TOML, each node's effective config (``config/<node>.toml``), each
    process's whole output (``logs/<name>.log``) and the final JSON line (``summary.json``)."""
    p = (
        Path(run_dir)
        if run_dir
        else Path("runs") / (time.strftime("%Y%m%d-%H%M%S", time.gmtime()) + f"-{os.getpid()}")
    )
    p.mkdir(parents=True, exist_ok=True)
    return p


@dataclass
class _Watch:
    alive: dict = field(default_factory=dict)
    status: ExecutorStatus | None = None
    states: list = field(default_factory=list)
    target: str = ""  # the model id the executor picks
    estimate: ObjectEstimate | None = None  # the newest estimate of the target
    n_estimates: int = 0
    # every object's newest estimate, count and first/last stamp (sim s)
    estimates: dict = field(default_factory=dict)
    est_counts: dict = field(default_factory=dict)
    est_span_s: dict = field(default_factory=dict)
    truth: ObjectPoses | None = None
    first_truth: ObjectPoses | None = None
    # (estimate, truth) when the executor committed to a grasp (entered "pregrasp")
    at_grasp: tuple[ObjectEstimate | None, ObjectPoses | None] | None = None
    # truth when the executor last started closing the gripper (the approach's end)
    at_closing: ObjectPoses | None = None
    # every failed attempt: {"attempt", "class", "reason"} (retried or not)
    attempt_failures: list = field(default_factory=list)
    # every grasp the executor committed to (entered "pregrasp"): {"attempt", "grasp_id", "p_success"}
    committed: list = field(default_factory=list)
    # the object the executor works on and the truth when it began; the other objects that moved
    # more than 1 cm while it did (tools.evaluation.disturbed)
    focus: tuple[str, ObjectPoses | None] | None = None
    disturbances: list = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    changed: threading.Event = field(default_factory=threading.Event)


class Launcher:
    def __init__(self, args, config_path: Path, port: int, run_dir: Path | None = None):
        self.args, self.config_path, self.port = args, config_path, port
        self.run_dir = run_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.names_and_cmds = self.plan()
        self.names = [n for n, _ in self.names_and_cmds]
        self.watch = _Watch(target=self.scenario.target)
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------ processes
    def plan(self) -> list[tuple[str, list[str]]]:
        """(process name = its liveliness name, subcommand + arguments), one front end per camera."""
        self.scenario = load_node_config("sim", self.config_path).scenario
        cams = self.scenario.camera_ids
        out = [("sim", ["sim"]), ("backend", ["backend"])]
        out += [(f"frontend_{c}", ["frontend", "--camera", c]) for c in cams]
        out.append(("executor", ["executor"]))
        return out

    def _cmd(self, name: str, sub: list[str]) -> list[str]:
        ep = f"tcp/127.0.0.1:{self.port}"
        cmd = [
            sys.executable,
            "-u",
            "-m",
            "tools.cli",
            *sub,
            "--config",
            str(self.config_path),
            "--log-level",
            self.args.log_level,
        ]
        if self.run_dir is not None:
            cmd += ["--run-dir", str(self.run_dir)]
        cmd += ["--listen", ep] if name == "sim" else ["--connect", ep, "--listen", "tcp/127.0.0.1:0"]
        return cmd

    def start(self) -> None:
        root = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
        for name, sub in self.names_and_cmds:
            p = subprocess.Popen(
                self._cmd(name, sub),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=env,
                cwd=root,
                text=True,
                bufsize=1,
                preexec_fn=_die_with_parent,
                start_new_session=True,
            )
            self.procs[name] = p
            t = threading.Thread(target=self._pump, args=(name, p), daemon=True)
            t.start()
            self._threads.append(t)

    def _pump(self, name: str, p: subprocess.Popen) -> None:
        """Stream the process's output (unless --quiet) and keep all of it in the run folder
        (``logs/<name>.log``, also with --quiet: what a failed run said is still there)."""
        assert p.stdout is not None
        log_file = None
        if self.run_dir is not None:
            try:
                (self.run_dir / "logs").mkdir(parents=True, exist_ok=True)
                log_file = open(self.run_dir / "logs" / f"{name}.log", "a", encoding="utf-8")  # noqa: SIM115
            except OSError as e:
                progress(f"cannot keep {name}'s log in the run folder: {e}")
        try:
            for line in p.stdout:
                if log_file is not None:
                    log_file.write(line)
                    log_file.flush()
                if not self.args.quiet:
                    sys.stdout.write(f"[{name:8s}] {line}")
                    sys.stdout.flush()
        finally:
            if log_file is not None:
                log_file.close()

    def stop_all(self, grace_s: float = 8.0) -> dict[str, int | None]:
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                    os.killpg(p.pid, signal.SIGCONT)  # a stopped (hung) process must see it too
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        for p in self.procs.values():
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(5)
        for t in self._threads:
            t.join(2)
        return {n: p.returncode for n, p in self.procs.items()}

    def dead(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    # ------------------------------------------------------------ zenoh side
    def observe(self, node: Node) -> None:
        w = self.watch

        def alive(name: str, up: bool) -> None:
            with w.lock:
                w.alive[name] = up
            w.changed.set()

        def status(s: ExecutorStatus) -> None:
            with w.lock:
                new = w.status is None or (s.state, s.attempt) != (w.status.state, w.status.attempt)
                w.status = s
                if s.object_id and (w.focus is None or w.focus[0] != s.object_id):
                    if w.focus is not None:
                        w.disturbances += disturbed(w.focus[1], w.truth, w.focus[0])
                    w.focus = (s.object_id, w.truth)
                if new:
                    w.states.append((s.state, s.attempt))
                    if s.state == "pregrasp":
                        w.at_grasp = (w.estimate, w.truth)
                        w.committed.append(committed_grasp(s))
                    elif s.state == "closing":
                        w.at_closing = w.truth
                    elif s.state == "attempt_failed":
                        w.attempt_failures.append(
                            {"attempt": s.attempt, "class": s.last_error, "reason": s.detail[:300]}
                        )
            if new:
                extra = (
                    f" — {s.last_error}: {s.detail}"
                    if s.last_error
                    else (f" — {s.detail}" if s.detail else "")
                )
                progress(f"executor: {s.state} (attempt {s.attempt}){extra}")
            w.changed.set()

        def estimate(e: ObjectEstimate) -> None:
            with w.lock:
                oid = e.object_id
                w.estimates[oid] = e
                n = w.est_counts[oid] = w.est_counts.get(oid, 0) + 1
                first = w.est_span_s.get(oid, (e.stamp_s, e.stamp_s))[0]
                w.est_span_s[oid] = (min(first, e.stamp_s), e.stamp_s)
                if oid == w.target:
                    w.estimate = e
                    w.n_estimates += 1
            if n == 1 or n % 10 == 0:
                sd = (
                    "n/a"
                    if e.cov_bo is None
                    else f"{1e3 * float(np.sqrt(np.trace(e.cov_bo[3:, 3:]))):.1f} mm"
                )
                progress(
                    f"estimate of {e.object_id}: fused {e.observations_fused}, rejected "
                    f"{e.observations_rejected}, epoch {e.epoch}, translation std {sd}"
                )

        def truth(t: ObjectPoses) -> None:
            with w.lock:
                w.truth = t
                if w.first_truth is None:
                    w.first_truth = t

        node.watch_nodes(alive)
        node.subscribe("executor/status", ExecutorStatus, status)
        node.subscribe("estimator/estimates", ObjectEstimate, estimate)
        node.subscribe("sim/truth", ObjectPoses, truth)


def estimates_report(estimates: dict, counts: dict, spans: dict, truth: ObjectPoses | None) -> dict:
    """Per estimated object: how many estimates arrived, their rate over the sim time between
    the first and the last (Hz, sim time; None from fewer than two), and the last one's error
    against the truth (mm, deg; None for an object the simulator does not report)."""
    out = {}
    for oid in sorted(estimates):
        n, (t0, t1) = counts.get(oid, 0), spans.get(oid, (0.0, 0.0))
        e_mm, e_deg = final_error(estimates[oid], truth)
        out[oid] = {
            "estimates": n,
            "rate_hz_sim": round((n - 1) / (t1 - t0), 2) if n > 1 and t1 > t0 else None,
            "final_error_mm": None if e_mm is None else round(e_mm, 2),
            "final_error_deg": None if e_deg is None else round(e_deg, 3),
        }
    return out


def progress(msg: str) -> None:
    sys.stdout.write(f"[up      ] {time.strftime('%H:%M:%S')} {msg}\n")
    sys.stdout.flush()


def _maybe_json(text: str):
    try:
        return json.loads(text)
    except ValueError:
        return text


def up(args) -> int:
    setup_logging("up", args.log_level)
    t0 = time.monotonic()
    port = args.port or free_port()
    if args.dump_config:  # the whole effective config of every node, nothing written
        with tempfile.TemporaryDirectory(prefix="posegrasp-up-") as tmp:
            cfg = effective_config(
                config_path(args), args.seed, args.real_time_factor, Path(tmp), args.objects_dir
            )
            sys.stdout.write(dump_all(load_all(cfg)))
        return 0
    run_dir = make_run_dir(args.run_dir)
    cfg = effective_config(config_path(args), args.seed, args.real_time_factor, run_dir, args.objects_dir)
    la = Launcher(args, cfg, port, run_dir)
    # the launcher's own report loads the models too (their symmetries); its nodes read the file
    apply_objects_dirs([Path(d) for d in la.scenario.objects_dirs])
    stop = threading.Event()
    interrupted = threading.Event()

    def on_signal(signum, _f):
        interrupted.set()
        stop.set()
        la.watch.changed.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    progress(f"run folder {run_dir}; starting {', '.join(la.names)} (zenoh peers on tcp/127.0.0.1:{port})")
    la.start()
    node = Node("launcher", ZenohSettings.loopback_peer(port), stop)
    result, reason = "error", ""
    try:
        la.observe(node)
        all_up = False
        lost_since: dict[str, float] = {}
        deadline = t0 + args.timeout_s
        while not stop.is_set():
            la.watch.changed.wait(0.25)
            la.watch.changed.clear()
            with la.watch.lock:
                alive = dict(la.watch.alive)
                st = la.watch.status
            if not all_up and all(alive.get(n) for n in la.names):
                all_up = True
                progress(f"all processes up after {time.monotonic() - t0:.1f} s")
            if st is not None and st.state in TERMINAL:
                result = st.state
                reason = st.last_error
                break
            dead = la.dead()
            if dead:
                # the executor exits on its own after a terminal state; give its status a moment
                if dead == ["executor"] and la.procs["executor"].returncode in (0, 1):
                    time.sleep(0.5)
                    with la.watch.lock:
                        st = la.watch.status
                    if st is not None and st.state in TERMINAL:
                        result, reason = st.state, st.last_error
                        break
                result = "error"
                reason = (
                    f"process(es) died: {', '.join(f'{d} (exit {la.procs[d].returncode})' for d in dead)}"
                )
                progress(reason)
                break
            # A dead process is caught above by its exit; a token that vanishes while the
            # process still runs (a stalled, starved or partitioned node) gets a grace period
            # to come back before the run is declared broken.
            gone = [n for n in la.names if all_up and alive.get(n) is False]
            now = time.monotonic()
            for n in list(lost_since):
                if n not in gone:
                    progress(f"liveliness of {n} is back after {now - lost_since.pop(n):.1f} s")
            for n in gone:
                if n not in lost_since:
                    lost_since[n] = now
                    progress(
                        f"liveliness of {n} lost (process still running); waiting "
                        f"{args.liveliness_grace_s:.0f} s for it to return"
                    )
            expired = [n for n in gone if now - lost_since[n] > args.liveliness_grace_s]
            if expired:
                result, reason = "error", f"liveliness lost: {', '.join(expired)}"
                progress(reason)
                break
            if time.monotonic() > deadline:
                result, reason = "timeout", f"no result within {args.timeout_s:.0f} s"
                progress(reason)
                break
        if interrupted.is_set():
            result, reason = "interrupted", "stopped by signal"
        # give the truth/estimate subscribers a last moment
        time.sleep(0.3)
    finally:
        with la.watch.lock:
            est, truth, st = la.watch.estimate, la.watch.truth, la.watch.status
            all_est = dict(la.watch.estimates)
            est_counts, est_span = dict(la.watch.est_counts), dict(la.watch.est_span_s)
            at_grasp, first_truth = la.watch.at_grasp, la.watch.first_truth
            at_closing = la.watch.at_closing
            attempt_failures = list(la.watch.attempt_failures)
            states = list(la.watch.states)
            committed = list(la.watch.committed)
            if la.watch.focus is not None:  # the last object's pick: what moved while it ran
                la.watch.disturbances += disturbed(la.watch.focus[1], truth, la.watch.focus[0])
                la.watch.focus = None
            disturbances = list(la.watch.disturbances)
        node.close()
        codes = la.stop_all()
    e_mm, e_deg = final_error(est, truth)
    detail = _maybe_json(st.detail) if st else ""
    g_mm, g_deg = final_error(*at_grasp) if at_grasp else (None, None)
    g_est = at_grasp[0] if at_grasp else None
    start = None
    target = la.watch.target
    if first_truth is not None and target in first_truth.object_ids:
        T0 = first_truth.T_bo[first_truth.object_ids.index(target)]
        start = [
            round(float(T0[0, 3]), 4),
            round(float(T0[1, 3]), 4),
            round(float(np.arctan2(T0[1, 0], T0[0, 0])), 4),
        ]
    summary = {
        "result": result,
        "reason": reason,
        "attempts": st.attempt if st else 0,
        "duration_s": round(time.monotonic() - t0, 2),
        "final_error_mm": None if e_mm is None else round(e_mm, 2),
        "final_error_deg": None if e_deg is None else round(e_deg, 3),
        "observations_fused": est.observations_fused if est else 0,
        "observations_rejected": est.observations_rejected if est else 0,
        "estimate_epoch": est.epoch if est else None,
        "estimates": estimates_report(all_est, est_counts, est_span, truth),
        # a task over several objects (executor.task): each object's result, attempts and reason
        "objects": detail.get("objects") if isinstance(detail, dict) else None,
        # objects other than the one being picked that moved more than 1 cm meanwhile (sim/truth)
        "disturbances": disturbances,
        # where every object ended (sim/truth: x, y, z m and yaw rad in b)
        "final_truth": None
        if truth is None
        else {
            oid: [
                round(float(T[0, 3]), 4),
                round(float(T[1, 3]), 4),
                round(float(T[2, 3]), 4),
                round(float(np.arctan2(T[1, 0], T[0, 0])), 4),
            ]
            for oid, T in zip(truth.object_ids, truth.T_bo, strict=True)
        },  # fmt: skip
        "executor_detail": detail,
        "approach_error": approach_error(detail, at_closing, st.object_id if st else ""),
        "states": [s for s, _ in states],
        "attempt_failures": attempt_failures,
        "committed_grasps": grasp_outcomes(committed, states),
        "exit_codes": codes,
        "seed": args.seed,
        "run_dir": str(run_dir),
        "object_start_xy_yaw": start,
        "grasp_estimate": None
        if g_est is None
        else {
            "error_mm": None if g_mm is None else round(g_mm, 2),
            "error_deg": None if g_deg is None else round(g_deg, 3),
            "observations_fused": g_est.observations_fused,
            "std_t_mm": None
            if g_est.cov_bo is None
            else round(1e3 * float(np.sqrt(np.trace(g_est.cov_bo[3:, 3:]))), 3),
        },
    }
    progress(f"done: {result}" + (f" ({reason})" if reason else ""))
    line = json.dumps(summary)
    try:
        (run_dir / "summary.json").write_text(line + "\n")
    except OSError as e:
        progress(f"cannot write the summary into the run folder: {e}")
    sys.stdout.write(line + "\n")
    sys.stdout.flush()
    if result == "succeeded":
        return 0
    return 130 if result == "interrupted" else 1
