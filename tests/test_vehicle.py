"""The real-time vehicle over loopback: a pymavlink client flies it end to end; determinism against
batch mode; commands, parameters, signing, offboard; the .tlog and the state log (also after
SIGKILL). Every socket binds 127.0.0.1; every wait is bounded."""

from __future__ import annotations

import ctypes
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from firmware_sim.config.scenario import parse_scenario
from firmware_sim.sim.simulation import Simulation
from firmware_sim.vehicle.config import VehicleConfig
from firmware_sim.vehicle.core import SimVehicle
from firmware_sim.vehicle.loop import TIMER_SLACK_NS, set_timer_slack
from firmware_sim.vehicle.mavlink.node import MavNode
from firmware_sim.vehicle.statelog import read_state_log
from link import frames
from link.dialect import dialect, make
from link.px4_modes import custom_mode

mavutil = mavutil
mav = dialect()
ROOT = Path(__file__).resolve().parents[1]
NAN7 = [math.nan] * 7


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


class Client:
    """A pymavlink ground station listening on 127.0.0.1:port (udpin), as QGC does on 14550."""

    def __init__(self, port: int, key: bytes | None = None) -> None:
        self.c = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        if key is not None:
            self.c.setup_signing(key, sign_outgoing=True)
        self.mav = self.c.mav
        self.texts: list[str] = []
        self.last_hb_wall = 0.0

    def recv(self, timeout: float = 0.2) -> Any:
        m = self.c.recv_match(blocking=True, timeout=timeout)
        if m is not None:
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
        now = time.monotonic()
        if now - self.last_hb_wall > 0.5:  # keep the GCS-link failsafe quiet
            self.last_hb_wall = now
            self.mav.heartbeat_send(6, 8, 0, 0, 4)
        return m

    def wait(
        self,
        typ: str | list[str],
        pred: Callable[[Any], bool] = lambda m: True,
        timeout: float = 10.0,
    ) -> Any:
        types = [typ] if isinstance(typ, str) else typ
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.recv(min(0.2, max(end - time.monotonic(), 0.01)))
            if m is not None and m.get_type() in types and pred(m):
                return m
        raise TimeoutError(f"no {types} matching within {timeout} s")

    def cmd(self, command: int, *p: float, timeout: float = 5.0) -> int:
        params = list(p) + [0.0] * (7 - len(p))
        self.mav.command_long_send(1, 1, command, 0, *params)
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout).result

    def set_mode(self, main: int, sub: int = 0) -> int:
        return self.cmd(176, 1, main, sub)

    def param_set(self, name: str, value: float, ptype: int = 9) -> Any:
        self.mav.param_set_send(1, 1, name.encode(), value, ptype)
        return self.wait("PARAM_VALUE", lambda m: m.param_id == name)

    def close(self) -> None:
        self.c.close()


def int_param(m: Any) -> int:
    """Decode a PARAM_ENCODE_BYTEWISE int32 PARAM_VALUE."""
    import struct

    return struct.unpack("<i", struct.pack("<f", m.param_value))[0]


def start_process(port: int, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "firmware_sim",
            "--gcs-udp",
            f"127.0.0.1:{port}",
            "--bind-gcs",
            "0",
            "--no-api",
            *extra,
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


# ---- end to end, the vehicle as a subprocess ---------------------------------------------------
@pytest.mark.slow
def test_pymavlink_flies_the_vehicle_end_to_end(tmp_path):
    port = free_port()
    cl = Client(port)
    t0 = time.monotonic()
    proc = start_process(port, "--speed", "5", "--log", str(tmp_path))
    try:
        hb = cl.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout=15)
        startup = time.monotonic() - t0
        assert hb.get_srcComponent() == 1
        assert (hb.type, hb.autopilot, hb.base_mode) == (2, 12, 1)
        assert hb.custom_mode == 50593792  # AUTO.LOITER
        assert startup < 15

        # health: PREARM_CHECK, GPS, GEOFENCE in present and health
        ss = cl.wait("SYS_STATUS")
        for bit in (0x10000000, 32, 1 << 20, 1):
            assert ss.onboard_control_sensors_present & bit
            assert ss.onboard_control_sensors_health & bit

        # parameter list
        cl.mav.param_request_list_send(1, 1)
        got: dict[str, Any] = {}
        first = cl.wait("PARAM_VALUE")
        got[first.param_id] = first
        while len(got) < first.param_count:
            m = cl.wait("PARAM_VALUE", timeout=3)
            got[m.param_id] = m
            assert m.param_count == first.param_count
        assert sorted(m.param_index for m in got.values()) == list(range(first.param_count))
        for name in (
            "SYS_FAILURE_EN",
            "MIS_TAKEOFF_ALT",
            "SYS_AUTOSTART",
            "COM_OF_LOSS_T",
            "COM_DL_LOSS_T",
            "QFTC_SR_ATT",
        ):
            assert name in got
        assert got["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
        assert int_param(got["SYS_FAILURE_EN"]) == 0

        # AUTOPILOT_VERSION: the ACK first, then the message
        cl.mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
        ack = cl.wait("COMMAND_ACK", lambda m: m.command == 512)
        assert ack.result == 0
        av = cl.wait("AUTOPILOT_VERSION")
        assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT

        # arm, take off to MIS_TAKEOFF_ALT
        assert cl.cmd(400, 1) == 0
        cl.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.base_mode & 128)
        assert cl.cmd(22, *NAN7) == 0
        cl.wait("HEARTBEAT", lambda m: m.custom_mode == custom_mode("AUTO.TAKEOFF"), 3)
        cl.wait("LOCAL_POSITION_NED", lambda m: m.z < -2.3, timeout=15)
        cl.wait("HEARTBEAT", lambda m: m.custom_mode == custom_mode("AUTO.LOITER"), 10)

        # upload a mission (global frame, relative altitude), read it back, fly it
        home = cl.wait("HOME_POSITION")
        lat0, lon0 = home.latitude * 1e-7, home.longitude * 1e-7
        ned = [(2.0, 0.0), (2.0, 2.0), (0.0, 0.0)]
        items = []
        for i, (n, e) in enumerate(ned):
            lat, lon, _ = frames.ned_to_global(n, e, 0.0, lat0, lon0, 0.0)
            items.append((i, round(lat * 1e7), round(lon * 1e7)))
        cl.mav.mission_count_send(1, 1, len(items), 0)
        for _ in items:
            req = cl.wait("MISSION_REQUEST_INT")
            _, x, y = items[req.seq]
            cl.mav.mission_item_int_send(
                1, 1, req.seq, 6, 16, 0, 1, 0, 0, 0, math.nan, x, y, 2.5, 0
            )
        assert cl.wait("MISSION_ACK").type == 0
        cl.mav.mission_request_list_send(1, 1, 0)
        assert cl.wait("MISSION_COUNT").count == 3
        cl.mav.mission_request_int_send(1, 1, 1, 0)
        it = cl.wait("MISSION_ITEM_INT")
        assert (it.seq, it.x, it.y) == (1, items[1][1], items[1][2])
        cl.mav.mission_ack_send(1, 1, 0, 0)

        assert cl.set_mode(4, 4) == 0
        reached = cl.wait("MISSION_ITEM_REACHED", lambda m: m.seq == 2, timeout=20)
        assert reached.seq == 2
        cl.wait("HEARTBEAT", lambda m: m.custom_mode == custom_mode("AUTO.LOITER"), 10)
        lp = cl.wait("LOCAL_POSITION_NED")
        assert abs(lp.x) < 0.3 and abs(lp.y) < 0.3 and abs(lp.z + 2.5) < 0.3

        # our fault message: f_a4 bias 2 m/s^2 acts on the plant and the estimate follows
        m = make(
            "QFTC_FAULT_INJECT",
            target_system=1,
            target_component=1,
            request_id=7,
            channel=3,
            fault_type=1,
            units=0,
            value=2.0,
            fraction=0,
            rate=0,
            amplitude=0,
            mean=0,
            std=0,
            hold_s=0,
            start_s=math.nan,
            duration_s=math.nan,
            time_origin=0,
        )
        cl.c.write(m.pack(cl.mav))
        ack = cl.wait("QFTC_FAULT_ACK", lambda m: m.request_id == 7)
        assert ack.result == 0
        cl.wait("QFTC_FAULT_TRUTH", lambda m: m.f_a[3] == pytest.approx(2.0))
        cl.wait("QFTC_FAULT_STATUS", lambda m: m.active_type[3] == 1)
        est = cl.wait("QFTC_FAULT_ESTIMATE", lambda m: abs(m.f_hat_a[3] - 2.0) < 0.3, 10)
        assert abs(est.f_hat_a[3] - 2.0) < 0.3
        # a rejected one: LOE fraction out of range
        m2 = make(
            "QFTC_FAULT_INJECT",
            defaults=True,
            target_system=1,
            target_component=1,
            request_id=8,
            channel=0,
            fault_type=2,
            fraction=1.5,
        )
        cl.c.write(m2.pack(cl.mav))
        ack = cl.wait("QFTC_FAULT_ACK", lambda m: m.request_id == 8)
        assert ack.result == 1 and "fraction" in ack.reason
        clr = make(
            "QFTC_FAULT_CLEAR", target_system=1, target_component=1, request_id=9, channel=255
        )
        cl.c.write(clr.pack(cl.mav))
        ack = cl.wait("QFTC_FAULT_ACK", lambda m: m.request_id == 9)
        assert ack.result == 0 and ack.segment_id == 1
        cl.wait("QFTC_FAULT_TRUTH", lambda m: m.f_a[3] == 0.0)

        # MAV_CMD_INJECT_FAILURE: denied until SYS_FAILURE_EN = 1, then GPS WRONG -> fs4..6 bias
        assert cl.cmd(420, 4, 4, 0) == 2
        pv = cl.param_set("SYS_FAILURE_EN", 1.0, 6)
        assert int_param(pv) == 1
        assert cl.cmd(420, 4, 4, 0) == 0
        tr = cl.wait("QFTC_FAULT_TRUTH", lambda m: m.f_s[3] != 0.0)
        assert tr.f_s[3] == pytest.approx(0.5) and tr.f_s[5] == pytest.approx(0.5)
        est = cl.wait("QFTC_FAULT_ESTIMATE", lambda m: abs(m.f_hat_s[3] - 0.5) < 0.1, 10)
        assert abs(est.f_hat_s[5] - 0.5) < 0.2
        assert cl.cmd(420, 1, 1, 0) == 3  # accelerometer: not in our fault model
        assert cl.cmd(420, 4, 0, 0) == 0  # OK: cleared
        cl.wait("QFTC_FAULT_TRUTH", lambda m: m.f_s[3] == 0.0)
        assert any("Fault" in t for t in cl.texts)

        # land, auto-disarm
        assert cl.cmd(21) == 0
        cl.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 4, 5)
        cl.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1 and not m.base_mode & 128, 30)
        cl.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 1, 5)
    finally:
        proc.send_signal(signal.SIGTERM)
        t_stop = time.monotonic()
        out, err = proc.communicate(timeout=10)
        cl.close()
    assert proc.returncode == 0, err
    assert time.monotonic() - t_stop < 3.0
    assert "binds" in out and "sends to" in out and "127.0.0.1" in out

    # the tlog: both directions, readable by mavutil
    tl = mavutil.mavlink_connection(str(tmp_path / "vehicle.tlog"))
    types: dict[tuple[int, str], int] = {}
    while True:
        m = tl.recv_match()
        if m is None:
            break
        key = (m.get_srcSystem(), m.get_type())
        types[key] = types.get(key, 0) + 1
    assert types.get((1, "HEARTBEAT"), 0) > 5
    assert types.get((255, "COMMAND_LONG"), 0) >= 5
    assert types.get((1, "QFTC_FAULT_ESTIMATE"), 0) > 100
    # the state log
    log = read_state_log(tmp_path / "state.bin")
    assert log["x"].shape[1] == 12 and log["x"].shape[0] > 10000
    assert np.all(np.diff(log["k"]) == 1)
    assert log["armed"].max() == 1.0 and log["armed"][-1] == 0.0


# ---- determinism --------------------------------------------------------------------------------
DET_DOC = {
    "duration_s": 3.0,
    "reference": {
        "type": "helix",
        "centre": [0.0, 0.0],
        "radius": 1.0,
        "period": 10.0,
        "altitude": 1.0,
        "climb_rate": 0.0,
        "ramp_time": 1.0,
    },
    "wind": {"speed_mps": 4.0},
    "controller": {"type": "absmc"},
    "observer": {"type": "nuio"},
    "faults": [
        {"channel": "fa4", "type": "bias", "value": 1.5, "start_s": 1.0, "end_s": 2.0},
        {"channel": "fs4", "type": "noise", "std": 0.05, "hold_s": 0.05, "start_s": 0.5},
    ],
}


def test_vehicle_at_max_speed_equals_batch(tmp_path):
    sc = parse_scenario(DET_DOC, "det.toml")
    batch = Simulation(sc).run()
    cfg = VehicleConfig(
        scenario=sc,
        speed=0.0,
        scripted=True,
        gcs_udp=("127.0.0.1", free_port()),
        bind_gcs=("127.0.0.1", 0),
        api_udp=None,
        bind_api=None,
        log_dir=tmp_path,
        max_sim_s=sc.duration_s,
    )
    veh = SimVehicle(cfg)
    veh.attach_node(MavNode(veh))
    veh.run()
    veh.close()
    log = read_state_log(tmp_path / "state.bin")
    n = sc.n_steps
    assert log["x"].shape[0] == n
    assert np.array_equal(log["x"], batch.field("x")[0])
    assert np.array_equal(log["est"], batch.field("est")[0], equal_nan=True)
    assert np.array_equal(log["u"], batch.field("u")[0])


# ---- services, in process ----------------------------------------------------------------------
@pytest.fixture
def flying(tmp_path):
    """A vehicle at speed 5 in a thread, with a client; yields (vehicle, client)."""
    port = free_port()
    cl = Client(port)
    cfg = VehicleConfig(
        speed=5.0,
        gcs_udp=("127.0.0.1", port),
        bind_gcs=("127.0.0.1", 0),
        api_udp=None,
        bind_api=None,
        log_dir=tmp_path,
    )
    veh = SimVehicle(cfg)
    veh.attach_node(MavNode(veh))
    th = threading.Thread(target=veh.run, daemon=True)
    th.start()
    cl.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
    try:
        yield veh, cl
    finally:
        veh.stop_event.set()
        th.join(3)
        veh.close()
        cl.close()


def test_unsupported_commands_params_and_retries(flying, tmp_path):
    veh, cl = flying
    assert cl.cmd(183, 1, 1500) == 3  # DO_SET_SERVO: unsupported at once
    cl.mav.command_int_send(1, 1, 0, 31000, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert cl.wait("COMMAND_ACK", lambda m: m.command == 31000).result == 3
    assert cl.cmd(512, 9999) == 3  # REQUEST_MESSAGE for something we do not have
    assert cl.cmd(420, 0, 1, 0) == 2  # INJECT_FAILURE denied: SYS_FAILURE_EN = 0
    # takeoff while disarmed: accepted, as PX4 (QGC arms after it); back to hold before arming
    assert cl.cmd(22, *NAN7) == 0 and veh.mode == "AUTO.TAKEOFF" and not veh.armed
    assert cl.set_mode(4, 3) == 0 and veh.takeoff_pending is None
    # COMMAND_INT arm
    cl.mav.command_int_send(1, 1, 0, 400, 0, 0, 1, 0, 0, 0, 0, 0, 0)
    assert cl.wait("COMMAND_ACK", lambda m: m.command == 400).result == 0
    # a retried command is acknowledged again but not applied twice
    for _ in range(2):
        cl.mav.command_long_send(1, 1, 400, 1, 0, 0, 0, 0, 0, 0, 0)
    acks = [cl.wait("COMMAND_ACK", lambda m: m.command == 400).result for _ in range(2)]
    assert acks == [0, 0]
    # out-of-range PARAM_SET: refused, the current value echoed, logged
    pv = cl.param_set("MIS_TAKEOFF_ALT", 100.0)
    assert pv.param_value == pytest.approx(2.5)
    pv = cl.param_set("MIS_TAKEOFF_ALT", 3.0)
    assert pv.param_value == pytest.approx(3.0) and veh.params["MIS_TAKEOFF_ALT"] == 3.0
    cl.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    pv = cl.wait("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert pv.param_index >= 0 and pv.param_count > 20
    # SET_MESSAGE_INTERVAL: ATTITUDE at 10 Hz of simulation time
    assert cl.cmd(511, 30, 100000) == 0
    assert veh.node.links[0].intervals[30] == 100
    assert cl.cmd(511, 30, 0) == 0
    assert veh.node.links[0].intervals[30] == 20
    # timesync and ping
    cl.mav.timesync_send(0, 123456)
    ts = cl.wait("TIMESYNC", lambda m: m.ts1 == 123456)
    assert ts.tc1 > 0
    cl.mav.ping_send(42, 7, 0, 0)
    assert cl.wait("PING", lambda m: m.seq == 7).target_system == 255
    text = (tmp_path / "events.jsonl").read_text()
    assert '"param_refused"' in text
    arms = [ln for ln in text.splitlines() if '"command"' in ln and '"command": 400' in ln]
    assert len(arms) == 2  # the COMMAND_INT arm and one of the two retried ones


def test_offboard_needs_a_stream_and_falls_back_to_hold(flying):
    _veh, cl = flying
    assert cl.set_mode(6) == 2  # no setpoint stream yet
    assert cl.cmd(400, 1) == 0

    def sp(n: float, e: float, d: float) -> None:
        cl.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, 2552, n, e, d, 0, 0, 0, 0, 0, 0, 0.0, 0
        )

    end = time.monotonic() + 0.3
    while time.monotonic() < end:
        sp(0.5, -0.5, -1.0)
        cl.recv(0.05)
    assert cl.set_mode(6) == 0
    # stream on until a position report within 0.2 m of the setpoint arrives (bounded: the
    # reports queue behind the vehicle's other telemetry on a slow machine, so a fixed wait
    # would read a stale one)
    reached, end = None, time.monotonic() + 10.0
    while reached is None and time.monotonic() < end:
        sp(0.5, -0.5, -1.0)
        m = cl.recv(0.05)
        if m is not None and m.get_type() == "LOCAL_POSITION_NED":
            if abs(m.x - 0.5) < 0.2 and abs(m.y + 0.5) < 0.2 and abs(m.z + 1.0) < 0.2:
                reached = m
    assert reached is not None, "offboard setpoint (0.5, -0.5, -1) m not reached in 10 s"
    # the stream stops: COM_OF_LOSS_T (1 s of wall time) later the vehicle holds
    cl.wait("HEARTBEAT", lambda m: m.custom_mode == custom_mode("AUTO.LOITER"), 4)
    assert any("offboard lost" in t for t in cl.texts)


def _param_list(cl: Client, timeout: float = 10.0) -> dict[str, Any]:
    """PARAM_REQUEST_LIST: every PARAM_VALUE by name (bounded by ``timeout``)."""
    cl.mav.param_request_list_send(1, 1)
    got: dict[str, Any] = {}
    first = cl.wait("PARAM_VALUE", timeout=timeout)
    got[first.param_id] = first
    end = time.monotonic() + timeout
    while len(got) < first.param_count and time.monotonic() < end:
        m = cl.recv(0.2)
        if m is not None and m.get_type() == "PARAM_VALUE":
            got[m.param_id] = m
    assert len(got) == first.param_count, (len(got), first.param_count)
    return got


def test_controller_and_observer_gains_are_parameters(flying, tmp_path):
    from firmware_sim import design_cache
    from firmware_sim.fcs import absmc, lmi

    veh, cl = flying
    got = _param_list(cl)
    axes = ("PHI", "THE", "PSI", "X", "Y", "Z")
    names = [f"QFTC_{a}_{g}" for a in axes for g in ("K", "A1", "A2", "KS", "BETA", "SIG")]
    names += [f"QFTC_{a}_{g}" for a in axes for g in ("GMAX", "DELTA")]
    for n in [*names, "QFTC_CF_WN", "QFTC_CF_ZETA", "QFTC_TILT_MAX", "QFTC_VEL_SRC"]:
        assert n in got and got[n].param_type == 9 - 3 * (n == "QFTC_VEL_SRC"), n
        spec = veh.params.spec(n)
        assert spec.min <= got[n].param_value <= spec.max and spec.units is not None
    # sane values: the packed defaults of the default scenario
    for a, axis in zip(axes, absmc.AXES, strict=True):
        sfx = ("K", "A1", "A2", "KS", "BETA", "SIG", "GMAX", "DELTA")
        for g, want in zip(sfx, absmc.DEFAULT_GAINS[axis], strict=True):
            assert got[f"QFTC_{a}_{g}"].param_value == pytest.approx(want, rel=1e-6)
        assert got[f"QFTC_{a}_DELTA"].param_value > 0
    assert got["QFTC_CF_WN"].param_value == pytest.approx(20.0)
    assert int_param(got["QFTC_OBS_PRESET"]) == 0 and got["QFTC_OBS_PRESET"].param_type == 6
    gamma0 = got["QFTC_OBS_GAMMA"].param_value
    assert 0.0 < gamma0 < 10.0
    # a set applies: echoed, re-read, and written into the controller's parameter vector
    slot = 5 * absmc.N_AXIS_GAINS + 2  # z's A2 in the ABSMC's parameter vector
    assert cl.param_set("QFTC_Z_A2", 6.5).param_value == pytest.approx(6.5)
    cl.mav.param_request_read_send(1, 1, b"QFTC_Z_A2", -1)
    assert cl.wait("PARAM_VALUE", lambda m: m.param_id == "QFTC_Z_A2").param_value == 6.5
    end = time.monotonic() + 2.0
    while veh.sim.ctrl_p[0, slot] != 6.5 and time.monotonic() < end:
        time.sleep(0.01)
    assert veh.sim.ctrl_p[0, slot] == 6.5
    # out of range, non-positive delta, read-only: refused, the current value echoed, logged
    assert cl.param_set("QFTC_Z_A2", 1e4).param_value == pytest.approx(6.5)
    assert cl.param_set("QFTC_Z_DELTA", 0.0).param_value == pytest.approx(0.1)
    assert cl.param_set("QFTC_OBS_GAMMA", 5.0).param_value == pytest.approx(gamma0)
    assert veh.sim.ctrl_p[0, slot] == 6.5
    # the observer design: a preset change while disarmed swaps the matrices
    design_cache.load_design(veh.scenario.airframe, lmi.PRESETS["quiet"], veh.dt)  # warm the cache
    mats0 = veh.sim.obs_params.copy()
    pv = cl.param_set("QFTC_OBS_PRESET", 1, ptype=6)
    assert int_param(pv) == 1
    assert not np.array_equal(mats0, veh.sim.obs_params)
    cl.mav.param_request_read_send(1, 1, b"QFTC_OBS_GAMMA", -1)
    g1 = cl.wait("PARAM_VALUE", lambda m: m.param_id == "QFTC_OBS_GAMMA").param_value
    assert g1 != pytest.approx(gamma0) and g1 > 0
    # ... and is refused while armed, with a clear STATUSTEXT
    assert cl.cmd(400, 1) == 0
    mats1 = veh.sim.obs_params.copy()
    pv = cl.param_set("QFTC_OBS_PRESET", 2, ptype=6)
    assert int_param(pv) == 1
    assert np.array_equal(mats1, veh.sim.obs_params)
    cl.wait("STATUSTEXT", lambda m: "armed" in m.text, timeout=3)
    assert any("QFTC_OBS_PRESET" in t for t in cl.texts)
    assert cl.param_set("QFTC_OBS_PRESET", 9, ptype=6) is not None  # out of range: echoed
    assert veh.params["QFTC_OBS_PRESET"] == 1
    text = (tmp_path / "events.jsonl").read_text()
    refused = [ln for ln in text.splitlines() if '"param_refused"' in ln]
    assert sum("QFTC_Z_A2" in ln for ln in refused) == 1
    assert any("QFTC_OBS_PRESET" in ln and "armed" in ln for ln in refused)
    assert '"observer_design"' in text


def test_signing_required_for_commands(tmp_path):
    key = bytes(range(32))
    kf = tmp_path / "key.hex"
    kf.write_text(key.hex())
    from firmware_sim.vehicle.config import read_signing_key

    assert read_signing_key(kf) == key
    port = free_port()
    cfg = VehicleConfig(
        speed=5.0,
        gcs_udp=("127.0.0.1", port),
        bind_gcs=("127.0.0.1", 0),
        api_udp=None,
        bind_api=None,
        signing_key=key,
        log_dir=tmp_path,
    )
    veh = SimVehicle(cfg)
    veh.attach_node(MavNode(veh))
    th = threading.Thread(target=veh.run, daemon=True)
    th.start()
    plain = Client(port)
    try:
        plain.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        plain.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        with pytest.raises(TimeoutError):
            plain.wait("COMMAND_ACK", timeout=1.0)
        assert not veh.armed
        # a signed client is obeyed
        signed = plain
        signed.c.setup_signing(key, sign_outgoing=True)
        signed.mav.command_long_send(1, 1, 183, 0, 0, 0, 0, 0, 0, 0, 0)
        assert signed.wait("COMMAND_ACK", lambda m: m.command == 183).result == 3
        # a replayed signed packet is rejected
        pkt = signed.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(signed.mav)
        signed.c.write(pkt)
        assert signed.wait("COMMAND_ACK", lambda m: m.command == 400).result == 0
        before = veh.node.signing_rejections
        signed.c.write(pkt)
        time.sleep(0.3)
        signed.recv(0.1)
        assert veh.node.signing_rejections > before
        assert key.hex() not in (tmp_path / "events.jsonl").read_text()
    finally:
        veh.stop_event.set()
        th.join(3)
        veh.close()
        plain.close()
    assert "signing_reject" in (tmp_path / "events.jsonl").read_text()


# ---- logs ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_state_log_survives_sigkill(tmp_path):
    port = free_port()
    proc = start_process(port, "--speed", "1", "--log", str(tmp_path))
    try:
        deadline = time.monotonic() + 20
        p = tmp_path / "state.bin"
        while time.monotonic() < deadline:
            if p.exists() and p.stat().st_size > 8 * 140 * 2500:
                break
            time.sleep(0.1)
        time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=5)
    log = read_state_log(p)
    assert log["x"].shape[0] >= 2500
    assert np.all(np.diff(log["k"]) == 1)
    assert np.all(np.isfinite(log["x"]))
    tl = mavutil.mavlink_connection(str(tmp_path / "vehicle.tlog"))
    assert tl.recv_match(type="HEARTBEAT") is not None


# ---- failsafes ----------------------------------------------------------------------------------
def _bare_vehicle(tmp_path: Path, speed: float) -> SimVehicle:
    cfg = VehicleConfig(
        speed=speed, gcs_udp=None, bind_gcs=None, api_udp=None, bind_api=None, log_dir=tmp_path
    )
    return SimVehicle(cfg)


def test_divergence_failsafe_cuts_the_motors(tmp_path):
    from firmware_sim.model.faults import FaultSegment

    veh = _bare_vehicle(tmp_path, 0.0)
    assert veh.arm(True)[0] == 0
    assert veh.takeoff(2.0)[0] == 0
    veh.cfg.max_sim_s = 8.0
    veh.run()
    assert veh.mode == "AUTO.LOITER" and veh.armed
    veh.inject_fault(FaultSegment(channel="fa1", kind="bias", value=400.0, start_s=veh.t))
    veh.cfg.max_sim_s = 0.5
    veh.run()
    assert not veh.armed and veh.failsafe is not None
    assert any("FAILSAFE" in t for _s, t in veh.events)
    veh.clear_faults(None)
    veh.cfg.max_sim_s = 5.0
    veh.run()  # motors off: it falls and rests on the ground
    assert veh.sim.x[0, 10] == pytest.approx(0.0, abs=1e-6)
    assert not veh.armed
    assert veh.arm(True)[0] == 0  # and can be armed again
    veh.close()
    assert '"failsafe"' in (tmp_path / "events.jsonl").read_text()


def test_gcs_link_loss_holds_then_lands(tmp_path):
    veh = _bare_vehicle(tmp_path, 5.0)
    veh.params.set("COM_DL_LOSS_T", 1)
    veh.params.set("QFTC_DLL_LAND_T", 1.0)
    veh.params.set("NAV_DLL_ACT", 1)  # hold (PX4's default 0 takes no action)
    veh.gcs_heartbeat()
    veh.arm(True)
    veh.takeoff(1.5)
    th = threading.Thread(target=veh.run, daemon=True)
    modes = []
    try:
        th.start()
        end = time.monotonic() + 8
        while time.monotonic() < end and veh.mode != "AUTO.LAND":
            with veh.lock:
                if veh.mode == "AUTO.LOITER" and veh._dl_lost_since is None:
                    veh.gcs_heartbeat()  # keep the link alive until the takeoff is done
                    if veh.t > 8.0:
                        break
            time.sleep(0.05)
        end = time.monotonic() + 6
        while time.monotonic() < end and veh.mode != "AUTO.LAND":
            if not modes or modes[-1] != veh.mode:
                modes.append(veh.mode)
            time.sleep(0.02)
        modes.append(veh.mode)
    finally:
        veh.stop_event.set()
        th.join(3)
        veh.close()
    assert modes[-1] == "AUTO.LAND"
    text = (tmp_path / "events.jsonl").read_text()
    assert "gcs_link_loss" in text and "gcs_link_loss_land" in text


def test_cli_parser_wiring():
    import argparse

    from firmware_sim.vehicle.app import add_vehicle_parser, config_from_args, run

    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd")
    add_vehicle_parser(sub)
    a = ap.parse_args(["vehicle", "--speed", "max", "--bind-gcs", "0", "--home", "1,2,3"])
    assert a.func is run
    cfg = config_from_args(a)
    assert cfg.speed == 0.0 and cfg.bind_gcs == ("127.0.0.1", 0) and cfg.home == (1.0, 2.0, 3.0)
    assert cfg.gcs_udp == ("127.0.0.1", 14550) and cfg.bind_api == ("127.0.0.1", 14580)


def test_a_vehicle_run_in_process_gives_the_callers_signal_handlers_back(capsys):
    """``quadftc vehicle`` catches SIGINT and SIGTERM while it flies; run in process (a test, a
    notebook) it gives the caller's handlers back when it returns, after a flight and after a
    start that fails (a port another socket holds: exit 2)."""
    from firmware_sim.vehicle.app import main

    def handlers() -> dict:
        return {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    before = handlers()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    held.bind(("127.0.0.1", 0))
    try:
        common = ["--speed", "max", "--no-api", "--duration", "0.05"]
        common += ["--gcs-udp", f"127.0.0.1:{sink.getsockname()[1]}"]
        assert main([*common, "--bind-gcs", "0"]) == 0
        assert handlers() == before
        assert main([*common, "--bind-gcs", str(held.getsockname()[1])]) == 2
        assert handlers() == before
    finally:
        sink.close()
        held.close()
    assert "cannot bind" in capsys.readouterr().err


def test_start_paused_needs_scripted():
    r = subprocess.run(
        [sys.executable, "-m", "firmware_sim", "--start-paused", "--no-api", "--bind-gcs", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "--start-paused: needs --scripted" in r.stderr


def test_legacy_float_mission_items_convert_in_every_frame():
    from firmware_sim.vehicle.mavlink.mission import _ItemInt
    from link.dialect import make

    glob = make("MISSION_ITEM", defaults=True, frame=3, x=47.397742, y=8.545594, z=10.0, seq=0)
    g = _ItemInt(glob)
    assert (g.frame, g.x, g.y) == (6, 473977420, 85455940)
    local = make("MISSION_ITEM", defaults=True, frame=1, x=10.0, y=-2.5, z=-3.0, seq=1)
    loc = _ItemInt(local)
    assert (loc.frame, loc.x, loc.y) == (1, 100000, -25000)  # 1e-4 m, as MISSION_ITEM_INT


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_TIMERSLACK is Linux's")
def test_loop_thread_timer_slack_is_cut():
    """The pacing's sleep to the deadline ends on time only with the loop thread's timer slack
    cut from the kernel's 50 us to TIMER_SLACK_NS; the kernel, asked for the thread's slack,
    says so."""
    prctl = ctypes.CDLL(None, use_errno=True).prctl
    seen: dict[str, Any] = {}

    def body() -> None:
        seen["before"] = prctl(30, 0, 0, 0, 0)  # PR_GET_TIMERSLACK: the thread's slack [ns]
        seen["ok"] = set_timer_slack(TIMER_SLACK_NS)
        seen["after"] = prctl(30, 0, 0, 0, 0)

    th = threading.Thread(target=body)  # not the test process's main thread
    th.start()
    th.join()
    assert seen["ok"] is True
    assert seen["after"] == TIMER_SLACK_NS
    assert seen["before"] != TIMER_SLACK_NS
