"""Bad parameters, commands, missions, setpoints and faults are refused with a clear reason and
leave the vehicle as it was; a non-finite value anywhere in the loop trips the failsafe.

Every test drives a real vehicle and its node in process, one UDP datagram at a time over
127.0.0.1 (the fuzzer's :class:`Target`, ``benchmarks/fuzzing/target.py``: send, ``node.poll()``, two ticks,
``node.emit()``), so the real decoding and dispatch are tested; no threads, no timing.
"""

from __future__ import annotations

import json
import math
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from benchmark_scripts import load_benchmark

from firmware_sim.config.errors import ConfigError
from firmware_sim.config.faults import parse_segment
from firmware_sim.fcs.reference import REF_SIZE
from firmware_sim.model.faults import MAX_MAGNITUDE, MIN_HOLD_S, FaultSegment
from firmware_sim.vehicle.limits import MAX_FAULT_SEGMENTS, MAX_MISSION_ITEMS
from firmware_sim.vehicle.modes import MODE_LOITER, MODE_MISSION, MODE_OFFBOARD
from link.dialect import MAV_RESULT_DENIED, MAV_RESULT_FAILED, MAV_RESULT_UNSUPPORTED

Target = load_benchmark("fuzzing.target").Target
C = load_benchmark("fuzzing.inputs").CLASSES
NAN = math.nan
INF = math.inf


@pytest.fixture
def tg(tmp_path):
    t = Target(log_dir=tmp_path, capture=True, rebuild=False)
    yield t
    t.close()


def events(tmp_path: Path, name: str) -> list[dict]:
    lines = (tmp_path / "events.jsonl").read_text().splitlines()
    return [r for r in map(json.loads, lines) if r["event"] == name]


def cmd(tg, command: int, *p: float, target: tuple[int, int] = (1, 1)) -> int | None:
    """COMMAND_LONG; returns the ACK's result (None: no ACK)."""
    p = list(p) + [0.0] * (7 - len(p))
    assert tg.send(C["COMMAND_LONG"](*target, command, 0, *p)) == []
    acks = [a for a in tg.replies("COMMAND_ACK") if a.command == command]
    return acks[-1].result if acks else None


def texts(tg) -> str:
    return "".join(m.text for m in tg.replies("STATUSTEXT"))  # chunks of 50 characters


def fly(tg, ticks: int) -> None:
    assert tg.fly(ticks) == []


def airborne(tg, alt: float = 2.0) -> None:
    assert cmd(tg, 400, 1) == 0
    assert cmd(tg, 22, *([NAN] * 6), 488.0 + alt) == 0
    fly(tg, 6000)
    assert tg.veh.mode == MODE_LOITER and abs(tg.veh.sim.x[0, 10] - alt) < 0.05


# ---- parameters ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "value", "reason"),
    [
        ("MIS_TAKEOFF_ALT", NAN, "param_non_finite"),
        ("MIS_TAKEOFF_ALT", INF, "param_non_finite"),
        ("MIS_TAKEOFF_ALT", -INF, "param_non_finite"),
        ("MIS_TAKEOFF_ALT", 100.0, "param_out_of_range"),
        ("QFTC_MAX_TILT", -0.1, "param_out_of_range"),
        ("COM_DL_LOSS_T", 2.5, "param_not_integer"),
        ("QFTC_OBS_GAMMA", 1.0, "param_read_only"),
        ("NO_SUCH_PARAM", 1.0, "param_unknown"),
    ],
)
def test_bad_param_set_is_refused_and_counted(tg, tmp_path, name, value, reason):
    before = dict(tg.veh.params.values)
    assert tg.send(C["PARAM_SET"](1, 1, name.encode(), value, 9)) == []
    assert tg.veh.params.values == before
    assert tg.node.rejections[reason] == 1
    rec = events(tmp_path, "input_reject")[-1]
    assert rec["reason"] == reason and rec["msg"] == "PARAM_SET" and rec["total"] == 1
    if reason != "param_unknown":  # the current value is echoed
        pv = tg.replies("PARAM_VALUE")[-1]
        v = pv.param_value
        if pv.param_type == 6:  # INT32, bytewise
            v = struct.unpack("<i", struct.pack("<f", v))[0]
        assert pv.param_id == name and v == pytest.approx(before[name])


def test_rejections_are_summarised_by_statustext_and_sys_status(tg, tmp_path):
    for v in (NAN, 1e9, -5.0):
        tg.send(C["PARAM_SET"](1, 1, b"MPC_XY_CRUISE", v, 9))
    tg.node._reject_reported = (-math.inf, 0)  # the 5 s period has passed
    tg.send(C["PARAM_REQUEST_READ"](1, 1, b"MPC_XY_CRUISE", -1))
    assert "Rejected 3 input(s): param_out_of_range 2, param_non_finite 1" in texts(tg)
    rec = events(tmp_path, "input_rejections")[-1]
    assert rec["param_out_of_range"] == 2 and rec["param_non_finite"] == 1
    st = tg.node.build(1)  # SYS_STATUS: errors_count1 = the handlers' rejections
    assert st.errors_count1 == 3


# ---- commands ------------------------------------------------------------------------------
def test_unknown_and_misaddressed_commands(tg):
    assert cmd(tg, 31000, 1, 2, 3) == MAV_RESULT_UNSUPPORTED
    assert tg.node.rejections["command_unsupported"] == 1
    # addressed to vehicle 2 or to another component: ignored (no ACK), counted, not applied
    assert cmd(tg, 400, 1, target=(2, 1)) is None
    assert cmd(tg, 400, 1, target=(1, 190)) is None
    assert not tg.veh.armed and tg.node.rejections["wrong_target"] == 2
    assert cmd(tg, 400, NAN) == MAV_RESULT_DENIED and not tg.veh.armed


def test_takeoff_altitude_and_feasibility(tg):
    assert cmd(tg, 400, 1) == 0
    ref = tg.veh.ref_row.copy()
    for alt in (1e9, 488.0 + 60.0):  # AMSL: 1e9 m, 60 m above home
        assert cmd(tg, 22, *([NAN] * 6), alt) == MAV_RESULT_DENIED
    assert "outside [0.1, 50]" in texts(tg)
    # a short takeoff at 5 m/s peak climb would need the rotors to pull while braking
    assert tg.send(C["PARAM_SET"](1, 1, b"MPC_TKO_SPEED", 5.0, 9)) == []
    assert cmd(tg, 22, *([NAN] * 6), 488.0 + 1.2) == MAV_RESULT_DENIED
    assert "rotors cannot pull" in texts(tg)
    assert tg.veh.mode == MODE_LOITER and np.array_equal(tg.veh.ref_row[:3], ref[:3])
    assert tg.node.rejections["command_denied"] == 3
    assert tg.send(C["PARAM_SET"](1, 1, b"MPC_TKO_SPEED", 1.5, 9)) == []
    # below the minimum (below home, or 5 cm: MAVProxy's "takeoff 3" is 3 m AMSL): PX4 takes
    # off to MIS_TAKEOFF_ALT and says so
    for alt in (-1e9, 488.05):
        assert cmd(tg, 22, *([NAN] * 6), alt) == 0
        assert "Using minimum takeoff altitude: 2.50 m" in texts(tg)
        assert tg.veh.mode == "AUTO.TAKEOFF"
    assert cmd(tg, 22, *([NAN] * 6), 488.0 + 3.0) == 0  # a longer one is feasible


# ---- missions ------------------------------------------------------------------------------
def upload(tg, items: list, legacy: bool = False) -> int:
    """Upload ``items`` (x, y, z, command, frame) in one datagram; returns the MISSION_ACK."""
    name = "MISSION_ITEM" if legacy else "MISSION_ITEM_INT"
    msgs = [C["MISSION_COUNT"](1, 1, len(items), 0)]
    for seq, (x, y, z, command, frame) in enumerate(items):
        msgs.append(C[name](1, 1, seq, frame, command, 0, 1, 0, 0, 0, NAN, x, y, z, 0))
    assert tg.send(*msgs) == []
    return tg.replies("MISSION_ACK")[-1].type


def test_mission_bounds(tg):
    # LOCAL_NED (frame 1): x, y in 1e-4 m; z down
    assert upload(tg, [(20000, 0, -2.0, 16, 1), (20000, 20000, -2.0, 16, 1)]) == 0
    good = tg.veh.mission
    assert upload(tg, [(20000, 0, -2.0, 16, 1), (5000 * 10000, 0, -2.0, 16, 1)]) == 10
    assert upload(tg, [(20000, 0, -200.0, 16, 1)]) == 12  # 200 m above home
    assert upload(tg, [(20000, 0, 3.0, 16, 1)]) == 12  # 3 m below the ground
    assert upload(tg, [(20000, 0, NAN, 16, 1)]) == 1
    assert upload(tg, [(0, 0, 0, 183, 1)]) == 3  # DO_SET_SERVO: unsupported
    assert upload(tg, [(0, 0, 0, 16, 2)]) == 2  # MAV_FRAME_MISSION: unsupported frame
    # the float MISSION_ITEM with NaN / inf coordinates (found by the fuzzer: it raised)
    assert upload(tg, [(NAN, 1.0, -2.0, 16, 1)], legacy=True) == 1
    assert upload(tg, [(1.0, 1.0, -2.0, 20, 1), (INF, 0.0, 0.0, 16, 1)], legacy=True) == 1
    assert tg.veh.mission is good
    r = tg.node.rejections
    assert r["mission_out_of_range"] == 1 and r["mission_bad_altitude"] == 2
    assert r["mission_error"] == 3 and r["mission_unsupported"] == 1
    t = texts(tg)
    assert "item 1: 5000 m from home (limit 1000 m)" in t and "200 m above home" in t
    # too many items: refused at once with MAV_MISSION_NO_SPACE
    assert tg.send(C["MISSION_COUNT"](1, 1, MAX_MISSION_ITEMS + 1, 0)) == []
    assert tg.replies("MISSION_ACK")[-1].type == 4
    assert tg.node.rejections["mission_too_many_items"] == 1
    # the accepted mission downloads again
    assert tg.send(C["MISSION_REQUEST_INT"](1, 1, 1, 0)) == []
    assert tg.replies("MISSION_ITEM_INT")[-1].y == 20000


def test_too_fast_mission_is_flown_slower(tg):
    """PX4 never refuses a mission for its speed: a leg the airframe cannot fly at the cruise
    speed is flown slower (the issue's item 6; this test refused it before)."""
    airborne(tg)
    # 4 m legs flown at 3 m/s mean speed: the min-snap path needs more tilt than 0.3 rad
    assert tg.send(C["PARAM_SET"](1, 1, b"MPC_XY_CRUISE", 3.0, 9)) == []
    assert tg.send(C["PARAM_SET"](1, 1, b"QFTC_MAX_TILT", 0.3, 9)) == []
    pts = [(40000, 0, -2.0, 16, 1), (40000, 40000, -2.0, 16, 1), (0, 40000, -2.0, 16, 1)]
    assert upload(tg, pts) == 0
    assert cmd(tg, 300) == 0 and tg.veh.mode == MODE_MISSION
    speed = float(re.findall(r"Mission leg flown at ([0-9.]+) m/s", texts(tg))[-1])
    assert 0.5 < speed < 3.0
    traj = tg.veh._traj
    t0 = tg.veh.t
    assert tg.veh.infeasible(traj, t0 + 30.0) == ""  # the slowed leg is within 0.3 rad


# ---- offboard setpoints --------------------------------------------------------------------
def setpoint(tg, type_mask: int, *vals: float) -> list[str]:
    vals = list(vals) + [0.0] * (11 - len(vals))
    return tg.send(C["SET_POSITION_TARGET_LOCAL_NED"](0, 1, 1, 1, type_mask, *vals))


def test_bad_setpoints_are_refused(tg):
    airborne(tg)
    assert setpoint(tg, 2552, 1.0, 0.0, -2.0) == []  # position + yaw
    assert cmd(tg, 176, 1, 6) == 0 and tg.veh.mode == MODE_OFFBOARD
    kept = tg.veh._setpoint
    for vals in (
        (INF, 0.0, -2.0),  # infinite position
        (2000.0, 0.0, -2.0),  # 2 km from home
        (0.0, 0.0, -500.0),  # 500 m up
    ):
        assert setpoint(tg, 2552, *vals) == []
    # accelerations the airframe cannot produce (type_mask: acceleration only)
    for a in ((30.0, 0.0, 0.0), (0.0, 0.0, 12.0), (0.0, 0.0, -30.0)):  # tilt, pull, thrust
        assert setpoint(tg, 0x0C3F, 0, 0, 0, 0, 0, 0, *a) == []
    assert tg.veh._setpoint is kept and tg.node.rejections["setpoint_refused"] == 6
    t = texts(tg)
    assert "Setpoint refused: position: infinite coordinate" in t
    # a NaN in a used field means "not controlled" (MAVSDK sends them), not a refusal
    assert setpoint(tg, 2552, 1.0, NAN, -2.0) == [] and tg.veh._setpoint is not kept
    assert setpoint(tg, 2552, 1.0, 0.0, -2.0, 0, 0, 0, 0, 0, 0, INF) == []  # infinite yaw
    assert tg.node.rejections["setpoint_refused"] == 7
    kept = tg.veh._setpoint
    assert setpoint(tg, 2552, 1e6, NAN, -2.0) == []  # 1000 km on x, y not given
    assert tg.veh._setpoint is kept and tg.node.rejections["setpoint_refused"] == 8
    fly(tg, 2000)
    assert tg.veh.armed and tg.veh.failsafe is None


# ---- faults --------------------------------------------------------------------------------
def inject(tg, **kw) -> object:
    d = {
        "target_system": 1,
        "target_component": 1,
        "request_id": 7,
        "channel": 0,
        "fault_type": 1,
        "units": 0,
        "value": 0.5,
        "fraction": 0.5,
        "rate": 0.1,
        "amplitude": 0.1,
        "mean": 0.0,
        "std": 0.1,
        "hold_s": 0.05,
        "start_s": NAN,
        "duration_s": 1.0,
        "time_origin": 0,
    }
    d.update(kw)
    assert tg.send(C["QFTC_FAULT_INJECT"](**d)) == []
    return tg.replies("QFTC_FAULT_ACK")[-1]


@pytest.mark.parametrize(
    ("kw", "why"),
    [
        ({"value": NAN}, "got NaN (request 7.value)"),
        ({"value": INF}, "got inf (request 7.value)"),
        ({"value": 1e30}, "got 1e+30 (request 7.value)"),
        ({"fault_type": 2, "fraction": 1.5}, "got 1.5 (request 7.fraction)"),
        ({"fault_type": 2, "fraction": -0.1}, ".fraction)"),
        ({"fault_type": 7, "hold_s": 1e-9}, "got 1e-09 (request 7.hold_s)"),
        ({"fault_type": 7, "std": -1.0}, "got -1.0 (request 7.std)"),
        ({"duration_s": -1.0}, "<= start_s"),
        ({"duration_s": -INF}, "got -inf <= start_s"),  # found by the fuzzer: was "no end"
        ({"start_s": -5.0}, "got -5.0 (request 7.start_s)"),
        ({"start_s": INF}, "got inf (request 7.start_s)"),
        ({"channel": 10}, "bad channel 10"),
        ({"fault_type": 9}, "bad fault_type 9"),
    ],
)
def test_nonsensical_faults_are_rejected(tg, kw, why):
    n = tg.veh.sim.faults[0].n
    ack = inject(tg, **kw)
    assert ack.result == 1 and why in ack.reason, ack.reason
    assert tg.veh.sim.faults[0].n == n and tg.node.rejections["fault_rejected"] == 1


def test_fault_parser_limits():
    ok = parse_segment(
        {"channel": "fs4", "type": "noise", "std": 1.0, "hold_s": MIN_HOLD_S}, "t", "f"
    )
    assert ok.hold_s == MIN_HOLD_S
    parse_segment({"channel": "fa1", "type": "bias", "value": -MAX_MAGNITUDE}, "t", "f")
    for d in (
        {"channel": "fa1", "type": "bias", "value": 2 * MAX_MAGNITUDE},
        {"channel": "fs1", "type": "drift", "rate": -1e7},
        {"channel": "fs1", "type": "weierstrass", "amplitude": 1e300},
        {"channel": "fs1", "type": "noise", "mean": 1e9, "std": 1.0, "hold_s": 0.01},
        {"channel": "fs1", "type": "noise", "std": 1.0, "hold_s": 1e-6},
        {"channel": "fa5", "type": "bias", "value": 1.0},
    ):
        with pytest.raises(ConfigError):
            parse_segment(d, "t", "f")


def test_fault_segments_are_capped(tg):
    veh = tg.veh
    for _ in range(MAX_FAULT_SEGMENTS - veh.sim.faults[0].n):
        veh.inject_fault(FaultSegment("fs1", "bias", start_s=1e6, value=0.1))
    ack = inject(tg)
    assert ack.result == 1 and "already 256 segments" in ack.reason
    assert cmd(tg, 420, 0, 4, 0) == MAV_RESULT_FAILED  # MAV_CMD_INJECT_FAILURE: FAILED, no raise
    assert veh.sim.faults[0].n == MAX_FAULT_SEGMENTS


# ---- non-finite values in the loop ---------------------------------------------------------
def test_nonfinite_reference_holds(tg, tmp_path):
    airborne(tg)
    veh = tg.veh
    veh._hold_row = np.full(REF_SIZE, NAN)  # a reference generator gone wrong
    fly(tg, 5)
    assert veh.failsafe == "non-finite reference" and veh.armed
    assert np.isfinite(veh.ref_row).all() and abs(veh.ref_row[2] - veh.sim.x[0, 10]) < 0.01
    assert "FAILSAFE: non-finite reference" in texts(tg)
    assert events(tmp_path, "failsafe")[-1]["what"] == "non-finite reference"
    fly(tg, 2000)
    assert abs(veh.sim.x[0, 10] - 2.0) < 0.1  # still flying, holding


@pytest.mark.parametrize(
    ("poison", "what"),
    [
        (lambda sim: sim.obs_state[0].__setitem__(3, NAN), "non-finite estimate"),
        (lambda sim: sim.ctrl_s[0].__setitem__(slice(None), NAN), "non-finite control input"),
    ],
)
def test_nonfinite_estimate_or_input_trips_the_failsafe(tg, tmp_path, poison, what):
    airborne(tg)
    veh = tg.veh
    poison(veh.sim)
    fly(tg, 2)
    assert veh.failsafe == what and not veh.armed
    assert np.isfinite(veh.sim.est[0]).all() and np.isfinite(veh.sim.obs_state[0]).all()
    assert f"FAILSAFE: {what}" in texts(tg)
    assert events(tmp_path, "failsafe")[-1]["what"] == what
    fly(tg, 3000)  # falls to the ground, motors off; can be armed again
    assert veh.landed() and cmd(tg, 400, 1) == 0 and veh.failsafe is None


def test_telemetry_out_of_its_wire_range_never_stops_the_loop(tg, tmp_path):
    veh = tg.veh
    veh.sim.x[0, 7] = 1e5  # 100 km/s north: GLOBAL_POSITION_INT's cm/s int16 cannot hold it
    veh.sim.x[0, 6] = 1e39  # and a position beyond float32
    for _ in range(3):
        veh.node.emit()
    assert veh.node.encode_errors.get("GLOBAL_POSITION_INT", 0) >= 1
    assert events(tmp_path, "encode_error")
