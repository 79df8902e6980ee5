"""The link to one vehicle: the transport, the codec, the receive thread and its dispatch, the
latest message and a bounded history of every type, subscriptions, waiting for messages and the
``.tlog`` recording. The plugins (telemetry, action, mission, ...) work through it
(docs/ground_station.md, "Python API").
"""

from __future__ import annotations

import collections
import contextlib
import logging
import queue
import select
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, BinaryIO

from ground_station.client.errors import ConnectionTimeout, GroundStationError
from link.codec import Codec
from link.dialect import (
    MAV_AUTOPILOT_INVALID,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_COMP_ID_AUTOPILOT1,
    MAV_COMP_ID_MISSIONPLANNER,
    MAV_SEVERITY_WARNING,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
    MAVLINK_MSG_ID_HOME_POSITION,
    MAVLINK_PROTOCOL_VERSION,
    dialect,
)
from link.impair import ImpairedTransport
from link.open import open_transport
from link.px4_ports import GCS_PORT, GCS_SYSID
from link.tlog import tlog_write

log = logging.getLogger(__name__)
mav = dialect()

#: where the ground station listens by default (QGroundControl's port)
DEFAULT_URL = f"udp://127.0.0.1:{GCS_PORT}"
#: our MAVLink component (GCS_SYSID, QGroundControl's system id, is in link.px4_ports)
GCS_COMPID = MAV_COMP_ID_MISSIONPLANNER
#: the vehicle's component (its autopilot)
VEHICLE_COMPID = MAV_COMP_ID_AUTOPILOT1
#: a command (or request) is re-sent this often until answered [s of wall time]. Short enough
#: that three retransmissions fall inside the vehicle's 1 s retransmission filter.
RETRY_S = 0.3
#: messages of one type kept for :meth:`Connection.history`
HISTORY_LEN = 6000
#: datagrams the receiver reads from the transport in one pass, at most
RX_BATCH = 2000

Hook = Callable[[Any], None]


class Subscription:
    """A queue of the messages of some types (and a predicate), fed by the receiver."""

    def __init__(self, types: Iterable[str], pred: Callable[[Any], bool] | None) -> None:
        self.types = frozenset(types)
        self.pred = pred
        self.q: queue.Queue[Any] = queue.Queue()


def open_vehicle_transport(
    url: str, sysid: int, impair: str | Mapping[str, Any] | None = None
) -> Any:
    """The transport of ``url`` for the ground station's side of vehicle ``sysid``, with the
    impairments ``impair`` (a spec such as ``"loss=10%,delay=20ms"`` or keyword arguments of
    :class:`link.impair.ImpairedTransport`) under it."""
    spec = impair if isinstance(impair, str) else None
    transport = open_transport(url, role="gcs", vehicle=str(sysid), impair=spec)
    if isinstance(impair, Mapping):
        try:
            transport = ImpairedTransport(transport, **impair)
        except BaseException:
            transport.close()
            raise
    return transport


class Connection:
    """The link to one vehicle (thread-safe). :meth:`start` starts the receive thread, which
    parses every frame with our :class:`link.codec.Codec` (system 255, component 190), sends a
    GCS HEARTBEAT at ``heartbeat_hz`` and keeps the latest message and the last
    ``history_len`` of every type. History timestamps are wall time (``time.monotonic``) of
    arrival."""

    def __init__(
        self,
        transport: Any,
        url: str,
        *,
        sysid: int = 1,
        signing_key: bytes | None = None,
        history_len: int = HISTORY_LEN,
        heartbeat_hz: float = 1.0,
    ) -> None:
        self.url = url
        self.sysid = int(sysid)
        self.transport = transport
        self.codec = Codec(GCS_SYSID, GCS_COMPID, signing_key)
        self._io = threading.Lock()  # transport + codec (encode) access
        self._state = threading.Condition()  # latest/history/subscriptions
        self._latest: dict[str, Any] = {}
        self._latest_t: dict[str, float] = {}
        self._history: dict[str, collections.deque[tuple[float, Any]]] = {}
        self._history_len = int(history_len)
        self._callbacks: dict[str, list[Hook]] = collections.defaultdict(list)
        self._subs: list[Subscription] = []
        self._arrival_hooks: dict[str, list[Hook]] = collections.defaultdict(list)
        self._published_hooks: dict[str, list[Hook]] = collections.defaultdict(list)
        self._tlog: BinaryIO | None = None
        self._tlog_lock = threading.Lock()
        self._closed = False
        self._heartbeat_period = 1.0 / heartbeat_hz if heartbeat_hz > 0 else 0.0
        self.statustexts: collections.deque[tuple[float, int, str]] = collections.deque(maxlen=500)
        self.stats: dict[str, Any] = {
            "rx_datagrams": 0,
            "rx_messages": 0,
            "rx_from_vehicle": 0,
            "seq_lost": 0,
            "tx_messages": 0,
            "commands": 0,
            "command_attempts": 0,
            "acks": 0,
            "duplicate_acks": 0,
            "fault_requests": 0,
            "fault_acks": 0,
            "duplicate_fault_acks": 0,
            "setpoints": 0,
            "callback_errors": 0,
        }
        self._last_seq: int | None = None
        self._st_last_id = 0
        self._rate_window: collections.deque[float] = collections.deque()
        self._stop = threading.Event()
        #: receive passes finished (under ``_state``), and whether the last one read as many
        #: datagrams as one pass takes (more may be waiting): for :meth:`drain`
        self._rx_passes = 0
        self._rx_last_full = False
        self._rx_thread = threading.Thread(target=self._receiver, name="gcs-rx", daemon=True)

    def start(self) -> None:
        """Start the receive thread (once the plugins have added their hooks)."""
        self._rx_thread.start()

    def on_arrival(self, name: str, hook: Hook) -> None:
        """Call ``hook(msg)`` in the receiver for every message of type ``name`` before it is
        published (latest, history, subscriptions): for state that a waiter reads next."""
        self._arrival_hooks[name].append(hook)

    def on_published(self, name: str, hook: Hook) -> None:
        """Call ``hook(msg)`` in the receiver for every message of type ``name`` once it is
        published, before the callbacks of :meth:`on`."""
        self._published_hooks[name].append(hook)

    def wait_ready(self, timeout: float = 10.0) -> None:
        """Wait for a HEARTBEAT, a LOCAL_POSITION_NED and a HOME_POSITION (asking for the home
        position at once). Raises ConnectionTimeout."""
        end = time.monotonic() + timeout
        asked = 0.0
        for name in ("HEARTBEAT", "LOCAL_POSITION_NED", "HOME_POSITION"):
            while True:
                left = end - time.monotonic()
                if self.latest(name) is not None:
                    break
                if left <= 0:
                    raise ConnectionTimeout(f"{self.url}: vehicle not ready: no {name} in time")
                if name == "HOME_POSITION" and time.monotonic() - asked > RETRY_S:
                    asked = time.monotonic()
                    self.send(
                        mav.MAVLink_command_long_message(
                            self.sysid, VEHICLE_COMPID, MAV_CMD_REQUEST_MESSAGE, 0,
                            MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0,
                        )
                    )  # fmt: skip
                with contextlib.suppress(TimeoutError):
                    self.wait_message(name, timeout=min(left, RETRY_S))

    # ---- I/O -------------------------------------------------------------------------------
    def send(self, msg: Any, *, reliable: bool = True) -> None:
        """Send any pymavlink message (our sysid/compid, signed when a key is set)."""
        with self._io:
            if self._closed:
                raise GroundStationError("the connection is closed")
            data = self.codec.encode(msg)
            self.transport.send(data, reliable=reliable)
            self.stats["tx_messages"] += 1
        self._log_tlog(data)

    def _log_tlog(self, data: bytes) -> None:
        if self._tlog is None:
            return
        with self._tlog_lock:
            if self._tlog is not None:
                try:
                    tlog_write(self._tlog, data, time.time())
                except ValueError:
                    pass

    def _wait_readable(self, timeout: float) -> None:
        t = self.transport
        inner = getattr(t, "inner", None)
        waiter = getattr(t, "wait", None) or getattr(inner, "wait", None)
        if waiter is not None:
            waiter(timeout)
            return
        fileno = getattr(t, "fileno", None)
        if fileno is not None:
            try:
                select.select([fileno()], [], [], timeout)
                return
            except (OSError, ValueError):
                pass
        time.sleep(min(timeout, 0.005))

    def _receiver(self) -> None:
        next_hb = time.monotonic()
        impaired_rx = hasattr(self.transport, "inner")
        while not self._stop.is_set():
            now = time.monotonic()
            if self._heartbeat_period and now >= next_hb:
                next_hb = now + self._heartbeat_period
                try:
                    heartbeat = mav.MAVLink_heartbeat_message(
                        MAV_TYPE_GCS,
                        MAV_AUTOPILOT_INVALID,
                        0,
                        0,
                        MAV_STATE_ACTIVE,
                        MAVLINK_PROTOCOL_VERSION,
                    )
                    self.send(heartbeat, reliable=False)
                except Exception:  # closed under us
                    if self._stop.is_set():
                        return
            try:
                # an impaired transport delivers delayed receptions on recv_all only: poll
                self._wait_readable(0.002 if impaired_rx else 0.05)
                with self._io:
                    if self._closed:
                        return
                    got = self.transport.recv_all(RX_BATCH)
            except Exception as e:
                if self._stop.is_set():
                    return
                log.debug("receive failed: %r", e)
                time.sleep(0.01)
                continue
            for data in got:
                self.stats["rx_datagrams"] += 1
                self._log_tlog(data)
                with self._io:
                    msgs = self.codec.parse(data)
                for m in msgs:
                    self._dispatch(m)
            with self._state:
                self._rx_passes += 1
                self._rx_last_full = len(got) >= RX_BATCH
                self._state.notify_all()

    def _dispatch(self, m: Any) -> None:
        st = self.stats
        st["rx_messages"] += 1
        if m.get_srcSystem() != self.sysid:
            return
        name = m.get_type()
        if m.get_srcComponent() == VEHICLE_COMPID:
            st["rx_from_vehicle"] += 1
            seq = m.get_seq()
            if self._last_seq is not None:
                gap = (seq - self._last_seq - 1) % 256
                if gap < 128:  # a large "gap" is a duplicate or reordered packet
                    st["seq_lost"] += gap
            self._last_seq = seq
        now = time.monotonic()
        self._rate_window.append(now)
        while self._rate_window and now - self._rate_window[0] > 2.0:
            self._rate_window.popleft()
        if name == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else m.text.decode("ascii", "replace")
            text = text.rstrip("\x00")
            chunk_id = int(getattr(m, "id", 0) or 0)
            if chunk_id and self._st_last_id == chunk_id and self.statustexts:
                text_prev = self.statustexts.pop()[2]
                text = text_prev + text  # a long text comes in 50-character chunks
            self._st_last_id = chunk_id
            self.statustexts.append((now, int(m.severity), text))
        for hook in self._arrival_hooks.get(name, ()):
            hook(m)
        with self._state:
            self._latest[name] = m
            self._latest_t[name] = now
            h = self._history.get(name)
            if h is None:
                h = self._history[name] = collections.deque(maxlen=self._history_len)
            h.append((now, m))
            for sub in self._subs:
                if name in sub.types and (sub.pred is None or sub.pred(m)):
                    sub.q.put(m)
            self._state.notify_all()
            cbs = list(self._callbacks.get(name, ())) + list(self._callbacks.get("*", ()))
        for hook in self._published_hooks.get(name, ()):
            hook(m)
        for cb in cbs:
            try:
                cb(m)
            except Exception as e:
                st["callback_errors"] += 1
                log.warning("callback for %s failed: %r", name, e)

    # ---- waiting on messages ---------------------------------------------------------------
    def subscribe(self, *types: str, pred: Callable[[Any], bool] | None = None) -> queue.Queue[Any]:
        """A queue that receives every later message of these types (matching ``pred``).
        Call :meth:`unsubscribe` with it when done."""
        sub = Subscription(types, pred)
        with self._state:
            self._subs.append(sub)
        sub.q.sub = sub  # type: ignore[attr-defined]
        return sub.q

    def unsubscribe(self, q: queue.Queue[Any]) -> None:
        """Stop feeding a queue from :meth:`subscribe`."""
        with self._state:
            self._subs = [s for s in self._subs if s.q is not q]

    def wait_message(
        self,
        name: str,
        pred: Callable[[Any], bool] | None = None,
        timeout: float = 5.0,
        *,
        newer: bool = True,
    ) -> Any:
        """The next message of type ``name`` (matching ``pred``) within ``timeout`` s; with
        ``newer=False`` the latest one is returned at once if it matches. Raises TimeoutError."""
        with self._state:
            if not newer:
                m = self._latest.get(name)
                if m is not None and (pred is None or pred(m)):
                    return m
        q = self.subscribe(name, pred=pred)
        try:
            return q.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            raise TimeoutError(f"no {name} within {timeout:g} s") from None
        finally:
            self.unsubscribe(q)

    def drain(self, timeout: float = 5.0) -> None:
        """Return once every datagram that had reached the transport when called has been
        dispatched (its hooks and callbacks run): after the vehicle has stopped, what it sent is
        all received. Raises TimeoutError if the receiver is that far behind after ``timeout``
        seconds, or GroundStationError if the connection is closed."""
        end = time.monotonic() + timeout
        with self._state:
            # the pass after the one under way began after this call: it read what was there
            target = self._rx_passes + 2
            while True:
                while self._rx_passes < target:
                    left = end - time.monotonic()
                    if self._closed:
                        raise GroundStationError("the connection is closed")
                    if left <= 0:
                        raise TimeoutError(f"{self.url}: receiver not drained within {timeout:g} s")
                    self._state.wait(min(left, 0.1))
                if not self._rx_last_full:
                    return
                target = self._rx_passes + 1  # that pass took a full batch: read on

    def wait_for(
        self, condition: Callable[[], bool], timeout: float = 10.0, what: str = "condition"
    ) -> None:
        """Wait until ``condition()`` holds (checked on every message). Raises TimeoutError
        naming ``what``."""
        end = time.monotonic() + timeout
        with self._state:
            while not condition():
                left = end - time.monotonic()
                if left <= 0 or self._closed:
                    raise TimeoutError(f"{what}: not reached within {timeout:g} s")
                self._state.wait(min(left, 0.1))

    def recent_warning(self) -> str:
        """The newest STATUSTEXT of warning severity or worse from the last second (the
        vehicle's reason for a refusal)."""
        time.sleep(0.02)  # the STATUSTEXT comes with the ACK or just after
        now = time.monotonic()
        for t, sev, text in reversed(self.statustexts):
            if now - t > 1.0:
                break
            if sev <= MAV_SEVERITY_WARNING:
                return text
        return ""

    # ---- the latest messages ---------------------------------------------------------------
    def latest(self, name: str) -> Any:
        """The last message of type ``name`` (e.g. ``"ATTITUDE"``), or None."""
        with self._state:
            return self._latest.get(name.upper())

    def latest_of(self, names: Iterable[str]) -> list[Any]:
        """The last message of each of these types (None for a type not seen), read at once."""
        with self._state:
            return [self._latest.get(name) for name in names]

    def age(self, name: str) -> float | None:
        """Seconds (wall) since the last message of type ``name`` arrived, or None."""
        with self._state:
            t = self._latest_t.get(name.upper())
        return None if t is None else time.monotonic() - t

    def history(self, name: str, seconds: float | None = None) -> list[tuple[float, Any]]:
        """``[(arrival time.monotonic(), message)]`` of type ``name`` from the last ``seconds``
        (all kept, at most ``history_len`` per type, when None), oldest first."""
        with self._state:
            h = list(self._history.get(name.upper(), ()))
        if seconds is None:
            return h
        t0 = time.monotonic() - seconds
        return [(t, m) for t, m in h if t >= t0]

    def rx_rate_hz(self) -> float:
        """Messages per second from the vehicle over the last 2 s."""
        with self._state:
            n = len(self._rate_window)
            span = (self._rate_window[-1] - self._rate_window[0]) if n > 1 else 0.0
        return (n - 1) / span if span > 0 else 0.0

    def on(self, name: str, callback: Hook) -> Callable[[], None]:
        """Call ``callback(msg)`` (in the receiver thread: keep it short) for every message of
        type ``name`` (``"*"``: all). Returns a function that removes the callback."""
        key = name.upper() if name != "*" else "*"
        with self._state:
            self._callbacks[key].append(callback)

        def remove() -> None:
            with self._state, contextlib.suppress(ValueError):
                self._callbacks[key].remove(callback)

        return remove

    # ---- recording -------------------------------------------------------------------------
    def record(self, path: str | Path) -> Path:
        """Write every datagram received and sent from now on to ``path`` as a ``.tlog``
        (``[uint64 big-endian us since the epoch][raw MAVLink packet]``), until
        :meth:`stop_recording` or :meth:`close`. Returns the path."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        fh = open(p, "ab")  # closed by stop_recording/close
        with self._tlog_lock:
            if self._tlog is not None:
                self._tlog.close()
            self._tlog = fh
        return p

    def stop_recording(self) -> None:
        """Close the ``.tlog`` (idempotent)."""
        with self._tlog_lock:
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None

    # ---- closing ---------------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    def close(self) -> None:
        """Stop the receiver, close the transport and the recording (idempotent)."""
        if self._closed:
            return
        self._stop.set()
        if self._rx_thread.ident is not None and self._rx_thread is not threading.current_thread():
            self._rx_thread.join(2.0)
        with self._io:
            self._closed = True
            with contextlib.suppress(Exception):
                self.transport.close()
        self.stop_recording()
        with self._state:
            self._state.notify_all()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            if not self._closed:
                self.close()
