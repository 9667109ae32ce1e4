"""The fuzzer's frames: a seeded generator of MAVLink datagrams, each tagged with its class and the counter it must bump.

The generator builds a list of :class:`FuzzFrame` (one datagram each) for a target, ``"vehicle"`` (the bundled
sim-vehicle) or ``"companion"`` (``companion fly``), from one ``numpy.random.Generator``. Two phases:

1. well-formed frames (pymavlink's encoder, correct CRC): valid messages with NaN / ±Inf / out-of-range
   fields, wrong type_mask, wrong target or source system / component, unknown message ids (MAVLink 2 headers
   with ids outside the dialect, right or wrong CRC), and floods (bursts sent without back-pressure);
2. malformed datagrams: random bytes, truncated frames, bit-flipped frames, frames with a corrupted CRC.

Well-formed frames come first because the vehicle's parser is a stream parser: a truncated frame left in it
can swallow the frames of the next datagrams, so only phase-1 frames are counted exactly (see
``FuzzFrame.expect``). No frame is a valid command or an acceptable setpoint for the target: a setpoint
with valid values is always addressed to another system, or carries a wrong type_mask, so any thrust the
vehicle flies that its real client did not send is a fuzz frame flown.

``expect`` names the counter the target must bump for the frame (when it reaches the socket):
``"rejected_setpoints"`` (vehicle), ``"rejected_invalid"`` / ``"rejected_source"`` (companion link), or
``""`` (no exact claim: counted somewhere, or ignored, or dropped as bad data).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator import mavcrc

TARGETS = ("vehicle", "companion")
VEHICLE_SYSID, VEHICLE_COMPID = 1, 1
COMPANION_COMPID = 191
OBSTACLE_COMPID = 196
SETPOINT_TYPE_MASK = 128

# Well-formed classes and their weights (fractions of phase 1), then the malformed classes (phase 2).
WELL_FORMED = {
    "nonfinite_fields": 0.22,
    "out_of_range": 0.18,
    "wrong_ids": 0.18,
    "unknown_msg_id": 0.12,
    "flood": 0.30,
}
# Spoofs of the companion's trusted source (the vehicle's sysid/compid) with plausible framing: nothing but
# MAVLink signing can tell them apart, so they are outside "counted and dropped"; opt-in (--only), companion
# only. spoof_huge: finite, physically absurd ATTITUDE / LOCAL_POSITION_NED stamped at the vehicle's current
# time (+-8 ms); time_jump: plausible values, time_boot_ms 1 s to ~46 days ahead or back.
SPOOF = {"spoof_huge": 0.5, "time_jump": 0.5}
MALFORMED = {"random_bytes": 0.3, "truncated": 0.25, "bit_flip": 0.3, "bad_crc": 0.15}
WELL_FORMED_SHARE = 0.6  # of all frames
FLOOD_BURST = 200  # datagrams per flood burst, sent back to back

_NONFINITE = (math.nan, math.inf, -math.inf)
_HUGE = (1e38, -1e38, 3.4e38, -3.4e38, 1e9, -1e9)


@dataclass(frozen=True)
class FuzzFrame:
    cls: str
    data: bytes
    expect: str = ""  # counter the target must bump for this frame, "" for no exact claim
    burst: int = -1  # flood burst index (sent without back-pressure), -1 otherwise
    # stamped at send time: ``template`` (a pymavlink message from ``src``) gets time_boot_ms = the latest
    # vehicle time the sender has seen (from the target's setpoints) + ``stamp_offset_ms``
    template: object | None = None
    src: tuple[int, int] = (0, 0)
    stamp_offset_ms: int = 0


def _crc(body: bytes) -> int:
    if mavcrc.mcrf4xx is not None:
        return mavcrc.mcrf4xx(body, 0xFFFF)
    return mavcrc.x25crc(body).crc


class _Gen:
    def __init__(self, target: str, rng: np.random.Generator, obstacle_sysids: tuple[int, ...]) -> None:
        if target not in TARGETS:
            raise ValueError(f"fuzz target must be one of {TARGETS}, got {target!r}")
        self.target = target
        self.rng = rng
        self.obstacles = obstacle_sysids
        self._encs: dict[tuple[int, int], mavlink2.MAVLink] = {}

    # -- helpers -------------------------------------------------------------------------------------------
    def enc(self, sysid: int, compid: int) -> mavlink2.MAVLink:
        key = (sysid, compid)
        e = self._encs.get(key)
        if e is None:
            e = self._encs[key] = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            e.seq = int(self.rng.integers(0, 256))
        return e

    def pick(self, seq):
        return seq[int(self.rng.integers(0, len(seq)))]

    def bad_value(self) -> float:
        return self.pick(_NONFINITE) if self.rng.random() < 0.5 else self.pick(_HUGE)

    def foreign_ids(self) -> tuple[int, int]:
        """(sysid, compid) the target must not take telemetry from."""
        while True:
            s, c = int(self.rng.integers(0, 256)), int(self.rng.integers(0, 256))
            if (s, c) == (VEHICLE_SYSID, VEHICLE_COMPID):
                continue
            if s in self.obstacles and c == OBSTACLE_COMPID:
                continue
            return s, c

    def client_ids(self) -> tuple[int, int]:
        return self.pick(((255, COMPANION_COMPID), (255, 190), (0, 0), (42, 191)))

    def pack(self, msg, sysid: int, compid: int) -> bytes:
        return bytes(msg.pack(self.enc(sysid, compid)))

    def tbm(self) -> int:
        return int(self.rng.integers(0, 2**32))

    # -- valid messages ------------------------------------------------------------------------------------
    def setpoint(self, *, thrust: float, rates: tuple[float, float, float], type_mask: int = SETPOINT_TYPE_MASK,
                 target: tuple[int, int] = (VEHICLE_SYSID, VEHICLE_COMPID), src: tuple[int, int] | None = None):
        src = src or self.client_ids()
        m = mavlink2.MAVLink_set_attitude_target_message(self.tbm(), target[0], target[1], type_mask,
                                                         [1.0, 0.0, 0.0, 0.0], rates[0], rates[1], rates[2], thrust)
        return self.pack(m, *src)

    def bad_setpoint(self, kind: str) -> bytes:
        """A setpoint addressed to the vehicle that it must refuse (and count)."""
        rates = [0.0, 0.0, 0.0]
        thrust = 0.5
        if kind == "nonfinite":
            which = int(self.rng.integers(0, 4))
            if which == 3:
                thrust = self.pick(_NONFINITE)
            else:
                rates[which] = self.pick(_NONFINITE)
        elif kind == "range":
            which = int(self.rng.integers(0, 4))
            if which == 3:
                thrust = self.pick((-0.5, -1e-3, 1.001, 2.0, 1e9, -1e38, 3.4e38))
            else:
                rates[which] = self.pick((31.0, -31.0, 1e3, -1e6, 1e38, -3.4e38))
        else:  # type mask: otherwise a perfectly flyable setpoint, with a distinctive thrust
            thrust = 0.93
            tm = int(self.rng.integers(0, 256))
            if tm == SETPOINT_TYPE_MASK:
                tm = 7
            return self.setpoint(thrust=thrust, rates=(0.0, 7.7, 0.0), type_mask=tm)
        return self.setpoint(thrust=thrust, rates=tuple(rates))

    def telemetry(self, src: tuple[int, int], mode: str) -> bytes:
        """ATTITUDE or LOCAL_POSITION_NED from src; mode 'valid' | 'nonfinite' (in a field the companion uses)
        | 'huge' (finite, out of any physical range)."""
        return self.pack(self.telemetry_msg(mode), *src)

    def telemetry_msg(self, mode: str):
        r = self.rng
        if r.random() < 0.5:
            f = [float(v) for v in r.normal(0.0, 0.1, 6)]
            if mode == "nonfinite":
                f[self.pick((1, 4))] = self.pick(_NONFINITE)  # pitch, pitchspeed
            elif mode == "huge":
                f[self.pick((1, 4))] = self.pick(_HUGE)
            m = mavlink2.MAVLink_attitude_message(self.tbm(), *f)
        else:
            f = [float(v) for v in r.normal(0.0, 1.0, 6)]
            if mode == "nonfinite":
                f[self.pick((0, 2, 3, 5))] = self.pick(_NONFINITE)  # x, z, vx, vz
            elif mode == "huge":
                f[self.pick((0, 2, 3, 5))] = self.pick(_HUGE)
            m = mavlink2.MAVLink_local_position_ned_message(self.tbm(), *f)
        return m

    def command(self, kind: str) -> bytes:
        """COMMAND_LONG to the vehicle with non-finite or huge parameters: never a valid command. ARM takes
        only non-finite param1 (a huge negative one would be a valid disarm); DO_SET_MODE's huge param1 is
        an even integer (no custom-mode flag), so it is refused."""
        cmd = self.pick((400, 176, 511, 512, 21, 520, 246, 31000 + int(self.rng.integers(0, 1000))))
        vals = self.pick(_NONFINITE) if kind == "nonfinite" else None
        p = [vals if vals is not None else (self.pick(_NONFINITE) if cmd == 400 else self.pick(_HUGE))
             for _ in range(7)]
        if cmd == 400:
            p[0] = self.pick(_NONFINITE)
            p[1] = self.pick(_NONFINITE)
        if cmd == 176 and math.isfinite(p[0]):
            p[0] = self.pick((1e38, -1e38, 1e9, -1e9))
        if cmd == 21:  # NAV_LAND is valid with any parameters: address it elsewhere
            m = mavlink2.MAVLink_command_long_message(77, 1, cmd, 0, *p)
        else:
            m = mavlink2.MAVLink_command_long_message(VEHICLE_SYSID, VEHICLE_COMPID, cmd, 0, *p)
        return self.pack(m, *self.client_ids())

    def valid_frame(self) -> bytes:
        """A well-formed frame (material for truncation, flips and CRC corruption)."""
        if self.target == "vehicle":
            return self.setpoint(thrust=float(self.rng.uniform(0, 1)), rates=(0.0, float(self.rng.normal()), 0.0))
        return self.telemetry((VEHICLE_SYSID, VEHICLE_COMPID), "valid")

    def unknown(self) -> tuple[bytes, str]:
        while True:
            msg_id = int(self.rng.integers(0, 2**24))
            if msg_id not in mavlink2.mavlink_map:
                break
        plen = int(self.rng.integers(0, 256))
        src = self.foreign_ids() if self.rng.random() < 0.5 else (VEHICLE_SYSID, VEHICLE_COMPID)
        hdr = bytes([0xFD, plen, 0, 0, int(self.rng.integers(0, 256)), src[0], src[1],
                     msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16])
        payload = self.rng.bytes(plen)
        crc = _crc(hdr[1:] + payload + bytes([int(self.rng.integers(0, 256))]))
        if self.rng.random() < 0.5:
            crc ^= 1 + int(self.rng.integers(0, 0xFFFF))  # certainly wrong for any crc_extra guess
        return hdr + payload + bytes([crc & 0xFF, crc >> 8]), ""

    # -- classes -------------------------------------------------------------------------------------------
    def well_formed(self, cls: str) -> FuzzFrame:
        r = self.rng
        veh = self.target == "vehicle"
        if cls == "nonfinite_fields":
            u = r.random()
            if veh:
                if u < 0.7:
                    return FuzzFrame(cls, self.bad_setpoint("nonfinite"), "rejected_setpoints")
                return FuzzFrame(cls, self.command("nonfinite"))
            if u < 0.8 or not self.obstacles:
                return FuzzFrame(cls, self.telemetry((VEHICLE_SYSID, VEHICLE_COMPID), "nonfinite"), "rejected_invalid")
            m = mavlink2.MAVLink_local_position_ned_message(self.tbm(), self.pick(_NONFINITE), 0.0, 0.0, 0.0, 0.0, 0.0)
            return FuzzFrame(cls, self.pack(m, self.pick(self.obstacles), OBSTACLE_COMPID), "rejected_invalid")
        if cls == "out_of_range":
            if veh:
                if r.random() < 0.7:
                    return FuzzFrame(cls, self.bad_setpoint("range" if r.random() < 0.6 else "type_mask"),
                                     "rejected_setpoints")
                return FuzzFrame(cls, self.command("huge"))
            # the vehicle's ids, out-of-range fields the companion does not fly from: a COMMAND_ACK addressed
            # to another system (counted), STATUSTEXT with severity 255 and random bytes (shown, harmless)
            if r.random() < 0.5:
                m = mavlink2.MAVLink_command_ack_message(int(r.integers(0, 65536)), 255, 255, -2**31,
                                                         self.pick((77, 254)), 255)
                return FuzzFrame(cls, self.pack(m, VEHICLE_SYSID, VEHICLE_COMPID), "rejected_source")
            m = mavlink2.MAVLink_statustext_message(255, r.bytes(50))
            return FuzzFrame(cls, self.pack(m, VEHICLE_SYSID, VEHICLE_COMPID))
        if cls == "spoof_huge":
            return FuzzFrame(cls, b"", template=self.telemetry_msg("huge"), src=(VEHICLE_SYSID, VEHICLE_COMPID),
                             stamp_offset_ms=int(r.integers(-8, 9)))
        if cls == "time_jump":
            # plausible telemetry from the vehicle's ids whose time_boot_ms jumps far ahead or back
            off = int(self.pick((1, -1)) * 10 ** r.uniform(3, 9.6))
            return FuzzFrame(cls, b"", template=self.telemetry_msg("valid"), src=(VEHICLE_SYSID, VEHICLE_COMPID),
                             stamp_offset_ms=off)
        if cls == "wrong_ids":
            if veh:
                if r.random() < 0.6:
                    # a flyable setpoint addressed to another system or component: must be ignored, never flown
                    tgt = self.pick(((2, 1), (77, 1), (255, 0), (1, 2), (1, 191), (1, 255)))
                    return FuzzFrame(cls, self.setpoint(thrust=0.91, rates=(0.0, -7.3, 0.0), target=tgt))
                m = mavlink2.MAVLink_heartbeat_message(int(r.integers(0, 256)), int(r.integers(0, 256)), 0, 0, 0, 2)
                return FuzzFrame(cls, self.pack(m, *self.foreign_ids()))
            src = self.foreign_ids()
            u = r.random()
            if u < 0.6:
                return FuzzFrame(cls, self.telemetry(src, "valid"), "rejected_source")
            if u < 0.8:
                m = mavlink2.MAVLink_heartbeat_message(2, 12, 128 | 1, 6 << 16, 4, 3)
            elif u < 0.9:
                m = mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 255, COMPANION_COMPID)
            else:
                m = mavlink2.MAVLink_statustext_message(2, b"fuzz: spoofed status")
            return FuzzFrame(cls, self.pack(m, *src), "rejected_source")
        if cls == "unknown_msg_id":
            data, expect = self.unknown()
            return FuzzFrame(cls, data, expect)
        raise ValueError(cls)

    def flood_frame(self, burst: int) -> FuzzFrame:
        if self.target == "vehicle":
            return FuzzFrame("flood", self.bad_setpoint("nonfinite" if self.rng.random() < 0.5 else "range"),
                             "rejected_setpoints", burst)
        return FuzzFrame("flood", self.telemetry(self.foreign_ids(), "valid"), "rejected_source", burst)

    def malformed(self, cls: str) -> FuzzFrame:
        r = self.rng
        if cls == "random_bytes":
            data = r.bytes(int(r.integers(1, 281)))
        elif cls == "truncated":
            f = self.valid_frame()
            data = f[: int(r.integers(1, len(f)))]
        elif cls == "bit_flip":
            b = bytearray(self.valid_frame())
            # 1 to 3 distinct bits (a bit flipped twice would give back the valid frame)
            for i in r.choice(len(b) * 8, size=int(r.integers(1, 4)), replace=False):
                b[int(i) // 8] ^= 1 << (int(i) % 8)
            data = bytes(b)
        elif cls == "bad_crc":
            b = bytearray(self.valid_frame())
            b[-2] ^= 1 + int(r.integers(0, 255))
            data = bytes(b)
        else:
            raise ValueError(cls)
        return FuzzFrame(cls, data)


def generate(target: str, n_frames: int, rng: np.random.Generator,
             obstacle_sysids: tuple[int, ...] = (), classes: tuple[str, ...] | None = None) -> list[FuzzFrame]:
    """``n_frames`` datagrams for ``target``: phase 1 (well-formed, shuffled, floods as contiguous bursts)
    then phase 2 (malformed, shuffled). ``classes`` restricts the mix (weights renormalised)."""
    if n_frames < 0:
        raise ValueError(f"n_frames must be >= 0, got {n_frames}")
    wf = dict(WELL_FORMED)
    mf = dict(MALFORMED)
    if classes is not None:
        known = set(wf) | set(mf) | set(SPOOF)
        unknown = sorted(set(classes) - known)
        if unknown:
            raise ValueError(f"unknown fuzz classes {unknown}; allowed: {sorted(known)}")
        if target == "vehicle" and set(classes) & set(SPOOF):
            raise ValueError(f"fuzz classes {sorted(SPOOF)} are for --target companion only")
        wf = {k: v for k, v in {**wf, **SPOOF}.items() if k in classes}
        mf = {k: v for k, v in mf.items() if k in classes}
    g = _Gen(target, rng, tuple(obstacle_sysids))
    share = WELL_FORMED_SHARE if wf and mf else (1.0 if wf else 0.0)
    n1 = int(round(n_frames * share))
    n2 = n_frames - n1
    names = list(wf) or ["flood"]
    w = np.array([wf.get(k, 1.0) for k in names])
    picks = rng.choice(len(names), size=n1, p=w / w.sum())
    n_flood = int(np.sum(picks == names.index("flood"))) if "flood" in names else 0
    singles = [g.well_formed(names[i]) for i in picks if names[i] != "flood"]
    # floods: bursts of FLOOD_BURST datagrams inserted at random places among the singles
    bursts: list[list[FuzzFrame]] = []
    for b in range(0, n_flood, FLOOD_BURST):
        bursts.append([g.flood_frame(len(bursts)) for _ in range(min(FLOOD_BURST, n_flood - b))])
    at = sorted(int(x) for x in rng.integers(0, len(singles) + 1, size=len(bursts)))
    phase1: list[FuzzFrame] = []
    prev = 0
    for pos, burst in zip(at, bursts):
        phase1 += singles[prev:pos] + burst
        prev = pos
    phase1 += singles[prev:]
    mnames = list(mf) or ["random_bytes"]
    mw = np.array([mf.get(k, 1.0) for k in mnames])
    phase2 = [g.malformed(mnames[i]) for i in rng.choice(len(mnames), size=n2, p=mw / mw.sum())]
    return phase1 + phase2


def hello_frame() -> FuzzFrame:
    """A HEARTBEAT from a foreign system (sysid 250, compid 250): makes a ``udpin:`` target hear this socket."""
    m = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    return FuzzFrame("hello", bytes(m.pack(mavlink2.MAVLink(None, srcSystem=250, srcComponent=250))),
                     "rejected_source")

