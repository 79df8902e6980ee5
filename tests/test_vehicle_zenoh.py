"""The vehicle over Eclipse Zenoh (``quadftc vehicle --zenoh`` / ``--zenoh-connect``), served at
the same time as UDP: the same flight over UDP and over Zenoh gives the same trajectory for the
same seed; a vehicle killed with SIGKILL is reported gone; a read-only client (router ACL) cannot
command; two vehicles at once are listed by ``quadftc gcs watch --all``. Loopback only, every
wait bounded, every process and session closed."""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import vehicle_processes

from firmware_sim.vehicle.statelog import read_state_log
from ground_station import gcs
from ground_station.client import GroundStationError, Vehicle
from link.codec import Codec
from link.dialect import dialect
from link.processes import stop_process
from link.px4_modes import custom_mode
from link.router import readonly_acl, start_router_process
from link.udp import UdpTransport, free_port
from link.zenoh_link import ZenohTransport

pytestmark = pytest.mark.slow

mav = dialect()
ROOT = Path(__file__).resolve().parents[1]
SPEED = "10"
#: simulated seconds of hover between the end of the takeoff and the land command
HOLD_S = 3.0
#: simulated seconds on the ground before arming (the observer settles in about 1 s)
REST_S = 4.0
LOITER = custom_mode("AUTO.LOITER")
LAND = custom_mode("AUTO.LAND")


def start_vehicle(*extra: str, log: Path | None = None, speed: str = SPEED) -> subprocess.Popen:
    """``python -m firmware_sim`` on loopback; the UDP GCS link sends to a port nobody reads
    unless ``extra`` says otherwise (a later ``--gcs-udp`` wins)."""
    links = ("--no-api", "--bind-gcs", "0", "--gcs-udp", f"127.0.0.1:{free_port()}")
    return vehicle_processes.start_vehicle(*links, *extra, speed=speed, log=log)


stop = stop_process


@contextlib.contextmanager
def router(*extra: str) -> Iterator[str]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    p = start_router_process(ep, *extra)
    try:
        yield ep
    finally:
        stop(p)


class RawGcs:
    """A minimal ground station over any transport: whole datagrams of our choosing (so that
    two commands can reach the vehicle in the same tick), no retries behind our back."""

    def __init__(self, transport: Any) -> None:
        self.t = transport
        self.codec = Codec(255, 190)

    def send(self, *msgs: Any) -> None:
        self.t.send(b"".join(self.codec.encode(m) for m in msgs), reliable=True)

    def wait(self, typ: str, pred: Callable[[Any], bool] = lambda m: True, timeout: float = 10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if hasattr(self.t, "wait"):
                self.t.wait(0.05)
            else:
                time.sleep(0.005)
            for data in self.t.recv_all():
                for m in self.codec.parse(data):
                    if m.get_srcSystem() == 1 and m.get_type() == typ and pred(m):
                        return m
        raise TimeoutError(f"no {typ} within {timeout} s")

    def command(self, msgs: list[Any], cmd: int, timeout: float = 15.0) -> None:
        """Send ``msgs`` in one datagram until the COMMAND_ACK of ``cmd`` (the vehicle answers
        a retry without applying it twice)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.send(*msgs)
            with contextlib.suppress(TimeoutError):
                ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd, 1.0)
                assert ack.result == 0, ack
                return
        raise TimeoutError(f"no COMMAND_ACK for {cmd} within {timeout} s")


def _cmd(command: int, *p: float) -> Any:
    params = list(p) + [0.0] * (7 - len(p))
    return mav.MAVLink_command_long_message(1, 1, command, 0, *params)


def fly_scripted(transport: Any) -> None:
    """Arm + takeoff (to MIS_TAKEOFF_ALT) in one datagram, so in one tick; hover HOLD_S; land;
    wait until disarmed."""
    g = RawGcs(transport)
    g.wait("HEARTBEAT", timeout=60)
    # on the ground the state rests and the observer reaches an exact fixed point within ~1 s
    # of simulation: arming later makes the start of the flight independent of the arm tick
    g.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= REST_S * 1000, 30)
    g.command([_cmd(400, 1), _cmd(22, *([float("nan")] * 6), float("nan"))], 22)
    g.wait("HEARTBEAT", lambda m: m.custom_mode == LOITER and m.base_mode & 128, 30)
    t0 = g.wait("LOCAL_POSITION_NED").time_boot_ms
    g.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= t0 + HOLD_S * 1000, 30)
    g.command([_cmd(21)], 21)
    g.wait("HEARTBEAT", lambda m: not m.base_mode & 128, 60)


def _flight_log(kind: str, d: Path) -> dict[str, np.ndarray]:
    if kind == "udp":
        port = free_port()
        t: Any = UdpTransport.open(("127.0.0.1", port))
        p = start_vehicle("--gcs-udp", f"127.0.0.1:{port}", log=d)
    else:
        ep = f"tcp/127.0.0.1:{free_port()}"
        p = start_vehicle("--zenoh", ep, log=d)
        t = ZenohTransport("gcs", "1", connect=[ep])
    try:
        fly_scripted(t)
    finally:
        t.close()
        assert stop(p) == 0
    return read_state_log(d / "state.bin")


def _phases(log: dict[str, np.ndarray]) -> tuple[int, int, int]:
    """Row indices of the arm tick, the land command tick and the disarm after it."""
    armed = log["armed"] > 0.5
    i_arm = int(np.argmax(armed))
    i_land = int(np.argmax(log["custom_mode"] == LAND))
    i_dis = i_land + int(np.argmax(~armed[i_land:]))
    assert armed[i_arm] and i_land > i_arm and i_dis > i_land
    return i_arm, i_land, i_dis


def test_same_flight_over_udp_and_zenoh(tmp_path: Path) -> None:
    logs = {k: _flight_log(k, tmp_path / k) for k in ("udp", "zenoh")}
    ph = {k: _phases(v) for k, v in logs.items()}
    # the arm and takeoff reach the vehicle in one datagram, so both flights start in one tick
    # from the same resting state; the land command is sent after HOLD_S of hover at a tick
    # that depends on the transport, so the landing is compared from its own command tick
    (ua, ul, ud), (za, zl, zd) = ph["udp"], ph["zenoh"]
    u, z = logs["udp"], logs["zenoh"]
    n_air = min(ul - ua, zl - za)
    assert n_air * 1e-3 > HOLD_S
    # takeoff + hover, aligned on the arm tick
    dx_air = np.abs(u["x"][ua : ua + n_air] - z["x"][za : za + n_air]).max()
    # landing, aligned on the land command tick, to touchdown + disarm
    n_land = min(ud - ul, zd - zl)
    dx_land = np.abs(u["x"][ul : ul + n_land] - z["x"][zl : zl + n_land]).max()
    # the hover the land command interrupts: how far from steady the state still was
    hover = u["x"][ul - 500 : ul, [6, 8, 10]]
    drift = np.abs(hover - hover[-1]).max()
    print(
        f"\nUDP vs Zenoh: takeoff+hover {n_air} ticks max |dx| {dx_air:.3g}; landing {n_land} "
        f"ticks max |dx| {dx_land:.3g}; hover drift over 0.5 s {drift:.3g} m; "
        f"land ticks after arm udp {ul - ua} zenoh {zl - za}; disarm after land udp {ud - ul} "
        f"zenoh {zd - zl}"
    )
    # the same noise-free, wind-free scenario and seed, from the same resting state: equal up
    # to rounding, because the takeoff line is evaluated at (k - k0) dt from the arm tick k0,
    # which is a different float for a different k0 (measured: ~1e-12 m)
    assert dx_air < 1e-9
    # the landing starts from hover states that differ only by the hover's residual drift
    # between the two land ticks (they differ by the transports' latency, tens of ticks at
    # speed 10): the landings differ by at most that drift (measured: 4e-6 m against 3e-5 m)
    assert dx_land <= max(drift, 1e-6)
    assert abs((ud - ul) - (zd - zl)) <= 50  # touchdown detection within 50 ms of each other
    assert np.abs(u["x"][ud, [6, 8, 10]] - z["x"][zd, [6, 8, 10]]).max() < 1e-3


def test_killed_zenoh_vehicle_is_reported_gone() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    p = start_vehicle("--zenoh", ep)
    try:
        with ZenohTransport("gcs", "*", connect=[ep]) as watcher:
            assert watcher.wait_event("1", "join", 60)
            assert watcher.present() == ["1"]
            v = Vehicle.connect(f"zenoh://{ep}/1", timeout=30)
            try:
                assert v.latest("HEARTBEAT").get_srcSystem() == 1
                t0 = time.monotonic()
                p.send_signal(signal.SIGKILL)
                p.wait(5)
                assert watcher.wait_event("1", "leave", 12.0)  # Zenoh's default lease: 10 s
                gone_s = time.monotonic() - t0
                assert "1" not in watcher.present()
                print(f"\nSIGKILLed Zenoh vehicle reported gone after {gone_s * 1e3:.0f} ms")
                assert gone_s < 12.0
            finally:
                v.close()
    finally:
        stop(p)


def test_readonly_zenoh_client_cannot_command(tmp_path: Path) -> None:
    creds = tmp_path / "creds.txt"
    creds.write_text("vehicle1:vpass\ngcs:gpass\nviewer:vwpass\n")
    rcfg = tmp_path / "router.json5"
    rcfg.write_text(json.dumps({"access_control": readonly_acl(["viewer"])}))
    vcfg = tmp_path / "vehicle.json5"
    vcfg.write_text(
        json.dumps({"transport": {"auth": {"usrpwd": {"user": "vehicle1", "password": "vpass"}}}})
    )
    with router("--usrpwd-dict", str(creds), "--config", str(rcfg)) as ep:
        p = start_vehicle(
            "--zenoh-connect", ep, "--zenoh-mode", "client", "--zenoh-config", str(vcfg)
        )
        try:
            url = f"zenoh://{ep}/1?mode=client&user=%s&password=%s"
            with Vehicle.connect(url % ("viewer", "vwpass"), timeout=60) as ro:
                ro.wait_ready(20)  # it watches: heartbeat, position, home
                with pytest.raises(GroundStationError):
                    ro.arm(timeout=2.0)
                with pytest.raises(GroundStationError):
                    ro.param_set("MIS_TAKEOFF_ALT", 3.0, timeout=2.0)
                time.sleep(0.3)
                assert not ro.armed
                with Vehicle.connect(url % ("gcs", "gpass"), timeout=30) as rw:
                    assert rw.param_get("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
                    rw.arm()  # the full ground station can
                    ro.wait_for(lambda v: v.armed is True, 5)
                    rw.disarm()
        finally:
            assert stop(p) == 0


def test_two_vehicles_over_zenoh_and_watch_all(capsys: pytest.CaptureFixture[str]) -> None:
    with router() as ep:
        procs = [
            start_vehicle("--sysid", str(i), "--zenoh-connect", ep, "--zenoh-mode", "client")
            for i in (1, 2)
        ]
        try:
            vs = [
                Vehicle.connect(f"zenoh://{ep}/{i}?mode=client", sysid=i, timeout=60)
                for i in (1, 2)
            ]
            errors: list[BaseException] = []

            def up(v: Vehicle) -> None:
                try:
                    v.wait_ready(20)
                    v.arm()
                    v.takeoff(1.0 + 0.5 * v.sysid)
                    v.wait_mode("AUTO.LOITER", 30)
                except BaseException as e:
                    errors.append(e)

            ths = [threading.Thread(target=up, args=(v,)) for v in vs]
            for th in ths:
                th.start()
            for th in ths:
                th.join(60)
            assert not errors, errors
            capsys.readouterr()
            assert gcs.main(["watch", "--all", "--duration", "3", "--url", f"zenoh://{ep}?mode=client"]) == 0  # fmt: skip
            out = capsys.readouterr().out
            rows = [ln.split() for ln in out.splitlines() if ln[:1] in ("1", "2")]
            seen = {r[0] for r in rows if r[1] == "yes" and r[2] == "AUTO.LOITER" and r[3] == "yes"}
            assert seen == {"1", "2"}, out
            for v in vs:
                assert v.latest("HEARTBEAT").get_srcSystem() == v.sysid
                pos = v.position_ned
                assert pos is not None and pos[2] == pytest.approx(-(1.0 + 0.5 * v.sysid), abs=0.1)
                v.land()
            for v in vs:
                v.wait_disarmed(60)
                v.close()
        finally:
            for p in procs:
                assert stop(p) == 0
