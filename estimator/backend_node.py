"""Back-end node: fuses PoseObservation messages, publishes ObjectEstimate after every update.

Thin: decode -> FusionCore -> encode/publish. Also answers late joiners through a
queryable and stops fusing an object while the executor reports moving it (then a new epoch).

Crash safety (``estimator.obs_log``): with a log directory every input that changes the
fusion state is appended and fsynced *before* the core sees it, and the estimate that
includes it is published after; on start the node replays the log through a fresh core,
republishes every estimate, and only then listens. The symmetry of each object is the
declaration its observations carry (the newest wins; a change is logged once per object).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque

import numpy as np

from deploy.node import Node
from estimator.backend_config import BackendConfig
from estimator.backend_core import AddResult, Estimate, FusionCore
from estimator.obs_log import LoggedCore, ObsLogConfig, ObsLogError, RecordType, open_log
from messages import codec, keys
from messages.attachment import encode_attachment
from messages.types import ExecutorStatus, ObjectEstimate, PoseObservation, Symmetry

__all__ = ["run", "to_message", "same_symmetry", "write_synthetic_log", "replay_seconds", "time_to_recover"]

log = logging.getLogger(__name__)


def to_message(e: Estimate, symmetry: Symmetry | None = None) -> ObjectEstimate:
    """The wire form of ``e``; ``symmetry`` is used when the core's estimate carries none."""
    sym = getattr(e, "symmetry", None)
    if sym is None or not sym.is_symmetric:
        sym = symmetry if symmetry is not None else Symmetry()
    return ObjectEstimate(
        stamp_s=e.stamp_s,
        object_id=e.object_id,
        T_bo=e.T_bo,
        cov_bo=e.cov_bo,
        status_reason=e.reason,
        epoch=e.epoch,
        observations_fused=e.fused,
        observations_rejected=e.rejected,
        symmetry=sym,
    )


def same_symmetry(a: Symmetry, b: Symmetry, atol: float = 1e-9) -> bool:
    """Whether two declarations are equal (transforms in the same order, to ``atol``)."""
    if a.kind != b.kind or len(a.transforms) != len(b.transforms):
        return False
    if (a.axis is None) != (b.axis is None) or (
        a.axis is not None and not np.allclose(a.axis, b.axis, atol=atol)
    ):
        return False
    return all(np.allclose(S, R, atol=atol) for S, R in zip(a.transforms, b.transforms, strict=True))


class _Backend:
    def __init__(self, cfg: BackendConfig, node: Node, core: LoggedCore):
        self.cfg, self.node, self.core = cfg, node, core
        self.lock = threading.Lock()
        self.pub = node.publisher("estimator/estimates", ObjectEstimate)
        self.symmetry: dict[str, Symmetry] = {}  # newest declaration of each object
        self._sym_warned: set[str] = set()
        # wall time of the last fusion updates (log + gate + iSAM2 + marginal), for the exit report
        self.update_s: deque[float] = deque(maxlen=10_000)
        self._q_seq = 0

    def message(self, e: Estimate) -> ObjectEstimate:
        return to_message(e, self.symmetry.get(e.object_id))

    def note_symmetry(self, obs: PoseObservation, _r: AddResult | None = None) -> None:
        old = self.symmetry.get(obs.object_id)
        if old is not None and not same_symmetry(old, obs.symmetry):
            n = self.node.count("symmetry_changes")
            if obs.object_id not in self._sym_warned:
                self._sym_warned.add(obs.object_id)
                log.warning(
                    "%s: symmetry declaration changed (%s, %d transforms -> %s, %d transforms; from %s at "
                    "%.2f s); using the newest (logged once per object, %d changes so far)",
                    obs.object_id,
                    old.kind,
                    len(old.transforms),
                    obs.symmetry.kind,
                    len(obs.symmetry.transforms),
                    obs.camera_id,
                    obs.stamp_s,
                    n,
                )
        self.symmetry[obs.object_id] = obs.symmetry

    def on_observation(self, obs: PoseObservation) -> None:
        if self.node.stop.is_set():
            return  # shutting down: the log is (being) closed
        with self.lock:
            t0 = time.perf_counter()
            try:
                fused, r = self.core.add_observation(obs)  # logged (fsync) before it is fused
            except OSError as e:
                n = self.node.count("observation_log_errors")
                log.error("observation of %s not fused: cannot log it (#%d): %s", obs.object_id, n, e)
                return
            except ValueError as e:  # malformed for the core (logged: replay refuses it the same way)
                n = self.node.count("observations_invalid")
                log.warning("observation of %s from %s refused (#%d): %s", obs.object_id, obs.camera_id, n, e)
                return
            self.update_s.append(time.perf_counter() - t0)
            self.note_symmetry(fused)
            msg = self.message(r.estimate) if r.estimate is not None else None
        if not r.accepted:
            n = self.node.count("observations_rejected")
            if n <= 20 or n % 50 == 0:
                log.info(
                    "observation of %s from %s at %.2f s rejected (#%d): %s",
                    obs.object_id,
                    obs.camera_id,
                    obs.stamp_s,
                    n,
                    r.reason,
                )
        else:
            self.node.count("observations_fused")
        if r.new_epoch:
            log.info("%s: new pose epoch %d", obs.object_id, r.estimate.epoch)
        if msg is not None:
            self.pub.put(msg)

    def on_status(self, st: ExecutorStatus) -> None:
        if not st.object_id:
            return
        moving = st.state in self.cfg.moving_states
        with self.lock:
            was = self.core.moving.get(st.object_id, False)
            if moving != was:
                try:
                    self.core.set_moving(st.object_id, moving, st.stamp_s)
                except OSError as e:
                    self.node.count("observation_log_errors")
                    log.error(
                        "%s: executor state %s not applied: cannot log it: %s", st.object_id, st.state, e
                    )
                    return
        if moving != was:
            log.info(
                "%s %s (executor %s, attempt %d)",
                st.object_id,
                "is being moved: not fusing"
                if moving
                else f"stopped moving: new epoch from {st.stamp_s:.2f} s",
                st.state,
                st.attempt,
            )

    def estimates(self) -> list[ObjectEstimate]:
        with self.lock:
            return [self.message(self.core.core.estimate(o)) for o in self.core.core.objects()]

    def answer_query(self, selector: str) -> list[tuple[str, bytes, bytes]]:
        want = selector.rsplit("/", 1)[-1]
        out = []
        for e in self.estimates():
            if want in ("*", "**", e.object_id):
                with self.lock:
                    self._q_seq += 1
                    seq = self._q_seq
                att = encode_attachment(seq, time.time_ns(), self.node.gid)
                out.append((keys.estimate_query_key(e.object_id, self.node.domain), codec.encode(e), att))
        return out


def _recover(cfg: BackendConfig, node: Node, obs_log: ObsLogConfig) -> _Backend:
    """Open the log (repairing damage), replay it through a fresh core, republish estimates."""
    if not obs_log.enabled:
        log.info("no observation log (--obs-log-dir): a restarted back end starts empty")
        return _Backend(cfg, node, LoggedCore(FusionCore(cfg)))
    writer, rec = open_log(obs_log, note=f"pid {os.getpid()} node {node.name}")
    if rec.damage == "corrupt":
        node.count("observation_log_corrupt")
    be = _Backend(cfg, node, LoggedCore(FusionCore(cfg), writer))
    with be.lock:
        st = be.core.replay(rec.records, be.note_symmetry)
    if st.undecodable:
        node.count("observation_log_undecodable", st.undecodable)
    ests = be.estimates()
    log.info(
        "observation log %s: replayed %d observations, %d moving changes, %d epochs (%d earlier sessions) "
        "in %.3f s; %d objects; fsync %s",
        writer.path,
        st.observations,
        st.set_moving,
        st.new_epochs,
        st.sessions,
        st.seconds,
        len(ests),
        "on" if obs_log.fsync else "OFF",
    )
    for e in ests:
        be.pub.put(e)
    return be


def run(cfg: BackendConfig, node: Node, obs_log: ObsLogConfig | None = None) -> int:
    """Run the back end until ``node.stop``; 2 if the observation log cannot be used."""
    obs_log = obs_log or ObsLogConfig()
    log.info("back end config: %s; %s", cfg, obs_log)
    try:
        be = _recover(cfg, node, obs_log)
    except (ObsLogError, OSError) as e:
        log.error("cannot use the observation log in %r: %s", obs_log.dir, e)
        return 2
    node.follow_clock()
    node.subscribe("estimator/observations", PoseObservation, be.on_observation)
    node.subscribe("executor/status", ExecutorStatus, be.on_status)
    node.session.queryable(keys.estimate_query_key("*", node.domain), be.answer_query)
    try:
        while not node.stop.is_set():
            if cfg.republish_period_s <= 0:
                node.stop.wait(0.5)
                continue
            if not node.clock.sleep(cfg.republish_period_s, node.stop):
                break
            for e in be.estimates():
                be.pub.put(e)
    finally:
        if be.core.writer is not None:
            with be.lock:
                be.core.writer.close()
    if be.update_s:
        u = 1e6 * np.asarray(be.update_s)
        log.info(
            "fusion updates: %d, time per update (log + gate + iSAM2 + marginal) median %.0f us, p90 %.0f us",
            len(u),
            np.median(u),
            np.percentile(u, 90),
        )
    return 0


# ------------------------------------------------------------------ time to recover (for benchmarks)
def write_synthetic_log(log_dir: str, n: int, seed: int = 0, object_id: str = "box_a") -> None:
    """A log of ``n`` noisy observations of a static box seen by one camera (no fsync: fast).

    Box at (0.5, 0, 0.055) m, yaw 0.3 rad, in the base frame; the camera at (1.05, 0, 0.55) m
    looks at it; noise 0.01 rad / 2 mm per axis; stamps 0.1 s apart (sim time).
    """
    from messages.objects import load_object_model
    from messages.se3 import exp_se3, inv, make_T, rot_z

    rng = np.random.default_rng(seed)
    T_bo = make_T(rot_z(0.3), (0.5, 0.0, 0.055))
    eye, target = np.array([1.05, 0.0, 0.55]), np.array([0.5, 0.0, 0.05])
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T_bc = make_T(np.column_stack([x, np.cross(z, x), z]), eye)
    L = np.diag([0.01] * 3 + [0.002] * 3)
    sym = Symmetry.of_model(load_object_model(object_id))
    writer, _ = open_log(ObsLogConfig(dir=log_dir, fsync=False), note="synthetic")
    try:
        for k in range(n):
            o = PoseObservation(
                stamp_s=0.1 * (k + 1),
                object_id=object_id,
                camera_id="front",
                T_co=inv(T_bc) @ T_bo @ exp_se3(L @ rng.standard_normal(6)),
                cov_co=L @ L,
                T_bc=T_bc,
                cov_bc=np.diag(np.full(6, 1e-8)),
                fitness=0.9,
                inlier_rmse_m=0.002,
                correspondences=900,
                points_used=1000,
                symmetry=sym,
            )
            writer.append(RecordType.OBSERVATION, codec.encode(o))
    finally:
        writer.close()


def replay_seconds(log_dir: str, cfg: BackendConfig | None = None) -> dict:
    """In-process restart cost of the log in ``log_dir``: read + check, and replay (wall s)."""
    from estimator.obs_log import read_log

    t0 = time.perf_counter()
    s = read_log(ObsLogConfig(dir=log_dir).path)
    t1 = time.perf_counter()
    st = LoggedCore(FusionCore(cfg or BackendConfig())).replay(s.records)
    return {"observations": st.observations, "read_s": t1 - t0, "replay_s": st.seconds}


def time_to_recover(log_dir: str, timeout_s: float = 300.0) -> dict:
    """Wall s from spawning ``posegrasp backend --obs-log-dir log_dir`` to its first estimate.

    The back end publishes only once the whole log is replayed, so the first estimate marks
    the recovery; it is taken from the republication after replay or, if that was missed,
    from a query (polled every 0.2 s). Returns {"observations" (in the log), "restart_s",
    "via"}. The process is stopped (SIGTERM) afterwards; it leaves a SESSION record in the log.
    """
    import subprocess
    import sys
    from pathlib import Path

    from deploy.launcher import free_port
    from deploy.zenoh_io import ZenohSettings
    from estimator.obs_log import read_log

    n_obs = sum(r.type == RecordType.OBSERVATION for r in read_log(ObsLogConfig(dir=log_dir).path).records)
    if n_obs == 0:
        raise ValueError(f"the log in {log_dir} holds no observation: nothing would be republished")
    port = free_port()
    lock, done, how = threading.Lock(), threading.Event(), {}

    def first(via: str) -> None:
        with lock:
            if not done.is_set():
                how["via"], how["t"] = via, time.perf_counter()
                done.set()

    probe = Node("recovery_probe", ZenohSettings.loopback_listener(port))
    root = Path(__file__).resolve().parents[1]
    ep = f"tcp/127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "deploy.cli", "backend", "--obs-log-dir", log_dir]
    cmd += ["--connect", ep, "--listen", "tcp/127.0.0.1:0", "--log-level", "WARNING"]
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    try:
        probe.subscribe("estimator/estimates", ObjectEstimate, lambda _e: first("publication"))
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=root, env=env, stdin=subprocess.DEVNULL)
        try:
            deadline = t0 + timeout_s
            while not done.wait(0.2) and time.perf_counter() < deadline and proc.poll() is None:
                if probe.session.get(keys.estimate_query_key("*"), timeout_s=0.5):
                    first("query")
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
    finally:
        probe.close()
    if not done.is_set():
        raise RuntimeError(
            f"back end did not publish an estimate within {timeout_s} s (exit {proc.returncode})"
        )
    return {"observations": n_obs, "restart_s": how["t"] - t0, "via": how["via"]}
