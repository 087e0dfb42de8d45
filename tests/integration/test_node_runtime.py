"""runtime.node over loopback Zenoh: typed pub/sub, rmw_zenoh keys and attachments, rejection and
callback-error counting, liveliness, and SimClock waits driven by published Clock messages.

Every session: tcp/127.0.0.1 on a free port, multicast scouting off, closed on failure.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from messages import codec, keys
from messages.attachment import ATTACHMENT_SIZE, decode_attachment, encode_attachment
from messages.se3 import make_T, rot_z
from messages.types import Clock, ObjectEstimate
from runtime.node import Node, SimClock
from tests.support.zenoh_helpers import (
    Collector,
    connector_settings,
    free_port,
    open_nodes,
    open_raw_session,
    publish_until,
    wait_for,
)

pytestmark = pytest.mark.integration

TOPIC = "estimator/estimates"
T_BO = make_T(rot_z(0.3), (0.5, 0.0, 0.055))
COV_BO = np.diag([1e-4, 2e-4, 3e-4, 1e-6, 2e-6, 4e-6])  # GTSAM order: rad^2, m^2


def estimate(stamp_s: float, fused: int = 1, object_id: str = "box_a") -> ObjectEstimate:
    return ObjectEstimate(
        stamp_s=stamp_s,
        object_id=object_id,
        T_bo=T_BO,
        cov_bo=COV_BO,
        epoch=0,
        observations_fused=fused,
    )


def estimate_key() -> str:
    return keys.key_for(TOPIC, codec.msgtype_of(ObjectEstimate))


def wait_counter(node: Node, name: str, value: int, timeout_s: float = 5.0) -> bool:
    return wait_for(lambda: node.counters[name] >= value, timeout_s)


# ---------------------------------------------------------------- typed pub/sub
def test_typed_round_trip_with_rmw_zenoh_key_and_attachment():
    with open_nodes("alpha", "beta") as (a, b):
        got = Collector()
        raw = []  # what a plain zenoh subscriber on <domain>/<topic>/** sees
        b.subscribe(TOPIC, ObjectEstimate, got)
        b.session.subscribe(keys.sub_key_for(TOPIC), lambda k, p, att: raw.append((k, p, att)))
        pub = a.publisher(TOPIC, ObjectEstimate)
        assert publish_until(lambda: pub.put(estimate(0.0, fused=0)), lambda: len(got) > 0)
        n0 = len(got)
        seqs = [pub.put(estimate(1.0 + i, fused=i + 1)) for i in range(5)]
        assert got.wait_count(n0 + 5)
        assert wait_for(lambda: len(raw) >= n0 + 5)
        msgs = got.snapshot()[n0:]
        assert [m.observations_fused for m in msgs] == [1, 2, 3, 4, 5]  # reliable, in order
        m = msgs[-1]
        assert isinstance(m, ObjectEstimate) and m.object_id == "box_a" and m.stamp_s == 5.0
        np.testing.assert_allclose(m.T_bo, T_BO, atol=1e-12)
        np.testing.assert_allclose(m.cov_bo, COV_BO, rtol=1e-9, atol=1e-15)
        # The sample's key is the rmw_zenoh key; the attachment is rmw_zenoh's 33 bytes.
        key, payload, att = raw[-1]
        assert key == estimate_key()
        assert key.startswith("0/estimator/estimates/posegrasp_msgs::msg::dds_::ObjectEstimate_/")
        assert key.rsplit("/", 1)[-1].startswith("RIHS01_")
        assert len(att) == ATTACHMENT_SIZE
        a_att = decode_attachment(att)
        assert a_att.gid == a.gid and a_att.seq == seqs[-1]
        assert abs(a_att.stamp_ns - time.time_ns()) < 60e9
        assert [decode_attachment(r[2]).seq for r in raw[-5:]] == seqs
        assert seqs == list(range(seqs[0], seqs[0] + 5))
        assert b.counters[f"received/{TOPIC}"] == len(got)
        assert b.counters[f"rejected/{TOPIC}"] == 0


def test_garbage_and_missing_attachment_are_rejected_and_counted():
    port = free_port()
    with open_nodes("alpha", port=port) as (a,), open_raw_session(connector_settings(port)) as s:
        got = Collector()
        a.subscribe(TOPIC, ObjectEstimate, got)
        pub = s.publisher(estimate_key())
        gid = bytes(range(16))
        seq = iter(range(1, 10_000))

        def put(payload: bytes, attachment: bytes | None = b"valid") -> None:
            pub.put(
                payload,
                encode_attachment(next(seq), time.time_ns(), gid) if attachment == b"valid" else attachment,
            )

        good = codec.encode(estimate(1.0))
        assert publish_until(lambda: put(good), lambda: len(got) > 0)
        n0, rejected = len(got), f"rejected/{TOPIC}"
        put(b"\x00\x01\x00\x00garbage that is not CDR")
        assert wait_counter(a, rejected, 1)
        put(good[: len(good) // 2])  # truncated CDR
        assert wait_counter(a, rejected, 2)
        put(good, attachment=None)  # rmw_zenoh drops these; so do we
        assert wait_counter(a, rejected, 3)
        put(good, attachment=b"\x01" * 12)  # wrong attachment size
        assert wait_counter(a, rejected, 4)
        bad_cov = ObjectEstimate(
            stamp_s=2.0,
            object_id="box_a",
            T_bo=T_BO,
            cov_bo=np.diag([1e-4, 1e-4, 1e-4, 1e-6, 1e-6, -1e-6]),
        )
        put(codec.encode(bad_cov))  # valid CDR, fails validation (not positive definite)
        assert wait_counter(a, rejected, 5)
        # The node keeps working: the next valid message arrives.
        put(codec.encode(estimate(3.0, fused=7)))
        assert got.wait_count(n0 + 1)
        assert got.snapshot()[-1].observations_fused == 7
        assert a.counters[rejected] == 5 and len(got) == n0 + 1
        assert a.counters[f"callback_errors/{TOPIC}"] == 0


def test_sample_of_another_type_on_the_topic_is_rejected():
    port = free_port()
    with open_nodes("alpha", port=port) as (a,), open_raw_session(connector_settings(port)) as s:
        got = Collector()
        a.subscribe(TOPIC, ObjectEstimate, got)
        good = s.publisher(estimate_key())
        wrong = s.publisher(keys.key_for(TOPIC, codec.msgtype_of(Clock)))
        att = encode_attachment(1, 0, bytes(16))
        assert publish_until(lambda: good.put(codec.encode(estimate(1.0)), att), lambda: len(got) > 0)
        n0 = len(got)
        wrong.put(codec.encode(Clock(stamp_s=1.0)), att)
        assert wait_counter(a, f"rejected/{TOPIC}", 1)
        good.put(codec.encode(estimate(2.0)), att)
        assert got.wait_count(n0 + 1)


def test_callback_exception_is_counted_and_later_samples_still_arrive():
    with open_nodes("alpha", "beta") as (a, b):
        seen = Collector()
        probe = Collector()

        def callback(m: ObjectEstimate) -> None:
            if m.observations_fused == 0:
                probe(m)
                return
            seen(m)
            if m.observations_fused == 2:
                raise RuntimeError("boom in user callback")

        b.subscribe(TOPIC, ObjectEstimate, callback)
        pub = a.publisher(TOPIC, ObjectEstimate)
        assert publish_until(lambda: pub.put(estimate(0.0, fused=0)), lambda: len(probe) > 0)
        for i in (1, 2, 3, 4):
            pub.put(estimate(float(i), fused=i))
        assert seen.wait_count(4)
        assert [m.observations_fused for m in seen.snapshot()] == [1, 2, 3, 4]
        assert wait_counter(b, f"callback_errors/{TOPIC}", 1)
        assert b.counters[f"callback_errors/{TOPIC}"] == 1
        assert b.counters[f"rejected/{TOPIC}"] == 0


# ---------------------------------------------------------------- liveliness
def test_watch_nodes_sees_a_node_appear_and_disappear():
    port = free_port()
    with open_nodes("watcher", port=port) as (w,):
        events: list[tuple[str, bool]] = []
        lock = threading.Lock()

        def on_node(name: str, alive: bool) -> None:
            with lock:
                events.append((name, alive))

        w.watch_nodes(on_node)
        assert wait_for(lambda: ("watcher", True) in events)  # history includes itself
        other = Node("visitor", connector_settings(port))
        try:
            assert wait_for(lambda: ("visitor", True) in events)
            assert ("visitor", False) not in events
        finally:
            other.close()
        t0 = time.monotonic()
        assert wait_for(lambda: ("visitor", False) in events, timeout_s=4.0)
        assert time.monotonic() - t0 < 4.0
        assert ("watcher", False) not in events


# ---------------------------------------------------------------- sim clock
def test_sim_clock_waits_follow_published_clock_messages():
    with open_nodes("sim", "waiter") as (sim, waiter):
        waiter.follow_clock()
        pub = sim.publisher("clock", Clock)
        assert publish_until(lambda: pub.put(Clock(0.0)), lambda: waiter.clock.now() is not None)
        assert waiter.clock.now() == 0.0
        results: dict[str, bool] = {}
        t_woke: dict[str, float] = {}

        def wait_until() -> None:
            results["until"] = waiter.clock.wait_until(2.0, waiter.stop)
            t_woke["until"] = waiter.clock.now()

        def sleep() -> None:
            results["sleep"] = waiter.clock.sleep(1.0, waiter.stop)  # from t = 0.0 -> 1.0
            t_woke["sleep"] = waiter.clock.now()

        threads = [threading.Thread(target=f, daemon=True) for f in (wait_until, sleep)]
        for t in threads:
            t.start()
        time.sleep(0.2)  # wall time passes; sim time does not: nobody wakes
        assert results == {}
        for k in range(1, 31):  # 0.1 s steps of sim time
            pub.put(Clock(0.1 * k))
            time.sleep(0.005)
        for t in threads:
            t.join(timeout=5.0)
            assert not t.is_alive()
        assert results == {"until": True, "sleep": True}
        assert t_woke["sleep"] >= 1.0 - 1e-9 and t_woke["until"] >= 2.0 - 1e-9
        assert waiter.clock.now() == pytest.approx(3.0)
        assert waiter.counters["received/clock"] >= 31


def test_sim_clock_wait_is_released_by_stop():
    clock = SimClock()
    stop = threading.Event()
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("r", clock.sleep(1.0, stop)), daemon=True)
    t.start()
    time.sleep(0.1)
    assert "r" not in out  # no clock sample yet: still waiting
    stop.set()
    t.join(timeout=2.0)
    assert out == {"r": False}
    clock.update(5.0)
    assert clock.wait_until(4.0, threading.Event()) is True
    stop2 = threading.Event()
    stop2.set()
    assert clock.wait_until(6.0, stop2) is False


def test_sim_clock_never_goes_backwards():
    clock = SimClock()
    assert clock.now() is None
    clock.update(2.0)
    clock.update(1.0)  # a late, reordered sample
    assert clock.now() == 2.0
    clock.update(2.5)
    assert clock.now() == 2.5
