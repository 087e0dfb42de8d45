"""The one module that imports zenoh: sessions, publishers, subscribers, liveliness, queries."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

__all__ = ["ZenohSettings", "RawPublisher", "Session", "LEASE_MS"]

log = logging.getLogger(__name__)

#: Link lease (ms): a dead node's liveliness token vanishes after about this long.
LEASE_MS = 1000


@dataclass(frozen=True)
class ZenohSettings:
    """How a node joins the Zenoh network.

    Default: peer mode, multicast scouting off, loopback endpoints only — an
    embedded default that needs no router.
    """

    mode: str = "peer"  # peer | client | router
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    config_file: str = ""  # a zenoh JSON5 config; CLI endpoints still override it
    domain: int = 0

    @classmethod
    def loopback_listener(cls, port: int, domain: int = 0) -> ZenohSettings:
        """Peer listening on tcp/127.0.0.1:<port>, connecting to nobody."""
        return cls(connect=(), listen=(f"tcp/127.0.0.1:{port}",), domain=domain)

    @classmethod
    def loopback_peer(cls, port: int, domain: int = 0) -> ZenohSettings:
        """Peer connecting to tcp/127.0.0.1:<port>, listening on an OS-chosen loopback port."""
        return cls(connect=(f"tcp/127.0.0.1:{port}",), listen=("tcp/127.0.0.1:0",), domain=domain)


def _config(s: ZenohSettings) -> zenoh.Config:
    if s.mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode must be peer, client or router, got {s.mode!r}")
    cfg = zenoh.Config.from_file(s.config_file) if s.config_file else zenoh.Config()
    cfg.insert_json5("mode", json.dumps(s.mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("connect/endpoints", json.dumps(list(s.connect)))
    cfg.insert_json5("listen/endpoints", json.dumps(list(s.listen)))
    cfg.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    cfg.insert_json5("transport/link/tx/keep_alive", "4")
    return cfg


class RawPublisher:
    def __init__(self, pub):
        self._pub = pub

    def put(self, payload: bytes, attachment: bytes) -> None:
        self._pub.put(payload, attachment=attachment)

    def close(self) -> None:
        self._pub.undeclare()


class Session:
    """A thin handle over ``zenoh.Session`` in bytes; everything typed lives in runtime.node."""

    def __init__(self, settings: ZenohSettings):
        self.settings = settings
        self._s = zenoh.open(_config(settings))
        self._decls: list = []

    @property
    def zid(self) -> str:
        return str(self._s.info.zid())

    def publisher(
        self,
        key: str,
        reliable: bool = True,
        drop_when_congested: bool = False,
        priority: str = "data",
        express: bool = False,
    ) -> RawPublisher:
        """``priority``: one of messages.keys.PRIORITIES; ``express``: send without batching."""
        cc = zenoh.CongestionControl.DROP if drop_when_congested else zenoh.CongestionControl.BLOCK
        rel = zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT
        prio = getattr(zenoh.Priority, priority.upper())
        pub = self._s.declare_publisher(
            key, congestion_control=cc, reliability=rel, priority=prio, express=express
        )
        return RawPublisher(pub)

    def subscribe(self, key: str, callback: Callable[[str, bytes, bytes | None], None]) -> None:
        """callback(key, payload, attachment|None) runs on a zenoh thread."""

        def _cb(sample) -> None:
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            callback(str(sample.key_expr), sample.payload.to_bytes(), att)

        self._decls.append(self._s.declare_subscriber(key, _cb))

    def liveliness_token(self, key: str) -> None:
        self._decls.append(self._s.liveliness().declare_token(key))

    def watch_liveliness(self, key: str, callback: Callable[[str, bool], None]) -> None:
        """callback(key, alive) for tokens matching key (history included)."""

        def _cb(sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._decls.append(self._s.liveliness().declare_subscriber(key, _cb, history=True))

    def queryable(self, key: str, handler: Callable[[str], list[tuple[str, bytes, bytes]]]) -> None:
        """handler(selector_key) -> [(reply_key, payload, attachment)]."""

        def _cb(query) -> None:
            try:
                for k, payload, att in handler(str(query.key_expr)):
                    query.reply(k, payload, attachment=att)
            except Exception:  # a queryable must never die silently
                log.exception("queryable %s failed", key)

        self._decls.append(self._s.declare_queryable(key, _cb))

    def get(self, selector: str, timeout_s: float = 2.0) -> list[tuple[str, bytes, bytes | None]]:
        out = []
        for reply in self._s.get(selector, timeout=timeout_s):
            if reply.ok is not None:
                s = reply.ok
                att = s.attachment.to_bytes() if s.attachment is not None else None
                out.append((str(s.key_expr), s.payload.to_bytes(), att))
        return out

    def close(self) -> None:
        for d in reversed(self._decls):
            try:
                d.undeclare()
            except Exception:  # already gone at shutdown
                pass
        self._decls.clear()
        self._s.close()
