"""The vehicle's state machine: :class:`SimVehicle`, the batch stepper flown tick by tick with
PX4-like flight modes.

A :class:`SimVehicle` owns one :class:`~firmware_sim.sim.simulation.Simulation` (one vehicle,
unbounded run, rolling log), the flight modes and failsafes, the parameters, the loop statistics
and the logs. Its MAVLink node (:mod:`firmware_sim.vehicle.mavlink`) calls the commands here
(``arm``, ``takeoff``, ``set_mode``, ...) and reads the state to build telemetry; the real-time
loop (:mod:`firmware_sim.vehicle.loop`) calls :meth:`SimVehicle.tick`.

Frames: the paper frame (X north, Y west, Z up) throughout; MAVLink's NED/FRD only in
:mod:`link.frames`. Times: simulation time ``t = k dt`` [s], except the link timeouts
(COM_OF_LOSS_T, COM_DL_LOSS_T, QFTC_DLL_LAND_T): wall-clock seconds, whatever ``--speed``.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from firmware_sim.fcs.reference import REF_SIZE, ConstantYaw, Line, SetpointShaper, Trajectory
from firmware_sim.model.faults import FaultSegment
from firmware_sim.sim.kernel import FAIL_DIVERGED, LOG_SLICES, LOG_WIDTH
from firmware_sim.sim.simulation import Simulation
from firmware_sim.vehicle import divergence, failsafes, fault_injection, guided, manual
from firmware_sim.vehicle.battery import Battery, BatteryConfig
from firmware_sim.vehicle.config import LOGIC_EVERY_CHOICES, VehicleConfig, default_scenario
from firmware_sim.vehicle.geofence import Fence
from firmware_sim.vehicle.land_detector import LandDetector, airborne, detect_landing
from firmware_sim.vehicle.limits import (
    TAKEOFF_MAX_M,
    TAKEOFF_MIN_M,
    infeasible,
)
from firmware_sim.vehicle.logs import VehicleLogs
from firmware_sim.vehicle.loop import run as run_loop
from firmware_sim.vehicle.loopstats import LoopStats
from firmware_sim.vehicle.mission_run import Mission, MissionRunner
from firmware_sim.vehicle.modes import (
    MODE_LAND,
    MODE_LOITER,
    MODE_MISSION,
    MODE_OFFBOARD,
    MODE_ORBIT,
    MODE_POSCTL,
    MODE_RTL,
    MODE_TAKEOFF,
    STICK_MODES,
    landed_state,
)
from firmware_sim.vehicle.params import OBS_PRESET_NAMES, Params
from firmware_sim.vehicle.statelog import StateLog
from firmware_sim.vehicle.tuning import OBSERVER_SHARED, Tuning
from link.dialect import (
    FORCE_ARM_DISARM,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    MAV_SEVERITY_INFO,
    MAV_SEVERITY_NOTICE,
    MAV_SEVERITY_WARNING,
)
from link.px4_modes import custom_mode

#: rows of the rolling log between two take_log() calls (the vehicle takes it every tick)
LOG_CAPACITY = 64
#: on the ground (disarmed, or for arming checks) when within this height of it [m] and slower
#: than LANDED_VZ [m/s]; an armed vehicle's landing is the land detector's (land_detector.py)
LANDED_DZ, LANDED_VZ = 0.03, 0.15
#: the land trajectory aims this far below the ground so the vehicle settles firmly [m]
LAND_UNDERSHOOT_M = 0.2


class SimVehicle:
    """One emulated quadrotor: the simulation, flight modes, parameters, loop and logs.

    Not to be confused with the ground station's client (:class:`ground_station.client.Vehicle`),
    which commands one of these over MAVLink.

    Args:
        cfg: the configuration (see :class:`~firmware_sim.vehicle.config.VehicleConfig`).
    """

    def __init__(self, cfg: VehicleConfig, sim: Any = None) -> None:
        """``sim``: the vehicle's one-vehicle simulation, given when it flies as one vehicle of a
        shared batch (a :class:`~firmware_sim.sim.batch_member.BatchMember`, the swarm); by
        default its own :class:`Simulation` of ``cfg``'s scenario and seed."""
        self.t_start_wall = time.perf_counter()
        self.cfg = cfg
        if cfg.logic_every not in LOGIC_EVERY_CHOICES:
            raise ValueError(
                f"logic_every: got {cfg.logic_every!r}; expected one of {LOGIC_EVERY_CHOICES}"
            )
        sc = cfg.scenario or default_scenario()
        self.scenario = sc
        seed = sc.seed if cfg.seed is None else int(cfg.seed)
        self.seed = seed
        if sim is None:
            sim = Simulation(
                sc, seeds=[seed], log_every=1, log_capacity=LOG_CAPACITY, unbounded=True
            )
        self.sim = sim
        self.dt = self.sim.dt
        #: kernel ticks per logic tick (:attr:`VehicleConfig.logic_every`)
        self.logic_every = cfg.logic_every
        #: the gains and the observer design that parameters change
        self.tuning = Tuning(self.sim, sc)
        self.params = Params(self.tuning.specs())
        self.params.on_change.append(self._gain_changed)
        self.params.checks.update(self.tuning.checks())
        if "QFTC_OBS_PRESET" in self.params:
            self.params.checks["QFTC_OBS_PRESET"] = self._check_obs_preset
        self.stats = LoopStats(cfg.speed)
        self.lock = threading.Lock()
        self.events: deque[tuple[int, str]] = deque()  # STATUSTEXTs to send (severity, text)
        self.last_row = np.full(LOG_WIDTH, np.nan)
        self.last_wall_unix = time.time()
        self.scripted = cfg.scripted
        if cfg.start_paused and not cfg.scripted:
            raise ValueError("--start-paused: needs --scripted (only a scripted flight can wait)")
        #: holding at tick 0 until MAV_CMD_MISSION_START (``--start-paused``)
        self.paused = cfg.start_paused
        self.mission = Mission()
        self.mission_runner = MissionRunner(self)
        #: the geofence and the rally points (paper frame) uploaded as FENCE / RALLY missions
        self.fence = Fence()
        self.rally: list[tuple[float, float, float]] = []
        self.rally_raw: list[Any] = []
        #: what runs when the current trajectory ends (RTL's legs, an orbit's circle, ...)
        self.plan: deque[Callable[[], None]] = deque()
        #: the mode last commanded by the user (CURRENT_MODE.intended_custom_mode)
        self.intended_mode = MODE_LOITER
        #: a takeoff accepted while disarmed: its height above the ground [m], flown on arming
        self.takeoff_pending: float | None = None
        self.land_detector = LandDetector(self.dt * self.logic_every)
        self.battery = Battery(sc.truth, BatteryConfig())
        #: MANUAL_CONTROL sticks (x, y, z, r in [-1, 1], z in [0, 1]) and when they came (wall)
        self.sticks: tuple[float, float, float, float] | None = None
        self.last_sticks_wall: float | None = None
        self.rc_lost = False
        self.fence_breached = False
        self.omega_slice = LOG_SLICES["omega"]
        self.failsafe: str | None = None
        #: the tick of the first divergence failsafe (its ``failsafe`` event of kind
        #: ``divergence``; :meth:`_diverged`), None: none. It alone ends a reset run as diverged
        #: (:mod:`firmware_sim.vehicle.reset`), as spawn-mode campaigns count only that event
        self.divergence_k: int | None = None
        # reference generation
        self._traj: Trajectory | None = None
        self._traj_rows = np.zeros((0, REF_SIZE))
        self._traj_k0 = 0
        self._traj_end_k = 0
        self._hold_row = np.zeros(REF_SIZE)
        self._use_shaper = False
        self.shaper = SetpointShaper(self.dt)
        self.last_setpoint_wall: deque[float] = deque(maxlen=4)
        self.last_gcs_heartbeat_wall: float | None = None
        self._dl_lost_since: float | None = None
        self.landed_since_k: int | None = None
        self._k_mode_start = 0
        self.rtl_landing = False  # AUTO.RTL in its land phase (detected, disarmed as AUTO.LAND)
        self.ref_row = np.zeros(REF_SIZE)
        self.active_fault_ids: tuple[int, ...] = ()
        self.fault_status_changed = False
        x = self.sim.x[0]
        self.start_xy = (float(x[6]), float(x[8]))
        if self.scripted:
            self.mode = MODE_MISSION
            self.sim.armed[:] = True
            self.ref_row = sc.reference.evaluate_packed(np.array([0.0]))[0]
            self._traj = sc.reference  # evaluated in blocks by _next_ref, as batch mode does
            self._traj_end_k = 2**62
        else:
            self.mode = MODE_LOITER
            self.sim.armed[:] = False
            self.sim.ground_z[:] = 0.0
            self.sim.x[0, 10] = 0.0
            self._hold_at(self._state_pos(), float(x[4]))
        self.home_paper = (self.start_xy[0], self.start_xy[1], 0.0)
        header = {
            "dt": self.dt,
            "scenario": sc.name,
            "source": sc.source,
            "seed": seed,
            "speed": cfg.speed,
            "home": list(cfg.home),
            "controller": sc.controller.name,
        }
        #: the log files (``--log``); they belong to the process: a run reset keeps them
        self.logs = VehicleLogs(
            cfg.log_dir, header, clock=lambda: self.t, say=self.say, ulog=cfg.ulog
        )
        self.params.on_change.append(self._px4_param_changed)
        self._px4_param_changed("", 0.0)
        self.node: Any = None  # set by attach_node
        self.stop_event = threading.Event()
        self.event("start", scenario=sc.name, seed=seed, speed=cfg.speed, scripted=self.scripted)

    # ---- controller and observer parameters ----------------------------------------
    def _px4_param_changed(self, _name: str, _value: float) -> None:
        """The battery's and the land detector's parameters (BAT*, LNDMC_*) take effect."""
        self.battery.config.read_params(self.params)
        self.land_detector.read_params(self.params)

    def _gain_changed(self, name: str, value: float) -> None:
        """An accepted parameter: a plug-in's gain takes effect from the next step
        (:class:`Tuning`)."""
        self.tuning.gain_changed(name, value)

    def _check_obs_preset(self, value: float) -> str:
        """PARAM_SET QFTC_OBS_PRESET: refused while armed; otherwise load the design (cached:
        milliseconds; uncached: a solve of seconds, during which the loop stalls, disarmed) and
        swap ``sim.obs_params``. Returns a refusal reason, or "" when the new design is active."""
        tuning = self.tuning
        preset = int(value)
        if preset == tuning.obs_preset:
            return ""
        if tuning.observer_shared:
            return f"QFTC_OBS_PRESET: {OBSERVER_SHARED}"
        if self.armed:
            return "QFTC_OBS_PRESET: refused while armed (disarm first)"
        if preset < 0:
            return "QFTC_OBS_PRESET: -1 is only the scenario's own design"
        why, design = tuning.load_observer_preset(preset)
        if why:
            return why
        name, gamma = OBS_PRESET_NAMES[preset], tuning.obs_gamma
        self.params.set_internal("QFTC_OBS_GAMMA", gamma)
        self.say(MAV_SEVERITY_INFO, f"Observer design {name} (gamma {gamma:.3g})")
        self.event("observer_design", preset=name, gamma=gamma, source=design.source)
        return ""

    # ---- small helpers -----------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulation time [s] (of the state after the last step)."""
        return self.sim.k * self.dt

    @property
    def armed(self) -> bool:
        return bool(self.sim.armed[0])

    @property
    def gcs_link_lost(self) -> bool:
        """True from the GCS heartbeat-loss failsafe until a heartbeat comes again."""
        return self._dl_lost_since is not None

    @property
    def state_log(self) -> StateLog | None:
        """The current run's state log (None without ``--log``, or when it cannot be written)."""
        return self.logs.state_log

    @property
    def log_errors(self) -> dict[str, int]:
        """Log files that failed to write: name -> failures (:class:`VehicleLogs`)."""
        return self.logs.errors

    def state_pos(self) -> tuple[float, float, float]:
        """The true position (paper frame) [m]."""
        return self._state_pos()

    def _state_pos(self) -> tuple[float, float, float]:
        x = self.sim.x[0]
        return float(x[6]), float(x[8]), float(x[10])

    def event(self, name: str, /, **fields: Any) -> None:
        """Append one record to ``events.jsonl`` (flushed at once) when logging."""
        self.logs.record(name, fields)

    def say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (and log it)."""
        self.events.append((severity, text))
        self.event("statustext", severity=severity, text=text)

    def on_ground(self) -> bool:
        """Resting on the ground: within LANDED_DZ of it and slower than LANDED_VZ."""
        gz = self.sim.ground_z[0]
        x = self.sim.x[0]
        if not math.isfinite(gz):
            return False
        return bool(x[10] - gz < LANDED_DZ and abs(x[11]) < LANDED_VZ)

    def landed(self) -> bool:
        """Landed: disarmed and on the ground, or armed and the land detector says so (also a
        vehicle armed on the ground that has not taken off)."""
        if self.armed:
            return self.land_detector.landed or (
                self.on_ground()
                and self.sim.k >= self._traj_end_k
                and self.mode != MODE_LAND
                and not self.rtl_landing
                and self.ref_row[2] <= self.sim.ground_z[0] + LANDED_DZ
            )
        return self.on_ground()

    def landed_state(self) -> int:
        """MAV_LANDED_STATE now (EXTENDED_SYS_STATE): a disarmed vehicle still falling is in
        the air."""
        climbing = self.sim.k < self._traj_end_k
        x = self.sim.x[0]
        if self.armed:
            ground = self.landed()
        else:
            ground = not airborne(float(x[10] - self.sim.ground_z[0]), float(x[11]))
        mode = MODE_LAND if self.rtl_landing else self.mode  # a return's land phase: LANDING
        return landed_state(mode, self.armed, climbing, ground)

    @property
    def traj_end_k(self) -> int:
        """The tick at which the current trajectory ends (then the plan's next step runs)."""
        return self._traj_end_k

    @property
    def mission_current(self) -> int:
        return self.mission_runner.current

    @property
    def mission_started(self) -> bool:
        return self.mission_runner.started

    @property
    def mission_done(self) -> bool:
        return self.mission_runner.done

    # ---- references --------------------------------------------------------------------------
    def _hold_at(self, pos: tuple[float, float, float], yaw: float) -> None:
        r = np.zeros(REF_SIZE)
        r[0:3] = pos
        r[15] = yaw
        self._hold_row = r
        self._traj = None
        self._use_shaper = False

    def _hold_here(self) -> None:
        """Hold at the current reference position and yaw (or the state's when disarmed)."""
        if self.armed:
            self._hold_at(tuple(self.ref_row[0:3]), float(self.ref_row[15]))
        else:
            self._hold_at(self._state_pos(), float(self.sim.x[0, 4]))

    def _fly(self, traj: Trajectory, t_end: float) -> None:
        self._traj = traj
        self._traj_k0 = self.sim.k
        self._traj_rows = np.zeros((0, REF_SIZE))
        self._traj_end_k = math.ceil(t_end / self.dt - 1e-9) if math.isfinite(t_end) else 2**62
        self._use_shaper = False

    def fly(self, traj: Trajectory, t_end: float) -> None:
        """Follow ``traj`` (evaluated at simulation time) until ``t_end`` [s] (inf: forever)."""
        self._fly(traj, t_end)

    @property
    def shaper_active(self) -> bool:
        """True while the reference comes from the setpoint shaper (offboard, sticks)."""
        return self._use_shaper

    def use_shaper(self, yaw: float | None = None) -> None:
        """Follow the setpoint shaper from the reference where it is (sticks, offboard)."""
        p = self.ref_row[0:3] if self.armed else np.array(self._state_pos())
        y = float(self.ref_row[15] if self.armed else self.sim.x[0, 4]) if yaw is None else yaw
        self.shaper.reset(p, y)
        self._traj = None
        self._use_shaper = True

    def _next_ref(self, k: int) -> np.ndarray:
        """Tick ``k``'s reference row (in scripted mode the scenario's own trajectory)."""
        if self._traj is not None:
            i = k - self._traj_k0
            if not 0 <= i < self._traj_rows.shape[0]:
                self._traj_k0 = k
                ts = (k + np.arange(250)) * self.dt
                self._traj_rows = self._traj.evaluate_packed(ts)
                i = 0
            row = self._traj_rows[i]
        elif self._use_shaper:
            row = self.shaper.step()
        else:
            row = self._hold_row
        return row

    # ---- mode changes (called with the lock held, between ticks) -----------------------------
    def set_mode(self, mode: str, reason: str = "") -> tuple[int, str]:
        """Switch flight mode; returns (MAV_RESULT, text)."""
        if not reason:
            self.intended_mode = mode
        if mode == self.mode and mode not in (MODE_TAKEOFF, MODE_LAND, MODE_RTL):
            return MAV_RESULT_ACCEPTED, ""
        if mode == MODE_ORBIT:
            return MAV_RESULT_DENIED, "Orbit: use MAV_CMD_DO_ORBIT"
        if (mode in STICK_MODES and mode != MODE_POSCTL) or (
            mode == MODE_POSCTL and self.sticks is not None
        ):
            why = manual.enter(self, mode)
            if why:
                return MAV_RESULT_DENIED, why
            self._switch(mode, reason)
            return MAV_RESULT_ACCEPTED, ""
        self.plan.clear()
        if mode == MODE_OFFBOARD:
            now = time.perf_counter()
            sp = self.last_setpoint_wall
            ok = len(sp) >= 1 and now - sp[-1] < 0.5  # the stream's latest within 0.5 s
            if not ok:
                return MAV_RESULT_DENIED, "Offboard denied: no setpoint stream (>= 2 Hz)"
            p = self.ref_row[0:3] if self.armed else np.array(self._state_pos())
            yaw = float(self.ref_row[15] if self.armed else self.sim.x[0, 4])
            self.shaper.reset(p, yaw)
            self._apply_setpoint()
            self._traj = None
            self._use_shaper = True
        elif mode == MODE_TAKEOFF:
            return self.takeoff(None)
        elif mode == MODE_LAND:
            return self.land()
        elif mode == MODE_MISSION:
            if (self.armed and not self.landed()) or (self.armed and self.mission_first_takeoff()):
                why = self.mission_runner.start()
                if why:
                    return MAV_RESULT_DENIED, f"Mission denied: {why}"[:200]
            elif not self.mission.items:
                return MAV_RESULT_DENIED, "Mission denied: no mission"
        elif mode == MODE_RTL:
            return self.rtl(reason)
        elif mode in (MODE_LOITER, MODE_POSCTL):
            if mode != self.mode and not (self._use_shaper and self.mode == MODE_OFFBOARD):
                self._hold_here()
            elif self._use_shaper:
                self.shaper.set_target()  # brake and hold where it stops
        else:
            return MAV_RESULT_UNSUPPORTED, f"mode {mode} not supported"
        self._switch(mode, reason)
        return MAV_RESULT_ACCEPTED, ""

    def _switch(self, mode: str, reason: str = "") -> None:
        if mode != MODE_TAKEOFF:
            self.takeoff_pending = None
        if mode != self.mode:
            self.say(MAV_SEVERITY_INFO, f"Mode {mode}" + (f" ({reason})" if reason else ""))
        self.event("mode", mode=mode, reason=reason)
        self.scripted = False
        self.mode = mode
        self.rtl_landing = False
        self._k_mode_start = self.sim.k

    def arm(self, arm: bool, force: bool = False) -> tuple[int, str]:
        """Arm or disarm (disarming in the air needs ``force``)."""
        if arm == self.armed:
            return MAV_RESULT_ACCEPTED, ""
        if arm:
            if not np.isfinite(self.sim.x).all():
                return MAV_RESULT_DENIED, "Arming denied: invalid state"
            self.sim.ctrl_s[0] = 0.0
            self.sim.u_prev[0] = 0.0
            self.sim.u_prev[0, 0] = self.scenario.airframe.hover_thrust
            if self.mode not in (MODE_OFFBOARD,):
                self._hold_at(self._state_pos(), float(self.sim.x[0, 4]))
                if self.mode not in (MODE_LOITER, MODE_POSCTL, MODE_TAKEOFF, MODE_MISSION):
                    self._switch(MODE_LOITER)
            self.ref_row = self._hold_row.copy()
            self.sim.armed[0] = True
            self.landed_since_k = None
            self.land_detector.reset()
            self.failsafe = None
            self.say(MAV_SEVERITY_INFO, "Armed")
            pending = self.takeoff_pending
            if pending is not None:  # a takeoff accepted while disarmed (QGC arms after it)
                self.takeoff_pending = None
                self.mode = MODE_TAKEOFF
                self._start_takeoff(pending)
            elif self.mode == MODE_MISSION and self.mission.items:
                self.mission_runner.start()
        else:
            if not force and not self.landed():
                return MAV_RESULT_DENIED, f"Disarm denied: in air (force with {FORCE_ARM_DISARM})"
            self.disarm_now("commanded")
        return MAV_RESULT_ACCEPTED, ""

    def disarm_now(self, why: str) -> None:
        """Motors off now (a command, or the land detector's auto-disarm), holding here."""
        self.plan.clear()
        self.sim.armed[0] = False
        if not math.isfinite(self.sim.ground_z[0]):
            self.sim.ground_z[0] = 0.0
        self.say(MAV_SEVERITY_INFO, f"Disarmed ({why})")
        if self.mode not in {MODE_LOITER, MODE_POSCTL, MODE_OFFBOARD} | STICK_MODES:
            self._switch(MODE_LOITER, why)
        if not self._use_shaper:
            self._hold_at(self._state_pos(), float(self.sim.x[0, 4]))

    def takeoff(self, alt_m: float | None) -> tuple[int, str]:
        """Rise to ``alt_m`` above the ground (None: MIS_TAKEOFF_ALT) along a smooth line, then
        hold (AUTO.LOITER). As PX4: a height below the minimum (TAKEOFF_MIN_M above the ground,
        e.g. an AMSL altitude below home) takes off to MIS_TAKEOFF_ALT with a warning, and a
        takeoff while disarmed switches to AUTO.TAKEOFF and climbs once armed (QGroundControl
        arms after the takeoff's ACK)."""
        h_default = self.params["MIS_TAKEOFF_ALT"]
        h = h_default if alt_m is None or not math.isfinite(alt_m) else float(alt_m)
        if h < TAKEOFF_MIN_M:
            self.say(MAV_SEVERITY_WARNING, f"Using minimum takeoff altitude: {h_default:.2f} m")
            h = h_default
        if not TAKEOFF_MIN_M <= h <= TAKEOFF_MAX_M:
            return (
                MAV_RESULT_DENIED,
                f"Takeoff denied: altitude {h:g} m outside [{TAKEOFF_MIN_M:g}, {TAKEOFF_MAX_M:g}]",
            )
        self.plan.clear()
        if not self.armed:
            if not self.on_ground():
                return MAV_RESULT_DENIED, "Takeoff denied: not on the ground"
            self._switch(MODE_TAKEOFF)
            self.takeoff_pending = h
            return MAV_RESULT_ACCEPTED, ""
        why = self._start_takeoff(h)
        if why == "at takeoff altitude":
            self._switch(MODE_LOITER, why)
        elif why:
            return MAV_RESULT_DENIED, f"Takeoff denied: {why}"
        else:
            self._switch(MODE_TAKEOFF)
        return MAV_RESULT_ACCEPTED, ""

    def _start_takeoff(self, h: float) -> str:
        """Climb to ``h`` above the ground: "" or why not ("at takeoff altitude": already)."""
        gz = self.sim.ground_z[0]
        return self.climb_to((0.0 if not math.isfinite(gz) else gz) + h)

    def climb_to(self, z: float) -> str:
        """Rise (or sink) from the reference to height ``z`` [m, paper frame] along a smooth
        line at MPC_TKO_SPEED peak: "" or why not ("at takeoff altitude" when already there)."""
        p = tuple(self.ref_row[0:3])
        target = (p[0], p[1], z)
        D = abs(target[2] - p[2])
        if D < 0.02:
            return "at takeoff altitude"
        T = max(1.0, 2.461 * D / self.params["MPC_TKO_SPEED"])
        yaw = ConstantYaw(float(self.ref_row[15]))
        why = self.infeasible(Trajectory(Line(p, target, T, 0.0), yaw), T)
        if why:
            return why
        t0 = self.t
        self._fly(Trajectory(Line(p, target, T, t0), yaw), t0 + T)
        return ""

    def land(self, keep_mode: bool = False) -> tuple[int, str]:
        """Descend to the ground below along a smooth line; disarm COM_DISARM_LAND after
        touchdown, in AUTO.LAND (``keep_mode``: a return's land phase stays AUTO.RTL, as PX4)."""
        if not self.armed:
            return MAV_RESULT_DENIED, "Land denied: disarmed"
        self.plan.clear()
        p = tuple(self.ref_row[0:3])
        gz = self.sim.ground_z[0]
        gz = 0.0 if not math.isfinite(gz) else gz
        self.sim.ground_z[0] = gz
        target = (p[0], p[1], gz - LAND_UNDERSHOOT_M)
        D = max(p[2] - target[2], 0.05)
        T = max(1.0, 2.461 * D / self.params["MPC_LAND_SPEED"])
        t0 = self.t
        self._fly(Trajectory(Line(p, target, T, t0), ConstantYaw(float(self.ref_row[15]))), t0 + T)
        self.landed_since_k = None
        self.rtl_landing = keep_mode and self.mode == MODE_RTL
        if not self.rtl_landing:
            self._switch(MODE_LAND)
        return MAV_RESULT_ACCEPTED, ""

    # ---- missions and return ------------------------------------------------------------
    def mission_first_takeoff(self) -> bool:
        """The mission's first position item is a takeoff (it may start on the ground)."""
        from_seq = self.mission_runner.current
        items = self.mission.items[from_seq:]
        return bool(items) and items[0].command == 22  # MAV_CMD_NAV_TAKEOFF

    def cruise(self) -> float:
        """The horizontal speed of missions, returns and go-tos [m/s]: DO_CHANGE_SPEED's, else
        MPC_XY_CRUISE."""
        v = self.mission_runner.speed
        return self.params["MPC_XY_CRUISE"] if v is None else v

    def item_reached(self, seq: int) -> None:
        """Mission item ``seq`` reached: MISSION_ITEM_REACHED on every link."""
        if self.node is not None:
            self.node.mission_item_reached(seq)

    def mission_finished(self) -> None:
        """The mission's last item is done: hold where it ended (AUTO.LOITER), as PX4."""
        if self.mode == MODE_MISSION:
            self._hold_at(tuple(self.ref_row[0:3]), float(self.ref_row[15]))
            self._switch(MODE_LOITER, "mission done")

    def rtl(self, reason: str = "") -> tuple[int, str]:
        """AUTO.RTL (:func:`firmware_sim.vehicle.guided.rtl_plan`); denied on the ground."""
        if not self.armed or self.landed():
            return MAV_RESULT_DENIED, "RTL denied: not flying"
        self.plan.clear()
        res, why = guided.rtl_plan(self)
        if res == MAV_RESULT_ACCEPTED:
            self._switch(MODE_RTL, reason)
        return res, why

    # ---- input limits -------------------------------------------------------------
    def infeasible(self, traj: Trajectory, t_end: float) -> str:
        """Why the airframe cannot fly ``traj`` over [0, t_end] [s] ("" if it can), with the
        tilt limit QFTC_MAX_TILT (:func:`firmware_sim.vehicle.limits.infeasible`)."""
        return infeasible(traj, t_end, self.scenario.airframe, self.params["QFTC_MAX_TILT"])

    # ---- offboard ----------------------------------------------------------------------------
    def offboard_setpoint(
        self,
        position: Any,
        velocity: Any,
        acceleration: Any,
        yaw: float | None,
        yaw_rate: float | None,
    ) -> None:
        """A setpoint (paper frame; None / NaN = not controlled) from SET_POSITION_TARGET."""
        self.last_setpoint_wall.append(time.perf_counter())
        self._setpoint = (position, velocity, acceleration, yaw, yaw_rate)
        if self.mode == MODE_OFFBOARD:
            self._apply_setpoint()

    def _apply_setpoint(self) -> None:
        sp = getattr(self, "_setpoint", None)
        if sp is None:
            return
        pos, vel, acc, yaw, yaw_rate = sp
        gz = self.sim.ground_z[0]
        if pos is not None and math.isfinite(gz) and np.isfinite(pos[2]):
            pos = np.array(pos, dtype=float)
            pos[2] = max(pos[2], gz - LAND_UNDERSHOOT_M)
        self.shaper.set_target(
            position=pos, velocity=vel, acceleration=acc, yaw=yaw, yaw_rate=yaw_rate
        )

    # ---- faults (firmware_sim.vehicle.fault_injection) ------------------------------------
    def inject_fault(self, seg: FaultSegment) -> int:
        """Inject a validated segment (:func:`fault_injection.inject`)."""
        return fault_injection.inject(self, seg)

    def clear_faults(self, channel: str | None) -> int:
        """End the channel's (None: every) active segments (:func:`fault_injection.clear`)."""
        return fault_injection.clear(self, channel)

    # ---- the tick ----------------------------------------------------------------------------
    def tick(self) -> None:
        """One logic tick: ``logic_every`` 1 ms kernel ticks (one by default), then the log and
        the mode logic (commands were applied before)."""
        n = self.logic_every
        rows = self.reference_rows(n)
        self.sim.advance(n, rows)
        self.after_step(self.sim.take_log()[0])

    def reference_rows(self, n: int) -> np.ndarray:
        """The next ``n`` ticks' reference rows (n, REF_SIZE), after the pending gain changes;
        a non-finite row is never fed to the controller (:func:`divergence.nonfinite_reference`)."""
        self.tuning.apply_pending()
        k = self.sim.k
        rows = None
        if self._traj is not None:  # a slice of the evaluated block, when it holds all n
            i = k - self._traj_k0
            if 0 <= i and i + n <= self._traj_rows.shape[0]:
                rows = self._traj_rows[i : i + n]
        elif not self._use_shaper:
            rows = np.repeat(self._hold_row[None, :], n, axis=0)
        if rows is not None and np.isfinite(rows).all():
            self.ref_row = rows[-1]
            return rows
        rows = np.empty((n, REF_SIZE))
        for j in range(n):
            row = self._next_ref(k + j)
            if not np.isfinite(row).all():
                row = divergence.nonfinite_reference(self, row)
            rows[j] = row
        self.ref_row = rows[-1]
        return rows

    def after_step(self, log_rows: np.ndarray) -> None:
        """After the kernel stepped this logic tick's ticks: their log rows (shape (n,
        LOG_WIDTH), one per tick) go to the state log, then the mode logic runs."""
        sim, wall, k_first = self.sim, time.time(), self.sim.k - log_rows.shape[0]
        self.last_wall_unix = wall
        if sim.div_k[0] >= 0:  # stopped in these ticks: none after the tick it stopped at
            log_rows = log_rows[: max(sim.div_k[0] - k_first, 1)]
        if log_rows.shape[0] == 0:  # nothing stepped (never in the loops)
            return self._mode_logic()
        self.last_row = log_rows[-1]
        if self.scripted:
            self.ref_row = self.last_row[LOG_SLICES["ref"]]
        state_log = self.logs.state_log
        if state_log is not None:  # the k column: the tick's end
            armed, mode = float(sim.armed[0]), custom_mode(self.mode)
            for j in range(log_rows.shape[0]):
                extra = (k_first + 1 + j, wall, armed, mode)
                state_log.append(np.concatenate([log_rows[j], extra]))
        self._mode_logic()

    def _mode_logic(self) -> None:
        sim, k = self.sim, self.sim.k
        if sim.div_k[0] >= 0 or not np.isfinite(sim.x[0]).all():
            # the kernel stopped it: a non-finite command or estimate is named as such
            stopped = sim.div_k[0] >= 0 and sim.fail[0] != FAIL_DIVERGED
            divergence.diverged(self, sim.stopped_because(0) if stopped else None)
            return
        what = divergence.nonfinite_loop(self)
        if what:
            divergence.diverged(self, what)
            return
        if self.armed:
            detect_landing(self)
        if k >= self._traj_end_k and self.plan:
            self.plan.popleft()()  # the next step of a return, an orbit, a mission item
        elif self.mode == MODE_TAKEOFF and k >= self._traj_end_k and self.armed:
            self._hold_at(tuple(self.ref_row[0:3]), float(self.ref_row[15]))
            self._switch(MODE_LOITER, "takeoff done")
        elif self.mode == MODE_MISSION and not self.scripted and self.armed:
            self.mission_runner.tick()
        elif self.mode == MODE_RTL and k >= self._traj_end_k and self.armed:
            if not self.rtl_landing and self.params["RTL_LAND_DELAY"] >= 0:  # -1: it holds
                self.land(keep_mode=True)
        if k % 10 == 0:  # logic ticks all (LOGIC_EVERY_CHOICES); a longer one drains its own
            failsafes.battery(self, max(self.logic_every, 10) * self.dt)
        if k % 100 == 0:
            failsafes.geofence(self)
        if k % 10 == 0:
            fault_injection.announce_changes(self, k)

    # ---- link failsafes (wall time) ----------------------------------------------------------
    def gcs_heartbeat(self) -> None:
        now = time.perf_counter()
        if self._dl_lost_since is not None:
            self.say(MAV_SEVERITY_NOTICE, "GCS link regained")
            self._dl_lost_since = None
        self.last_gcs_heartbeat_wall = now

    def link_failsafes(self) -> None:
        """Offboard stream, GCS heartbeat and RC (MANUAL_CONTROL) loss, checked a few times a
        second (:mod:`firmware_sim.vehicle.failsafes`)."""
        failsafes.links(self)

    def start_loss_timer(self) -> None:
        """The GCS-link-loss failsafe fired now (it clears when a heartbeat comes again)."""
        self._dl_lost_since = time.perf_counter()

    @property
    def dl_lost_since(self) -> float | None:
        return self._dl_lost_since

    # ---- the loop ----------------------------------------------------------------------------
    def attach_node(self, node: Any) -> None:
        self.node = node

    #: the tick at which a run started by a run reset ends (:mod:`firmware_sim.vehicle.reset`);
    #: None: no end
    run_end_k: int | None = None

    def run_over(self) -> bool:
        """True when a reset run (:mod:`firmware_sim.vehicle.reset`) is over: its end tick, or the
        divergence failsafe (:attr:`divergence_k`; not the non-finite-reference failsafe, which
        holds position and flies on, as a spawn-mode run does)."""
        end = self.run_end_k
        return end is not None and (self.sim.k >= end or self.divergence_k is not None)

    def run(self) -> None:
        """Run until :attr:`stop_event` is set (or ``max_sim_s``), paced by absolute deadlines
        (:func:`firmware_sim.vehicle.loop.run`)."""
        run_loop(self)

    def flush(self) -> None:
        """Write the state log's buffered rows and hand the tlog's to the writer thread; a
        failing write is reported, never raised (:meth:`VehicleLogs.flush`)."""
        self.logs.flush(self.node)

    def close(self) -> None:
        """Flush and close logs and sockets (idempotent)."""
        summary = self.stats.summary(self.sim.k, self.dt)
        # the final state, to check the state log's last row against: k (ticks stepped: the
        # last row's k), the last logged row's x (the state at the start of the last tick: its
        # t column is (k - 1) dt) and x (the state after it, which no row holds)
        self.event(
            "stop",
            t_sim=self.t,
            k=self.sim.k,
            last_row_x=[float(v) for v in self.last_row[LOG_SLICES["x"]]],
            x=[float(v) for v in self.sim.x[0]],
            armed=self.armed,
            mode=self.mode,
            log_errors=dict(self.logs.errors),
            **summary,
        )
        self.logs.close_writer()
        if self.node is not None:
            try:
                self.node.close()  # closes every link even when its tlog write fails
            except OSError as e:
                self.logs.error("vehicle.tlog", e)
            self.node = None
        self.logs.close()
