"""A stand-in for the back end's peers (front end, executor, clock) on a second node, for the
back end's integration tests; the back end's ``run`` in a thread."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

import numpy as np

from estimator.backend.config import BackendConfig, BackendNodeConfig, ObsLogConfig
from estimator.backend.node import run
from messages import codec, keys
from messages.attachment import ATTACHMENT_SIZE, decode_attachment
from messages.se3 import make_T, rot_z
from messages.types import Clock, ExecutorStatus, ObjectEstimate, PoseObservation
from runtime.node import Node
from tests.support.observation_stream import OBJ, observation
from tests.support.zenoh_helpers import Collector, free_port, open_nodes, publish_until

PROBE = "probe_obj"  # declares no symmetry; used to wait for routes
T_BO_MOVED = make_T(rot_z(-0.4), (0.45, 0.12, 0.055))


def status(stamp_s: float, state: str, object_id: str = OBJ) -> ExecutorStatus:
    return ExecutorStatus(stamp_s=stamp_s, state=state, attempt=1, object_id=object_id)


@contextlib.contextmanager
def running_backend(cfg: BackendConfig, obs_log_dir: str = "") -> Iterator[tuple[Node, Node, dict]]:
    """(backend node, driver node, result) with the back end's run (fusion ``cfg``, observation
    log in ``obs_log_dir`` or none) in a thread; stops and joins."""
    node_cfg = BackendNodeConfig(advanced=cfg, obs_log=ObsLogConfig(dir=obs_log_dir))
    with open_nodes("backend", "driver", port=free_port()) as (be, drv):
        result: dict = {}

        def target() -> None:
            try:
                result["rc"] = run(node_cfg, be)
            except BaseException as e:  # surfaced by the test, not swallowed by the thread
                result["error"] = e

        t = threading.Thread(target=target, name="backend-run", daemon=True)
        t.start()
        try:
            yield be, drv, result
        finally:
            be.stop.set()
            t.join(timeout=5.0)
            result["alive_after_stop"] = t.is_alive()


class Driver:
    """Front end + executor + clock stand-in on the second node; collects published estimates."""

    def __init__(self, drv: Node):
        self.node = drv
        self.estimates = Collector()
        drv.subscribe("estimator/estimates", ObjectEstimate, self.estimates)
        self.clock = drv.publisher("clock", Clock)
        self.obs = drv.publisher("estimator/observations", PoseObservation)
        self.status = drv.publisher("executor/status", ExecutorStatus)

    def of(self, object_id: str) -> list[ObjectEstimate]:
        return [e for e in self.estimates.snapshot() if e.object_id == object_id]

    def wait_routes(self, rng: np.random.Generator) -> None:
        """Publish probe observations until an estimate of the probe object comes back."""
        ok = publish_until(
            lambda: self.obs.put(observation(rng, 0.0, object_id=PROBE)),
            lambda: len(self.of(PROBE)) > 0,
            period_s=0.1,
        )
        assert ok, "back end did not answer within the propagation timeout"

    def query(self, object_id: str = "*") -> list[ObjectEstimate]:
        return query(self.node, object_id)


def query(node: Node, object_id: str = "*") -> list[ObjectEstimate]:
    """The back end's answer to a query for one object or all ("*")."""
    out = []
    for key, payload, att in node.session.get(keys.estimate_query_key(object_id)):
        assert key.startswith(keys.estimate_query_key("*")[:-1])
        assert att is not None and len(att) == ATTACHMENT_SIZE
        decode_attachment(att)
        out.append(codec.decode(ObjectEstimate, payload))
    return out
