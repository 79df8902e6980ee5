"""The deterministic closed-loop stepper: one code path for 1 and N vehicles.

:class:`Simulation` owns every array of the run (state, wind, faults, observer and controller
state, logs) with a leading batch axis, and advances them in chunks through the compiled tick of
:mod:`firmware_sim.sim.kernel`. The real-time vehicle calls :meth:`Simulation.advance` with one
tick at a time; batch runs use chunks of :data:`CHUNK` ticks. Both give bit-identical numbers.

Random streams: every vehicle has its own seed; from it, independent streams are derived with
:class:`numpy.random.SeedSequence` spawn keys: 0 wind, (1, j) actuator-noise segment j, (2, j)
sensor-noise segment j, 3 measurement noise. Each stream is consumed in a fixed order that does
not depend on the chunk length.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from firmware_sim.config.controller import switch_controller
from firmware_sim.config.observer import switch_observer
from firmware_sim.config.scenario import Scenario
from firmware_sim.fcs.plugin import N_CTRL_OUT, N_EST, ControllerPlugin, ObserverContext
from firmware_sim.fcs.reference import REF_SIZE
from firmware_sim.model.dynamics import STATE_NAMES
from firmware_sim.model.faults import C_KOFF, N_COLS, FaultSchedule, FaultSegment
from firmware_sim.model.wind import D0_NAMES, wind_disturbance, wind_output
from firmware_sim.sim.kernel import (
    FAIL_COMMAND,
    FAIL_ESTIMATE,
    FAIL_REASONS,
    LOG_WIDTH,
    N_METRICS,
    check_command,
    check_estimate,
    run_chunk,
    run_chunk_parallel,
    stage_actuate,
    stage_control,
    stage_observe,
    stage_sense,
)
from firmware_sim.sim.open_loop import HELD, REPLAY
from firmware_sim.sim.plugin_calls import kernel_step
from firmware_sim.sim.results import SimResult

CHUNK = 1000
#: the step limit of an unbounded (real-time vehicle) run: about 292 years at 1 kHz
UNBOUNDED_STEPS = 2**53
WIND_STREAM, MEAS_STREAM = 0, 3
#: below this many vehicles the serial kernel is used (thread start-up costs more than it saves)
PARALLEL_MIN_N = 8

InputFn = Callable[[float, np.ndarray], np.ndarray]


def stream(seed: int, *key: int) -> np.random.Generator:
    """The random stream ``key`` of a run with this seed (PCG64, SeedSequence spawn key)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy=seed, spawn_key=key)))


def open_loop_disturbance_rms(scenario: Scenario, seed: int | None = None) -> dict[str, float]:
    """RMS of each d0 channel (eq. 6) of the scenario's wind over its duration, for a vehicle
    holding level hover at yaw 0 (what ``quadftc scenario check`` prints) [rad/s^2, m/s^2]."""
    sc = scenario
    w = sc.wind.build(sc.truth, sc.wind.sample_period_s)
    n = max(round(sc.duration_s / sc.wind.sample_period_s), 1)
    rng = stream(sc.seed if seed is None else seed, WIND_STREAM)
    gusts = w.simulate(rng, n) if w.n else np.zeros((n, 6))
    P = sc.truth.pack()
    x = np.zeros(12)
    d0 = np.zeros(6)
    acc = np.zeros(6)
    for g in gusts:
        wind_disturbance(np.ascontiguousarray(g), w.mean_wind, w.direction_rad, x, P, d0)
        acc += d0 * d0
    return {nm: float(np.sqrt(acc[j] / n)) for j, nm in enumerate(D0_NAMES)}


class Simulation:
    """A batch of N independent vehicles flying one scenario with N seeds.

    Args:
        scenario: the validated scenario.
        seeds: one seed per vehicle (default: the scenario's seed).
        input_fn: optional Python function ``(t [s], x (N, 12)) -> U (N, 4)`` giving the commanded
            inputs each tick from the *true* state (slow path, one kernel call per tick; meant
            for tests and open-loop studies: compiled controllers see the measurements).
            Without it and without a compiled controller, the inputs are held at hover trim.
        controller: a controller the registry finds (:mod:`firmware_sim.registry`: ``absmc``,
            ``absmc-paper``, ``absmc-nofe``, ``pid``, ``trim``, an installed plug-in or
            ``module:attribute``; default: the scenario's); ignored when ``input_fn`` or
            ``replay_inputs`` is given.
        observer: an observer the registry finds (``nuio``, ``oracle``: the true state and
            faults, ``none``, a plug-in; default: the scenario's).
        replay_inputs: commanded inputs to replay open loop, shape (N, n_steps, 4) or
            (n_steps, 4) [N, N, N, N m], e.g. the ``u_cmd`` log of an earlier run. With the same
            seeds the replay reproduces that run's trajectory exactly.
        log_every: log one tick in this many (0: no log, metrics only).
        log_capacity: keep a rolling log of this many logged ticks instead of the whole run;
            :meth:`take_log` returns what was logged since the last call (the real-time vehicle
            flushes it to disk that way).
        unbounded: run past the scenario's duration until stopped (the real-time vehicle);
            fault-noise samples are then drawn as the run goes.
        parallel: use the multi-core kernel (default: when N >= PARALLEL_MIN_N).
    """

    #: False: a batch of its own (:class:`firmware_sim.sim.batch_member.BatchMember`: True)
    member_of_batch = False

    def __init__(
        self,
        scenario: Scenario,
        seeds: Sequence[int] | None = None,
        *,
        input_fn: InputFn | None = None,
        controller: str | None = None,
        observer: str | None = None,
        replay_inputs: np.ndarray | None = None,
        log_every: int = 1,
        log_capacity: int | None = None,
        unbounded: bool = False,
        parallel: bool | None = None,
    ) -> None:
        self.scenario = sc = scenario
        self.seeds = [sc.seed] if seeds is None else [int(s) for s in seeds]
        if not self.seeds:
            raise ValueError("seeds: expected at least one seed")
        N = self.N = len(self.seeds)
        self.dt = sc.dt_s
        self.k = 0
        self.unbounded = unbounded
        if unbounded and log_every > 0 and log_capacity is None:
            raise ValueError(
                "unbounded=True needs a rolling log: pass log_capacity= (rows kept between "
                "take_log() calls) or log_every=0 (metrics only)"
            )
        self.n_steps = UNBOUNDED_STEPS if unbounded else sc.n_steps
        self.input_fn = input_fn
        self.parallel = (N >= PARALLEL_MIN_N) if parallel is None else parallel
        self._kernel = run_chunk_parallel if self.parallel else run_chunk

        # initial state at the reference's start point, at rest
        r0 = sc.reference.evaluate_packed(np.array([0.0]))[0]
        pos = sc.initial_position if sc.initial_position is not None else tuple(r0[0:3])
        yaw = sc.initial_yaw if sc.initial_yaw is not None else float(r0[15])
        x0 = np.zeros(12)
        x0[6], x0[8], x0[10], x0[4] = pos[0], pos[1], pos[2], yaw
        self.x = np.tile(x0, (N, 1))
        self.Pt = np.tile(sc.truth.pack(), (N, 1))
        self.Pn = np.tile(sc.airframe.pack(), (N, 1))

        # wind: one model, one stream per vehicle
        self.wind = sc.wind.build(sc.truth, sc.wind.sample_period_s)
        self.wind_every = max(1, round(sc.wind.sample_period_s / sc.dt_s))
        nw = self.wind.n
        self._wind_rng = [stream(s, WIND_STREAM) for s in self.seeds]
        self.wind_s = np.zeros((N, nw))
        for i, rng in enumerate(self._wind_rng):
            if nw:
                self.wind_s[i] = self.wind.initial_state(rng)
        # per vehicle through the compiled kernel: a batched matmul would round differently
        # depending on N, breaking "N in a batch equal N single runs"
        self.wind_gust = np.zeros((N, 6))
        for i in range(N):
            wind_output(self.wind_s[i], self.wind.C, self.wind.blocks, self.wind_gust[i])
        self.wind_d0 = np.zeros((N, 6))

        # faults: identical tables, per-vehicle noise streams
        self.faults = [FaultSchedule(sc.faults, sc.dt_s, s) for s in self.seeds]
        S = self.faults[0].table.shape[0]
        self.ftab = np.zeros((N, S, N_COLS))
        self.fhold = np.zeros((N, S))
        self.fhold_set = np.zeros((N, S), dtype=np.bool_)
        self.fnoise = np.zeros((N, 1))
        self._sync_fault_tables(force=True, k_end=CHUNK if unbounded else None)

        # measurement noise
        self.meas_std = np.asarray(sc.sensor_noise_std, dtype=float)
        self._meas_rng = [stream(s, MEAS_STREAM) for s in self.seeds] if self.meas_std.any() else []

        # observer and controller: plug-ins (firmware_sim/registry.py finds them by name)
        self.observer_spec = (
            sc.observer if observer is None else switch_observer(sc.observer, observer, sc.source)
        )
        self.observer = self.observer_spec.name
        self.observer_plugin = obs = self.observer_spec.plugin
        context = ObserverContext(
            values=self.observer_spec.values,
            airframe=sc.airframe,
            P_nom=sc.airframe.pack(),
            dt=sc.dt_s,
            settings=self.observer_spec.design,
        )
        self.obs_params = obs.params(context)
        #: the NUIO's verified design (None for another observer)
        self.nuio_gains = context.extra.get("nuio_gains")
        self.obs_state = np.zeros((N, max(obs.state_size, 1)))
        self.est = np.zeros((N, N_EST))
        self.replay = None
        #: the scenario's controller as flown (None for replay_inputs and input_fn)
        self.controller_spec = None
        if replay_inputs is not None:
            r = np.asarray(replay_inputs, dtype=float)
            r = np.broadcast_to(r, (N, *r.shape)) if r.ndim == 2 else r
            if r.shape != (N, self.n_steps, 4) or not np.isfinite(r).all():
                raise ValueError(
                    f"replay_inputs: got shape {r.shape}; expected finite inputs of shape "
                    f"({N}, {self.n_steps}, 4) or ({self.n_steps}, 4)"
                )
            self.replay = r
            self.controller = "replay"
            self.controller_plugin = REPLAY
            self.ctrl_p = np.zeros((N, 1 + 4 * CHUNK))
        elif input_fn is not None:
            self.controller = "external"
            self.controller_plugin = HELD
            self.ctrl_p = np.zeros((N, 4))
            self.ctrl_p[:, 0] = sc.airframe.hover_thrust
        else:
            self.controller = controller or sc.controller.name
            spec = switch_controller(sc.controller, self.controller, sc.source)
            self.controller_spec = spec
            self.controller_plugin = spec.plugin
            self.ctrl_p = np.tile(spec.params(), (N, 1))
        ctl: ControllerPlugin = self.controller_plugin
        self.ctrl_s = np.zeros((N, max(ctl.state_size, 1)))
        # what the kernel takes: the compiled steps' addresses (plugin_calls.kernel_step)
        self._obs_fn = kernel_step(obs) if obs.jit else None
        self._ctrl_fn = kernel_step(ctl) if ctl.jit else None
        #: why a plain-Python plug-in stopped a vehicle (vehicle -> the exception, in words)
        self.plugin_errors: dict[int, str] = {}
        self.ctrl_out = np.zeros((N, N_CTRL_OUT))
        self.u_prev = np.zeros((N, 4))
        self.u_prev[:, 0] = sc.airframe.hover_thrust
        self.fa_prev = np.zeros((N, 4))
        self.om_prev = np.zeros(N)

        self.armed = np.ones(N, dtype=np.bool_)
        self.ground_z = np.full(N, np.nan)
        self.div_k = np.full(N, -1, dtype=np.int64)
        #: why vehicle i stopped at tick div_k[i]: 0 running, else a kernel FAIL_* code
        self.fail = np.zeros(N, dtype=np.int64)
        self.metrics = np.zeros((N, N_METRICS))
        self.log_every = int(log_every)
        self.log_capacity = log_capacity
        self._log_k0 = 0
        if self.log_every <= 0:
            n_log = 0
        elif log_capacity is not None:
            n_log = int(log_capacity)
        else:
            n_log = (self.n_steps + self.log_every - 1) // self.log_every
        self.log = np.full((N, n_log, LOG_WIDTH), np.nan)
        self._log_every_k = max(self.log_every, 1)
        self.wall_s = 0.0

    # ---- helpers -------------------------------------------------------------------------
    def _sync_fault_tables(self, force: bool = False, k_end: int | None = None) -> None:
        k_end = self.n_steps if k_end is None else k_end
        grew = False
        for f in self.faults:
            before = f.noise_buf.size
            f.ensure_noise(k_end)
            grew |= f.noise_buf.size != before
        if grew or force:
            L = max(f.noise_buf.size for f in self.faults)
            self.fnoise = np.zeros((self.N, L))
            for i, f in enumerate(self.faults):
                rows = f.table.shape[0]
                self.ftab[i, :rows] = f.table
                self.ftab[i, rows:] = 0.0  # empty rows (kind 0): never active
                self.fnoise[i, : f.noise_buf.size] = f.noise_buf

    def _wind_noise(self, k0: int, k1: int) -> tuple[np.ndarray, int]:
        """Standard normals for the wind advances at ticks k0 <= k < k1, k % every == 0, k > 0."""
        e = self.wind_every
        j0 = max(-(-k0 // e), 1)
        j1 = (k1 - 1) // e
        nj = max(j1 - j0 + 1, 0)
        nw = self.wind.n
        out = np.empty((self.N, max(nj, 1), max(nw, 1)))
        if nw and nj:
            for i, rng in enumerate(self._wind_rng):
                out[i, :nj, :nw] = rng.standard_normal((nj, nw))
        return out, j0

    # ---- stepping ------------------------------------------------------------------------
    def advance(self, n_ticks: int, ref_rows: np.ndarray | None = None) -> None:
        """Advance every vehicle by ``n_ticks`` ticks (stops at the scenario's end).

        ``ref_rows``, shape (n_ticks, 18) or (N, n_ticks, 18) in the packed reference layout,
        replaces the scenario's trajectory for these ticks (the vehicle's offboard, mission and
        takeoff modes supply their references this way).
        """
        end = min(self.k + n_ticks, self.n_steps)
        if ref_rows is not None:
            r = np.asarray(ref_rows, dtype=float)
            r = r[None] if r.ndim == 2 else r
            if r.shape[1:] != (n_ticks, REF_SIZE) or r.shape[0] not in (1, self.N):
                raise ValueError(
                    f"ref_rows: got shape {np.shape(ref_rows)}; expected ({n_ticks}, {REF_SIZE}) "
                    f"or ({self.N}, {n_ticks}, {REF_SIZE})"
                )
        if self.log_capacity is not None:  # the kernel must never write past the rolling log
            self._check_log_room(end - self.k)
        t_wall = time.perf_counter()
        done = 0
        while self.k < end:
            step = 1 if self.input_fn is not None else min(CHUNK - self.k % CHUNK, end - self.k)
            rows = None if ref_rows is None else r[:, done : done + step]
            self._run(step, rows)
            done += step
        self.wall_s += time.perf_counter() - t_wall

    def _check_log_room(self, n: int) -> None:
        used = (self.k - self._log_k0 + self.log_every - 1) // max(self.log_every, 1)
        need = (self.k + n - self._log_k0 + self.log_every - 1) // max(self.log_every, 1)
        if need > self.log.shape[1]:
            raise RuntimeError(
                f"rolling log full ({used} of {self.log.shape[1]} rows): call take_log() first"
            )

    def take_log(self) -> np.ndarray:
        """The rows logged since the last call, shape (N, rows, LOG_WIDTH); the rolling log
        (``log_capacity``) then starts again at the current tick."""
        if self.log_capacity is None:
            raise RuntimeError("take_log needs a rolling log: construct with log_capacity=")
        le = max(self.log_every, 1)
        n = (self.k - self._log_k0 + le - 1) // le
        out = self.log[:, :n].copy()
        self.log[:, :n] = np.nan
        # the next logged tick is the first multiple of log_every at or after k
        self._log_k0 = self.k + (-(self.k - self._log_k0)) % le
        return out

    # ---- faults at run time --------------------------------------------------------------
    def inject_fault(self, seg: FaultSegment, vehicles: Sequence[int] | None = None) -> int:
        """Add a fault segment while running (times are absolute simulation time; a segment
        whose onset has passed starts at the next tick). Returns its index. The same sequence of
        injections at the same ticks always gives the same numbers."""
        k_on = max(round(seg.start_s / self.dt), self.k)
        if k_on * self.dt != seg.start_s:
            end = seg.end_s if math.isinf(seg.end_s) else seg.end_s - seg.start_s + k_on * self.dt
            seg = dataclasses.replace(seg, start_s=k_on * self.dt, end_s=end)
        idx = -1
        for i, f in enumerate(self.faults):
            # the others' schedules stay as they were: their segment numbers, their noise
            # streams (seeded by segment number) and their segment limit are their own; the
            # kernel's table pads shorter schedules with empty rows
            if vehicles is None or i in vehicles:
                idx = f.add(seg)
        self._regrow_fault_tables()
        return idx

    def clear_faults(
        self, channel: str | None = None, vehicles: Sequence[int] | None = None
    ) -> int:
        """End every active or future segment (of one channel, or all) at the current tick, on
        ``vehicles`` (None: every vehicle); returns how many were ended (on the vehicle that had
        the most)."""
        n = 0
        for iv, f in enumerate(self.faults):
            if vehicles is not None and iv not in vehicles:
                continue
            nv = 0
            for i, seg in enumerate(f.segments):
                if channel is None or seg.channel == channel:
                    if f.table[i, C_KOFF] > self.k:
                        f.end(i, self.k)
                        nv += 1
            n = max(n, nv)  # per vehicle; the largest when injections targeted some vehicles
        self._regrow_fault_tables()
        return n

    def active_faults(self, vehicle: int = 0) -> list[FaultSegment]:
        """The segments active at the current tick."""
        f = self.faults[vehicle]
        return [f.segments[i] for i in f.active(self.k)]

    def _regrow_fault_tables(self) -> None:
        S = max(f.table.shape[0] for f in self.faults)
        if S != self.ftab.shape[1]:
            old_h, old_s = self.fhold, self.fhold_set
            self.ftab = np.zeros((self.N, S, N_COLS))
            self.fhold = np.zeros((self.N, S))
            self.fhold_set = np.zeros((self.N, S), dtype=np.bool_)
            m = min(old_h.shape[1], S)
            self.fhold[:, :m] = old_h[:, :m]
            self.fhold_set[:, :m] = old_s[:, :m]
            for f in self.faults:
                f.hold_value = np.zeros(S)
                f.hold_set = np.zeros(S, dtype=np.bool_)
        k_end = self.k + CHUNK if self.unbounded else self.n_steps
        for f in self.faults:
            f._covered_k = -1
        self._sync_fault_tables(force=True, k_end=k_end)

    def _run(self, nk: int, ref_rows: np.ndarray | None = None) -> None:
        k0, k1 = self.k, self.k + nk
        if self.unbounded:
            self._sync_fault_tables(k_end=k1 + CHUNK)
        if self.input_fn is not None:
            U = np.asarray(self.input_fn(k0 * self.dt, self.x.copy()), dtype=float)
            if U.shape not in ((4,), (self.N, 4)) or not np.isfinite(U).all():
                raise ValueError(
                    f"input_fn returned shape {U.shape} (or non-finite values) at t = "
                    f"{k0 * self.dt} s; expected finite U of shape (4,) or ({self.N}, 4)"
                )
            self.ctrl_p[:, :4] = U
        if self.replay is not None:
            self.ctrl_p[:, 0] = k0
            self.ctrl_p[:, 1 : 1 + 4 * nk] = self.replay[:, k0:k1].reshape(self.N, 4 * nk)
        wnoise, wj0 = self._wind_noise(k0, k1)
        if self._meas_rng:
            mnoise = np.empty((self.N, nk, 12))
            for i, rng in enumerate(self._meas_rng):
                mnoise[i] = rng.standard_normal((nk, 12)) * self.meas_std
        else:
            mnoise = np.zeros((self.N, 0, 12))
        if ref_rows is None:
            t = np.arange(k0, k1) * self.dt
            ref = np.ascontiguousarray(self.scenario.reference.evaluate_packed(t)[None, :, :])
        else:
            ref = np.ascontiguousarray(ref_rows)
        if self._obs_fn is None or self._ctrl_fn is None:
            self._run_staged(k0, nk, wnoise, wj0, mnoise, ref)
        else:
            w = self.wind
            self._kernel(
                k0,
                nk,
                self.dt,
                self.x,
                self.Pt,
                self.Pn,
                self.wind_s,
                self.wind_gust,
                self.wind_d0,
                w.Ad,
                w.Ld,
                w.C,
                w.blocks,
                w.mean_wind,
                w.direction_rad,
                self.wind_every,
                wnoise,
                wj0,
                self.ftab,
                self.fnoise,
                self.fhold,
                self.fhold_set,
                mnoise,
                self._obs_fn,
                self.obs_params,
                self.obs_state,
                self.est,
                self._ctrl_fn,
                self.ctrl_p,
                self.ctrl_s,
                self.ctrl_out,
                ref,
                self.u_prev,
                self.fa_prev,
                self.om_prev,
                self.armed,
                self.ground_z,
                self.div_k,
                self.fail,
                self.log,
                self._log_every_k,
                self._log_k0,
                self.metrics,
            )
        self.k = k1

    def _run_staged(
        self, k0: int, nk: int, wnoise: np.ndarray, wj0: int, mnoise: np.ndarray, ref: np.ndarray
    ) -> None:
        """The chunk one tick at a time, in the kernel's stages, with a plain-Python observer or
        controller called per vehicle in between (same arithmetic as the chunk kernel)."""
        N, dt, w = self.N, self.dt, self.wind
        y, v = np.zeros((N, 12)), np.zeros((N, 12))
        fs = np.zeros((N, 6))
        fa_acc, fa_inp = np.zeros((N, 4)), np.zeros((N, 4))
        U_cmd, U_sat, omega = np.zeros((N, 4)), np.zeros((N, 4)), np.zeros((N, 4))
        n_ref = ref.shape[0]
        for kk in range(nk):
            k = k0 + kk
            stage_sense(
                k, kk, dt, self.x, self.ftab, self.fnoise, self.fhold, self.fhold_set, mnoise,
                U_sat, fa_acc, fa_inp, fs, v, y, self.div_k,
            )  # fmt: skip
            if self._obs_fn is not None:
                stage_observe(
                    k, dt, self._obs_fn, y, self.u_prev, self.om_prev, self.Pn, self.obs_params,
                    self.obs_state, self.est, self.x, self.fa_prev, fs, self.div_k, self.fail,
                )  # fmt: skip
            else:
                step = self.observer_plugin.step
                for i in np.flatnonzero(self.div_k < 0):
                    args = (
                        k, dt, y[i], self.u_prev[i], float(self.om_prev[i]), self.Pn[i],
                        self.obs_params, self.obs_state[i], self.est[i], self.x[i],
                        self.fa_prev[i], fs[i],
                    )  # fmt: skip
                    if self._call(self.observer_plugin.name, step, args, k, i, FAIL_ESTIMATE):
                        check_estimate(k, i, self.est, self.div_k, self.fail)
            if self._ctrl_fn is not None:
                stage_control(
                    k, kk, dt, self._ctrl_fn, self.armed, y, self.est, ref, self.Pn, self.om_prev,
                    self.ctrl_p, self.ctrl_s, U_cmd, self.ctrl_out, self.div_k, self.fail,
                )  # fmt: skip
            else:
                step = self.controller_plugin.step
                for i in np.flatnonzero(self.div_k < 0):
                    if not self.armed[i]:
                        U_cmd[i] = 0.0
                        continue
                    U_cmd[i] = np.nan  # a step that writes nothing is caught below
                    args = (
                        k, dt, y[i], self.est[i], ref[i if n_ref > 1 else 0, kk], self.Pn[i],
                        float(self.om_prev[i]), self.ctrl_p[i], self.ctrl_s[i], U_cmd[i],
                        self.ctrl_out[i],
                    )  # fmt: skip
                    if self._call(self.controller_plugin.name, step, args, k, i, FAIL_COMMAND):
                        check_command(k, i, U_cmd, self.div_k, self.fail)
            stage_actuate(
                k, kk, dt, self.x, self.Pt, self.wind_s, self.wind_gust, self.wind_d0, w.Ad, w.Ld,
                w.C, w.blocks, w.mean_wind, w.direction_rad, self.wind_every, wnoise, wj0,
                self.ftab, self.fnoise, self.fhold, self.fhold_set, self.est, self.ctrl_out, ref,
                self.u_prev, self.fa_prev, self.om_prev, self.armed, self.ground_z, self.div_k,
                self.fail, self.log, self._log_every_k, self._log_k0, self.metrics, U_cmd, U_sat,
                fa_acc, fa_inp, fs, y, omega,
            )  # fmt: skip

    def _call(self, name: str, step, args: tuple, k: int, i: int, code: int) -> bool:
        """Call a plain-Python plug-in step; an exception stops vehicle i at tick k with ``code``
        (as a compiled step that raises would) and is kept in :attr:`plugin_errors`."""
        try:
            step(*args)
        except Exception as e:  # the plug-in's own bug: the run goes on, the vehicle stops
            self.div_k[i] = k
            self.fail[i] = code
            self.plugin_errors[i] = (
                f"{name} raised {type(e).__name__}: {e} at t = {k * self.dt:g} s"
            )
            return False
        return True

    def run(self) -> SimResult:
        """Run to the scenario's end and return the result."""
        self.advance(self.n_steps - self.k)
        return self.result()

    def stopped_because(self, i: int = 0) -> str | None:
        """Why vehicle i stopped (None while it runs): ``diverging state``, ``non-finite
        control input`` or ``non-finite estimate``, with a plain-Python plug-in's exception."""
        if self.div_k[i] < 0:
            return None
        why = FAIL_REASONS[int(self.fail[i])]
        return f"{why} ({self.plugin_errors[i]})" if i in self.plugin_errors else why

    def result(self) -> SimResult:
        div = [None if k < 0 else float(k * self.dt) for k in self.div_k]
        return SimResult(
            scenario=self.scenario,
            seeds=self.seeds,
            dt=self.dt,
            log=self.log,
            metrics=self.metrics.copy(),
            diverged_at_s=div,
            wall_s=self.wall_s,
            ticks=self.k,
            stopped_because=[self.stopped_because(i) for i in range(self.N)],
        )


__all__ = ["CHUNK", "REF_SIZE", "STATE_NAMES", "SimResult", "Simulation", "stream"]
