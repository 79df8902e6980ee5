"""One-way and round-trip latency of a transport on loopback (``benchmarks/link_latency.py``).

:func:`measure_latency` sends stamped datagrams from a vehicle-side to a gcs-side transport of
the same process (UDP, Zenoh peer to peer, or Zenoh through a router child process) and reports
percentiles; docs/zenoh.md quotes its figures.
"""

from __future__ import annotations

import select
import struct
import subprocess
import threading
import time
from typing import Any, Literal

from link.processes import stop_process
from link.router import start_router_process
from link.udp import UdpTransport, free_port
from link.zenoh_link import ZenohTransport

__all__ = ["measure_latency"]


def _pair(kind: str) -> tuple[Any, Any, subprocess.Popen[str] | None]:
    """(vehicle, gcs, router process) transports for :func:`measure_latency`."""
    if kind == "udp":
        gcs = UdpTransport.open(("127.0.0.1", 0))
        veh = UdpTransport.open(("127.0.0.1", 0), gcs.endpoint.local_address)
        gcs.endpoint.remote = veh.endpoint.local_address
        return veh, gcs, None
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
            stop_process(router, 5.0)
            raise
        return veh, gcs, router
    raise ValueError(f"kind must be udp, zenoh-p2p or zenoh-router, not {kind!r}")


def _wait_readable(t: Any, timeout: float) -> None:
    if hasattr(t, "wait"):
        t.wait(timeout)
    else:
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
            stop_process(router, 5.0)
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
