"""Back-end node: fuses PoseObservation messages, publishes ObjectEstimate after every update.

Thin: decode -> FusionCore -> encode/publish. Also answers late joiners through a
queryable and stops fusing an object while the executor reports moving it (then a new epoch).

Crash safety (``estimator.backend.obs_log``): with a log directory every input that changes the
fusion state is appended and fsynced *before* the core sees it, and the estimate that
includes it is published after; on start the node replays the log through a fresh core,
republishes every estimate, and only then listens. The symmetry of each object is the
declaration its observations carry (the newest wins; a change is logged once per object).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import time
from collections import deque

import numpy as np

from estimator.backend.config import BackendConfig, BackendNodeConfig, ObsLogConfig
from estimator.backend.core import AddResult, Estimate, FusionCore
from estimator.backend.obs_log import LoggedCore, ObsLogError, open_log
from messages import codec, keys
from messages.attachment import encode_attachment
from messages.types import ExecutorStatus, ObjectEstimate, PoseHypothesis, PoseObservation, Symmetry
from runtime.node import Node

__all__ = ["run", "to_message", "same_symmetry"]

log = logging.getLogger(__name__)


def to_message(e: Estimate) -> ObjectEstimate:
    """The wire form of ``e`` (with the symmetry its observations declared)."""
    return ObjectEstimate(
        stamp_s=e.stamp_s,
        object_id=e.object_id,
        T_bo=e.T_bo,
        cov_bo=e.cov_bo,
        status_reason=e.reason,
        epoch=e.epoch,
        observations_fused=e.fused,
        observations_rejected=e.rejected,
        symmetry=e.symmetry,
        cov_calib=e.cov_calib,
        probability=e.probability,
        hypotheses=tuple(PoseHypothesis(T, p) for T, p in e.hypotheses),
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
        self.last_seen_s: dict[str, float] = {}  # object id -> stamp of its newest observation
        self._lost: set[str] = set()

    def message(self, e: Estimate) -> ObjectEstimate:
        return to_message(e)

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
            self.last_seen_s[obs.object_id] = max(
                obs.stamp_s, self.last_seen_s.get(obs.object_id, obs.stamp_s)
            )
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
        if r.switched:
            e = r.estimate
            log.info(
                "%s: switched to a near-symmetric hypothesis (epoch %d, p = %.3f; %d others live)",
                obs.object_id,
                e.epoch,
                e.probability,
                len(e.hypotheses),
            )
        elif r.new_epoch:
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

    def republished(self, now_s: float | None) -> list[ObjectEstimate]:
        """Every estimate, one no frame has observed for ``lost_after_s`` (and not being moved)
        marked ``status_reason = "lost: ..."`` (logged once per loss)."""
        out = []
        for e in self.estimates():
            seen = self.last_seen_s.get(e.object_id, e.stamp_s)
            moving = self.core.moving.get(e.object_id, False)
            gone = self.cfg.lost_after_s > 0 and now_s is not None and not moving
            gone = gone and now_s - seen > self.cfg.lost_after_s
            if gone:
                e = dataclasses.replace(e, status_reason=f"lost: no observation for {now_s - seen:.1f} s")
                if e.object_id not in self._lost:
                    self._lost.add(e.object_id)
                    self.node.count("objects_lost")
                    log.warning("%s: %s (last at %.2f s)", e.object_id, e.status_reason, seen)
            elif e.object_id in self._lost:
                self._lost.discard(e.object_id)
                log.info("%s: observed again (at %.2f s)", e.object_id, seen)
            out.append(e)
        return out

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


def run(node_cfg: BackendNodeConfig, node: Node) -> int:
    """Run the back end until ``node.stop``; 2 if the observation log cannot be used."""
    cfg, obs_log = node_cfg.advanced, node_cfg.obs_log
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
            for e in be.republished(node.clock.now()):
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
