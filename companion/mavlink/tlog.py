"""A telemetry log (``.tlog``) of one MAVLink link, both directions, as every MAVLink tool reads it.

The format (pymavlink's ``mavlogfile``, ``mavlogdump.py``, MAVExplorer, QGroundControl): a run of records, each an
8-byte big-endian unsigned count of microseconds since the UNIX epoch followed by one raw MAVLink frame. pymavlink
reads the two lowest bits of the timestamp as a link number: they are cleared (link 0), as its own writer does.

Cheap on the hot path: one buffered file, no flush per frame; :meth:`TlogWriter.close` flushes it (the link closes
it at exit, also after SIGINT/SIGTERM; a SIGKILL loses at most the last buffer). Frames are cut from a datagram by
their headers; bytes that are no frame (junk on the wire) are kept as one record, which readers report as bad data
and skip. (companion/mavlink/tlog.py and sim_vehicle/tlog.py are one file twice, since the two packages share no
code; tests/test_tlog.py keeps them byte-identical.)
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

_TIMESTAMP = struct.Struct(">Q")
BUFFER_BYTES = 1 << 16


def split_frames(data: bytes) -> list[bytes]:
    """The MAVLink frames of a run of whole frames (a datagram, or what one send wrote), by their headers: v2
    (0xFD, len, incompat flags: +13 signature bytes when bit 0 is set) and v1 (0xFE). What does not start with a
    frame header, or is cut short, is one last piece."""
    n = len(data)
    if n >= 12 and data[0] == 0xFD and n == data[1] + 12 + (13 if data[2] & 1 else 0):
        return [data]  # the common case: one v2 frame
    out, i = [], 0
    while i < n:
        magic = data[i]
        if magic == 0xFD and n - i >= 12:
            end = i + data[i + 1] + 12 + (13 if data[i + 2] & 1 else 0)
        elif magic == 0xFE and n - i >= 8:
            end = i + data[i + 1] + 8
        else:
            end = n
        end = min(end, n)
        out.append(data[i:end])
        i = end
    return out


class TlogWriter:
    """Appends timestamped frames to ``path`` (created, or truncated)."""

    def __init__(self, path: str | Path, buffer_bytes: int = BUFFER_BYTES) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb", buffering=buffer_bytes)
        self.records = 0

    def write(self, data: bytes, t_ns: int | None = None) -> None:
        """Every frame of ``data`` with the time ``t_ns`` (CLOCK_REALTIME ns; default: now)."""
        fh = self._fh
        if fh is None or not data:
            return
        stamp = _TIMESTAMP.pack(((time.time_ns() if t_ns is None else t_ns) // 1000) & ~3)
        for frame in split_frames(data):
            fh.write(stamp)
            fh.write(frame)
            self.records += 1

    def close(self) -> None:
        fh, self._fh = self._fh, None
        if fh is not None:
            fh.close()
