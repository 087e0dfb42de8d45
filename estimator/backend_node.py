"""Back-end node: fuses PoseObservation messages, publishes ObjectEstimate after every update.

Thin: decode -> FusionCore -> encode/publish. Also answers late joiners through a
queryable and stops fusing an object while the executor reports moving it (then a new epoch).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import numpy as np

from deploy.node import Node
from estimator.backend_config import BackendConfig
from estimator.backend_core import Estimate, FusionCore, ObservationInput
from messages import codec, keys
from messages.attachment import encode_attachment
from messages.objects import load_object_model
from messages.types import ExecutorStatus, ObjectEstimate, PoseObservation

__all__ = ["run", "to_message"]

log = logging.getLogger(__name__)


def to_message(e: Estimate) -> ObjectEstimate:
    return ObjectEstimate(
        stamp_s=e.stamp_s,
        object_id=e.object_id,
        T_bo=e.T_bo,
        cov_bo=e.cov_bo,
        status_reason=e.reason,
        epoch=e.epoch,
        observations_fused=e.fused,
        observations_rejected=e.rejected,
    )


class _Backend:
    def __init__(self, cfg: BackendConfig, node: Node):
        self.cfg, self.node = cfg, node
        self.lock = threading.Lock()
        self.symmetries: dict = {}
        self.core = FusionCore(cfg, self.symmetries)
        self.pub = node.publisher("estimator/estimates", ObjectEstimate)
        self._moving: dict[str, bool] = {}
        # wall time of the last fusion updates (gate + iSAM2 + marginal), for the exit report
        self.update_s: deque[float] = deque(maxlen=10_000)
        self._q_seq = 0

    def _symmetries_of(self, object_id: str) -> None:
        if object_id not in self.symmetries:
            try:
                self.symmetries[object_id] = load_object_model(object_id).symmetries
            except ValueError as e:
                log.warning("no model for %s (%s): fusing without symmetry", object_id, e)
                self.symmetries[object_id] = ()

    def on_observation(self, obs: PoseObservation) -> None:
        with self.lock:
            self._symmetries_of(obs.object_id)
            t0 = time.perf_counter()
            r = self.core.add_observation(
                ObservationInput(
                    object_id=obs.object_id,
                    stamp_s=obs.stamp_s,
                    T_bc=obs.T_bc,
                    cov_bc=obs.cov_bc,
                    T_co=obs.T_co,
                    cov_co=obs.cov_co,
                )
            )
            self.update_s.append(time.perf_counter() - t0)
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
        if r.estimate is not None:
            self.pub.put(to_message(r.estimate))

    def on_status(self, st: ExecutorStatus) -> None:
        if not st.object_id:
            return
        moving = st.state in self.cfg.moving_states
        with self.lock:
            was = self._moving.get(st.object_id, False)
            self._moving[st.object_id] = moving
            if moving != was:
                self.core.set_moving(st.object_id, moving, st.stamp_s)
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

    def estimates(self) -> list[Estimate]:
        with self.lock:
            return [self.core.estimate(o) for o in self.core.objects()]

    def answer_query(self, selector: str) -> list[tuple[str, bytes, bytes]]:
        want = selector.rsplit("/", 1)[-1]
        out = []
        for e in self.estimates():
            if want in ("*", "**", e.object_id):
                with self.lock:
                    self._q_seq += 1
                    seq = self._q_seq
                att = encode_attachment(seq, time.time_ns(), self.node.gid)
                out.append(
                    (keys.estimate_query_key(e.object_id, self.node.domain), codec.encode(to_message(e)), att)
                )
        return out


def run(cfg: BackendConfig, node: Node) -> int:
    log.info("back end config: %s", cfg)
    be = _Backend(cfg, node)
    node.follow_clock()
    node.subscribe("estimator/observations", PoseObservation, be.on_observation)
    node.subscribe("executor/status", ExecutorStatus, be.on_status)
    node.session.queryable(keys.estimate_query_key("*", node.domain), be.answer_query)
    while not node.stop.is_set():
        if cfg.republish_period_s <= 0:
            node.stop.wait(0.5)
            continue
        if not node.clock.sleep(cfg.republish_period_s, node.stop):
            break
        for e in be.estimates():
            be.pub.put(to_message(e))
    if be.update_s:
        u = 1e6 * np.asarray(be.update_s)
        log.info(
            "fusion updates: %d, time per update (gate + iSAM2 + marginal) median %.0f us, p90 %.0f us",
            len(u),
            np.median(u),
            np.percentile(u, 90),
        )
    return 0
