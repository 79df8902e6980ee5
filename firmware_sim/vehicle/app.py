"""The command line of the vehicle: ``quadftc vehicle`` and ``python -m firmware_sim`` (the same
program): its flags, the checks made before anything flies, and the run until SIGINT/SIGTERM.

The flags and what they do: docs/vehicle.md, "Starting it".
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
from pathlib import Path
from typing import Any

from firmware_sim.config.errors import ConfigError
from firmware_sim.config.scenario import load_scenario
from firmware_sim.sim.kernel import LOG_WIDTH
from firmware_sim.vehicle.config import (
    DEFAULT_HOME,
    VehicleConfig,
    add_zenoh_flags,
    parse_home,
    parse_hostport,
    parse_speed,
    read_signing_key,
)
from firmware_sim.vehicle.core import SimVehicle
from firmware_sim.vehicle.mavlink.node import MavNode
from firmware_sim.vehicle.statelog import STATE_EXTRA, write_block
from link.dialect import MAV_CMD_MISSION_START, MAV_SEVERITY_WARNING
from link.px4_ports import (
    API_BIND_BASE,
    API_PORT,
    GCS_BIND_BASE,
    GCS_PORT,
    MAX_INSTANCE,
    MAX_SYSID,
    SHARED_API_FROM,
    SHARED_API_PORT,
    instance_ports,
)

#: the one-line description of the program (``--help``)
DESCRIPTION = (
    "The real-time vehicle: the batch stepper flown tick by tick at 1 kHz with PX4-like flight "
    "modes."
)


def configure_parser(p: Any) -> None:
    """Add the ``quadftc vehicle`` options to an argparse parser."""
    p.add_argument("--scenario", help="scenario TOML (default: hover at the origin, no wind)")
    p.add_argument("--seed", type=int, help="seed (default: the scenario's)")
    p.add_argument("--speed", default="1", help="1 (real time), a factor, or max")
    p.add_argument(
        "-i",
        "--instance",
        type=int,
        default=0,
        metavar="N",
        help=f"PX4 SITL instance N (as px4 -i N; 0..{MAX_INSTANCE}): system id N+1, the GCS link "
        f"binds {GCS_BIND_BASE}+N, the API link binds {API_BIND_BASE}+N and sends to "
        f"{API_PORT}+N ({SHARED_API_PORT} from N = {SHARED_API_FROM}); the flags below override",
    )
    p.add_argument("--sysid", type=int, help="MAVLink system id (default: instance + 1)")
    p.add_argument("--gcs-udp", help=f"GCS link sends to HOST:PORT (default 127.0.0.1:{GCS_PORT})")
    p.add_argument("--api-udp", help="API link sends to HOST:PORT (default: the instance's)")
    p.add_argument("--bind-gcs", help="GCS link binds [HOST:]PORT (default: the instance's)")
    p.add_argument("--bind-api", help="API link binds [HOST:]PORT (default: the instance's)")
    p.add_argument("--bind-host", default="127.0.0.1", help="host to bind (default 127.0.0.1)")
    p.add_argument("--no-api", action="store_true", help="no API link")
    p.add_argument("--log", metavar="DIR", help="write vehicle.tlog, state.bin, events.jsonl")
    p.add_argument(
        "--ulog", action="store_true", help="with --log: also write state.ulg (ULog) as it flies"
    )
    p.add_argument("--signing-key", metavar="FILE", help="require MAVLink 2 signing (32-byte key)")
    p.add_argument("--home", default=None, help="LAT,LON,ALT of the local origin (deg, deg, m)")
    p.add_argument(
        "--scripted",
        action="store_true",
        help="fly the scenario's own reference from t = 0, armed (as batch mode)",
    )
    p.add_argument(
        "--start-paused",
        action="store_true",
        help="with --scripted: hold at t = 0 until MAV_CMD_MISSION_START "
        f"({MAV_CMD_MISSION_START}), e.g. to inject faults due at t = 0 first",
    )
    p.add_argument("--duration", type=float, default=None, help="stop after this sim time [s]")
    add_zenoh_flags(
        p,
        mode_default="peer",
        listen_help="also serve MAVLink over Zenoh, listening on ENDPOINT (e.g. "
        "tcp/127.0.0.1:7447); repeatable",
        connect_help="also serve MAVLink over Zenoh, connecting to ENDPOINT (a peer or, with "
        "--zenoh-mode client, a router); repeatable",
    )
    p.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="run the loop with SCHED_FIFO priority N (1..99; needs root)",
    )


def config_from_args(args: Any) -> VehicleConfig:
    """A :class:`VehicleConfig` from parsed arguments (raises ValueError / ConfigError)."""
    if getattr(args, "start_paused", False) and not args.scripted:
        raise ValueError("--start-paused: needs --scripted (only a scripted flight can wait)")
    home = parse_home(args.home) if args.home else DEFAULT_HOME
    ports = instance_ports(getattr(args, "instance", 0))
    if args.sysid is not None and not 1 <= args.sysid <= MAX_SYSID:
        raise ValueError(f"--sysid {args.sysid}: expected 1..{MAX_SYSID} (PX4's MAV_SYS_ID range)")
    return VehicleConfig(
        scenario=load_scenario(args.scenario) if args.scenario else None,
        seed=args.seed,
        speed=parse_speed(args.speed),
        sysid=ports.sysid if args.sysid is None else args.sysid,
        gcs_udp=parse_hostport(args.gcs_udp or f"127.0.0.1:{ports.gcs_remote}"),
        api_udp=None
        if args.no_api
        else parse_hostport(args.api_udp or f"127.0.0.1:{ports.api_remote}"),
        bind_gcs=parse_hostport(args.bind_gcs or str(ports.gcs_bind), args.bind_host),
        bind_api=None
        if args.no_api
        else parse_hostport(args.bind_api or str(ports.api_bind), args.bind_host),
        log_dir=Path(args.log) if args.log else None,
        ulog=bool(getattr(args, "ulog", False)),
        signing_key=read_signing_key(args.signing_key) if args.signing_key else None,
        home=home,
        scripted=args.scripted,
        start_paused=bool(getattr(args, "start_paused", False)),
        max_sim_s=args.duration,
        rt_priority=args.rt_priority,
        zenoh_listen=tuple(getattr(args, "zenoh", None) or ()),
        zenoh_connect=tuple(getattr(args, "zenoh_connect", None) or ()),
        zenoh_mode=getattr(args, "zenoh_mode", "peer"),
        zenoh_config=getattr(args, "zenoh_config", None),
    )


#: the start-up write test of the log folder [bytes]: a folder with less room fails at once
LOG_PROBE_BYTES = 64 * 1024


def check_log_dir(d: Path, bytes_per_s: float = 0.0) -> str:
    """Check at start that the log folder ``d`` can be written: create it (and its parents),
    write and sync :data:`LOG_PROBE_BYTES` to a probe file and remove it. Raises OSError with
    a message naming the folder when it cannot be written (not a folder, no permission, read-only
    or full disk). Returns a warning ("" if none) when the free space holds less than a minute
    of logs at ``bytes_per_s``."""
    d = Path(d)
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".qftc-write-test-{os.getpid()}"
        try:
            with open(probe, "wb", buffering=0) as fh:
                write_block(fh, b"\0" * LOG_PROBE_BYTES)
                os.fsync(fh.fileno())
        finally:
            with contextlib.suppress(OSError):
                probe.unlink()
        st = os.statvfs(d)
    except OSError as e:
        why = e.strerror or str(e)
        raise OSError(e.errno, f"cannot write the log folder {d}: {why}") from e
    free = st.f_bavail * st.f_frsize
    if bytes_per_s > 0 and free < 60.0 * bytes_per_s:
        return (
            f"log folder {d}: only {free / 1e6:.1f} MB free, about {free / bytes_per_s:.0f} s "
            "of logs; writes that fail later are reported and skipped"
        )
    return ""


def run(args: Any) -> int:
    """Run ``quadftc vehicle`` until SIGINT/SIGTERM. Returns the exit code (0, or 2 for bad
    input, an unwritable log folder or ports that cannot be bound)."""
    try:
        cfg = config_from_args(args)
    except (ValueError, OSError, ConfigError) as e:
        print(f"quadftc vehicle: {e}", file=sys.stderr)
        return 2
    low_space = ""
    if cfg.log_dir is not None:
        # state.bin alone: (LOG_WIDTH + 4) float64 per 1 ms tick, times the speed factor
        # (--speed max: about 10x on a typical machine) [bytes/s of wall time]
        rate = (LOG_WIDTH + len(STATE_EXTRA)) * 8 * 1000.0 * (cfg.speed or 10.0)
        try:
            low_space = check_log_dir(cfg.log_dir, rate)
        except OSError as e:
            print(f"quadftc vehicle: {e.strerror or e}", file=sys.stderr)
            return 2
    try:
        veh = SimVehicle(cfg)
    except OSError as e:  # a log file that cannot be created or written (after the probe)
        where = f"the log folder {cfg.log_dir}" if cfg.log_dir is not None else "start"
        print(f"quadftc vehicle: cannot write {where}: {e}", file=sys.stderr)
        return 2
    if low_space:
        print(f"quadftc vehicle: warning: {low_space}", file=sys.stderr, flush=True)
        veh.say(MAV_SEVERITY_WARNING, "Low disk space for logs")
        veh.event("log_low_space", message=low_space)

    def stop(_sig: int, _frm: Any) -> None:
        veh.stop_event.set()

    # before the links open: a SIGTERM while Zenoh starts still ends in veh.close(); restored on
    # return, so that a caller in process (a test, a notebook) keeps its own Ctrl-C
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _fly(veh)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)


def _fly(veh: SimVehicle) -> int:
    """Open the links, print the ports, fly until stopped, print the summary."""
    try:
        node = MavNode(veh)  # UDP sockets, then the Zenoh session (this process never forks)
    except (OSError, ValueError) as e:
        what = "cannot open Zenoh" if "Zenoh" in str(e) else "cannot bind"
        print(f"quadftc vehicle: {what}: {e}", file=sys.stderr)
        veh.close()
        return 2
    veh.attach_node(node)
    print(node.describe_ports(), flush=True)
    try:
        veh.run()
    finally:
        s = veh.stats.summary(veh.sim.k, veh.dt)
        veh.close()
        print(
            f"stopped at t = {veh.t:.3f} s: rtf {s['rtf']:.4f}, lateness p50 "
            f"{s['lateness_p50_us']:.0f} us p99 {s['lateness_p99_us']:.0f} us max "
            f"{s['lateness_max_us']:.0f} us, overruns {s['overruns']}, cpu "
            f"{s['cpu_percent']:.1f} %",
            flush=True,
        )
    return 0


def add_vehicle_parser(subparsers: Any) -> Any:
    """Register ``quadftc vehicle`` on an argparse subparsers object; the handler is ``run``
    (set as ``func``)."""
    p = subparsers.add_parser("vehicle", help="run the real-time MAVLink vehicle")
    configure_parser(p)
    p.set_defaults(func=run)
    return p


def main(argv: list[str] | None = None) -> int:
    """``python -m firmware_sim``: parse ``argv`` (default: the command line) and :func:`run`."""
    p = argparse.ArgumentParser(prog="python -m firmware_sim", description=DESCRIPTION)
    configure_parser(p)
    return run(p.parse_args(argv))
