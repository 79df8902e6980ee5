"""Several vehicles on PX4 SITL's multi-instance layout: ``quadftc vehicle --instance N``'s
ports and system id, ``quadftc gcs watch --all`` over UDP, and a client per vehicle on the
ground-station port they all send to. Vehicle processes over loopback; every wait is bounded,
and the end-to-end tests bind free ports, not the instances' fixed ones."""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import pytest
from vehicle_processes import heartbeats, start_vehicle

from firmware_sim.vehicle.app import config_from_args, configure_parser
from ground_station import gcs
from ground_station.client import Vehicle
from ground_station.gcs.fleet import HEARTBEAT_TIMEOUT_S
from link.dialect import MAV_MODE_FLAG_SAFETY_ARMED
from link.processes import stop_process
from link.px4_ports import MAX_INSTANCE, instance_ports
from link.udp import free_port

ROOT = Path(__file__).resolve().parents[1]
SPEED = "5"


def test_instance_ports_are_px4_sitls():
    p = instance_ports(0)
    assert (p.sysid, p.gcs_bind, p.gcs_remote, p.api_bind, p.api_remote) == (
        1, 18570, 14550, 14580, 14540,
    )  # fmt: skip
    assert instance_ports(9).api_remote == 14549
    # from instance 10 every API link sends to 14549: 14540 + 10 is the ground station's port
    assert instance_ports(10).api_remote == 14549 and instance_ports(10).api_bind == 14590
    last = instance_ports(MAX_INSTANCE)
    assert last.sysid == 250 and last.gcs_bind == 18570 + 249
    for bad in (-1, MAX_INSTANCE + 1, True, 1.5):
        with pytest.raises(ValueError, match="instance"):
            instance_ports(bad)


def _config(*argv: str):
    parser = argparse.ArgumentParser()
    configure_parser(parser)
    return config_from_args(parser.parse_args(list(argv)))


def test_vehicle_instance_flag_sets_the_system_id_and_ports_and_flags_override_it():
    c = _config("--instance", "12")
    assert c.sysid == 13
    assert c.bind_gcs == ("127.0.0.1", 18582) and c.gcs_udp == ("127.0.0.1", 14550)
    assert c.bind_api == ("127.0.0.1", 14592) and c.api_udp == ("127.0.0.1", 14549)
    c = _config("-i", "3", "--sysid", "40", "--bind-gcs", "0", "--no-api")
    assert c.sysid == 40 and c.bind_gcs == ("127.0.0.1", 0) and c.bind_api is None
    for bad in ("0", "251"):
        with pytest.raises(ValueError, match=f"--sysid {bad}: expected 1..250"):
            _config("--sysid", bad)
    default = _config()
    assert (default.sysid, default.bind_gcs[1], default.api_udp[1]) == (1, 18570, 14540)


def test_an_instance_outside_the_range_exits_2_naming_it():
    r = subprocess.run(
        [sys.executable, "-m", "firmware_sim", "--instance", "250"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2
    assert "instance 250: expected 0..249" in r.stderr


def _start(port: int, sysid: int, *api: str) -> subprocess.Popen:
    """A vehicle of system ``sysid`` whose ground-station link sends to ``port``; its API link
    (bound to a free port) only with ``api`` (``"--api-udp", "HOST:PORT"``)."""
    links = [*api, "--bind-api", "0"] if api else ["--no-api"]
    return start_vehicle(
        "--sysid", str(sysid), "--gcs-udp", f"127.0.0.1:{port}", "--bind-gcs", "0", *links,
        speed=SPEED,
    )  # fmt: skip


_stop = stop_process


@pytest.fixture
def fleet():
    """Vehicles 1, 2 and 3 sending to one free port, as PX4's instances send to 14550."""
    port = free_port()
    procs = {n: _start(port, n) for n in (1, 2, 3)}
    try:
        yield port, procs
    finally:
        for p in procs.values():
            _stop(p)


@pytest.mark.slow
def test_watch_all_lists_every_vehicle_sending_to_the_port_and_marks_one_that_goes(fleet):
    port, procs = fleet
    # every vehicle starts (a kernel load from the cache, or a compile when it is cold) before
    # the watch's window counts: one that is still starting would be missing from its tables
    for sysid in procs:
        with Vehicle.connect(f"udp://127.0.0.1:{port}", sysid=sysid, timeout=120) as v:
            v.wait_ready(30)
    watch = subprocess.Popen(
        [sys.executable, "-m", "ground_station.cli", "gcs", "watch", "--all",
         "--url", f"udp://127.0.0.1:{port}", "--duration", str(3 + HEARTBEAT_TIMEOUT_S + 3)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        time.sleep(3)
        _stop(procs[2])
        out, err = watch.communicate(timeout=60)
    finally:
        _stop(watch)
    assert watch.returncode == 0, err
    tables = [
        {r.split()[0]: r for r in t.splitlines()[1:] if r.strip()}
        for t in out.split("vehicle  alive")
        if t.strip()
    ]
    # one line a second; every vehicle is listed from its first HEARTBEAT (1 Hz), none GONE
    all_up = [
        t for t in tables if {v: r.split()[1] for v, r in t.items()} == dict.fromkeys("123", "yes")
    ]
    assert all_up, out
    assert all("GONE" not in r for t in tables[: tables.index(all_up[0])] for r in t.values())
    last = out.split("vehicle  alive")[-1].splitlines()[1:]
    assert [r.split()[0] for r in last if r.strip()] == ["1", "2", "3"]  # numeric order
    rows = {r.split()[0]: r for r in last if r.strip()}
    assert "GONE" in rows["2"] and " yes " in rows["1"] and " yes " in rows["3"], last


@pytest.mark.slow
def test_a_client_on_the_shared_port_commands_its_own_vehicle_only(fleet):
    port, _ = fleet
    with Vehicle.connect(f"udp://127.0.0.1:{port}", sysid=2, timeout=120) as v:
        v.wait_ready(30)
        v.arm(timeout=30)
        assert v.armed
    armed = {
        vid: bool(hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        for vid, hb in heartbeats(port, 4.0).items()
    }
    assert armed == {"1": False, "2": True, "3": False}


def test_an_instance_binds_and_sends_where_its_start_table_says():
    """``quadftc vehicle -i 37`` as docs/vehicle.md shows it (for one simulated second)."""
    r = subprocess.run(
        [sys.executable, "-m", "firmware_sim", "-i", "37", "--speed", "max", "--duration", "1"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    table = r.stdout + r.stderr
    assert "GCS   127.0.0.1:18607" in table and "127.0.0.1:14550" in table
    assert "API   127.0.0.1:14617" in table and "127.0.0.1:14549" in table
    assert "sysid 38 " in table


@pytest.mark.slow
def test_one_program_flies_two_vehicles_at_once_on_their_api_ports():
    """As MAVSDK does: one client per vehicle, each on the port its API link sends to; both
    take off together to their own altitudes and land, while their ground-station links share
    one port where a listener sees both fly."""
    gcs_port, api = free_port(), {1: free_port(), 2: free_port()}
    procs = {n: _start(gcs_port, n, "--api-udp", f"127.0.0.1:{api[n]}") for n in (1, 2)}
    try:
        with (
            Vehicle.connect(f"udp://127.0.0.1:{api[1]}", sysid=1, timeout=120) as one,
            Vehicle.connect(f"udp://127.0.0.1:{api[2]}", sysid=2, timeout=120) as two,
        ):
            for v in (one, two):
                v.wait_ready(30)
                v.arm(timeout=30)
            one.takeoff(1.5)
            two.takeoff(2.5)
            for v in (one, two):
                v.wait_mode("AUTO.LOITER", 60)
            assert one.position_ned[2] == pytest.approx(-1.5, abs=0.05)
            assert two.position_ned[2] == pytest.approx(-2.5, abs=0.05)
            armed = {
                vid: bool(hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
                for vid, hb in heartbeats(gcs_port, 3.0).items()
            }
            assert armed == {"1": True, "2": True}
            for v in (one, two):
                v.land()
            for v in (one, two):
                v.wait_disarmed(120)
    finally:
        for p in procs.values():
            _stop(p)


def test_watch_all_on_a_udpout_url_exits_2_naming_it(capsys):
    """``udpout://`` reaches one vehicle's port: --all refuses it before listening anywhere."""
    assert gcs.main(["watch", "--all", "--url", "udpout://127.0.0.1:1", "--duration", "1"]) == 2
    assert "udpout://127.0.0.1:1: --all listens where the vehicles send" in capsys.readouterr().err
