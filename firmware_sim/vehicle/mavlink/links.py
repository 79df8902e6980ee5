"""One link of the vehicle's node (its transport, codec, stream intervals and receive backlogs),
and what the node's handlers may ask of the node that owns the links.

Each handler (:mod:`.receiver`, :mod:`.streams`, :mod:`.commands`, ...) holds the node as a
:class:`Node`: everything it sends goes through the node's ``reply`` / ``broadcast``, every
input it refuses is counted by the node's ``reject``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any, Protocol

from firmware_sim.vehicle.core import SimVehicle
from link.codec import Codec
from link.transport import Transport
from link.udp import UdpEndpoint

#: a repeated command or fault request within this many seconds is a retransmission, answered
#: again with the first answer [s]
RETX_WINDOW_S = 10.0


class StreamIntervals(dict[int, int]):
    """A link's stream intervals, msgid -> ticks between sends (0 = off), counting its changes
    (:attr:`version`), so the telemetry's per-tick schedule is rebuilt only after one."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.version = 0

    def __setitem__(self, key: int, value: int) -> None:
        super().__setitem__(key, value)
        self.version += 1

    def __delitem__(self, key: int) -> None:
        super().__delitem__(key)
        self.version += 1

    def clear(self) -> None:
        super().clear()
        self.version += 1

    def pop(self, *args: Any) -> Any:
        self.version += 1
        return super().pop(*args)

    def popitem(self) -> tuple[int, int]:
        self.version += 1
        return super().popitem()

    def setdefault(self, key: int, default: int = 0) -> int:
        self.version += 1
        return super().setdefault(key, default)

    def update(self, *args: Any, **kwargs: Any) -> None:
        super().update(*args, **kwargs)
        self.version += 1

    def __ior__(self, other: Any) -> StreamIntervals:
        self.update(other)
        return self


@dataclass
class Link:
    """One link: its transport (:class:`link.udp.UdpTransport` for the GCS and API links,
    :class:`link.zenoh_link.ZenohTransport` for ``--zenoh``; anything with ``send(data,
    reliable=)``, ``recv_all()``, ``close()`` and ``closed``), its codec, per-message intervals
    [ticks] and the last commands seen on it. ``describe`` is its row in the start-up table."""

    name: str
    transport: Transport
    codec: Codec
    intervals: StreamIntervals = field(default_factory=StreamIntervals)  # msgid -> ticks
    last_cmd: dict[tuple[int, int], tuple[tuple, float, int]] = field(default_factory=dict)
    last_signing_stats: tuple[int, int, int] = (0, 0, 0)
    describe: tuple[str, str] = ("", "")
    #: datagrams read and not handled yet: from the partner (where the streams go), from others
    rx_partner: deque[tuple[bytes, Any]] = field(default_factory=deque)
    rx_other: deque[tuple[bytes, Any]] = field(default_factory=deque)
    rx_bytes: int = 0  # held by both backlogs
    #: our own (QFTC_*) messages go on this link: its peer sent one of them or asked for one
    #: (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE); until then the link is pure common.xml
    qftc: bool = False
    #: the streams due by interval, built from ``intervals`` (``Streams.due``): ((intervals'
    #: version, qftc), [(ticks, [msgid, ...], [position in intervals, ...]), ...])
    schedule: tuple[tuple[int, bool], list[tuple[int, list[int], list[int]]]] | None = None

    @property
    def ep(self) -> UdpEndpoint | None:
        """The UDP endpoint of a UDP link (None for other transports)."""
        return getattr(self.transport, "endpoint", None)

    @property
    def closed(self) -> bool:
        return bool(getattr(self.transport, "closed", False))


class Node(Protocol):
    """What a handler uses of :class:`~firmware_sim.vehicle.mavlink.node.MavNode`: the vehicle,
    the links, sending, rejection counting, the node's per-run state (set by its
    ``reset_run_state``) and the other handlers it hands work to."""

    veh: SimVehicle
    links: list[Link]
    sysid: int
    key: bytes | None
    home: tuple[float, float, float]
    home_ned: tuple[float, float, float]
    home_global: tuple[float, float, float]
    # per-run state
    uploads: dict[int, Any]
    _last_upload: dict[int, tuple[int, int]]
    _warned: set[str]
    _fault_acks: dict[tuple, Any]
    _setpoint_warn_k: int
    reboot_pending: bool
    # counters
    rejections: dict[str, int]
    encode_errors: dict[str, int]
    #: True when the node writes a tlog
    recording: bool
    # the other handlers and the run-reset service
    streams: Any
    missions: Any
    faults: Any
    run_reset: Any

    def send(self, lk: Link, msgs: list[Any]) -> None: ...
    def reply(self, lk: Link, *msgs: Any) -> None: ...
    def broadcast(self, *msgs: Any) -> None: ...
    def reject(self, reason: str, msg: str, detail: str = "") -> None: ...
    def report_rejections(self) -> None: ...
    def record_tlog(self, data: bytes) -> None: ...
    def moves_partner(self, m: Any) -> bool: ...
    def handle(self, lk: Link, m: Any) -> None: ...
    def qftc_requested(self, lk: Link, mid: int) -> None: ...
