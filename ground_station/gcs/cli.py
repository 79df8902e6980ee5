"""The ``quadftc gcs`` command line: its parser (every action, option and help text) and
``python -m ground_station.gcs`` (docs/ground_station.md, "Command line").

``ground_station/cli.py`` calls :func:`configure_gcs` on the ``gcs`` parser when a ``gcs``
action is asked for; ``fly`` is named lazily, as it alone needs the trajectory code.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any

from ground_station.client import DEFAULT_URL, FAULT_TYPES
from ground_station.data.rerun_defaults import WEB_PORT
from ground_station.gcs.commands import (
    FALLBACK_URL,
    cmd_arm,
    cmd_clear,
    cmd_disarm,
    cmd_hold,
    cmd_inject,
    cmd_land,
    cmd_mode,
    cmd_params,
    cmd_record,
    cmd_replay,
    cmd_status,
    cmd_takeoff,
    cmd_watch,
    run_action,
)
from ground_station.help_format import Parser
from ground_station.lazy import Lazy


def _common(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("connection")
    g.add_argument(
        "--url",
        default=None,
        help=f"vehicle link: {DEFAULT_URL}, where the ground station listens as QGC does, or, "
        f"when another ground station holds that port, {FALLBACK_URL} (the vehicle's API port "
        "from an ephemeral one, as MAVSDK does); udpout://HOST:PORT; "
        "zenoh://tcp/HOST:PORT[/VEHICLE] for Zenoh",
    )
    g.add_argument("--sysid", type=int, default=1, help="the vehicle's MAVLink system id")
    g.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the vehicle")
    g.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key (64 hex digits)")
    g.add_argument(
        "--impair", metavar="SPEC", help="link impairments, e.g. loss=10%%,delay=20ms (tests)"
    )


def _examples(*lines: str) -> str:
    return "examples:\n" + "\n".join(f"  {line}" for line in lines)


def configure_gcs_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``gcs`` and its actions to a top-level ``add_subparsers()`` object. Each action's
    handler is set as ``func`` (returning the exit code)."""
    gp = subparsers.add_parser(
        "gcs", help="ground station: watch, fly, inject faults, params, record, replay"
    )
    configure_gcs(gp)
    return gp


def configure_gcs(gp: argparse.ArgumentParser) -> None:
    """Add the actions of ``quadftc gcs`` to its parser ``gp``."""
    gp.description = (
        "The ground station (MAVLink over UDP or Zenoh). Exit codes: 0 ok, 1 refused by the "
        "vehicle, 2 bad input, 3 timeout. See docs/ground_station.md."
    )
    gp.epilog = _examples(
        "quadftc gcs watch                         # live display of the vehicle on 14550",
        "quadftc gcs takeoff --alt 2 --wait",
        "quadftc gcs inject fa4 bias --value 2.0",
        "quadftc gcs params get QFTC_PHI_K",
    )
    sub = gp.add_subparsers(dest="gcs_cmd", required=True, metavar="ACTION")

    def add(
        name: str,
        fn: Callable[[argparse.Namespace], int],
        help_: str,
        *examples: str,
        connect: bool = True,
    ) -> Any:
        p = sub.add_parser(
            name, help=help_, description=help_, epilog=_examples(*examples) if examples else None
        )
        if connect:
            _common(p)
        p.set_defaults(func=lambda a, fn=fn: run_action(a, fn))
        return p

    p = add("status", cmd_status, "print the vehicle's state once", "quadftc gcs status --json")
    p.add_argument("--json", action="store_true", help="one JSON object")
    p = add(
        "watch",
        cmd_watch,
        "live display: mode, attitude, position, faults, link, rtf",
        "quadftc gcs watch --duration 10",
        "quadftc gcs watch --all                   # every vehicle sending to 14550",
        "quadftc gcs watch --url zenoh://tcp/127.0.0.1:7447 --all   # every Zenoh vehicle",
    )
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--rate", type=float, default=5.0, help="refreshes per second")
    p.add_argument(
        "--all",
        action="store_true",
        help="every vehicle, one line each: all that send to the udp:// port (by system id, as "
        "QGC sees a PX4 fleet) or all of a Zenoh session (with liveliness)",
    )
    p.add_argument(
        "--rerun", nargs="?", const="", metavar="FILE.rrd",
        help="also stream to Rerun's viewer, or to FILE.rrd (pip install 'quadftc[rerun]')",
    )  # fmt: skip
    p.add_argument("--rerun-web", action="store_true", help="serve Rerun's web viewer locally")
    p.add_argument("--rerun-web-port", type=int, help=f"its port (default {WEB_PORT})")
    add("arm", cmd_arm, "arm", "quadftc gcs arm")
    p = add(
        "disarm",
        cmd_disarm,
        "disarm (on the ground)",
        "quadftc gcs disarm",
        "quadftc gcs disarm --force   # in the air: the motors stop",
    )
    p.add_argument("--force", action="store_true", help="disarm in the air (motors off)")
    p = add(
        "takeoff",
        cmd_takeoff,
        "arm if needed and take off (AUTO.TAKEOFF)",
        "quadftc gcs takeoff --alt 2 --wait",
    )
    p.add_argument("--alt", type=float, help="height above home [m] (default MIS_TAKEOFF_ALT)")
    p.add_argument("--no-arm", action="store_true", help="do not arm first")
    p.add_argument("--wait", action="store_true", help="return at altitude")
    p = add("land", cmd_land, "land here (AUTO.LAND)", "quadftc gcs land --wait")
    p.add_argument("--wait", action="store_true", help="return once landed and disarmed")
    add("hold", cmd_hold, "hold position (AUTO.LOITER)", "quadftc gcs hold")
    p = add(
        "mode",
        cmd_mode,
        "switch to a PX4 mode (POSCTL, AUTO.LOITER, AUTO.RTL, ...)",
        "quadftc gcs mode AUTO.RTL",
    )
    p.add_argument("name", help="PX4 mode name, e.g. POSCTL, AUTO.LOITER, AUTO.RTL, OFFBOARD")
    p = add(
        "fly",
        Lazy("ground_station.gcs.fly", "cmd_fly"),
        "fly a [reference] TOML (offboard setpoints) or a waypoints file (a mission)",
        "quadftc gcs fly scenarios/paper/s1_wind.toml --duration 20 --watch",
        "quadftc gcs fly mission.toml --wait        # a waypoints file (docs/ground_station.md)",
    )
    p.add_argument("file", help="scenario-style TOML with [reference], or a waypoints file")
    p.add_argument("--speed", type=float, help="mission mean speed [m/s] (default MPC_XY_CRUISE)")
    p.add_argument("--duration", type=float, help="reference: simulated seconds to follow")
    p.add_argument("--rate", type=float, default=20.0, help="setpoints per simulated second")
    p.add_argument("--wait", action="store_true", help="mission: return when it is over")
    p.add_argument("--watch", action="store_true", help="reference: live display while flying")
    p = add(
        "inject",
        cmd_inject,
        "inject a fault segment (QFTC_FAULT_INJECT)",
        "quadftc gcs inject fa4 bias --value 2.0",
        "quadftc gcs inject fs1 noise --std 0.05 --hold 0.05 --duration 5",
        "quadftc gcs inject fa1 loe --fraction 0.3 --start 10",
    )
    p.add_argument("channel", help="fa1..fa4 (actuators) or fs1..fs6 (sensors)")
    p.add_argument("type", help="fault type: " + ", ".join(FAULT_TYPES))
    for name, h in (
        ("--value", "bias / stuck value"),
        ("--fraction", "loss of effectiveness in [0, 1]"),
        ("--rate", "drift rate per second"),
        ("--amplitude", "weierstrass amplitude"),
        ("--mean", "noise mean"),
        ("--std", "noise standard deviation"),
        ("--hold", "noise sample hold [s]"),
        ("--start", "onset, simulation time [s] (default now)"),
        ("--duration", "duration [s] (default no end)"),
    ):
        p.add_argument(name, type=float, help=h)
    p.add_argument("--units", choices=("acceleration", "input"), help="actuator fault units")
    p.add_argument("--time-origin", choices=("onset", "run_start"), help="drift time origin")
    p = add(
        "clear",
        cmd_clear,
        "end the fault segments of one channel or all",
        "quadftc gcs clear fa4",
        "quadftc gcs clear             # every channel",
    )
    p.add_argument("channel", nargs="?", help="fa1..fs6 (default all)")
    p = add(
        "params",
        cmd_params,
        "list, get or set parameters",
        "quadftc gcs params list",
        "quadftc gcs params get MIS_TAKEOFF_ALT",
        "quadftc gcs params set QFTC_PHI_K 2.5",
    )
    p.add_argument(
        "op", choices=("list", "get", "set"), help="list every parameter, get or set one"
    )
    p.add_argument("name", nargs="?", help="the parameter's name (get, set), e.g. QFTC_PHI_K")
    p.add_argument("value", nargs="?", help="the new value (set), a number")
    p.add_argument("--json", action="store_true", help="list: one JSON object")
    p = add(
        "record",
        cmd_record,
        "record the link to a .tlog",
        "quadftc gcs record flight.tlog --duration 30",
    )
    p.add_argument("file", help="output .tlog")
    p.add_argument("--duration", type=float, help="seconds to record (default until Ctrl-C)")
    p.add_argument("--watch", action="store_true", help="live display while recording")
    p = add(
        "replay",
        cmd_replay,
        "plot a recorded .tlog: tracking, estimates, inputs (no vehicle needed)",
        "quadftc gcs replay flight.tlog --out figures",
        connect=False,
    )
    p.add_argument("tlog", help="a .tlog (ours, the vehicle's, or QGC's)")
    p.add_argument("--out", help="figure folder (default: the tlog's name without .tlog)")
    g = p.add_argument_group("the recording")
    g.add_argument("--sysid", type=int, default=1, help="the vehicle's MAVLink system id")
    g.add_argument("--signing-key", metavar="FILE", help="its MAVLink 2 signing key, if signed")


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ground_station.gcs ACTION ...`` (the same as ``quadftc gcs ACTION ...``)."""
    ap = Parser(prog="quadftc")
    sub = ap.add_subparsers(dest="cmd", required=True)
    configure_gcs_parser(sub)
    args = ap.parse_args(["gcs", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args))
