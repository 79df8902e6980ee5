"""The fuzzer's inputs: interesting field values, structured frames of every message the
vehicle handles (and of a few it does not), raw bytes, and the byte and payload mutations of the
coverage-guided loop. What each source draws is described in ``benchmarks/fuzz.py``."""

from __future__ import annotations

import math
import random
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink import mavutil

from firmware_sim.vehicle.mavlink.node import HANDLED_MESSAGES
from link.codec import Codec
from link.dialect import (
    FAILURE_UNIT_SENSOR_GPS,
    FAILURE_UNIT_SENSOR_GYRO,
    FAILURE_UNIT_SYSTEM_BATTERY,
    FAILURE_UNIT_SYSTEM_MOTOR,
    MAV_CMD_INJECT_FAILURE,
    dialect,
)

mav = dialect()

# ---- interesting values --------------------------------------------------------------------
F32_MAX = 3.4028234663852886e38
FLOATS = (
    math.nan,
    math.inf,
    -math.inf,
    0.0,
    -0.0,
    1.0,
    -1.0,
    0.5,
    1.5,
    2.0,
    -2.0,
    10.0,
    100.0,
    1e6,
    -1e6,
    1e30,
    F32_MAX,
    -F32_MAX,
    1.4e-45,
    1.17549435e-38,
    21196.0,
    4001.0,
    488.0,
    -488.0,
)
INT_RANGES = {
    "int8_t": (-128, 127),
    "uint8_t": (0, 255),
    "uint8_t_mavlink_version": (0, 255),
    "int16_t": (-32768, 32767),
    "uint16_t": (0, 65535),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}
#: PX4 custom modes a SET_MODE carries: POSCTL, OFFBOARD, AUTO.TAKEOFF, .LOITER, .MISSION, .RTL,
#: .LAND, ALTCTL, STABILIZED, ORBIT
CUSTOM_MODES = (196608, 393216, 33816576, 50593792, 67371008, 84148224, 100925440, 131072,
                458752, 16973824)  # fmt: skip
KNOWN_COMMANDS = (
    *(16, 20, 21, 22, 34, 115, 176, 178, 183, 192, 193, 224, 246, 300, 400, 420, 510, 511, 512),
    *(519, 520, 31000, 0, 65535, 54000),
)
#: every message the vehicle handles (the node's HANDLED_MESSAGES), in a fixed order for seeded
#: runs
HANDLED = tuple(sorted(HANDLED_MESSAGES))
#: decoded but not handled by the vehicle (must be ignored harmlessly)
#: what FTP requests name: the served files, a directory, a missing file, a path with a query
FTP_PATHS = (
    b"/etc/extras/component_general.json",
    b"etc/extras/parameters.json",
    b"@PARAM/param.pck?withdefaults=1",
    b"/etc/extras",
    b"/",
    b"/fs/microsd/log",
    b"../../etc/passwd",
)
#: MAV_CMD_INJECT_FAILURE's units: the served ones and two that are not (accelerometer, 105)
FAILURE_UNITS = (FAILURE_UNIT_SENSOR_GYRO, FAILURE_UNIT_SENSOR_GPS, FAILURE_UNIT_SYSTEM_MOTOR,
                 FAILURE_UNIT_SYSTEM_BATTERY, 1, 105)  # fmt: skip
UNHANDLED = ("ATTITUDE", "SYSTEM_TIME", "REQUEST_DATA_STREAM", "COMMAND_ACK", "STATUSTEXT")
CLASSES = {cls.msgname: cls for cls in mav.mavlink_map.values()}


def _f32(v: float) -> float:
    """``v`` rounded to float32 (what the wire carries); +-inf beyond its range."""
    if not math.isfinite(v):
        return v
    return float(np.float32(v)) if abs(v) <= F32_MAX else math.copysign(math.inf, v)


@dataclass
class Expect:
    """What must happen to a structured input whose outcome is known: the rejection ``reason``
    counter (``MavNode.rejection_counts``) goes up by at least one, and ``unchanged`` (a
    parameter name, "faults", "mission", "armed") is left as it was."""

    reason: str
    unchanged: tuple[str, ...] = ()
    note: str = ""


@dataclass
class Case:
    data: bytes
    source: str  # structured / raw / mutation / corpus
    expect: list[Expect] = field(default_factory=list)


# ---- structured generation -----------------------------------------------------------------
class Gen:
    """Builds datagrams of valid frames (client sysid 255, compid 190) with hostile fields."""

    def __init__(self, rng: random.Random, param_names: list[str]) -> None:
        self.rng = rng
        self.codec = Codec(255, 190)
        self.params = param_names

    def f(self, p_weird: float = 0.5, lo: float = -10.0, hi: float = 10.0) -> float:
        r = self.rng
        return r.choice(FLOATS) if r.random() < p_weird else r.uniform(lo, hi)

    def i(self, ftype: str) -> int:
        lo, hi = INT_RANGES[ftype]
        r = self.rng
        c = r.random()
        if c < 0.3:
            return r.choice((lo, hi, 0, 1, min(hi, 2), max(lo, -1)))
        if c < 0.6:
            return r.randint(max(lo, -5), min(hi, 300))
        return r.randint(lo, hi)

    def target(self) -> tuple[int, int]:
        r = self.rng
        c = r.random()
        if c < 0.8:
            return 1, r.choice((1, 1, 0))
        return r.choice(((0, 0), (2, 1), (255, 1), (1, 190), (1, 2)))

    def fill(self, name: str, **fixed: Any) -> Any:
        """A message of type ``name`` with every field not in ``fixed`` drawn at random."""
        cls = CLASSES[name]
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        kw: dict[str, Any] = {}
        for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
            if fname in fixed:
                kw[fname] = fixed[fname]
                continue
            n = lengths[fname]
            if ftype == "char":
                kw[fname] = self.text(n or 1)
            elif ftype in ("float", "double"):
                kw[fname] = [self.f() for _ in range(n)] if n else self.f()
            else:
                kw[fname] = [self.i(ftype) for _ in range(n)] if n else self.i(ftype)
        if "target_system" in kw and "target_system" not in fixed:
            ts, tc = self.target()
            kw["target_system"] = ts
            if "target_component" in kw:  # SET_MODE has none
                kw["target_component"] = tc
        elif "target" in kw and "target" not in fixed:  # MANUAL_CONTROL's target system
            kw["target"] = self.target()[0]
        return cls(**kw)

    def text(self, n: int) -> bytes:
        r = self.rng
        c = r.random()
        if c < 0.6 and self.params:
            s = r.choice(self.params).encode()
        elif c < 0.7:
            s = b""
        elif c < 0.8:
            s = b"\xff\xfe\x00junk\x80"
        else:
            s = bytes(r.randint(1, 255) for _ in range(r.randint(1, n)))
        return s[:n]

    def enc(self, *msgs: Any) -> bytes:
        out = b""
        for m in msgs:
            try:
                out += self.codec.encode(m)
            except ValueError:
                pass  # a field that does not fit its type: skip that message
        return out

    # one structured case ------------------------------------------------------------------
    def case(self) -> Case:
        r = self.rng
        kind = r.random()
        if kind < 0.45:
            return self.single()
        if kind < 0.55:
            return self.mission_upload()
        if kind < 0.65:
            return self.flight_sequence()
        if kind < 0.8:
            return self.known_bad()
        if kind < 0.9:
            return self.fault_inject()
        return Case(self.enc(self.fill(r.choice(UNHANDLED))), "structured")

    def single(self) -> Case:
        r = self.rng
        name = r.choice(HANDLED)
        fixed: dict[str, Any] = {}
        if name in ("COMMAND_LONG", "COMMAND_INT"):
            fixed["command"] = r.choice(KNOWN_COMMANDS) if r.random() < 0.85 else self.i("uint16_t")
            if r.random() < 0.5:
                fixed["confirmation" if name == "COMMAND_LONG" else "frame"] = r.choice((0, 1, 6))
            if fixed["command"] == MAV_CMD_INJECT_FAILURE and r.random() < 0.7:
                fixed["param1"] = float(r.choice(FAILURE_UNITS))  # unit, type (0-7), instance
                fixed["param2"] = float(r.randint(0, 8))
                fixed["param3"] = float(r.choice((0, 1, 2, 4, 255)))
        elif name == "PARAM_SET":
            fixed["param_type"] = r.choice((6, 9, 0, 255))
        elif name == "SET_POSITION_TARGET_LOCAL_NED":
            fixed["coordinate_frame"] = 1 if r.random() < 0.85 else self.i("uint8_t")
            fixed["type_mask"] = r.choice((2552, 3576, 0, 0xFFFF, 0x0DF8, self.i("uint16_t")))
        elif name == "SETUP_SIGNING" and r.random() < 0.7:
            fixed["secret_key"] = [0] * 32  # an all-zero key: signing stays off
        elif name.startswith("MISSION_") and "mission_type" in CLASSES[name].fieldnames:
            fixed["mission_type"] = (
                r.choice((0, 0, 0, 1, 2)) if r.random() < 0.9 else self.i("uint8_t")
            )
        elif name == "SET_MODE":
            fixed["base_mode"] = r.choice((1, 129, 0, self.i("uint8_t")))
            fixed["custom_mode"] = r.choice((*CUSTOM_MODES, self.i("uint32_t")))
        elif name == "FILE_TRANSFER_PROTOCOL" and r.random() < 0.8:
            fixed["payload"] = self.ftp_payload()
        return Case(self.enc(self.fill(name, **fixed)), "structured")

    def ftp_payload(self) -> list[int]:
        """A MAVLink FTP request: a real opcode (or any), session, size and offset, and a
        served path (or junk) as its data."""
        r = self.rng
        op = r.choice((*range(0, 17), 128, 129)) if r.random() < 0.9 else self.i("uint8_t")
        path = r.choice(FTP_PATHS) if r.random() < 0.8 else self.text(r.randint(1, 60))
        size = len(path) if r.random() < 0.7 else r.randint(0, 255)
        off = r.choice((0, 0, 239, 4000, r.randint(0, 2**32 - 1)))
        hdr = struct.pack("<HBBBBBBI", r.randint(0, 65535), r.choice((0, 0, 1, 255)), op, size,
                          0, 0, 0, off)  # fmt: skip
        return list((hdr + path).ljust(251, b"\0")[:251])

    def item(self, seq: int, int_frame: bool = True) -> Any:
        r = self.rng
        frame = r.choice((1, 3, 6, 0, 5, 6, 2, 11))
        cmd = r.choice((16, 16, 16, 22, 21, 20, 178, self.i("uint16_t")))
        name = "MISSION_ITEM_INT" if int_frame else "MISSION_ITEM"
        if int_frame:
            if frame in (0, 3, 5, 6):
                x = 473977420 + r.randint(-20000, 20000) if r.random() < 0.8 else self.i("int32_t")
                y = 85455940 + r.randint(-20000, 20000) if r.random() < 0.8 else self.i("int32_t")
            else:
                x = r.randint(-50000, 50000) if r.random() < 0.8 else self.i("int32_t")
                y = r.randint(-50000, 50000) if r.random() < 0.8 else self.i("int32_t")
        else:
            x, y = self.f(0.3, -5, 5), self.f(0.3, -5, 5)
        z = self.f(0.3, 0.5, 8.0) if frame not in (0, 5) else self.f(0.3, 489, 496)
        return CLASSES[name](
            1, 1, seq, frame, cmd, 0, 1, *(self.f(0.2) for _ in range(4)), x, y, z, 0
        )

    def mission_upload(self) -> Case:
        r = self.rng
        n = r.randint(1, 6)
        int_frame = r.random() < 0.8
        msgs = [CLASSES["MISSION_COUNT"](1, 1, n, 0)]
        msgs += [self.item(s, int_frame) for s in range(n)]
        if r.random() < 0.2:
            r.shuffle(msgs)
        if r.random() < 0.5:
            msgs.append(CLASSES["COMMAND_LONG"](1, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0))
        return Case(self.enc(*msgs), "structured")

    def flight_sequence(self) -> Case:
        r = self.rng
        C = CLASSES["COMMAND_LONG"]
        msgs: list[Any] = [CLASSES["HEARTBEAT"](6, 8, 0, 0, 4, 3)]
        msgs.append(C(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        step = r.random()
        if step < 0.3:
            alt = r.choice((math.nan, 490.0, 488.2, 1e9, -1e9, math.inf, 538.0, 600.0))
            msgs.append(C(1, 1, 22, 0, *([math.nan] * 6), alt))
        elif step < 0.6:
            sp = CLASSES["SET_POSITION_TARGET_LOCAL_NED"]
            tm = r.choice((2552, 3576, 0x0C3F, 0x0DC7, 0))
            vals = [self.f(0.3, -3, 3) for _ in range(11)]
            msgs.append(sp(0, 1, 1, 1, tm, *vals))
            msgs.append(C(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
        elif step < 0.8:
            msgs.append(C(1, 1, 176, 0, 1, r.choice((3, 4, 6, 7)), r.randint(0, 8), 0, 0, 0, 0))
        else:
            msgs.append(C(1, 1, r.choice((21, 300, 20)), 0, 0, 0, 0, 0, 0, 0, 0))
        if r.random() < 0.3:
            msgs.append(C(1, 1, 400, 0, 0, r.choice((0, 21196)), 0, 0, 0, 0, 0))
        return Case(self.enc(*msgs), "structured")

    def fault_inject(self) -> Case:
        r = self.rng
        inj = CLASSES["QFTC_FAULT_INJECT"]
        fields = inj.fieldnames
        kw: dict[str, Any] = {
            "target_system": 1,
            "target_component": 1,
            "request_id": r.randint(0, 65535),
            "channel": r.randint(0, 11),
            "fault_type": r.randint(0, 8),
        }
        for fname, ftype in zip(fields, inj.fieldtypes, strict=True):
            if fname in kw:
                continue
            if ftype == "float":
                kw[fname] = self.f(0.4, 0.0, 2.0)
            else:
                kw[fname] = r.randint(0, 2)
        msgs = [inj(**kw)]
        if r.random() < 0.3:
            ch = r.choice((255, r.randint(0, 12)))
            msgs.append(CLASSES["QFTC_FAULT_CLEAR"](1, 1, r.randint(0, 65535), ch))
        return Case(self.enc(*msgs), "structured")

    def known_bad(self) -> Case:
        """An input that must be refused, with what must (not) change."""
        r = self.rng
        c = r.randrange(7)
        if c == 0 and self.params:  # PARAM_SET with a value outside its spec
            name = r.choice(self.params)
            bad = r.choice((math.nan, math.inf, -math.inf, 1e30, -1e30))
            m = CLASSES["PARAM_SET"](1, 1, name.encode(), bad, 9)
            return Case(self.enc(m), "structured", [Expect("param", (name,), f"{name}={bad}")])
        if c == 1:  # an unknown command
            cmd = r.choice((183, 31000, 65535, 1, 42424))
            m = CLASSES["COMMAND_LONG"](1, 1, cmd, 0, *(self.f() for _ in range(7)))
            return Case(
                self.enc(m), "structured", [Expect("command_unsupported", ("armed",), str(cmd))]
            )
        if c == 2:  # addressed to another vehicle
            m = CLASSES["COMMAND_LONG"](2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            return Case(self.enc(m), "structured", [Expect("wrong_target", ("armed",))])
        if c == 3:  # a fault with a nonsensical value
            bad = r.choice(
                (
                    {"fault_type": 2, "fraction": r.choice((1.5, -0.1, math.nan, math.inf))},
                    {"fault_type": 1, "value": r.choice((math.nan, math.inf, -math.inf, 1e30))},
                    {"fault_type": 7, "hold_s": r.choice((0.0, -1.0, 1e-9, math.nan))},
                    {"fault_type": 1, "duration_s": r.choice((-1.0, 0.0, -math.inf))},
                    {"fault_type": 1, "start_s": r.choice((-5.0, math.inf))},
                    {"channel": r.randint(10, 255)},
                    {"fault_type": r.choice((0, 8, 200))},
                )
            )
            kw: dict[str, Any] = {
                "target_system": 1,
                "target_component": 1,
                "request_id": r.randint(0, 65535),
                "channel": r.randint(0, 9),
                "fault_type": 1,
                "value": 0.5,
                "fraction": 0.5,
                "rate": 0.1,
                "amplitude": 0.1,
                "mean": 0.0,
                "std": 0.1,
                "hold_s": 0.05,
                "start_s": math.nan,
                "duration_s": 1.0,
                "units": 0,
                "time_origin": 0,
            }
            kw.update(bad)
            m = CLASSES["QFTC_FAULT_INJECT"](**kw)
            return Case(
                self.enc(m), "structured", [Expect("fault_rejected", ("faults",), str(bad))]
            )
        if c == 4:  # a frame with a bad CRC
            data = bytearray(self.enc(self.fill("COMMAND_LONG", command=400)))
            data[-1] ^= 0x5A
            return Case(bytes(data), "structured", [Expect("frame_bad_crc", ("armed",))])
        if c == 5:  # an unknown message id (framed with a CRC it cannot check)
            data = bytearray(self.enc(self.fill("COMMAND_LONG", command=400)))
            data[7:10] = (53999).to_bytes(3, "little")
            return Case(bytes(data), "structured", [Expect("frame_any", ("armed",))])
        # a truncated frame
        data = self.enc(self.fill("PARAM_SET"))
        cut = r.randint(1, len(data) - 1)
        return Case(data[:cut], "structured", [Expect("frame_any", ())])


# ---- raw and mutated inputs ----------------------------------------------------------------
def _crc(frame: bytearray) -> None:
    """Recompute the CRC of one MAVLink 2 frame in place (unknown ids: left as it is)."""
    n = frame[1]
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    cls = mav.mavlink_map.get(msgid)
    if cls is None or len(frame) < 12 + n:
        return
    crc = mavutil.mavlink.x25crc(bytes(frame[1 : 10 + n]))
    crc.accumulate(struct.pack("B", cls.crc_extra))
    frame[10 + n : 12 + n] = struct.pack("<H", crc.crc)


def _frames(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of the MAVLink 2 frames at the start of ``data`` (stops at the first junk)."""
    out = []
    i = 0
    while i + 12 <= len(data) and data[i] == 0xFD:
        n = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        if i + n > len(data):
            break
        out.append((i, i + n))
        i += n
    return out


def raw_case(rng: random.Random, gen: Gen) -> Case:
    """Random bytes, or a structured frame broken on purpose."""
    c = rng.randrange(9)
    if c == 0:
        return Case(bytes(rng.randrange(256) for _ in range(rng.randint(0, 300))), "raw")
    base = bytearray(gen.single().data or b"\xfd")
    if c == 1:  # truncated
        return Case(bytes(base[: rng.randint(0, max(0, len(base) - 1))]), "raw")
    if c == 2:  # oversized: the length byte claims more than there is, or trailing junk
        if len(base) > 1:
            base[1] = rng.randint(base[1], 255)
        return Case(
            bytes(base + bytes(rng.randrange(256) for _ in range(rng.randint(0, 40)))), "raw"
        )
    if c == 3:  # bad CRC
        base[-1 - rng.randint(0, 1)] ^= 1 << rng.randrange(8)
        return Case(bytes(base), "raw")
    if c == 4 and len(base) >= 10:  # unknown message id, CRC left as it was or "fixed"
        base[7:10] = rng.randrange(1 << 24).to_bytes(3, "little")
        return Case(bytes(base), "raw")
    if c == 5:  # MAVLink 1 frame
        payload = bytes(rng.randrange(256) for _ in range(rng.randint(0, 40)))
        hdr = bytes([0xFE, len(payload), 0, 255, 190, rng.choice((0, 76, 11, 23))])
        return Case(hdr + payload + b"\x00\x00", "raw")
    if c == 6 and len(base) >= 10:  # "signed" with a junk signature
        base[2] |= 1
        return Case(bytes(base + bytes(rng.randrange(256) for _ in range(13))), "raw")
    if c == 7:  # many frames, one datagram (up to a large datagram)
        parts = b"".join(gen.single().data for _ in range(rng.randint(2, 40)))
        return Case(parts, "raw")
    # an empty payload with a valid CRC (MAVLink 2 zero truncation to length 0)
    if len(base) >= 12:
        base[1] = 0
        frame = bytearray(base[:12])
        _crc(frame)
        return Case(bytes(frame), "raw")
    return Case(bytes(base), "raw")


def mutate(rng: random.Random, data: bytes, corpus: list[bytes]) -> bytes:
    """One to four byte-level or payload-level mutations of ``data``."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(9)
        if op == 0 and b:  # bit flip
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1 and b:  # interesting byte
            b[rng.randrange(len(b))] = rng.choice((0, 1, 0x7F, 0x80, 0xFF, 0xFD, 0xFE))
        elif op == 2:  # insert
            i = rng.randint(0, len(b))
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        elif op == 3 and b:  # delete
            i = rng.randrange(len(b))
            del b[i : i + rng.randint(1, 8)]
        elif op == 4 and b:  # truncate
            del b[rng.randint(0, len(b) - 1) :]
        elif op == 5 and corpus:  # splice
            other = rng.choice(corpus)
            b = b[: rng.randint(0, len(b))] + other[rng.randint(0, len(other)) :]
        elif op in (6, 7, 8):  # payload mutation, then a valid CRC again
            fr = _frames(bytes(b))
            if not fr:
                continue
            s, e = rng.choice(fr)
            frame = bytearray(b[s:e])
            n = frame[1]
            if n == 0:
                continue
            j = 10 + rng.randrange(n)
            if op == 6:
                frame[j] = rng.randrange(256)
            elif op == 7 and n >= 4:  # a float32 field to NaN / inf / a huge value
                j = 10 + 4 * rng.randrange(n // 4)
                v = rng.choice((math.nan, math.inf, -math.inf, F32_MAX, 1e-45, -1.0))
                frame[j : j + 4] = struct.pack("<f", v)
            else:  # shorten the payload (zero truncation) and fix the length
                k = rng.randint(0, n - 1)
                del frame[10 + k : 10 + n]
                frame[1] = k
            _crc(frame)
            b[s:e] = frame
    return bytes(b[: lm_max()])


def lm_max() -> int:
    from link.udp import MAX_DATAGRAM

    return MAX_DATAGRAM
