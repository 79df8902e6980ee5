"""What ``quadftc vehicle`` is configured with: :class:`VehicleConfig` and the parsers of its
pieces (``--speed``, ``HOST:PORT``, the signing key file, the default scenario).

The flags themselves are in :mod:`firmware_sim.vehicle.app`; docs/vehicle.md, "Starting it".
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path

from firmware_sim.config.scenario import Scenario, parse_scenario
from link.px4_ports import instance_ports

#: default home when --home is not given: PX4 SITL's (Zurich) [deg, deg, m AMSL]
DEFAULT_HOME = (47.397742, 8.545594, 488.0)
_INSTANCE_0 = instance_ports(0)
#: the allowed ``logic_every`` values: the divisors of 10 and the multiples of 10 that divide
#: 100, so that the logic's every-10-ticks and every-100-ticks duties (battery, fault
#: announcements, geofence, link failsafes) fall on logic ticks (1 kHz .. 20 Hz)
LOGIC_EVERY_CHOICES = (1, 2, 5, 10, 20, 50)
#: a Zenoh session's modes (``--zenoh-mode``)
ZENOH_MODES = ("peer", "client")


def parse_speed(s: str | float) -> float:
    """``--speed``: "1", a factor > 0, or "max" (returned as 0.0 = as fast as possible)."""
    if isinstance(s, str) and s.strip().lower() == "max":
        return 0.0
    try:
        v = float(s)
    except ValueError:
        v = math.nan
    if not (v > 0 and math.isfinite(v)):
        raise ValueError(f"--speed: got {s!r}; expected a factor > 0 (1 = real time) or 'max'")
    return v


def parse_hostport(s: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """ "HOST:PORT" or "PORT" -> (host, port)."""
    s = str(s)
    host, _, port = s.rpartition(":")
    p = int(port)
    if not 0 <= p <= 65535:
        raise ValueError(f"port {p} out of range")
    return (host or default_host), p


def add_zenoh_flags(
    p: argparse.ArgumentParser, *, mode_default: str, listen_help: str, connect_help: str
) -> None:
    """The Zenoh flags of ``quadftc vehicle`` and ``quadftc swarm``: ``--zenoh ENDPOINT``
    (listen), ``--zenoh-connect ENDPOINT`` (both repeatable), ``--zenoh-mode`` (peer or client,
    default ``mode_default``) and ``--zenoh-config FILE``; each command says what listening and
    connecting do for it."""
    p.add_argument("--zenoh", action="append", default=[], metavar="ENDPOINT", help=listen_help)
    p.add_argument(
        "--zenoh-connect", action="append", default=[], metavar="ENDPOINT", help=connect_help
    )
    p.add_argument(
        "--zenoh-mode",
        choices=ZENOH_MODES,
        default=mode_default,
        help=f"Zenoh session mode: peer, or client towards a router (default {mode_default})",
    )
    p.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="json5 Zenoh config loaded first (TLS, transport/auth/usrpwd, ...)",
    )


def parse_home(text: str) -> tuple[float, float, float]:
    """``--home``: "LAT,LON,ALT" [deg, deg, m AMSL] -> a tuple; ValueError naming it otherwise."""
    try:
        parts = [float(v) for v in str(text).split(",")]
    except ValueError:
        parts = []
    if len(parts) != 3 or not all(math.isfinite(v) for v in parts):
        raise ValueError(f"--home {text!r}: expected LAT,LON,ALT (deg, deg, m)")
    return parts[0], parts[1], parts[2]


def read_signing_key(path: str | Path) -> bytes:
    """A 32-byte MAVLink 2 signing key from a file holding 64 hex digits or 32 raw bytes."""
    raw = Path(path).read_bytes()
    txt = raw.strip()
    try:
        if len(txt) == 64:
            return bytes.fromhex(txt.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        pass
    if len(raw) == 32:
        return raw
    raise ValueError(f"{path}: expected 64 hex digits or 32 raw bytes (got {len(raw)} bytes)")


def default_scenario() -> Scenario:
    """The scenario used when none is given: hover at the origin, no wind, ABSMC + NUIO."""
    return parse_scenario(
        {
            "name": "vehicle-default",
            "duration_s": 60.0,
            "reference": {"type": "hover", "position": [0.0, 0.0, 0.0]},
            "controller": {"type": "absmc"},
            "observer": {"type": "nuio"},
        },
        "<vehicle default>",
    )


@dataclass
class VehicleConfig:
    """Everything ``quadftc vehicle`` takes. Ports: the GCS link binds ``bind_gcs`` and sends to
    ``gcs_udp``; the API link binds ``bind_api`` and sends to ``api_udp`` (PX4 SITL's layout; the
    defaults are instance 0's, :func:`link.px4_ports.instance_ports`).
    A port of 0 binds an ephemeral port; ``None`` disables that link."""

    scenario: Scenario | None = None
    seed: int | None = None
    speed: float = 1.0
    sysid: int = _INSTANCE_0.sysid
    gcs_udp: tuple[str, int] | None = ("127.0.0.1", _INSTANCE_0.gcs_remote)
    api_udp: tuple[str, int] | None = ("127.0.0.1", _INSTANCE_0.api_remote)
    bind_gcs: tuple[str, int] | None = ("127.0.0.1", _INSTANCE_0.gcs_bind)
    bind_api: tuple[str, int] | None = ("127.0.0.1", _INSTANCE_0.api_bind)
    log_dir: Path | None = None
    #: with ``log_dir``: also write the state log as ULog (``state.ulg``) as the vehicle flies
    ulog: bool = False
    signing_key: bytes | None = field(default=None, repr=False)
    home: tuple[float, float, float] = DEFAULT_HOME
    #: fly the scenario's own reference from t = 0, armed, exactly as batch mode does (no ground)
    scripted: bool = False
    #: scripted mode only: hold at tick 0 (heartbeats continue) until MAV_CMD_MISSION_START, so a
    #: ground station can inject a whole fault schedule, onsets at t = 0 included, before it flies
    start_paused: bool = False
    #: stop after this much simulation time [s] (None: run until stopped)
    max_sim_s: float | None = None
    #: SCHED_FIFO priority for the loop's thread (0: the normal scheduler); needs root/CAP_SYS_NICE
    rt_priority: int = 0
    #: Zenoh endpoints to listen on / connect to (``tcp/127.0.0.1:7447``); both empty: no Zenoh
    zenoh_listen: tuple[str, ...] = ()
    zenoh_connect: tuple[str, ...] = ()
    #: Zenoh session mode: "peer" or "client" (towards a router)
    zenoh_mode: str = "peer"
    #: a json5 Zenoh config loaded first (TLS, user/password, ...)
    zenoh_config: str | None = None
    #: the vehicle's logic (modes, failsafes, land detector, telemetry) runs every this many
    #: kernel ticks, which step in one call between (1: every tick; a swarm's vehicles: see
    #: :mod:`firmware_sim.vehicle.swarm`). One of :data:`LOGIC_EVERY_CHOICES`
    logic_every: int = 1
