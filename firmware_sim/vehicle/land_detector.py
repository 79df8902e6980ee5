"""The land detector: PX4's multicopter land detector in three stages (ground contact, maybe
landed, landed), each a condition on thrust, vertical velocity and time together.

PX4 (``LandDetector``, ``MulticopterLandDetector``): ground contact when the vertical velocity is
below ``LNDMC_Z_VEL_MAX`` and the thrust is low; maybe landed when ground contact holds and the
horizontal velocity is below ``LNDMC_XY_VEL_MAX``; landed when maybe landed holds for the trigger
time ``LNDMC_TRIG_TIME``. Each stage must hold for a third of the trigger time before the next
counts, so one gust that lifts the vehicle for a few milliseconds neither ends nor restarts a
landing. The velocities are the state's, low-pass filtered (PX4 reads its estimator's), and the
height above the ground replaces PX4's distance sensor. :func:`detect_landing` is what the
vehicle does with the verdict (PX4's commander: auto-disarm). docs/vehicle.md, "Land detector".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from firmware_sim.sim.kernel import LOG_SLICES
from firmware_sim.vehicle.modes import MODE_LAND, STICK_MODES
from link.dialect import MAV_SEVERITY_INFO

#: the land detector's filter time constant on the velocities [s] (an estimator's smoothing)
VELOCITY_TAU_S = 0.1
#: in contact when within this height of the ground [m]
CONTACT_HEIGHT_M = 0.1
#: low thrust: below this share of the hover thrust (the controller pushes into the ground)
LOW_THRUST_SHARE = 0.9
#: a stage's condition may drop out this long without restarting its timer [s] (a gust)
DROPOUT_S = 0.05
#: airborne (landed state IN_AIR while disarmed) above this height [m]
AIRBORNE_HEIGHT_M = 0.3


class LandDetector:
    """One vehicle's land detector, updated every tick.

    Args:
        dt: the tick [s].

    Attributes:
        z_vel_max, xy_vel_max [m/s], trig_time [s]: PX4's LNDMC_Z_VEL_MAX, LNDMC_XY_VEL_MAX and
            LNDMC_TRIG_TIME (set from the parameters).
        ground_contact, maybe_landed, landed: the three stages now.
    """

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.z_vel_max = 0.5
        self.xy_vel_max = 1.5
        self.trig_time = 1.0
        self.reset()

    def read_params(self, params: Mapping[str, float]) -> None:
        """PX4's LNDMC_Z_VEL_MAX, LNDMC_XY_VEL_MAX [m/s] and LNDMC_TRIG_TIME [s] take effect."""
        self.z_vel_max, self.xy_vel_max = params["LNDMC_Z_VEL_MAX"], params["LNDMC_XY_VEL_MAX"]
        self.trig_time = params["LNDMC_TRIG_TIME"]

    def reset(self) -> None:
        """Forget the history (arming, a new run): airborne until the stages hold again."""
        self._vz = 0.0
        self._vxy = 0.0
        # per stage: [how long its condition has held, how long it has dropped out] [s]
        self._held = [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]
        self.ground_contact = False
        self.maybe_landed = False
        self.landed = False

    def update(self, height: float, vz: float, vxy: float, thrust: float, hover: float) -> bool:
        """One tick: ``height`` above the ground [m] (NaN: no ground), velocities [m/s], the
        commanded collective thrust and the hover thrust [N]. Returns :attr:`landed`."""
        a = self.dt / (VELOCITY_TAU_S + self.dt)
        if math.isfinite(vz):
            self._vz += a * (vz - self._vz)
        if math.isfinite(vxy):
            self._vxy += a * (vxy - self._vxy)
        stage = self.trig_time / 3.0
        contact = (
            math.isfinite(height)
            and height < CONTACT_HEIGHT_M
            and abs(self._vz) < self.z_vel_max
            and thrust < LOW_THRUST_SHARE * hover
        )
        self.ground_contact = self._hold(0, contact, stage)
        maybe = self.ground_contact and self._vxy < self.xy_vel_max
        self.maybe_landed = self._hold(1, maybe, stage)
        self.landed = self._hold(2, self.maybe_landed, stage)
        return self.landed

    def _hold(self, i: int, cond: bool, need: float) -> bool:
        """Stage ``i``: True once ``cond`` has held for ``need`` [s], dropouts shorter than
        DROPOUT_S bridged (a longer one restarts it)."""
        h = self._held[i]
        if cond:
            h[0] += self.dt
            h[1] = 0.0
        else:
            h[1] += self.dt
            if h[1] > DROPOUT_S:
                h[0] = 0.0
        return h[0] >= need and h[1] <= DROPOUT_S


def airborne(height: float, vz: float) -> bool:
    """True when a vehicle (armed or not) is off the ground: above AIRBORNE_HEIGHT_M, or above
    the contact height and moving vertically (a disarmed vehicle falling)."""
    if not math.isfinite(height):
        return True
    return height > AIRBORNE_HEIGHT_M or (height > CONTACT_HEIGHT_M and abs(vz) > 0.2)


def detect_landing(veh: Any) -> None:
    """Every armed logic tick of the :class:`~firmware_sim.vehicle.core.SimVehicle` ``veh``: its
    land detector (thrust, vertical velocity, time); landed in AUTO.LAND or a stick mode, it
    disarms COM_DISARM_LAND later, as PX4's commander."""
    sim = veh.sim
    x = sim.x[0]
    thrust = float(veh.last_row[LOG_SLICES["u_cmd"].start])
    if not math.isfinite(thrust):
        thrust = math.inf
    landed = veh.land_detector.update(
        float(x[10] - sim.ground_z[0]),
        float(x[11]),
        math.hypot(x[7], x[9]),
        thrust,
        veh.scenario.airframe.hover_thrust,
    )
    landing = veh.mode == MODE_LAND or veh.rtl_landing
    if not landed or not (landing or veh.mode in STICK_MODES):
        veh.landed_since_k = None
        return
    k = sim.k
    if veh.landed_since_k is None:
        veh.landed_since_k = k
        veh.say(MAV_SEVERITY_INFO, "Landing detected")
    elif (k - veh.landed_since_k) * veh.dt >= veh.params["COM_DISARM_LAND"]:
        veh.disarm_now("landed")
