"""Tests for link.udp over loopback only; every wait is bounded."""

from __future__ import annotations

import errno
import os
import select
import socket
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from link.codec import Codec
from link.dialect import dialect, make
from link.open import open_transport
from link.udp import GCS_RCVBUF_BYTES, UdpEndpoint, free_port

LOOP = "127.0.0.1"
TIMEOUT_S = 2.0


def _recv(ep: UdpEndpoint, n: int = 1, timeout_s: float = TIMEOUT_S):
    """Wait (bounded) until ``n`` datagrams arrived at ``ep``."""
    got = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"got {len(got)} of {n} datagrams")
        select.select([ep.fileno()], [], [], min(left, 0.1))
        got += ep.recv_all()
    return got


def test_send_and_receive_and_learn_partner():
    with UdpEndpoint((LOOP, 0)) as vehicle, UdpEndpoint((LOOP, 0)) as gcs:
        assert vehicle.remote is None
        vehicle.send(b"lost")  # nobody to send to yet: dropped, counted
        assert vehicle.stats["no_remote"] == 1
        gcs.remote = vehicle.local_address
        gcs.send(b"hello")
        ((data, src),) = _recv(vehicle)
        assert data == b"hello" and src == gcs.local_address
        assert vehicle.partner_learned and vehicle.remote == gcs.local_address
        vehicle.send(b"welcome")
        ((data, src),) = _recv(gcs)
        assert data == b"welcome" and src == vehicle.local_address
        assert vehicle.stats["sent"] == 1 and vehicle.stats["received"] == 1
        assert gcs.stats["bytes_sent"] == 5


def test_latest_sender_becomes_the_remote():
    with (
        UdpEndpoint((LOOP, 0), remote=(LOOP, 9)) as vehicle,
        UdpEndpoint((LOOP, 0), remote=None) as a,
        UdpEndpoint((LOOP, 0)) as b,
    ):
        assert vehicle.remote == (LOOP, 9)  # the configured default until someone talks
        a.remote = b.remote = vehicle.local_address
        a.send(b"a")
        _recv(vehicle)
        assert vehicle.remote == a.local_address
        b.send(b"b")
        _recv(vehicle)
        assert vehicle.remote == b.local_address


def test_a_ground_station_learns_the_address_of_the_vehicle_it_talks_to():
    """Three vehicles send to one ground-station port (as PX4 SITL's instances send to 14550):
    the station of vehicle 2 replies to vehicle 2, whoever sent last; before vehicle 2 is heard,
    it learns from any sender."""
    hb = make("HEARTBEAT", defaults=True, type=2, autopilot=12, system_status=4)
    heartbeat = {n: Codec(n, 1).encode(hb) for n in (1, 2, 3)}
    with (
        UdpEndpoint((LOOP, 0), learn_sysid=2) as gcs,
        UdpEndpoint((LOOP, 0)) as v1,
        UdpEndpoint((LOOP, 0)) as v2,
        UdpEndpoint((LOOP, 0)) as v3,
    ):
        for v in (v1, v2, v3):
            v.remote = gcs.local_address
        v1.send(heartbeat[1])
        _recv(gcs)
        assert gcs.remote == v1.local_address  # vehicle 2 not heard yet: the last sender
        v2.send(heartbeat[2])
        v3.send(heartbeat[3])
        _recv(gcs, 2)
        assert gcs.remote == v2.local_address
        v1.send(b"not mavlink")
        v3.send(heartbeat[3])
        _recv(gcs, 2)
        assert gcs.remote == v2.local_address
        gcs.send(b"for vehicle 2")
        ((data, _),) = _recv(v2)
        assert data == b"for vehicle 2"
    # the ground station's transport of vehicle 2 (what Vehicle.connect(url, sysid=2) opens)
    port = free_port()
    with (
        open_transport(f"udp://{LOOP}:{port}", role="gcs", vehicle="2") as t,
        UdpEndpoint((LOOP, 0), remote=(LOOP, port)) as v2,
        UdpEndpoint((LOOP, 0), remote=(LOOP, port)) as v3,
    ):
        v2.send(heartbeat[2])
        v3.send(heartbeat[3])
        deadline = time.monotonic() + TIMEOUT_S
        got: list[bytes] = []
        while len(got) < 2 and time.monotonic() < deadline:
            select.select([t.fileno()], [], [], 0.1)
            got += t.recv_all()
        t.send(b"for vehicle 2")
        ((data, _),) = _recv(v2)
        assert data == b"for vehicle 2"


def test_no_learning_when_disabled():
    with (
        UdpEndpoint((LOOP, 0), remote=(LOOP, 9), learn_partner=False) as fixed,
        UdpEndpoint((LOOP, 0)) as other,
    ):
        other.remote = fixed.local_address
        other.send(b"x")
        _recv(fixed)
        assert fixed.remote == (LOOP, 9) and not fixed.partner_learned


def test_send_to_a_closed_port_never_raises():
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind((LOOP, 0))
    dead = probe.getsockname()
    probe.close()
    with UdpEndpoint((LOOP, 0), remote=dead) as ep:
        for _ in range(20):
            ep.send(b"x" * 100)
            ep.recv_all()
        assert ep.stats["sent"] + ep.stats["send_errors"] == 20


class _FailingSocket:
    """Stands in for the socket to produce the errors loopback will not."""

    def __init__(self, real: socket.socket, err: int):
        self._real, self._err = real, err

    def sendto(self, data, addr):
        raise OSError(self._err, "injected")

    def __getattr__(self, name):
        return getattr(self._real, name)


@pytest.mark.parametrize("err", [errno.EAGAIN, errno.ECONNREFUSED, errno.ENETUNREACH])
def test_send_errors_are_counted_not_raised(err):
    ep = UdpEndpoint((LOOP, 0), remote=(LOOP, 9))
    real = ep._sock
    ep._sock = _FailingSocket(real, err)
    try:
        ep.send(b"x")
        ep.send(b"y")
        assert ep.stats["send_errors"] == 2 and ep.stats["sent"] == 0
    finally:
        ep._sock = real
        ep.close()


def test_recv_all_is_non_blocking_and_bounded():
    with UdpEndpoint((LOOP, 0)) as ep, UdpEndpoint((LOOP, 0)) as tx:
        t0 = time.monotonic()
        assert ep.recv_all() == []
        assert time.monotonic() - t0 < 0.1
        tx.remote = ep.local_address
        for i in range(30):
            tx.send(bytes([i]))
        got = _recv(ep, 30)
        assert [d for d, _ in got] == [bytes([i]) for i in range(30)]
        for i in range(5):
            tx.send(bytes([i]))
        time.sleep(0.05)
        assert len(ep.recv_all(max_n=2)) == 2
        assert len(_recv(ep, 3)) == 3


def test_default_host_is_loopback_and_ports_are_not_shared():
    with UdpEndpoint(("", 0)) as ep:
        host, port = ep.local_address
        assert host == LOOP and port > 0
        with pytest.raises(OSError, match="in use"):
            UdpEndpoint((LOOP, port))


def test_closed_endpoint():
    ep = UdpEndpoint((LOOP, 0), remote=(LOOP, 9))
    ep.close()
    ep.close()
    assert ep.closed and "closed" in repr(ep)
    with pytest.raises(ValueError):
        ep.send(b"x")


def test_mavlink_over_udp_with_signing():
    """A GCS talks signed MAVLink to a vehicle endpoint that learns the GCS's port."""
    mav = dialect()
    key = bytes(32)
    vcodec, gcodec = Codec(1, 1, signing_key=key), Codec(255, 190, signing_key=key)
    with UdpEndpoint((LOOP, 0)) as vehicle, UdpEndpoint((LOOP, 0)) as gcs:
        gcs.remote = vehicle.local_address
        cmd = mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        gcs.send(gcodec.encode(cmd))
        ((data, _),) = _recv(vehicle)
        (m,) = vcodec.parse(data)
        assert m.command == 400
        ack = mav.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190)
        vehicle.send(vcodec.encode(ack))
        ((data, _),) = _recv(gcs)
        (m,) = gcodec.parse(data)
        assert m.get_type() == "COMMAND_ACK" and m.result == 0


def test_pymavlink_script_reads_our_messages_over_udp():
    """A plain mavutil connection (our dialect loaded by importing link.dialect) receives our
    messages from a UdpEndpoint and answers to the learned port."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind((LOOP, 0))
    port = probe.getsockname()[1]
    probe.close()
    conn = mavutil.mavlink_connection(f"udpin:{LOOP}:{port}", source_system=255)
    try:
        with UdpEndpoint((LOOP, 0), remote=(LOOP, port)) as vehicle:
            codec = Codec(1, 1)
            est = make("QFTC_FAULT_ESTIMATE", time_usec=5000, f_hat_a=[1, 2, 3, 4],
                       f_hat_s=[0.5] * 6, fdot_hat_a=[0] * 4, fdot_hat_s=[0] * 6)  # fmt: skip
            vehicle.send(codec.encode(est))
            m = conn.recv_match(type="QFTC_FAULT_ESTIMATE", blocking=True, timeout=TIMEOUT_S)
            assert m is not None and list(m.f_hat_a) == [1, 2, 3, 4] and m.time_usec == 5000
            conn.mav.heartbeat_send(6, 8, 0, 0, 0)
            ((data, _),) = _recv(vehicle)
            (hb,) = Codec(1, 1).parse(data)
            assert hb.get_type() == "HEARTBEAT" and hb.get_srcSystem() == 255
            assert data[0] == 0xFD  # mavutil speaks MAVLink 2 with our dialect
    finally:
        conn.close()


def _rcvbuf(fd: int) -> int:
    """The receive buffer the kernel gave the socket ``fd`` [bytes, as getsockopt reports]."""
    s = socket.socket(fileno=os.dup(fd))
    try:
        return s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    finally:
        s.close()


def test_a_ground_station_socket_asks_for_a_large_receive_buffer() -> None:
    """A ground station's UDP socket asks for GCS_RCVBUF_BYTES (granted up to the kernel's
    net.core.rmem_max); a vehicle's keeps the system default."""
    rmem_max = int(Path("/proc/sys/net/core/rmem_max").read_text())
    default = UdpEndpoint((LOOP, 0))
    try:
        base = _rcvbuf(default.fileno())
    finally:
        default.close()
    gcs = open_transport(f"udp://{LOOP}:{free_port()}", role="gcs")
    out = open_transport(f"udpout://{LOOP}:{free_port()}", role="gcs")
    veh = open_transport(f"udp://{LOOP}:{free_port()}", role="vehicle")
    try:
        want = min(GCS_RCVBUF_BYTES, rmem_max)  # Linux reports twice what it grants
        assert _rcvbuf(gcs.fileno()) >= want and _rcvbuf(out.fileno()) >= want
        assert _rcvbuf(veh.fileno()) == base
        if rmem_max > 2 * base:
            assert _rcvbuf(gcs.fileno()) > base
    finally:
        for t in (gcs, out, veh):
            t.close()
