"""The companion's one check of an inbound signed MAVLink 2 frame (mavlink.md, "Security").

A signed frame ends in a 13-byte block: link id, a 48-bit timestamp (10 us units since 2015-01-01 GMT) and the
first 6 bytes of SHA-256(secret key + the frame up to and including link id and timestamp). The checks, in the
reference C library's order: the signature first, then the timestamp against the last one accepted on its
(link id, sysid, compid) stream, so that a forged frame can never move a stream's timestamp:

- signature wrong: ``bad_signature``;
- a known stream and a timestamp not newer than its last: ``replay``;
- a new stream more than a minute (6 000 000 units) behind our own timestamp: ``replay`` (captured earlier);
- else ``ok``: the stream's timestamp becomes this one, and our own (``local.timestamp``, the one we sign
  with) rises to it if it is behind.

The bundled vehicle has its own copy of this rule (``sim_vehicle/fastpack.py``, it never imports the
companion); tests/test_signing.py runs both on the same frames.
"""

from __future__ import annotations

import hashlib
from typing import Any

SIGNATURE_LEN = 13
NEW_STREAM_WINDOW = 6_000_000  # a new stream may start at most 1 min (10 us units) behind us

VERDICT_OK = "ok"
VERDICT_BAD_SIGNATURE = "bad_signature"
VERDICT_REPLAY = "replay"


class SignatureChecker:
    """Checks signed frames against one 32-byte key. ``local`` has the ``timestamp`` we sign with (pymavlink's
    ``MAVLinkSigning``); ``streams`` the last timestamp accepted per (link id, sysid, compid)."""

    def __init__(self, key: bytes, local: Any) -> None:
        if len(key) != 32:
            raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(key)}")
        self.key = bytes(key)
        self.local = local
        self.streams: dict[tuple[int, int, int], int] = {}

    def check(self, frame: bytes | bytearray, src_system: int, src_component: int) -> str:
        """The verdict on one whole signed frame (header, payload, CRC and the 13-byte signature block)."""
        block = bytes(frame[-SIGNATURE_LEN:])
        digest = hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6]
        if digest != block[7:]:
            return VERDICT_BAD_SIGNATURE
        timestamp = int.from_bytes(block[1:7], "little")
        stream = (block[0], src_system, src_component)
        last = self.streams.get(stream)
        if last is None:
            if timestamp + NEW_STREAM_WINDOW < self.local.timestamp:
                return VERDICT_REPLAY
        elif timestamp <= last:
            return VERDICT_REPLAY
        self.streams[stream] = timestamp
        if timestamp > self.local.timestamp:
            self.local.timestamp = timestamp
        return VERDICT_OK
