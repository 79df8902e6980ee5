"""The standard messages PX4 SITL streams beyond the basic set, built from the vehicle's state:
VFR_HUD, BATTERY_STATUS, ALTITUDE, ESTIMATOR_STATUS, VIBRATION, ATTITUDE_TARGET, CURRENT_MODE,
the ground truth (HIL_STATE_QUATERNION), the fault estimates as NAMED_VALUE_FLOAT, and
PROTOCOL_VERSION and AUTOPILOT_VERSION (what QGroundControl asks first).

Each function takes the node's :class:`~firmware_sim.vehicle.mavlink.streams.Streams` (its time
stamps and the state in NED/FRD) and returns the message. Frames go through :mod:`link.frames`.
The streams, their rates and what each field holds: docs/vehicle.md, "Telemetry".
"""

from __future__ import annotations

import math
from typing import Any

from firmware_sim import __version__
from firmware_sim.sim.kernel import LOG_SLICES
from firmware_sim.vehicle.battery import LEVELS
from firmware_sim.vehicle.limits import max_thrust_accel
from firmware_sim.vehicle.mavlink.ftp import GENERAL_PATH, mftp_uri
from firmware_sim.vehicle.modes import MODE_STANDARD
from link import frames
from link.dialect import (
    ESTIMATOR_ATTITUDE,
    ESTIMATOR_POS_HORIZ_ABS,
    ESTIMATOR_POS_HORIZ_REL,
    ESTIMATOR_POS_VERT_ABS,
    ESTIMATOR_PRED_POS_HORIZ_ABS,
    ESTIMATOR_PRED_POS_HORIZ_REL,
    ESTIMATOR_VELOCITY_HORIZ,
    ESTIMATOR_VELOCITY_VERT,
    FIRMWARE_VERSION_TYPE_OFFICIAL,
    MAV_BATTERY_CHARGE_STATE_CRITICAL,
    MAV_BATTERY_CHARGE_STATE_EMERGENCY,
    MAV_BATTERY_CHARGE_STATE_FAILED,
    MAV_BATTERY_CHARGE_STATE_LOW,
    MAV_BATTERY_CHARGE_STATE_OK,
    MAV_BATTERY_FAULT_CELL_FAIL,
    MAV_BATTERY_FAULT_SPIKES,
    MAV_BATTERY_FUNCTION_ALL,
    MAV_BATTERY_MODE_UNKNOWN,
    MAV_BATTERY_TYPE_LIPO,
    MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
    MAV_PROTOCOL_CAPABILITY_FTP,
    MAV_PROTOCOL_CAPABILITY_MAVLINK2,
    MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
    MAV_PROTOCOL_CAPABILITY_MISSION_INT,
    MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
    MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
    MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
    dialect,
)
from link.px4_modes import custom_mode

mav = dialect()

#: what AUTOPILOT_VERSION advertises: only what this vehicle serves
CAPABILITIES = (
    MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | MAV_PROTOCOL_CAPABILITY_FTP
)
#: the PX4 release whose behaviour this vehicle emulates: AUTOPILOT_VERSION's flight_sw_version
#: in PX4's encoding (major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE)
PX4_VERSION = (1, 15, 0)
FLIGHT_SW_VERSION = (
    PX4_VERSION[0] << 24 | PX4_VERSION[1] << 16 | PX4_VERSION[2] << 8
) | FIRMWARE_VERSION_TYPE_OFFICIAL
#: AUTOPILOT_VERSION's vendor id ("QF") and product id (1: the Draganfly IV emulator)
VENDOR_ID, PRODUCT_ID = 0x5146, 1
#: the fault estimates as NAMED_VALUE_FLOAT: name -> index in the estimate vector (f_hat_a of
#: fa1..fa4, then f_hat_s of fs1..fs6; the names of docs/mavlink.md's fault channels)
NAMED_ESTIMATES = {f"fa{i + 1}_hat": 12 + i for i in range(4)} | {
    f"fs{i + 1}_hat": 16 + i for i in range(6)
}
#: BATTERY_STATUS's charge state by the battery's warning level
_CHARGE_STATE = {
    "ok": MAV_BATTERY_CHARGE_STATE_OK,
    "low": MAV_BATTERY_CHARGE_STATE_LOW,
    "critical": MAV_BATTERY_CHARGE_STATE_CRITICAL,
    "emergency": MAV_BATTERY_CHARGE_STATE_EMERGENCY,
}
_NO_CELL = 65535  # UINT16_MAX: a cell slot not used


def custom_version_bytes() -> list[int]:
    """AUTOPILOT_VERSION's flight_custom_version: our own version, e.g. ``0.1.0``, as 8 ASCII
    bytes (NUL padded), where PX4 puts its git hash."""
    b = __version__.encode("ascii", "replace")[:8]
    return list(b + bytes(8 - len(b)))


def autopilot_version(s: Any) -> Any:
    """AUTOPILOT_VERSION: PX4 v1.15.0's flight_sw_version, our version in the custom version,
    our vendor and product ids, and the capabilities we serve."""
    return mav.MAVLink_autopilot_version_message(
        CAPABILITIES,
        FLIGHT_SW_VERSION,
        0,
        0,
        0,
        custom_version_bytes(),
        [0] * 8,
        [0] * 8,
        VENDOR_ID,
        PRODUCT_ID,
        0x5146544300000000 | s.node.sysid,  # "QFTC" and the system id
        [0] * 18,
    )


def protocol_version(_s: Any) -> Any:
    """PROTOCOL_VERSION: MAVLink 2 (200), 1 accepted on input (min 100)."""
    return mav.MAVLink_protocol_version_message(200, 100, 200, [0] * 8, [0] * 8)


def component_metadata(s: Any) -> Any:
    """COMPONENT_METADATA: the general metadata file served over MAVLink FTP (QGC then loads
    the parameter metadata it names; :mod:`firmware_sim.vehicle.mavlink.ftp`)."""
    return mav.MAVLink_component_metadata_message(
        s.ms, s.node.ftp.general_crc(), mftp_uri(GENERAL_PATH).encode()
    )


def vfr_hud(s: Any) -> Any:
    """VFR_HUD: ground speed (also as airspeed: no airspeed sensor), heading [deg], throttle
    (commanded collective thrust over the maximum) [%], altitude AMSL [m], climb rate [m/s]."""
    veh = s.veh
    _n, _e, d, vn, ve, vd = s.ned()
    alt = s.node.home[2] - d
    yaw = s.attitude_frd()[2]
    heading = round(math.degrees(yaw)) % 360
    u1 = veh.last_row[LOG_SLICES["u"]][0]
    af = veh.scenario.airframe
    thr = u1 / (max_thrust_accel(af) * af.m / 0.9) if math.isfinite(u1) and veh.armed else 0.0
    gs = math.hypot(vn, ve)
    return mav.MAVLink_vfr_hud_message(
        gs, gs, heading, round(min(max(thr, 0.0), 1.0) * 100), alt, -vd
    )


def battery_status(s: Any) -> Any:
    """BATTERY_STATUS of the battery model (:mod:`firmware_sim.vehicle.battery`): cell voltages
    [mV], current [cA], charge used [mAh], remaining [%], charge state, faults."""
    bat = s.veh.battery
    cell_mv = round(bat.voltage_v / bat.cells * 1000.0)
    cells = [min(cell_mv, 65534)] * min(bat.cells, 10) + [_NO_CELL] * (10 - min(bat.cells, 10))
    faults = (MAV_BATTERY_FAULT_CELL_FAIL if bat.cells_failed else 0) | (
        MAV_BATTERY_FAULT_SPIKES if bat.sag_factor > 1.0 else 0
    )
    state = MAV_BATTERY_CHARGE_STATE_FAILED if faults else _CHARGE_STATE[LEVELS[bat.level]]
    return mav.MAVLink_battery_status_message(
        0,
        MAV_BATTERY_FUNCTION_ALL,
        MAV_BATTERY_TYPE_LIPO,
        32767,  # temperature unknown
        cells,
        round(bat.current_a * 100.0),
        round(bat.used_mah),
        -1,
        round(bat.remaining * 100.0),
        0,
        state,
        [0] * 4,
        MAV_BATTERY_MODE_UNKNOWN,
        faults,
    )


def altitude(s: Any) -> Any:
    """ALTITUDE: AMSL, local (up), relative to home and the clearance above the ground [m]."""
    veh = s.veh
    _n, _e, d, *_ = s.ned()
    home_alt = s.node.home[2]
    amsl = home_alt - d
    gz = float(veh.sim.ground_z[0])
    clearance = veh.sim.x[0, 10] - gz if math.isfinite(gz) else math.nan
    local = -d
    return mav.MAVLink_altitude_message(
        s.us, amsl, amsl, local, amsl - home_alt, clearance if math.isfinite(clearance) else -1.0,
        clearance if math.isfinite(clearance) else -1.0,
    )  # fmt: skip


def estimator_status(s: Any) -> Any:
    """ESTIMATOR_STATUS: a healthy solution; the velocity test ratio rises with the NUIO's
    estimate of a velocity-sensor fault (its size over 0.5 m/s), as an EKF's innovations do."""
    est = s.veh.sim.est[0]
    vel_fault = max((abs(float(v)) for v in est[19:22] if math.isfinite(v)), default=0.0)
    flags = (
        ESTIMATOR_ATTITUDE
        | ESTIMATOR_VELOCITY_HORIZ
        | ESTIMATOR_VELOCITY_VERT
        | ESTIMATOR_POS_HORIZ_REL
        | ESTIMATOR_POS_HORIZ_ABS
        | ESTIMATOR_POS_VERT_ABS
        | ESTIMATOR_PRED_POS_HORIZ_REL
        | ESTIMATOR_PRED_POS_HORIZ_ABS
    )
    return mav.MAVLink_estimator_status_message(
        s.us, flags, min(vel_fault / 0.5, 10.0), 0.05, 0.05, 0.02, 0.0, 0.0, 0.5, 0.8
    )


def vibration(s: Any) -> Any:
    """VIBRATION: zero (the rigid-body plant has no vibration model), no clipping."""
    return mav.MAVLink_vibration_message(s.us, 0.0, 0.0, 0.0, 0, 0, 0)


def attitude_target(s: Any) -> Any:
    """ATTITUDE_TARGET: the controller's desired roll, pitch (eq. 5) and yaw as a quaternion,
    no rate targets, and the commanded collective thrust over the maximum."""
    return mav.MAVLink_attitude_target_message(*attitude_target_fields(s))


def attitude_target_fields(s: Any) -> tuple:
    """:func:`attitude_target`'s fields, in the message's order."""
    veh = s.veh
    q = s.target_quaternion_frd()
    u1 = veh.last_row[LOG_SLICES["u_cmd"]][0]
    af = veh.scenario.airframe
    thr = u1 / (max_thrust_accel(af) * af.m / 0.9) if math.isfinite(u1) and veh.armed else 0.0
    return (s.ms, 0b0000_0111, list(q), 0.0, 0.0, 0.0, min(max(thr, 0.0), 1.0))


def current_mode(s: Any) -> Any:
    """CURRENT_MODE: the standard mode, the PX4 custom mode and the one last commanded."""
    veh = s.veh
    return mav.MAVLink_current_mode_message(
        MODE_STANDARD.get(veh.mode, 0), custom_mode(veh.mode), custom_mode(veh.intended_mode)
    )


def hil_state_quaternion(s: Any) -> Any:
    """HIL_STATE_QUATERNION: the true state (the plant's, not the measurement), as PX4 SITL
    streams its simulator's ground truth: attitude, body rates, position, velocity [cm/s]; the
    specific force of hover (no accelerometer model) [mG]."""
    _roll, _pitch, _yaw, p, q, r = s.attitude_frd()
    n, e, d, vn, ve, vd = s.ned()
    lat, lon, alt = frames.ned_to_global(n, e, d, *s.node.home)
    gs = round(math.hypot(vn, ve) * 100.0)
    return mav.MAVLink_hil_state_quaternion_message(
        s.us, list(s.quaternion_frd()), p, q, r,
        round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0),
        round(vn * 100.0), round(ve * 100.0), round(vd * 100.0), gs, gs, 0, 0, -1000,
    )  # fmt: skip


def named_estimates(s: Any) -> list[Any]:
    """The fault estimates f_hat_a (fa1..fa4) and f_hat_s (fs1..fs6) as NAMED_VALUE_FLOAT,
    one message per channel (``fa1_hat`` ...): plotted by name by QGroundControl's MAVLink
    Inspector, MAVProxy's graph and MAVExplorer without our dialect."""
    est = s.veh.sim.est[0]
    ms = s.ms
    return [
        mav.MAVLink_named_value_float_message(ms, name.encode(), float(est[i]))
        for name, i in NAMED_ESTIMATES.items()
    ]
