"""The vehicle under load and killed processes: a flood on its GCS port, a ground
station killed in flight and restarted, the vehicle killed (SIGKILL) or stopped (SIGTERM,
SIGINT) and its logs read back, an unwritable or full log folder.

Every socket is on 127.0.0.1; every wait is bounded; nothing asserts on timing (the figures
are in ``benchmarks/flood.py``). The vehicle runs as a subprocess: the first start after a
change to ``firmware_sim/*.py`` compiles the kernels (tens of seconds on a loaded machine),
hence the generous start-up timeouts.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from benchmark_scripts import load_benchmark

from firmware_sim.vehicle.config import VehicleConfig
from firmware_sim.vehicle.core import SimVehicle
from firmware_sim.vehicle.mavlink import receiver
from firmware_sim.vehicle.mavlink.node import MavNode
from firmware_sim.vehicle.statelog import read_state_log
from ground_station.client import Vehicle as Gcs
from link import frames as link_frames
from link.codec import Codec
from link.dialect import dialect
from link.px4_modes import custom_mode
from link.tlog import tlog_read

mav = dialect()
ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 120.0  # a kernel recompile on a loaded 2-core machine


flood = load_benchmark("flood")


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return int(p)


def start_vehicle(gcs_port: int, log_dir: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "firmware_sim",
            "--gcs-udp",
            f"127.0.0.1:{gcs_port}",
            "--bind-gcs",
            "0",
            "--log",
            str(log_dir),
            *extra,
        ],
        cwd=ROOT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def stop(proc: subprocess.Popen[str], sig: int = signal.SIGTERM) -> tuple[int, str, str]:
    """Send ``sig``, wait (bounded) and return (exit code, stdout, stderr)."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=10)
    return int(proc.returncode), out, err


def events(log_dir: Path) -> list[dict[str, Any]]:
    out = []
    for ln in (log_dir / "events.jsonl").read_text().splitlines():
        with contextlib.suppress(json.JSONDecodeError):  # a torn last line after SIGKILL
            out.append(json.loads(ln))
    return out


def connect(port: int, **kw: Any) -> Gcs:
    v = Gcs.connect(f"udp://127.0.0.1:{port}", timeout=START_TIMEOUT_S, **kw)
    v.wait_ready(30.0)
    return v


# ---- flood ------------------------------------------------------------------------------------
def _in_process_vehicle(tmp_path: Path, gcs_port: int) -> tuple[SimVehicle, MavNode]:
    cfg = VehicleConfig(
        speed=1.0,
        gcs_udp=("127.0.0.1", gcs_port),
        bind_gcs=("127.0.0.1", 0),
        api_udp=None,
        bind_api=None,
        log_dir=tmp_path,
    )
    veh = SimVehicle(cfg)
    node = MavNode(veh)
    veh.attach_node(node)
    return veh, node


def _acks(codec: Codec, sock: socket.socket, command: int) -> list[Any]:
    got: list[Any] = []
    with contextlib.suppress(TimeoutError, socket.timeout):
        while not any(m.get_type() == "COMMAND_ACK" for m in got):
            got += codec.parse(sock.recv(65535))
    return [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == command]


@pytest.mark.parametrize("flood_kind", ["junk", "heartbeats", "param_lists"])
def test_poll_budget_defers_a_flood_but_answers_the_ground_station(
    tmp_path, monkeypatch, flood_kind
):
    """With the poll's budget spent before the first datagram, a flood from another port
    (junk and another system's ATTITUDE; a ground station's HEARTBEATs of system 77; or
    PARAM_REQUEST_LISTs, each worth 82 replies) waits in the backlog and overflows it (the
    oldest dropped and counted), while the ground station's command is answered in the first
    poll. Of a control flood only MAX_OTHER_CONTROL_PER_POLL datagrams are handled per poll;
    when it takes the streams (signing off: a ground station's message moves them), the real
    ground station, now one of the others, is still answered (in process, no loop)."""
    port = free_port()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", port))
    gcs.settimeout(5.0)
    veh, node = _in_process_vehicle(tmp_path, port)
    flooder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    flooder.bind(("127.0.0.1", 0))
    try:
        addr = node.ports["GCS"]
        other = Codec(77 if flood_kind != "junk" else 200, 1)
        frames = {
            "junk": [other.encode(mav.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0)), None],
            "heartbeats": [other.encode(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))],
            "param_lists": [other.encode(mav.MAVLink_param_request_list_message(1, 1))],
        }[flood_kind]
        for i in range(150):  # well inside the socket's receive buffer
            f = frames[i % len(frames)]
            flooder.sendto(os.urandom(40) if f is None else f, addr)
        me = Codec(255, 190)

        def command() -> None:
            gcs.sendto(
                me.encode(mav.MAVLink_command_long_message(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)),
                addr,
            )

        command()
        monkeypatch.setattr(receiver, "POLL_BUDGET_S", -1.0)  # spent before the first datagram
        monkeypatch.setattr(receiver, "MAX_RX_PER_POLL", 200)
        monkeypatch.setattr(receiver, "RX_BACKLOG", 100)
        node.poll()
        assert node.rx_stats["datagrams"] == 151
        assert node.rx_stats["dropped"] == 50  # the backlog of others overflowed: oldest out
        control = flood_kind != "junk"
        handled = receiver.MAX_OTHER_CONTROL_PER_POLL if control else 0
        assert node.rx_backlog == 100 - handled  # the rest wait
        acks = _acks(me, gcs, 512)  # the partner's command was handled, in this very poll
        assert acks and acks[0].result == 0
        ep = node.links[0].ep
        if control:  # a ground station's message (unsigned) took the streams
            assert ep.remote == flooder.getsockname()
            command()  # the real ground station, now one of the others, is still heard
            node.poll()
            acks = _acks(me, gcs, 512)
            assert acks and acks[0].result == 0
        else:
            assert ep.remote == ("127.0.0.1", port)  # junk never moves it
        monkeypatch.setattr(receiver, "POLL_BUDGET_S", 1.0)
        node.poll()  # with time again, the backlog is handled
        assert node.rx_backlog == 0
    finally:
        flooder.close()
        veh.close()
        gcs.close()
    ev = events(tmp_path)
    assert any(e["event"] == "rx_dropped" and e["total_dropped"] == 50 for e in ev)
    totals = [e for e in ev if e["event"] == "link_totals"][-1]
    assert totals["dropped"] == 50 and totals["links"]["GCS"]["decoded"] >= 1


def test_a_zenoh_link_is_served_while_the_udp_port_is_flooded(tmp_path, monkeypatch):
    """A vehicle with a UDP GCS link and a Zenoh link (peer, loopback); junk floods the UDP
    port with the budget spent before the first datagram: a command over Zenoh is still
    answered (a link without addresses is all partner, and links are served in turn)."""
    from link.udp import free_port as free_tcp_port
    from link.zenoh_link import ZenohTransport

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = VehicleConfig(
        speed=1.0,
        gcs_udp=("127.0.0.1", free_port()),
        bind_gcs=("127.0.0.1", 0),
        api_udp=None,
        bind_api=None,
        log_dir=tmp_path,
        zenoh_listen=(ep,),
    )
    veh = SimVehicle(cfg)
    node = MavNode(veh)
    veh.attach_node(node)
    f = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    f.bind(("127.0.0.1", 0))
    try:
        with ZenohTransport("gcs", "1", connect=[ep]) as z:
            deadline = time.monotonic() + 10.0
            while not z.vehicles() and time.monotonic() < deadline:
                node.poll()
                z.wait(0.02)
            assert z.vehicles() == ["1"]
            monkeypatch.setattr(receiver, "POLL_BUDGET_S", -1.0)
            me = Codec(255, 190)
            cmd = me.encode(mav.MAVLink_command_long_message(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0))
            acks: list[Any] = []
            deadline = time.monotonic() + 10.0
            while not acks and time.monotonic() < deadline:
                for _ in range(50):
                    f.sendto(os.urandom(60), node.ports["GCS"])
                z.send(cmd, reliable=True)
                for _ in range(5):
                    node.poll()
                    time.sleep(0.002)
                for data in z.recv_all():
                    acks += [m for m in me.parse(data) if m.get_type() == "COMMAND_ACK"]
            assert acks and acks[0].command == 512 and acks[0].result == 0
            assert node.rx_stats["datagrams"] > 50  # the flood was there
    finally:
        f.close()
        veh.close()


def test_backlogs_are_bounded_in_bytes(tmp_path, monkeypatch):
    """Large datagrams fill the backlog's byte bound before its count: the oldest go first,
    counted, and what is held stays within the bound (in process, the budget spent)."""
    veh, node = _in_process_vehicle(tmp_path, free_port())
    f = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    f.bind(("127.0.0.1", 0))
    try:
        monkeypatch.setattr(receiver, "POLL_BUDGET_S", -1.0)
        monkeypatch.setattr(receiver, "RX_BACKLOG_BYTES", 10_000)
        for _ in range(20):
            f.sendto(os.urandom(1000), node.ports["GCS"])
        deadline = time.monotonic() + 5.0
        while node.rx_stats["datagrams"] < 20 and time.monotonic() < deadline:
            node.poll()
            time.sleep(0.001)
        lk = node.links[0]
        assert node.rx_stats["dropped"] == 10 and node.rx_backlog == 10
        assert lk.rx_bytes == 10_000 == sum(len(d) for d, _ in lk.rx_other)
    finally:
        f.close()
        veh.close()


def test_a_new_partners_waiting_datagrams_keep_their_order(tmp_path, monkeypatch):
    """A sender that becomes the partner while its earlier datagrams wait among the others':
    those move ahead of its later ones, so PARAM_SET 3.0 then 4.0 ends at 4.0 (in process,
    the budget spent, one control datagram of the others a poll)."""
    veh, node = _in_process_vehicle(tmp_path, free_port())
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b.bind(("127.0.0.1", 0))
    try:
        addr = node.ports["GCS"]
        me = Codec(255, 190)

        def param_set(v: float) -> bytes:
            return me.encode(mav.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", v, 9))

        monkeypatch.setattr(receiver, "POLL_BUDGET_S", -1.0)
        monkeypatch.setattr(receiver, "MAX_OTHER_CONTROL_PER_POLL", 1)
        b.sendto(me.encode(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)), addr)
        b.sendto(param_set(3.0), addr)
        deadline = time.monotonic() + 5.0
        while node.rx_stats["datagrams"] < 2 and time.monotonic() < deadline:
            node.poll()  # the HEARTBEAT: b is the partner; its PARAM_SET 3.0 moves with it
            time.sleep(0.001)
        assert node.links[0].ep.remote == b.getsockname()
        b.sendto(param_set(4.0), addr)
        deadline = time.monotonic() + 5.0
        while (node.rx_stats["datagrams"] < 3 or node.rx_backlog) and time.monotonic() < deadline:
            node.poll()
            time.sleep(0.001)
        assert node.rx_backlog == 0
        assert veh.params["MIS_TAKEOFF_ALT"] == pytest.approx(4.0)
    finally:
        b.close()
        veh.close()


def test_only_a_ground_stations_messages_move_the_streams(tmp_path):
    """Valid traffic meant for others (another system's telemetry, a command to another
    system) from another port never takes the streams; a ground station's HEARTBEAT or a
    command addressed to this vehicle does (in process, within the poll budget)."""
    port = free_port()
    veh, node = _in_process_vehicle(tmp_path, port)
    socks: list[socket.socket] = []
    try:
        addr = node.ports["GCS"]
        ep = node.links[0].ep

        def send_from_new_port(frame: bytes) -> tuple[str, int]:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            s.sendto(frame, addr)
            deadline = time.monotonic() + 5.0
            before = node.rx_stats["datagrams"]
            while node.rx_stats["datagrams"] == before and time.monotonic() < deadline:
                node.poll()
                time.sleep(0.001)
            assert node.rx_stats["datagrams"] == before + 1
            return s.getsockname()

        other = Codec(200, 1)
        send_from_new_port(other.encode(mav.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0)))
        send_from_new_port(
            other.encode(mav.MAVLink_command_long_message(42, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0))
        )
        assert ep.remote == ("127.0.0.1", port)  # neither moved it
        gcs = Codec(255, 190)
        hb = gcs.encode(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))  # MAV_TYPE_GCS
        moved = send_from_new_port(hb)
        assert ep.remote == moved
        cmd = gcs.encode(mav.MAVLink_command_long_message(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0))
        moved = send_from_new_port(cmd)
        assert ep.remote == moved
    finally:
        for s in socks:
            s.close()
        veh.close()


@pytest.mark.slow
def test_flood_every_real_command_is_answered(tmp_path):
    """3 s of 5000 junk/valid datagrams a second (at most 15000) from another process at a
    vehicle hovering at 1 m (speed 2, 2 s unloaded first), real
    commands at 5 Hz from a ground station: every command answered, the vehicle still
    hovering, its loop figures recorded (not asserted: benchmarks/flood.py reports them)."""
    res = flood.run(
        rate=5000.0,
        duration=3.0,
        max_total=15000,
        cmd_hz=5.0,
        speed="2",
        log_dir=str(tmp_path),
        unloaded_s=2.0,
        takeoff_m=1.0,
    )
    fl = res["flood"]
    assert 0 < fl["sent"] <= 15000
    for phase in ("unloaded_commands", "loaded_commands"):
        c = res[phase]
        assert c["sent"] > 0 and c["answered"] == c["sent"] and c["failed"] == 0, res
    assert res["still_armed"] and res["mode_after"] == "AUTO.LOITER"
    h = res["loaded_height"]
    assert h["ticks"] > 0 and h["armed_all"] and h["min_z_m"] > 0.8
    assert res["vehicle_exit"] == 0
    rx = res["vehicle_rx"]
    # the vehicle read the flood (minus what the kernel dropped) and its codec saw every kind
    assert rx["datagrams"] >= fl["sent"] - (res["kernel_drops"] or 0)
    codec = rx["codec_gcs"]
    # MAVLink 1 is accepted on input, as PX4 (QGroundControl's fallback): counted, and a
    # vehicle's MAVLink 1 heartbeat does not take the streams (only a GCS heartbeat moves them)
    assert codec["bad_crc"] > 0 and codec["garbage_bytes"] > 0 and codec["mavlink1_accepted"] > 0
    assert res["loaded_loop"]["windows"] >= 1 and res["unloaded_loop"]["windows"] >= 1


# ---- a killed ground station ----------------------------------------------------------------
@pytest.mark.slow
def test_killed_gcs_fails_safe_and_a_restarted_one_sees_the_state(tmp_path):
    """A ``quadftc gcs watch`` process (the vehicle's GCS link) is SIGKILLed in flight: the
    vehicle holds after COM_DL_LOSS_T, lands QFTC_DLL_LAND_T later and disarms. A new ground
    station on the same port then sees the mode, armed state, position, mission and active
    fault that the vehicle's own logs hold. The test commands through the API link, whose
    client sends no heartbeats (so only the killed process kept the link alive)."""
    gport, aport = free_port(), free_port()
    proc = start_vehicle(
        gport, tmp_path, "--speed", "4", "--api-udp", f"127.0.0.1:{aport}", "--bind-api", "0"
    )
    api = gcs_proc = None
    try:
        api = Gcs.connect(f"udp://127.0.0.1:{aport}", timeout=START_TIMEOUT_S, heartbeat_hz=0)
        api.wait_ready(30.0)
        watch_out = tmp_path / "watch.out"
        with open(watch_out, "w") as fh:
            gcs_proc = subprocess.Popen(
                [sys.executable, "-m", "ground_station.cli", "gcs", "watch", "--url",
                 f"udp://127.0.0.1:{gport}", "--rate", "2", "--timeout", "60"],
                cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT, text=True,
            )  # fmt: skip
        api.param_set("COM_DL_LOSS_T", 3)  # the watch process heartbeats at 1 Hz
        api.param_set("NAV_DLL_ACT", 1)  # hold, then land (PX4's default 0: no action)
        api.param_set("QFTC_DLL_LAND_T", 1.0)
        api.param_set("COM_DISARM_LAND", 0.5)
        api.upload_mission([(1.0, 0.0, -2.0), (1.0, 1.0, -2.0)])
        api.inject_fault("fs1", "bias", value=0.01)
        # the watch process must be heard before the failsafe can act
        _wait_for_output(watch_out, gcs_proc, time.monotonic() + 60)
        api.arm()
        api.takeoff(1.5)
        api.wait_mode("AUTO.LOITER", timeout=30)
        t_kill = time.monotonic()
        gcs_proc.send_signal(signal.SIGKILL)
        gcs_proc.wait(10)
        modes = [api.mode]
        end = time.monotonic() + 60
        while time.monotonic() < end and (api.armed or len(modes) < 2):
            if api.mode != modes[-1]:
                modes.append(api.mode)
            time.sleep(0.02)
        t_disarmed = time.monotonic() - t_kill
        assert "AUTO.LAND" in modes and not api.armed, modes
        time.sleep(1.0)  # at rest; the state log flushes every 0.25 s
        # a restarted ground station on the same port
        gcs2 = connect(gport)
        try:
            gcs2.wait_message("QFTC_FAULT_STATUS", timeout=10)
            seen = {
                "mode": gcs2.mode,
                "armed": gcs2.armed,
                "pos": gcs2.position_ned,
                "faults": gcs2.fault_status["active"],
            }
            gcs2.send(mav.MAVLink_mission_request_list_message(1, 1, 0))
            count = gcs2.wait_message("MISSION_COUNT", timeout=10).count
            # its heartbeats (1 Hz, once it heard the vehicle) end the link loss
            regained = gcs2.wait_message(
                "STATUSTEXT", pred=lambda m: "regained" in m.text, timeout=10
            ).text
        finally:
            gcs2.close()
    finally:
        if gcs_proc is not None and gcs_proc.poll() is None:
            gcs_proc.kill()
            gcs_proc.wait(10)
        if api is not None:
            api.close()
        rc, _out, err = stop(proc)
    assert rc == 0, err
    ev = events(tmp_path)
    kinds = [e.get("kind") for e in ev if e["event"] == "failsafe"]
    assert kinds[-2:] == ["gcs_link_loss", "gcs_link_loss_land"], kinds  # after the kill
    log = read_state_log(tmp_path)
    last = {k: log[k][-1] for k in ("armed", "custom_mode", "x")}
    assert seen["mode"] == "AUTO.LOITER" and last["custom_mode"] == custom_mode("AUTO.LOITER")
    assert seen["armed"] is False and last["armed"] == 0.0
    n, e, d = link_frames.pos_paper_to_ned(last["x"][6], last["x"][8], last["x"][10])
    assert seen["pos"] == pytest.approx((n, e, d), abs=0.01)
    assert count == 2
    assert set(seen["faults"]) == {"fs1"} and seen["faults"]["fs1"][0] == "bias"
    assert any(e["event"] == "fault_inject" and e["segment"]["channel"] == "fs1" for e in ev)
    said = [e["text"] for e in ev if e["event"] == "statustext"]
    assert "GCS link regained" in said, "; ".join(said)
    assert regained == "GCS link regained"  # and the ground station was told
    print(f"killed GCS: modes {modes}; disarmed {t_disarmed:.1f} s after the kill")


def _wait_for_output(path: Path, proc: subprocess.Popen[str], deadline: float) -> None:
    """Until ``proc`` (a ``quadftc gcs watch``) printed its first display: it is connected and
    has sent its first heartbeat; then one heartbeat period more."""
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"quadftc gcs watch exited: {path.read_text()}")
        if path.stat().st_size > 0:
            time.sleep(1.5)
            return
        time.sleep(0.1)
    raise AssertionError(f"the ground station process printed nothing: {path.read_text()}")


# ---- a killed or stopped vehicle: its logs ---------------------------------------------------
def _mavlogdump(tlog: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """pymavlink's mavlogdump.py (the venv's script) on a tlog, MAVLink 2."""
    tool = Path(sys.executable).parent / "mavlogdump.py"
    if not tool.exists():
        pytest.skip("mavlogdump.py is not installed next to this python")
    return subprocess.run(
        [sys.executable, str(tool), *args, str(tlog)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "MAVLINK20": "1"},
    )


def _tlog_records(tlog: Path) -> list[tuple[float, bytes]]:
    with open(tlog, "rb") as fh:
        return list(tlog_read(fh))


def _fly_a_little(port: int) -> Gcs:
    v = connect(port)
    v.arm()
    v.takeoff(1.0)
    return v


@pytest.mark.slow
def test_sigkill_leaves_readable_logs(tmp_path):
    """SIGKILL in flight: the state log up to the last flush (every 0.25 s) reads back whole
    with our reader, the tlog with mavlogdump.py and with ours (same record count), the event
    log line by line."""
    port = free_port()
    proc = start_vehicle(port, tmp_path, "--speed", "1", "--no-api")
    v = None
    try:
        v = _fly_a_little(port)
        v.wait_message("QFTC_LOOP_STATS", timeout=10)
        time.sleep(2.0)
        k_seen = v.latest("ATTITUDE").time_boot_ms
    finally:
        rc, _out, _err = stop(proc, signal.SIGKILL)
        if v is not None:
            v.close()
    assert rc == -signal.SIGKILL
    log = read_state_log(tmp_path)
    k = log["k"]
    assert k.size > 0 and k[0] == 1 and np.all(np.diff(k) == 1)
    assert k[-1] >= k_seen - 1000  # at most about a flush period behind the telemetry seen
    assert np.all(np.isfinite(log["x"])) and log["armed"][-1] == 1.0
    recs = _tlog_records(tmp_path / "vehicle.tlog")
    r = _mavlogdump(tmp_path / "vehicle.tlog")
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert len(lines) == len(recs) > 100
    assert any("HEARTBEAT" in ln for ln in lines) and any("COMMAND_ACK" in ln for ln in lines)
    ev = events(tmp_path)
    assert ev[0]["event"] == "start" and not any(e["event"] == "stop" for e in ev)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_sigterm_and_sigint_flush_everything(tmp_path, sig):
    """SIGTERM or Ctrl-C (SIGINT) in flight: exit 0, and the state log's last row is the final
    state the vehicle recorded in its ``stop`` event (tick count and state vector, exactly);
    every tick is there; the tlog holds the telemetry of the last ticks."""
    port = free_port()
    proc = start_vehicle(port, tmp_path, "--speed", "1", "--no-api")
    v = None
    try:
        v = _fly_a_little(port)
        time.sleep(1.5)
    finally:
        rc, out, err = stop(proc, sig)
        if v is not None:
            v.close()
    assert rc == 0, err
    assert "stopped at t =" in out
    ev = events(tmp_path)
    st = [e for e in ev if e["event"] == "stop"]
    assert len(st) == 1
    log = read_state_log(tmp_path)
    k = log["k"]
    assert k[0] == 1 and np.all(np.diff(k) == 1) and k[-1] == st[0]["k"]
    assert log["x"][-1].tolist() == st[0]["last_row_x"]  # bit for bit
    assert log["t"][-1] == pytest.approx((st[0]["k"] - 1) * 1e-3, abs=1e-9)
    assert bool(log["armed"][-1]) == st[0]["armed"]
    assert log["custom_mode"][-1] == custom_mode(st[0]["mode"])
    recs = _tlog_records(tmp_path / "vehicle.tlog")
    p = Codec(255, 190)
    att = [m.time_boot_ms for _t, raw in recs for m in p.parse(raw) if m.get_type() == "ATTITUDE"]
    assert att and max(att) >= st[0]["k"] - 20  # ATTITUDE is a 50 Hz stream
    assert ev[-1]["event"] == "link_totals"  # the last record: written after the stop
    r = _mavlogdump(tmp_path / "vehicle.tlog", "--types", "ATTITUDE")
    assert r.returncode == 0 and r.stdout.count("ATTITUDE") == len(att)


# ---- the log folder --------------------------------------------------------------------------
def _run_vehicle(log_dir: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "firmware_sim", "--no-api", "--bind-gcs", "0", "--duration",
         "0.5", "--speed", "max", "--log", str(log_dir), *extra],
        cwd=ROOT, capture_output=True, text=True, timeout=START_TIMEOUT_S,
    )  # fmt: skip


def test_unwritable_log_folder_is_a_clear_error_at_start(tmp_path):
    """A log folder under a regular file, and (not as root) a folder without write permission:
    exit code 2 and a message naming the folder, before anything flies."""
    f = tmp_path / "a-file"
    f.write_text("x")
    r = _run_vehicle(f / "logs")
    assert r.returncode == 2
    assert f"cannot write the log folder {f / 'logs'}" in r.stderr and "Traceback" not in r.stderr
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            r = _run_vehicle(ro)
        finally:
            ro.chmod(0o700)
        assert r.returncode == 2 and f"cannot write the log folder {ro}" in r.stderr


@contextlib.contextmanager
def _tmpfs(path: Path, size: str):
    """A tmpfs of ``size`` mounted on ``path`` (root only; skips otherwise)."""
    path.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def test_full_disk_at_start_is_a_clear_error(tmp_path):
    """A 32 KiB tmpfs (less than the start-up write test): exit code 2 naming the folder."""
    with _tmpfs(tmp_path / "small", "32k") as d:
        r = _run_vehicle(d / "logs")
    assert r.returncode == 2
    assert f"cannot write the log folder {d / 'logs'}: No space left on device" in r.stderr


def _watch_log_failure(port: int, proc: subprocess.Popen[str], file: str) -> tuple[Gcs, str]:
    """Connect, fly, and wait for the vehicle's STATUSTEXT about ``file``."""
    v = connect(port)
    v.arm()
    v.takeoff(1.0)
    end = time.monotonic() + 30
    said: list[str] = []
    while time.monotonic() < end and not said:
        said = [t for _w, _s, t in v.statustexts if "Log write failed" in t]
        time.sleep(0.1)
    assert said and file in said[0], list(v.statustexts)
    v.wait_mode("AUTO.LOITER", timeout=30)  # the takeoff finished: it keeps flying
    assert v.armed and proc.poll() is None
    return v, said[0]


@pytest.mark.slow
def test_enospc_in_flight_is_a_warning_not_a_crash(tmp_path):
    """The tlog on /dev/full (every write: ENOSPC): the vehicle says so (STATUSTEXT, stderr,
    events.jsonl), flies on, and exits 0 on SIGTERM with a whole state log."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    (tmp_path / "vehicle.tlog").symlink_to("/dev/full")
    port = free_port()
    proc = start_vehicle(port, tmp_path, "--speed", "2", "--no-api")
    v = None
    try:
        v, text = _watch_log_failure(port, proc, "vehicle.tlog")
        time.sleep(1.0)
    finally:
        rc, _out, err = stop(proc)
        if v is not None:
            v.close()
    assert rc == 0, err
    assert "cannot write" in err and "vehicle.tlog" in err and "No space left" in err
    assert "Traceback" not in err
    ev = events(tmp_path)
    le = [e for e in ev if e["event"] == "log_error"]
    assert le and le[0]["errno"] == 28 and le[0]["file"].endswith("vehicle.tlog")
    stop_ev = next(e for e in ev if e["event"] == "stop")
    assert stop_ev["log_errors"]["vehicle.tlog"] >= 1
    log = read_state_log(tmp_path)
    assert log["k"][-1] == stop_ev["k"] and np.all(np.diff(log["k"]) == 1)
    print(f"ENOSPC on the tlog: {text!r}; {stop_ev['log_errors']} failed writes")


@pytest.mark.slow
def test_disk_filling_up_in_flight_keeps_whole_rows(tmp_path):
    """The log folder on a 1 MiB tmpfs: state.bin fills it in about a second of flight. The
    vehicle warns and flies on; what was written reads back as whole rows (a failed block is cut
    back, never left half-written); SIGTERM still exits 0 (root only: skips otherwise)."""
    port = free_port()
    with _tmpfs(tmp_path / "disk", "1m") as d:
        proc = start_vehicle(port, d, "--speed", "1", "--no-api")
        v = None
        try:
            v, _text = _watch_log_failure(port, proc, "state.bin")
        finally:
            rc, _out, err = stop(proc)
            if v is not None:
                v.close()
        assert rc == 0, err
        assert "No space left on device" in err and "Traceback" not in err
        data = (d / "state.bin").read_bytes()
        log = read_state_log(d / "state.bin")
        hdr = log["header"].item()
        body = len(data) - len(b"QFTCSTATE1\n") - 4 - len(json.dumps(hdr).encode())
        assert body % (8 * hdr["width"]) == 0  # whole rows only
        k = log["k"]
        assert k.size > 100 and k[0] == 1 and np.all(np.isfinite(log["x"]))
        assert np.all(np.diff(k) >= 1)  # failed blocks are gaps, never torn rows
