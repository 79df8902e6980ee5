"""One small transport interface for the vehicle and the ground station, and URL parsing.

A :class:`Transport` moves *datagrams* of raw MAVLink frames (one datagram = one or more whole
frames) between one vehicle and its ground station(s). Two implementations:

* :class:`UdpTransport`: MAVLink over UDP, wrapping :class:`link.udp.UdpEndpoint` (PX4-style
  bind/send semantics, partner learning);
* :class:`link.zenoh_link.ZenohTransport`: MAVLink frames over Eclipse Zenoh on the keys
  ``quadftc/<vehicle>/mavlink/{up,down}``.

Either can be wrapped in :class:`link.impair.ImpairedTransport` (loss, delay, jitter,
duplication, reordering).

URLs (see :func:`open_transport`)::

    udp://127.0.0.1:14550                 gcs listens there (as QGC does); vehicle sends there
    udp://127.0.0.1:14550?bind=127.0.0.1:18570   vehicle: also fix its local port
    zenoh://tcp/127.0.0.1:7447            vehicle 1 (the default vehicle)
    zenoh://tcp/127.0.0.1:7447/3          vehicle 3
    zenoh://tcp/127.0.0.1:7447/3?mode=client&side=connect&config=FILE.json5&user=NAME

For Zenoh, the vehicle *listens* on the endpoint and the gcs *connects* to it by default
(``side=listen|connect`` overrides); ``mode=peer|client`` (default peer; use client towards a
router); ``config=FILE`` loads a json5 Zenoh config first (TLS, auth, ...), ``user=NAME``
sets ``transport/auth/usrpwd`` with the password from ``password=`` or the environment
variable ``QUADFTC_ZENOH_PASSWORD``; ``lease=MS`` sets ``transport/link/tx/lease``.
"""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable
from urllib.parse import parse_qs

from link.udp import Addr, UdpEndpoint

__all__ = [
    "RELIABLE_MSG_IDS",
    "Role",
    "Transport",
    "UdpTransport",
    "frames_reliable",
    "free_port",
    "is_reliable",
    "measure_latency",
    "open_transport",
    "parse_url",
    "start_router_process",
]

Role = Literal["vehicle", "gcs"]


@runtime_checkable
class Transport(Protocol):
    """What the vehicle and the ground station need from a link.

    ``send(data, reliable=...)``: send one datagram of whole MAVLink frames. ``reliable=True``
    for commands, acknowledgements, parameters and missions (Zenoh: BLOCK congestion control,
    never dropped by the sender), ``False`` for high-rate telemetry (Zenoh: DROP, the newest
    data wins under congestion). UDP ignores the flag. Never raises on network errors.

    ``recv_all(max_n)``: the datagrams received since the last call (at most ``max_n``),
    oldest first; never blocks.

    ``alive()``: whether the other side is believed present (see each implementation).

    ``stats``: counters (``sent``, ``received``, ``dropped``, ... per implementation).
    """

    stats: dict[str, Any]

    def send(self, data: bytes, *, reliable: bool = False) -> None: ...

    def recv_all(self, max_n: int = 1000) -> list[bytes]: ...

    def close(self) -> None: ...

    def alive(self) -> bool: ...


# ---- reliability classification ------------------------------------------------------------
def _reliable_ids() -> frozenset[int]:
    from link.mavlink import MSG_IDS, dialect

    mav = dialect()
    ids: set[int] = set()
    for name in dir(mav):
        if not name.startswith("MAVLINK_MSG_ID_"):
            continue
        msg = name[len("MAVLINK_MSG_ID_") :]
        if (
            msg in ("COMMAND_LONG", "COMMAND_INT", "COMMAND_ACK", "COMMAND_CANCEL")
            or msg in ("SETUP_SIGNING", "SET_MODE")
            or msg.startswith(("PARAM_", "MISSION_"))
        ) and msg not in ("MISSION_CURRENT", "MISSION_ITEM_REACHED"):
            ids.add(int(getattr(mav, name)))
    for msg in ("QFTC_FAULT_INJECT", "QFTC_FAULT_CLEAR", "QFTC_FAULT_ACK", "QFTC_SCENARIO_CHUNK"):
        ids.add(MSG_IDS[msg])
    return frozenset(ids)


#: MAVLink message ids sent with ``reliable=True``: COMMAND_LONG/INT/ACK/CANCEL, SET_MODE,
#: PARAM_*, MISSION_* (except the periodic MISSION_CURRENT and MISSION_ITEM_REACHED status),
#: QFTC_FAULT_INJECT/CLEAR/ACK, QFTC_SCENARIO_CHUNK (a run reset's upload) and SETUP_SIGNING.
RELIABLE_MSG_IDS: frozenset[int] = _reliable_ids()


def is_reliable(msg_id: int) -> bool:
    """True if a message of this id should be sent ``reliable=True`` (commands, acks, params,
    missions, fault injection, signing setup); False for telemetry."""
    return int(msg_id) in RELIABLE_MSG_IDS


def frames_reliable(data: bytes) -> bool:
    """True if any MAVLink frame in ``data`` carries a reliable message id (see
    :func:`is_reliable`). Unparseable data counts as reliable (never drop what we cannot
    classify)."""
    from link.mavlink import split_frames

    try:
        frames = split_frames(data)
    except ValueError:
        return True
    for f in frames:
        if f[0] == 0xFD and len(f) >= 10:
            msgid = f[7] | (f[8] << 8) | (f[9] << 16)
        elif len(f) >= 6:
            msgid = f[5]
        else:
            return True
        if msgid in RELIABLE_MSG_IDS:
            return True
    return False


# ---- UDP adapter ---------------------------------------------------------------------------
class UdpTransport:
    """:class:`Transport` over :class:`link.udp.UdpEndpoint`.

    Args:
        endpoint: an open endpoint (owned: closed by :meth:`close`).
        alive_timeout_s: :meth:`alive` is True while a datagram arrived within this time.

    ``stats`` is the endpoint's counters plus ``reliable_sent``.
    """

    def __init__(self, endpoint: UdpEndpoint, *, alive_timeout_s: float = 3.0) -> None:
        self.endpoint = endpoint
        self.alive_timeout_s = float(alive_timeout_s)
        self._last_rx: float | None = None
        self.stats: dict[str, Any] = endpoint.stats
        self.stats.setdefault("reliable_sent", 0)

    @classmethod
    def open(
        cls,
        bind: Addr = ("127.0.0.1", 0),
        remote: Addr | None = None,
        *,
        learn_partner: bool = True,
        alive_timeout_s: float = 3.0,
    ) -> UdpTransport:
        """Bind a new :class:`UdpEndpoint` and wrap it."""
        return cls(UdpEndpoint(bind, remote, learn_partner), alive_timeout_s=alive_timeout_s)

    def send(self, data: bytes, *, reliable: bool = False) -> None:
        """Send one datagram (``reliable`` is only counted: UDP has no congestion control)."""
        if reliable:
            self.stats["reliable_sent"] += 1
        self.endpoint.send(data)

    def recv_all(self, max_n: int = 1000) -> list[bytes]:
        """The waiting datagrams' payloads, oldest first (never blocks)."""
        out = [d for d, _ in self.endpoint.recv_all(max_n)]
        if out:
            self._last_rx = time.monotonic()
        return out

    def alive(self) -> bool:
        """True if a datagram arrived within ``alive_timeout_s``."""
        return self._last_rx is not None and (
            time.monotonic() - self._last_rx <= self.alive_timeout_s
        )

    def fileno(self) -> int:
        """The socket's descriptor (for ``select``)."""
        return self.endpoint.fileno()

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self.endpoint.closed

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self.endpoint.close()

    def __enter__(self) -> UdpTransport:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"UdpTransport({self.endpoint!r})"


# ---- URLs ----------------------------------------------------------------------------------
_ZENOH_PROTOS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "serial", "unixpipe")
_ZENOH_OPTS = {"mode", "side", "config", "user", "password", "lease", "vehicle"}
_UDP_OPTS = {"bind"}


def _hostport(text: str, url: str, what: str) -> Addr:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{url!r}: expected {what} as HOST:PORT (e.g. 127.0.0.1:14550)")
    host = host.strip("[]") or "127.0.0.1"
    return host, int(port)


def _options(query: str, allowed: set[str], url: str) -> dict[str, str]:
    opts: dict[str, str] = {}
    if not query:
        return opts
    try:
        parsed = parse_qs(query, keep_blank_values=True, strict_parsing=True)
    except ValueError:
        raise ValueError(
            f"{url!r}: cannot parse the options {query!r} (expected k=v&k=v)"
        ) from None
    for k, v in parsed.items():
        if k not in allowed:
            raise ValueError(
                f"{url!r}: unknown option {k!r}; expected one of {', '.join(sorted(allowed))}"
            )
        opts[k] = v[-1]
    return opts


def parse_url(url: str) -> dict[str, Any]:
    """Parse a transport URL into ``{"kind": "udp", "addr": (h, p), "bind": (h, p) | None}``
    or ``{"kind": "zenoh", "endpoint": "tcp/h:p", "vehicle": str | None, "options": {...}}``.
    Raises ValueError naming the URL and what was expected."""
    if not isinstance(url, str) or "://" not in url:
        raise ValueError(
            f"{url!r}: expected a URL udp://HOST:PORT or zenoh://PROTO/HOST:PORT[/VEHICLE]"
        )
    scheme, rest = url.split("://", 1)
    scheme = scheme.lower()
    rest, _, query = rest.partition("?")
    if scheme == "udp":
        opts = _options(query, _UDP_OPTS, url)
        if not rest or "/" in rest.rstrip("/"):
            raise ValueError(f"{url!r}: expected udp://HOST:PORT (e.g. udp://127.0.0.1:14550)")
        addr = _hostport(rest.rstrip("/"), url, "the address")
        bind = _hostport(opts["bind"], url, "bind=") if "bind" in opts else None
        return {"kind": "udp", "addr": addr, "bind": bind}
    if scheme == "zenoh":
        opts = _options(query, _ZENOH_OPTS, url)
        parts = [p for p in rest.split("/")]
        if len(parts) < 2 or parts[0] not in _ZENOH_PROTOS or not parts[1]:
            raise ValueError(
                f"{url!r}: expected zenoh://PROTO/ADDRESS[/VEHICLE] with PROTO one of "
                f"{', '.join(_ZENOH_PROTOS[:4])}, e.g. zenoh://tcp/127.0.0.1:7447/1"
            )
        if parts[0] in ("tcp", "udp", "tls", "quic"):
            _hostport(parts[1], url, "the Zenoh endpoint address")
        if len(parts) > 3 or (len(parts) == 3 and not parts[2]):
            raise ValueError(
                f"{url!r}: expected at most one VEHICLE segment after the endpoint, "
                "e.g. zenoh://tcp/127.0.0.1:7447/1"
            )
        vehicle = parts[2] if len(parts) == 3 else opts.get("vehicle")
        if vehicle is not None:
            _check_vehicle(vehicle, url)
        if opts.get("mode", "peer") not in ("peer", "client"):
            raise ValueError(f"{url!r}: mode must be peer or client, not {opts['mode']!r}")
        if opts.get("side", "listen") not in ("listen", "connect"):
            raise ValueError(f"{url!r}: side must be listen or connect, not {opts['side']!r}")
        if "lease" in opts and not opts["lease"].isdigit():
            raise ValueError(f"{url!r}: lease must be milliseconds, not {opts['lease']!r}")
        return {
            "kind": "zenoh",
            "endpoint": f"{parts[0]}/{parts[1]}",
            "vehicle": vehicle,
            "options": opts,
        }
    raise ValueError(
        f"{url!r}: unknown scheme {scheme!r}; expected udp://HOST:PORT or "
        "zenoh://PROTO/HOST:PORT[/VEHICLE]"
    )


def _check_vehicle(vehicle: str, url: str) -> None:
    if not vehicle or any(c in vehicle for c in "/*$?#") or vehicle != vehicle.strip():
        raise ValueError(
            f"{url!r}: bad vehicle name {vehicle!r} (expected a key chunk such as 1 or alpha)"
        )


def open_transport(
    url: str,
    *,
    role: Role,
    vehicle: str = "1",
    bind: Addr | None = None,
    impair: str | None = None,
    config_overrides: dict[str, Any] | None = None,
    **zenoh_kwargs: Any,
) -> Transport:
    """Open a transport from a URL.

    Args:
        url: ``udp://HOST:PORT`` or ``zenoh://PROTO/HOST:PORT[/VEHICLE][?options]``.
        role: ``"vehicle"`` or ``"gcs"``. UDP: the gcs binds HOST:PORT and learns its partner
            (as QGC does); the vehicle binds ``bind`` (or ``?bind=``, default 127.0.0.1 on a
            free port) and sends to HOST:PORT. Zenoh: the vehicle listens on the endpoint,
            the gcs connects to it (``?side=`` overrides).
        vehicle: the vehicle key chunk when the URL has none (a ``/VEHICLE`` in the URL wins).
            For a gcs, ``"*"`` subscribes to every vehicle (see ``ZenohTransport.send_to``).
        bind: UDP vehicle: the local address.
        impair: an impairment spec (``"loss=10%,delay=20ms"``, see
            :func:`link.impair.parse_impair`); wraps the result in ``ImpairedTransport``.
        config_overrides: Zenoh config keys to insert last.
        zenoh_kwargs: passed to :class:`link.zenoh_link.ZenohTransport`.

    Raises:
        ValueError: a bad URL, role or impairment spec (the message names it).
        OSError: a UDP port in use; ``link.zenoh_link.ZenohOpenError`` (a ConnectionError)
            when a Zenoh session cannot open.
    """
    if role not in ("vehicle", "gcs"):
        raise ValueError(f"role must be 'vehicle' or 'gcs', not {role!r}")
    spec = parse_url(url)
    impair_kw = None
    if impair:
        from link.impair import parse_impair

        impair_kw = parse_impair(impair)
    t: Transport
    if spec["kind"] == "udp":
        if role == "gcs":
            t = UdpTransport.open(spec["addr"], None, learn_partner=True)
        else:
            local = bind or spec["bind"] or ("127.0.0.1", 0)
            t = UdpTransport.open(local, spec["addr"], learn_partner=True)
    else:
        from link.zenoh_link import ZenohTransport

        opts = spec["options"]
        vid = spec["vehicle"] or vehicle
        if vid != "*":
            _check_vehicle(vid, url)
        side = opts.get("side", "listen" if role == "vehicle" else "connect")
        overrides: dict[str, Any] = {}
        if "user" in opts:
            pw = opts.get("password", os.environ.get("QUADFTC_ZENOH_PASSWORD"))
            if pw is None:
                raise ValueError(
                    f"{url!r}: user= given without password= or QUADFTC_ZENOH_PASSWORD"
                )
            overrides["transport/auth/usrpwd/user"] = opts["user"]
            overrides["transport/auth/usrpwd/password"] = pw
        if "lease" in opts:
            overrides["transport/link/tx/lease"] = int(opts["lease"])
        overrides.update(config_overrides or {})
        kw: dict[str, Any] = {
            "mode": opts.get("mode", "peer"),
            "config_file": opts.get("config"),
            "config_overrides": overrides,
        }
        kw[side] = [spec["endpoint"]]
        kw.update(zenoh_kwargs)
        t = ZenohTransport(role, vid, **kw)
    if impair_kw is not None:
        from link.impair import ImpairedTransport

        t = ImpairedTransport(t, **impair_kw)
    return t


# ---- latency measurement (benchmarks/link.py) ----------------------------------------------
def free_port() -> int:
    """A TCP/UDP port free on 127.0.0.1 right now (racy by nature; fine for tests)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_router_process(
    endpoint: str | None,
    *extra: str,
    timeout: float = 10.0,
    cwd: str | Path | None = None,
    cmd: list[str] | None = None,
) -> subprocess.Popen[str]:
    """Start ``python -m link.router --listen endpoint *extra`` (no ``--listen`` when
    ``endpoint`` is None; ``cmd`` replaces ``python -m link.router``, e.g. ``[python, "-m",
    "ground_station.cli", "router"]``) in ``cwd`` and wait for its ready line. The caller
    terminates it (``p.terminate(); p.wait()``). Raises RuntimeError if it does not come up
    within ``timeout``."""
    root = str(Path(__file__).resolve().parent.parent)
    env = dict(os.environ)
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    import tempfile

    err_file = tempfile.TemporaryFile(mode="w+")  # not a pipe: a chatty router never blocks
    argv = list(cmd or [sys.executable, "-m", "link.router"])
    argv += (["--listen", endpoint] if endpoint is not None else []) + list(extra)
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=err_file, text=True, env=env, cwd=cwd)
    ready: list[str] = []
    th = threading.Thread(target=lambda: ready.append(p.stdout.readline()), daemon=True)  # type: ignore[union-attr]
    th.start()
    th.join(timeout)
    if not ready or "listening" not in ready[0]:
        p.kill()
        p.wait(5)
        err_file.seek(0)
        err = err_file.read()
        err_file.close()
        raise RuntimeError(f"the router on {endpoint} did not start: {err.strip()[-500:]}")
    err_file.close()  # the child keeps its own descriptor
    return p


def _pair(kind: str) -> tuple[Any, Any, subprocess.Popen[str] | None]:
    """(vehicle, gcs, router process) transports for :func:`measure_latency`."""
    if kind == "udp":
        gcs = UdpTransport.open(("127.0.0.1", 0))
        veh = UdpTransport.open(("127.0.0.1", 0), gcs.endpoint.local_address)
        gcs.endpoint.remote = veh.endpoint.local_address
        return veh, gcs, None
    from link.zenoh_link import ZenohTransport

    ep = f"tcp/127.0.0.1:{free_port()}"
    if kind == "zenoh-p2p":
        veh = ZenohTransport("vehicle", "bench", listen=[ep])
        gcs = ZenohTransport("gcs", "bench", connect=[ep])
        return veh, gcs, None
    if kind == "zenoh-router":
        router = start_router_process(ep)
        try:
            veh = ZenohTransport("vehicle", "bench", connect=[ep], mode="client")
            gcs = ZenohTransport("gcs", "bench", connect=[ep], mode="client")
        except BaseException:
            router.terminate()
            router.wait(5)
            raise
        return veh, gcs, router
    raise ValueError(f"kind must be udp, zenoh-p2p or zenoh-router, not {kind!r}")


def _wait_readable(t: Any, timeout: float) -> None:
    if hasattr(t, "wait"):
        t.wait(timeout)
    else:
        import select

        select.select([t.fileno()], [], [], timeout)


def measure_latency(
    kind: Literal["udp", "zenoh-p2p", "zenoh-router"],
    n: int = 2000,
    rate_hz: float = 1000.0,
    size: int = 64,
    *,
    reliable: bool = False,
    echo: bool = False,
    timeout_s: float = 30.0,
) -> dict[str, Any]:
    """One-way latency of ``n`` datagrams of ``size`` bytes sent vehicle -> gcs at
    ``rate_hz``, in one process (both ends stamp ``time.perf_counter_ns``, the same clock).

    The receiving end runs in its own thread woken by the transport (``select`` on the UDP
    socket, the ZenohTransport's condition), so the figures include our receive path, as an
    application sees it. With ``echo=True`` the gcs sends commands (``reliable=True``) that
    the vehicle echoes back, and the latency is the round trip / 2 (the round trip itself is
    ``rtt_p50_us``/``rtt_p99_us``).

    Returns ``{"kind", "n", "size", "rate_hz", "p50_us", "p99_us", "max_us", "lost"}`` (+ rtt
    keys with ``echo``). Telemetry is sent with ``reliable`` (default False: DROP).
    """
    if size < 16:
        raise ValueError("size must be at least 16 bytes (it carries a sequence and a stamp)")
    veh, gcs, router = _pair(kind)
    hdr = struct.Struct("<QQ")  # seq, t_send_ns
    pad = b"\0" * (size - hdr.size)
    lat: dict[int, int] = {}
    stop = threading.Event()
    src, dst = (gcs, veh) if echo else (veh, gcs)

    def receiver() -> None:
        _echo_receiver(dst, hdr, lat, stop)

    def echoer() -> None:
        while not stop.is_set():
            _wait_readable(dst, 0.05)
            for d in dst.recv_all(10000):
                dst.send(d, reliable=True)

    try:
        # warm up until the path works (Zenoh declarations propagate asynchronously)
        deadline = time.monotonic() + 10.0
        while True:
            src.send(hdr.pack(2**63, 0) + pad, reliable=True)
            time.sleep(0.02)
            if echo:
                for d in dst.recv_all(1000):
                    dst.send(d, reliable=True)
            got = (src if echo else dst).recv_all(1000)
            if got:
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"{kind}: no datagram got through within 10 s")
        time.sleep(0.05)
        dst.recv_all(100000)
        src.recv_all(100000)
        if echo:
            threads = [
                threading.Thread(target=_echo_receiver, args=(src, hdr, lat, stop), daemon=True),
                threading.Thread(target=echoer, daemon=True),
            ]
        else:
            threads = [threading.Thread(target=receiver, daemon=True)]
        for th in threads:
            th.start()
        period = 1e9 / rate_hz
        t_start = time.perf_counter_ns()
        for i in range(n):
            target = t_start + int(i * period)
            left = target - time.perf_counter_ns()
            if left > 0:
                time.sleep(left / 1e9)  # never spin: the receiving threads need the GIL
            src.send(hdr.pack(i, time.perf_counter_ns()) + pad, reliable=reliable or echo)
        end = time.monotonic() + min(timeout_s, 2.0)
        while len(lat) < n and time.monotonic() < end:
            time.sleep(0.01)
        stop.set()
        for th in threads:
            th.join(2.0)
    finally:
        veh.close()
        gcs.close()
        if router is not None:
            router.terminate()
            try:
                router.wait(5)
            except subprocess.TimeoutExpired:
                router.kill()
                router.wait(5)
    vals = sorted(v for k, v in lat.items() if k < n)
    out: dict[str, Any] = {"kind": kind, "n": n, "size": size, "rate_hz": rate_hz}
    out["lost"] = n - len(vals)
    if not vals:
        out.update(p50_us=float("nan"), p99_us=float("nan"), max_us=float("nan"))
        return out

    def q(p: float) -> float:
        return vals[min(len(vals) - 1, int(p * len(vals)))] / 1000.0

    div = 2.0 if echo else 1.0
    out.update(p50_us=q(0.5) / div, p99_us=q(0.99) / div, max_us=vals[-1] / 1000.0 / div)
    if echo:
        out.update(rtt_p50_us=q(0.5), rtt_p99_us=q(0.99))
    return out


def _echo_receiver(t: Any, hdr: struct.Struct, lat: dict[int, int], stop: threading.Event) -> None:
    while not stop.is_set():
        _wait_readable(t, 0.05)
        now = time.perf_counter_ns()
        for d in t.recv_all(10000):
            seq, t0 = hdr.unpack_from(d)
            lat.setdefault(seq, now - t0)
