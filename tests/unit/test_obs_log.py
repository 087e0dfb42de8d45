"""The back end's write-ahead observation log (estimator/backend/obs_log.py): format, damage, replay.

Logs are written by the real writer into pytest's tmp_path; replay goes through a real
FusionCore (real GTSAM). Scene as in tests/unit/test_backend_core.py: a box seen by one
camera, noise from seeded numpy Generators.
"""

from __future__ import annotations

import logging
import os
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.backend.config import BackendConfig
from estimator.backend.core import FusionCore
from estimator.backend.obs_log import (
    MAGIC,
    MAX_PAYLOAD_BYTES,
    VERSION,
    LoggedCore,
    ObsLogConfig,
    ObsLogError,
    RecordType,
    decode_new_epoch,
    decode_observation,
    decode_set_moving,
    encode_new_epoch,
    encode_record,
    encode_set_moving,
    observation_input,
    open_log,
    read_log,
    scan,
)
from messages import codec
from messages.se3 import make_T, rot_z
from messages.types import PoseObservation
from tests.support.observation_stream import OBJ, observation

OTHER = "duck"
T_BO_MOVED = make_T(rot_z(0.9), (0.56, 0.05, 0.055))
T_BO_OTHER = make_T(rot_z(-0.5), (0.4, -0.1, 0.03))


def log_cfg(tmp_path, fsync: bool = True) -> ObsLogConfig:
    return ObsLogConfig(dir=str(tmp_path / "log"), fsync=fsync)


def write_observations(cfg: ObsLogConfig, n: int, seed: int = 0) -> list[PoseObservation]:
    """A fresh log holding a SESSION record and ``n`` observation records; returns them."""
    rng = np.random.default_rng(seed)
    writer, _ = open_log(cfg)
    sent = [observation(rng, 0.1 * (k + 1)) for k in range(n)]
    for o in sent:
        writer.append(RecordType.OBSERVATION, codec.encode(o))
    writer.close()
    return sent


def as_fused(o: PoseObservation):
    """The core's input for ``o`` exactly as the logged core feeds it (decoded from its CDR)."""
    return observation_input(decode_observation(codec.encode(o)))


def estimates(core: FusionCore) -> dict:
    return {o: core.estimate(o) for o in core.objects()}


def assert_same_estimates(a: dict, b: dict, atol: float = 1e-9) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        ea, eb = a[k], b[k]
        assert (ea.epoch, ea.fused, ea.rejected, ea.stamp_s) == (eb.epoch, eb.fused, eb.rejected, eb.stamp_s)
        np.testing.assert_allclose(ea.T_bo, eb.T_bo, atol=atol, rtol=0)
        assert (ea.cov_bo is None) == (eb.cov_bo is None)
        if ea.cov_bo is not None:
            np.testing.assert_allclose(ea.cov_bo, eb.cov_bo, atol=1e-15, rtol=1e-9)


# ------------------------------------------------------------------ format
def test_round_trip_of_every_record_type(tmp_path):
    cfg = log_cfg(tmp_path)
    o = observation(np.random.default_rng(1), 0.5)
    writer, rec = open_log(cfg, note="first")
    assert rec.records == [] and rec.damage == ""
    writer.append(RecordType.OBSERVATION, codec.encode(o))
    writer.append(RecordType.SET_MOVING, encode_set_moving(OBJ, True, 1.25))
    writer.append(RecordType.START_NEW_EPOCH, encode_new_epoch("box_b", 2.5))
    writer.close()
    data = cfg.path.read_bytes()
    assert data[:8] == MAGIC and struct.unpack_from("<I", data, 8)[0] == VERSION
    s = read_log(cfg.path)
    assert s.damage == "" and s.valid_end == s.file_size == len(data)
    types = [r.type for r in s.records]
    assert types == [
        RecordType.SESSION,
        RecordType.OBSERVATION,
        RecordType.SET_MOVING,
        RecordType.START_NEW_EPOCH,
    ]
    assert s.records[0].payload[8:] == b"first"
    back = decode_observation(s.records[1].payload)
    assert s.records[1].payload == codec.encode(o)
    np.testing.assert_allclose(back.T_co, o.T_co, atol=1e-12)
    assert back.symmetry.kind == "discrete" and len(back.symmetry.transforms) == 3
    assert decode_set_moving(s.records[2].payload) == (OBJ, True, 1.25)
    assert decode_new_epoch(s.records[3].payload) == ("box_b", 2.5)
    # Framing: length u32 | type u8 | payload | crc32 over everything before it.
    r = s.records[2]
    length, rtype = struct.unpack_from("<IB", data, r.offset)
    assert (length, rtype) == (len(r.payload), RecordType.SET_MOVING)
    (crc,) = struct.unpack_from("<I", data, r.end - 4)
    assert crc == zlib.crc32(data[r.offset : r.end - 4])
    # Reopening appends after what is there.
    writer, rec = open_log(cfg, note="second")
    writer.close()
    assert [r.type for r in rec.records] == types
    assert len(read_log(cfg.path).records) == 5


def test_payload_over_the_limit_is_refused():
    with pytest.raises(ValueError, match="payload"):
        encode_record(RecordType.OBSERVATION, bytes(MAX_PAYLOAD_BYTES + 1))


def test_empty_and_short_header_files_start_a_fresh_log(tmp_path):
    cfg = log_cfg(tmp_path)
    cfg.path.parent.mkdir()
    header = MAGIC + struct.pack("<I", VERSION)
    for content in (b"", header[:5]):
        cfg.path.write_bytes(content)
        writer, rec = open_log(cfg)
        writer.close()
        assert rec.records == [] and rec.dropped_bytes == len(content)
        s = read_log(cfg.path)
        assert s.damage == "" and [r.type for r in s.records] == [RecordType.SESSION]


@pytest.mark.parametrize(
    "content, match",
    [
        (b"NOTALOG!" + struct.pack("<I", VERSION) + b"more", "magic"),
        (MAGIC + struct.pack("<I", VERSION + 1), "version 2 is not supported"),
        (b"PGX", "not an observation log"),
    ],
)
def test_wrong_magic_or_version_is_a_clear_error_and_leaves_the_file(tmp_path, content, match):
    cfg = log_cfg(tmp_path)
    cfg.path.parent.mkdir()
    cfg.path.write_bytes(content)
    with pytest.raises(ObsLogError, match=match):
        open_log(cfg)
    assert cfg.path.read_bytes() == content
    assert os.listdir(cfg.path.parent) == [cfg.path.name]


# ------------------------------------------------------------------ damage
def test_torn_last_record_at_every_byte_offset_keeps_the_valid_prefix(tmp_path):
    cfg = log_cfg(tmp_path, fsync=False)
    sent = write_observations(cfg, 4)
    data = cfg.path.read_bytes()
    last = read_log(cfg.path).records[-1]
    for cut in range(last.offset, last.end):
        s = scan(data[:cut])
        assert len(s.records) == 4, cut  # the session record and the first 3 observations
        assert s.valid_end == last.offset
        assert s.damage == ("torn_tail" if cut > last.offset else ""), cut
    # The repair truncates the torn bytes; replay then gives what 3 observations give live.
    live = FusionCore(BackendConfig())
    for o in sent[:3]:
        live.add_observation(as_fused(o))
    for cut in (last.offset + 1, last.offset + 4, last.offset + 5, last.end - 4, last.end - 1):
        cfg.path.write_bytes(data[:cut])
        writer, rec = open_log(cfg)
        writer.close()
        assert rec.damage == "torn_tail" and rec.dropped_bytes == cut - last.offset
        assert "at byte" in rec.reason and rec.damaged_copy is None
        s = read_log(cfg.path)
        assert s.damage == "" and len(s.records) == 5  # + the new session record
        replayed = LoggedCore(FusionCore(BackendConfig()))
        assert replayed.replay(rec.records).observations == 3
        assert_same_estimates(estimates(replayed.core), estimates(live))


@pytest.mark.parametrize("where", ["crc", "payload", "type"])
def test_bad_crc_of_the_last_record_is_a_torn_tail(tmp_path, where, caplog):
    cfg = log_cfg(tmp_path, fsync=False)
    write_observations(cfg, 3)
    data = bytearray(cfg.path.read_bytes())
    last = read_log(cfg.path).records[-1]
    pos = {"crc": last.end - 2, "payload": last.offset + 40, "type": last.offset + 4}[where]
    data[pos] ^= 0x5A
    cfg.path.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="estimator.backend.obs_log"):
        writer, rec = open_log(cfg)
        writer.close()
    assert rec.damage == "torn_tail" and len(rec.records) == 3
    assert "torn last record" in caplog.text
    now = read_log(cfg.path)  # the bad record is gone, the new session record took its place
    assert now.damage == "" and now.records[-1].offset == last.offset
    assert now.records[-1].type == RecordType.SESSION


@pytest.mark.parametrize("where", ["payload", "length_huge", "length_past_eof", "length_short"])
def test_corruption_in_the_middle_stops_there_reports_and_keeps_the_damaged_file(tmp_path, where, caplog):
    cfg = log_cfg(tmp_path, fsync=False)
    sent = write_observations(cfg, 6)
    original = cfg.path.read_bytes()
    data = bytearray(original)
    bad = read_log(cfg.path).records[3]  # the 3rd observation; 3 more records follow it
    if where == "payload":
        data[bad.offset + 100] ^= 0xFF
    else:
        length = {"length_huge": 0x7FFFFFFF, "length_past_eof": len(data), "length_short": 17}[where]
        struct.pack_into("<I", data, bad.offset, length)
    cfg.path.write_bytes(bytes(data))
    s = scan(bytes(data))
    assert s.damage == "corrupt" and len(s.records) == 3 and s.valid_end == bad.offset
    assert s.valid_records_after == 3  # found by resynchronising, reported, not replayed
    with caplog.at_level(logging.ERROR, logger="estimator.backend.obs_log"):
        writer, rec = open_log(cfg)
        writer.close()
    assert (
        "CORRUPT" in caplog.text and "NOT replayed" in caplog.text and "3 records with valid" in caplog.text
    )
    assert rec.damage == "corrupt" and rec.valid_records_after == 3
    assert rec.dropped_bytes == len(data) - bad.offset
    # Nothing is deleted: the damaged file is kept byte for byte; the live log is its valid prefix.
    assert rec.damaged_copy is not None and rec.damaged_copy.read_bytes() == bytes(data)
    now = read_log(cfg.path)
    assert now.damage == "" and cfg.path.read_bytes()[: bad.offset] == original[: bad.offset]
    assert len(now.records) == 4  # valid prefix + the new session record
    replayed = LoggedCore(FusionCore(BackendConfig()))
    assert replayed.replay(rec.records).observations == 2
    live = FusionCore(BackendConfig())
    for o in sent[:2]:
        live.add_observation(as_fused(o))
    assert_same_estimates(estimates(replayed.core), estimates(live))


@settings(max_examples=300, deadline=None)
@given(
    payloads=st.lists(
        st.tuples(st.sampled_from(list(RecordType)), st.binary(max_size=300)), min_size=1, max_size=8
    ),
    where=st.floats(0.0, 1.0, exclude_max=True),
    flip=st.integers(1, 255),
)
def test_any_single_byte_error_stops_at_the_damaged_record_and_keeps_the_rest_in_sight(payloads, where, flip):
    recs = [encode_record(t, p) for t, p in payloads]
    data = bytearray(MAGIC + struct.pack("<I", VERSION) + b"".join(recs))
    starts = np.cumsum([12] + [len(r) for r in recs])
    pos = 12 + int(where * (len(data) - 12))
    data[pos] ^= flip
    i = int(np.searchsorted(starts, pos, side="right")) - 1  # the damaged record
    s = scan(bytes(data))
    assert [(r.type, r.payload) for r in s.records] == [tuple(p) for p in payloads[:i]]
    assert s.valid_end == starts[i]
    if i == len(recs) - 1:
        assert s.damage == "torn_tail" and s.valid_records_after == 0
    else:
        assert s.damage == "corrupt" and s.valid_records_after == len(recs) - 1 - i
    # a cut anywhere instead is always a torn tail that keeps the whole records before it
    cut = scan(bytes(data[:pos]) if pos > 12 else bytes(data[:12]))
    assert cut.damage in ("", "torn_tail") and len(cut.records) == i


def test_garbage_longer_than_a_record_at_the_tail_is_kept_aside_not_truncated(tmp_path):
    cfg = log_cfg(tmp_path, fsync=False)
    write_observations(cfg, 2)
    with open(cfg.path, "ab") as f:
        f.write(np.random.default_rng(3).bytes(MAX_PAYLOAD_BYTES + 64))
    writer, rec = open_log(cfg)
    writer.close()
    assert rec.damage == "corrupt" and len(rec.records) == 3
    assert rec.damaged_copy is not None and rec.damaged_copy.exists()


def test_a_failed_append_is_undone(tmp_path, monkeypatch):
    cfg = log_cfg(tmp_path)
    writer, _ = open_log(cfg)
    size = cfg.path.stat().st_size
    real_write = os.write

    def half_then_fail(fd, buf):
        real_write(fd, bytes(buf[: len(buf) // 2]))
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "write", half_then_fail)
    with pytest.raises(OSError, match="No space"):
        writer.append(RecordType.SET_MOVING, encode_set_moving(OBJ, True, 1.0))
    monkeypatch.setattr(os, "write", real_write)
    assert cfg.path.stat().st_size == size
    writer.append(RecordType.SET_MOVING, encode_set_moving(OBJ, False, 2.0))
    writer.close()
    with pytest.raises(OSError, match="closed"):
        writer.append(RecordType.SET_MOVING, encode_set_moving(OBJ, True, 3.0))
    s = read_log(cfg.path)
    assert s.damage == "" and decode_set_moving(s.records[-1].payload) == (OBJ, False, 2.0)


# ------------------------------------------------------------------ replay = live fusion
def test_replay_reaches_the_same_state_as_live_fusion(tmp_path):
    """Two objects, gated outliers, a move detected from consistent rejections, the executor
    carrying one object (set_moving), a stale observation and an explicit new epoch."""
    rng = np.random.default_rng(11)
    cfg = log_cfg(tmp_path)
    writer, _ = open_log(cfg)
    live = LoggedCore(FusionCore(BackendConfig()), writer)
    results = []

    def feed(o):
        results.append(live.add_observation(o)[1])

    for k in range(12):
        feed(observation(rng, 0.1 * (k + 1)))
        feed(observation(rng, 0.1 * (k + 1) + 0.05, T_BO_OTHER, OTHER))
    for k in range(6):  # the box moved: gated, then a new epoch from the consistent rejections
        feed(observation(rng, 1.5 + 0.1 * k, T_BO_MOVED))
    live.set_moving(OTHER, True, 2.2)
    feed(observation(rng, 2.3, T_BO_OTHER, OTHER))  # while carried: rejected
    live.set_moving(OTHER, False, 3.0)
    feed(observation(rng, 2.9, T_BO_MOVED, OTHER))  # stale: rejected
    for k in range(5):
        feed(observation(rng, 3.0 + 0.1 * k, T_BO_MOVED, OTHER))
    live.start_new_epoch(OBJ, 3.5)
    for k in range(4):
        feed(observation(rng, 3.6 + 0.1 * k, T_BO_MOVED))
    writer.close()
    assert not all(r.accepted for r in results) and any(r.new_epoch for r in results)
    before = estimates(live.core)
    assert before[OBJ].epoch >= 2 and before[OTHER].epoch == 1

    writer, rec = open_log(cfg)
    writer.close()
    replayed = LoggedCore(FusionCore(BackendConfig()))
    again = []
    st = replayed.replay(rec.records, lambda _o, r: again.append(r))
    assert (st.observations, st.set_moving, st.new_epochs, st.sessions, st.undecodable) == (
        len(results),
        2,
        1,
        1,
        0,
    )
    assert [(r.accepted, r.new_epoch, r.reason) for r in again] == [
        (r.accepted, r.new_epoch, r.reason) for r in results
    ]
    np.testing.assert_allclose(
        [r.mahalanobis2 for r in again], [r.mahalanobis2 for r in results], rtol=1e-9, equal_nan=True
    )
    assert_same_estimates(estimates(replayed.core), before, atol=1e-9)
    assert replayed.moving == live.moving == {OTHER: False}
