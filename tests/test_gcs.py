"""The ground station (ground_station.client / gcs / demo) against real vehicle processes over
loopback. Every socket binds 127.0.0.1, every wait is bounded."""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import vehicle_processes

from ground_station import gcs
from ground_station.client import (
    CommandRejected,
    ConnectionTimeout,
    FaultRejected,
    ParamNotFound,
    ParamRejected,
    Vehicle,
    core,
    fault_spec,
)
from ground_station.demo import configure_demo_parser, fault_requests, run_demo, strip_faults
from link.codec import Codec
from link.processes import stop_process
from link.udp import UdpTransport, free_port

ROOT = Path(__file__).resolve().parents[1]
SPEED = "10"


def start_vehicle(port: int, *extra: str, log: Path | None = None) -> subprocess.Popen:
    """A vehicle whose GCS link sends to ``port`` (bound to a free port), no API link."""
    links = ("--gcs-udp", f"127.0.0.1:{port}", "--bind-gcs", "0", "--no-api")
    return vehicle_processes.start_vehicle(*links, *extra, speed=SPEED, log=log)


stop = stop_process


@pytest.fixture(scope="class")
def shared(tmp_path_factory: pytest.TempPathFactory):
    """One vehicle for the quick tests of :class:`TestOneVehicle`, and a connected client; it
    stops after them. At --speed 10 it takes a whole core while it runs (it cannot keep up),
    and kept for the module it ran on through the module's other tests (2026-12-25: 50 s of
    CPU for its two tests' 4 s)."""
    port = free_port()
    p = start_vehicle(port, log=tmp_path_factory.mktemp("veh"))
    try:
        v = Vehicle.connect(f"udp://127.0.0.1:{port}", timeout=60)
        v.wait_ready(20)
        yield v, port
        v.close()
    finally:
        stop(p)


# ---- offline --------------------------------------------------------------------------------
def test_bad_url_is_a_clear_value_error() -> None:
    for url in ("udp:/127.0.0.1:1", "tcp://127.0.0.1:1", "udp://127.0.0.1:notaport", "zenoh://x"):
        with pytest.raises(ValueError, match="expected"):
            Vehicle.connect(url, timeout=0.5)
    t = time.monotonic()
    rc = gcs.main(["status", "--url", "udp:/bad", "--timeout", "1"])
    assert rc == gcs.EXIT_BAD_INPUT and time.monotonic() - t < 2


def test_bad_fault_spec_is_refused_locally() -> None:
    with pytest.raises(ValueError, match="channel"):
        fault_spec("fa9", "bias", value=1)
    with pytest.raises(ValueError, match="type"):
        fault_spec("fa1", "wobble")
    with pytest.raises(ValueError, match="needs value"):
        fault_spec("fa1", "bias")
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        fault_spec("fs1", "loe", fraction=1.5)
    assert fault_spec("fs4", "noise", std=0.1)["channel"] == 7
    t = time.monotonic()
    rc = gcs.main(["inject", "fa1", "loe", "--fraction", "2", "--url", "udp://127.0.0.1:1"])
    assert rc == gcs.EXIT_BAD_INPUT and time.monotonic() - t < 2


def test_a_vehicle_that_never_answers_times_out() -> None:
    port = free_port()
    t = time.monotonic()
    with pytest.raises(ConnectionTimeout, match=f"udp://127.0.0.1:{port}"):
        Vehicle.connect(f"udp://127.0.0.1:{port}", timeout=1.0)
    assert 0.9 < time.monotonic() - t < 2.0
    t = time.monotonic()
    rc = gcs.main(["arm", "--url", f"udp://127.0.0.1:{port}", "--timeout", "1"])
    assert rc == gcs.EXIT_TIMEOUT and time.monotonic() - t < 2.5


@pytest.mark.parametrize("batch", [2000, 50])
def test_drain_returns_after_every_waiting_datagram_is_handled(monkeypatch, batch) -> None:
    """A receiver running behind (a slow callback: 1 ms a message, as on a loaded machine)
    still hands every datagram already at the socket to its hooks before ``drain`` returns,
    also when one receive pass cannot take them all (``batch``)."""
    monkeypatch.setattr(core, "RX_BATCH", batch)
    t = UdpTransport.open(("127.0.0.1", 0))
    v = Vehicle(t, "udp://127.0.0.1:0")
    seen: list[int] = []
    v.on("ATTITUDE", lambda m: (time.sleep(1e-3), seen.append(m.time_boot_ms)))
    sender = Codec(1, 1)
    n = 150  # well inside the socket's receive buffer (208 KiB here: ~270): the kernel drops none
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(n):
            msg = sender.mav.attitude_encode(i, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            s.sendto(sender.encode(msg), t.endpoint.local_address)
        v.drain(timeout=30)
        got = list(seen)
    v.close()
    assert got == list(range(n))
    with pytest.raises(core.GroundStationError, match="closed"):
        v.drain(timeout=1)


def test_demo_fault_schedule_from_the_paper() -> None:
    from firmware_sim.config.scenario import load_scenario, paper_scenario_path

    path = paper_scenario_path(3)
    assert "[[faults]]" not in strip_faults(path.read_text())
    sc = load_scenario(path)
    reqs = fault_requests(sc.faults, 5.0)
    # every segment, plus one bias per run_start drift (fs1, fs4, fs5)
    assert len(reqs) == len(sc.faults) + 3
    drift_bias = [r for r in reqs if r[2] == "bias" and r[0] == 25.0]
    assert {r[1] for r in drift_bias} >= {"fs1", "fs4", "fs5"}


def test_fly_file_formats(tmp_path: Path) -> None:
    f = tmp_path / "wp.toml"
    f.write_text('frame = "paper"\nspeed = 0.5\nwaypoints = [[0, 0, 1], [1, 0, 1]]\n')
    plan = gcs.load_flight_file(f)
    assert plan["kind"] == "waypoints" and plan["frame"] == "paper" and plan["speed"] == 0.5
    c = tmp_path / "wp.csv"
    c.write_text("# n, e, d\n0, 0, -1\n1 1 -1\n")
    assert gcs.load_flight_file(c)["waypoints"] == [[0, 0, -1], [1, 1, -1]]
    from firmware_sim.config.scenario import paper_scenario_path

    plan = gcs.load_flight_file(paper_scenario_path(3))
    assert plan["kind"] == "reference" and plan["duration_s"] == 60.0
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2\n")
    with pytest.raises(ValueError, match="waypoint 1"):
        gcs.load_flight_file(bad)


# ---- against one vehicle -------------------------------------------------------------------
@pytest.mark.slow
class TestOneVehicle:
    """Quick tests against one shared vehicle (run in this order: the second flies it)."""

    def test_params_get_set_and_rejection(self, shared) -> None:
        v, _ = shared
        ps = v.params()
        assert ps["SYS_AUTOSTART"] == 4001 and isinstance(ps["SYS_AUTOSTART"], int)
        assert len(ps) >= 20
        assert v.param_set("MPC_XY_CRUISE", 1.5) == pytest.approx(1.5)
        assert v.param_get("MPC_XY_CRUISE") == pytest.approx(1.5)
        assert v.param_set("SYS_FAILURE_EN", 1) == 1  # INT32, bytewise
        with pytest.raises(ParamRejected, match=r"kept 1\.5"):
            v.param_set("MPC_XY_CRUISE", 99.0)
        t = time.monotonic()
        with pytest.raises(ParamNotFound):
            v.param_get("NO_SUCH_PARAM", timeout=1.0)
        assert time.monotonic() - t < 1.6
        v.param_set("MPC_XY_CRUISE", 1.0)

    def test_inject_clear_and_the_estimate_follows(self, shared) -> None:
        v, _ = shared
        if not v.armed:
            v.arm()
            v.takeoff(1.5)
            v.wait_mode("AUTO.LOITER", 30)
        seg = v.inject_fault("fa4", "bias", value=2.0)
        assert seg >= 0
        v.wait_for(
            lambda x: x.fault_truth is not None and x.fault_truth["f_a"][3] == 2.0, 5, "truth"
        )
        v.wait_for(
            lambda x: abs(x.fault_estimate["f_hat_a"][3] - 2.0) < 0.2, 10, "estimate follows fa4"
        )
        v.wait_for(lambda x: "fa4" in (x.fault_status or {}).get("active", {}), 5, "status")
        with pytest.raises(FaultRejected, match=r"overlap|replac"):
            v.inject_fault("fs1", "stuck", value=1.0)
            v.inject_fault("fs1", "loe", fraction=0.5)
        assert v.clear_faults() >= 1
        v.wait_for(lambda x: x.fault_truth["f_a"][3] == 0.0, 5, "cleared")
        v.wait_for(lambda x: abs(x.fault_estimate["f_hat_a"][3]) < 0.2, 10, "estimate back to 0")
        # commands the vehicle refuses name themselves
        with pytest.raises(CommandRejected, match="DISARM: DENIED"):
            v.disarm()


# ---- whole flights ---------------------------------------------------------------------------
def _fly(v: Vehicle) -> None:
    v.wait_ready(20)
    v.arm()
    assert v.armed
    v.takeoff(1.5)
    v.wait_mode("AUTO.LOITER", 30)
    assert v.position_ned[2] == pytest.approx(-1.5, abs=0.05)
    v.fly_trajectory([(1.0, 0.0, -1.5), (1.0, 1.0, -1.5)], speed=1.0, wait=True)
    assert v.position_ned[0] == pytest.approx(1.0, abs=0.1)
    v.land()
    v.wait_disarmed(60)


@pytest.mark.slow
def test_flight_connect_arm_takeoff_mission_land_and_record(tmp_path: Path) -> None:
    port = free_port()
    p = start_vehicle(port)
    try:
        with Vehicle.connect(f"udp://127.0.0.1:{port}", timeout=60) as v:
            v.record(tmp_path / "f.tlog")
            _fly(v)
            assert v.stats["duplicate_acks"] == 0
        s = gcs.replay_tlog(tmp_path / "f.tlog", tmp_path / "replay")
        assert s["messages"]["LOCAL_POSITION_NED"] > 100
        assert all(Path(f).is_file() for f in s["figures"]) and len(s["figures"]) >= 4
    finally:
        stop(p)


@pytest.mark.slow
def test_flight_under_loss_and_delay_acknowledges_every_command_once(tmp_path: Path) -> None:
    port = free_port()
    p = start_vehicle(port, log=tmp_path)
    try:
        with Vehicle.connect(
            f"udp://127.0.0.1:{port}", timeout=60, impair="loss=10%,delay=20ms,dir=both,seed=3"
        ) as v:
            _fly(v)
            calls, acks = dict(v.calls_by_command), dict(v.acks_by_command)
            attempts = v.stats["command_attempts"]
        assert calls == acks  # exactly one ACK consumed per command call
        assert attempts >= sum(calls.values())
    finally:
        stop(p)
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    applied = Counter(e["command"] for e in events if e["event"] == "command")
    # every state-changing command applied exactly once on the vehicle (REQUEST_MESSAGE may be
    # folded by the vehicle's retransmission filter, so it is not counted)
    for cmd in (400, 22, 176, 21):
        assert applied[cmd] == calls[cmd], (cmd, applied, calls)


@pytest.mark.slow
def test_two_vehicles_at_once() -> None:
    ports = [free_port(), free_port()]
    procs = [start_vehicle(ports[i], "--sysid", str(i + 1)) for i in range(2)]
    try:
        vs = [
            Vehicle.connect(f"udp://127.0.0.1:{ports[i]}", sysid=i + 1, timeout=60) for i in (0, 1)
        ]
        errors: list[BaseException] = []

        def fly(v: Vehicle) -> None:
            try:
                v.wait_ready(20)
                v.arm()
                v.takeoff(1.0 + v.sysid * 0.5)
                v.wait_mode("AUTO.LOITER", 30)
                v.land()
                v.wait_disarmed(60)
            except BaseException as e:
                errors.append(e)

        ths = [threading.Thread(target=fly, args=(v,)) for v in vs]
        for th in ths:
            th.start()
        for th in ths:
            th.join(90)
        assert not errors, errors
        for v in vs:
            assert v.latest("HEARTBEAT").get_srcSystem() == v.sysid
            v.close()
    finally:
        for p in procs:
            stop(p)


@pytest.mark.slow
def test_cli_against_a_vehicle(capsys: pytest.CaptureFixture[str]) -> None:
    port2 = free_port()
    p = start_vehicle(port2)
    try:
        u = ["--url", f"udp://127.0.0.1:{port2}", "--timeout", "60"]
        assert gcs.main(["status", *u]) == 0
        assert "mode AUTO.LOITER" in capsys.readouterr().out
        assert gcs.main(["params", "get", "MIS_TAKEOFF_ALT", *u]) == 0
        assert capsys.readouterr().out.strip() == "2.5"
        assert gcs.main(["params", "set", "MIS_TAKEOFF_ALT", "99", *u]) == gcs.EXIT_REFUSED
        assert gcs.main(["inject", "fa1", "bias", "--value", "1", "--duration", "1", *u]) == 0
        assert gcs.main(["clear", *u]) == 0
        assert gcs.main(["watch", "--duration", "1", *u]) == 0
        assert "AUTO.LOITER" in capsys.readouterr().out
    finally:
        stop(p)


@pytest.mark.slow
def test_zenoh_vehicle_flag_cli_and_client_over_zenoh(capsys: pytest.CaptureFixture[str]) -> None:
    """``quadftc vehicle --zenoh``: the CLI and the client reach it over Zenoh (UDP at the same
    time); the UDP-vs-Zenoh, SIGKILL, read-only and fleet tests are in test_vehicle_zenoh.py."""
    out = subprocess.run(
        [sys.executable, "-m", "firmware_sim", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    ).stdout
    assert "--zenoh" in out and "--zenoh-connect" in out
    port, zp = free_port(), free_port()
    p = start_vehicle(port, "--zenoh", f"tcp/127.0.0.1:{zp}")
    try:
        url = f"zenoh://tcp/127.0.0.1:{zp}/1"
        u = ["--url", url, "--timeout", "60"]
        assert gcs.main(["status", *u]) == 0
        assert "mode AUTO.LOITER" in capsys.readouterr().out
        assert gcs.main(["params", "get", "QFTC_Z_A2", *u]) == 0
        assert float(capsys.readouterr().out.strip()) == 5.0
        with (
            Vehicle.connect(url, timeout=30) as vz,
            Vehicle.connect(f"udp://127.0.0.1:{port}", timeout=30) as vu,
        ):
            vz.wait_ready(20)
            vz.arm()
            vz.takeoff(1.0)
            vz.wait_mode("AUTO.LOITER", 30)
            vu.wait_for(lambda v: v.armed is True, 5)  # the UDP link sees the same vehicle
            vz.land()
            vz.wait_disarmed(60)
            assert vz.acks_by_command[400] == 1 and vz.acks_by_command[22] == 1
    finally:
        stop(p)


@pytest.mark.slow
def test_demo_short_run_writes_a_report(tmp_path: Path) -> None:
    """The demo cut to 12 s of the helix, at real time. Faster, the tracking figure measured the
    machine's load: at three times real time (the demo's default) a vehicle sharing 2 cores with
    the suite's other workers ran at 1.6 times, late by up to 2 s, and a ground station held up
    for a third of a second lost offboard control (COM_OF_LOSS_T is 1 s of simulated time)."""
    p = argparse.ArgumentParser()
    configure_demo_parser(p)
    args = p.parse_args(
        ["--duration", "12", "--speed", "1", "--out", str(tmp_path), "--no-display"]
    )
    assert run_demo(args) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["faults_injected"] == 9  # the 4 noise segments and the 5 of the t = 10 s phase
    assert s["rmse"]["z"] < 0.1 and (tmp_path / "report.md").is_file()
