"""The vehicles ``quadftc gcs watch --all`` sees: every vehicle of a Zenoh session, with its
liveliness token, or every vehicle that sends to one UDP port. PX4 SITL's instances all send
their ground-station link to 14550 (:mod:`link.px4_ports`), where QGroundControl hears the whole
fleet and tells the vehicles apart by system id; :class:`UdpFleet` listens there the same way.

Both only listen: they send nothing to the vehicles (docs/ground_station.md, "Fleets").
"""

from __future__ import annotations

import select
import time
from typing import Any, Protocol

from link.codec import Codec
from link.open import open_transport, parse_url
from link.px4_ports import GCS_SYSID
from link.udp import ALIVE_TIMEOUT_S, GCS_RCVBUF_BYTES, UdpEndpoint

#: a UDP vehicle is GONE when no HEARTBEAT came from its system id for this long [s]: the time
#: after which a link to one vehicle is believed lost
HEARTBEAT_TIMEOUT_S = ALIVE_TIMEOUT_S
#: datagrams read per poll
RX_BATCH = 5000


class Fleet(Protocol):
    """A source of vehicles for ``watch --all``."""

    def poll(self, state: dict[str, dict[str, Any]], timeout_s: float) -> set[str]:
        """Wait up to ``timeout_s`` for traffic, put each message in ``state[vehicle key]``
        (by type, with ``rx`` counted and ``t_rx`` [monotonic s] of the last one), and return
        the keys of the vehicles present now."""
        ...

    def close(self) -> None: ...


class ZenohFleet:
    """Every vehicle of a Zenoh session (``zenoh://PROTO/HOST:PORT``): present while its
    liveliness token is."""

    def __init__(self, url: str, gcs_compid: int) -> None:
        self._transport = open_transport(url, role="gcs", vehicle="*")
        self._codecs: dict[str, Codec] = {}
        self._compid = gcs_compid

    def poll(self, state: dict[str, dict[str, Any]], timeout_s: float) -> set[str]:
        if hasattr(self._transport, "wait"):
            self._transport.wait(timeout_s)
        for vid, data in self._transport.recv_from(RX_BATCH):
            codec = self._codecs.setdefault(vid, Codec(GCS_SYSID, self._compid))
            _record(state.setdefault(vid, {"rx": 0}), codec.parse(data))
        present = set(self._transport.present())
        for vid in present:
            state.setdefault(vid, {"rx": 0})
        return present

    def close(self) -> None:
        self._transport.close()


class UdpFleet:
    """Every vehicle that sends to ``udp://HOST:PORT`` (bound here, as QGroundControl binds
    14550), keyed by its system id: listed from its first HEARTBEAT, present while its
    HEARTBEATs keep coming (:data:`HEARTBEAT_TIMEOUT_S`). One codec per sender, so each
    vehicle's sequence numbers and losses are its own."""

    def __init__(self, addr: tuple[str, int], gcs_compid: int) -> None:
        self._endpoint = UdpEndpoint(addr, None, False, rcvbuf=GCS_RCVBUF_BYTES)
        self._codecs: dict[tuple[str, int], Codec] = {}
        self._heartbeat_at: dict[str, float] = {}
        self._compid = gcs_compid

    def poll(self, state: dict[str, dict[str, Any]], timeout_s: float) -> set[str]:
        select.select([self._endpoint.fileno()], [], [], timeout_s)
        now = time.monotonic()
        for data, sender in self._endpoint.recv_all(RX_BATCH):
            codec = self._codecs.setdefault(sender, Codec(GCS_SYSID, self._compid))
            for msg in codec.parse(data):
                vid = str(msg.get_srcSystem())
                if msg.get_type() == "HEARTBEAT":
                    self._heartbeat_at[vid] = now
                elif vid not in self._heartbeat_at:
                    continue  # a vehicle joins the fleet with its first HEARTBEAT
                _record(state.setdefault(vid, {"rx": 0}), [msg])
        return {v for v, t in self._heartbeat_at.items() if now - t <= HEARTBEAT_TIMEOUT_S}

    def close(self) -> None:
        self._endpoint.close()


def open_fleet(url: str, gcs_compid: int) -> Fleet:
    """The fleet at ``url``: ``zenoh://PROTO/HOST:PORT`` (a ``/VEHICLE`` segment is ignored:
    every vehicle is shown) or ``udp://HOST:PORT`` (listened on). Raises ValueError naming the
    URL for ``udpout://``, which reaches one vehicle's port and hears only that vehicle."""
    spec = parse_url(url)
    if spec["kind"] == "zenoh":
        return ZenohFleet(_without_vehicle(url) if spec["vehicle"] else url, gcs_compid)
    if spec["out"]:
        raise ValueError(
            f"{url}: --all listens where the vehicles send: udp://HOST:PORT (every PX4 instance "
            "sends to 14550) or zenoh://PROTO/HOST:PORT; udpout:// reaches one vehicle"
        )
    return UdpFleet(spec["addr"], gcs_compid)


def _record(st: dict[str, Any], msgs: list[Any]) -> None:
    for msg in msgs:
        st[msg.get_type()] = msg
        st["rx"] += 1
        st["t_rx"] = time.monotonic()


def _without_vehicle(url: str) -> str:
    base, sep, query = url.partition("?")
    parts = base.split("/")
    return "/".join(parts[:-1]) + (sep + query if sep else "")
