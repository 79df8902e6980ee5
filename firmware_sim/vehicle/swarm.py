"""The swarm: N real-time vehicles in one process, stepped together by the batch kernel.

Each vehicle is a whole :class:`~firmware_sim.vehicle.core.SimVehicle` (modes, failsafes,
parameters, logs) with its own MAVLink node on PX4 multi-instance SITL's ports, flying one row
of a shared :class:`~firmware_sim.sim.simulation.Simulation`: vehicles of one scenario share a
batch (one kernel call steps them all, over both cores from :data:`PARALLEL_MIN_N` vehicles).
The kernel runs every 1 ms tick; the vehicles' logic and telemetry run every ``logic_every``
ticks, between kernel calls of that many ticks, paced by absolute deadlines as the single
vehicle's loop (:mod:`firmware_sim.vehicle.loop`). docs/swarm.md.
"""

from __future__ import annotations

import gc
import json
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware_sim.config.scenario import Scenario
from firmware_sim.fcs.reference import REF_SIZE
from firmware_sim.sim.batch_member import BatchMember
from firmware_sim.sim.simulation import Simulation
from firmware_sim.vehicle.config import DEFAULT_HOME, VehicleConfig
from firmware_sim.vehicle.core import SimVehicle
from firmware_sim.vehicle.logs import FLUSH_PERIOD_S
from firmware_sim.vehicle.loop import STATUS_SUMMARY_S, TIMER_SLACK_NS, set_timer_slack
from firmware_sim.vehicle.loopstats import LoopStats
from firmware_sim.vehicle.mavlink.node import MavNode
from firmware_sim.vehicle.params import STREAMS
from link.dialect import MAV_SEVERITY_INFO
from link.px4_ports import GCS_PORT, MAX_INSTANCE, instance_ports

#: a batch of at least this many vehicles runs the multi-core kernel
PARALLEL_MIN_N = 8
#: the default logic period of a swarm's vehicles [kernel ticks]: 50 Hz logic over a 1 kHz
#: kernel (PX4 too runs its commander, navigator and land detector far slower than its rate
#: controllers), and every default stream rate (at most 50 Hz) is kept
SWARM_LOGIC_EVERY = 20
#: ``--low-rate``: the streams faster than this are sent at this rate [Hz]
LOW_RATE_HZ = 5.0


@dataclass(frozen=True)
class SwarmMember:
    """What vehicle ``instance`` flies: its scenario (shared, validated) and seed."""

    instance: int
    scenario: Scenario
    seed: int


@dataclass(frozen=True)
class SwarmConfig:
    """Everything ``quadftc swarm`` takes (:mod:`firmware_sim.vehicle.swarm_app` parses it)."""

    members: tuple[SwarmMember, ...]
    speed: float = 1.0
    #: every vehicle's GCS link sends here (one ground station sees the whole swarm)
    gcs_udp: tuple[str, int] = ("127.0.0.1", GCS_PORT)
    bind_host: str = "127.0.0.1"
    api: bool = True
    #: vehicle j (0-based in the swarm) sends its API link to this port + j (None: PX4's
    #: layout, 14540 + instance, 14549 from instance 10)
    api_udp_base: tuple[str, int] | None = None
    #: one folder per vehicle below it, ``vehicle-<sysid>``
    log_dir: Path | None = None
    scripted: bool = False
    max_sim_s: float | None = None
    logic_every: int = SWARM_LOGIC_EVERY
    #: cap the high-rate streams at LOW_RATE_HZ
    low_rate: bool = False
    home: tuple[float, float, float] = DEFAULT_HOME
    #: Zenoh endpoints every vehicle's own session connects to (a router, ``quadftc router``),
    #: its mode ("client" towards a router, or "peer") and a json5 config loaded first
    zenoh_connect: tuple[str, ...] = ()
    zenoh_mode: str = "client"
    zenoh_config: str | None = None
    #: append the loop's figures here as JSON lines: one a second (``"window"``) and the whole
    #: run's at the end (``"summary"``), each with the resident memory [MB]
    stats_path: Path | None = None

    def __post_init__(self) -> None:
        if not self.members:
            raise ValueError("--count: expected at least 1 vehicle")
        last = max(m.instance for m in self.members)
        if self.api_udp_base is not None and self.api_udp_base[1] + len(self.members) > 65536:
            raise ValueError(
                f"--api-udp-base {self.api_udp_base[1]}: the ports up to "
                f"{self.api_udp_base[1] + len(self.members) - 1} pass 65535"
            )
        check_instances(min(m.instance for m in self.members), len(self.members), last)

    def vehicle_config(self, j: int) -> VehicleConfig:
        """The :class:`VehicleConfig` of member ``j``: its instance's ports, its scenario and
        seed, the swarm's speed, logic period and log folder."""
        member = self.members[j]
        ports = instance_ports(member.instance)
        host = self.bind_host
        api_remote = ("127.0.0.1", ports.api_remote)
        if self.api_udp_base is not None:
            api_remote = (self.api_udp_base[0], self.api_udp_base[1] + j)
        log = None if self.log_dir is None else self.log_dir / f"vehicle-{ports.sysid}"
        return VehicleConfig(
            scenario=member.scenario,
            seed=member.seed,
            speed=self.speed,
            sysid=ports.sysid,
            gcs_udp=self.gcs_udp,
            api_udp=api_remote if self.api else None,
            bind_gcs=(host, ports.gcs_bind),
            bind_api=(host, ports.api_bind) if self.api else None,
            log_dir=log,
            home=self.home,
            scripted=self.scripted,
            max_sim_s=self.max_sim_s,
            logic_every=self.logic_every,
            zenoh_connect=self.zenoh_connect,
            zenoh_mode=self.zenoh_mode,
            zenoh_config=self.zenoh_config,
        )


@dataclass
class _Group:
    """The vehicles of one scenario: their batch, and the reference rows they hand it."""

    batch: Simulation
    vehicles: list[SimVehicle]
    refs: np.ndarray


class Swarm:
    """N vehicles in one process. Build it, :meth:`open` the links, :meth:`run`, :meth:`close`.

    Raises (at construction): ValueError for a bad configuration, OSError for a log folder
    that cannot be written.
    """

    def __init__(self, cfg: SwarmConfig) -> None:
        self.cfg = cfg
        self.n = cfg.logic_every
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        self.stats = LoopStats(cfg.speed)
        by_scenario: dict[int, list[int]] = {}
        for j, m in enumerate(cfg.members):
            by_scenario.setdefault(id(m.scenario), []).append(j)
        self.groups: list[_Group] = []
        #: in the members' order (vehicle j of the swarm), whatever batch each flies in
        self.vehicles: list[SimVehicle] = [None] * len(cfg.members)  # type: ignore[list-item]
        for members in by_scenario.values():
            sc = cfg.members[members[0]].scenario
            batch = Simulation(
                sc,
                seeds=[cfg.members[j].seed for j in members],
                log_every=1,
                log_capacity=self.n,
                unbounded=True,
                parallel=len(members) >= PARALLEL_MIN_N,
            )
            group = _Group(batch, [], np.zeros((len(members), self.n, REF_SIZE)))
            for row, j in enumerate(members):
                veh = SimVehicle(cfg.vehicle_config(j), sim=BatchMember(batch, row))
                # one loop serves them all: one lock, one stop, one set of loop figures
                veh.lock, veh.stop_event, veh.stats = self.lock, self.stop_event, self.stats
                group.vehicles.append(veh)
                self.vehicles[j] = veh
            self.groups.append(group)
        self.k_end = None if cfg.max_sim_s is None else round(cfg.max_sim_s / self.dt)
        self._stats_failed = False
        self._closed = False
        self._paced = (0.0, 0.0)  # run's pacing origin [s, perf_counter] and logic period [s]
        #: wall time spent in the kernel calls [s]
        self.kernel_s = 0.0
        self._steps = 0  # logic ticks run by the paced loop, but the last one

    @property
    def dt(self) -> float:
        return self.groups[0].batch.dt

    @property
    def k(self) -> int:
        return self.groups[0].batch.k

    # ---- links -------------------------------------------------------------------------------
    def open(self) -> list[str]:
        """Bind every vehicle's links (before any vehicle flies); returns one line per vehicle
        describing its ports. Raises OSError naming the vehicle and port that cannot be bound
        (the links opened before it are closed again)."""
        lines = []
        for veh in self.vehicles:
            try:
                node = MavNode(veh)
            except (OSError, ValueError) as e:
                self.close_links()
                who = f"vehicle {veh.cfg.sysid} (instance {veh.cfg.sysid - 1})"
                if "Zenoh" in str(e):
                    raise OSError(f"{who}: cannot open Zenoh: {e}") from e
                raise OSError(
                    f"{who}: {getattr(e, 'strerror', None) or e}; another vehicle or swarm may "
                    "hold its ports (--first-instance moves the range)"
                ) from e
            veh.attach_node(node)
            # vehicle j's streams run j logic ticks ahead: a 5 Hz stream of 100 vehicles is
            # then sent by 10 of them at each 50 Hz logic tick rather than by all 100 at one
            node.streams.phase = len(lines) * self.n
            if self.cfg.low_rate:
                self._lower_rates(veh)
            links = ", ".join(
                f"{lk.name} {lk.describe[0]} -> {lk.describe[1]}" for lk in node.links
            )
            lines.append(f"vehicle {veh.cfg.sysid}: {links}")
        return lines

    @staticmethod
    def _lower_rates(veh: SimVehicle) -> None:
        """``--low-rate``: every stream above LOW_RATE_HZ at LOW_RATE_HZ (its QFTC_SR_*
        parameter, so a ground station can raise one again)."""
        for _name, (_mid, _hz, pname) in STREAMS.items():
            if veh.params[pname] > LOW_RATE_HZ:
                veh.params.set(pname, LOW_RATE_HZ)

    def close_links(self) -> None:
        for veh in self.vehicles:
            if veh.node is not None:
                veh.node.close()
                veh.node = None

    # ---- stepping ----------------------------------------------------------------------------
    def step(self) -> None:
        """One logic tick of every vehicle: each node's poll and reference rows, one kernel call
        per batch for ``logic_every`` ticks, then each vehicle's log and mode logic and its
        node's telemetry."""
        n = self.n
        with self.lock:
            for g in self.groups:
                for j, veh in enumerate(g.vehicles):
                    if veh.node is not None:
                        veh.node.poll()
                    g.refs[j] = veh.reference_rows(n)
                t_kernel = time.perf_counter()
                g.batch.advance(n, g.refs)
                self.kernel_s += time.perf_counter() - t_kernel
            for g in self.groups:
                logs = g.batch.take_log()
                for j, veh in enumerate(g.vehicles):
                    veh.after_step(logs[j])
                    if veh.node is not None:
                        veh.node.emit()

    def run(self) -> None:
        """Fly until :attr:`stop_event` is set (or ``max_sim_s``): logic tick m is due at
        ``t0 + m logic_every dt / speed``; late ticks run back to back, each one whose work ends
        after the next deadline counts an overrun (as :func:`firmware_sim.vehicle.loop.run`)."""
        speed = self.cfg.speed
        period = self.n * self.dt / speed if speed > 0 else 0.0
        if period:
            set_timer_slack(TIMER_SLACK_NS)
        gc.collect()
        gc.freeze()
        self.step()  # outside the pacing: it may load or compile the kernels
        self.stats.reset_run(self.k)
        self.kernel_s = 0.0
        perf, sleep = time.perf_counter, time.sleep
        t0, m = perf(), 0
        # logic tick m (kernel ticks k0 + m n .. k0 + (m + 1) n - 1) is due at t0 + m period
        self._record(
            "start", {"t0_unix": time.time() - (perf() - t0), "k0": self.k, "period_s": period}
        )
        next_summary = t0 + STATUS_SUMMARY_S
        next_flush = t0 + FLUSH_PERIOD_S
        self._paced = (t0, period)
        while not self.stop_event.is_set():
            self._steps = m
            if period:
                deadline = t0 + m * period
                now = perf()
                if deadline > now:
                    sleep(deadline - now)
                while perf() < deadline:
                    pass
                self.stats.add(perf() - deadline)
            self.step()
            m += 1
            if period and perf() > t0 + m * period:
                self.stats.overruns += 1
            if self.k % 100 == 0:
                now = perf()
                self._periodic(now >= next_summary, now >= next_flush)
                if now >= next_summary:
                    next_summary += STATUS_SUMMARY_S
                if now >= next_flush:
                    next_flush += FLUSH_PERIOD_S
            if self.k_end is not None and self.k >= self.k_end:
                break

    def _periodic(self, summary_due: bool, flush_due: bool) -> None:
        """Every 100 ticks: each vehicle's link failsafes; the loop figures; when due, the
        STATUSTEXT summary on every vehicle and the logs' flush."""
        with self.lock:
            for veh in self.vehicles:
                veh.link_failsafes()
            st = self.stats.roll(self.k, self.dt)
            summary = ""
            if summary_due:
                s = self.stats.last
                summary = (
                    f"swarm rtf {s['rtf']:.3f} p99 {s['lateness_p99_us']:.0f}us "
                    f"ovr {s['overruns']} cpu {s['cpu_percent']:.0f}%"
                )
            if st is not None:
                self._record("window", st)
            for veh in self.vehicles:
                if st is not None:
                    veh.event("loop_stats", **st)
                if summary:
                    veh.say(MAV_SEVERITY_INFO, summary)
                if self.cfg.log_dir is not None and flush_due:
                    veh.flush()
                    veh.logs.check_errors()

    def summary(self) -> dict[str, float]:
        """The whole run's loop figures (:meth:`LoopStats.summary`) and the vehicle count. The
        real-time factor is the simulated time of the logic ticks run over the wall time to the
        end of the last one's period (or to now, when later): a loop on time gives exactly the
        speed, however long a logic tick (the figure of the wall time to now alone runs up to
        one logic tick ahead)."""
        out = {"vehicles": len(self.vehicles), **self.stats.summary(self.k, self.dt)}
        # the kernel calls' share of the wall time, in percent of one core's time
        out["kernel_percent"] = 100.0 * self.kernel_s / out["wall_s"] if out["wall_s"] else 0.0
        t0, period = self._paced
        if period and self._steps:
            wall = max(time.perf_counter() - t0, (self._steps + 1) * period)
            out["rtf"] = (self.k - self.stats.run_k0) * self.dt / wall
        return out

    def _record(self, kind: str, figures: dict[str, float]) -> None:
        """One JSON line of loop figures in ``stats_path`` (a failing write is reported once on
        stderr, never raised: the vehicles fly on)."""
        if self.cfg.stats_path is None or self._stats_failed:
            return
        rec = {"kind": kind, "t_sim": self.k * self.dt, "rss_mb": resident_mb(), **figures}
        try:
            with open(self.cfg.stats_path, "a", encoding="utf-8") as fh:
                fh.write(json.dumps(rec) + "\n")
        except OSError as e:
            self._stats_failed = True
            print(f"quadftc swarm: cannot write {self.cfg.stats_path}: {e}", file=sys.stderr)

    def close(self) -> None:
        """Record the whole run's figures, then flush and close every vehicle's logs and links
        (idempotent)."""
        if not self._closed and self._paced[0]:  # a run was flown
            self._record("summary", self.summary())
        self._closed = True
        for veh in self.vehicles:
            veh.close()


def resident_mb() -> float | None:
    """This process's resident memory [MB] (Linux ``/proc``; None elsewhere)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as fh:
            pages = int(fh.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def check_instances(first: int, count: int, last: int | None = None) -> None:
    """Raise ValueError, naming ``--count`` and ``--first-instance``, unless the instances
    ``first`` .. ``last`` (default ``first + count - 1``) of ``count`` vehicles are PX4 SITL's
    (0 .. MAX_INSTANCE)."""
    last = first + count - 1 if last is None else last
    if first < 0 or last > MAX_INSTANCE:
        raise ValueError(
            f"--count {count} from instance {first} (--first-instance): instances {first} to "
            f"{last}; expected at most {MAX_INSTANCE}, from 0 (PX4's system ids end at "
            f"{MAX_INSTANCE + 1}, and the ports of instance i are 18570+i and 14580+i)"
        )


def members_for(
    scenarios: list[Scenario], count: int, seeds: list[int] | None, first_instance: int = 0
) -> tuple[SwarmMember, ...]:
    """``count`` members: vehicle i flies ``scenarios[i % len(scenarios)]`` with ``seeds[i]``
    (default: its scenario's seed + i, so that no two vehicles share a wind and noise draw) as
    instance ``first_instance + i``."""
    if count < 1:
        raise ValueError(f"--count {count}: expected at least 1 vehicle")
    check_instances(first_instance, count)
    if seeds is not None and len(seeds) != count:
        raise ValueError(f"--seeds: {len(seeds)} seeds for --count {count}; expected one each")
    if not scenarios:
        raise ValueError("no scenario to fly")
    out = []
    for i in range(count):
        sc = scenarios[i % len(scenarios)]
        seed = sc.seed + i if seeds is None else seeds[i]
        out.append(SwarmMember(first_instance + i, sc, seed))
    return tuple(out)
