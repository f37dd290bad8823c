"""The MAVLink telemetry log (``.tlog``) file format, written once: ``TlogRecorder``
writes it, the ``.tlog`` reader and ``TlogReplay`` read it.

A tlog is MAVProxy's and QGroundControl's format, which pymavlink's ``mavlogfile`` and
``mavlogdump.py`` read too: a plain sequence of records with no file header, index or
footer, each

    stamp (8 bytes, big-endian unsigned: microseconds since the Unix epoch)
    packet (one MAVLink 1 or 2 packet, signed or not, the bytes as they crossed the link)

The stamp is the station's wall clock when it handled the packet, not the vehicle's
time. With no length field of its own, a record ends where its packet does, so a
reader frames the file by parsing the packets (and must resynchronize after bytes
that are not one).
"""

from __future__ import annotations

import struct

import numpy as np

STAMP = struct.Struct(">Q")
STAMP_BYTES = STAMP.size  # 8
STAMP_DTYPE = np.dtype(STAMP.format)  # the same, for numpy


def encode_record(stamp_s: float, packet: bytes) -> bytes:
    """One record: ``packet`` after its stamp (``stamp_s`` seconds since the epoch,
    rounded to the microsecond; a negative time is written as 0)."""
    return STAMP.pack(max(0, round(stamp_s * 1e6))) + packet


def decode_stamp(data: bytes, record_start: int) -> float:
    """The stamp of the record starting at ``record_start``, seconds since the epoch."""
    return STAMP.unpack_from(data, record_start)[0] * 1e-6


def decode_stamps(raw: np.ndarray, record_starts: np.ndarray) -> np.ndarray:
    """``decode_stamp`` of many records at once: ``raw`` is the file as uint8, the
    result float64 seconds since the epoch."""
    if not record_starts.size:
        return np.zeros(0)
    stamps = np.ndarray((raw.size - STAMP_BYTES + 1,), dtype=f"V{STAMP_BYTES}", buffer=raw,
                        strides=(1,))  # an 8-byte item starting at every byte
    return stamps[record_starts].view(STAMP_DTYPE).astype(np.float64) * 1e-6
