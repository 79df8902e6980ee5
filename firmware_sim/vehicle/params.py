"""The vehicle's parameters: their specs, the telemetry streams' rate parameters, the current
values with their checks, and the specs of the plug-ins' gains and the observer design.

What each parameter means, its range and units: docs/vehicle.md, "Parameters". The MAVLink
parameter protocol that serves them is :mod:`firmware_sim.vehicle.mavlink.params`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from firmware_sim.fcs.lmi import PRESETS
from firmware_sim.fcs.plugin import ControllerPlugin, ObserverPlugin, param_name, prefix_of
from firmware_sim.vehicle.px4_params import PX4_PARAMS
from link.dialect import (
    MAVLINK_MSG_ID_ALTITUDE,
    MAVLINK_MSG_ID_ATTITUDE,
    MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    MAVLINK_MSG_ID_ATTITUDE_TARGET,
    MAVLINK_MSG_ID_BATTERY_STATUS,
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
    MAVLINK_MSG_ID_QFTC_CONTROLLER_STATE,
    MAVLINK_MSG_ID_QFTC_FAULT_ESTIMATE,
    MAVLINK_MSG_ID_QFTC_FAULT_STATUS,
    MAVLINK_MSG_ID_QFTC_FAULT_TRUTH,
    MAVLINK_MSG_ID_QFTC_LOOP_STATS,
    MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    MAVLINK_MSG_ID_SYS_STATUS,
    MAVLINK_MSG_ID_VFR_HUD,
    MAVLINK_MSG_ID_VIBRATION,
)
from link.px4_ports import MAX_SYSID


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: ``kind`` "int" (MAV_PARAM_TYPE_INT32) or "float" (REAL32), its default,
    inclusive range, units and a one-line description."""

    name: str
    kind: str
    default: float
    min: float
    max: float
    units: str
    description: str
    #: read-only: listed and readable, every PARAM_SET refused (the value echoed)
    readonly: bool = False


#: stream name -> (MAVLink message id, default rate [Hz], parameter name)
STREAMS: dict[str, tuple[int, float, str]] = {
    "HEARTBEAT": (MAVLINK_MSG_ID_HEARTBEAT, 1.0, "QFTC_SR_HB"),
    "SYS_STATUS": (MAVLINK_MSG_ID_SYS_STATUS, 1.0, "QFTC_SR_SYS"),
    "GPS_RAW_INT": (MAVLINK_MSG_ID_GPS_RAW_INT, 5.0, "QFTC_SR_GPS"),
    "ATTITUDE": (MAVLINK_MSG_ID_ATTITUDE, 50.0, "QFTC_SR_ATT"),
    "ATTITUDE_QUATERNION": (MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 50.0, "QFTC_SR_ATTQ"),
    "LOCAL_POSITION_NED": (MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0, "QFTC_SR_LPOS"),
    "GLOBAL_POSITION_INT": (MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 50.0, "QFTC_SR_GPOS"),
    "SERVO_OUTPUT_RAW": (MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 50.0, "QFTC_SR_SERVO"),
    "MISSION_CURRENT": (MAVLINK_MSG_ID_MISSION_CURRENT, 1.0, "QFTC_SR_MISCUR"),
    "POSITION_TARGET_LOCAL_NED": (MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 50.0, "QFTC_SR_PTGT"),
    "HOME_POSITION": (MAVLINK_MSG_ID_HOME_POSITION, 0.5, "QFTC_SR_HOME"),
    "EXTENDED_SYS_STATE": (MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0, "QFTC_SR_EXT"),
    "VFR_HUD": (MAVLINK_MSG_ID_VFR_HUD, 4.0, "QFTC_SR_VFR"),
    "BATTERY_STATUS": (MAVLINK_MSG_ID_BATTERY_STATUS, 0.5, "QFTC_SR_BAT"),
    "ALTITUDE": (MAVLINK_MSG_ID_ALTITUDE, 1.0, "QFTC_SR_ALT"),
    "ESTIMATOR_STATUS": (MAVLINK_MSG_ID_ESTIMATOR_STATUS, 0.5, "QFTC_SR_ESTS"),
    "VIBRATION": (MAVLINK_MSG_ID_VIBRATION, 0.1, "QFTC_SR_VIB"),
    "ATTITUDE_TARGET": (MAVLINK_MSG_ID_ATTITUDE_TARGET, 50.0, "QFTC_SR_ATTT"),
    "CURRENT_MODE": (MAVLINK_MSG_ID_CURRENT_MODE, 0.5, "QFTC_SR_MODE"),
    # the ground truth, on the API link only (as PX4 SITL: MAVSDK's telemetry.ground_truth)
    "HIL_STATE_QUATERNION": (MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 25.0, "QFTC_SR_GT"),
    # the fault estimates for tools that know only common.xml (docs/vehicle.md)
    "NAMED_VALUE_FLOAT": (MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, 2.0, "QFTC_SR_NVF"),
    "QFTC_FAULT_ESTIMATE": (MAVLINK_MSG_ID_QFTC_FAULT_ESTIMATE, 50.0, "QFTC_SR_FEST"),
    "QFTC_FAULT_TRUTH": (MAVLINK_MSG_ID_QFTC_FAULT_TRUTH, 50.0, "QFTC_SR_FTRU"),
    "QFTC_FAULT_STATUS": (MAVLINK_MSG_ID_QFTC_FAULT_STATUS, 2.0, "QFTC_SR_FSTA"),
    "QFTC_CONTROLLER_STATE": (MAVLINK_MSG_ID_QFTC_CONTROLLER_STATE, 10.0, "QFTC_SR_CTRL"),
    "QFTC_LOOP_STATS": (MAVLINK_MSG_ID_QFTC_LOOP_STATS, 1.0, "QFTC_SR_LOOP"),
}

PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("SYS_AUTOSTART", "int", 4001, 0, 999999, "", "airframe id (informational)"),
    ParamSpec("SYS_FAILURE_EN", "int", 0, 0, 1, "", "1 enables MAV_CMD_INJECT_FAILURE"),
    ParamSpec("MIS_TAKEOFF_ALT", "float", 2.5, 0.3, 8.0, "m", "takeoff altitude above ground"),
    ParamSpec("MPC_Z_VEL_MAX_UP", "float", 3.0, 0.5, 8.0, "m/s", "maximum climb velocity"),
    ParamSpec("MPC_LAND_SPEED", "float", 0.7, 0.1, 2.0, "m/s", "landing descent speed (peak)"),
    ParamSpec("MPC_XY_CRUISE", "float", 1.0, 0.1, 3.0, "m/s", "mission mean speed"),
    ParamSpec("COM_DISARM_LAND", "float", 1.0, 0.0, 20.0, "s", "auto-disarm delay on ground"),
    ParamSpec("COM_OF_LOSS_T", "float", 1.0, 0.1, 60.0, "s", "offboard stream loss timeout"),
    ParamSpec("COM_DL_LOSS_T", "int", 10, 1, 300, "s", "GCS heartbeat loss: hold after"),
    ParamSpec("QFTC_DLL_LAND_T", "float", 10.0, 0.0, 300.0, "s", "then land after further"),
    ParamSpec("QFTC_MAX_TILT", "float", 0.6, 0.1, 1.2, "rad", "mission feasibility tilt limit"),
    ParamSpec(
        "MAV_SYS_ID", "int", 1, 1, MAX_SYSID, "", "MAVLink system id (read-only: --sysid)", True
    ),
    *(ParamSpec(*row) for row in PX4_PARAMS),
    *(
        ParamSpec(p, "float", hz, 0.0, 500.0, "Hz", f"{name} stream rate (0 = off)")
        for name, (_mid, hz, p) in STREAMS.items()
    ),
)


class Params:
    """Current parameter values with range checks. ``on_change(name, value)`` is called after an
    accepted change; ``checks[name](value)`` (optional) returns a refusal reason ("" = accept)
    before it, for rules beyond the range (e.g. "only while disarmed").

    Args:
        specs: the parameters of this vehicle (default :data:`PARAMS`; a vehicle adds its
            controller's and observer's: :func:`plugin_param_specs`, :func:`observer_param_specs`).
    """

    def __init__(self, specs: tuple[ParamSpec, ...] = PARAMS) -> None:
        self.specs: tuple[ParamSpec, ...] = tuple(specs)
        self.index: dict[str, int] = {p.name: i for i, p in enumerate(self.specs)}
        if len(self.index) != len(self.specs):
            raise ValueError("duplicate parameter names")
        self.values: dict[str, float] = {p.name: float(p.default) for p in self.specs}
        self.on_change: list[Callable[[str, float], None]] = []
        self.checks: dict[str, Callable[[float], str]] = {}

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __contains__(self, name: object) -> bool:
        return name in self.index

    def spec(self, name: str) -> ParamSpec:
        return self.specs[self.index[name]]

    def set(self, name: str, value: float) -> tuple[bool, str]:
        """Set a parameter; returns (accepted, reason). Out-of-range, non-finite or (for an int
        parameter) non-integral values, read-only parameters and values a check refuses are
        refused and the value is unchanged."""
        if name not in self.index:
            return False, f"unknown parameter {name}"
        s = self.spec(name)
        if s.readonly:
            return False, f"{name} is read-only"
        if not math.isfinite(value):
            return False, f"{name}: {value} is not finite"
        if s.kind == "int" and value != round(value):
            return False, f"{name}: {value} is not an integer"
        if not s.min <= value <= s.max:
            return False, f"{name}: {value:g} outside [{s.min:g}, {s.max:g}]"
        check = self.checks.get(name)
        if check is not None:
            why = check(float(value))
            if why:
                return False, why
        self.values[name] = float(value)
        for cb in self.on_change:
            cb(name, float(value))
        return True, ""

    def set_internal(self, name: str, value: float) -> None:
        """Update a value from inside the vehicle (read-only parameters), without checks."""
        self.values[name] = float(value)


# ---- controller and observer gains ---------------------------------------------------
#: observer presets by QFTC_OBS_PRESET value (lmi.PRESETS order; -1: the scenario's own design,
#: when it is none of them)
OBS_PRESET_NAMES: tuple[str, ...] = tuple(PRESETS)


def plugin_param_specs(
    plugin: ControllerPlugin | ObserverPlugin, values: Mapping[str, float]
) -> tuple[ParamSpec, ...]:
    """One parameter per declared gain of a controller or observer plug-in: named by the gain's
    ``param`` (default: the plug-in's prefix and the gain's name), INT32 for an integer or a
    choice, REAL32 otherwise, the declared range and unit; the defaults are ``values`` (the gains
    the vehicle flies with). An exclusive bound and the rules between gains are checked by
    :class:`~firmware_sim.vehicle.tuning.Tuning`."""
    prefix = prefix_of(plugin)
    out = []
    for g in plugin.gains:
        desc = g.description or g.name
        if g.choices:
            desc += " (" + ", ".join(f"{i} {c}" for i, c in enumerate(g.choices)) + ")"
        out.append(
            ParamSpec(
                param_name(g, prefix),
                "int" if g.integer or g.choices else "float",
                float(values[g.name]),
                g.min,
                g.max,
                g.unit,
                desc,
            )
        )
    return tuple(out)


def observer_param_specs(preset: int, gamma: float) -> tuple[ParamSpec, ...]:
    """QFTC_OBS_PRESET (enum, see :data:`OBS_PRESET_NAMES`) and the read-only QFTC_OBS_GAMMA."""
    names = " ".join(f"{i} {name}" for i, name in enumerate(OBS_PRESET_NAMES))
    return (
        ParamSpec(
            "QFTC_OBS_PRESET", "int", float(preset), -1 if preset < 0 else 0,
            len(OBS_PRESET_NAMES) - 1, "",
            f"NUIO design: {names} (-1 scenario); disarmed only",
        ),
        ParamSpec(
            "QFTC_OBS_GAMMA", "float", float(gamma), 0.0, 1e9, "",
            "H-infinity level certified by the active NUIO design (read-only)", readonly=True,
        ),
    )  # fmt: skip
