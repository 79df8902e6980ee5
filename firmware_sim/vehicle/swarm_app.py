"""``quadftc swarm``: its flags, their checks and the process around a
:class:`~firmware_sim.vehicle.swarm.Swarm` (docs/swarm.md).

Every flag is checked, every scenario loaded and every port bound before any vehicle flies; a
bad one exits 2 with a message naming it.
"""

from __future__ import annotations

import glob
import math
import os
import signal
import sys
from pathlib import Path
from typing import Any

from firmware_sim.config.errors import ConfigError
from firmware_sim.config.scenario import Scenario, load_scenario
from firmware_sim.config.seeds import parse_seeds
from firmware_sim.vehicle.config import (
    DEFAULT_HOME,
    LOGIC_EVERY_CHOICES,
    add_zenoh_flags,
    default_scenario,
    parse_home,
    parse_hostport,
    parse_speed,
)
from firmware_sim.vehicle.swarm import (
    LOW_RATE_HZ,
    SWARM_LOGIC_EVERY,
    Swarm,
    SwarmConfig,
    members_for,
)
from link.px4_ports import (
    API_BIND_BASE,
    API_PORT,
    GCS_BIND_BASE,
    GCS_PORT,
)

#: ``--logic-hz`` choices: the kernel's 1 kHz over each of LOGIC_EVERY_CHOICES
LOGIC_HZ_CHOICES = tuple(1000 // n for n in LOGIC_EVERY_CHOICES)


def configure_swarm_parser(p: Any) -> None:
    """Add the ``quadftc swarm`` options to an argparse parser."""
    p.add_argument("--count", type=int, required=True, metavar="N", help="how many vehicles")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--scenario", help="one scenario TOML for every vehicle")
    which.add_argument(
        "--scenarios",
        nargs="+",
        metavar="FILE|DIR|GLOB",
        help="scenario files (a folder: its *.toml; a glob in quotes): vehicle i flies the "
        "i-th, cyclically, in sorted order",
    )
    p.add_argument(
        "--seeds",
        help='one seed per vehicle: "A-B" or "0,3,5-7" (default: the scenario\'s seed + i)',
    )
    p.add_argument(
        "--first-instance",
        type=int,
        default=0,
        metavar="B",
        help=f"vehicle i is PX4 SITL instance B+i: system id B+i+1, the GCS link binds "
        f"{GCS_BIND_BASE}+B+i, the API link binds {API_BIND_BASE}+B+i and sends to "
        f"{API_PORT}+B+i (default 0)",
    )
    p.add_argument("--speed", default="1", help="1 (real time), a factor, or max")
    p.add_argument(
        "--gcs-udp", help=f"every GCS link sends to HOST:PORT (default 127.0.0.1:{GCS_PORT})"
    )
    p.add_argument(
        "--api-udp-base",
        metavar="HOST:PORT",
        help="vehicle i's API link sends to PORT+i (default PX4's: 14540+instance, 14549 from "
        "instance 10), e.g. one MAVSDK per vehicle on a free range",
    )
    p.add_argument("--bind-host", default="127.0.0.1", help="host to bind (default 127.0.0.1)")
    p.add_argument("--no-api", action="store_true", help="no API links")
    p.add_argument("--log", metavar="DIR", help="each vehicle's logs in DIR/vehicle-<sysid>")
    p.add_argument(
        "--scripted",
        action="store_true",
        help="every vehicle flies its scenario's own reference from t = 0, armed (as batch mode)",
    )
    p.add_argument("--duration", type=float, default=None, help="stop after this sim time [s]")
    p.add_argument(
        "--logic-hz",
        type=int,
        choices=LOGIC_HZ_CHOICES,
        default=1000 // SWARM_LOGIC_EVERY,
        help="rate of each vehicle's modes, failsafes and telemetry [Hz of simulation time]; "
        f"the kernel always steps at 1 kHz (default {1000 // SWARM_LOGIC_EVERY})",
    )
    p.add_argument(
        "--low-rate",
        action="store_true",
        help=f"send every stream faster than {LOW_RATE_HZ:g} Hz at {LOW_RATE_HZ:g} Hz "
        "(for large swarms; QFTC_SR_* parameters raise one again)",
    )
    p.add_argument("--home", default=None, help="LAT,LON,ALT of the local origin (deg, deg, m)")
    add_zenoh_flags(
        p,
        mode_default="client",
        listen_help="refused: the vehicles cannot all listen on one endpoint; run quadftc "
        "router there and use --zenoh-connect",
        connect_help="also serve each vehicle over Zenoh, its own session connecting to "
        "ENDPOINT (a router: quadftc router); repeatable",
    )
    p.add_argument(
        "--stats",
        metavar="FILE",
        help="append the loop's figures as JSON lines: each second's and the whole run's, with "
        "the resident memory",
    )


def scenario_files(patterns: list[str]) -> list[Path]:
    """The files that ``--scenarios`` names: each pattern a file, a folder (its ``*.toml``) or
    a glob; sorted within each pattern. Raises ValueError naming a pattern that matches none."""
    out: list[Path] = []
    for pat in patterns:
        path = Path(pat)
        if path.is_dir():
            found = sorted(path.glob("*.toml"))
        elif path.is_file():
            found = [path]
        else:
            found = sorted(Path(f) for f in glob.glob(pat) if Path(f).is_file())
        if not found:
            raise ValueError(f"--scenarios {pat}: matches no scenario file")
        out.extend(found)
    return out


def config_from_args(args: Any) -> SwarmConfig:
    """A :class:`SwarmConfig` from parsed arguments; raises ValueError or ConfigError naming
    the flag or the scenario file (and its key) that is wrong."""
    if args.zenoh:
        raise ValueError(
            f"--zenoh {args.zenoh[0]}: a swarm's vehicles cannot all listen on one endpoint; run "
            f"`quadftc router --listen {args.zenoh[0]}` and pass --zenoh-connect {args.zenoh[0]}"
        )
    scenarios: list[Scenario]
    if args.scenarios:
        scenarios = [load_scenario(f) for f in scenario_files(args.scenarios)]
    elif args.scenario:
        scenarios = [load_scenario(args.scenario)]
    else:
        scenarios = [default_scenario()]
    seeds = parse_seeds(args.seeds) if args.seeds else None
    home = parse_home(args.home) if args.home else DEFAULT_HOME
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise ValueError(f"--duration {args.duration}: expected a finite time > 0 [s]")
    if args.stats:  # appended to as the swarm flies: refused now rather than then
        with open(args.stats, "a", encoding="utf-8"):
            pass
    return SwarmConfig(
        members=members_for(scenarios, args.count, seeds, args.first_instance),
        speed=parse_speed(args.speed),
        gcs_udp=_hostport("--gcs-udp", args.gcs_udp or f"127.0.0.1:{GCS_PORT}"),
        bind_host=args.bind_host,
        api=not args.no_api,
        api_udp_base=_hostport("--api-udp-base", args.api_udp_base) if args.api_udp_base else None,
        log_dir=Path(args.log) if args.log else None,
        scripted=args.scripted,
        max_sim_s=args.duration,
        logic_every=1000 // args.logic_hz,
        low_rate=args.low_rate,
        home=home,
        stats_path=Path(args.stats) if args.stats else None,
        zenoh_connect=tuple(args.zenoh_connect),
        zenoh_mode=args.zenoh_mode,
        zenoh_config=args.zenoh_config,
    )


def _hostport(flag: str, text: str) -> tuple[str, int]:
    try:
        return parse_hostport(text)
    except ValueError:
        raise ValueError(f"{flag} {text!r}: expected HOST:PORT, a port 0..65535") from None


def run_swarm(args: Any) -> int:
    """Run ``quadftc swarm`` until SIGINT/SIGTERM (or ``--duration``). Returns 0, or 2 for bad
    input, a log folder that cannot be written or ports that cannot be bound."""
    # the multi-core kernel's OpenMP threads sleep between the swarm's kernel calls instead of
    # spinning (a core burnt while idle); read when the threading layer loads, at the first
    # parallel call, which comes after this
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    try:
        cfg = config_from_args(args)
        swarm = Swarm(cfg)
    except (ValueError, ConfigError) as e:
        print(f"quadftc swarm: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        what = e.filename or args.log
        print(f"quadftc swarm: cannot write {what}: {e.strerror or e}", file=sys.stderr)
        return 2

    def stop(_sig: int, _frm: Any) -> None:
        swarm.stop_event.set()

    # restored on return: a caller in process (a test, a notebook) keeps its own handlers
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _fly(swarm, cfg)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)


def _fly(swarm: Swarm, cfg: SwarmConfig) -> int:
    """Open the links, print the start table, fly until stopped, print the summary."""
    try:
        lines = swarm.open()
    except OSError as e:
        print(f"quadftc swarm: {e}", file=sys.stderr)
        swarm.close()
        return 2
    n = len(swarm.vehicles)
    first = cfg.members[0].instance
    print(
        f"swarm of {n}: instances {first}..{first + n - 1} (system ids {first + 1}.."
        f"{first + n}), logic {1000 // cfg.logic_every} Hz, kernel 1 kHz, "
        f"{len(swarm.groups)} batch(es)",
        flush=True,
    )
    for line in lines if n <= 10 else [*lines[:3], f"... ({n - 6} more)", *lines[-3:]]:
        print(line, flush=True)
    try:
        swarm.run()
    finally:
        s = swarm.summary()
        swarm.close()
        print(
            f"stopped at t = {swarm.k * swarm.dt:.3f} s: {n} vehicles, rtf {s['rtf']:.4f}, "
            f"lateness p50 {s['lateness_p50_us']:.0f} us p99 {s['lateness_p99_us']:.0f} us max "
            f"{s['lateness_max_us']:.0f} us, overruns {s['overruns']}, cpu "
            f"{s['cpu_percent']:.1f} %",
            flush=True,
        )
    return 0
