"""The attachment rmw_zenoh puts on every sample, and checks on every sample it receives.

Layout since rmw_zenoh 0.2.4 (Jazzy) / 0.6 (Rolling): zenoh-ext's serialisation of
(int64 sequence number, int64 source timestamp [ns since the epoch], 16-byte publisher GID),
that is, with no keys::

    offset 0   8 bytes  sequence number, little endian, 1 for a publisher's first sample
    offset 8   8 bytes  source timestamp, little endian
    offset 16  1 byte   0x10: the GID's length (LEB128)
    offset 17 16 bytes  the publisher's GID

33 bytes in all.  Releases 0.2.0-0.2.3 used a keyed layout of 77 bytes (each field preceded by
its name); the two cannot read each other, so :func:`parse` accepts both and :func:`encode`
writes either (``legacy=True``).  A subscriber of rmw_zenoh drops a sample without an
attachment and fails on a malformed one: never publish either.

The GID is that of rmw_zenoh: XXH3-128 of the publisher's graph token, little endian
(:func:`gid_of`); receivers use it to tell publishers apart and to count lost samples.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import xxhash

SIZE = 33
GID_SIZE = 16
_LEGACY_FIELDS = (b"sequence_number", b"source_timestamp", b"source_gid")
LEGACY_SIZE = 77


class AttachmentError(ValueError):
    """An attachment is missing or malformed (``field`` is always ``attachment``)."""

    code = "bad_attachment"
    field = "attachment"


@dataclass(frozen=True)
class Attachment:
    sequence: int
    timestamp_ns: int
    gid: bytes


def gid_of(token_key: str) -> bytes:
    """rmw_zenoh's GID of an entity: XXH3-128 (seed 0) of its graph token, little endian."""
    return xxhash.xxh3_128_intdigest(token_key.encode()).to_bytes(GID_SIZE, "little")


def encode(sequence: int, timestamp_ns: int, gid: bytes, *, legacy: bool = False) -> bytes:
    if len(gid) != GID_SIZE:
        raise ValueError(f"a GID has {GID_SIZE} bytes, got {len(gid)}")
    if not legacy:
        return struct.pack("<qqB", sequence, timestamp_ns, GID_SIZE) + gid
    seq, ts, gid_name = _LEGACY_FIELDS
    return (bytes([len(seq)]) + seq + struct.pack("<q", sequence)
            + bytes([len(ts)]) + ts + struct.pack("<q", timestamp_ns)
            + bytes([len(gid_name)]) + gid_name + bytes([GID_SIZE]) + gid)


def parse(raw: bytes | bytearray | memoryview | None) -> Attachment:
    """The fields of an attachment of either layout; raises :class:`AttachmentError`."""
    if raw is None:
        raise AttachmentError("sample without an attachment (rmw_zenoh needs one on every "
                              "sample)")
    data = bytes(raw)
    if len(data) == SIZE and data[16] == GID_SIZE:
        seq, ts = struct.unpack_from("<qq", data)
        return Attachment(seq, ts, data[17:])
    if len(data) == LEGACY_SIZE and data[:16] == bytes([15]) + _LEGACY_FIELDS[0]:
        if (data[24:41] != bytes([16]) + _LEGACY_FIELDS[1]
                or data[49:61] != bytes([10]) + _LEGACY_FIELDS[2] + bytes([GID_SIZE])):
            raise AttachmentError("malformed attachment of the keyed (77-byte) layout")
        seq = struct.unpack_from("<q", data, 16)[0]
        ts = struct.unpack_from("<q", data, 41)[0]
        return Attachment(seq, ts, data[61:])
    raise AttachmentError(f"malformed attachment of {len(data)} bytes (expected {SIZE}, or "
                          f"{LEGACY_SIZE} from rmw_zenoh before 0.2.4)")
