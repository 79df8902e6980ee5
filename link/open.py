"""Opening a transport from a URL: ``udp://HOST:PORT``, ``udpout://HOST:PORT`` or
``zenoh://PROTO/HOST:PORT[/VEHICLE]``.

URLs (see :func:`open_transport`)::

    udp://127.0.0.1:14550                 gcs listens there (as QGC does); vehicle sends there
    udp://127.0.0.1:14550?bind=127.0.0.1:18570   vehicle: also fix its local port
    udpout://127.0.0.1:14580              gcs sends there from an ephemeral port (MAVProxy's
                                          udpout, MAVSDK's udpout://): the vehicle answers it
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
from typing import Any
from urllib.parse import parse_qs

from link.impair import ImpairedTransport, parse_impair
from link.transport import Role, Transport
from link.udp import GCS_RCVBUF_BYTES, Addr, UdpTransport
from link.zenoh_link import ZenohTransport

__all__ = ["open_transport", "parse_url"]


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
    if scheme == "udpout":
        if query or not rest or "/" in rest.rstrip("/"):
            raise ValueError(
                f"{url!r}: expected udpout://HOST:PORT (e.g. udpout://127.0.0.1:14580)"
            )
        addr = _hostport(rest.rstrip("/"), url, "the address")
        return {"kind": "udp", "addr": addr, "bind": None, "out": True}
    if scheme == "udp":
        opts = _options(query, _UDP_OPTS, url)
        if not rest or "/" in rest.rstrip("/"):
            raise ValueError(f"{url!r}: expected udp://HOST:PORT (e.g. udp://127.0.0.1:14550)")
        addr = _hostport(rest.rstrip("/"), url, "the address")
        bind = _hostport(opts["bind"], url, "bind=") if "bind" in opts else None
        return {"kind": "udp", "addr": addr, "bind": bind, "out": False}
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
        f"{url!r}: unknown scheme {scheme!r}; expected udp://HOST:PORT, udpout://HOST:PORT or "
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
        impair_kw = parse_impair(impair)
    t: Transport
    if spec["kind"] == "udp":
        if role == "gcs" and spec["out"]:  # an ephemeral port, sending to the vehicle's
            t = UdpTransport.open(
                ("127.0.0.1", 0), spec["addr"], learn_partner=False, rcvbuf=GCS_RCVBUF_BYTES
            )
        elif role == "gcs":  # bound where vehicles send: reply to the one we talk to
            t = UdpTransport.open(
                spec["addr"],
                None,
                learn_partner=True,
                rcvbuf=GCS_RCVBUF_BYTES,
                learn_sysid=int(vehicle) if vehicle.isdigit() else None,
            )
        else:
            local = bind or spec["bind"] or ("127.0.0.1", 0)
            t = UdpTransport.open(local, spec["addr"], learn_partner=True)
    else:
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
        t = ImpairedTransport(t, **impair_kw)
    return t
