"""The live display of ``quadftc gcs status`` / ``watch`` / ``fly --watch`` / ``record --watch``
and the fleet table of ``watch --all`` (docs/ground_station.md, "Command line")."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any, TextIO

import numpy as np
from rich.console import Console
from rich.text import Text

from ground_station.client import FAULT_CHANNELS, Vehicle, mode_name
from link.dialect import MAV_MODE_FLAG_SAFETY_ARMED, enum_names

#: ANSI: cursor home, clear the screen
_CLEAR = "\x1b[H\x1b[J"
#: HEARTBEAT.system_status by number: STANDBY, ACTIVE, CRITICAL, ... (the dialect's MAV_STATE)
SYSTEM_STATES = enum_names("MAV_STATE")
#: the colours of the live display on a terminal: (regular expression, rich style)
STYLES = (
    (r"\bARMED\b", "bold red"),
    (r"\bdisarmed\b", "green"),
    (r"\b(CRITICAL|EMERGENCY|FLIGHT_TERMINATION)\b", "bold red"),
    (r"\bLINK LOST\b.*", "bold white on red"),
    (r"faults active [1-9]\d*:.*", "yellow"),
    (r"\[[0-3]\] .*", "red"),  # STATUSTEXT of severity EMERGENCY..ERROR
    (r"\[4\] .*", "yellow"),  # WARNING
)


def param_text(value: float | int) -> str:
    """A parameter value as PX4 sends it (a float32) and as a person reads it: ``%g`` of the
    float32 (0.3, not 0.30000001192092896), or its shortest exact decimal where ``%g`` would
    round it to another float32 (1234567, not 1.23457e+06). INT32 parameters (ints) as they are."""
    if isinstance(value, int):
        return str(value)
    f = np.float32(value)
    text = f"{float(f):g}"
    if np.float32(text) != f and np.isfinite(f):
        text = np.format_float_positional(f, unique=True, trim="-")
    return text


def state_name(system_status: int) -> str:
    """HEARTBEAT.system_status as its MAV_STATE name (``STANDBY``), or the number if unknown."""
    return SYSTEM_STATES.get(int(system_status), str(system_status))


def _f(v: float | None, fmt: str = "+7.2f") -> str:
    if v is None or not math.isfinite(v):
        return "   -   "
    return format(v, fmt)


def redraw(out: TextIO, lines: Sequence[str]) -> None:
    """Draw ``lines`` over the terminal's screen (ANSI)."""
    out.write(_CLEAR + "\n".join(lines) + "\n")
    out.flush()


def render_status(v: Vehicle, *, color: bool = False) -> list[str]:
    """The live display as lines of text: mode, armed, attitude, position against reference,
    active faults, fault estimates against truth, link quality and the real-time factor."""
    lines: list[str] = []
    hb = v.latest("HEARTBEAT")
    t = v.sim_time
    armed = v.armed
    lines.append(
        f"vehicle {v.sysid} @ {v.url}   t_sim {t:8.2f} s   mode {v.mode or '?':13}"
        f" {'ARMED' if armed else 'disarmed' if armed is not None else '?'}"
        + (f"   {state_name(hb.system_status)}" if hb is not None else "")
    )
    att = v.attitude_frd
    if att:
        r, p, y = (math.degrees(a) for a in att)
        lines.append(f"attitude FRD  roll {r:+7.2f}  pitch {p:+7.2f}  yaw {y:+8.2f}  [deg]")
    pos, ref = v.position_ned, v.target_ned
    if pos:
        err = ""
        if ref:
            e = [a - b for a, b in zip(pos, ref, strict=True)]
            err = f"   error {math.sqrt(sum(x * x for x in e)):6.3f} m"
        lines.append(
            "position NED  "
            + "  ".join(f"{k} {_f(a)}" for k, a in zip("NED", pos, strict=True))
            + " m"
        )
        if ref:
            lines.append(
                "reference     "
                + "  ".join(f"{k} {_f(a)}" for k, a in zip("NED", ref, strict=True))
                + " m"
                + err
            )
    fs = v.fault_status
    if fs is not None:
        act = ", ".join(f"{ch} {ty} since {on:.1f}s" for ch, (ty, on) in fs["active"].items())
        lines.append(f"faults active {fs['n_active']}: {act or 'none'}")
    est, tru = v.fault_estimate, v.fault_truth
    if est is not None:
        fh = est["f_hat_a"] + est["f_hat_s"]
        ft = (tru["f_a"] + tru["f_s"]) if tru is not None else [math.nan] * 10
        lines.append("fault       " + " ".join(f"{n:>7}" for n in FAULT_CHANNELS))
        lines.append("  estimate  " + " ".join(_f(x) for x in fh))
        lines.append("  truth     " + " ".join(_f(x) for x in ft))
    lq = v.link_quality()
    ls = v.loop_stats
    hb_age = lq["heartbeat_age_s"]
    lines.append(
        f"link rx {lq['rx_rate_hz']:7.0f} msg/s  lost {lq['seq_lost']} "
        f"({lq['loss_percent']:.1f} %)  heartbeat age "
        + (f"{hb_age:.1f} s" if hb_age is not None else "-")
        + ("" if lq["alive"] else "  LINK LOST")
    )
    if ls is not None:
        lines.append(
            f"vehicle loop rtf {ls['rtf']:.3f} (speed {ls['speed']:g})  lateness p99 "
            f"{ls['lateness_p99_us']:.0f} us  overruns {ls['overruns']}  cpu "
            f"{ls['cpu_percent']:.0f} %"
        )
    texts = list(v.statustexts)[-3:]
    for _, sev, text in texts:
        lines.append(f"  [{sev}] {text}")
    return lines


class LiveDisplay:
    """Redraws :func:`render_status` in place on a terminal, in colour (rich), or prints one
    compact line per second otherwise; while the link is lost that line says LINK LOST and how
    long since the last heartbeat instead of repeating the last state."""

    def __init__(self, out: Any = None, *, tty: bool | None = None) -> None:
        self.out = out or sys.stdout
        self.tty = self.out.isatty() if tty is None else tty
        self._last_plain = 0.0
        self._n_lines = 0
        self._console = Console(file=self.out, force_terminal=True, highlight=False)

    def show(self, v: Vehicle, extra: Sequence[str] = ()) -> None:
        lines = [*render_status(v), *extra]
        if self.tty:
            self.out.write(_CLEAR)
            for line in lines:
                text = Text(line)
                for pattern, style in STYLES:
                    text.highlight_regex(pattern, style)
                self._console.print(text, soft_wrap=True)
            self.out.flush()
            return
        now = time.monotonic()
        if now - self._last_plain < 1.0:
            return
        self._last_plain = now
        self.out.write(plain_line(v, extra) + "\n")
        self.out.flush()


def plain_line(v: Vehicle, extra: Sequence[str] = ()) -> str:
    """The one-line form of the display (not on a terminal): time, mode, armed, position,
    faults, link and rtf; or, while no heartbeat arrives, a LINK LOST line with its age."""
    lq = v.link_quality()
    if not lq["alive"]:
        age = lq["heartbeat_age_s"]
        return (
            f"LINK LOST: no heartbeat from system {v.sysid} at {v.url} "
            + (f"for {age:.1f} s" if age is not None else "yet")
            + (f" (last seen: t {v.sim_time:.2f}s {v.mode})" if v.mode else "")
            + "".join(f"  | {x}" for x in extra)
        )
    pos = v.position_ned
    ls = v.loop_stats
    fs = v.fault_status
    hb = v.latest("HEARTBEAT")
    return (
        f"t {v.sim_time:7.2f}s  {v.mode}  {'armed' if v.armed else 'disarmed'}  "
        + (f"{state_name(hb.system_status)}  " if hb is not None else "")
        + (f"NED {pos[0]:+.2f} {pos[1]:+.2f} {pos[2]:+.2f}  " if pos else "")
        + (f"faults {fs['n_active']}  " if fs else "")
        + f"rx {lq['rx_rate_hz']:.0f}/s lost {lq['seq_lost']}"
        + (
            f" outages {lq['transport']['disconnects']} (lost {lq['transport']['lost']})"
            if "transport" in lq
            else ""
        )
        + (f"  rtf {ls['rtf']:.2f}" if ls else "")
        + "".join(f"  | {x}" for x in extra)
    )


def fleet_table(
    state: Mapping[str, Mapping[str, Any]],
    present: set[str],
    gone_at: Mapping[str, float],
    now: float,
) -> list[str]:
    """The rows of ``watch --all``: per vehicle key (a Zenoh vehicle name, or a UDP vehicle's
    system id; numbers in numeric order), its liveliness (``GONE (Ns)`` since it
    left), mode, armed, simulation time, NED position and real-time factor, from ``state``
    (vehicle key -> latest message by type)."""
    rows = ["vehicle  alive  mode           armed  t_sim     N       E       D     rtf"]
    for vid in sorted(state, key=lambda v: (not v.isdigit(), int(v) if v.isdigit() else 0, v)):
        st = state[vid]
        hb, lp, ls = (
            st.get("HEARTBEAT"),
            st.get("LOCAL_POSITION_NED"),
            st.get("QFTC_LOOP_STATS"),
        )
        alive = "yes" if vid in present else f"GONE ({now - gone_at[vid]:.0f}s)"
        armed = ("yes" if hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED else "no") if hb else "?"
        rows.append(
            f"{vid:8} {alive:6} {mode_name(hb.custom_mode) if hb else '?':14} "
            f"{armed:6} "
            f"{(lp.time_boot_ms / 1000) if lp else math.nan:7.2f} "
            + (f"{lp.x:+7.2f} {lp.y:+7.2f} {lp.z:+7.2f}" if lp else " " * 23)
            + (f" {ls.rtf:6.2f}" if ls else "")
        )
    return rows
