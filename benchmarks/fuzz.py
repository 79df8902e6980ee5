"""Coverage-guided fuzzing of the vehicle's MAVLink input, in process, through the real path.

The target is a real :class:`firmware_sim.vehicle.core.SimVehicle` with its
:class:`firmware_sim.vehicle.mavlink.node.MavNode` and one UDP link bound on 127.0.0.1. Each
fuzz input is one UDP datagram, sent from a client socket to the vehicle's port; then
``node.poll()`` reads it and decodes and dispatches it exactly as in flight (``Codec.parse`` ->
``MavNode.handle``), the vehicle steps a few 1 ms ticks (``SimVehicle.tick``) and
``node.emit()`` sends the telemetry due. Nothing of the dispatch is reimplemented here.

Inputs come from three sources:

* **structured**: valid frames (correct CRC) of every message the vehicle handles, and of a few it
  does not, with fields drawn from NaN, +-inf, float32 extremes, denormals, out-of-range and
  boundary integers, wrong target system/component, unknown command ids, parameter names and
  enum values; plus multi-message datagrams (a whole mission upload, arm + takeoff, setpoints
  + OFFBOARD, fault injections) that drive the protocol state machines deep;
* **raw**: random bytes, truncated and oversized frames, bad CRCs, unknown message ids, MAVLink 1
  frames, signed frames with junk signatures;
* **mutation** (the coverage-guided part): byte-level mutations of inputs kept in the corpus
  (bit flips, interesting bytes, inserts, deletes, truncation, splicing), and payload mutations
  that re-compute the CRC so the mutated fields reach the handlers.

Coverage feedback is built in (``--engine builtin``, the default): coverage.py's C tracer (or,
without it, a ``sys.settrace`` function) records line arcs in the node, the codec, the vehicle,
the fault parser and the generated dialect module; an input that reaches an arc never seen
before is kept in the corpus and mutated further.
``--engine atheris`` runs the same target under libFuzzer's engine instead, if ``atheris`` is
installed (``pip install atheris``; optional, not a dependency of quadftc).

After every input the invariants are checked: no exception escaped (``poll``, ``tick``,
``emit``) and no handler raised (``handler_error``); the state, the estimate, the inputs and the
reference are finite; every parameter is finite and within its spec; every fault segment has
finite parameters within the parser's limits; every non-empty datagram was accounted for by the
codec (decoded or counted as rejected); and, for the structured inputs whose outcome is known
(e.g. a PARAM_SET with NaN, a fault with loe 1.5), the input was refused, the matching rejection
counter went up and the vehicle was left as it was. A violation is printed with the input (hex)
and counted as a crash.

Usage::

    python benchmarks/fuzz.py --seconds 300                 # the long run (docs/reliability.md)
    python benchmarks/fuzz.py --seconds 10 --seed 3 --json
    python benchmarks/fuzz.py --seconds 300 --engine atheris

It prints executions, executions/s, the lines of ``firmware_sim/vehicle/mavlink/`` and
``link/codec.py`` reached (of their executable lines), the corpus size, the rejections by
reason and the crashes found. Exit code 1 if any invariant was violated.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import random
import socket
import struct
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from types import CodeType
from typing import Any

import numpy as np
from pymavlink import mavutil

import link.codec
from firmware_sim.model.faults import MAX_MAGNITUDE, MIN_HOLD_S
from firmware_sim.sim.kernel import LOG_SLICES
from firmware_sim.vehicle.config import VehicleConfig
from firmware_sim.vehicle.core import SimVehicle
from firmware_sim.vehicle.limits import MAX_FAULT_SEGMENTS
from firmware_sim.vehicle.mavlink.faults import CHANNELS
from firmware_sim.vehicle.mavlink.node import HANDLED_MESSAGES, MavNode
from link.codec import Codec
from link.dialect import (
    FAILURE_UNIT_SENSOR_GPS,
    FAILURE_UNIT_SENSOR_GYRO,
    FAILURE_UNIT_SYSTEM_BATTERY,
    FAILURE_UNIT_SYSTEM_MOTOR,
    MAV_CMD_INJECT_FAILURE,
    MODULE_PATH,
    dialect,
)

mav = dialect()
ROOT = Path(__file__).resolve().parents[1]
CODEC_PATH = Path(link.codec.__file__).resolve()

#: files whose line arcs guide the fuzzer
VEHICLE_DIR = ROOT / "firmware_sim" / "vehicle"
TRACED = {
    *(str(p) for p in sorted(VEHICLE_DIR.rglob("*.py"))),  # the node, the vehicle, run resets
    str(ROOT / "firmware_sim" / "model" / "faults.py"),
    str(CODEC_PATH),
    str(Path(MODULE_PATH).resolve()),
}
#: files whose line coverage is reported: name -> (path, class or None for the whole file); a
#: folder's figure is that of all its files
REPORTED: dict[str, tuple[Path, str | None]] = {
    "firmware_sim/vehicle/mavlink/": (VEHICLE_DIR / "mavlink", None),
    "link/codec.py": (CODEC_PATH, None),
    "link/codec.py Codec": (CODEC_PATH, "Codec"),
}
#: codec counters that account for a received datagram (decoded or rejected)
ACCOUNT_KEYS = tuple(k for k in Codec.STAT_KEYS if k != "encoded")
TICKS_PER_INPUT = 2
#: every this many inputs, the ticks and the telemetry after the input are traced too
FULL_TRACE_EVERY = 50
#: rebuild the vehicle after this many inputs (fault tables and missions grow)
REBUILD_EVERY = 4000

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


# ---- coverage ------------------------------------------------------------------------------
class ArcTracer:
    """Line arcs (previous line, line) per traced file, via ``sys.settrace``."""

    def __init__(self, files: set[str]) -> None:
        self.files = files
        self.arcs: set[tuple[str, int, int]] = set()
        self.lines: dict[str, set[int]] = {f: set() for f in files}
        self._new = 0

    def _global(self, frame: Any, event: str, arg: Any) -> Any:
        fn = frame.f_code.co_filename
        if fn not in self.files:
            return None
        lines = self.lines[fn]
        arcs = self.arcs
        prev = [frame.f_lineno]

        def local(frame: Any, event: str, arg: Any) -> Any:
            if event == "line":
                ln = frame.f_lineno
                key = (fn, prev[0], ln)
                if key not in arcs:
                    arcs.add(key)
                    lines.add(ln)
                    self._new += 1
                prev[0] = ln
            return local

        return local

    def reset(self) -> None:
        """Zero the count of new arcs (:attr:`new`)."""
        self._new = 0

    @property
    def new(self) -> int:
        """Arcs first seen since :meth:`reset`."""
        return self._new

    def start(self) -> None:
        sys.settrace(self._global)

    def stop(self) -> None:
        sys.settrace(None)


class CArcTracer:
    """:class:`ArcTracer`'s arcs recorded by coverage.py's C tracer (``coverage.tracer.CTracer``,
    the one ``coverage run --branch`` uses; about ten times cheaper per traced line than a
    Python ``settrace`` function). It records arcs as coverage.py packs them (two line numbers
    in one integer, negative for a code object's entry and exit); :attr:`lines` unpacks them.
    coverage.py documents no API for driving its tracer alone: :func:`arc_tracer` falls back
    to :class:`ArcTracer` when this one cannot be set up."""

    def __init__(self, files: set[str]) -> None:
        from coverage.tracer import CFileDisposition, CTracer

        def disposition(filename: str) -> Any:
            d = CFileDisposition()
            d.original_filename = d.canonical_filename = filename
            d.trace = filename in files
            d.source_filename = filename if d.trace else None
            d.reason, d.file_tracer, d.has_dynamic_filename = "", None, False
            return d

        self.files = files
        self.data: dict[str, set[int]] = {}
        tracer = CTracer()
        tracer.data = self.data
        tracer.lock_data = tracer.unlock_data = lambda: None
        tracer.trace_arcs = True
        tracer.should_trace = lambda filename, _frame: disposition(filename)
        tracer.should_trace_cache = {}
        tracer.warn = lambda msg, slug=None: print(f"coverage: {msg}", file=sys.stderr)
        for name in ("concur_id_func", "check_include", "should_start_context", "switch_context"):
            setattr(tracer, name, None)
        tracer.file_tracers = {}
        tracer.disable_plugin = None
        self._tracer = tracer
        self._seen = 0

    def _count(self) -> int:
        return sum(len(arcs) for arcs in self.data.values())

    def reset(self) -> None:
        """Zero the count of new arcs (:attr:`new`)."""
        self._seen = self._count()

    @property
    def new(self) -> int:
        """Arcs first seen since :meth:`reset`."""
        return self._count() - self._seen

    @property
    def arcs(self) -> set[tuple[str, int]]:
        """Every arc seen (file, packed arc)."""
        return {(f, a) for f, arcs in self.data.items() for a in arcs}

    @property
    def lines(self) -> dict[str, set[int]]:
        """Lines reached per traced file (both ends of every arc, entries and exits left out)."""
        out: dict[str, set[int]] = {f: set() for f in self.files}
        for f, arcs in self.data.items():
            for arc in arcs:
                out[f].update(line for line in _unpack(arc) if line > 0)
        return out

    def start(self) -> None:
        self._tracer.start()

    def stop(self) -> None:
        self._tracer.stop()


def _unpack(arc: int | tuple[int, int]) -> tuple[int, int]:
    """An arc as coverage.py's C tracer records it: a pair of line numbers (before 7.x) or both
    packed in one integer, 28 bits each, bits 56 and 57 their signs (tracer.c's
    ``CTracer_record_pair``)."""
    if isinstance(arc, tuple):
        return arc
    first, second = arc & 0xFFFFFFF, (arc >> 28) & 0xFFFFFFF
    return (-first if arc & (1 << 56) else first, -second if arc & (1 << 57) else second)


def _probe() -> int:
    return 1


def arc_tracer(files: set[str]) -> ArcTracer | CArcTracer:
    """coverage.py's C tracer if it is installed and can be set up, else the Python one."""
    try:
        tracer = CArcTracer(files)
        probe = CArcTracer({__file__})
        probe.start()
        _probe()
        probe.stop()
        if not probe.data:
            raise RuntimeError("the C tracer recorded nothing")
        return tracer
    except Exception as e:  # not installed, or its internals moved
        print(
            f"fuzz: coverage.py's C tracer unavailable ({e!r}); the Python tracer is slower",
            file=sys.stderr,
        )
        return ArcTracer(files)


def executable_lines(path: Path, cls: str | None = None) -> set[int]:
    """Line numbers that hold code of functions and methods in ``path`` (from the compiled code
    objects; the module's and the classes' own bodies run at import, before any input, so no
    input can reach them); with ``cls``, only those inside that top-level class."""
    import ast

    src = path.read_text()
    code = compile(src, str(path), "exec")
    span = (0, 1 << 30)
    if cls is not None:
        node = next(n for n in ast.parse(src).body if isinstance(n, ast.ClassDef) and n.name == cls)
        span = (node.lineno, node.end_lineno or node.lineno)
    out: set[int] = set()
    todo: list[CodeType] = [code]
    while todo:
        c = todo.pop()
        if c.co_flags & inspect.CO_OPTIMIZED:  # a function's code
            out.update(ln for _, _, ln in c.co_lines() if ln is not None)
        todo.extend(k for k in c.co_consts if isinstance(k, CodeType))
    return {ln for ln in out if span[0] <= ln <= span[1]}


# ---- the target ----------------------------------------------------------------------------
class Target:
    """A real vehicle and node with one UDP link on 127.0.0.1, and a client socket."""

    def __init__(
        self, log_dir: Path | None = None, capture: bool = False, rebuild: bool = True
    ) -> None:
        self.log_dir = log_dir
        #: rebuild the vehicle every REBUILD_EVERY inputs or when its fault table is nearly full
        self.auto_rebuild = rebuild
        #: keep the vehicle's replies (decoded) in :attr:`received` instead of dropping them
        self.capture = capture
        self.received: list[Any] = []
        self._rx = Codec(255, 190)
        self._tx = Codec(255, 190)
        self.client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client.bind(("127.0.0.1", 0))
        self.client.setblocking(False)
        self.client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.veh: SimVehicle | None = None
        self.node: MavNode | None = None
        self.handler_errors: list[dict[str, Any]] = []
        self.rebuilds = 0
        #: inputs the node dropped unparsed (a receive backlog overflowed)
        self.dropped = 0
        self.totals: Counter[str] = Counter()  # rejections of the vehicles already rebuilt
        self.build()

    def build(self) -> None:
        if self.veh is not None:
            self.totals.update(self.node.rejection_counts())
            self.veh.close()
            self.rebuilds += 1
        cfg = VehicleConfig(
            speed=0.0,
            gcs_udp=self.client.getsockname(),
            bind_gcs=("127.0.0.1", 0),
            api_udp=None,
            bind_api=None,
            log_dir=self.log_dir,
        )
        veh = SimVehicle(cfg)
        node = MavNode(veh)
        veh.attach_node(node)
        record = veh.event

        def event(name: str, /, **fields: Any) -> None:
            if name == "handler_error":
                self.handler_errors.append(fields)
            record(name, **fields)

        veh.event = event  # type: ignore[method-assign]  # observe, then log as usual
        veh.params.set("SYS_FAILURE_EN", 1)
        self.veh, self.node = veh, node
        self.port = node.ports["GCS"]
        self.n_inputs = 0
        self._faults_checked = 0
        self._expect_seen: set[bytes] = set()
        veh.tick()

    def close(self) -> None:
        if self.veh is not None:
            self.totals.update(self.node.rejection_counts())
            self.veh.close()
            self.veh = None
        self.client.close()

    def rejection_totals(self) -> Counter[str]:
        out = Counter(self.totals)
        if self.node is not None:
            out.update(self.node.rejection_counts())
        return out

    def _snapshot(self) -> dict[str, Any]:
        veh, node = self.veh, self.node
        return {
            "codec": sum(lk.codec.stats[k] for lk in node.links for k in ACCOUNT_KEYS),
            "codecs": [lk.codec for lk in node.links],  # objects, not ids (ids are reused)
            "dropped": getattr(node, "rx_stats", {}).get("dropped", 0),
            "rej": dict(node.rejection_counts()),
            "params": dict(veh.params.values),
            "faults": veh.sim.faults[0].n,
            "armed": veh.armed,
        }

    def run(self, case: Case, tracer: ArcTracer | None = None, full: bool = False) -> list[str]:
        """Feed one datagram through the real path; returns the invariant violations. The
        ``tracer`` (if any) records coverage while the node receives and handles the input
        (``full``: also while the vehicle ticks and emits)."""
        veh, node = self.veh, self.node
        before = self._snapshot()
        n_err = len(self.handler_errors)
        problems: list[str] = []
        mid = None
        try:
            self.client.sendto(case.data, self.port)
        except OSError as e:  # e.g. an empty datagram is fine; a too-long one is not sent
            problems.append(f"send failed: {e!r}") if len(case.data) <= lm_max() else None
        try:
            if tracer is not None:
                tracer.start()
            try:
                node.poll()
                for _ in range(100):  # what the budget left in the backlog (slow when traced)
                    if not getattr(node, "rx_backlog", 0):
                        break
                    node.poll()
            finally:
                if tracer is not None and not full:
                    tracer.stop()
            mid = self._snapshot()  # what the input did, before the ticks act on their own
            try:
                for _ in range(TICKS_PER_INPUT):
                    veh.tick()
                node.emit()
            finally:
                if tracer is not None and full:
                    tracer.stop()
        except Exception as e:
            problems.append(f"exception escaped: {e!r}")
        self._drain()
        if len(self.handler_errors) > n_err:
            problems += [f"handler raised: {h}" for h in self.handler_errors[n_err:]]
        problems += self.check_state()
        after = mid or self._snapshot()
        if (
            case.data
            # (SETUP_SIGNING replaces the codecs, and their counters with them)
            and all(a is b for a, b in zip(after["codecs"], before["codecs"], strict=True))
            and after["codec"] == before["codec"]
            and after["dropped"] == before["dropped"]
        ):
            problems.append("datagram not accounted for by the codec")
        if after["dropped"] > before["dropped"]:
            self.dropped += 1  # a receive backlog overflowed (flood protection): never parsed
        elif case.expect:
            # the same bytes again are a retransmission: acknowledged again, not re-counted
            repeat = case.data in self._expect_seen
            self._expect_seen.add(case.data)
            for ex in case.expect:
                problems += self._check_expect(ex, before, after, count=not repeat)
        self.n_inputs += 1
        if node.key is not None:  # a fuzzed SETUP_SIGNING turned signing on: turn it off
            problems += self._signing_off()
        full = veh.sim.faults[0].n >= MAX_FAULT_SEGMENTS - 8
        if self.auto_rebuild and (self.n_inputs >= REBUILD_EVERY or full):
            self.build()
        return problems

    def _signing_off(self) -> list[str]:
        """Send SETUP_SIGNING with an all-zero key, signed with the vehicle's current key,
        through the same path (the vehicle must be disarmed: disarm it first, forced)."""
        veh, node = self.veh, self.node
        c = Codec(255, 190, signing_key=node.key)
        msgs = [
            CLASSES["COMMAND_LONG"](1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
            CLASSES["SETUP_SIGNING"](1, 1, [0] * 32, 0),
        ]
        self.client.sendto(b"".join(c.encode(m) for m in msgs), self.port)
        node.poll()
        veh.tick()
        node.emit()
        self._drain()
        if node.key is not None:
            self.build()
            return ["a signed SETUP_SIGNING with a zero key did not turn signing off"]
        return []

    def _drain(self) -> None:
        while True:
            try:
                data = self.client.recv(70000)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if self.capture:
                self.received.extend(self._rx.parse(data))

    def send(self, *msgs: Any, expect: list[Expect] | None = None) -> list[str]:
        """Encode ``msgs`` (client 255/190) into one datagram and :meth:`run` it; the replies
        are in :attr:`received` when capturing."""
        data = b"".join(self._tx.encode(m) for m in msgs)
        return self.run(Case(data, "test", list(expect or [])))

    def replies(self, name: str) -> list[Any]:
        """Captured replies of type ``name`` (and forget them)."""
        out = [m for m in self.received if m.get_type() == name]
        self.received = [m for m in self.received if m.get_type() != name]
        return out

    def _check_expect(self, ex: Expect, before: dict, after: dict, count: bool = True) -> list[str]:
        out = []
        rb, ra = before["rej"], after["rej"]
        if ex.reason == "param":
            grew = any(ra.get(k, 0) > rb.get(k, 0) for k in ra if k.startswith("param_"))
        elif ex.reason == "frame_any":
            grew = any(ra.get(k, 0) > rb.get(k, 0) for k in ra if k.startswith("frame_"))
        else:
            grew = ra.get(ex.reason, 0) > rb.get(ex.reason, 0)
        if count and not grew:
            out.append(f"expected a {ex.reason} rejection ({ex.note}); counters {ra}")
        for what in ex.unchanged:
            if what == "faults" and after["faults"] != before["faults"]:
                out.append(f"a refused fault was injected ({ex.note})")
            elif what == "armed" and after["armed"] != before["armed"]:
                out.append(f"a refused input changed the armed state ({ex.note})")
            elif what in before["params"] and after["params"][what] != before["params"][what]:
                out.append(f"a refused PARAM_SET changed {what} ({ex.note})")
        return out

    def check_state(self) -> list[str]:
        """The vehicle-wide invariants (see the module docstring)."""
        veh = self.veh
        sim = veh.sim
        out = []
        for name, arr in (
            ("state", sim.x[0]),
            ("estimate", sim.est[0]),
            ("observer state", sim.obs_state[0]),
            ("reference", veh.ref_row),
        ):
            if not np.isfinite(arr).all():
                out.append(f"non-finite {name} left in the loop (failsafe {veh.failsafe})")
        # the last step's inputs may be non-finite only if that step tripped the failsafe
        # (motors off; a fault can make the observer diverge, which is what it is for)
        u = veh.last_row[LOG_SLICES["u_cmd"].start : LOG_SLICES["u"].stop]
        if not np.isfinite(u).all() and (veh.failsafe is None or veh.armed):
            out.append(f"non-finite input without the failsafe (armed {veh.armed})")
        for spec in veh.params.specs:
            v = veh.params[spec.name]
            if spec.readonly:
                continue
            if not (math.isfinite(v) and spec.min <= v <= spec.max):
                out.append(f"parameter {spec.name} = {v} outside [{spec.min}, {spec.max}]")
        segs = sim.faults[0].segments
        if len(segs) < self._faults_checked:
            self._faults_checked = 0
        for i in range(self._faults_checked, len(segs)):  # segments never change but end_s
            s = segs[i]
            vals = (s.value, s.fraction, s.rate, s.amplitude, s.mean, s.std, s.hold_s, s.start_s)
            if not all(math.isfinite(v) for v in vals) or math.isnan(s.end_s):
                out.append(f"fault #{i} has a non-finite field: {s}")
            elif not 0.0 <= s.fraction <= 1.0 or max(map(abs, vals[:6])) > MAX_MAGNITUDE:
                out.append(f"fault #{i} out of bounds: {s}")
            elif s.kind == "noise" and s.hold_s < MIN_HOLD_S:
                out.append(f"fault #{i} hold below {MIN_HOLD_S}: {s}")
            elif s.channel not in CHANNELS:
                out.append(f"fault #{i} on an unknown channel: {s}")
        self._faults_checked = len(segs)
        return out

    def fly(self, ticks: int, tracer: ArcTracer | None = None) -> list[str]:
        """Step ``ticks`` ticks without input (missions, takeoffs and failsafes play out), then
        emit the telemetry (traced, if a tracer is given); returns the invariant violations."""
        out = []
        try:
            for _ in range(ticks):
                self.veh.tick()
            if tracer is not None:
                tracer.start()
            try:
                self.node.emit()
            finally:
                if tracer is not None:
                    tracer.stop()
        except Exception as e:
            out.append(f"exception escaped: {e!r}")
        self._drain()
        return out + self.check_state()


# ---- the fuzz loop -------------------------------------------------------------------------
@dataclass
class Report:
    executions: int = 0
    seconds: float = 0.0
    by_source: Counter[str] = field(default_factory=Counter)
    crashes: list[dict[str, str]] = field(default_factory=list)
    corpus: int = 0
    arcs: int = 0
    coverage: dict[str, tuple[int, int]] = field(default_factory=dict)
    rejections: dict[str, int] = field(default_factory=dict)
    rebuilds: int = 0
    dropped: int = 0
    engine: str = "builtin"

    def as_dict(self) -> dict[str, Any]:
        return {
            "engine": self.engine,
            "executions": self.executions,
            "seconds": round(self.seconds, 2),
            "executions_per_s": round(self.executions / self.seconds, 1) if self.seconds else 0,
            "inputs_by_source": dict(self.by_source),
            "corpus": self.corpus,
            "arcs": self.arcs,
            "coverage": {
                k: {"lines": a, "of": b, "percent": round(100.0 * a / b, 1)}
                for k, (a, b) in self.coverage.items()
            },
            "rejections": dict(sorted(self.rejections.items(), key=lambda kv: -kv[1])),
            "crashes": len(self.crashes),
            "distinct_crashes": len({_signature(c["problems"]) for c in self.crashes}),
            "crash_examples": self.crashes[:10],
            "vehicle_rebuilds": self.rebuilds,
            "dropped_by_poll_budget": self.dropped,
        }


def _signature(problems: str) -> str:
    """A violation without its numbers, to count distinct ones."""
    import re

    return re.sub(r"(?<![A-Za-z_])[-+]?\d[\d.e+-]*|'[^']*'", "#", problems)[:200]


def fuzz(
    seconds: float | None = None,
    max_execs: int | None = None,
    seed: int = 0,
    target: Target | None = None,
    coverage: bool = True,
) -> Report:
    """Run the built-in coverage-guided loop for ``seconds`` of wall time or ``max_execs``
    inputs, whichever ends first. Returns the :class:`Report` (crashes: invariant violations,
    each with the input in hex)."""
    rng = random.Random(seed)
    own = target is None
    tg = target or Target()
    gen = Gen(rng, [s.name for s in tg.veh.params.specs])
    tracer = arc_tracer(TRACED) if coverage else None
    rep = Report()
    corpus: list[bytes] = []
    t0 = time.perf_counter()
    t_end = t0 + seconds if seconds is not None else math.inf
    n_max = max_execs if max_execs is not None else 2**62
    try:
        while rep.executions < n_max and time.perf_counter() < t_end:
            c = rng.random()
            if not corpus or c < 0.35:
                case = gen.case()
            elif c < 0.5:
                case = raw_case(rng, gen)
            else:
                case = Case(mutate(rng, rng.choice(corpus), corpus), "mutation")
            if tracer is not None:
                tracer.reset()
            problems = tg.run(case, tracer, full=rep.executions % FULL_TRACE_EVERY == 0)
            new = tracer.new if tracer is not None else 0
            rep.executions += 1
            rep.by_source[case.source] += 1
            if new and len(corpus) < 20000:
                corpus.append(case.data)
            if problems:
                rep.crashes.append({"input_hex": case.data.hex(), "problems": "; ".join(problems)})
                if len(rep.crashes) <= 5:
                    print(f"VIOLATION {problems} input {case.data.hex()}", file=sys.stderr)
                tg.build()  # a fresh vehicle: the next input must not inherit the bad state
            if rep.executions % 2000 == 0:  # let flights, missions and failsafes play out
                problems = tg.fly(500, tracer)
                if problems:
                    rep.crashes.append(
                        {"input_hex": "(after 500 ticks)", "problems": str(problems)}
                    )
    finally:
        rep.seconds = time.perf_counter() - t0
        rep.corpus = len(corpus)
        rep.rejections = dict(tg.rejection_totals())
        rep.rebuilds = tg.rebuilds
        rep.dropped = tg.dropped
        if tracer is not None:
            rep.arcs = len(tracer.arcs)
            for name, (path, cls) in REPORTED.items():
                hit = total = 0
                for f in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
                    ex = executable_lines(f, cls)
                    hit, total = hit + len(tracer.lines[str(f)] & ex), total + len(ex)
                rep.coverage[name] = (hit, total)
        if own:
            tg.close()
    return rep


def fuzz_atheris(seconds: float, seed: int) -> int:
    """The same target under atheris (libFuzzer); prints its own figures, then ours."""
    import atheris

    tg = Target()
    gen = Gen(random.Random(seed), [s.name for s in tg.veh.params.specs])
    crashes: list[str] = []

    def one(data: bytes) -> None:
        # first byte: 0-63 a structured case seeded by the rest, else the bytes as they are
        if data and data[0] < 64:
            gen.rng.seed(data[1:])
            case = gen.case()
        else:
            case = Case(data[1:], "atheris")
        problems = tg.run(case)
        if problems:
            crashes.append(case.data.hex())
            raise RuntimeError(f"invariant violated: {problems}")

    atheris.instrument_all()
    atheris.Setup(
        [sys.argv[0], f"-max_total_time={int(seconds)}", f"-seed={seed}", "-print_final_stats=1"],
        one,
    )
    try:
        atheris.Fuzz()
    finally:
        print(json.dumps({"rejections": dict(tg.rejection_totals()), "crashes": len(crashes)}))
    return 0


def _print(rep: Report) -> None:
    d = rep.as_dict()
    print(f"engine          {d['engine']}")
    print(f"executions      {d['executions']} in {d['seconds']} s ({d['executions_per_s']}/s)")
    print(f"inputs          {d['inputs_by_source']}")
    print(f"corpus          {d['corpus']} inputs kept, {d['arcs']} arcs")
    for k, v in d["coverage"].items():
        print(f"coverage        {k}: {v['lines']} of {v['of']} lines ({v['percent']} %)")
    print(f"vehicle rebuilt {d['vehicle_rebuilds']} times")
    print(f"dropped         {d['dropped_by_poll_budget']} inputs unparsed (receive backlog full)")
    print("rejections:")
    for k, v in d["rejections"].items():
        print(f"  {k:28} {v}")
    print(f"crashes         {d['crashes']} ({d['distinct_crashes']} distinct)")
    for c in d["crash_examples"]:
        print(f"  {c['problems']}\n    input {c['input_hex'][:200]}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="wall time to fuzz [s]")
    ap.add_argument("--max-execs", type=int, default=None, help="stop after this many inputs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--engine", choices=("builtin", "atheris"), default="builtin")
    ap.add_argument("--no-coverage", action="store_true", help="builtin: no tracer (faster)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.engine == "atheris":
        return fuzz_atheris(a.seconds, a.seed)
    rep = fuzz(a.seconds, a.max_execs, a.seed, coverage=not a.no_coverage)
    if a.json:
        print(json.dumps(rep.as_dict(), indent=2))
    else:
        _print(rep)
    return 1 if rep.crashes else 0


if __name__ == "__main__":
    raise SystemExit(main())
