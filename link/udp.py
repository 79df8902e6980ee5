"""Non-blocking UDP endpoint with PX4-style partner learning.

``UdpEndpoint(("127.0.0.1", 18570), remote=("127.0.0.1", 14550))`` binds a datagram socket and
sends to ``remote``. With ``learn_partner`` (the default), the sender of the latest datagram
received becomes the remote, as PX4 does on its GCS link: a ground station that talks to us from
any port gets the answers there.

Binding: the host ``""`` (or None) means 127.0.0.1, so that a vehicle is reachable from this
machine only unless told otherwise. Any other address, e.g. ``"0.0.0.0"`` for all interfaces, is
honoured as given: binding beyond loopback is the caller's explicit choice. SO_REUSEADDR is not
set, so two processes cannot silently share one port (a common source of "UDP port confusion").

Sending never raises on transient errors (ECONNREFUSED after an ICMP port-unreachable, EAGAIN
when the socket buffer is full, no route, ...): the datagram is dropped and counted in
``stats["send_errors"]``. No I/O call blocks. The class is not thread-safe: use it from one
thread (or lock around it).
"""

from __future__ import annotations

import socket
import time
from typing import Any

from link.tlog import frame_sysid

__all__ = ["GCS_RCVBUF_BYTES", "Addr", "UdpEndpoint", "UdpTransport", "free_port"]

Addr = tuple[str, int]

#: the largest UDP payload over IPv4
MAX_DATAGRAM = 65507
#: the receive buffer a ground station asks for [bytes]: Linux's default (208 KiB, about 270
#: small datagrams) is a quarter second of a vehicle's streams at twice real time, so a receive
#: thread held up that long on a loaded machine lost telemetry. The kernel caps the request at
#: net.core.rmem_max (4 MiB on common distributions)
GCS_RCVBUF_BYTES = 4 * 1024 * 1024
#: a link is believed lost when nothing arrived for this long [s] (UdpTransport.alive)
ALIVE_TIMEOUT_S = 3.0


def _host(h: str | None) -> str:
    """The numeric IPv4 address of ``h`` ("" or None: 127.0.0.1), so that a remote given by
    name ("localhost") compares equal to the addresses recvfrom() reports; a name that does not
    resolve is kept as given (sendto reports the error, counted)."""
    if h in ("", None):
        return "127.0.0.1"
    h = str(h)
    try:
        socket.inet_aton(h)
        return h
    except OSError:
        pass
    try:
        return str(socket.getaddrinfo(h, None, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0])
    except OSError:
        return h


class UdpEndpoint:
    """A non-blocking UDP socket bound to ``bind``, sending to a fixed or learned remote.

    Args:
        bind: (host, port) to bind; port 0 picks a free port (see :attr:`local_address`).
        remote: (host, port) to send to until a partner is learned; None: no sends until then.
        learn_partner: if True, the source address of the latest received datagram becomes the
            remote.
        rcvbuf: the socket receive buffer to ask for [bytes] (SO_RCVBUF; the kernel may grant
            less); None: the system's default.
        learn_sysid: with ``learn_partner``, once a datagram whose first packet comes from
            this MAVLink system arrived, learn only from such datagrams (before that, from any).
            Where several vehicles send to one port (PX4 SITL's instances all send to 14550),
            replies then go to the vehicle they are meant for.

    ``stats``: ``sent``, ``received`` (datagrams), ``bytes_sent``, ``bytes_received``,
    ``send_errors`` (datagrams dropped by a failed send), ``no_remote`` (sends dropped because
    no remote was known) and ``recv_errors`` (ICMP errors reported on receive, ignored).
    """

    def __init__(
        self,
        bind: Addr = ("127.0.0.1", 0),
        remote: Addr | None = None,
        learn_partner: bool = True,
        *,
        rcvbuf: int | None = None,
        learn_sysid: int | None = None,
    ) -> None:
        host, port = _host(bind[0]), int(bind[1])
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock: socket.socket | None = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            if rcvbuf is not None:
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf))
            self._sock.bind((host, port))
        except OSError as e:
            self._sock.close()
            self._sock = None
            raise OSError(
                e.errno, f"cannot bind UDP {host}:{port}: {e.strerror} (is the port in use?)"
            ) from e
        self._remote: Addr | None = (_host(remote[0]), int(remote[1])) if remote else None
        self._learn = bool(learn_partner)
        self._learn_sysid = learn_sysid
        self._sysid_heard = False
        self._learned = False
        self.stats: dict[str, int] = {
            "sent": 0,
            "received": 0,
            "bytes_sent": 0,
            "bytes_received": 0,
            "send_errors": 0,
            "no_remote": 0,
            "recv_errors": 0,
        }

    # -- properties
    @property
    def local_address(self) -> Addr:
        """The bound (host, port), with the actual port when bound to port 0."""
        sock = self._require()
        name = sock.getsockname()
        return str(name[0]), int(name[1])

    @property
    def remote(self) -> Addr | None:
        """Where :meth:`send` sends now (the learned partner, if any), or None."""
        return self._remote

    @remote.setter
    def remote(self, addr: Addr | None) -> None:
        self._remote = (_host(addr[0]), int(addr[1])) if addr else None
        self._learned = False

    @property
    def partner_learned(self) -> bool:
        """True once the remote was taken from a received datagram."""
        return self._learned

    def learn(self, addr: Addr) -> None:
        """Make ``addr`` the remote, as a learned partner (for callers that decide themselves
        which datagrams may move the link, e.g. only those holding a valid message: then a
        flood of junk from another port cannot redirect the replies)."""
        self._remote = (_host(addr[0]), int(addr[1]))
        self._learned = True

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._sock is None

    def _require(self) -> socket.socket:
        if self._sock is None:
            raise ValueError("UdpEndpoint is closed")
        return self._sock

    # -- I/O
    def send(self, data: bytes) -> None:
        """Send one datagram to the remote. Never blocks and never raises on network errors
        (counted in ``stats``); raises ValueError only if the endpoint is closed."""
        sock = self._require()
        if self._remote is None:
            self.stats["no_remote"] += 1
            return
        try:
            n = sock.sendto(data, self._remote)
        except OSError:
            # ECONNREFUSED/ECONNRESET (ICMP from an earlier send), EAGAIN (buffer full),
            # ENETUNREACH, EMSGSIZE, ...: drop and count, as a lossy radio link would.
            self.stats["send_errors"] += 1
            return
        self.stats["sent"] += 1
        self.stats["bytes_sent"] += n

    def recv_all(self, max_n: int = 1000) -> list[tuple[bytes, Addr]]:
        """Drain up to ``max_n`` waiting datagrams without blocking: ``[(payload, (host, port))]``
        in arrival order. Learns the partner from the last one if ``learn_partner``."""
        sock = self._require()
        out: list[tuple[bytes, Addr]] = []
        errors = 0
        while len(out) < max_n:
            try:
                data, addr = sock.recvfrom(MAX_DATAGRAM + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # Windows reports an earlier ICMP port-unreachable here (and Linux does with
                # IP_RECVERR). Nothing was received: count it and go on draining, but never
                # spin on a broken socket.
                self.stats["recv_errors"] += 1
                errors += 1
                if errors >= 64:
                    break
                continue
            src: Addr = (str(addr[0]), int(addr[1]))
            out.append((data, src))
            self.stats["received"] += 1
            self.stats["bytes_received"] += len(data)
        if out and self._learn:
            src = None
            if self._learn_sysid is not None:
                src = next(
                    (a for d, a in reversed(out) if frame_sysid(d) == self._learn_sysid), None
                )
            if src is not None:
                self._sysid_heard = True
            elif not self._sysid_heard:  # until that system is heard: the last sender
                src = out[-1][1]
            if src is not None:
                self._remote = src
                self._learned = True
        return out

    def fileno(self) -> int:
        """The socket's file descriptor (for ``select``/``selectors``)."""
        return self._require().fileno()

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> UdpEndpoint:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        sock = getattr(self, "_sock", None)
        if sock is not None:
            sock.close()

    def __repr__(self) -> str:
        if self._sock is None:
            where = "closed"
        else:
            host, port = self.local_address
            where = f"{host}:{port}"
        return f"UdpEndpoint(bind={where}, remote={self._remote}, learn_partner={self._learn})"


class UdpTransport:
    """:class:`link.transport.Transport` over :class:`UdpEndpoint`.

    Args:
        endpoint: an open endpoint (owned: closed by :meth:`close`).
        alive_timeout_s: :meth:`alive` is True while a datagram arrived within this time.

    ``stats`` is the endpoint's counters plus ``reliable_sent``.
    """

    def __init__(self, endpoint: UdpEndpoint, *, alive_timeout_s: float = ALIVE_TIMEOUT_S) -> None:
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
        alive_timeout_s: float = ALIVE_TIMEOUT_S,
        rcvbuf: int | None = None,
        learn_sysid: int | None = None,
    ) -> UdpTransport:
        """Bind a new :class:`UdpEndpoint` (receive buffer ``rcvbuf`` bytes, None: the
        system's; ``learn_sysid``: see there) and wrap it."""
        endpoint = UdpEndpoint(bind, remote, learn_partner, rcvbuf=rcvbuf, learn_sysid=learn_sysid)
        return cls(endpoint, alive_timeout_s=alive_timeout_s)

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


def free_port() -> int:
    """A TCP/UDP port free on 127.0.0.1 right now (racy by nature; fine for tests)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
