"""PX4 SITL's UDP ports and system id for vehicle instance N (``px4 -i N``), written once for the
vehicle (``quadftc vehicle --instance N``) and the ground station.

Instance N is MAVLink system N + 1. Its ground-station link binds 18570 + N and sends to 14550,
where one QGroundControl hears every instance and tells them apart by system id. Its API link
binds 14580 + N and sends to 14540 + N, where one MAVSDK per vehicle listens. PX4 sends the API
link of every instance from 10 up to 14549: 14540 + 10 would be the ground station's 14550.
docs/vehicle.md, "Several vehicles", has the table.
"""

from __future__ import annotations

from dataclasses import dataclass

#: where ground stations listen (QGroundControl's default UDP port)
GCS_PORT = 14550
#: where the API of instance 0 listens (MAVSDK's default ``udp://:14540``)
API_PORT = 14540
#: the API port every instance from :data:`SHARED_API_FROM` up sends to
SHARED_API_PORT = 14549
SHARED_API_FROM = 10
#: what instance N's ground-station and API links bind: these bases + N
GCS_BIND_BASE = 18570
API_BIND_BASE = 14580
#: the ground station's own system id (QGroundControl's and MAVProxy's default)
GCS_SYSID = 255
#: the largest vehicle system id: PX4's MAV_SYS_ID range is 1..250
MAX_SYSID = 250
#: the largest instance (system id MAX_SYSID)
MAX_INSTANCE = MAX_SYSID - 1


@dataclass(frozen=True)
class InstancePorts:
    """Instance ``instance``'s system id and UDP ports (PX4 SITL's multi-vehicle layout)."""

    instance: int
    sysid: int
    gcs_bind: int
    gcs_remote: int
    api_bind: int
    api_remote: int


def instance_ports(instance: int) -> InstancePorts:
    """The system id and ports of PX4 SITL instance ``instance`` (0 to :data:`MAX_INSTANCE`);
    raises ValueError naming the instance and the range otherwise."""
    if isinstance(instance, bool) or not isinstance(instance, int):
        raise ValueError(f"instance: expected an integer 0..{MAX_INSTANCE}, got {instance!r}")
    if not 0 <= instance <= MAX_INSTANCE:
        raise ValueError(
            f"instance {instance}: expected 0..{MAX_INSTANCE} (system id 1..{MAX_SYSID}, "
            "PX4's MAV_SYS_ID range)"
        )
    return InstancePorts(
        instance=instance,
        sysid=instance + 1,
        gcs_bind=GCS_BIND_BASE + instance,
        gcs_remote=GCS_PORT,
        api_bind=API_BIND_BASE + instance,
        api_remote=API_PORT + instance if instance < SHARED_API_FROM else SHARED_API_PORT,
    )
