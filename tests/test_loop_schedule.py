"""The per-tick shortcuts of the real-time loop's node, against what they replace: the streams
due at a tick (grouped by interval, rebuilt when a link's intervals change) and the receive
side's readiness check (one ``poll(2)`` over the UDP links instead of a failing ``recvfrom`` on
each idle one)."""

from __future__ import annotations

import random
import socket
import time

import pytest

from firmware_sim.vehicle.config import VehicleConfig
from firmware_sim.vehicle.core import SimVehicle
from firmware_sim.vehicle.mavlink.links import StreamIntervals
from firmware_sim.vehicle.mavlink.node import MavNode
from firmware_sim.vehicle.mavlink.streams import QFTC_IDS, Streams
from link.codec import Codec
from link.dialect import make


def _plain(lk, k: int) -> list[int]:
    """What the telemetry sent before the schedule: every interval tested at every tick."""
    return [
        mid
        for mid, every in lk.intervals.items()
        if every and k % every == 0 and (lk.qftc or mid not in QFTC_IDS)
    ]


@pytest.fixture
def vehicle():
    cfg = VehicleConfig(
        speed=0.0, gcs_udp=("127.0.0.1", 9), bind_gcs=("127.0.0.1", 0), api_udp=("127.0.0.1", 9),
        bind_api=("127.0.0.1", 0),
    )  # fmt: skip
    veh = SimVehicle(cfg)
    veh.attach_node(MavNode(veh))
    yield veh
    veh.close()


def test_streams_due_are_the_plain_filters_whatever_the_intervals(vehicle):
    rng = random.Random(1)
    lk = vehicle.node.links[0]
    assert isinstance(lk.intervals, StreamIntervals) and lk.intervals
    for change in range(40):
        for k in range(0, 2000, 7):
            assert Streams.due(lk, k) == _plain(lk, k), (change, k)
        mid = rng.choice(list(lk.intervals))
        what = rng.random()
        if what < 0.6:
            lk.intervals[mid] = rng.choice([0, 1, 2, 4, 10, 20, 33, 100, 1000])
        elif what < 0.7:
            lk.intervals.pop(mid)
        elif what < 0.8:
            lk.intervals.update({mid: 5})
        else:
            lk.qftc = not lk.qftc  # our own messages join or leave the link
    lk.intervals.clear()
    assert Streams.due(lk, 0) == []


def test_only_the_links_with_a_datagram_waiting_are_read(vehicle):
    node = vehicle.node
    gcs, api = node.links[0], node.links[1]
    reads = {gcs.name: 0, api.name: 0}
    for lk in (gcs, api):
        ep = lk.ep
        real = ep.recv_all

        def counted(max_n, _real=real, _name=lk.name):
            reads[_name] += 1
            return _real(max_n)

        ep.recv_all = counted
    node.poll()
    assert reads == {gcs.name: 0, api.name: 0}  # nothing waiting: neither socket read
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        heartbeat = make("HEARTBEAT", defaults=True, type=6, autopilot=8, system_status=4)
        sender.sendto(Codec(255, 190).encode(heartbeat), api.ep.local_address)
        before = node.receiver.stats["datagrams"]
        deadline = time.monotonic() + 5.0
        while node.receiver.stats["datagrams"] == before and time.monotonic() < deadline:
            node.poll()
        assert node.receiver.stats["datagrams"] == before + 1
        assert reads[gcs.name] == 0 and reads[api.name] >= 1
    finally:
        sender.close()
