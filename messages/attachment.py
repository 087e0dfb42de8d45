"""rmw_zenoh sample attachment: ``<int64 LE seq><int64 LE ns since epoch><0x10><16-byte gid>``.

rmw_zenoh drops samples without it; we put one on every sample and read it back.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

ATTACHMENT_SIZE = 33
_FMT = "<qqB16s"
_INT64_MAX = 2**63 - 1

__all__ = ["ATTACHMENT_SIZE", "Attachment", "encode_attachment", "decode_attachment"]


@dataclass(frozen=True)
class Attachment:
    seq: int  # from 1, per publisher
    stamp_ns: int  # wall-clock ns since the epoch at publication (source timestamp)
    gid: bytes  # 16-byte publisher id


def encode_attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    if len(gid) != 16:
        raise ValueError(f"attachment gid must be 16 bytes, got {len(gid)}")
    if seq < 1:
        raise ValueError(f"attachment seq must start at 1, got {seq}")
    if seq > _INT64_MAX:
        raise ValueError(f"attachment seq {seq} does not fit int64")
    if not -_INT64_MAX - 1 <= stamp_ns <= _INT64_MAX:
        raise ValueError(f"attachment stamp_ns {stamp_ns} does not fit int64")
    return struct.pack(_FMT, seq, stamp_ns, 16, gid)


def decode_attachment(raw: bytes | None) -> Attachment:
    if raw is None:
        raise ValueError("sample has no attachment")
    if len(raw) != ATTACHMENT_SIZE:
        raise ValueError(f"attachment must be {ATTACHMENT_SIZE} bytes, got {len(raw)}")
    seq, ns, glen, gid = struct.unpack(_FMT, raw)
    if glen != 16:
        raise ValueError(f"attachment gid length byte must be 16, got {glen}")
    if seq < 1:
        raise ValueError(f"attachment seq must be >= 1, got {seq}")
    return Attachment(seq=seq, stamp_ns=ns, gid=gid)
