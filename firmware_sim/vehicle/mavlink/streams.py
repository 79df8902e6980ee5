"""The telemetry streams: their schedules per link, building each message from the vehicle's
state, and sending what is due after every tick.

Schedules are in simulation ticks (a 50 Hz stream every 20 ticks), so at ``--speed 5`` a 50 Hz
stream arrives at 250 Hz of wall time; timestamps (``time_boot_ms``, ``time_usec``) are
simulation time. Every conversion from the paper frame to NED/FRD goes through
:mod:`link.frames`. The streams and their rate parameters: docs/vehicle.md, "Parameters".
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from firmware_sim.sim.kernel import LOG_SLICES
from firmware_sim.vehicle.mavlink import flight_messages
from firmware_sim.vehicle.mavlink.batch_payloads import BATCHED, batch_of
from firmware_sim.vehicle.mavlink.faults import CHANNELS, FAIL_UNIT_CHANNELS, KIND_CODE
from firmware_sim.vehicle.mavlink.links import Link, Node
from firmware_sim.vehicle.mavlink.state_frames import state_frames
from firmware_sim.vehicle.modes import MODE_MISSION
from firmware_sim.vehicle.params import STREAMS
from link import frames
from link.codec import Payload, pack_payload
from link.dialect import (
    FAILURE_UNIT_SENSOR_GPS,
    FAILURE_UNIT_SENSOR_GYRO,
    FAILURE_UNIT_SYSTEM_MOTOR,
    GPS_FIX_TYPE_3D_FIX,
    MAV_AUTOPILOT_PX4,
    MAV_FRAME_LOCAL_NED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_EMERGENCY,
    MAV_STATE_STANDBY,
    MAV_SYS_STATUS_AHRS,
    MAV_SYS_STATUS_GEOFENCE,
    MAV_SYS_STATUS_PREARM_CHECK,
    MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    MAV_SYS_STATUS_SENSOR_3D_GYRO,
    MAV_SYS_STATUS_SENSOR_3D_MAG,
    MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
    MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL,
    MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION,
    MAV_SYS_STATUS_SENSOR_BATTERY,
    MAV_SYS_STATUS_SENSOR_GPS,
    MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
    MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL,
    MAV_SYS_STATUS_SENSOR_YAW_POSITION,
    MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL,
    MAV_TYPE_QUADROTOR,
    MAV_VTOL_STATE_UNDEFINED,
    MAVLINK_MSG_ID_ALTITUDE,
    MAVLINK_MSG_ID_ATTITUDE,
    MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    MAVLINK_MSG_ID_ATTITUDE_TARGET,
    MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    MAVLINK_MSG_ID_BATTERY_STATUS,
    MAVLINK_MSG_ID_COMPONENT_METADATA,
    MAVLINK_MSG_ID_CURRENT_MODE,
    MAVLINK_MSG_ID_ESTIMATOR_STATUS,
    MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    MAVLINK_MSG_ID_GPS_RAW_INT,
    MAVLINK_MSG_ID_HEARTBEAT,
    MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
    MAVLINK_MSG_ID_HOME_POSITION,
    MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    MAVLINK_MSG_ID_MISSION_CURRENT,
    MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
    MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    MAVLINK_MSG_ID_PROTOCOL_VERSION,
    MAVLINK_MSG_ID_QFTC_CONTROLLER_STATE,
    MAVLINK_MSG_ID_QFTC_FAULT_ESTIMATE,
    MAVLINK_MSG_ID_QFTC_FAULT_STATUS,
    MAVLINK_MSG_ID_QFTC_FAULT_TRUTH,
    MAVLINK_MSG_ID_QFTC_LOOP_STATS,
    MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    MAVLINK_MSG_ID_SYS_STATUS,
    MAVLINK_MSG_ID_VFR_HUD,
    MAVLINK_MSG_ID_VIBRATION,
    MISSION_STATE_ACTIVE,
    MISSION_STATE_COMPLETE,
    MISSION_STATE_NO_MISSION,
    MISSION_STATE_NOT_STARTED,
    MISSION_STATE_PAUSED,
    MSG_IDS,
    dialect,
)
from link.px4_modes import custom_mode

mav = dialect()

#: the sensors and controllers SYS_STATUS reports present and enabled
SENSORS_PRESENT = (
    MAV_SYS_STATUS_SENSOR_3D_GYRO
    | MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | MAV_SYS_STATUS_SENSOR_3D_MAG
    | MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | MAV_SYS_STATUS_SENSOR_GPS
    | MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | MAV_SYS_STATUS_GEOFENCE
    | MAV_SYS_STATUS_AHRS
    | MAV_SYS_STATUS_PREARM_CHECK
    | MAV_SYS_STATUS_SENSOR_BATTERY
)
#: our own messages: sent on a link only once its peer asked (Link.qftc)
QFTC_IDS = frozenset(MSG_IDS.values())
#: SYS_STATUS sensor bit -> the fault channels whose active faults make it unhealthy
UNHEALTHY_WITH = {
    MAV_SYS_STATUS_SENSOR_3D_GYRO: frozenset(FAIL_UNIT_CHANNELS[FAILURE_UNIT_SENSOR_GYRO]),
    MAV_SYS_STATUS_SENSOR_GPS: frozenset(FAIL_UNIT_CHANNELS[FAILURE_UNIT_SENSOR_GPS]),
    MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS: frozenset(FAIL_UNIT_CHANNELS[FAILURE_UNIT_SYSTEM_MOTOR]),
}
#: STATUSTEXT's text field [bytes]; longer texts go in chunks with an id
STATUSTEXT_CHARS = 50


class Streams:
    """The telemetry of one node: per-link schedules, message builders and the sending.

    Args:
        node: the node whose links the streams go to.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self.veh = node.veh
        self._paused_hb = 0.0  # wall time of the last HEARTBEAT while paused
        self._st_id = 0  # id of the last chunked STATUSTEXT
        #: the schedule's offset [ticks]: a stream of interval e goes at the ticks k with
        #: (k + phase) % e == 0. 0 for a vehicle alone; a swarm spreads its vehicles' phases so
        #: that their streams do not all fall on the same logic tick
        self.phase = 0
        self._builders: dict[int, Callable[[], Any]] = {
            MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self._servo_output_raw,
            MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._position_target,
            MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            MAVLINK_MSG_ID_QFTC_FAULT_ESTIMATE: self._fault_estimate,
            MAVLINK_MSG_ID_QFTC_FAULT_TRUTH: self._fault_truth,
            MAVLINK_MSG_ID_QFTC_FAULT_STATUS: self._fault_status,
            MAVLINK_MSG_ID_QFTC_CONTROLLER_STATE: self._controller_state,
            MAVLINK_MSG_ID_QFTC_LOOP_STATS: self._loop_stats,
            MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda: flight_messages.autopilot_version(self),
            MAVLINK_MSG_ID_PROTOCOL_VERSION: lambda: flight_messages.protocol_version(self),
            MAVLINK_MSG_ID_VFR_HUD: lambda: flight_messages.vfr_hud(self),
            MAVLINK_MSG_ID_BATTERY_STATUS: lambda: flight_messages.battery_status(self),
            MAVLINK_MSG_ID_ALTITUDE: lambda: flight_messages.altitude(self),
            MAVLINK_MSG_ID_ESTIMATOR_STATUS: lambda: flight_messages.estimator_status(self),
            MAVLINK_MSG_ID_VIBRATION: lambda: flight_messages.vibration(self),
            MAVLINK_MSG_ID_ATTITUDE_TARGET: lambda: flight_messages.attitude_target(self),
            MAVLINK_MSG_ID_CURRENT_MODE: lambda: flight_messages.current_mode(self),
            MAVLINK_MSG_ID_COMPONENT_METADATA: lambda: flight_messages.component_metadata(self),
            MAVLINK_MSG_ID_HIL_STATE_QUATERNION: lambda: flight_messages.hil_state_quaternion(self),
            MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: lambda: flight_messages.named_estimates(self),
        }
        #: the messages :meth:`packed` packs from this vehicle's fields: (class, fields in the
        #: constructor's order)
        self._fields: dict[int, tuple[Any, Callable[[], tuple]]] = {
            MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: (
                mav.MAVLink_servo_output_raw_message,
                self._servo_output_fields,
            ),
            MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: (
                mav.MAVLink_position_target_local_ned_message,
                self._position_target_fields,
            ),
            MAVLINK_MSG_ID_ATTITUDE_TARGET: (
                mav.MAVLink_attitude_target_message,
                lambda: flight_messages.attitude_target_fields(self),
            ),
        }
        self._batch: tuple[Any, ...] | None = None  # (sim, its conversions, payloads, row)

    # ---- schedules ---------------------------------------------------------------------------
    def ticks(self, hz: float) -> int:
        """The interval [ticks] of a rate [Hz of simulation time] (0: off)."""
        return 0 if hz <= 0 else max(1, round(1.0 / (hz * self.veh.dt)))

    def default_intervals(self, lk: Link) -> None:
        """Every stream of ``lk`` at its rate parameter's value (the ground truth only on the
        API link, as PX4 SITL)."""
        for _name, (mid, _hz, pname) in STREAMS.items():
            lk.intervals[mid] = self._link_ticks(lk, mid, self.veh.params[pname])

    def _link_ticks(self, lk: Link, mid: int, hz: float) -> int:
        if mid == MAVLINK_MSG_ID_HIL_STATE_QUATERNION and lk.name != "API":
            return 0
        return self.ticks(hz)

    def param_changed(self, name: str, value: float) -> None:
        """An accepted parameter: a stream rate (``QFTC_SR_*``) changes on every link."""
        for _sname, (mid, _hz, pname) in STREAMS.items():
            if pname == name:
                for lk in self.node.links:
                    lk.intervals[mid] = self._link_ticks(lk, mid, value)

    # ---- sending -----------------------------------------------------------------------------
    def emit(self) -> None:
        """Send the streams due at the ticks just stepped (the last ``logic_every``) and the
        queued STATUSTEXTs, one datagram per link; a stream due at several of those ticks is
        sent once (its rate is then at most the logic rate)."""
        veh = self.veh
        # the tick just stepped, on the schedule's phase (at phase 0 the first tick emits every
        # stream; a phased vehicle's first HEARTBEAT comes within its interval)
        k = veh.sim.k - 1 + self.phase
        span = veh.logic_every
        self.node.report_rejections()
        texts = []
        while veh.events:
            sev, txt = veh.events.popleft()
            texts.extend(self.statustext(sev, txt))
        cache: dict[int, Any] = {}
        status_id = MAVLINK_MSG_ID_QFTC_FAULT_STATUS
        for lk in self.node.links:
            out = list(texts)
            for mid in self.due(lk, k, span):
                m = cache.get(mid)
                if m is None:
                    m = cache[mid] = self.packed(mid) or self.build(mid)
                if isinstance(m, list):
                    out.extend(m)
                elif m is not None:
                    out.append(m)
            every_status = lk.intervals.get(status_id, 0)
            if (
                veh.fault_status_changed
                and lk.qftc
                and not (every_status and _hit(k, span, every_status))
            ):
                if status_id not in cache:
                    cache[status_id] = self.build(status_id)
                out.append(cache[status_id])
            if out:
                self.node.send(lk, out)
        veh.fault_status_changed = False

    @staticmethod
    def due(lk: Link, k: int, span: int = 1) -> list[int]:
        """The streams of ``lk`` due at a tick of ``k - span < tick <= k`` (a stream of interval
        e is due at the multiples of e), in the order of its intervals: each distinct interval
        is tested once per call (a link has a few dozen streams and a handful of intervals),
        from a schedule rebuilt when the intervals or ``qftc`` change."""
        key = (lk.intervals.version, lk.qftc)
        sched = lk.schedule
        if sched is None or sched[0] != key:
            groups: dict[int, tuple[list[int], list[int]]] = {}
            for pos, (mid, every) in enumerate(lk.intervals.items()):
                if every and (lk.qftc or mid not in QFTC_IDS):
                    mids, positions = groups.setdefault(every, ([], []))
                    mids.append(mid)
                    positions.append(pos)
            sched = lk.schedule = (key, [(e, m, p) for e, (m, p) in groups.items()])
        if span == 1:
            hits = [group for group in sched[1] if k % group[0] == 0]
        else:
            hits = [group for group in sched[1] if _hit(k, span, group[0])]
        if not hits:
            return []
        if len(hits) == 1:
            return hits[0][1]
        ordered = sorted((p, m) for g in hits for m, p in zip(g[1], g[2], strict=True))
        return [mid for _, mid in ordered]

    def emit_paused(self) -> None:
        """While the vehicle holds at tick 0 (``--start-paused``): a HEARTBEAT a second and the
        queued STATUSTEXTs, by wall time, since no tick advances the stream schedule."""
        veh = self.veh
        texts = []
        while veh.events:
            sev, txt = veh.events.popleft()
            texts.extend(self.statustext(sev, txt))
        now = time.monotonic()
        due = now - self._paused_hb >= 1.0
        if due:
            self._paused_hb = now
        for lk in self.node.links:
            out = list(texts) + ([self.heartbeat()] if due else [])
            if out:
                self.node.send(lk, out)

    def statustext(self, sev: int, text: str) -> list[Any]:
        """STATUSTEXT messages of a text: one, or chunks of 50 bytes sharing an id."""
        b = text.encode("ascii", errors="replace")
        n = STATUSTEXT_CHARS
        if len(b) <= n:
            return [mav.MAVLink_statustext_message(sev, b, 0, 0)]
        self._st_id = self._st_id % 65535 + 1
        return [
            mav.MAVLink_statustext_message(sev, b[i : i + n], self._st_id, j)
            for j, i in enumerate(range(0, len(b), n))
        ]

    # ---- messages ----------------------------------------------------------------------------
    def can_build(self, mid: int) -> bool:
        """True for the messages a stream or REQUEST_MESSAGE may ask for: every stream's,
        AUTOPILOT_VERSION and PROTOCOL_VERSION."""
        return mid in self._builders

    def packed(self, mid: int) -> Payload | None:
        """Message ``mid`` packed without a message object: by its batch for every vehicle at
        once (:mod:`~firmware_sim.vehicle.mavlink.batch_payloads`) or from this vehicle's
        fields (SERVO_OUTPUT_RAW, POSITION_TARGET_LOCAL_NED, ATTITUDE_TARGET); None for the
        other messages and where the vehicle's figures do not fit the message (then
        :meth:`build` builds it, and its encoding reports why)."""
        fields = self._fields.get(mid)
        if fields is not None:
            cls, args = fields
            try:
                return pack_payload(cls, args())
            except (struct.error, OverflowError, ValueError):
                return None
        if mid not in BATCHED:
            return None
        sim = self.veh.sim
        batch = self._batch
        if batch is None or batch[0] is not sim:  # the vehicle's simulation, once
            batch = self._batch = (sim, *batch_of(sim))
        _sim, converted, payloads, row = batch
        return payloads.get(converted, mid, row, self.veh.t, self.node.home)

    def build(self, mid: int) -> Any:
        """Build message ``mid`` from the vehicle's current state (None if not available)."""
        builder = self._builders.get(mid)
        return None if builder is None else builder()

    @property
    def ms(self) -> int:
        return round(self.veh.t * 1000.0)

    @property
    def us(self) -> int:
        return round(self.veh.t * 1e6)

    def heartbeat(self) -> Any:
        veh = self.veh
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if veh.armed else 0)
        if veh.failsafe is not None and not veh.armed:
            status = MAV_STATE_EMERGENCY
        elif veh.armed:
            status = MAV_STATE_CRITICAL if veh.gcs_link_lost else MAV_STATE_ACTIVE
        else:
            status = MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(
            MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base, custom_mode(veh.mode), status, 3
        )

    def _sys_status(self) -> Any:
        veh = self.veh
        present = SENSORS_PRESENT
        health = present
        segs = veh.sim.faults[0].segments
        chans = {segs[i].channel for i in veh.active_fault_ids}
        for bit, channels in UNHEALTHY_WITH.items():
            if chans & channels:
                health &= ~bit
        if veh.failsafe is not None:
            health &= ~MAV_SYS_STATUS_PREARM_CHECK
        load = min(1000, round(veh.stats.last["cpu_percent"] * 10))
        links = self.node.links
        errs = sum(lk.codec.stats["bad_crc"] + lk.codec.stats["bad_frames"] for lk in links)
        rejected = min(sum(self.node.rejections.values()), 65535)  # errors_count1: see reject()
        bat = veh.battery
        if bat.cells_failed or bat.level >= 2:
            health &= ~MAV_SYS_STATUS_SENSOR_BATTERY
        return mav.MAVLink_sys_status_message(
            present, present, health, load, min(round(bat.voltage_v * 1000.0), 65534),
            round(bat.current_a * 100.0), round(bat.remaining * 100.0), 0, min(errs, 65535),
            rejected, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def attitude_frd(self) -> tuple[float, ...]:
        """(roll, pitch, yaw, p, q, r) of the state: FRD attitude [rad], body rates [rad/s]."""
        converted, row = state_frames(self.veh.sim)
        return converted.attitude[row]

    def quaternion_frd(self) -> tuple[float, ...]:
        """(w, x, y, z) of the FRD attitude in NED."""
        converted, row = state_frames(self.veh.sim)
        return converted.quaternion[row]

    def target_quaternion_frd(self) -> tuple[float, ...]:
        """(w, x, y, z) of the controller's desired attitude ((1, 0, 0, 0) if not finite)."""
        converted, row = state_frames(self.veh.sim)
        return converted.target_quaternion[row]

    def _attitude(self) -> Any:
        return mav.MAVLink_attitude_message(self.ms, *self.attitude_frd())

    def _attitude_quaternion(self) -> Any:
        _roll, _pitch, _yaw, p, q, r = self.attitude_frd()
        qw, qx, qy, qz = self.quaternion_frd()
        return mav.MAVLink_attitude_quaternion_message(
            self.ms, qw, qx, qy, qz, p, q, r, [0.0, 0.0, 0.0, 0.0]
        )

    def ned(self) -> tuple[float, ...]:
        """(n, e, d, vn, ve, vd) of the state [m, m/s]."""
        converted, row = state_frames(self.veh.sim)
        return converted.ned[row]

    def _local_position_ned(self) -> Any:
        return mav.MAVLink_local_position_ned_message(self.ms, *self.ned())

    def _global_position_int(self) -> Any:
        home = self.node.home
        n, e, d, vn, ve, vd = self.ned()
        lat, lon, alt = frames.ned_to_global(n, e, d, *home)
        yaw = self.attitude_frd()[2]
        hdg = round(math.degrees(yaw) * 100.0) % 36000
        return mav.MAVLink_global_position_int_message(
            self.ms,
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000.0),
            round((alt - home[2]) * 1000.0),
            round(vn * 100),
            round(ve * 100),
            round(vd * 100),
            hdg,
        )

    def _gps_raw_int(self) -> Any:
        n, e, d, vn, ve, _vd = self.ned()
        lat, lon, alt = frames.ned_to_global(n, e, d, *self.node.home)
        vel = round(math.hypot(vn, ve) * 100.0)
        cog = round(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000 if vel > 0 else 65535
        return mav.MAVLink_gps_raw_int_message(
            self.us,
            GPS_FIX_TYPE_3D_FIX,
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000.0),
            80,
            120,
            vel,
            cog,
            12,
        )

    def _servo_output_raw(self) -> Any:
        return mav.MAVLink_servo_output_raw_message(*self._servo_output_fields())

    def _servo_output_fields(self) -> tuple:
        """SERVO_OUTPUT_RAW's fields: the rotor speeds as PWM [us], 1000 (stopped) to 2000 (at
        omega_max), 1000 disarmed; 0 for a speed that is not finite."""
        veh = self.veh
        om = veh.last_row[LOG_SLICES["omega"]]
        omax = veh.scenario.truth.omega_max
        pwm = (
            [int(1000 + 1000 * min(max(o / omax, 0.0), 1.0)) if math.isfinite(o) else 0 for o in om]
            if veh.armed
            else [1000] * 4
        )
        return (self.us & 0xFFFFFFFF, 0, *pwm, *([0] * 12))

    def _mission_current(self) -> Any:
        """MISSION_CURRENT: the current item, the count and PX4's mission state (no mission,
        not started, active, paused, complete)."""
        veh = self.veh
        total = len(veh.mission.raw)
        if not total:
            state = MISSION_STATE_NO_MISSION
        elif veh.mission_done:
            state = MISSION_STATE_COMPLETE
        elif veh.mode == MODE_MISSION:
            state = MISSION_STATE_ACTIVE
        elif veh.mission_started:
            state = MISSION_STATE_PAUSED
        else:
            state = MISSION_STATE_NOT_STARTED
        return mav.MAVLink_mission_current_message(
            min(veh.mission_current, max(total - 1, 0)), total, state, 0
        )

    def _position_target(self) -> Any:
        return mav.MAVLink_position_target_local_ned_message(*self._position_target_fields())

    def _position_target_fields(self) -> tuple:
        """POSITION_TARGET_LOCAL_NED's fields: the reference of this tick in NED."""
        ref = self.veh.ref_row
        n, e, d = frames.pos_paper_to_ned(ref[0], ref[1], ref[2])
        vn, ve, vd = frames.vel_paper_to_ned(ref[3], ref[4], ref[5])
        an, ae, ad = frames.vel_paper_to_ned(ref[6], ref[7], ref[8])
        yaw = frames.att_paper_to_frd(0.0, 0.0, ref[15])[2]
        yaw_rate = frames.rates_paper_to_frd(0.0, 0.0, ref[16])[2]
        return (self.ms, MAV_FRAME_LOCAL_NED, 0, n, e, d, vn, ve, vd, an, ae, ad, yaw, yaw_rate)

    def _home_position(self) -> Any:
        lat, lon, alt = self.node.home_global
        n, e, d = self.node.home_ned
        return mav.MAVLink_home_position_message(
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000.0),
            n,
            e,
            d,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self.us,
        )

    def _extended_sys_state(self) -> Any:
        return mav.MAVLink_extended_sys_state_message(
            MAV_VTOL_STATE_UNDEFINED, self.veh.landed_state()
        )

    def _fault_estimate(self) -> Any:
        est = self.veh.sim.est[0]
        return mav.MAVLink_qftc_fault_estimate_message(
            self.us, list(est[12:16]), list(est[16:22]), list(est[22:26]), list(est[26:32])
        )

    def _fault_truth(self) -> Any:
        veh = self.veh
        row = veh.last_row
        units = 0
        segs = veh.sim.faults[0].segments
        for i in veh.active_fault_ids:
            s = segs[i]
            if s.is_actuator and s.units == "input":
                units |= 1 << s.channel_index
        return mav.MAVLink_qftc_fault_truth_message(
            self.us,
            list(np.nan_to_num(row[LOG_SLICES["fa"]])),
            list(np.nan_to_num(row[LOG_SLICES["fs"]])),
            list(np.nan_to_num(row[LOG_SLICES["d0"]])),
            units,
        )

    def _fault_status(self) -> Any:
        veh = self.veh
        f = veh.sim.faults[0]
        types = [0] * len(CHANNELS)
        onset = [math.nan] * len(CHANNELS)
        for i in veh.active_fault_ids:
            s = f.segments[i]
            j = CHANNELS.index(s.channel)
            if math.isnan(onset[j]) or s.start_s >= onset[j]:
                types[j] = KIND_CODE[s.kind]
                onset[j] = s.start_s
        return mav.MAVLink_qftc_fault_status_message(
            self.us, len(veh.active_fault_ids), types, onset
        )

    def _controller_state(self) -> Any:
        sim = self.veh.sim
        c = sim.ctrl_out[0]
        sat = self.veh.last_row[LOG_SLICES["sat"]][0]
        return mav.MAVLink_qftc_controller_state_message(
            self.us,
            list(c[3:15]),
            list(c[15:21]),
            c[0],
            c[1],
            c[2],
            int(sat) & 0xFF if math.isfinite(sat) else 0,
        )

    def _loop_stats(self) -> Any:
        veh = self.veh
        s = veh.stats.last
        return mav.MAVLink_qftc_loop_stats_message(
            self.us,
            s["rtf"],
            s["lateness_p50_us"],
            s["lateness_p99_us"],
            s["lateness_max_us"],
            int(s["overruns"]),
            s["cpu_percent"],
            veh.cfg.speed,
        )


def _hit(k: int, span: int, every: int) -> bool:
    """True when a multiple of ``every`` lies in ``k - span < tick <= k``."""
    return k // every != (k - span) // every
