"""The ground station's handle on one vehicle: :class:`Vehicle` composes the connection and the
plugins (``v.telemetry``, ``v.action``, ``v.mission``, ``v.offboard_control``, ``v.param``,
``v.failure``, ``v.run_reset``, as MAVSDK's ``drone.action`` ...) and offers their documented
methods itself (``v.arm()``, ``v.position_ned``, ...) (docs/ground_station.md, "Python API").
"""

from __future__ import annotations

import queue
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ground_station.client.action import Action
from ground_station.client.core import DEFAULT_URL, HISTORY_LEN, Connection, open_vehicle_transport
from ground_station.client.errors import CommandTimeout, ConnectionTimeout
from ground_station.client.failure import Failure
from ground_station.client.mission import Mission
from ground_station.client.offboard import Offboard, OffboardStream, Setpoint
from ground_station.client.param import Param
from ground_station.client.run_reset import RunReset
from ground_station.client.telemetry import Telemetry
from link.dialect import MAV_CMD_REQUEST_MESSAGE, MAV_RESULT_ACCEPTED, MSG_IDS
from link.open import parse_url


class Vehicle:
    """A connected vehicle (use :meth:`connect`). Thread-safe; a context manager.

    Attributes:
        connection: the link (:class:`~ground_station.client.core.Connection`): messages,
            subscriptions, recording.
        telemetry, action, mission, offboard_control, param, failure, run_reset: the plugins;
            every documented method of theirs is also a method of the vehicle.
    """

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
        self.connection = Connection(
            transport,
            url,
            sysid=sysid,
            signing_key=signing_key,
            history_len=history_len,
            heartbeat_hz=heartbeat_hz,
        )
        self.telemetry = Telemetry(self.connection)
        self.action = Action(self.connection)
        self.param = Param(self.connection)
        self.mission = Mission(self.connection, self.action, self.param, self.telemetry)
        self.offboard_control = Offboard(self.connection, self.telemetry, self.action)
        self.failure = Failure(self.connection)
        self.run_reset = RunReset(self.connection, self.action)
        self.connection.start()

    @classmethod
    def connect(
        cls,
        url: str = DEFAULT_URL,
        *,
        sysid: int = 1,
        timeout: float = 10.0,
        signing_key: bytes | None = None,
        impair: str | Mapping[str, Any] | None = None,
        **kwargs: Any,
    ) -> Vehicle:
        """Connect to the vehicle at ``url`` and wait for its first HEARTBEAT.

        Args:
            url: ``udp://HOST:PORT`` (we bind it and answer whoever talks to us, as QGC on
                14550) or ``zenoh://PROTO/HOST:PORT[/VEHICLE][?options]`` (VEHICLE defaults
                to ``sysid``; see :func:`link.open.open_transport`).
            sysid: the vehicle's MAVLink system id (messages from other systems are ignored).
            timeout: seconds to wait for the first HEARTBEAT.
            signing_key: 32-byte MAVLink 2 signing key (the vehicle's ``--signing-key``).
            impair: link impairments under the transport: a spec such as
                ``"loss=10%,delay=20ms"`` or keyword arguments of
                :class:`link.impair.ImpairedTransport`.
            kwargs: passed to :class:`Vehicle` (``history_len``, ``heartbeat_hz``).

        Raises:
            ValueError: a bad URL, sysid or impairment (the message names it).
            OSError: the UDP port is in use.
            ConnectionTimeout: no HEARTBEAT from system ``sysid`` within ``timeout``.
        """
        if not 1 <= int(sysid) <= 255:
            raise ValueError(f"sysid must be in 1..255, not {sysid!r}")
        spec = parse_url(url)
        t = open_vehicle_transport(url, sysid, impair)
        v = cls(t, url, sysid=sysid, signing_key=signing_key, **kwargs)
        try:
            v.wait_message("HEARTBEAT", timeout=timeout)
        except TimeoutError:
            v.close()
            where = f"{spec['addr'][0]}:{spec['addr'][1]}" if spec["kind"] == "udp" else "Zenoh"
            raise ConnectionTimeout(
                f"{url}: no HEARTBEAT from system {sysid} within {timeout:g} s (is the vehicle "
                f"running and sending to {where}?)"
            ) from None
        if spec["kind"] == "udp":
            v.request_own_messages(min(timeout, 3.0))
        return v

    def request_own_messages(self, timeout: float = 3.0) -> bool:
        """Ask the vehicle for our own messages (QFTC_FAULT_ESTIMATE, ..., docs/mavlink.md) on
        this link: it sends them only to a peer that asks (the link is otherwise pure
        common.xml, for QGroundControl). A REQUEST_MESSAGE of QFTC_FAULT_STATUS turns them on
        (a Zenoh link has them from the start). True when acknowledged."""
        try:
            ack = self.action.command(
                MAV_CMD_REQUEST_MESSAGE, MSG_IDS["QFTC_FAULT_STATUS"], timeout=timeout, check=False
            )
        except CommandTimeout:
            return False
        return ack.result == MAV_RESULT_ACCEPTED

    # ---- the connection (ground_station.client.core) ---------------------------------------
    @property
    def url(self) -> str:
        """The URL connected to."""
        return self.connection.url

    @property
    def sysid(self) -> int:
        """The vehicle's MAVLink system id."""
        return self.connection.sysid

    @property
    def transport(self) -> Any:
        """The transport under the link."""
        return self.connection.transport

    @property
    def codec(self) -> Any:
        """Our :class:`link.codec.Codec` (system 255, component 190)."""
        return self.connection.codec

    @property
    def stats(self) -> dict[str, Any]:
        """Counters: messages received and sent, commands, attempts, ACKs, duplicates, ..."""
        return self.connection.stats

    @property
    def statustexts(self) -> Any:
        """The last 500 STATUSTEXTs as ``(arrival time.monotonic(), severity, text)``."""
        return self.connection.statustexts

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self.connection.closed

    def wait_ready(self, timeout: float = 10.0) -> None:
        """Wait for a HEARTBEAT, a LOCAL_POSITION_NED and a HOME_POSITION
        (:meth:`Connection.wait_ready`)."""
        self.connection.wait_ready(timeout)

    def send(self, msg: Any, *, reliable: bool = True) -> None:
        """Send any pymavlink message (our sysid/compid, signed when a key is set)."""
        self.connection.send(msg, reliable=reliable)

    def subscribe(self, *types: str, pred: Callable[[Any], bool] | None = None) -> queue.Queue[Any]:
        """A queue of every later message of these types (:meth:`Connection.subscribe`)."""
        return self.connection.subscribe(*types, pred=pred)

    def unsubscribe(self, q: queue.Queue[Any]) -> None:
        """Stop feeding a queue from :meth:`subscribe`."""
        self.connection.unsubscribe(q)

    def wait_message(
        self,
        name: str,
        pred: Callable[[Any], bool] | None = None,
        timeout: float = 5.0,
        *,
        newer: bool = True,
    ) -> Any:
        """The next message of type ``name`` (:meth:`Connection.wait_message`)."""
        return self.connection.wait_message(name, pred, timeout, newer=newer)

    def wait_for(
        self, predicate: Callable[[Vehicle], bool], timeout: float = 10.0, what: str = "condition"
    ) -> None:
        """Wait until ``predicate(self)`` holds (checked on every message). Raises
        TimeoutError naming ``what``."""
        self.connection.wait_for(lambda: predicate(self), timeout, what)

    def drain(self, timeout: float = 5.0) -> None:
        """Wait until every datagram already received has been handled
        (:meth:`Connection.drain`): after the vehicle stopped, its last telemetry is in."""
        self.connection.drain(timeout)

    def latest(self, name: str) -> Any:
        """The last message of type ``name`` (e.g. ``"ATTITUDE"``), or None."""
        return self.connection.latest(name)

    def age(self, name: str) -> float | None:
        """Seconds (wall) since the last message of type ``name`` arrived, or None."""
        return self.connection.age(name)

    def history(self, name: str, seconds: float | None = None) -> list[tuple[float, Any]]:
        """``[(arrival time.monotonic(), message)]`` of type ``name``
        (:meth:`Connection.history`)."""
        return self.connection.history(name, seconds)

    def on(self, name: str, callback: Callable[[Any], None]) -> Callable[[], None]:
        """Call ``callback(msg)`` for every message of type ``name`` (:meth:`Connection.on`)."""
        return self.connection.on(name, callback)

    def record(self, path: str | Path) -> Path:
        """Record the link to a ``.tlog`` (:meth:`Connection.record`)."""
        return self.connection.record(path)

    def stop_recording(self) -> None:
        """Close the ``.tlog`` (idempotent)."""
        self.connection.stop_recording()

    def close(self) -> None:
        """Stop the receiver, close the transport and the recording (idempotent)."""
        self.connection.close()

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self.closed else f"mode {self.mode}, armed {self.armed}"
        return f"Vehicle({self.url!r}, sysid={self.sysid}, {state})"

    # ---- telemetry (ground_station.client.telemetry) ---------------------------------------
    @property
    def mode(self) -> str | None:
        """The PX4 mode name from the last HEARTBEAT (None before one)."""
        return self.telemetry.mode

    @property
    def armed(self) -> bool | None:
        """Armed flag of the last HEARTBEAT (None before one)."""
        return self.telemetry.armed

    @property
    def sim_time(self) -> float:
        """The vehicle's simulation time [s] (NaN before any telemetry)."""
        return self.telemetry.sim_time

    @property
    def position_ned(self) -> tuple[float, float, float] | None:
        """(north, east, down) [m] from LOCAL_POSITION_NED."""
        return self.telemetry.position_ned

    @property
    def velocity_ned(self) -> tuple[float, float, float] | None:
        """(vn, ve, vd) [m/s] from LOCAL_POSITION_NED."""
        return self.telemetry.velocity_ned

    @property
    def position_paper(self) -> tuple[float, float, float] | None:
        """(x north, y west, z up) [m] (the paper's frame)."""
        return self.telemetry.position_paper

    @property
    def target_ned(self) -> tuple[float, float, float] | None:
        """The vehicle's reference position (POSITION_TARGET_LOCAL_NED) [m]."""
        return self.telemetry.target_ned

    @property
    def attitude_frd(self) -> tuple[float, float, float] | None:
        """(roll, pitch, yaw) [rad] from ATTITUDE."""
        return self.telemetry.attitude_frd

    @property
    def fault_estimate(self) -> dict[str, Any] | None:
        """The NUIO's estimates (:attr:`Telemetry.fault_estimate`)."""
        return self.telemetry.fault_estimate

    @property
    def fault_truth(self) -> dict[str, Any] | None:
        """The injected faults (:attr:`Telemetry.fault_truth`)."""
        return self.telemetry.fault_truth

    @property
    def fault_status(self) -> dict[str, Any] | None:
        """Active faults (:attr:`Telemetry.fault_status`)."""
        return self.telemetry.fault_status

    @property
    def loop_stats(self) -> dict[str, float] | None:
        """The vehicle's real-time loop figures (:attr:`Telemetry.loop_stats`)."""
        return self.telemetry.loop_stats

    def link_quality(self) -> dict[str, Any]:
        """Received rate, sequence gaps, heartbeat age (:meth:`Telemetry.link_quality`)."""
        return self.telemetry.link_quality()

    def wait_mode(self, mode: str, timeout: float = 30.0) -> None:
        """Wait until the HEARTBEAT reports ``mode``."""
        self.telemetry.wait_mode(mode, timeout)

    def wait_disarmed(self, timeout: float = 60.0) -> None:
        """Wait until the HEARTBEAT reports disarmed (e.g. after landing)."""
        self.telemetry.wait_disarmed(timeout)

    # ---- commands (ground_station.client.action) -------------------------------------------
    @property
    def acks_by_command(self) -> Any:
        """Command id -> ACKs consumed (exactly one per completed command call)."""
        return self.action.acks_by_command

    @property
    def calls_by_command(self) -> Any:
        """Command id -> command calls made."""
        return self.action.calls_by_command

    def command(
        self,
        command: int,
        *params: float | None,
        timeout: float = 5.0,
        name: str | None = None,
        check: bool = True,
    ) -> Any:
        """Send COMMAND_LONG ``command`` until its COMMAND_ACK (:meth:`Action.command`)."""
        return self.action.command(command, *params, timeout=timeout, name=name, check=check)

    def sync_state(self, timeout: float = 3.0) -> bool:
        """Ask for a HEARTBEAT now and wait for it (:meth:`Action.sync_state`)."""
        return self.action.sync_state(timeout)

    def arm(self, timeout: float = 5.0, *, sync: bool = True) -> None:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM, p1 = 1)."""
        self.action.arm(timeout, sync=sync)

    def disarm(self, force: bool = False, timeout: float = 5.0, *, sync: bool = True) -> None:
        """Disarm (refused in the air unless ``force``)."""
        self.action.disarm(force, timeout, sync=sync)

    def takeoff(
        self, alt_m: float | None = None, timeout: float = 5.0, *, sync: bool = True
    ) -> None:
        """Take off to ``alt_m`` above home (None: the vehicle's MIS_TAKEOFF_ALT)."""
        self.action.takeoff(alt_m, timeout, sync=sync)

    def land(self, timeout: float = 5.0, *, sync: bool = True) -> None:
        """Land here (MAV_CMD_NAV_LAND); the vehicle disarms after touchdown."""
        self.action.land(timeout, sync=sync)

    def hold(self, timeout: float = 5.0, *, sync: bool = True) -> None:
        """Hold position (AUTO.LOITER)."""
        self.action.hold(timeout, sync=sync)

    def set_mode(self, name: str, timeout: float = 5.0, *, sync: bool = True) -> None:
        """Switch to a PX4 mode by name (:meth:`Action.set_mode`)."""
        self.action.set_mode(name, timeout, sync=sync)

    def request_message(self, msg_id: int, timeout: float = 5.0) -> None:
        """Ask for one message now (MAV_CMD_REQUEST_MESSAGE)."""
        self.action.request_message(msg_id, timeout)

    # ---- missions (ground_station.client.mission) ------------------------------------------
    def upload_mission(
        self,
        waypoints: Sequence[Sequence[float]],
        *,
        frame: str = "ned",
        land_at_end: bool = False,
        timeout: float = 10.0,
    ) -> None:
        """Upload waypoints as a mission (:meth:`Mission.upload_mission`)."""
        self.mission.upload_mission(
            waypoints, frame=frame, land_at_end=land_at_end, timeout=timeout
        )

    def fly_trajectory(
        self,
        waypoints: Sequence[Sequence[float]],
        speed: float | None = None,
        *,
        frame: str = "ned",
        land_at_end: bool = False,
        wait: bool = False,
        timeout: float = 10.0,
    ) -> None:
        """Fly waypoints as a mission (:meth:`Mission.fly_trajectory`)."""
        self.mission.fly_trajectory(
            waypoints, speed, frame=frame, land_at_end=land_at_end, wait=wait, timeout=timeout
        )

    # ---- offboard (ground_station.client.offboard) -----------------------------------------
    def send_setpoint(self, sp: Setpoint, *, frame: str = "ned") -> None:
        """Send one SET_POSITION_TARGET_LOCAL_NED (:meth:`Offboard.send_setpoint`)."""
        self.offboard_control.send_setpoint(sp, frame=frame)

    def offboard(
        self,
        setpoints: Callable[[float], Setpoint | None] | Iterable[Setpoint],
        rate_hz: float = 20.0,
        *,
        duration: float | None = None,
        frame: str = "ned",
        time_base: str = "sim",
        start: bool = True,
        timeout: float = 5.0,
    ) -> OffboardStream:
        """Stream setpoints and switch to OFFBOARD (:meth:`Offboard.offboard`)."""
        return self.offboard_control.offboard(
            setpoints,
            rate_hz,
            duration=duration,
            frame=frame,
            time_base=time_base,
            start=start,
            timeout=timeout,
        )

    # ---- faults (ground_station.client.failure) --------------------------------------------
    def inject_fault(
        self, channel: str | int, type: str, *, timeout: float = 5.0, **params: Any
    ) -> int:
        """Inject one fault segment; returns its id (:meth:`Failure.inject_fault`)."""
        return self.failure.inject_fault(channel, type, timeout=timeout, **params)

    def clear_faults(self, channel: str | int | None = None, *, timeout: float = 5.0) -> int:
        """End the fault segments of one channel or all (:meth:`Failure.clear_faults`)."""
        return self.failure.clear_faults(channel, timeout=timeout)

    # ---- run resets (ground_station.client.run_reset) --------------------------------------
    def reset_run(
        self,
        scenario: str | bytes,
        seed: int | None = None,
        run_s: float | None = None,
        *,
        timeout: float = 60.0,
        wait: bool = False,
    ) -> dict[str, Any]:
        """Reset a scripted vehicle for a new run (:meth:`RunReset.reset_run`)."""
        return self.run_reset.reset_run(scenario, seed, run_s, timeout=timeout, wait=wait)

    def run_status(self, m: Any = None) -> dict[str, Any] | None:
        """The vehicle's run from QFTC_RUN_STATUS (:meth:`RunReset.run_status`)."""
        return self.run_reset.run_status(m)

    def wait_run_end(self, transfer_id: int | None, timeout: float = 60.0) -> dict[str, Any]:
        """Wait until a reset run has ended or diverged (:meth:`RunReset.wait_run_end`)."""
        return self.run_reset.wait_run_end(transfer_id, timeout)

    # ---- parameters (ground_station.client.param) ------------------------------------------
    def params(self, timeout: float = 10.0) -> dict[str, float | int]:
        """Every parameter (:meth:`Param.params`)."""
        return self.param.params(timeout)

    def param_get(self, name: str, timeout: float = 3.0) -> float | int:
        """One parameter by name (:meth:`Param.param_get`). Raises ParamNotFound."""
        return self.param.param_get(name, timeout)

    def param_set(self, name: str, value: float, timeout: float = 3.0) -> float | int:
        """Set a parameter and check the echo (:meth:`Param.param_set`)."""
        return self.param.param_set(name, value, timeout)
