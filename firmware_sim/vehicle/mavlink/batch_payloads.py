"""The high-rate telemetry of a whole batch packed at once, without a message object per vehicle.

ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and GLOBAL_POSITION_INT (50 Hz on every link
at PX4's rates) and HIL_STATE_QUATERNION (the ground truth, 25 Hz on the API link) come from the
vehicle's state alone. :class:`BatchPayloads` packs each of them for every vehicle of a
simulation the first time one of its vehicles sends it at a tick: the fields of each row from
:mod:`~firmware_sim.vehicle.mavlink.state_frames`' conversions (the geodetic position for all
rows at once), packed by the message class's own ``struct`` format into a
:class:`~link.codec.Payload`, which the codec frames as it frames the message. A row whose
figures the message cannot carry (an integer field out of range or not finite, a float beyond
float32's) gets None, and its vehicle builds the message as before, so that a state out of
bounds is reported as before (``MavNode._encode_each``).

The rows are computed as the per-vehicle builders compute them (``Streams``,
``flight_messages``): the same operations in the same order, so the same bytes (tested for
every row, signed and unsigned).
"""

from __future__ import annotations

import math
import struct
import weakref
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from firmware_sim.vehicle.mavlink.state_frames import StateFrames, state_frames
from link import frames
from link.codec import Payload, trimmed
from link.dialect import (
    MAVLINK_MSG_ID_ATTITUDE,
    MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
    MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    dialect,
)

mav = dialect()


def _geo(sf: StateFrames, home: tuple[float, float, float]) -> list[tuple[float, ...]]:
    """(lat [deg], lon [deg], alt [m]) of every row, through :func:`link.frames.ned_to_global`
    on arrays (the per-vehicle builders call it on a row's figures alone: the same operations)."""
    lat, lon, alt = frames.ned_to_global(*sf.position, *home)
    columns = [np.asarray(v, dtype=float).reshape(-1).tolist() for v in (lat, lon, alt)]
    return list(zip(*columns, strict=True))


def _each(row: Callable[..., tuple], inputs: Iterable[tuple]) -> list[tuple | None]:
    """``row(*args)`` for each ``args`` of ``inputs``; None where it raises ValueError or
    OverflowError (``round`` of a figure that is not finite)."""
    out: list[tuple | None] = []
    for args in inputs:
        try:
            out.append(row(*args))
        except (ValueError, OverflowError):
            out.append(None)
    return out


def _attitude(sf: StateFrames, t: float, _home: Any) -> list[tuple | None]:
    ms = round(t * 1000.0)
    return [(ms, *att) for att in sf.attitude]


def _attitude_quaternion(sf: StateFrames, t: float, _home: Any) -> list[tuple | None]:
    ms = round(t * 1000.0)
    return [
        (ms, *quat, p, q, r, 0.0, 0.0, 0.0, 0.0)
        for quat, (_roll, _pitch, _yaw, p, q, r) in zip(sf.quaternion, sf.attitude, strict=True)
    ]


def _local_position_ned(sf: StateFrames, t: float, _home: Any) -> list[tuple | None]:
    ms = round(t * 1000.0)
    return [(ms, *ned) for ned in sf.ned]


def _global_position_int(
    sf: StateFrames, t: float, home: tuple[float, float, float]
) -> list[tuple | None]:
    ms = round(t * 1000.0)
    alt0 = home[2]

    def row(geo: tuple[float, ...], ned: tuple[float, ...], att: tuple[float, ...]) -> tuple:
        lat, lon, alt = geo
        return (
            ms,
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000.0),
            round((alt - alt0) * 1000.0),
            round(ned[3] * 100),
            round(ned[4] * 100),
            round(ned[5] * 100),
            round(math.degrees(att[2]) * 100.0) % 36000,
        )

    return _each(row, zip(_geo(sf, home), sf.ned, sf.attitude, strict=True))


def _hil_state_quaternion(
    sf: StateFrames, t: float, home: tuple[float, float, float]
) -> list[tuple | None]:
    us = round(t * 1e6)

    def row(
        geo: tuple[float, ...],
        ned: tuple[float, ...],
        att: tuple[float, ...],
        quat: tuple[float, ...],
    ) -> tuple:
        lat, lon, alt = geo
        vn, ve, vd = ned[3:]
        gs = round(math.hypot(vn, ve) * 100.0)
        return (
            us, *quat, att[3], att[4], att[5],
            round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0),
            round(vn * 100.0), round(ve * 100.0), round(vd * 100.0), gs, gs, 0, 0, -1000,
        )  # fmt: skip

    return _each(row, zip(_geo(sf, home), sf.ned, sf.attitude, sf.quaternion, strict=True))


def pack_rows(cls: Any, rows: list[tuple | None]) -> list[Payload | None]:
    """The payloads of message class ``cls`` from rows of its fields in wire order (arrays
    flattened): each packed by the class's own ``struct`` format, its trailing zeros cut. A row
    that is None, or that the format cannot carry (an integer out of its type's range, a float
    beyond float32's), gives None."""
    pack = cls.unpacker.pack
    out: list[Payload | None] = []
    for row in rows:
        try:
            out.append(None if row is None else Payload(cls, trimmed(pack(*row))))
        except (struct.error, OverflowError):
            out.append(None)
    return out


#: message id -> (its class, the fields of every row in wire order from the conversions, the sim
#: time [s] and the vehicle's home (lat [deg], lon [deg], alt [m])); the messages packed per batch
BATCHED: dict[int, tuple[Any, Callable[[StateFrames, float, Any], list[tuple | None]]]] = {
    MAVLINK_MSG_ID_ATTITUDE: (mav.MAVLink_attitude_message, _attitude),
    MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (
        mav.MAVLink_attitude_quaternion_message,
        _attitude_quaternion,
    ),
    MAVLINK_MSG_ID_LOCAL_POSITION_NED: (
        mav.MAVLink_local_position_ned_message,
        _local_position_ned,
    ),
    MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (
        mav.MAVLink_global_position_int_message,
        _global_position_int,
    ),
    MAVLINK_MSG_ID_HIL_STATE_QUATERNION: (
        mav.MAVLink_hil_state_quaternion_message,
        _hil_state_quaternion,
    ),
}
#: the messages whose fields depend on the vehicle's home
_BY_HOME = frozenset({MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MAVLINK_MSG_ID_HIL_STATE_QUATERNION})
for _cls, _fields in BATCHED.values():  # the rows are in the constructor's order: the wire's
    if list(_cls.ordered_fieldnames) != list(_cls.fieldnames):  # pragma: no cover - dialect
        raise ImportError(f"{_cls.msgname}: its wire order is not its fields' order")


class BatchPayloads:
    """The packed payloads of one simulation's vehicles at its tick ``k``, by message (and home
    where the message depends on it), packed when first asked."""

    def __init__(self) -> None:
        self.k = -1
        self._packed: dict[tuple[int, Any], list[Payload | None]] = {}

    def get(self, sf: StateFrames, mid: int, row: int, t: float, home: Any) -> Payload | None:
        """Row ``row``'s payload of message ``mid`` (one of :data:`BATCHED`) at time ``t``
        [s], or None where its figures do not fit the message; ``sf`` (the batch's
        conversions) is brought to the simulation's tick first."""
        sf.refresh()
        if self.k != sf.k:
            self._packed.clear()
            self.k = sf.k
        key = (mid, home if mid in _BY_HOME else None)
        rows = self._packed.get(key)
        if rows is None:
            cls, fields = BATCHED[mid]
            rows = self._packed[key] = pack_rows(cls, fields(sf, t, home))
        return rows[row]


_BY_SIM: weakref.WeakKeyDictionary[Any, BatchPayloads] = weakref.WeakKeyDictionary()


def batch_of(sim: Any) -> tuple[StateFrames, BatchPayloads, int]:
    """(the conversions, the packed payloads, the row) of the vehicle flying ``sim``: its
    batch's and its index for a member of a batch, its own and row 0 for a lone simulation.
    A vehicle may keep them while it flies ``sim``; :meth:`BatchPayloads.get` refreshes."""
    sf, row = state_frames(sim)
    found = _BY_SIM.get(sf.sim)
    if found is None:
        found = _BY_SIM[sf.sim] = BatchPayloads()
    return sf, found, row
