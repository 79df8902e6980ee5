"""The guided-action commands QGroundControl and MAVSDK send, parsed as PX4 parses them:
NAV_RETURN_TO_LAUNCH, DO_REPOSITION (go-to, pause, change altitude and heading), DO_ORBIT,
DO_CHANGE_SPEED, CONDITION_YAW, DO_PAUSE_CONTINUE, DO_SET_MISSION_CURRENT and
PREFLIGHT_REBOOT_SHUTDOWN.

Each handler takes the command's seven params (COMMAND_INT: x, y as 1e-7 degrees) and its frame
(None for COMMAND_LONG) and returns (MAV_RESULT, STATUSTEXT, messages after the ACK), as
:mod:`.commands` expects. Positions arrive as latitude, longitude and altitude (AMSL for
MAV_FRAME_GLOBAL, above home for the relative frames) and become paper-frame metres through
:mod:`link.frames`. docs/vehicle.md, "Guided actions".
"""

from __future__ import annotations

import math
from typing import Any

from firmware_sim.vehicle import guided
from firmware_sim.vehicle.limits import check_position
from firmware_sim.vehicle.modes import MODE_LOITER, MODE_MISSION, MODE_ORBIT, MODE_RTL
from link import frames
from link.dialect import (
    MAV_CMD_CONDITION_YAW,
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_ORBIT,
    MAV_CMD_DO_PAUSE_CONTINUE,
    MAV_CMD_DO_REPOSITION,
    MAV_CMD_DO_SET_MISSION_CURRENT,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
    MAV_DO_REPOSITION_FLAGS_CHANGE_MODE,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    MAVLINK_MSG_ID_MISSION_CURRENT,
)

Answer = tuple[int, str, list]
#: the relative-altitude frames (altitude above home); the others are AMSL
RELATIVE_FRAMES = frozenset({MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})


def _finite(v: float) -> bool:
    return isinstance(v, float | int) and math.isfinite(v)


class GuidedCommands:
    """The guided-action command handlers of one node.

    Args:
        node: the node (home, streams, the run-reset service for a reboot).
    """

    def __init__(self, node: Any) -> None:
        self.node = node
        self.veh = node.veh
        self.handlers = {
            MAV_CMD_NAV_RETURN_TO_LAUNCH: self._rtl,
            MAV_CMD_DO_REPOSITION: self._reposition,
            MAV_CMD_DO_ORBIT: self._orbit,
            MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            MAV_CMD_CONDITION_YAW: self._condition_yaw,
            MAV_CMD_DO_PAUSE_CONTINUE: self._pause_continue,
            MAV_CMD_DO_SET_MISSION_CURRENT: self._set_mission_current,
            MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._reboot,
        }

    def position(self, p: list[float], frame: int | None) -> tuple[Any, Any, Any]:
        """(x, y, z) in the paper frame from params 5-7 (None for a component not given: NaN,
        or 0, 0 latitude and longitude). COMMAND_INT carries 1e-7 degrees."""
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None and _finite(lat) and _finite(lon):
            lat, lon = lat * 1e-7, lon * 1e-7
        home = self.node.home
        rel = frame in RELATIVE_FRAMES
        z = None
        if _finite(alt):
            z = alt - home[2] if not rel else alt  # height above home
            z += self.veh.home_paper[2]
        if not (_finite(lat) and _finite(lon)) or (lat == 0 and lon == 0):
            return None, None, z
        n, e, _d = frames.global_to_ned(lat, lon, home[2], *home)
        x, y, _z = frames.pos_ned_to_paper(n, e, 0.0)
        return x, y, z

    def _flying(self) -> str:
        veh = self.veh
        if not veh.armed or veh.landed():
            return "not flying"
        return ""

    # ---- the commands -------------------------------------------------------------------------
    def _rtl(self, _p: list[float], _frame: int | None) -> Answer:
        r, txt = self.veh.set_mode(MODE_RTL)
        return r, txt, []

    def _reposition(self, p: list[float], frame: int | None) -> Answer:
        """DO_REPOSITION: p1 speed (-1 default), p2 flags (CHANGE_MODE), p4 yaw [deg] (NaN:
        keep), x, y, z the target (NaN: keep). QGC's pause is all-NaN: hold here."""
        veh = self.veh
        why = self._flying()
        if why:
            return MAV_RESULT_TEMPORARILY_REJECTED, f"Reposition denied: {why}", []
        x, y, z = self.position(p, frame)
        here = tuple(float(v) for v in veh.ref_row[0:3])
        target = (
            here[0] if x is None else x,
            here[1] if y is None else y,
            here[2] if z is None else z,
        )
        why = check_position(target, veh.home_paper, "reposition")
        if why:
            return MAV_RESULT_DENIED, f"Reposition denied: {why}", []
        flags = int(p[1]) if _finite(p[1]) else 0
        if veh.mode != MODE_LOITER and not flags & MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            if veh.mode not in (MODE_LOITER,):
                return MAV_RESULT_DENIED, "Reposition denied: not in hold (set CHANGE_MODE)", []
        veh.set_mode(MODE_LOITER)
        veh.plan.clear()
        speed = p[0] if _finite(p[0]) and p[0] > 0 else veh.cruise()
        speed = min(speed, veh.params["MPC_XY_VEL_MAX"])
        yaw = None
        if _finite(p[3]):
            yaw = guided.yaw_turn(veh, -math.radians(p[3]), veh.t)
        why = guided.fly_line(veh, target, speed, yaw)
        if why:
            return MAV_RESULT_DENIED, f"Reposition denied: {why}", []
        return MAV_RESULT_ACCEPTED, "", []

    def _orbit(self, p: list[float], frame: int | None) -> Answer:
        """DO_ORBIT: p1 radius [m] (> 0 clockwise; NaN 10 m), p2 speed [m/s] (NaN 1), p3 yaw
        behaviour (0 front to centre, else hold), x, y, z the centre (NaN: here)."""
        veh = self.veh
        why = self._flying()
        if why:
            return MAV_RESULT_TEMPORARILY_REJECTED, f"Orbit denied: {why}", []
        radius = p[0] if _finite(p[0]) and p[0] != 0 else guided.ORBIT_RADIUS
        if not 0.5 <= abs(radius) <= 1000.0:
            return MAV_RESULT_DENIED, f"Orbit denied: radius {radius:g} m outside [0.5, 1000]", []
        speed = abs(p[1]) if _finite(p[1]) and p[1] != 0 else guided.ORBIT_SPEED
        speed = min(speed, veh.params["MPC_XY_VEL_MAX"])
        # the altitude is AMSL whatever the frame, as PX4's FlightTaskOrbit reads it (MAVSDK's
        # do_orbit sends absolute_altitude_m in a COMMAND_INT of MAV_FRAME_GLOBAL_RELATIVE_ALT)
        x, y, z = self.position(p, None if frame is None else MAV_FRAME_GLOBAL)
        centre = None if x is None else (x, y)
        veh.plan.clear()
        face = not (_finite(p[2]) and int(p[2]) != 0)
        r, txt = guided.orbit(veh, centre, z, radius, speed, face)
        if r == MAV_RESULT_ACCEPTED:
            veh.intended_mode = MODE_ORBIT
            veh._switch(MODE_ORBIT)
        return r, txt, []

    def _change_speed(self, p: list[float], _frame: int | None) -> Answer:
        """DO_CHANGE_SPEED: p2 the speed [m/s] (-1: back to MPC_XY_CRUISE) for the next legs
        of a mission, a return or a reposition."""
        veh = self.veh
        v = p[1]
        if not _finite(v) or v == 0 or v < -1.0 or v > veh.params["MPC_XY_VEL_MAX"]:
            return MAV_RESULT_DENIED, f"Speed change denied: {v} m/s", []
        veh.mission_runner.speed = None if v < 0 else float(v)
        return MAV_RESULT_ACCEPTED, "", []

    def _condition_yaw(self, p: list[float], _frame: int | None) -> Answer:
        """CONDITION_YAW: p1 angle [deg], p2 rate [deg/s] (0: default), p3 direction (-1 ccw,
        1 cw, 0 shortest), p4 1 relative / 0 absolute; turns in place while holding."""
        veh = self.veh
        why = self._flying()
        if why:
            return MAV_RESULT_TEMPORARILY_REJECTED, f"Yaw denied: {why}", []
        if not _finite(p[0]):
            return MAV_RESULT_DENIED, "Yaw denied: angle not finite", []
        cur_ned = -float(veh.ref_row[15])
        target_ned = math.radians(p[0]) + (cur_ned if _finite(p[3]) and p[3] == 1 else 0.0)
        if _finite(p[3]) and p[3] == 1 and _finite(p[2]) and p[2] < 0:
            target_ned = cur_ned - math.radians(p[0])
        rate = math.radians(p[1]) if _finite(p[1]) and p[1] > 0 else guided.YAW_RATE_AUTO
        if veh.mode != MODE_LOITER:
            veh.set_mode(MODE_LOITER)
        veh.plan.clear()
        here = tuple(float(v) for v in veh.ref_row[0:3])
        why = guided.fly_line(veh, here, 1.0, guided.yaw_turn(veh, -target_ned, veh.t, rate))
        return (
            (MAV_RESULT_DENIED, f"Yaw denied: {why}", []) if why else (MAV_RESULT_ACCEPTED, "", [])
        )

    def _pause_continue(self, p: list[float], _frame: int | None) -> Answer:
        """DO_PAUSE_CONTINUE: p1 0 pause (hold here), 1 continue (the mission from its current
        item)."""
        veh = self.veh
        if p[0] == 0:
            r, txt = veh.set_mode(MODE_LOITER)
        elif p[0] == 1:
            r, txt = veh.set_mode(MODE_MISSION)
        else:
            return MAV_RESULT_DENIED, "", []
        return r, txt, []

    def _set_mission_current(self, p: list[float], _frame: int | None) -> Answer:
        """DO_SET_MISSION_CURRENT: p1 the item (-1 unchanged), p2 1 resets the mission (jump
        counters, back to item 0 unless p1 says otherwise)."""
        veh = self.veh
        n = len(veh.mission.items)
        seq = int(p[0]) if _finite(p[0]) else -1
        reset = _finite(p[1]) and int(p[1]) == 1
        if seq >= n or seq < -1:
            return MAV_RESULT_DENIED, f"Mission item {seq} of {n} does not exist", []
        if seq == -1 and not reset:
            return MAV_RESULT_ACCEPTED, "", []
        self.set_current(max(seq, 0))
        return MAV_RESULT_ACCEPTED, "", [self.node.streams.build(MAVLINK_MSG_ID_MISSION_CURRENT)]

    def set_current(self, seq: int) -> None:
        """Make mission item ``seq`` current; in AUTO.MISSION fly to it now."""
        veh = self.veh
        veh.mission_runner.reset(seq)
        if veh.mode == MODE_MISSION and veh.armed:
            veh.plan.clear()
            veh.mission_runner.start()

    def _reboot(self, p: list[float], _frame: int | None) -> Answer:
        """PREFLIGHT_REBOOT_SHUTDOWN: p1 1 restarts the run from the scenario's start (on the
        ground, disarmed, parameters kept), after the ACK; denied while armed, as PX4."""
        if not _finite(p[0]) or int(p[0]) == 0:
            return MAV_RESULT_ACCEPTED, "", []
        if int(p[0]) != 1:
            return MAV_RESULT_UNSUPPORTED, "", []
        if self.veh.armed:
            return MAV_RESULT_DENIED, "Reboot denied: armed", []
        if self.veh.sim.member_of_batch:
            # a swarm's vehicle is a row of a shared batch: a fresh vehicle would leave it
            return MAV_RESULT_UNSUPPORTED, "Reboot unsupported in a swarm", []
        self.node.reboot_pending = True
        return MAV_RESULT_ACCEPTED, "Rebooting", []
