"""The actions of ``quadftc gcs``: each connects (``--url``, ``--sysid``, ``--timeout``,
``--signing-key``, ``--impair``), does one thing and returns its exit code
(docs/ground_station.md, "Command line").

Exit codes: 0 success, 1 the vehicle refused a command, 2 bad input (a bad URL, fault spec,
file or value; the message names it), 3 timeout (the vehicle never answered).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from firmware_sim.model.fault_kinds import KIND_PARAMS
from ground_station.client import (
    DEFAULT_URL,
    GCS_COMPID,
    CommandRejected,
    ConnectionTimeout,
    FaultRejected,
    GroundStationError,
    MissionRejected,
    ParamNotFound,
    ParamRejected,
    Vehicle,
    fault_spec,
)
from ground_station.client.failure import REQUEST_DEFAULTS
from ground_station.data.rerun_defaults import LIVE_MESSAGES
from ground_station.gcs.display import (
    LiveDisplay,
    fleet_table,
    param_text,
    redraw,
    render_status,
)
from ground_station.gcs.fleet import open_fleet
from ground_station.lazy import Lazy

#: where a one-shot ``quadftc gcs`` command goes when another ground station holds
#: udp://127.0.0.1:14550: the vehicle's API port (PX4 SITL's 14580), from an ephemeral port
FALLBACK_URL = "udpout://127.0.0.1:14580"

EXIT_OK, EXIT_REFUSED, EXIT_BAD_INPUT, EXIT_TIMEOUT = 0, 1, 2, 3
#: the rooms only some actions need, imported when one runs (the figures and the Rerun view
#: import the lab and the kernel's types): every other action starts light
REPLAY_TLOG = Lazy("ground_station.gcs.replay", "replay_tlog")
RERUN_VIEW = Lazy("ground_station.data.rerun_view", "RerunView")
#: ``watch --rerun`` sends the telemetry it queued this often [s]: one column per entity per
#: send keeps the cost low (docs/benchmarks.md)
RERUN_FLUSH_S = 0.5


# ---- shared --------------------------------------------------------------------------------------
def read_key(path: str | None) -> bytes | None:
    """The MAVLink 2 signing key in ``path`` (64 hex digits or 32 raw bytes), None without."""
    if not path:
        return None
    raw = Path(path).read_bytes()
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except ValueError:
            pass
    if len(raw) == 32:
        return raw
    raise ValueError(f"--signing-key {path}: expected 64 hex digits or 32 raw bytes")


def _connect(args: argparse.Namespace, *, ready: bool = True) -> Vehicle:
    """Connect as ``--url`` says. Without ``--url``: bind udp://127.0.0.1:14550 as QGC does,
    or, when another ground station (``quadftc gcs watch``, QGC) holds that port, talk to the
    vehicle's API port from an ephemeral one (:data:`FALLBACK_URL`), as MAVSDK does."""
    kw = dict(
        sysid=args.sysid,
        timeout=args.timeout,
        signing_key=read_key(args.signing_key),
        impair=args.impair,
    )
    if args.url is not None:
        v = Vehicle.connect(args.url, **kw)
    else:
        try:
            v = Vehicle.connect(DEFAULT_URL, **kw)
        except OSError as e:
            if e.errno != errno.EADDRINUSE:
                raise
            print(f"{DEFAULT_URL} is in use (another ground station): using {FALLBACK_URL}",
                  file=sys.stderr)  # fmt: skip
            v = Vehicle.connect(FALLBACK_URL, **kw)
    if ready:
        try:
            v.wait_ready(args.timeout)
        except BaseException:
            v.close()
            raise
    return v


def run_action(args: argparse.Namespace, fn: Callable[[argparse.Namespace], int]) -> int:
    """Run one action; map errors to messages and exit codes."""
    try:
        return fn(args)
    except ConnectionTimeout as e:
        print(f"quadftc gcs: {e}", file=sys.stderr)
        return EXIT_TIMEOUT
    except ParamNotFound as e:
        print(f"quadftc gcs: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except TimeoutError as e:
        print(f"quadftc gcs: timeout: {e}", file=sys.stderr)
        return EXIT_TIMEOUT
    except FaultRejected as e:
        print(f"quadftc gcs: the vehicle rejected the fault: {e.reason}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (CommandRejected, ParamRejected, MissionRejected) as e:
        print(f"quadftc gcs: refused: {e}", file=sys.stderr)
        return EXIT_REFUSED
    except (ValueError, OSError, tomllib.TOMLDecodeError) as e:
        print(f"quadftc gcs: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except GroundStationError as e:
        print(f"quadftc gcs: {e}", file=sys.stderr)
        return EXIT_REFUSED
    except KeyboardInterrupt:
        return 130


# ---- status and watch ----------------------------------------------------------------------------
def cmd_status(args: argparse.Namespace) -> int:
    with _connect(args) as v:
        if v.latest("QFTC_LOOP_STATS") is None:
            with contextlib.suppress(TimeoutError):
                v.wait_message("QFTC_LOOP_STATS", timeout=min(args.timeout, 3.0))
        if args.json:
            print(
                json.dumps(
                    {
                        "sysid": v.sysid,
                        "mode": v.mode,
                        "armed": v.armed,
                        "t_sim_s": v.sim_time,
                        "position_ned": v.position_ned,
                        "target_ned": v.target_ned,
                        "attitude_frd": v.attitude_frd,
                        "fault_status": v.fault_status,
                        "fault_estimate": v.fault_estimate,
                        "fault_truth": v.fault_truth,
                        "loop_stats": v.loop_stats,
                        "link": v.link_quality(),
                    },
                    default=str,
                )
            )
        else:
            print("\n".join(render_status(v)))
    return EXIT_OK


def cmd_watch(args: argparse.Namespace) -> int:
    if args.all:
        return _watch_fleet(args)
    period = 1.0 / max(args.rate, 0.1)
    rerun_on = getattr(args, "rerun", None) is not None or getattr(args, "rerun_web", False)
    with _connect(args, ready=False) as v:
        view = queue = None
        if rerun_on:  # every message of the streams Rerun shows, drained between refreshes
            view = RERUN_VIEW(
                f"vehicle {args.sysid} at {args.url}",
                args.rerun or None,
                web=args.rerun_web,
                web_port=args.rerun_web_port,
                spawn=not args.rerun,
            )
            queue = v.connection.subscribe(*LIVE_MESSAGES)
            if view.web_url:
                print(f"Rerun web viewer: {view.web_url}", flush=True)
        disp = LiveDisplay()
        last_flush = time.monotonic()
        # --duration counts from here: waiting for a vehicle to start, or for Rerun to import
        # and open its sink (seconds), is not watching
        end = None if args.duration is None else last_flush + args.duration
        try:
            while end is None or time.monotonic() < end:
                disp.show(v)
                time.sleep(period)
                while queue is not None and not queue.empty():
                    view.log_message(queue.get_nowait())
                if view is not None and time.monotonic() - last_flush >= RERUN_FLUSH_S:
                    view.flush_live()
                    last_flush = time.monotonic()
        finally:
            if view is not None:
                v.connection.unsubscribe(queue)
                view.close()
    return EXIT_OK


def _watch_fleet(args: argparse.Namespace) -> int:
    """``watch --all``: every vehicle of a Zenoh session or that sends to a UDP port, one line
    each (:mod:`ground_station.gcs.fleet`)."""
    fleet = open_fleet(args.url or DEFAULT_URL, GCS_COMPID)
    state: dict[str, dict[str, Any]] = {}
    gone_at: dict[str, float] = {}
    out = sys.stdout
    tty = out.isatty()
    end = None if args.duration is None else time.monotonic() + args.duration
    last_draw = 0.0
    last_plain = 0.0
    try:
        while end is None or time.monotonic() < end:
            present = fleet.poll(state, 0.05)
            for vid in state:
                if vid not in present:
                    gone_at.setdefault(vid, time.monotonic())
                else:
                    gone_at.pop(vid, None)
            now = time.monotonic()
            if now - last_draw < 0.2:
                continue
            last_draw = now
            rows = fleet_table(state, present, gone_at, now)
            if tty:
                redraw(out, rows)
            elif now - last_plain >= 1.0:
                last_plain = now
                out.write("\n".join(rows) + "\n")
                out.flush()
    finally:
        fleet.close()
    return EXIT_OK


# ---- commands ------------------------------------------------------------------------------------
def cmd_arm(args: argparse.Namespace) -> int:
    with _connect(args) as v:
        v.arm(timeout=args.timeout)
        print("armed")
    return EXIT_OK


def cmd_disarm(args: argparse.Namespace) -> int:
    with _connect(args) as v:
        v.disarm(force=args.force, timeout=args.timeout)
        print("disarmed")
    return EXIT_OK


def cmd_takeoff(args: argparse.Namespace) -> int:
    with _connect(args) as v:
        if v.armed is False and not args.no_arm:
            v.arm(timeout=args.timeout)
        v.takeoff(args.alt, timeout=args.timeout)
        print(f"taking off to {args.alt if args.alt is not None else 'MIS_TAKEOFF_ALT'} m")
        if args.wait:
            v.wait_mode("AUTO.LOITER", timeout=120.0)
            print("at altitude")
    return EXIT_OK


def cmd_land(args: argparse.Namespace) -> int:
    with _connect(args) as v:
        v.land(timeout=args.timeout)
        print("landing")
        if args.wait:
            v.wait_disarmed(timeout=300.0)
            print("landed and disarmed")
    return EXIT_OK


def cmd_hold(args: argparse.Namespace) -> int:
    with _connect(args) as v:
        v.hold(timeout=args.timeout)
        print("holding (AUTO.LOITER)")
    return EXIT_OK


def cmd_mode(args: argparse.Namespace) -> int:
    with _connect(args) as v:
        v.set_mode(args.name, timeout=args.timeout)
        print(f"mode {v.mode}")
    return EXIT_OK


# ---- fly -----------------------------------------------------------------------------------------
# ---- faults --------------------------------------------------------------------------------------
#: the ``inject`` options that are fault parameters (fault_spec's names)
FAULT_OPTIONS = (
    "value",
    "fraction",
    "rate",
    "amplitude",
    "mean",
    "std",
    "hold",
    "start",
    "duration",
    "units",
    "time_origin",
)


def _fault_params(args: argparse.Namespace) -> dict[str, Any]:
    return {k: getattr(args, k) for k in FAULT_OPTIONS if getattr(args, k) is not None}


#: the ``inject`` option that carries each fault parameter of KIND_PARAMS (where it differs)
_PARAM_FLAGS = {"hold_s": "--hold", "time_origin": "--time-origin"}


def _missing_fault_options(kind: str, params: dict[str, Any]) -> list[str]:
    """The options a fault of ``kind`` needs that the command line did not give, e.g.
    ``["--value"]`` for a bias (unknown kinds: none; fault_spec names the kind)."""
    k = kind.strip().lower().replace("-", "_")
    given = {("hold_s" if n == "hold" else n) for n in params}
    defaults = REQUEST_DEFAULTS.get(k, {})
    return [
        _PARAM_FLAGS.get(name, f"--{name}")
        for name, (required, _) in KIND_PARAMS.get(k, {}).items()
        if required and name not in given and name not in defaults
    ]


def cmd_inject(args: argparse.Namespace) -> int:
    params = _fault_params(args)
    missing = _missing_fault_options(args.type, params)
    if missing:
        raise ValueError(f"inject {args.channel} {args.type}: needs {' and '.join(missing)}")
    fault_spec(args.channel, args.type, **params)  # bad spec: exit 2 before connecting
    with _connect(args) as v:
        seg = v.inject_fault(args.channel, args.type, timeout=args.timeout, **params)
        print(f"fault segment #{seg} injected on {args.channel}")
    return EXIT_OK


def cmd_clear(args: argparse.Namespace) -> int:
    if args.channel not in (None, "all"):
        fault_spec(args.channel, "stuck_hold")
    with _connect(args) as v:
        n = v.clear_faults(args.channel, timeout=args.timeout)
        print(f"cleared {n} fault segment(s) on {args.channel or 'all channels'}")
    return EXIT_OK


# ---- params --------------------------------------------------------------------------------------
def cmd_params(args: argparse.Namespace) -> int:
    with _connect(args, ready=False) as v:
        if args.op == "list":
            ps = v.params(timeout=args.timeout)
            if args.json:
                print(json.dumps(ps))
            else:
                for k, val in ps.items():
                    print(f"{k:18} {param_text(val)}")
        elif args.op == "get":
            if not args.name:
                raise ValueError("params get NAME: the parameter name is missing")
            print(param_text(v.param_get(args.name, timeout=args.timeout)))
        else:
            if not args.name or args.value is None:
                raise ValueError("params set NAME VALUE: name and value are needed")
            try:
                value = float(args.value)
            except ValueError:
                raise ValueError(
                    f"params set: VALUE must be a number, not {args.value!r}"
                ) from None
            print(param_text(v.param_set(args.name, value, timeout=args.timeout)))
    return EXIT_OK


# ---- record / replay -----------------------------------------------------------------------------
def cmd_record(args: argparse.Namespace) -> int:
    with _connect(args, ready=False) as v:
        path = v.record(args.file)
        print(f"recording to {path}" + (f" for {args.duration:g} s" if args.duration else ""))
        end = None if args.duration is None else time.monotonic() + args.duration
        disp = LiveDisplay() if args.watch else None
        try:
            while end is None or time.monotonic() < end:
                if disp is not None:
                    disp.show(v)
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
    print(f"wrote {path} ({path.stat().st_size} bytes)")
    return EXIT_OK


def cmd_replay(args: argparse.Namespace) -> int:
    p = Path(args.tlog)
    if not p.is_file():
        raise ValueError(f"{p}: no such .tlog file")
    out = Path(args.out) if args.out else p.with_suffix("")
    s = REPLAY_TLOG(p, out, sysid=args.sysid, signing_key=read_key(args.signing_key))
    if not s["messages"]:
        raise ValueError(f"{p}: no MAVLink messages from system {args.sysid}")
    for k, val in s.get("tracking_rmse_ned_m", {}).items():
        print(f"tracking RMSE {k.upper()} {val:.4f} m")
    for k, val in s.get("fe_rmse", {}).items():
        print(f"estimate RMSE {k} {val:.4g}")
    print(f"figures in {out}/")
    return EXIT_OK
