"""Node runtime shared by every posegrasp process.

A node owns one Zenoh session, one liveliness token, typed publishers (CDR +
rmw_zenoh attachment) and typed subscribers whose callbacks never die silently:
decode errors and callback exceptions are logged with a reason and counted.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from messages import codec, keys
from messages.attachment import decode_attachment, encode_attachment
from messages.types import Clock
from messages.validate import MessageError
from runtime.zenoh_io import Session, ZenohSettings

__all__ = ["Node", "Publisher", "SimClock", "install_stop_handlers", "setup_logging"]

log = logging.getLogger(__name__)


def setup_logging(name: str, level: str = "INFO") -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s.%(msecs)03d {name} %(levelname)s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )


def install_stop_handlers(stop: threading.Event) -> None:
    """SIGINT/SIGTERM set ``stop`` (the node then shuts down cleanly)."""

    def _handler(signum, _frame):
        log.info("received %s, stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)


class Publisher:
    """Typed publisher: encodes a domain object and attaches seq/stamp/gid."""

    def __init__(self, raw, gid: bytes, msgtype: str, topic_name: str):
        self._raw, self._gid, self.msgtype, self.topic = raw, gid, msgtype, topic_name
        self._seq = 0
        self._lock = threading.Lock()

    def put(self, obj: Any) -> int:
        """Publish ``obj``; returns the sequence number it was sent with."""
        payload = codec.encode(obj)
        with self._lock:
            self._seq += 1
            seq = self._seq
            self._raw.put(payload, encode_attachment(seq, time.time_ns(), self._gid))
        return seq


class SimClock:
    """Latest sim time from the ``clock`` topic; waits are in sim time, not wall time."""

    def __init__(self) -> None:
        self._t: float | None = None
        self._cv = threading.Condition()

    def update(self, t_s: float) -> None:
        with self._cv:
            if self._t is None or t_s >= self._t:
                self._t = t_s
            self._cv.notify_all()

    def now(self) -> float | None:
        return self._t

    def wait_until(self, t_s: float, stop: threading.Event, poll_s: float = 0.05) -> bool:
        """Block until sim time >= t_s (True) or ``stop`` is set (False)."""
        with self._cv:
            while not stop.is_set():
                if self._t is not None and self._t >= t_s:
                    return True
                self._cv.wait(poll_s)
        return False

    def sleep(self, dt_s: float, stop: threading.Event) -> bool:
        """Sleep ``dt_s`` of sim time (waits for the first clock sample)."""
        with self._cv:
            while self._t is None and not stop.is_set():
                self._cv.wait(0.05)
        if self._t is None:
            return False
        return self.wait_until(self._t + dt_s, stop)


class Node:
    """One posegrasp process on the Zenoh network."""

    def __init__(self, name: str, settings: ZenohSettings, stop: threading.Event | None = None):
        self.name = name
        self.settings = settings
        self.domain = settings.domain
        self.stop = stop or threading.Event()
        self.session = Session(settings)
        self.gid = os.urandom(16)
        self.counters: Counter[str] = Counter()
        self._lock = threading.Lock()
        self.session.liveliness_token(keys.liveliness_key(name, self.domain))
        self.clock = SimClock()
        log.info(
            "node %s up: zenoh %s mode=%s connect=%s listen=%s",
            name,
            self.session.zid,
            settings.mode,
            list(settings.connect),
            list(settings.listen),
        )

    # ------------------------------------------------------------ publish
    def publisher(self, topic_name: str, cls: type, drop_when_congested: bool = False) -> Publisher:
        msgtype = codec.msgtype_of(cls)
        key = keys.key_for(topic_name, msgtype, self.domain)
        priority, express = keys.qos_of(topic_name)
        raw = self.session.publisher(
            key, drop_when_congested=drop_when_congested, priority=priority, express=express
        )
        return Publisher(raw, self.gid, msgtype, topic_name)

    # ------------------------------------------------------------ subscribe
    def subscribe(
        self,
        topic_name: str,
        cls: type,
        callback: Callable[..., None],
        camera_id: str | None = None,
        with_attachment: bool = False,
        on_invalid: Callable[[str, Any], None] | None = None,
    ) -> None:
        """Decode every sample of ``topic_name`` as ``cls`` and call ``callback(obj)``.

        Samples without a valid attachment or failing validation are dropped with a
        logged reason and counted under ``rejected/<topic>``; exceptions raised by
        ``callback`` are logged and counted under ``callback_errors/<topic>``.
        With ``with_attachment`` the callback gets ``(obj, Attachment)``. ``on_invalid(reason,
        Attachment | None)`` is told of every rejected sample (a driver acknowledges a malformed
        command with its reason this way).
        """
        key = keys.sub_key_for(topic_name, self.domain)
        expected = codec.msgtype_of(cls)
        expected_part = keys.dds_type_name(expected)

        def _on_sample(key_expr: str, payload: bytes, att: bytes | None) -> None:
            meta = None
            try:
                meta = decode_attachment(att)
                if f"/{expected_part}/" not in key_expr + "/":
                    raise MessageError(f"type in key {key_expr!r} is not {expected}")
                obj = codec.decode(cls, payload, camera_id=camera_id)
            except (MessageError, ValueError) as e:
                self._count_reject(topic_name, str(e))
                if on_invalid is not None:
                    try:
                        on_invalid(str(e), meta)
                    except Exception:
                        self.count(f"callback_errors/{topic_name}")
                        log.exception("on_invalid for %s failed", topic_name)
                return
            self.count(f"received/{topic_name}")
            try:
                if with_attachment:
                    callback(obj, meta)
                else:
                    callback(obj)
            except Exception:
                self.count(f"callback_errors/{topic_name}")
                log.exception("callback for %s failed", topic_name)

        self.session.subscribe(key, _on_sample)

    def _count_reject(self, topic_name: str, reason: str) -> None:
        n = self.count(f"rejected/{topic_name}")
        if n <= 10 or n % 100 == 0:
            log.warning("rejected message on %s (#%d): %s", topic_name, n, reason)

    def count(self, what: str, n: int = 1) -> int:
        with self._lock:
            self.counters[what] += n
            return self.counters[what]

    def follow_clock(self) -> None:
        """Track sim time from the ``clock`` topic in ``self.clock``."""
        self.subscribe("clock", Clock, lambda c: self.clock.update(c.stamp_s))

    def watch_nodes(self, callback: Callable[[str, bool], None]) -> None:
        prefix = keys.liveliness_prefix(self.domain)

        def _cb(key: str, alive: bool) -> None:
            callback(key.rsplit("/", 1)[-1], alive)

        self.session.watch_liveliness(f"{prefix}/*", _cb)

    def close(self) -> None:
        log.info("node %s stopping; counters: %s", self.name, dict(self.counters))
        self.session.close()
