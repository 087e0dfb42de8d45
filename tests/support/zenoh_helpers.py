"""Shared helpers for in-process integration tests over loopback Zenoh.

Every session is on ``tcp/127.0.0.1`` with multicast scouting off (``ZenohSettings`` does
that); ports are picked free by the OS. The first node of :func:`open_nodes` listens on
``tcp/127.0.0.1:<P>`` and connects to nothing; the others connect to it and listen on
``tcp/127.0.0.1:0``. Everything opened here is closed again, also when the test fails.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Callable, Iterator

from runtime.node import Node
from runtime.zenoh_io import Session, ZenohSettings

__all__ = [
    "free_port",
    "listener_settings",
    "connector_settings",
    "open_nodes",
    "open_raw_session",
    "wait_for",
    "publish_until",
    "Collector",
]


#: Upper bound (wall s) for declarations to propagate between two fresh sessions.
PROPAGATION_TIMEOUT_S = 5.0


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def listener_settings(port: int, domain: int = 0) -> ZenohSettings:
    """Peer that listens on tcp/127.0.0.1:<port> and connects to nobody."""
    return ZenohSettings.loopback_listener(port, domain)


def connector_settings(port: int, domain: int = 0) -> ZenohSettings:
    """Peer that connects to tcp/127.0.0.1:<port> and listens on an OS-chosen loopback port."""
    return ZenohSettings.loopback_peer(port, domain)


@contextlib.contextmanager
def open_nodes(*names: str, port: int | None = None, domain: int = 0) -> Iterator[list[Node]]:
    """Open Nodes ``names`` (first listens on ``port``, the rest connect to it); close all after.

    Nodes are closed in reverse order even if opening a later one or the test body fails.
    """
    port = free_port() if port is None else port
    nodes: list[Node] = []
    try:
        for i, name in enumerate(names):
            s = listener_settings(port, domain) if i == 0 else connector_settings(port, domain)
            nodes.append(Node(name, s))
        yield nodes
    finally:
        for n in reversed(nodes):
            n.stop.set()
            with contextlib.suppress(Exception):
                n.close()


@contextlib.contextmanager
def open_raw_session(settings: ZenohSettings) -> Iterator[Session]:
    """A raw ``runtime.zenoh_io.Session`` (bytes in, bytes out), always closed."""
    s = Session(settings)
    try:
        yield s
    finally:
        with contextlib.suppress(Exception):
            s.close()


def wait_for(
    pred: Callable[[], bool], timeout_s: float = PROPAGATION_TIMEOUT_S, poll_s: float = 0.01
) -> bool:
    """Poll ``pred`` until it is true (True) or ``timeout_s`` wall seconds pass (False)."""
    deadline = time.monotonic() + timeout_s
    while True:
        if pred():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)


def publish_until(
    put: Callable[[], object],
    pred: Callable[[], bool],
    timeout_s: float = PROPAGATION_TIMEOUT_S,
    period_s: float = 0.05,
) -> bool:
    """Call ``put()`` every ``period_s`` until ``pred()`` holds: waits for routes to propagate.

    Use this for a first "probe" message so that the real test messages are only sent once
    the subscriber is known to receive them.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        put()
        if wait_for(pred, timeout_s=period_s, poll_s=0.005):
            return True
    return pred()


class Collector:
    """Thread-safe list of received objects with a blocking ``wait_count``."""

    def __init__(self) -> None:
        self.items: list = []
        self._cv = threading.Condition()

    def __call__(self, obj) -> None:
        with self._cv:
            self.items.append(obj)
            self._cv.notify_all()

    def __len__(self) -> int:
        with self._cv:
            return len(self.items)

    def snapshot(self) -> list:
        with self._cv:
            return list(self.items)

    def wait_count(self, n: int, timeout_s: float = PROPAGATION_TIMEOUT_S) -> bool:
        """Block until at least ``n`` items arrived (True) or ``timeout_s`` passes (False)."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while len(self.items) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
            return True
