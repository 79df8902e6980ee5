"""A Zenoh router killed (SIGKILL, then SIGTERM), then frozen (SIGSTOP: found dead at the end
of the lease) and each time restarted on the same port while a vehicle flies through it: the vehicle process and the ground station reconnect by themselves (Zenoh
client mode retries ``connect/retry``), telemetry resumes, commands are answered again, and
what was lost is counted on both sides (the transports' outage counters, the samples missing
from the other side's sequence numbers, MAVLink sequence gaps). Loopback only, every wait
bounded, every process and session closed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from ground_station.client import Vehicle
from link.processes import stop_process
from link.router import start_router_process
from link.udp import free_port
from link.zenoh_link import ZenohTransport

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
#: the vehicle's speed-up: the takeoff takes about 1 s of wall time
SPEED = "4"
#: wall seconds the router stays down
OUTAGE_S = 1.0
ALT_M = 1.5
#: the Zenoh lease of every session [ms]: a frozen router is declared dead after it
LEASE_MS = 2000


_stop = stop_process


def _call(out: list[BaseException | None], fn: Any, timeout: float) -> None:
    try:
        fn(timeout=timeout)
        out.append(None)
    except BaseException as e:
        out.append(e)


def _link_status(log_dir: Path) -> dict[str, Any]:
    """The vehicle's ``link_status`` record of its Zenoh link (written when it stops)."""
    recs = [json.loads(ln) for ln in (log_dir / "events.jsonl").read_text().splitlines()]
    found = [r for r in recs if r["event"] == "link_status" and r["link"] == "ZEN"]
    assert len(found) == 1, recs[-5:]
    return found[0]


def test_router_killed_and_restarted_under_a_flying_vehicle(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"  # fixed: the router comes back on the same port
    lease = tmp_path / "lease.json5"
    lease.write_text(json.dumps({"transport": {"link": {"tx": {"lease": LEASE_MS}}}}))
    router = start_router_process(ep, "--config", str(lease))
    log_dir, err_path = tmp_path / "vlog", tmp_path / "vehicle.stderr"
    log_dir.mkdir()
    cmd = [sys.executable, "-m", "firmware_sim", "--speed", SPEED, "--no-api", "--bind-gcs",
           "0", "--gcs-udp", f"127.0.0.1:{free_port()}", "--log", str(log_dir),
           "--zenoh-connect", ep, "--zenoh-mode", "client", "--zenoh-config", str(lease)]  # fmt: skip
    with open(err_path, "w") as err:
        veh = subprocess.Popen(
            cmd, cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"},
            stdout=subprocess.DEVNULL, stderr=err,
        )  # fmt: skip
    outages: list[dict[str, Any]] = []
    try:
        with Vehicle.connect(f"zenoh://{ep}/1?mode=client&lease={LEASE_MS}", timeout=60) as gcs:
            zt = gcs.transport
            assert isinstance(zt, ZenohTransport) and zt.connected
            gcs.wait_ready(30)
            gcs.arm(timeout=10)
            gcs.takeoff(ALT_M, timeout=10)
            gcs.wait_mode("AUTO.LOITER", 60)
            for sig in (signal.SIGKILL, signal.SIGTERM, signal.SIGSTOP):
                lost0 = zt.stats["lost"]
                # a command sent as the router goes: retried until it is answered
                pending: list[BaseException | None] = []
                th = threading.Thread(target=_call, args=(pending, gcs.hold, 40.0), daemon=True)
                router.send_signal(sig)
                th.start()
                if sig != signal.SIGSTOP:
                    router.wait(10)
                t_gone = time.monotonic()
                # a frozen router keeps its TCP links: it is found dead at the end of the lease
                assert zt.wait_connected(10 + LEASE_MS / 1e3, connected=False)
                found_s = time.monotonic() - t_gone
                assert zt.wait_event("1", "leave", 10)  # the vehicle's token went with it
                # what was already on its way in is handled: wait (bounded) until the count
                # stops changing for 0.3 s
                rx_a, quiet_until, limit = -1, 0.0, time.monotonic() + 10
                while time.monotonic() < limit:
                    n_rx = gcs.stats["rx_from_vehicle"]
                    if n_rx != rx_a:
                        rx_a, quiet_until = n_rx, time.monotonic() + 0.3
                    elif time.monotonic() >= quiet_until:
                        break
                    time.sleep(0.02)
                time.sleep(OUTAGE_S)
                rx_down = gcs.stats["rx_from_vehicle"] - rx_a
                if sig == signal.SIGSTOP:
                    router.kill()  # a frozen process dies on SIGKILL too
                    router.wait(10)
                # the same port, a new router (a new Zenoh id)
                router = start_router_process(ep, "--config", str(lease))
                t_up = time.monotonic()
                assert zt.wait_connected(15)
                reconnect_s = time.monotonic() - t_up
                assert zt.wait_event("1", "join", 15)  # the vehicle is back
                hb = gcs.wait_message("HEARTBEAT", timeout=15)  # telemetry resumes
                th.join(35)
                assert pending == [None]  # the command from the outage was answered
                assert hb.base_mode & 128  # still armed: it hovered through the outage
                gcs.hold(timeout=10)  # a command is answered again (COMMAND_ACK)
                assert gcs.param_get("MIS_TAKEOFF_ALT", timeout=10) == pytest.approx(2.5)
                pos = gcs.position_ned
                assert pos is not None and pos[2] == pytest.approx(-ALT_M, abs=0.3)
                st = zt.link_status()
                outages.append(
                    {
                        "signal": sig.name,
                        "reconnect_after_router_ready_s": round(reconnect_s, 3),
                        "found_gone_after_s": round(found_s, 3),
                        "received_while_down": rx_down,
                        "samples_lost": zt.stats["lost"] - lost0,
                        **{k: st[k] for k in ("disconnects", "reconnects", "disconnected_s")},
                    }
                )
            gcs.land(timeout=10)
            gcs.wait_disarmed(60)
            final = zt.link_status()
            seq_lost = gcs.stats["seq_lost"]
            lq = gcs.link_quality()  # what `quadftc gcs watch` shows: the transport's counts
            assert lq["transport"]["disconnects"] == 3 and lq["transport"]["connected"]
        assert _stop(veh) == 0
    finally:
        _stop(veh)
        _stop(router)
    vst = _link_status(log_dir)
    err_text = err_path.read_text()
    print(
        f"\nrouter restarts: {outages}\nground station: {final}, MAVLink seq gaps {seq_lost}"
        f"\nvehicle: { {k: v for k, v in vst.items() if k not in ('wall_unix', 'links')} }"
    )
    # each side saw the three outages begin and end, once each
    assert final["disconnects"] == final["reconnects"] == 3
    assert vst["disconnects"] == vst["reconnects"] == 3 and vst["connected"]
    # nothing arrived while the router was down, and what the vehicle sent meanwhile is
    # missing from its sequence numbers at the ground station (plus what was in flight)
    assert all(o["received_while_down"] == 0 for o in outages)
    assert vst["sent_while_disconnected"] > 0
    assert final["lost"] >= vst["sent_while_disconnected"]
    # (MAVLink's own 8-bit sequence numbers cannot count this: an outage loses hundreds of
    # messages, a whole number of 256-wraps plus a remainder; seq_lost is printed above)
    # the ground station's commands and heartbeats sent during the outages were counted,
    # and the vehicle found them missing from our sequence numbers
    assert final["reliable_while_disconnected"] >= 2  # the commands' first attempts
    assert vst["lost"] >= final["sent_while_disconnected"]
    # and both told their user: a warning on each loss and each reconnection
    assert err_text.count("lost its last Zenoh link") == 3, err_text[-2000:]
    assert err_text.count("reconnected (router") == 3, err_text[-2000:]


def test_client_started_before_its_router_waits_with_connect_timeout() -> None:
    """Zenoh clients fail at once without a router (``ZenohOpenError``, tested in
    test_link_zenoh.py); with ``connect/timeout_ms`` the open waits for it, retrying."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    routers: list[subprocess.Popen[Any]] = []
    timer = threading.Timer(0.5, lambda: routers.append(start_router_process(ep)))
    timer.start()
    try:
        with ZenohTransport(
            "vehicle", "1", connect=[ep], mode="client",
            config_overrides={"connect/timeout_ms": 30_000},
        ) as veh:  # fmt: skip
            assert veh.connected  # it opened once the router was there (0.5 s + its start)
            assert veh.link_status()["disconnects"] == 0  # never connected before: no outage
    finally:
        timer.join(15)
        for r in routers:
            _stop(r)
