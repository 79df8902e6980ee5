"""The real-time loop: a vehicle flown tick by tick, paced by absolute deadlines.

One pass: the node polls its non-blocking links, the vehicle steps one tick, the node sends the
telemetry due. Tick n is due at ``t0 + n dt / speed``: the loop sleeps until
:data:`SPIN_MARGIN_S` before it (on Linux with the thread's timer slack cut to
:data:`TIMER_SLACK_NS`, so the sleep ends within microseconds of its time), then spins to the
deadline if it is not past; when late it runs the next ticks back to back (catching up in
simulation time) and counts an overrun for every tick whose work ended after the next deadline.
Deadlines are never re-based, so it never drifts (docs/vehicle.md, "The loop").
"""

from __future__ import annotations

import ctypes
import gc
import os
import sys
import threading
import time
from typing import Any, Protocol

from firmware_sim.sim.simulation import Simulation
from firmware_sim.vehicle.config import VehicleConfig
from firmware_sim.vehicle.logs import FLUSH_PERIOD_S, VehicleLogs
from firmware_sim.vehicle.loopstats import LoopStats
from link.dialect import MAV_SEVERITY_INFO, MAV_SEVERITY_WARNING

#: the loop sleeps until this long before a deadline, then spins [s]. 0: it sleeps to the
#: deadline itself, and a tick starts as late as the sleep overshoots (tens of microseconds with
#: the slack below, against the 1 ms a tick may be late): a spin of 0.1 ms cut that lateness to
#: a few microseconds for 5-9 % of a core spent waiting (docs/vehicle.md, "The loop")
SPIN_MARGIN_S = 0.0
#: the loop thread's timer slack on Linux [ns] (the kernel's default, 50 us, lets a sleep end
#: up to that much late, which a larger spin would have to absorb)
TIMER_SLACK_NS = 1000
_PR_SET_TIMERSLACK = 29  # prctl option, linux/prctl.h
#: a STATUSTEXT loop summary this often [s of wall time]
STATUS_SUMMARY_S = 5.0


class PacedVehicle(Protocol):
    """What the loop needs of a vehicle (:class:`firmware_sim.vehicle.core.SimVehicle`)."""

    cfg: VehicleConfig
    dt: float
    sim: Simulation
    node: Any  # the MAVLink node (poll, emit, emit_paused, run_reset) or None
    stats: LoopStats
    logs: VehicleLogs
    lock: threading.Lock
    stop_event: threading.Event
    paused: bool

    def tick(self) -> None: ...
    def run_over(self) -> bool: ...
    def link_failsafes(self) -> None: ...
    def flush(self) -> None: ...
    def say(self, severity: int, text: str) -> None: ...
    def event(self, name: str, /, **fields: Any) -> None: ...


def run(veh: PacedVehicle) -> None:
    """Fly ``veh`` until its stop event is set (or ``cfg.max_sim_s``). A vehicle started paused
    first holds at t = 0 (:func:`hold_paused`); a reset run's end holds until the next reset
    (:meth:`firmware_sim.vehicle.reset.RunReset.end_run`), then the pacing restarts."""
    speed = veh.cfg.speed
    period = veh.dt / speed if speed > 0 else 0.0
    node = veh.node
    stats = veh.stats
    k_end = None if veh.cfg.max_sim_s is None else round(veh.cfg.max_sim_s / veh.dt) + veh.sim.k
    if veh.cfg.rt_priority > 0:
        set_rt_priority(veh, veh.cfg.rt_priority)
    if period:
        set_timer_slack(TIMER_SLACK_NS)
    gc.collect()
    gc.freeze()  # start-up objects leave the collector's generations: shorter GC pauses
    if veh.paused:
        hold_paused(veh)
        if veh.stop_event.is_set():
            return
    # the first tick outside the pacing: it may compile the kernels (seconds), which must
    # not count as lateness nor be caught up afterwards
    step(veh)
    stats.reset_run(veh.sim.k)
    t0 = time.perf_counter()
    n = 0
    next_summary = t0 + STATUS_SUMMARY_S
    perf = time.perf_counter
    sleep = time.sleep
    margin = SPIN_MARGIN_S
    while not veh.stop_event.is_set():
        if period:
            deadline = t0 + n * period
            now = perf()
            if deadline - now > margin:
                sleep(deadline - now - margin)
            while perf() < deadline:
                pass
            stats.add(perf() - deadline)
        step(veh)
        n += 1
        if period and perf() > t0 + n * period:
            stats.overruns += 1
        if veh.run_over():
            node.run_reset.end_run()  # a reset run's end: hold until the next reset
            t0, n = perf(), 0
        if veh.sim.k % 100 == 0:
            _periodic(veh, next_summary)
            if perf() >= next_summary:
                next_summary += STATUS_SUMMARY_S
        if k_end is not None and veh.sim.k >= k_end:
            break


def step(veh: PacedVehicle) -> None:
    """One pass, under the vehicle's lock: the node's poll, one tick, the node's telemetry."""
    node = veh.node
    with veh.lock:
        if node is not None:
            node.poll()
        veh.tick()
        if node is not None:
            node.emit()


def hold_paused(veh: PacedVehicle) -> None:
    """``--start-paused``: serve the link without stepping until MAV_CMD_MISSION_START.

    The kernels are loaded first by a throwaway two-tick simulation of the same scenario,
    so that the held vehicle's own tick 0 is still tick 0 when the flight starts (a fault
    due at t = 0 then acts at t = 0, as in batch mode).
    """
    Simulation(veh.sim.scenario, log_capacity=4, unbounded=True).advance(2)
    veh.say(MAV_SEVERITY_INFO, "Paused at t = 0: waiting for MISSION_START")
    node = veh.node
    next_flush = time.monotonic() + FLUSH_PERIOD_S
    while veh.paused and not veh.stop_event.is_set():
        with veh.lock:
            if node is not None:
                node.poll()
                node.emit_paused()
            if time.monotonic() >= next_flush:  # what arrives while held reaches the tlog
                next_flush += FLUSH_PERIOD_S
                veh.flush()
                veh.logs.check_errors()
        time.sleep(0.005)
    veh.event("start_flight", k=veh.sim.k)


def set_rt_priority(veh: PacedVehicle, prio: int) -> None:
    """Switch the calling thread to SCHED_FIFO (Linux); warn and go on if not allowed."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        veh.event("rt_priority", priority=prio)
    except (OSError, AttributeError, ValueError) as e:
        veh.say(MAV_SEVERITY_WARNING, f"SCHED_FIFO {prio} not allowed: {e}"[:50])


def set_timer_slack(slack_ns: int) -> bool:
    """Set the calling thread's timer slack [ns] (Linux ``prctl(PR_SET_TIMERSLACK)``); False
    where there is no such call (other systems) or it fails, and the loop just spins longer."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _periodic(veh: PacedVehicle, next_summary: float) -> None:
    """Every 100 ticks: the link failsafes, the loop statistics, the STATUSTEXT summary when
    due and the logs' flush when due."""
    veh.link_failsafes()
    st = veh.stats.roll(veh.sim.k, veh.dt)
    if st is not None:
        veh.event("loop_stats", **st)
    now = time.perf_counter()
    if now >= next_summary:
        s = veh.stats.last
        veh.say(
            MAV_SEVERITY_INFO,
            f"loop rtf {s['rtf']:.3f} p99 {s['lateness_p99_us']:.0f}us "
            f"ovr {s['overruns']} cpu {s['cpu_percent']:.0f}%",
        )
    if veh.cfg.log_dir is not None and now - veh.logs.last_flush >= FLUSH_PERIOD_S:
        veh.flush()
        veh.logs.check_errors()
