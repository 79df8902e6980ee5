"""Actuator and sensor fault profiles (eq. 9-12; the paper's Tables 1 and 2).

A fault is a list of *segments*. Each segment acts on one channel (``fa1..fa4`` or ``fs1..fs6``)
from its onset (inclusive) to its end (exclusive) and segments on one channel add up. Types:

========================  =================================================================
``bias``                  f = value
``loe``                   f = -fraction * signal            (eq. 9 / eq. 11 with epsilon, rho)
``stuck``                 f = -signal + value               (the output stays at ``value``)
``stuck_hold``            f = -signal + signal(onset)       (frozen at its value at onset)
``drift``                 f = rate * t  (time_origin = "run_start", as Table 2 prints it) or
                          f = rate * (t - onset)            (time_origin = "onset", default)
``weierstrass``           f = amplitude * W(t),  W(t) = sum_{k=0}^{5} 0.4^k cos(3^k pi t)
``noise``                 f = mean + std * z_j, z_j ~ N(0, 1) drawn every ``hold_s`` seconds
========================  =================================================================

The *signal* of an actuator channel is the input it acts on (fa1 -> U2, fa2 -> U3, fa3 -> U4,
fa4 -> U1, as the paper pairs them in Table 1); of a sensor channel, the true velocity it measures
(fs1 -> phi_dot, ..., fs6 -> z_dot), so that y = x + f_s (eq. 16).

Actuator faults have ``units``: ``"acceleration"`` adds f_a straight into rows x2, x4, x6, x12 of
eq. 15, which is how the paper's scenarios are written; ``"input"`` adds it to the input,
U_eff = U + f_a, which is the physical reading (docs/paper-notes.md, M2).

Segments are packed into a float table that the compiled stepper evaluates every tick with
:func:`eval_faults`. Noise samples come from per-segment random streams derived from the scenario
seed, so a segment's samples depend only on (seed, segment index), never on chunking.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from firmware_sim.jit_options import JIT_OPTIONS
from firmware_sim.model.fault_kinds import (  # noqa: F401 (re-exported: the kinds' one table)
    ACTUATOR_CHANNELS,
    KIND_CODES,
    KIND_PARAMS,
    MAX_MAGNITUDE,
    MIN_HOLD_S,
    REPLACING,
    SEGMENT_KEYS,
    SENSOR_CHANNELS,
    UNITS,
)

# ---- packing ----------------------------------------------------------------------------------
#: index into U = (U1, U2, U3, U4) of the input each actuator channel acts on
FA_INPUT_INDEX = np.array([1, 2, 3, 0])
NEVER = 2.0**60  # "no end" as a tick count

# packed table columns
C_TARGET, C_CHAN, C_KIND, C_KON, C_KOFF, C_P1, C_P2, C_P3, C_UNITS, C_NOFF, C_NLEN = range(11)
N_COLS = 11


@dataclass(frozen=True)
class FaultSegment:
    """One fault segment on one channel, active for ``start_s <= t < end_s`` [s].

    Attributes:
        channel: ``fa1..fa4`` or ``fs1..fs6``.
        kind: one of :data:`KIND_CODES`.
        start_s, end_s: onset and end [s]; ``end_s`` may be ``inf``.
        value: bias or stuck value (channel units: rad/s^2, m/s^2, N or N m for actuators;
            rad/s or m/s for sensors).
        fraction: loss of effectiveness epsilon or rho in [0, 1].
        rate: drift rate (channel units per second).
        time_origin: ``"onset"`` or ``"run_start"`` (drift only).
        amplitude: Weierstrass amplitude.
        mean, std, hold_s: Gaussian noise N(mean, std^2) held for ``hold_s`` seconds.
        units: ``"acceleration"`` or ``"input"`` (actuator channels only).
    """

    channel: str
    kind: str
    start_s: float = 0.0
    end_s: float = math.inf
    value: float = 0.0
    fraction: float = 0.0
    rate: float = 0.0
    time_origin: str = "onset"
    amplitude: float = 0.0
    mean: float = 0.0
    std: float = 0.0
    hold_s: float = 0.0
    units: str = "acceleration"

    @property
    def is_actuator(self) -> bool:
        return self.channel.startswith("fa")

    @property
    def channel_index(self) -> int:
        return int(self.channel[2:]) - 1

    def describe(self) -> str:
        """One human-readable line, e.g. ``bias 5`` or ``noise N(0.05, 0.05^2) held 0.05 s``."""
        k = self.kind
        if k == "bias":
            s = f"bias {self.value:g}"
        elif k == "loe":
            s = f"loss of effectiveness {self.fraction:g} (f = -{self.fraction:g} * signal)"
        elif k == "stuck":
            s = f"stuck at {self.value:g}"
        elif k == "stuck_hold":
            s = "stuck at its value at onset"
        elif k == "drift":
            origin = "t" if self.time_origin == "run_start" else "(t - onset)"
            s = f"drift {self.rate:g} * {origin}"
        elif k == "weierstrass":
            s = f"{self.amplitude:g} * W(t)"
        else:
            s = f"noise N({self.mean:g}, {self.std:g}^2) held {self.hold_s:g} s"
        if self.is_actuator:
            s += f" [{self.units} units]"
        return s


def weierstrass(t: np.ndarray | float) -> np.ndarray | float:
    """W(t) = sum_{k=0}^{5} 0.4^k cos(3^k pi t), the paper's section 5.2 (t in s)."""
    return sum(0.4**k * np.cos(3.0**k * np.pi * np.asarray(t)) for k in range(6))


class FaultSchedule:
    """Segments packed for the compiled stepper, plus their per-segment noise streams.

    Args:
        segments: the fault segments (any order).
        dt: the tick [s]; onsets and ends are rounded to whole ticks.
        seed: scenario seed; actuator and sensor noise streams are derived from it.
    """

    ACT_NOISE_STREAM = 1
    SENS_NOISE_STREAM = 2
    BLOCK = 4096  # noise samples are drawn in fixed blocks so chunking never changes them

    def __init__(self, segments: list[FaultSegment], dt: float, seed: int) -> None:
        self.dt = dt
        self.seed = int(seed)
        self.segments: list[FaultSegment] = []
        self.table = np.zeros((1, N_COLS))  # one empty row (kind 0) when there is no segment
        self._rngs: list[np.random.Generator | None] = []
        self._noise: list[np.ndarray] = []
        self.hold_value = np.zeros(1)
        self.hold_set = np.zeros(1, dtype=np.bool_)
        self.noise_buf = np.zeros(1)
        self._covered_k = -1
        for seg in segments:
            self.add(seg)

    @property
    def n(self) -> int:
        return len(self.segments)

    def _row(self, i: int, s: FaultSegment) -> np.ndarray:
        row = np.zeros(N_COLS)
        row[C_TARGET] = 0.0 if s.is_actuator else 1.0
        row[C_CHAN] = s.channel_index
        row[C_KIND] = KIND_CODES[s.kind]
        row[C_KON] = round(s.start_s / self.dt)
        row[C_KOFF] = NEVER if math.isinf(s.end_s) else round(s.end_s / self.dt)
        if s.kind in ("bias", "stuck"):
            row[C_P1] = s.value
        elif s.kind == "loe":
            row[C_P1] = s.fraction
        elif s.kind == "drift":
            row[C_P1] = s.rate
            row[C_P2] = 1.0 if s.time_origin == "run_start" else 0.0
        elif s.kind == "weierstrass":
            row[C_P1] = s.amplitude
        elif s.kind == "noise":
            row[C_P1], row[C_P2], row[C_P3] = s.mean, s.std, s.hold_s
        row[C_UNITS] = 1.0 if s.units == "input" else 0.0
        return row

    def add(self, seg: FaultSegment) -> int:
        """Append a segment (also while running: the vehicle injects faults this way); return
        its index. Its noise stream is derived from (seed, index), so the same sequence of
        injections always gives the same samples."""
        i = len(self.segments)
        self.segments.append(seg)
        row = self._row(i, seg)
        if i == 0:
            self.table = row[None, :].copy()
        else:
            self.table = np.vstack([self.table, row])
            self.hold_value = np.append(self.hold_value, 0.0)
            self.hold_set = np.append(self.hold_set, False)
        if seg.kind == "noise":
            stream = self.ACT_NOISE_STREAM if seg.is_actuator else self.SENS_NOISE_STREAM
            ss = np.random.SeedSequence(entropy=self.seed, spawn_key=(stream, i))
            self._rngs.append(np.random.Generator(np.random.PCG64(ss)))
        else:
            self._rngs.append(None)
        self._noise.append(np.zeros(0))
        self._covered_k = -1
        self.noise_buf = np.zeros(1)  # repacked by the next ensure_noise
        return i

    def end(self, i: int, k: int) -> None:
        """End segment i at tick k (exclusive), if it would otherwise last longer. The segment's
        ``end_s`` follows, so overlap checks of later injections see its real end."""
        if self.table[i, C_KOFF] > k:
            k_off = max(k, self.table[i, C_KON])
            self.table[i, C_KOFF] = k_off
            self.segments[i] = dataclasses.replace(self.segments[i], end_s=k_off * self.dt)

    def active(self, k: int) -> list[int]:
        """Indices of the segments active at tick k."""
        t = self.table
        return [i for i in range(self.n) if t[i, C_KON] <= k < t[i, C_KOFF]]

    def ensure_noise(self, k_end: int) -> None:
        """Make sure noise samples exist for every tick below ``k_end`` (grows in fixed blocks)."""
        if k_end <= self._covered_k or self.n == 0:
            return
        grew = False
        for i, s in enumerate(self.segments):
            rng = self._rngs[i]
            if rng is None:
                continue
            k_last = min(k_end, int(self.table[i, C_KOFF])) - int(self.table[i, C_KON])
            need = int(math.floor(max(k_last, 0) * self.dt / s.hold_s + 1e-9)) + 1
            have = self._noise[i].size
            if need > have:
                nblocks = -(-(need - have) // self.BLOCK)
                extra = rng.standard_normal(nblocks * self.BLOCK)
                self._noise[i] = np.concatenate([self._noise[i], extra])
                grew = True
        if grew or self.noise_buf.size == 1:
            self.table[:, C_NOFF] = 0.0
            offs = 0
            parts = []
            for i in range(self.n):
                self.table[i, C_NOFF] = offs
                self.table[i, C_NLEN] = self._noise[i].size
                offs += self._noise[i].size
                parts.append(self._noise[i])
            self.noise_buf = np.concatenate([*parts, np.zeros(1)])
        self._covered_k = k_end


@njit(**JIT_OPTIONS)
def weierstrass_nb(t: float) -> float:
    """Compiled W(t); same formula as :func:`weierstrass`."""
    s = 0.0
    a = 1.0
    b = math.pi
    for _ in range(6):
        s += a * math.cos(b * t)
        a *= 0.4
        b *= 3.0
    return s


@njit(**JIT_OPTIONS)
def eval_faults(
    k: int,
    dt: float,
    table: np.ndarray,
    noise_buf: np.ndarray,
    hold_value: np.ndarray,
    hold_set: np.ndarray,
    U: np.ndarray,
    x: np.ndarray,
    fa_acc: np.ndarray,
    fa_inp: np.ndarray,
    f_s: np.ndarray,
    which: int,
) -> None:
    """Evaluate the active segments at tick k (t = k dt).

    ``which`` = 0 evaluates actuator channels (signals from the applied inputs U; results added
    to ``fa_acc`` (acceleration units) or ``fa_inp`` (input units), both length 4, zeroed here);
    ``which`` = 1 evaluates sensor channels (signals from the true velocities in x; result in
    ``f_s`` (6), zeroed here). The two calls are separate because sensors are read before the
    controller computes U, and actuator faults act after it.
    """
    if which == 0:
        for j in range(4):
            fa_acc[j] = 0.0
            fa_inp[j] = 0.0
    else:
        for j in range(6):
            f_s[j] = 0.0
    t = k * dt
    for i in range(table.shape[0]):
        row = table[i]
        kind = int(row[C_KIND])
        if kind == 0 or int(row[C_TARGET]) != which:
            continue
        kon = row[C_KON]
        if k < kon or k >= row[C_KOFF]:
            continue
        ch = int(row[C_CHAN])
        if which == 0:
            idx = 1 if ch == 0 else (2 if ch == 1 else (3 if ch == 2 else 0))
            sig = U[idx]
        else:
            sig = x[2 * ch + 1]
        p1 = row[C_P1]
        if kind == 1:
            f = p1
        elif kind == 2:
            f = -p1 * sig
        elif kind == 3:
            f = -sig + p1
        elif kind == 4:
            if not hold_set[i]:
                hold_value[i] = sig
                hold_set[i] = True
            f = -sig + hold_value[i]
        elif kind == 5:
            f = p1 * t if row[C_P2] > 0.5 else p1 * (k - kon) * dt
        elif kind == 6:
            f = p1 * weierstrass_nb(t)
        else:
            j = int(math.floor((k - kon) * dt / row[C_P3] + 1e-9))
            if j >= row[C_NLEN]:
                j = int(row[C_NLEN]) - 1  # never reached: ensure_noise covers the chunk
            f = p1 + row[C_P2] * noise_buf[int(row[C_NOFF]) + j]
        if which == 0:
            if row[C_UNITS] > 0.5:
                fa_inp[ch] += f
            else:
                fa_acc[ch] += f
        else:
            f_s[ch] += f
