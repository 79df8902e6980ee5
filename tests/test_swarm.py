"""The swarm (``quadftc swarm``): N vehicles in one process on one batch, each a whole vehicle
on PX4 SITL instance i's ports. In process: the batch-member views, the stream schedule of a
logic tick of several kernel ticks, and bit-identical flights against the batch engine. Over
loopback (bounded waits, ports chosen per test): the fleet listed by sysid, one vehicle flown
while the others stay on the ground, a fault on one vehicle only, MAVSDK on one vehicle of
many, and the bad input that exits 2 before any vehicle flies."""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from vehicle_processes import heartbeats

from firmware_sim.config.scenario import load_scenario, paper_scenario_path
from firmware_sim.model.faults import FaultSegment
from firmware_sim.sim.batch_member import BatchMember, SharedInBatch
from firmware_sim.sim.kernel import LOG_SLICES, LOG_WIDTH
from firmware_sim.sim.simulation import Simulation
from firmware_sim.vehicle.config import VehicleConfig, default_scenario
from firmware_sim.vehicle.core import SimVehicle
from firmware_sim.vehicle.mavlink.batch_payloads import BATCHED
from firmware_sim.vehicle.mavlink.links import StreamIntervals
from firmware_sim.vehicle.mavlink.node import MavNode
from firmware_sim.vehicle.mavlink.state_frames import state_frames
from firmware_sim.vehicle.mavlink.streams import Streams
from firmware_sim.vehicle.swarm import Swarm, SwarmConfig, members_for
from firmware_sim.vehicle.swarm_app import config_from_args, configure_swarm_parser, run_swarm
from ground_station import gcs
from ground_station.client import Vehicle
from link import frames
from link.codec import Codec
from link.dialect import (
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAVLINK_MSG_ID_ATTITUDE_TARGET,
    MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
)
from link.processes import stop_process
from link.udp import free_port

ROOT = Path(__file__).resolve().parents[1]
#: the messages a vehicle packs from its own fields (Streams.packed)
PER_VEHICLE = (
    MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    MAVLINK_MSG_ID_ATTITUDE_TARGET,
)
# mavsdk_grpc's own start-up uses importlib.resources.path (deprecated; not ours)
pytestmark = pytest.mark.filterwarnings("ignore:path is deprecated:DeprecationWarning")


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    configure_swarm_parser(parser)
    return parser.parse_args(list(argv))


# ---- in process --------------------------------------------------------------------------------
def test_a_batch_member_is_its_vehicles_rows_and_faults_go_to_it_alone():
    sc = default_scenario()  # no faults of its own
    batch = Simulation(sc, seeds=[1, 2, 3], log_every=1, log_capacity=10, unbounded=True)
    member = BatchMember(batch, 1)
    member.x[0, 10] = 4.5  # a view: writes reach the batch's row
    assert batch.x[1, 10] == 4.5 and batch.x[0, 10] != 4.5
    member.armed[:] = False
    assert batch.armed.tolist() == [True, False, True]
    n_before = [f.n for f in batch.faults]
    seg = FaultSegment("fa2", "bias", 0.0, 5.0, value=1.0)
    i = member.inject_fault(seg)
    batch.advance(10, np.zeros((3, 10, 18)))
    assert [s.channel for s in batch.active_faults(1)] == ["fa2"]
    assert batch.active_faults(0) == batch.active_faults(2) == []  # inert copies elsewhere
    # the others' schedules are untouched: their segment numbers and noise are their own
    assert [f.n for f in batch.faults] == [n_before[0], n_before[1] + 1, n_before[2]]
    assert member.faults[0].segments[i].channel == "fa2"
    assert member.clear_faults("fa2") == 1 and batch.active_faults(1) == []
    with pytest.raises(SharedInBatch, match="shared by every vehicle"):
        member.obs_params = batch.obs_params.copy()


def test_a_batch_converts_its_state_once_a_tick_and_each_member_reads_its_row():
    """The telemetry's frame conversions, done for a whole batch at once, give every vehicle
    the numbers the conversions of :mod:`link.frames` give for its state alone."""
    sc = load_scenario(paper_scenario_path(3))
    batch = Simulation(sc, seeds=[1, 2, 3, 4], log_every=0, unbounded=True)
    batch.advance(300, np.zeros((4, 300, 18)))
    batch.ctrl_out[2, 1] = np.nan  # a desired attitude that is not finite: the identity
    members = [BatchMember(batch, i) for i in range(4)]
    converted, row = state_frames(members[3])
    assert row == 3 and state_frames(members[0])[0] is converted and converted.k == 300
    for i, member in enumerate(members):
        x, c = batch.x[i], batch.ctrl_out[i]
        roll, pitch, yaw = frames.att_paper_to_frd(x[0], x[2], x[4])
        body = frames.euler_rates_to_body_rates(
            roll, pitch, *frames.rates_paper_to_frd(x[1], x[3], x[5])
        )
        assert state_frames(member)[0].attitude[i] == (roll, pitch, yaw, *body)
        assert converted.quaternion[i] == frames.quaternion_frd(roll, pitch, yaw)
        assert converted.ned[i] == (
            *frames.pos_paper_to_ned(x[6], x[8], x[10]),
            *frames.vel_paper_to_ned(x[7], x[9], x[11]),
        )
        target = frames.quaternion_frd(*frames.att_paper_to_frd(c[0], c[1], c[2]))
        assert converted.target_quaternion[i] == (target if i != 2 else (1.0, 0.0, 0.0, 0.0))
    before = converted.ned[1]
    batch.advance(20, np.zeros((4, 20, 18)))
    assert state_frames(members[1])[0].k == 320 and converted.ned[1] != before
    # a lone simulation is its own batch of one
    alone = Simulation(sc, log_every=0, unbounded=True)
    assert state_frames(alone)[1] == 0 and len(state_frames(alone)[0].attitude) == 1


def test_a_batch_packs_its_high_rate_telemetry_as_each_vehicle_would_build_it():
    """Every row of a batch's packed ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
    GLOBAL_POSITION_INT and HIL_STATE_QUATERNION, and each vehicle's SERVO_OUTPUT_RAW,
    POSITION_TARGET_LOCAL_NED and ATTITUDE_TARGET packed from its fields, frame, signed or not,
    into the bytes of the message the vehicle builds; a row whose figures a message cannot
    carry is left to the vehicle, whose message then fails to encode as before."""
    sc = load_scenario(paper_scenario_path(3))
    seeds = [1, 2, 3, 4, 5]
    batch = Simulation(sc, seeds=seeds, log_every=0, unbounded=True)
    batch.advance(300, np.zeros((5, 300, 18)))
    batch.x[1:3, 4] = (0.3, -0.3)  # headings either side of north
    batch.x[3, 7] = 400.0  # 400 m/s: past GLOBAL_POSITION_INT's int16 [cm/s]
    batch.x[4, 6] = 1e39  # [m]: past float32
    vehicles = []
    rng = np.random.default_rng(5)
    for row, seed in enumerate(seeds):
        home = (47.4, 8.5 + 0.01 * (row == 1), 500.0)  # the vehicle of row 1 has a home of its own
        cfg = VehicleConfig(
            scenario=sc, seed=seed, sysid=row + 1, gcs_udp=("127.0.0.1", free_port()),
            bind_gcs=("127.0.0.1", 0), api_udp=None, bind_api=None, home=home,
        )  # fmt: skip
        veh = SimVehicle(cfg, sim=BatchMember(batch, row))
        veh.attach_node(MavNode(veh))
        veh.after_step(rng.normal(size=(1, LOG_WIDTH)))  # its last log row: rotor speeds ...
        veh.sim.armed[:] = row != 0  # row 0 (system 1) disarmed: its motors at 1000 us
        vehicles.append(veh)
    vehicles[2].last_row[LOG_SLICES["omega"]][1] = np.nan  # a rotor speed that is not finite
    vehicles[3].ref_row[3] = 1e39  # a reference velocity past float32
    try:
        unpacked = set()
        for veh in vehicles:
            streams = veh.node.streams
            for mid in (*BATCHED, *PER_VEHICLE):
                packed, built = streams.packed(mid), streams.build(mid)
                for key in (None, bytes(range(32))):
                    ours, theirs = (
                        Codec(veh.cfg.sysid, 1, signing_key=key, timestamp_10us=7) for _ in range(2)
                    )
                    if packed is None:
                        unpacked.add((veh.cfg.sysid, built.get_type()))
                        with pytest.raises((ValueError, OverflowError)):
                            theirs.encode(built)
                    else:
                        assert ours.encode(packed) == theirs.encode(built), built.get_type()
        assert unpacked == {
            (4, "GLOBAL_POSITION_INT"), (4, "HIL_STATE_QUATERNION"),
            (4, "POSITION_TARGET_LOCAL_NED"),
            (5, "LOCAL_POSITION_NED"), (5, "GLOBAL_POSITION_INT"), (5, "HIL_STATE_QUATERNION"),
        }  # fmt: skip
    finally:
        for veh in vehicles:
            veh.close()


def test_a_logic_tick_sends_each_stream_due_in_its_ticks_once():
    class _Link:  # what Streams.due reads of a link
        def __init__(self, intervals: dict[int, int]) -> None:
            self.intervals = StreamIntervals(intervals)
            self.qftc = True
            self.schedule = None

    rng = np.random.default_rng(5)
    for _ in range(50):
        intervals = {
            int(m): int(e) for m, e in zip(range(30), rng.integers(0, 40, 30), strict=True)
        }
        span = int(rng.choice([1, 2, 5, 10]))
        k = int(rng.integers(span, 5000))
        lk = _Link(intervals)
        per_tick = set()
        for tick in range(k - span + 1, k + 1):
            per_tick |= set(Streams.due(lk, tick))
        got = Streams.due(lk, k, span)
        assert len(got) == len(set(got)) and set(got) == per_tick


def test_every_vehicle_of_a_swarm_flies_the_batch_engines_bits():
    """Scripted, vehicles of two scenarios in one swarm fly what the batch engine flies for
    each seed alone, whatever the swarm's size and logic rate."""
    s3 = load_scenario(paper_scenario_path(3))
    s1 = load_scenario(paper_scenario_path(1))
    members = members_for([s3, s1], 5, [11, 37, 12, 13, 14])
    cfg = SwarmConfig(members=members, scripted=True, api=False, logic_every=5)  # 200 Hz
    swarm = Swarm(cfg)
    try:
        for _ in range(200):  # 1 s
            swarm.step()
        for j in (1, 2):  # scenario 1, and scenario 3 (faults, sensor noise)
            veh = swarm.vehicles[j]
            alone = Simulation(members[j].scenario, seeds=[members[j].seed])
            alone.advance(1000)
            assert veh.sim.x[0].tobytes() == alone.x[0].tobytes()
            assert veh.sim.est[0].tobytes() == alone.est[0].tobytes()
            assert veh.sim.metrics[0].tobytes() == alone.metrics[0].tobytes()
        assert len(swarm.groups) == 2  # one batch per scenario
    finally:
        swarm.close()


def test_a_swarm_vehicle_refuses_what_its_batch_shares():
    cfg = config_from_args(_args("--count", "2", "--no-api", "--first-instance", "3"))
    swarm = Swarm(cfg)
    try:
        veh = swarm.vehicles[1]
        assert veh.cfg.sysid == 5 and veh.cfg.bind_gcs == ("127.0.0.1", 18574)
        why = veh.params.checks["QFTC_OBS_PRESET"](1.0)
        assert "refused in a swarm" in why
    finally:
        swarm.close()


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--count", "0"], "--count 0: expected at least 1"),
        (["--count", "20", "--first-instance", "240"], "expected at most 249"),
        (["--count", "2", "--seeds", "0-4"], "--seeds: 5 seeds for --count 2"),
        (["--count", "2", "--scenarios", "no/such/*.toml"], "no/such/*.toml: matches no"),
        (["--count", "2", "--gcs-udp", "host:port"], "--gcs-udp 'host:port': expected"),
        (["--count", "2", "--api-udp-base", "127.0.0.1:65535"], "pass 65535"),
    ],
)
def test_bad_input_exits_2_naming_it(capsys, argv, expected):
    assert run_swarm(_args(*argv)) == 2
    assert expected in capsys.readouterr().err


def test_a_variant_that_fails_to_load_exits_2_naming_its_file(tmp_path, capsys):
    good = tmp_path / "a.toml"
    good.write_text(paper_scenario_path(1).read_text())
    bad = tmp_path / "b.toml"
    bad.write_text('name = "b"\nduration_s = -1.0\n')
    assert run_swarm(_args("--count", "2", "--scenarios", str(tmp_path))) == 2
    err = capsys.readouterr().err
    assert "b.toml" in err and "duration_s" in err


def test_ports_another_process_holds_exit_2_naming_vehicle_and_port(capsys):
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    first = 230
    try:
        held.bind(("127.0.0.1", 18570 + first + 1))  # vehicle 2's GCS port
    except OSError:
        pytest.skip("the port is in use here already")
    before = signal.getsignal(signal.SIGTERM)
    try:
        argv = ["--count", "3", "--first-instance", str(first), "--no-api", "--duration", "1"]
        assert run_swarm(_args(*argv)) == 2
    finally:
        held.close()
    assert signal.getsignal(signal.SIGTERM) is before  # the caller's handlers come back
    err = capsys.readouterr().err
    assert f"vehicle {first + 2} (instance {first + 1})" in err and str(18570 + first + 1) in err


# ---- over loopback -----------------------------------------------------------------------------
def _start_swarm(*args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "ground_station.cli", "swarm", *args]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )


@pytest.mark.slow
def test_one_vehicle_of_a_swarm_flies_and_takes_a_fault_while_the_others_wait():
    gcs_port, api_base = free_port(), free_port()
    first = 200  # system ids 201..204
    swarm = _start_swarm(
        "--count", "4", "--first-instance", str(first), "--speed", "2",
        "--gcs-udp", f"127.0.0.1:{gcs_port}", "--api-udp-base", f"127.0.0.1:{api_base}",
    )  # fmt: skip
    try:
        # vehicle 203 is the swarm's third: its API link sends to api_base + 2; the port
        # api_base itself was free, the two above it may not be: the client binds + 2
        with Vehicle.connect(f"udp://127.0.0.1:{api_base + 2}", sysid=203, timeout=120) as v:
            v.wait_ready(30)
            v.arm(timeout=30)
            v.takeoff(1.5)
            v.wait_mode("AUTO.LOITER", 60)
            assert v.position_ned[2] == pytest.approx(-1.5, abs=0.05)
            beats = heartbeats(gcs_port, 3.0)
            assert sorted(beats) == ["201", "202", "203", "204"]
            armed = {s: bool(hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED) for s, hb in beats.items()}
            assert armed == {"201": False, "202": False, "203": True, "204": False}
            # a fault on vehicle 203 shows in its own estimates and no other's
            with Vehicle.connect(f"udp://127.0.0.1:{gcs_port}", sysid=202, timeout=30) as other:
                assert other.request_own_messages()
                v.request_own_messages()
                other.wait_for(lambda x: x.fault_estimate is not None, 10, "estimates")
                before = other.fault_estimate["f_hat_a"]  # on the ground: its reaction
                v.inject_fault("fa4", "bias", value=2.0)
                v.wait_for(lambda x: abs(x.fault_estimate["f_hat_a"][3] - 2.0) < 0.2, 15, "est")
                other.drain(1.0)
                assert other.fault_status is not None and other.fault_status["n_active"] == 0
                assert other.fault_truth["f_a"] == [0.0] * 4
                assert other.fault_estimate["f_hat_a"] == pytest.approx(before, abs=1e-6)
            v.land()
            v.wait_disarmed(120)
    finally:
        assert stop_process(swarm) == 0


@pytest.mark.slow
def test_mavsdk_flies_vehicle_37_of_50_offboard_while_its_neighbours_hover():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # mavsdk_grpc's own start-up (importlib.resources.path)
        mavsdk = pytest.importorskip("mavsdk_grpc", reason="pip install mavsdk-grpc")
        offboard = pytest.importorskip("mavsdk_grpc.offboard")
    # the API links of vehicles 1..50 send to base + 0..49: the test holds all but 37's
    # ports bound, so none of the others' telemetry reaches another test's socket
    held, base = _port_block(50)
    mavsdk_port = base + 36
    held[36].close()
    gcs_port = free_port()
    swarm = _start_swarm(
        "--count", "50", "--speed", "1", "--low-rate", "--logic-hz", "20",
        "--first-instance", "100",
        "--gcs-udp", f"127.0.0.1:{gcs_port}", "--api-udp-base", f"127.0.0.1:{base}",
    )  # fmt: skip
    try:
        # vehicle i is system 100 + i: vehicles 36 (from a ground station on the shared GCS
        # port) and 38 (a client on its API port) take off and hover while MAVSDK flies 37
        held[37].close()
        hovering = {}
        for sysid, port in ((136, gcs_port), (138, base + 37)):
            gcs = hovering[sysid] = Vehicle.connect(
                f"udp://127.0.0.1:{port}", sysid=sysid, timeout=120
            )
            gcs.wait_ready(30)
            gcs.arm(timeout=30)
            gcs.takeoff(1.0)
        for gcs in hovering.values():
            gcs.wait_mode("AUTO.LOITER", 60)

        async def session() -> None:
            drone = mavsdk.System(port=free_port())
            await drone.connect(system_address=f"udpin://127.0.0.1:{mavsdk_port}")
            async for st in drone.core.connection_state():
                if st.is_connected:
                    break
            async for h in drone.telemetry.health():
                if h.is_global_position_ok and h.is_home_position_ok and h.is_armable:
                    break
            await drone.action.set_takeoff_altitude(2.0)
            await drone.action.arm()
            await drone.action.takeoff()
            async for p in drone.telemetry.position():
                if p.relative_altitude_m > 1.8:
                    break
            await drone.offboard.set_position_ned(offboard.PositionNedYaw(0.0, 0.0, -2.0, 0.0))
            await drone.offboard.start()
            await drone.offboard.set_position_ned(offboard.PositionNedYaw(1.0, 0.5, -2.0, 0.0))
            async for pv in drone.telemetry.position_velocity_ned():
                if abs(pv.position.north_m - 1.0) < 0.1 and abs(pv.position.east_m - 0.5) < 0.1:
                    break
            await drone.offboard.stop()
            await drone.action.land()
            async for armed in drone.telemetry.armed():
                if not armed:
                    break

        asyncio.run(asyncio.wait_for(session(), 240))
        for gcs in hovering.values():  # still where they were put, in the same mode
            assert gcs.mode == "AUTO.LOITER" and gcs.armed
            assert gcs.position_ned[2] == pytest.approx(-1.0, abs=0.05)
            gcs.close()
        beats = heartbeats(gcs_port, 2.0)
        armed = {s for s, hb in beats.items() if hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED}
        assert len(beats) == 50 and armed == {"136", "138"}
    finally:
        for s in held:
            s.close()
        assert stop_process(swarm) == 0


def _port_block(n: int) -> tuple[list[socket.socket], int]:
    """``n`` consecutive UDP ports on loopback, bound (to hold them), and the first."""
    for _ in range(50):
        base = free_port()
        if base + n > 65535:
            continue
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return socks, base
        except OSError:
            for s in socks:
                s.close()
    pytest.skip(f"no block of {n} free ports on loopback")


def test_a_vehicle_refuses_a_logic_period_that_misses_its_duties():
    from firmware_sim.vehicle.config import VehicleConfig
    from firmware_sim.vehicle.core import SimVehicle

    with pytest.raises(ValueError, match=r"logic_every: got 4; expected one of \(1, 2, 5, 10"):
        SimVehicle(VehicleConfig(logic_every=4, bind_gcs=None, bind_api=None))


def test_scenarios_go_round_the_vehicles_and_low_rate_caps_the_streams(tmp_path):
    for name in ("b", "a"):
        (tmp_path / f"{name}.toml").write_text(
            paper_scenario_path(1).read_text().replace('name = "', f'name = "{name}-', 1)
        )
    argv = ["--count", "3", "--scenarios", str(tmp_path), "--no-api", "--low-rate"]
    argv += ["--first-instance", "240", "--gcs-udp", f"127.0.0.1:{free_port()}"]
    cfg = config_from_args(_args(*argv))
    assert [m.scenario.name.split("-")[0] for m in cfg.members] == ["a", "b", "a"]
    assert [m.seed for m in cfg.members] == [cfg.members[0].scenario.seed + i for i in range(3)]
    swarm = Swarm(cfg)
    try:
        swarm.open()
        veh = swarm.vehicles[2]
        assert veh.params["QFTC_SR_ATT"] == 5.0 and veh.params["QFTC_SR_HB"] == 1.0
        assert [v.node.streams.phase for v in swarm.vehicles] == [0, 20, 40]
        assert len(swarm.groups) == 2 and swarm.groups[0].batch.N == 2
    finally:
        swarm.close()


def test_the_stats_file_has_the_start_each_second_and_the_summary(tmp_path):
    stats = tmp_path / "stats.jsonl"
    argv = ["--count", "2", "--no-api", "--first-instance", "242", "--duration", "1.5"]
    argv += ["--gcs-udp", f"127.0.0.1:{free_port()}", "--stats", str(stats)]
    # in a process of its own: the loop cuts its thread's timer slack, which threads inherit
    cmd = [sys.executable, "-m", "ground_station.cli", "swarm", *argv]
    assert subprocess.run(cmd, cwd=ROOT, capture_output=True, timeout=120).returncode == 0
    recs = [json.loads(line) for line in stats.read_text().splitlines()]
    kinds = [r["kind"] for r in recs]
    assert kinds[0] == "start" and kinds[-1] == "summary" and "window" in kinds
    start, summary = recs[0], recs[-1]
    assert start["period_s"] == pytest.approx(0.02) and start["k0"] == 20
    assert summary["vehicles"] == 2 and summary["ticks"] == 1480
    assert {"rtf", "lateness_p99_us", "overruns", "cpu_percent"} <= set(summary)
    assert summary["rss_mb"] is None or summary["rss_mb"] > 10


def test_a_vehicle_stopped_inside_a_logic_tick_logs_no_tick_after_its_stop(tmp_path):
    """The kernel stops a vehicle whose angle passes 1.5 rad at the tick it does: its state log
    keeps the ticks it flew, that tick's row and none of the logic tick's later ones; the
    vehicle beside it logs every tick."""
    from firmware_sim.vehicle.statelog import read_state_log

    sc = load_scenario(paper_scenario_path(1))
    cfg = SwarmConfig(
        members=members_for([sc], 2, [0, 1], 243), scripted=True, api=False, log_dir=tmp_path
    )
    swarm = Swarm(cfg)
    try:
        for _ in range(3):
            swarm.step()
        swarm.vehicles[1].sim.x[0, 0] = 1.6  # phi past the divergence limit
        swarm.step()
    finally:
        swarm.close()
    flew = read_state_log(tmp_path / "vehicle-245" / "state.bin")
    beside = read_state_log(tmp_path / "vehicle-244" / "state.bin")
    assert beside["k"].tolist() == list(range(1, 81))
    # 60 ticks, then the stopped one: its row is the state it diverged from
    assert flew["k"].tolist() == list(range(1, 62))
    assert flew["x"][-1, 0] == pytest.approx(1.6)


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--duration", "inf"], "--duration inf: expected a finite time"),
        (["--home", "47.3,x,400"], "--home '47.3,x,400': expected LAT,LON,ALT"),
        (["--stats", "/proc/no/such/stats.jsonl"], "cannot write /proc/no/such/stats.jsonl"),
    ],
)
def test_more_bad_input_exits_2_naming_it(capsys, argv, expected):
    assert run_swarm(_args("--count", "1", *argv)) == 2
    assert expected in capsys.readouterr().err


@pytest.mark.slow
def test_over_zenoh_each_vehicle_of_a_swarm_has_its_own_keys(capsys):
    """Every vehicle's own session connects to a router: ``gcs watch --all`` over Zenoh lists
    the three, a client on vehicle 2's keys flies it alone."""
    from link.router import start_router_process

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = start_router_process(ep)
    swarm = _start_swarm(
        "--count", "3", "--first-instance", "246", "--speed", "2", "--no-api",
        "--gcs-udp", f"127.0.0.1:{free_port()}", "--zenoh-connect", ep,
    )  # fmt: skip
    try:
        with Vehicle.connect(f"zenoh://{ep}/248?mode=client", sysid=248, timeout=120) as v:
            v.wait_ready(30)
            v.arm(timeout=30)
            v.takeoff(1.0)
            v.wait_mode("AUTO.LOITER", 60)
            capsys.readouterr()
            url = f"zenoh://{ep}?mode=client"
            assert gcs.main(["watch", "--all", "--duration", "3", "--url", url]) == 0
            rows = [ln.split() for ln in capsys.readouterr().out.splitlines()]
            listed = {r[0]: r[3] for r in rows if r and r[0] in ("247", "248", "249")}
            assert listed == {"247": "no", "248": "yes", "249": "no"}, rows  # armed column
            v.land()
            v.wait_disarmed(120)
    finally:
        assert stop_process(swarm) == 0
        stop_process(router)


def test_a_swarm_refuses_to_listen_on_one_zenoh_endpoint(capsys):
    assert run_swarm(_args("--count", "2", "--zenoh", "tcp/127.0.0.1:7447")) == 2
    assert "quadftc router --listen tcp/127.0.0.1:7447" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("script", "argv", "expected"),
    [
        ("swarm_tick", ["--count", "0"], "--count, --ticks and --rounds: expected at least 1"),
        ("swarm_tick", ["--before", "no-such-revision"], "--before no-such-revision: git cannot"),
        ("telemetry_packing", ["--every", "0"], "--count, --rounds and --every: expected at least"),
    ],
)
def test_the_tick_benchmarks_refuse_bad_input_naming_it(script, argv, expected):
    bench = Path(__file__).resolve().parents[1] / "benchmarks" / f"{script}.py"
    done = subprocess.run(
        [sys.executable, str(bench), *argv], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2 and expected in done.stderr, done.stderr
