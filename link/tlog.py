"""Splitting datagrams into MAVLink packets, and ``.tlog`` records.

A ``.tlog`` is a sequence of ``[uint64 big-endian us since the Unix epoch][raw packet]`` records,
the format QGroundControl, MAVProxy and pymavlink's ``mavlogdump.py`` read.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from typing import BinaryIO

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
SIGNATURE_LEN = 13


# ---- framing and .tlog -------------------------------------------------------------------------
def _frame_len(data: bytes | bytearray, i: int) -> int | None:
    """Length of the packet starting at ``data[i]`` from its header, or None if not a start."""
    if i + 3 > len(data):
        return None
    magic = data[i]
    if magic == MAGIC_V2:
        n = 10 + data[i + 1] + 2
        if data[i + 2] & 0x01:
            n += SIGNATURE_LEN
        return n
    if magic == MAGIC_V1:
        return 6 + data[i + 1] + 2
    return None


def split_frames(data: bytes) -> list[bytes]:
    """Split back-to-back MAVLink packets by their headers (no CRC check). Raises ValueError if
    ``data`` is not a whole number of packets."""
    frames: list[bytes] = []
    i = 0
    while i < len(data):
        n = _frame_len(data, i)
        if n is None or i + n > len(data):
            raise ValueError(f"not a whole MAVLink packet at byte {i} of {len(data)}")
        frames.append(bytes(data[i : i + n]))
        i += n
    return frames


def frame_sysid(data: bytes | bytearray) -> int | None:
    """The sender's system id in the header of the MAVLink packet that starts ``data``
    (MAVLink 2: byte 5, MAVLink 1: byte 3), or None when ``data`` does not start with one."""
    if len(data) >= 6 and data[0] == MAGIC_V2:
        return int(data[5])
    if len(data) >= 4 and data[0] == MAGIC_V1:
        return int(data[3])
    return None


def tlog_write(fh: BinaryIO, data: bytes, t_unix_s: float) -> int:
    """Append ``.tlog`` records: for each packet in ``data``, a uint64 big-endian timestamp [us
    since the Unix epoch] followed by the raw packet (QGroundControl's and pymavlink's format).

    ``data`` is one packet (as :meth:`Codec.encode` returns, or ``msg.get_msgbuf()``) or several
    back to back; they get the same timestamp. Returns the number of records written. Raises
    ValueError for a negative or non-finite time or bytes that are not whole packets.
    """
    if not math.isfinite(t_unix_s) or t_unix_s < 0:
        raise ValueError(f"t_unix_s must be a finite time >= 0 s, got {t_unix_s}")
    stamp = struct.pack(">Q", int(round(t_unix_s * 1e6)))
    frames = split_frames(data)
    fh.write(b"".join(stamp + f for f in frames))
    return len(frames)


def tlog_read(fh: BinaryIO) -> Iterator[tuple[float, bytes]]:
    """Read ``.tlog`` records: yields ``(t_unix_s, raw_packet)`` until the end of the file or a
    truncated/garbled record."""
    while True:
        head = fh.read(11)
        if len(head) < 11:
            return
        (t_us,) = struct.unpack(">Q", head[:8])
        n = _frame_len(head, 8)
        if n is None:
            return
        rest = fh.read(n - 3)
        if len(rest) < n - 3:
            return
        yield t_us * 1e-6, head[8:] + rest
