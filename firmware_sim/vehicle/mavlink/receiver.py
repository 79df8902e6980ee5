"""The node's receive side: the links' backlogs and the time budget that keeps a flood from
starving the 1 kHz loop, and the reports of dropped datagrams and signing rejections.

How the budget is shared and what a flood costs: docs/vehicle.md, "The loop"; measured in
docs/reliability.md (``benchmarks/flood.py``).
"""

from __future__ import annotations

import itertools
import math
import select
import time
from typing import Any

from firmware_sim.vehicle.mavlink.links import Link, Node
from link.dialect import (
    MAV_SEVERITY_WARNING,
    MAVLINK_MSG_ID_HEARTBEAT,
    MAVLINK_MSG_ID_QFTC_SCENARIO_CHUNK,
    MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    MAVLINK_MSG_ID_SETUP_SIGNING,
)
from link.tlog import split_frames
from link.transport import RELIABLE_MSG_IDS
from link.udp import UdpEndpoint

#: at most this many datagrams are read from one link per poll (one poll per tick); the rest wait
#: in the socket's receive buffer (the kernel drops what overflows it, as a full radio link would)
MAX_RX_PER_POLL = 256
#: datagrams read but not handled yet wait in the link's backlogs (one for its partner, the
#: ground station the streams go to, one for every other sender), each of at most this many;
#: when one overflows, its oldest datagrams are dropped and counted (``rx_dropped``)
RX_BACKLOG = 2048
#: wall-time budget of one poll while the vehicle ticks [s]: checked before each datagram, so a
#: poll overruns it by at most one handler. The partner's backlog is served first.
POLL_BUDGET_S = 4.0e-4
#: past the budget, this many more of the partner's datagrams are still handled per poll, so a
#: ground station's command is answered even when others flood the port
MAX_PARTNER_PER_POLL = 8
#: ... and this many control datagrams (RX_CONTROL_IDS: heartbeats, commands, parameters,
#: missions, setpoints, fault, reset and signing messages) of the other senders, the earliest
#: among the first RX_SCAN waiting, so a ground station that is not (or no longer) the partner
#: is still heard
MAX_OTHER_CONTROL_PER_POLL = 4
RX_SCAN = 256
#: the backlogs of one link hold at most this many bytes (the oldest of the others' go first)
RX_BACKLOG_BYTES = 1 << 20
#: the budget while the vehicle holds without ticking (paused at t = 0, between run resets) [s]:
#: the hold loops poll every 5 ms, and a scenario upload must not be starved
HOLD_POLL_BUDGET_S = 4.0e-3
#: datagram-drop and signing-rejection reports go to events.jsonl at most this often [s of wall
#: time], and to a STATUSTEXT at most every RX_WARN_PERIOD_S
RX_REPORT_PERIOD_S = 1.0
RX_WARN_PERIOD_S = 10.0
RX_CONTROL_IDS: frozenset[int] = RELIABLE_MSG_IDS | frozenset(
    {
        MAVLINK_MSG_ID_HEARTBEAT,
        MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
        MAVLINK_MSG_ID_SETUP_SIGNING,
        MAVLINK_MSG_ID_QFTC_SCENARIO_CHUNK,
    }
)
#: the msgid field of a SETUP_SIGNING header (24-bit little-endian): a fast pre-check
_SETUP_SIGNING_ID_BYTES = MAVLINK_MSG_ID_SETUP_SIGNING.to_bytes(3, "little")


def raw_msgid(data: bytes) -> int:
    """The message id of the first MAVLink packet in a datagram, read from its header without
    parsing (-1 when the datagram does not start with a MAVLink 2 header)."""
    if len(data) >= 10 and data[0] == 0xFD:
        return data[7] | data[8] << 8 | data[9] << 16
    return -1


class Receiver:
    """The receive side of one node: reads every link within bounds, hands each accepted message
    to the node's ``handle`` and counts what it drops or the codecs reject.

    Args:
        node: the node whose links it reads.

    Attributes:
        stats: receive counters over all links: ``datagrams`` read, ``dropped`` (a backlog
            overflowed: never parsed), ``polls_at_cap`` (polls that read MAX_RX_PER_POLL from a
            link: more was waiting), ``unsigned``, ``bad_signature``, ``replay`` (signing
            rejections).
        signing_rejections: the signing rejections of every link so far.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self.veh = node.veh
        self.signing_rejections = 0
        self.stats: dict[str, int] = dict.fromkeys(
            ("datagrams", "dropped", "polls_at_cap", "unsigned", "bad_signature", "replay"), 0
        )
        self._reported: dict[str, int] = dict(self.stats)
        self._report_wall = 0.0
        self._turn = 0  # which link the next poll serves first
        self._warn_wall = -math.inf
        # one poll(2) call tells which UDP sockets have anything waiting (most ticks, none
        # has): cheaper than a recvfrom that fails on each. Rebuilt when the links change.
        self._poller: Any = None
        self._polled_links: list[Link] = []
        self._fd_of: dict[int, int] = {}

    def _ready_fds(self) -> set[int] | None:
        """The descriptors of the UDP links with a datagram (or an error) waiting, or None
        where ``select.poll`` does not exist (then every link is read)."""
        links = self.node.links
        if links != self._polled_links:
            self._polled_links = list(links)
            self._fd_of = {}
            self._poller = select.poll() if hasattr(select, "poll") else None
            for lk in links:
                if lk.ep is not None and not lk.closed and self._poller is not None:
                    fd = lk.ep.fileno()
                    self._fd_of[id(lk)] = fd
                    self._poller.register(fd, select.POLLIN)
        if self._poller is None:
            return None
        return {fd for fd, _ in self._poller.poll(0)}

    def poll(self) -> None:
        """Receive and handle what is waiting on every link (non-blocking), within bounds.

        Per link at most :data:`MAX_RX_PER_POLL` datagrams are read into the link's backlogs:
        one for its partner (the address the streams go to: the ground station; every datagram
        of a link without addresses, e.g. Zenoh), one for every other sender. The backlogs of a
        link hold at most :data:`RX_BACKLOG` datagrams each and :data:`RX_BACKLOG_BYTES` in all;
        an overflow drops the oldest (the others' first), counted in ``rx_stats["dropped"]``.
        Links are served in turn (the first one rotates): the partner's backlog, then the
        others', in arrival order, until :data:`POLL_BUDGET_S` of wall time is spent
        (:data:`HOLD_POLL_BUDGET_S` while the vehicle holds without ticking), checked before
        each datagram and shared by all links. Past it, per link, up to
        :data:`MAX_PARTNER_PER_POLL` more of the partner's datagrams and
        :data:`MAX_OTHER_CONTROL_PER_POLL` control datagrams of the others are still handled.
        What is left waits for the next poll. So a flood costs the loop a bounded time per
        tick, and a ground station's command in it is answered. The UDP partner moves only to
        the sender of a ground station's message (the node's ``moves_partner``; signed, when signing
        is on); that sender's datagrams still waiting move with it, in order."""
        st = self.stats
        ready = self._ready_fds()
        for lk in self.node.links:
            if lk.closed:
                continue
            ep = lk.ep
            if ep is not None:
                if ready is not None and self._fd_of.get(id(lk)) not in ready:
                    continue
                got: list[tuple[bytes, Any]] = ep.recv_all(MAX_RX_PER_POLL)
            else:
                got = [(d, None) for d in lk.transport.recv_all(MAX_RX_PER_POLL)]
            n = len(got)
            if n == 0:
                continue
            st["datagrams"] += n
            if n >= MAX_RX_PER_POLL:
                st["polls_at_cap"] += 1
            partner = ep.remote if ep is not None else None
            for item in got:
                mine = ep is None or item[1] == partner
                q = lk.rx_partner if mine else lk.rx_other
                q.append(item)
                lk.rx_bytes += len(item[0])
                if len(q) > RX_BACKLOG:
                    lk.rx_bytes -= len(q.popleft()[0])
                    st["dropped"] += 1
            while lk.rx_bytes > RX_BACKLOG_BYTES:
                q = lk.rx_other or lk.rx_partner
                lk.rx_bytes -= len(q.popleft()[0])
                st["dropped"] += 1
        budget = HOLD_POLL_BUDGET_S if getattr(self.veh, "paused", False) else POLL_BUDGET_S
        t_end = time.perf_counter() + budget
        k = len(self.node.links)
        first = self._turn % k if k else 0
        self._turn += 1
        for lk in self.node.links[first:] + self.node.links[:first]:
            if lk.closed:
                continue
            extra = MAX_PARTNER_PER_POLL
            q = lk.rx_partner
            while q:
                if time.perf_counter() > t_end:
                    if extra <= 0:
                        break
                    extra -= 1
                self._handle_queued(lk, q.popleft())
            q = lk.rx_other
            while q and time.perf_counter() <= t_end:
                self._handle_queued(lk, q.popleft())
            if q:  # the budget is spent: the earliest few control datagrams of the others
                picked = [
                    i
                    for i, (data, _) in enumerate(itertools.islice(q, RX_SCAN))
                    if raw_msgid(data) in RX_CONTROL_IDS
                ][:MAX_OTHER_CONTROL_PER_POLL]
                items = [q[i] for i in picked]
                for i in reversed(picked):
                    del q[i]
                for item in items:
                    self._handle_queued(lk, item)
            self._count_signing(lk)
        self.report()
        if self.node.uploads:
            self.node.missions.retry()

    def _handle_queued(self, lk: Link, item: tuple[bytes, Any]) -> None:
        """Handle one datagram from a backlog; if it made its sender the partner, that sender's
        datagrams still waiting among the others' move to the front of the partner's backlog,
        in their order (so one sender's messages are never handled out of order)."""
        data, addr = item
        lk.rx_bytes -= len(data)
        ep = lk.ep
        before = ep.remote if ep is not None else None
        self._handle_datagram(lk, ep, data, addr)
        if ep is not None and ep.remote != before and lk.rx_other:
            new = ep.remote
            moved = [it for it in lk.rx_other if it[1] == new]
            if moved:
                kept = [it for it in lk.rx_other if it[1] != new]
                lk.rx_other.clear()
                lk.rx_other.extend(kept)
                lk.rx_partner.extendleft(reversed(moved))

    @property
    def backlog(self) -> int:
        """Datagrams read and waiting to be handled, over all links."""
        return sum(len(lk.rx_partner) + len(lk.rx_other) for lk in self.node.links)

    def _handle_datagram(self, lk: Link, ep: UdpEndpoint | None, data: bytes, addr: Any) -> None:
        if self.node.recording:
            try:
                if _SETUP_SIGNING_ID_BYTES in data:  # may hold SETUP_SIGNING: its key stays out
                    data_log = b"".join(
                        f
                        for f in split_frames(data)
                        if raw_msgid(f) != MAVLINK_MSG_ID_SETUP_SIGNING
                    )
                else:
                    data_log = data
                if data_log:
                    self.node.record_tlog(data_log)
            except ValueError:
                pass  # not whole MAVLink packets: nothing for the tlog
        msgs = lk.codec.parse(data)
        if (
            msgs
            and ep is not None
            and addr is not None
            and any(self.node.moves_partner(m) for m in msgs)
        ):
            ep.learn(addr)
        for m in msgs:
            try:
                self.node.handle(lk, m)
            except Exception as e:  # a bad message must never stop the loop
                self.veh.event("handler_error", msg=m.get_type(), error=repr(e))

    def _count_signing(self, lk: Link) -> None:
        """Add the link's new signing rejections to the counters (reported by :meth:`report`)."""
        cs = lk.codec.stats
        sig = (cs["unsigned_rejected"], cs["bad_signature"], cs["replay_rejected"])
        if sig == lk.last_signing_stats:
            return
        d = [a - b for a, b in zip(sig, lk.last_signing_stats, strict=True)]
        lk.last_signing_stats = sig
        self.signing_rejections += sum(d)
        st = self.stats
        st["unsigned"] += d[0]
        st["bad_signature"] += d[1]
        st["replay"] += d[2]

    def report(self, force: bool = False) -> None:
        """Signing rejections and flood drops since the last report: one ``signing_reject`` /
        ``rx_dropped`` record in events.jsonl at most every RX_REPORT_PERIOD_S (the first at
        once), and a STATUSTEXT at most every RX_WARN_PERIOD_S."""
        st, old = self.stats, self._reported
        if st == old:
            return
        now = time.perf_counter()
        if not force and now - self._report_wall < RX_REPORT_PERIOD_S:
            return
        self._report_wall = now
        d = {k: st[k] - old[k] for k in st}
        self._reported = dict(st)
        warn = now - self._warn_wall >= RX_WARN_PERIOD_S
        nsig = d["unsigned"] + d["bad_signature"] + d["replay"]
        if nsig:
            self.veh.event(
                "signing_reject",
                unsigned=d["unsigned"],
                bad_signature=d["bad_signature"],
                replay=d["replay"],
                total=self.signing_rejections,
            )
        if d["dropped"]:
            self.veh.event(
                "rx_dropped",
                dropped=d["dropped"],
                datagrams=d["datagrams"],
                total_dropped=st["dropped"],
                total_datagrams=st["datagrams"],
            )
        if warn and (nsig or d["dropped"]):
            self._warn_wall = now
            if nsig:
                self.veh.say(MAV_SEVERITY_WARNING, f"Rejected {nsig} unsigned/bad-signed msg(s)")
            if d["dropped"]:
                self.veh.say(
                    MAV_SEVERITY_WARNING, f"Link flood: dropped {d['dropped']} datagram(s)"
                )

    def totals(self) -> dict[str, Any]:
        """Whole-run receive figures: :attr:`stats` and each link's codec counters."""
        return {
            **self.stats,
            "links": {lk.name: dict(lk.codec.stats) for lk in self.node.links},
        }
