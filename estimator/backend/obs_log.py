"""Write-ahead log of the back end's inputs: crash safety without serialising iSAM2.

Every input that changes the fusion state is appended here and flushed to disk
(``os.write`` + ``os.fsync``) *before* the :class:`~estimator.backend.core.FusionCore` sees
it, so an estimate is only ever published for inputs that are on disk. On restart a fresh
core replays the log and reaches the same state (the core is deterministic: the same
inputs in the same order give the same result; bit-identical here, the tests check 1e-9).

File format (little endian, version 1)::

    header  : magic b"PGOBSLOG" (8 bytes) | version u32
    record  : length u32 (of payload) | type u8 | payload | crc u32
              crc = zlib.crc32(length | type | payload)

Record types and payloads:

* ``OBSERVATION`` (1): the CDR bytes of a ``PoseObservation`` (``messages.codec.encode``) —
  the format depends on the message contract, never on Python objects. Live, the core is
  fed the *decoding of these bytes* (not the message as received), so live fusion and
  replay see identical numbers.
* ``SET_MOVING`` (2): moving u8 | stamp_s f64 (sim s) | object_id utf-8.
* ``START_NEW_EPOCH`` (3): not_before_s f64 (sim s) | object_id utf-8.
* ``SESSION`` (4): unix time f64 (wall s) | utf-8 note; one per (re)start, ignored on replay.

Every observation handed to the core is logged, rejected ones too: the core's
rejections change its state (the rejected count, and a run of consistent rejections that
opens a new epoch re-adds them as factors), and its decision is deterministic on replay.

Damage on reading (:func:`scan`): a failure followed by no valid record and by less than
one maximal record of bytes is a *torn tail* (a write cut short or never synced: short
header, short payload, bad CRC of the last record); it is logged and truncated away.
Anything else is *corruption in the middle*: reading stops there, the damaged file is kept
aside as ``<name>.damaged-<UTC time>``, the valid prefix is rewritten as the live log, and the
number of bytes and of still-valid records after the damage (not replayed) is reported.
A wrong magic or version raises :class:`ObsLogError` (the node refuses to start).

Growth: about 1 kB per observation (1012 B of CDR for a box with 3 symmetries + 9 B),
~10 MB per 10,000 observations; nothing is rotated or compacted (a compacted log would not
replay to the same estimate). One log belongs to one run: give each run its own directory.
Restart time is linear in the log: per observation one CDR decode with validation (the larger
part) and one core update; ``posegrasp bench backend`` measured 5.3 s of replay and 6.9 s from
spawn to the first estimate for 10,000 observations on this 2-core machine
(``tools.bench.recovery``).
"""

from __future__ import annotations

import logging
import os
import re
import struct
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

from estimator.backend.config import OBS_LOG_FILE_NAME, ObsLogConfig
from estimator.backend.core import AddResult, FusionCore, ObservationInput
from messages import codec
from messages.types import PoseObservation

__all__ = [
    "MAGIC",
    "VERSION",
    "MAX_PAYLOAD_BYTES",
    "RecordType",
    "Record",
    "ObsLogError",
    "ObsLogConfig",
    "ScanResult",
    "scan",
    "read_log",
    "ObsLog",
    "Recovery",
    "open_log",
    "encode_record",
    "encode_set_moving",
    "decode_set_moving",
    "encode_new_epoch",
    "decode_new_epoch",
    "decode_observation",
    "observation_input",
    "LoggedCore",
    "ReplayStats",
]

log = logging.getLogger(__name__)

MAGIC = b"PGOBSLOG"
VERSION = 1
_HEADER = struct.Struct("<8sI")
_REC_HEAD = struct.Struct("<IB")
_CRC = struct.Struct("<I")
MAX_PAYLOAD_BYTES = 1 << 20
_MAX_RECORD_BYTES = _REC_HEAD.size + MAX_PAYLOAD_BYTES + _CRC.size
FILE_NAME = OBS_LOG_FILE_NAME


class RecordType(IntEnum):
    OBSERVATION = 1
    SET_MOVING = 2
    START_NEW_EPOCH = 3
    SESSION = 4


class ObsLogError(ValueError):
    """The file is not a readable observation log (wrong magic or version)."""


@dataclass(frozen=True)
class Record:
    type: RecordType
    payload: bytes
    offset: int  # byte offset of the record in the file

    @property
    def end(self) -> int:
        return self.offset + _REC_HEAD.size + len(self.payload) + _CRC.size


# ------------------------------------------------------------------ payloads
def encode_record(rtype: RecordType, payload: bytes) -> bytes:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f"record payload of {len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
    head = _REC_HEAD.pack(len(payload), int(rtype))
    return head + payload + _CRC.pack(zlib.crc32(payload, zlib.crc32(head)))


def encode_set_moving(object_id: str, moving: bool, stamp_s: float) -> bytes:
    return struct.pack("<Bd", int(bool(moving)), float(stamp_s)) + object_id.encode()


def decode_set_moving(payload: bytes) -> tuple[str, bool, float]:
    """(object_id, moving, stamp_s)."""
    moving, stamp_s = struct.unpack_from("<Bd", payload)
    return payload[9:].decode(), bool(moving), stamp_s


def encode_new_epoch(object_id: str, not_before_s: float) -> bytes:
    return struct.pack("<d", float(not_before_s)) + object_id.encode()


def decode_new_epoch(payload: bytes) -> tuple[str, float]:
    """(object_id, not_before_s)."""
    return payload[8:].decode(), struct.unpack_from("<d", payload)[0]


def decode_observation(payload: bytes) -> PoseObservation:
    return codec.decode(PoseObservation, payload)


# ------------------------------------------------------------------ reading
@dataclass(frozen=True)
class ScanResult:
    """What :func:`scan` found. ``damage`` is "" (intact), "torn_tail" or "corrupt"."""

    records: list[Record]
    valid_end: int  # bytes of the valid prefix (header + whole records)
    file_size: int
    damage: str = ""
    reason: str = ""  # why reading stopped at valid_end
    valid_records_after: int = 0  # records with a valid CRC after the damage (not in records)

    @property
    def unreadable_bytes(self) -> int:
        return self.file_size - self.valid_end


def _parse_at(data: bytes | memoryview, off: int) -> tuple[Record | None, str]:
    n = len(data)
    if n - off < _REC_HEAD.size:
        return None, f"short record header ({n - off} of {_REC_HEAD.size} bytes)"
    length, rtype = _REC_HEAD.unpack_from(data, off)
    if length > MAX_PAYLOAD_BYTES:
        return None, f"record length {length} > {MAX_PAYLOAD_BYTES}"
    end = off + _REC_HEAD.size + length + _CRC.size
    if end > n:
        return None, f"short record (length {length} needs {end - off} bytes, {n - off} left)"
    p0 = off + _REC_HEAD.size
    (crc,) = _CRC.unpack_from(data, p0 + length)
    if zlib.crc32(data[off : p0 + length]) != crc:
        return None, "bad CRC"
    if rtype not in RecordType._value2member_map_:
        return None, f"unknown record type {rtype} (valid CRC: written by another version?)"
    return Record(RecordType(rtype), bytes(data[p0 : p0 + length]), off), ""


# Where a record header may start: length < 2^21 (third byte <= 0x1f, fourth 0), a known type.
_TYPES = b"[" + re.escape(bytes([min(RecordType)])) + b"-" + re.escape(bytes([max(RecordType)])) + b"]"
_CANDIDATE = re.compile(rb"(?=[\x00-\xff]{2}[\x00-\x1f]\x00" + _TYPES + b")")


def _count_valid_after(data: bytes, off: int) -> int:
    """Records with a valid CRC found by trying every plausible byte offset from ``off`` on."""
    count, end = 0, off
    mv = memoryview(data)
    for m in _CANDIDATE.finditer(data, off):
        if m.start() < end:
            continue
        rec, _ = _parse_at(mv, m.start())
        if rec is not None:
            count, end = count + 1, rec.end
    return count


def _check_header(data: bytes) -> None:
    magic, version = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ObsLogError(f"not an observation log: magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise ObsLogError(f"observation log version {version} is not supported (this code reads {VERSION})")


def scan(data: bytes) -> ScanResult:
    """Parse a whole log file's bytes; never raises for damage, only for a foreign file."""
    n = len(data)
    if n < _HEADER.size:
        if _HEADER.pack(MAGIC, VERSION)[:n] != data:
            raise ObsLogError(f"not an observation log: {n} bytes that do not start with {MAGIC!r}")
        reason = "empty file" if n == 0 else f"short header ({n} of {_HEADER.size} bytes)"
        return ScanResult([], 0, n, "torn_tail" if n else "", reason)
    _check_header(data)
    records: list[Record] = []
    off, reason = _HEADER.size, ""
    while off < n:
        rec, reason = _parse_at(data, off)
        if rec is None:
            break
        records.append(rec)
        off = rec.end
    if off == n:
        return ScanResult(records, off, n)
    later = _count_valid_after(data, off + 1)
    torn = later == 0 and n - off <= _MAX_RECORD_BYTES
    return ScanResult(records, off, n, "torn_tail" if torn else "corrupt", f"at byte {off}: {reason}", later)


def read_log(path: str | Path) -> ScanResult:
    return scan(Path(path).read_bytes())


# ------------------------------------------------------------------ writing
def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_new(path: Path, content: bytes) -> None:
    """Atomically replace ``path`` by ``content`` (temp file, fsync, rename, fsync dir)."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        _write_all(fd, content)
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _write_all(fd: int, buf: bytes) -> None:
    view = memoryview(buf)
    while view:
        view = view[os.write(fd, view) :]


class ObsLog:
    """Append-only writer of an existing, valid log file (see :func:`open_log`)."""

    def __init__(self, path: Path, fsync: bool = True, warn_size_mb: float = 100.0):
        self.path = Path(path)
        self.fsync = fsync
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        self.size = os.fstat(self._fd).st_size
        self._warn_bytes = int(warn_size_mb * 1e6)
        self._broken = ""

    def append(self, rtype: RecordType, payload: bytes) -> None:
        """Write one record and (with ``fsync``) force it to disk; raises OSError on failure.

        A failed append is cut off again, so the file never holds a torn record in the middle;
        if that fails too the log refuses further appends.
        """
        if self._fd < 0:
            raise OSError(f"observation log {self.path} is closed")
        if self._broken:
            raise OSError(f"observation log {self.path} is unusable: {self._broken}")
        rec = encode_record(rtype, payload)
        try:
            _write_all(self._fd, rec)
            if self.fsync:
                os.fsync(self._fd)
        except OSError as e:
            try:
                os.ftruncate(self._fd, self.size)
            except OSError as e2:
                self._broken = f"append failed ({e}) and could not be undone ({e2})"
            raise
        before, self.size = self.size, self.size + len(rec)
        if before <= self._warn_bytes < self.size:
            log.warning(
                "observation log %s passed %.0f MB: restarts replay all of it", self.path, self.size / 1e6
            )

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass(frozen=True)
class Recovery:
    """What :func:`open_log` found and did before handing out the writer."""

    path: Path
    records: list[Record] = field(default_factory=list)
    damage: str = ""  # "", "torn_tail" or "corrupt"
    reason: str = ""
    dropped_bytes: int = 0  # bytes not replayed (truncated tail, or after the corruption)
    valid_records_after: int = 0  # corrupt only: still-valid records after the damage, not replayed
    damaged_copy: Path | None = None  # corrupt only: where the damaged file was kept


def open_log(cfg: ObsLogConfig, note: str = "") -> tuple[ObsLog, Recovery]:
    """Open (or create) the log of ``cfg``, repair damage as the module docstring says.

    Returns the writer (already holding a SESSION record with ``note``) and the records to
    replay. Raises :class:`ObsLogError` for a file that is not an observation log.
    """
    path = cfg.path
    path.parent.mkdir(parents=True, exist_ok=True)
    header = _HEADER.pack(MAGIC, VERSION)
    if not path.exists():
        _write_new(path, header)
        rec = Recovery(path)
    else:
        s = read_log(path)
        rec = Recovery(path, s.records, s.damage, s.reason, s.unreadable_bytes, s.valid_records_after)
        if s.valid_end == 0:  # empty or torn header: nothing to keep
            _write_new(path, header)
        elif s.damage == "torn_tail":
            os.truncate(path, s.valid_end)
            fd = os.open(path, os.O_WRONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        elif s.damage == "corrupt":  # copy aside first: the log is never missing, nothing is lost
            aside = _aside_name(path)
            data = path.read_bytes()
            _write_new(aside, data)
            _write_new(path, data[: s.valid_end])
            rec = Recovery(
                path, s.records, s.damage, s.reason, s.unreadable_bytes, s.valid_records_after, aside
            )
    _report(rec)
    w = ObsLog(path, cfg.fsync, cfg.warn_size_mb)
    w.append(RecordType.SESSION, struct.pack("<d", time.time()) + note.encode())
    return w, rec


def _aside_name(path: Path) -> Path:
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    aside, k = path.with_name(f"{path.name}.damaged-{stamp}"), 1
    while aside.exists():
        aside, k = path.with_name(f"{path.name}.damaged-{stamp}-{k}"), k + 1
    return aside


def _report(r: Recovery) -> None:
    if r.damage == "torn_tail" and r.dropped_bytes:
        log.warning(
            "observation log %s: torn last record %s; truncated %d bytes, %d records kept",
            r.path,
            r.reason,
            r.dropped_bytes,
            len(r.records),
        )
    elif r.damage == "corrupt":
        log.error(
            "observation log %s is CORRUPT %s: replaying only the %d records before it; %d bytes after "
            "it (holding %d records with valid checksums) are NOT replayed; damaged file kept as %s",
            r.path,
            r.reason,
            len(r.records),
            r.dropped_bytes,
            r.valid_records_after,
            r.damaged_copy,
        )


# ------------------------------------------------------------------ the logged core
def observation_input(obs: PoseObservation) -> ObservationInput:
    """What the core is told of a PoseObservation (the node passes nothing else)."""
    return ObservationInput(
        object_id=obs.object_id,
        stamp_s=obs.stamp_s,
        T_bc=obs.T_bc,
        cov_bc=obs.cov_bc,
        T_co=obs.T_co,
        cov_co=obs.cov_co,
        symmetry=obs.symmetry,
        camera_id=obs.camera_id,
        score=obs.score,
        alternatives=tuple((a.T_co, a.score) for a in obs.alternatives),
    )


@dataclass(frozen=True)
class ReplayStats:
    observations: int = 0
    set_moving: int = 0
    new_epochs: int = 0
    sessions: int = 0  # earlier (re)starts recorded in the log
    undecodable: int = 0  # records with a valid CRC whose payload no longer decodes (skipped)
    seconds: float = 0.0  # wall time of the replay (decode + core)


class LoggedCore:
    """A :class:`FusionCore` whose state-changing calls are logged (write-ahead) first.

    Without a writer it is the plain core. Not thread safe: the node serialises calls.
    """

    def __init__(self, core: FusionCore, writer: ObsLog | None = None):
        self.core, self.writer = core, writer
        self.moving: dict[str, bool] = {}  # the last set_moving of every object

    def add_observation(self, obs: PoseObservation) -> tuple[PoseObservation, AddResult]:
        """Log the CDR of ``obs`` (fsync), then fuse what those bytes decode to.

        Returns (the observation as fused, the core's result). Fusing the decoding of the
        logged bytes (not ``obs``, which may differ from it in the last bit) is what makes a
        replay exact. Raises OSError when the log cannot be written: the observation is then
        not fused. Without a writer ``obs`` is fused as it is.
        """
        if self.writer is not None:
            raw = codec.encode(obs)
            obs = decode_observation(raw)
            self.writer.append(RecordType.OBSERVATION, raw)
        return obs, self.core.add_observation(observation_input(obs))

    def set_moving(self, object_id: str, moving: bool, stamp_s: float) -> None:
        if self.writer is not None:
            self.writer.append(RecordType.SET_MOVING, encode_set_moving(object_id, moving, stamp_s))
        self._set_moving(object_id, moving, stamp_s)

    def start_new_epoch(self, object_id: str, not_before_s: float = -1.0) -> None:
        if self.writer is not None:
            self.writer.append(RecordType.START_NEW_EPOCH, encode_new_epoch(object_id, not_before_s))
        self.core.start_new_epoch(object_id, not_before_s)

    def _set_moving(self, object_id: str, moving: bool, stamp_s: float) -> None:
        self.moving[object_id] = moving
        self.core.set_moving(object_id, moving, stamp_s)

    def replay(
        self,
        records: list[Record],
        on_observation: Callable[[PoseObservation, AddResult], None] | None = None,
    ) -> ReplayStats:
        """Apply logged records to the core (without logging them again), in order."""
        t0 = time.perf_counter()
        n = {"obs": 0, "mov": 0, "epoch": 0, "session": 0, "bad": 0}
        for r in records:
            try:
                if r.type == RecordType.OBSERVATION:
                    obs = decode_observation(r.payload)
                    n["obs"] += 1
                    try:
                        res = self.core.add_observation(observation_input(obs))
                    except ValueError:  # the core refused it live too (malformed input): no change
                        continue
                    if on_observation is not None:
                        on_observation(obs, res)
                elif r.type == RecordType.SET_MOVING:
                    self._set_moving(*decode_set_moving(r.payload))
                    n["mov"] += 1
                elif r.type == RecordType.START_NEW_EPOCH:
                    self.core.start_new_epoch(*decode_new_epoch(r.payload))
                    n["epoch"] += 1
                else:
                    n["session"] += 1
            except (ValueError, struct.error, UnicodeDecodeError) as e:  # MessageError is a ValueError
                n["bad"] += 1
                log.error("observation log record at byte %d (%s) not replayed: %s", r.offset, r.type.name, e)
        return ReplayStats(n["obs"], n["mov"], n["epoch"], n["session"], n["bad"], time.perf_counter() - t0)
