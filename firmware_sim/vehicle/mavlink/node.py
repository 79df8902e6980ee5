"""The vehicle's MAVLink 2 node: its links, sending, and the dispatch of every accepted message
to the handler that serves it.

:class:`MavNode` owns the links of one :class:`~firmware_sim.vehicle.core.SimVehicle` (PX4
SITL's layout: a GCS and an API UDP link, and a Zenoh link with ``--zenoh``), a codec per link
(sequence numbers and signing state are per link), the ``.tlog`` and the counts of refused
inputs. The loop calls :meth:`MavNode.poll` before each tick and :meth:`MavNode.emit` after it.
MAVLink 2 only, system ``--sysid``, component 1 (autopilot). The services: docs/vehicle.md.
"""

from __future__ import annotations

import io
import ipaddress
import math
import time
from pathlib import Path
from typing import Any

from firmware_sim import __version__
from firmware_sim.vehicle import manual
from firmware_sim.vehicle.core import SimVehicle
from firmware_sim.vehicle.mavlink.commands import Commands
from firmware_sim.vehicle.mavlink.faults import FaultInjection
from firmware_sim.vehicle.mavlink.ftp import FtpServer
from firmware_sim.vehicle.mavlink.links import Link
from firmware_sim.vehicle.mavlink.mission import Missions, Upload
from firmware_sim.vehicle.mavlink.offboard import Offboard
from firmware_sim.vehicle.mavlink.params import ParamProtocol
from firmware_sim.vehicle.mavlink.receiver import Receiver
from firmware_sim.vehicle.mavlink.signing import Signing
from firmware_sim.vehicle.mavlink.streams import Streams
from firmware_sim.vehicle.reset import RunReset
from firmware_sim.vehicle.statelog import open_log, write_block
from link import frames
from link.codec import Codec
from link.dialect import (
    MAV_COMP_ID_AUTOPILOT1,
    MAV_SEVERITY_WARNING,
    MAV_TYPE_GCS,
    MSG_IDS,
    dialect,
)
from link.tlog import tlog_write
from link.transport import RELIABLE_MSG_IDS, Transport
from link.udp import UdpEndpoint, UdpTransport
from link.zenoh_link import ZenohTransport

mav = dialect()

#: messages with target_system/target_component that the handlers below serve
TARGETED_MESSAGES = frozenset(
    {
        "COMMAND_LONG",
        "COMMAND_INT",
        "PARAM_REQUEST_LIST",
        "PARAM_REQUEST_READ",
        "PARAM_SET",
        "MISSION_REQUEST_LIST",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
        "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT",
        "SET_POSITION_TARGET_LOCAL_NED",
        "SET_POSITION_TARGET_GLOBAL_INT",
        "SET_MODE",
        "MANUAL_CONTROL",
        "FILE_TRANSFER_PROTOCOL",
        "QFTC_FAULT_INJECT",
        "QFTC_FAULT_CLEAR",
        "SETUP_SIGNING",
        "QFTC_SCENARIO_CHUNK",
    }
)
#: every message the vehicle handles: the targeted ones and the broadcast HEARTBEAT, TIMESYNC, PING
HANDLED_MESSAGES = TARGETED_MESSAGES | {"HEARTBEAT", "TIMESYNC", "PING"}

# ---- rejected inputs -----------------------------------------------------------------
#: an ``input_reject`` record per reason at most this often [s of wall time]
REJECT_LOG_PERIOD_S = 1.0
#: a STATUSTEXT summary of new rejections at most this often [s of wall time]
REJECT_REPORT_PERIOD_S = 5.0
#: frame-level rejections: (name in rejection_counts(), Codec.stats key)
_CODEC_REJECTS = (
    ("frame_bad_crc", "bad_crc"),
    ("frame_bad", "bad_frames"),
    ("frame_unknown_id", "unknown_ids"),
    ("frame_mavlink1", "mavlink1_rejected"),
    ("frame_unsigned", "unsigned_rejected"),
    ("frame_bad_signature", "bad_signature"),
    ("frame_replay", "replay_rejected"),
    ("garbage_bytes", "garbage_bytes"),
)
#: counted but not announced by STATUSTEXT (routine on shared networks, or reported elsewhere)
#: (a standard request we answer UNSUPPORTED is no warning: PX4 stays quiet about it too)
_QUIET_REJECTS = frozenset(
    {
        "wrong_target",
        "garbage_bytes",
        "frame_unsigned",
        "frame_bad_signature",
        "frame_replay",
        "command_unsupported",
        "command_denied",  # its own STATUSTEXT already said why (PX4 says a denial once)
        "ftp_nak",  # a file request answered with an error (NAK)
    }
)


class MavNode:
    """The MAVLink side of a vehicle (see the module docstring).

    Args:
        veh: the vehicle; its config names the ports, sysid, signing key, home and log dir.
    """

    def __init__(self, veh: SimVehicle) -> None:
        self.veh = veh
        cfg = veh.cfg
        self.sysid = cfg.sysid
        self.key = cfg.signing_key
        self.links: list[Link] = []
        self.home = cfg.home
        self._tlog: Any = None
        self.reset_run_state()  # uploads, retransmission caches, warning throttles
        #: inputs the message handlers refused, by reason (docs/vehicle.md lists them)
        self.rejections: dict[str, int] = {}
        self._reject_logged: dict[str, tuple[float, int]] = {}  # reason -> (wall, total logged)
        self._reject_reported = (-math.inf, 0)  # (wall, announced total) of the last STATUSTEXT
        self._reject_seq = 0  # reject() calls so far
        self._reject_seen: tuple[int, int] = (-1, -1)  # (datagrams, _reject_seq) last counted
        #: outgoing messages left out because a field did not fit its type, by message name
        self.encode_errors: dict[str, int] = {}
        # the handlers: each holds this node (and its vehicle) and serves one concern
        self.receiver = Receiver(self)
        self.streams = Streams(self)
        self.commands = Commands(self)
        self.param_protocol = ParamProtocol(self)
        self.missions = Missions(self)
        self.offboard = Offboard(self)
        self.faults = FaultInjection(self)
        self.signing = Signing(self)
        self.ftp = FtpServer(self, __version__)
        #: the run-reset service (:mod:`firmware_sim.vehicle.reset`)
        self.run_reset = RunReset(self)
        self._handlers = {
            "HEARTBEAT": self._heartbeat,
            "COMMAND_LONG": self.commands.handle,
            "COMMAND_INT": self.commands.handle,
            "PARAM_REQUEST_LIST": self.param_protocol.request_list,
            "PARAM_REQUEST_READ": self.param_protocol.read,
            "PARAM_SET": self.param_protocol.set,
            **{t: self.missions.handle for t in TARGETED_MESSAGES if t.startswith("MISSION_")},
            "SET_POSITION_TARGET_LOCAL_NED": self.offboard.setpoint,
            "SET_POSITION_TARGET_GLOBAL_INT": self.offboard.setpoint_global,
            "SET_MODE": self.commands.set_mode_message,
            "MANUAL_CONTROL": self._manual_control,
            "FILE_TRANSFER_PROTOCOL": self.ftp.handle,
            "TIMESYNC": self._timesync,
            "PING": self._ping,
            "QFTC_FAULT_INJECT": self.faults.inject,
            "QFTC_FAULT_CLEAR": self.faults.clear,
            "SETUP_SIGNING": self.signing.setup,
            "QFTC_SCENARIO_CHUNK": lambda _lk, m: self.run_reset.chunk(m),
        }
        try:
            for name, bind, remote in (
                ("GCS", cfg.bind_gcs, cfg.gcs_udp),
                ("API", cfg.bind_api, cfg.api_udp),
            ):
                if bind is None:
                    continue
                # the partner is learned in poll, only from datagrams holding an accepted
                # (and, with signing, signed) message: junk cannot redirect the link
                ep = UdpEndpoint(bind, remote, learn_partner=False)
                h, p = ep.local_address
                self._add_link(
                    name,
                    UdpTransport(ep),
                    (f"{h}:{p}", f"{remote[0]}:{remote[1]}" if remote else "(first peer)"),
                )
            # Zenoh last: after every socket that can fail, and in the process that runs the
            # loop (a Zenoh session must never cross a fork)
            if cfg.zenoh_listen or cfg.zenoh_connect:
                zt = ZenohTransport(
                    "vehicle",
                    str(self.sysid),
                    listen=list(cfg.zenoh_listen) or None,
                    connect=list(cfg.zenoh_connect) or None,
                    mode=cfg.zenoh_mode,  # type: ignore[arg-type]
                    config_file=cfg.zenoh_config,
                )
                where = ", ".join(
                    [f"listen {e}" for e in cfg.zenoh_listen]
                    + [f"connect {e}" for e in cfg.zenoh_connect]
                )
                self._add_link("ZEN", zt, (where, f"{zt.keys['down']} ({cfg.zenoh_mode})"))
        except (OSError, ValueError):  # ZenohOpenError is a ConnectionError (an OSError)
            self.close()
            raise
        veh.params.on_change.append(self._param_changed)
        if cfg.log_dir is not None:
            self._tlog = open_log(Path(cfg.log_dir) / "vehicle.tlog", "ab")
            self._tlog_buf = io.BytesIO()  # records since the last flush (see flush)
        hx, hy, hz = veh.home_paper
        n, e, d = frames.pos_paper_to_ned(hx, hy, hz)
        self.home_ned = (n, e, d)
        self.home_global = frames.ned_to_global(n, e, d, *self.home)

    # ---- set-up ------------------------------------------------------------------------------
    def _add_link(self, name: str, transport: Transport, describe: tuple[str, str]) -> Link:
        # MAVLink 1 is accepted on input, as PX4 does (QGroundControl falls back to it when a
        # vehicle does not answer its protocol request); we always reply in MAVLink 2
        codec = Codec(
            self.sysid,
            MAV_COMP_ID_AUTOPILOT1,
            self.key,
            link_id=len(self.links),
            accept_mavlink1=True,
        )
        # our own messages go on a link once its peer asks (docs/vehicle.md, "Our messages");
        # the Zenoh link is quadftc's own (no other tool speaks it): on from the start
        lk = Link(name, transport, codec, describe=describe, qftc=name == "ZEN")
        self.streams.default_intervals(lk)
        self.links.append(lk)
        return lk

    def _param_changed(self, name: str, value: float) -> None:
        """An accepted parameter (the vehicle's ``on_change``): a stream rate takes effect."""
        self.streams.param_changed(name, value)

    def reset_run_state(self) -> None:
        """Set the node's per-run state as a fresh node has it (called by ``__init__`` and by a
        run reset, :mod:`firmware_sim.vehicle.reset`; the one list of it): mission uploads in
        progress and the last finished one per sender (whose ack a repeated item re-sends), the
        fault requests' retransmission cache, the once-only and throttled warnings, and per link
        the stream intervals (the parameters' defaults) and the commands' retransmission
        state."""
        self.uploads: dict[int, Upload] = {}
        # per sender: (item count, result) of the last finished upload, to re-send a lost ack
        self._last_upload: dict[int, tuple[int, int]] = {}
        self._warned: set[str] = set()
        self._fault_acks: dict[tuple, Any] = {}
        self._setpoint_warn_k = -1  # the tick of the last "Setpoint refused" warning
        #: a PREFLIGHT_REBOOT_SHUTDOWN was acknowledged: the run restarts after this poll
        self.reboot_pending = False
        for lk in self.links:
            lk.intervals.clear()
            self.streams.default_intervals(lk)
            lk.last_cmd.clear()

    def describe_ports(self) -> str:
        """The bind/send table printed at start."""
        rows = [
            "link  binds / endpoints          sends to",
            "----  --------------------------  ----------------------",
        ]
        for lk in self.links:
            local, remote = lk.describe
            rows.append(f"{lk.name:4}  {local:26}  {remote}")
        rows.append(
            f"sysid {self.sysid} compid {MAV_COMP_ID_AUTOPILOT1}, MAVLink 2"
            + (", signing required" if self.key else "")
            + "; UDP replies go to the last peer heard on each link"
        )
        exposed = self.exposed_binds()
        if exposed:
            rows.append(
                "WARNING: reachable from other machines: "
                + ", ".join(exposed)
                + ("" if self.key else " (and signing is off: anyone there can command it)")
            )
        else:
            rows.append("every socket binds loopback (127.0.0.1) only: not reachable from others")
        return "\n".join(rows)

    def exposed_binds(self) -> list[str]:
        """The bound or listened-on addresses that are not loopback, as ``LINK HOST:PORT``
        (Zenoh connect endpoints listen nowhere)."""

        def loopback(host: str) -> bool:
            host = host.strip("[]")
            if host == "localhost":
                return True
            try:
                return ipaddress.ip_address(host).is_loopback
            except ValueError:
                return False  # a name: may resolve beyond this machine

        out = []
        for lk in self.links:
            if lk.ep is not None:
                h, p = lk.ep.local_address
                if not loopback(h):
                    out.append(f"{lk.name} {h}:{p}")
        for e in self.veh.cfg.zenoh_listen:
            _proto, _, addr = e.partition("/")
            host = addr.rpartition(":")[0] or addr
            if not loopback(host):
                out.append(f"ZEN {e}")
        return out

    @property
    def ports(self) -> dict[str, tuple[str, int]]:
        """Bound UDP addresses by link name (GCS, API)."""
        return {lk.name: lk.ep.local_address for lk in self.links if lk.ep is not None}

    # ---- I/O ---------------------------------------------------------------------------------
    def send(self, lk: Link, msgs: list[Any]) -> None:
        """Send ``msgs`` on ``lk`` in one datagram (and record it in the tlog)."""
        if not msgs or lk.closed:
            return
        try:
            data = b"".join(lk.codec.encode(m) for m in msgs)
        except (ValueError, OverflowError):
            data = self._encode_each(lk, msgs)
            if not data:
                return
        # commands, acks, params, missions: BLOCK on Zenoh; telemetry: DROP (UDP: no effect)
        lk.transport.send(data, reliable=any(m.get_msgId() in RELIABLE_MSG_IDS for m in msgs))
        if self._tlog is not None:
            self.record_tlog(data)

    def _encode_each(self, lk: Link, msgs: list[Any]) -> bytes:
        """Encode one by one, leaving out a message whose field does not fit its wire type (a
        state far out of bounds, e.g. a velocity over 327 m/s in GLOBAL_POSITION_INT's cm/s):
        telemetry must never stop the loop. Each is counted in ``encode_errors`` and logged
        (``encode_error`` in events.jsonl, at most once a second per message)."""
        out = []
        for m in msgs:
            try:
                out.append(lk.codec.encode(m))
            except (ValueError, OverflowError) as e:
                name = m.get_type()
                errs = self.encode_errors
                errs[name] = errs.get(name, 0) + 1
                last = self._reject_logged.get("encode:" + name)
                now = time.monotonic()
                if last is None or now - last[0] >= REJECT_LOG_PERIOD_S:
                    self._reject_logged["encode:" + name] = (now, errs[name])
                    self.veh.event("encode_error", msg=name, error=str(e), total=errs[name])
        return b"".join(out)

    def reply(self, lk: Link, *msgs: Any) -> None:
        """Send ``msgs`` on the link a request came from."""
        self.send(lk, list(msgs))

    def broadcast(self, *msgs: Any) -> None:
        """Send ``msgs`` on every link."""
        for lk in self.links:
            self.send(lk, list(msgs))

    @property
    def recording(self) -> bool:
        """True when the node writes a tlog (``--log``)."""
        return self._tlog is not None

    def record_tlog(self, data: bytes) -> None:
        """Buffer one tlog record of ``data`` (a datagram sent or received) until the flush."""
        tlog_write(self._tlog_buf, data, time.time())

    def flush(self) -> None:
        """Hand the tlog records buffered since the last call to the vehicle's writer thread."""
        if self._tlog is None:
            return
        data = self._tlog_buf.getvalue()
        self._tlog_buf = io.BytesIO()
        w = self.veh.logs.writer
        if w is not None:
            w.put(self._tlog, data)
        else:
            write_block(self._tlog, data)  # raises OSError (the records are dropped whole)

    def close(self) -> None:
        """Close every link, then write the rest of the tlog (an OSError from that write is
        raised after the file is closed); the receive totals go to events.jsonl first."""
        self.receiver.report(force=True)
        self.veh.event("link_totals", **self.link_totals())
        for lk in self.links:
            try:
                if hasattr(lk.transport, "link_status"):  # Zenoh: outages, sends lost in them
                    self.veh.event("link_status", link=lk.name, **lk.transport.link_status())
                lk.transport.close()
            except Exception as e:  # closing the others (and the tlog) must go on
                self.veh.event("link_close_error", link=lk.name, error=repr(e))
        if self._tlog is not None:
            fh, self._tlog = self._tlog, None
            try:
                write_block(fh, self._tlog_buf.getvalue())
            finally:
                fh.close()

    # ---- what the loop calls (the receiver and the streams do the work) ----------------------
    def poll(self) -> None:
        """Receive and handle what is waiting on every link, within the time budget
        (:meth:`Receiver.poll <firmware_sim.vehicle.mavlink.receiver.Receiver.poll>`)."""
        self.receiver.poll()
        if self.reboot_pending:
            self.reboot_pending = False
            self.run_reset.reboot()

    def emit(self) -> None:
        """Send the streams due at this tick and queued STATUSTEXTs, one datagram per link."""
        self.streams.emit()

    def emit_paused(self) -> None:
        """While the vehicle holds without ticking: a HEARTBEAT a second and the STATUSTEXTs."""
        self.streams.emit_paused()

    def build(self, mid: int) -> Any:
        """Message ``mid`` built from the vehicle's current state (None if not available)."""
        return self.streams.build(mid)

    def mission_item_reached(self, seq: int) -> None:
        """The vehicle passed mission item ``seq``: MISSION_ITEM_REACHED on every link."""
        self.broadcast(mav.MAVLink_mission_item_reached_message(seq))

    @property
    def rx_stats(self) -> dict[str, int]:
        """The receive counters over all links (:attr:`Receiver.stats`)."""
        return self.receiver.stats

    @property
    def rx_backlog(self) -> int:
        """Datagrams read and waiting to be handled, over all links."""
        return self.receiver.backlog

    @property
    def signing_rejections(self) -> int:
        """Messages the links' codecs rejected for their signature (unsigned, bad, replayed)."""
        return self.receiver.signing_rejections

    def link_totals(self) -> dict[str, Any]:
        """Whole-run receive figures: :attr:`rx_stats` and each link's codec counters."""
        return self.receiver.totals()

    # ---- rejected inputs ------------------------------------------------------------
    def reject(self, reason: str, msg: str, detail: str = "") -> None:
        """Count one refused input under ``reason`` and log it: an ``input_reject`` record in
        events.jsonl (the first of a reason at once, then at most one a second per reason, with
        the number since the previous record); a STATUSTEXT summary follows from emit()."""
        n = self.rejections.get(reason, 0) + 1
        self.rejections[reason] = n
        self._reject_seq += 1
        now = time.monotonic()
        last = self._reject_logged.get(reason)
        if last is None or now - last[0] >= REJECT_LOG_PERIOD_S:
            self._reject_logged[reason] = (now, n)
            self.veh.event(
                "input_reject",
                reason=reason,
                msg=msg,
                detail=detail[:200],
                count=n - (last[1] if last else 0),
                total=n,
            )

    def rejection_counts(self) -> dict[str, int]:
        """Every refused input so far, by reason: the handlers' :attr:`rejections` plus the
        codecs' frame-level counters over all links (``frame_bad_crc``, ``frame_bad``,
        ``frame_unknown_id``, ``frame_mavlink1``, ``frame_unsigned``, ``frame_bad_signature``,
        ``frame_replay``; ``garbage_bytes`` counts bytes skipped between frames)."""
        out = dict(self.rejections)
        for key, stat in _CODEC_REJECTS:
            n = sum(lk.codec.stats[stat] for lk in self.links)
            if n:
                out[key] = n
        return out

    def report_rejections(self) -> None:
        """At most every REJECT_REPORT_PERIOD_S of wall time, when inputs were refused since the
        last report: one STATUSTEXT ``Rejected N input(s): reason n, ...`` (the largest reasons;
        ``wrong_target`` is counted but not announced) and an ``input_rejections`` record with the
        totals in events.jsonl."""
        now = time.monotonic()
        last_wall, last_total = self._reject_reported
        if now - last_wall < REJECT_REPORT_PERIOD_S:
            return
        # the counts move only as datagrams are handled (a frame refused, a handler's reject()):
        # with none read or refused since a count that left no backlog, nothing new can be
        # reported (this runs every tick)
        seen = (self.receiver.stats["datagrams"], self._reject_seq)
        if seen == self._reject_seen:
            return
        self._reject_seen = seen if self.receiver.backlog == 0 else (-1, -1)
        counts = self.rejection_counts()
        loud = {k: v for k, v in counts.items() if k not in _QUIET_REJECTS}
        total = sum(loud.values())
        if total == last_total:
            return
        self._reject_reported = (now, total)
        self.veh.event("input_rejections", **counts)
        top = sorted(loud.items(), key=lambda kv: -kv[1])[:3]
        self.veh.say(
            MAV_SEVERITY_WARNING,
            f"Rejected {total - last_total} input(s): " + ", ".join(f"{k} {v}" for k, v in top),
        )

    # ---- dispatch ----------------------------------------------------------------------------
    def moves_partner(self, m: Any) -> bool:
        """May this accepted message make its sender the UDP partner (where streams go)? Only
        a ground station's: a HEARTBEAT of another system, or a message addressed to this
        vehicle (COMMAND_*, PARAM_*, MISSION_*, setpoints, our fault messages). Telemetry of
        other systems and commands to other systems never move it, so a flood of valid traffic
        meant for others cannot take the streams. With signing on, the message must be signed."""
        if self.key is not None and not m.get_signed():
            return False
        t = m.get_type()
        if t == "HEARTBEAT":
            return m.get_srcSystem() != self.sysid and m.type == MAV_TYPE_GCS
        return t in TARGETED_MESSAGES and self._for_us(m)

    def _for_us(self, m: Any) -> bool:
        # MANUAL_CONTROL names its target system "target"; SET_MODE has no target component
        ts = getattr(m, "target_system", getattr(m, "target", 0))
        tc = getattr(m, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, MAV_COMP_ID_AUTOPILOT1)

    def handle(self, lk: Link, m: Any) -> None:
        """Handle one accepted incoming message. A message addressed to another system or
        component is counted (``wrong_target``) and ignored; an exception in a handler is
        counted (``handler_error``) and re-raised (poll logs it and goes on)."""
        try:
            self._dispatch(lk, m)
        except Exception as e:
            self.reject("handler_error", m.get_type(), repr(e))
            raise

    def _dispatch(self, lk: Link, m: Any) -> None:
        t = m.get_type()
        if t in TARGETED_MESSAGES and not self._for_us(m):
            self.reject(
                "wrong_target",
                t,
                f"target {getattr(m, 'target_system', 0)}/{getattr(m, 'target_component', 0)}",
            )
            return
        if not lk.qftc and m.get_msgId() in MSG_IDS.values():
            self._qftc_on(lk, f"the peer sent {t}")
        handler = self._handlers.get(t)
        if handler is not None:
            handler(lk, m)

    def _qftc_on(self, lk: Link, why: str) -> None:
        """Our own messages go on ``lk`` from now on (its peer asked for them, ``why``)."""
        if not lk.qftc:
            lk.qftc = True
            self.veh.event("qftc_messages_on", link=lk.name, why=why)

    def qftc_requested(self, lk: Link, mid: int) -> None:
        """A SET_MESSAGE_INTERVAL or REQUEST_MESSAGE for message ``mid`` arrived on ``lk``: one of
        ours turns our messages on for that link."""
        if mid in MSG_IDS.values():
            self._qftc_on(lk, f"the peer requested message {mid}")

    def _heartbeat(self, _lk: Link, m: Any) -> None:
        # only a ground station's heartbeat feeds the GCS-link-loss failsafe (PX4: MAV_TYPE_GCS)
        if m.get_srcSystem() != self.sysid and m.type == MAV_TYPE_GCS:
            self.veh.gcs_heartbeat()

    def _manual_control(self, _lk: Link, m: Any) -> None:
        """MANUAL_CONTROL: the sticks (:mod:`firmware_sim.vehicle.manual`); out of range:
        refused and counted."""
        sticks = manual.sticks_of(m)
        if sticks is None:
            self.reject("manual_control_range", "MANUAL_CONTROL", f"{m.x} {m.y} {m.z} {m.r}")
            return
        manual.receive(self.veh, sticks)

    def _timesync(self, lk: Link, m: Any) -> None:
        if m.tc1 == 0:
            self.reply(lk, mav.MAVLink_timesync_message(round(self.veh.t * 1e9), m.ts1))

    def _ping(self, lk: Link, m: Any) -> None:
        if m.target_system == 0 and m.target_component == 0:
            self.reply(
                lk,
                mav.MAVLink_ping_message(
                    m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()
                ),
            )
