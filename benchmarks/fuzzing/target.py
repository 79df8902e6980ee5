"""The fuzz target: a real vehicle and its MAVLink node on a loopback UDP link, fed one datagram
per input, stepped a few ticks, and checked against the invariants after every input."""

from __future__ import annotations

import math
import socket
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from firmware_sim.model.faults import MAX_MAGNITUDE, MIN_HOLD_S
from firmware_sim.sim.kernel import LOG_SLICES
from firmware_sim.vehicle.config import VehicleConfig
from firmware_sim.vehicle.core import SimVehicle
from firmware_sim.vehicle.limits import MAX_FAULT_SEGMENTS
from firmware_sim.vehicle.mavlink.faults import CHANNELS
from firmware_sim.vehicle.mavlink.node import MavNode
from link.codec import Codec

from .inputs import CLASSES, Case, Expect, lm_max
from .tracing import ArcTracer

#: codec counters that account for a received datagram (decoded or rejected)
ACCOUNT_KEYS = tuple(k for k in Codec.STAT_KEYS if k != "encoded")
TICKS_PER_INPUT = 2
#: every this many inputs, the ticks and the telemetry after the input are traced too
FULL_TRACE_EVERY = 50
#: rebuild the vehicle after this many inputs (fault tables and missions grow)
REBUILD_EVERY = 4000


# ---- the target ----------------------------------------------------------------------------
class Target:
    """A real vehicle and node with one UDP link on 127.0.0.1, and a client socket."""

    def __init__(
        self, log_dir: Path | None = None, capture: bool = False, rebuild: bool = True
    ) -> None:
        self.log_dir = log_dir
        #: rebuild the vehicle every REBUILD_EVERY inputs or when its fault table is nearly full
        self.auto_rebuild = rebuild
        #: keep the vehicle's replies (decoded) in :attr:`received` instead of dropping them
        self.capture = capture
        self.received: list[Any] = []
        self._rx = Codec(255, 190)
        self._tx = Codec(255, 190)
        self.client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client.bind(("127.0.0.1", 0))
        self.client.setblocking(False)
        self.client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.veh: SimVehicle | None = None
        self.node: MavNode | None = None
        self.handler_errors: list[dict[str, Any]] = []
        self.rebuilds = 0
        #: inputs the node dropped unparsed (a receive backlog overflowed)
        self.dropped = 0
        self.totals: Counter[str] = Counter()  # rejections of the vehicles already rebuilt
        self.build()

    def build(self) -> None:
        if self.veh is not None:
            self.totals.update(self.node.rejection_counts())
            self.veh.close()
            self.rebuilds += 1
        cfg = VehicleConfig(
            speed=0.0,
            gcs_udp=self.client.getsockname(),
            bind_gcs=("127.0.0.1", 0),
            api_udp=None,
            bind_api=None,
            log_dir=self.log_dir,
        )
        veh = SimVehicle(cfg)
        node = MavNode(veh)
        veh.attach_node(node)
        record = veh.event

        def event(name: str, /, **fields: Any) -> None:
            if name == "handler_error":
                self.handler_errors.append(fields)
            record(name, **fields)

        veh.event = event  # type: ignore[method-assign]  # observe, then log as usual
        veh.params.set("SYS_FAILURE_EN", 1)
        self.veh, self.node = veh, node
        self.port = node.ports["GCS"]
        self.n_inputs = 0
        self._faults_checked = 0
        self._expect_seen: set[bytes] = set()
        veh.tick()

    def close(self) -> None:
        if self.veh is not None:
            self.totals.update(self.node.rejection_counts())
            self.veh.close()
            self.veh = None
        self.client.close()

    def rejection_totals(self) -> Counter[str]:
        out = Counter(self.totals)
        if self.node is not None:
            out.update(self.node.rejection_counts())
        return out

    def _snapshot(self) -> dict[str, Any]:
        veh, node = self.veh, self.node
        return {
            "codec": sum(lk.codec.stats[k] for lk in node.links for k in ACCOUNT_KEYS),
            "codecs": [lk.codec for lk in node.links],  # objects, not ids (ids are reused)
            "dropped": getattr(node, "rx_stats", {}).get("dropped", 0),
            "rej": dict(node.rejection_counts()),
            "params": dict(veh.params.values),
            "faults": veh.sim.faults[0].n,
            "armed": veh.armed,
        }

    def run(self, case: Case, tracer: ArcTracer | None = None, full: bool = False) -> list[str]:
        """Feed one datagram through the real path; returns the invariant violations. The
        ``tracer`` (if any) records coverage while the node receives and handles the input
        (``full``: also while the vehicle ticks and emits)."""
        veh, node = self.veh, self.node
        before = self._snapshot()
        n_err = len(self.handler_errors)
        problems: list[str] = []
        mid = None
        try:
            self.client.sendto(case.data, self.port)
        except OSError as e:  # e.g. an empty datagram is fine; a too-long one is not sent
            problems.append(f"send failed: {e!r}") if len(case.data) <= lm_max() else None
        try:
            if tracer is not None:
                tracer.start()
            try:
                node.poll()
                for _ in range(100):  # what the budget left in the backlog (slow when traced)
                    if not getattr(node, "rx_backlog", 0):
                        break
                    node.poll()
            finally:
                if tracer is not None and not full:
                    tracer.stop()
            mid = self._snapshot()  # what the input did, before the ticks act on their own
            try:
                for _ in range(TICKS_PER_INPUT):
                    veh.tick()
                node.emit()
            finally:
                if tracer is not None and full:
                    tracer.stop()
        except Exception as e:
            problems.append(f"exception escaped: {e!r}")
        self._drain()
        if len(self.handler_errors) > n_err:
            problems += [f"handler raised: {h}" for h in self.handler_errors[n_err:]]
        problems += self.check_state()
        after = mid or self._snapshot()
        if (
            case.data
            # (SETUP_SIGNING replaces the codecs, and their counters with them)
            and all(a is b for a, b in zip(after["codecs"], before["codecs"], strict=True))
            and after["codec"] == before["codec"]
            and after["dropped"] == before["dropped"]
        ):
            problems.append("datagram not accounted for by the codec")
        if after["dropped"] > before["dropped"]:
            self.dropped += 1  # a receive backlog overflowed (flood protection): never parsed
        elif case.expect:
            # the same bytes again are a retransmission: acknowledged again, not re-counted
            repeat = case.data in self._expect_seen
            self._expect_seen.add(case.data)
            for ex in case.expect:
                problems += self._check_expect(ex, before, after, count=not repeat)
        self.n_inputs += 1
        if node.key is not None:  # a fuzzed SETUP_SIGNING turned signing on: turn it off
            problems += self._signing_off()
        full = veh.sim.faults[0].n >= MAX_FAULT_SEGMENTS - 8
        if self.auto_rebuild and (self.n_inputs >= REBUILD_EVERY or full):
            self.build()
        return problems

    def _signing_off(self) -> list[str]:
        """Send SETUP_SIGNING with an all-zero key, signed with the vehicle's current key,
        through the same path (the vehicle must be disarmed: disarm it first, forced)."""
        veh, node = self.veh, self.node
        c = Codec(255, 190, signing_key=node.key)
        msgs = [
            CLASSES["COMMAND_LONG"](1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
            CLASSES["SETUP_SIGNING"](1, 1, [0] * 32, 0),
        ]
        self.client.sendto(b"".join(c.encode(m) for m in msgs), self.port)
        node.poll()
        veh.tick()
        node.emit()
        self._drain()
        if node.key is not None:
            self.build()
            return ["a signed SETUP_SIGNING with a zero key did not turn signing off"]
        return []

    def _drain(self) -> None:
        while True:
            try:
                data = self.client.recv(70000)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if self.capture:
                self.received.extend(self._rx.parse(data))

    def send(self, *msgs: Any, expect: list[Expect] | None = None) -> list[str]:
        """Encode ``msgs`` (client 255/190) into one datagram and :meth:`run` it; the replies
        are in :attr:`received` when capturing."""
        data = b"".join(self._tx.encode(m) for m in msgs)
        return self.run(Case(data, "test", list(expect or [])))

    def replies(self, name: str) -> list[Any]:
        """Captured replies of type ``name`` (and forget them)."""
        out = [m for m in self.received if m.get_type() == name]
        self.received = [m for m in self.received if m.get_type() != name]
        return out

    def _check_expect(self, ex: Expect, before: dict, after: dict, count: bool = True) -> list[str]:
        out = []
        rb, ra = before["rej"], after["rej"]
        if ex.reason == "param":
            grew = any(ra.get(k, 0) > rb.get(k, 0) for k in ra if k.startswith("param_"))
        elif ex.reason == "frame_any":
            grew = any(ra.get(k, 0) > rb.get(k, 0) for k in ra if k.startswith("frame_"))
        else:
            grew = ra.get(ex.reason, 0) > rb.get(ex.reason, 0)
        if count and not grew:
            out.append(f"expected a {ex.reason} rejection ({ex.note}); counters {ra}")
        for what in ex.unchanged:
            if what == "faults" and after["faults"] != before["faults"]:
                out.append(f"a refused fault was injected ({ex.note})")
            elif what == "armed" and after["armed"] != before["armed"]:
                out.append(f"a refused input changed the armed state ({ex.note})")
            elif what in before["params"] and after["params"][what] != before["params"][what]:
                out.append(f"a refused PARAM_SET changed {what} ({ex.note})")
        return out

    def check_state(self) -> list[str]:
        """The vehicle-wide invariants (see the module docstring)."""
        veh = self.veh
        sim = veh.sim
        out = []
        for name, arr in (
            ("state", sim.x[0]),
            ("estimate", sim.est[0]),
            ("observer state", sim.obs_state[0]),
            ("reference", veh.ref_row),
        ):
            if not np.isfinite(arr).all():
                out.append(f"non-finite {name} left in the loop (failsafe {veh.failsafe})")
        # the last step's inputs may be non-finite only if that step tripped the failsafe
        # (motors off; a fault can make the observer diverge, which is what it is for)
        u = veh.last_row[LOG_SLICES["u_cmd"].start : LOG_SLICES["u"].stop]
        if not np.isfinite(u).all() and (veh.failsafe is None or veh.armed):
            out.append(f"non-finite input without the failsafe (armed {veh.armed})")
        for spec in veh.params.specs:
            v = veh.params[spec.name]
            if spec.readonly:
                continue
            if not (math.isfinite(v) and spec.min <= v <= spec.max):
                out.append(f"parameter {spec.name} = {v} outside [{spec.min}, {spec.max}]")
        segs = sim.faults[0].segments
        if len(segs) < self._faults_checked:
            self._faults_checked = 0
        for i in range(self._faults_checked, len(segs)):  # segments never change but end_s
            s = segs[i]
            vals = (s.value, s.fraction, s.rate, s.amplitude, s.mean, s.std, s.hold_s, s.start_s)
            if not all(math.isfinite(v) for v in vals) or math.isnan(s.end_s):
                out.append(f"fault #{i} has a non-finite field: {s}")
            elif not 0.0 <= s.fraction <= 1.0 or max(map(abs, vals[:6])) > MAX_MAGNITUDE:
                out.append(f"fault #{i} out of bounds: {s}")
            elif s.kind == "noise" and s.hold_s < MIN_HOLD_S:
                out.append(f"fault #{i} hold below {MIN_HOLD_S}: {s}")
            elif s.channel not in CHANNELS:
                out.append(f"fault #{i} on an unknown channel: {s}")
        self._faults_checked = len(segs)
        return out

    def fly(self, ticks: int, tracer: ArcTracer | None = None) -> list[str]:
        """Step ``ticks`` ticks without input (missions, takeoffs and failsafes play out), then
        emit the telemetry (traced, if a tracer is given); returns the invariant violations."""
        out = []
        try:
            for _ in range(ticks):
                self.veh.tick()
            if tracer is not None:
                tracer.start()
            try:
                self.node.emit()
            finally:
                if tracer is not None:
                    tracer.stop()
        except Exception as e:
            out.append(f"exception escaped: {e!r}")
        self._drain()
        return out + self.check_state()
