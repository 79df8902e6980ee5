"""One vehicle of a shared batch :class:`~firmware_sim.sim.simulation.Simulation`, seen as a
simulation of one vehicle: what the swarm's vehicles fly (docs/swarm.md).

A :class:`BatchMember` exposes vehicle ``i``'s rows of the batch's per-vehicle arrays as
one-row views (``member.x[0]`` is ``batch.x[i]``; writes go through), its fault schedule, and
fault injection and clearing on that vehicle alone. It does not step: the owner of the batch
calls :meth:`Simulation.advance` for every member at once and hands each its log rows. What a
batch shares (the observer's design, the kernels) cannot be changed for one member.
"""

from __future__ import annotations

from collections.abc import Iterator, MutableMapping, Sequence
from typing import Any

import numpy as np

from firmware_sim.model.faults import FaultSchedule, FaultSegment
from firmware_sim.sim.simulation import Simulation

#: the batch's per-vehicle arrays a member shows as its own one-row views
ROW_ARRAYS = (
    "x",
    "Pt",
    "Pn",
    "est",
    "obs_state",
    "u_prev",
    "fa_prev",
    "om_prev",
    "armed",
    "ground_z",
    "div_k",
    "fail",
    "ctrl_p",
    "ctrl_s",
    "ctrl_out",
    "metrics",
)
#: what a batch shares with all its members, read through unchanged
SHARED = (
    "scenario",
    "dt",
    "unbounded",
    "parallel",
    "observer_spec",
    "observer",
    "observer_plugin",
    "nuio_gains",
    "controller",
    "controller_spec",
    "controller_plugin",
)


class SharedInBatch(RuntimeError):
    """A change one member cannot make because its batch shares the thing changed."""


class _MemberErrors(MutableMapping):
    """The batch's ``plugin_errors`` for one member, keyed 0 as a one-vehicle simulation's."""

    def __init__(self, errors: dict[int, str], i: int) -> None:
        self._errors, self._i = errors, i

    def __getitem__(self, key: int) -> str:
        if key != 0:
            raise KeyError(key)
        return self._errors[self._i]

    def __setitem__(self, key: int, value: str) -> None:
        if key != 0:
            raise KeyError(key)
        self._errors[self._i] = value

    def __delitem__(self, key: int) -> None:
        if key != 0:
            raise KeyError(key)
        del self._errors[self._i]

    def __iter__(self) -> Iterator[int]:
        return iter([0] if self._i in self._errors else [])

    def __len__(self) -> int:
        return int(self._i in self._errors)


class BatchMember:
    """Vehicle ``i`` of ``batch`` with the one-vehicle :class:`Simulation` interface the
    real-time vehicle uses (:class:`firmware_sim.vehicle.core.SimVehicle`)."""

    N = 1
    #: one vehicle of a batch: the observer's design belongs to the batch
    #: (:class:`firmware_sim.vehicle.tuning.Tuning` refuses observer gains and presets for a
    #: member), and the vehicle cannot be rebuilt alone (a reboot is refused)
    member_of_batch = True

    def __init__(self, batch: Simulation, i: int) -> None:
        if not 0 <= i < batch.N:
            raise IndexError(f"vehicle {i}: the batch has {batch.N}")
        self.batch = batch
        self.index = i
        self.seeds = [batch.seeds[i]]
        self.plugin_errors = _MemberErrors(batch.plugin_errors, i)
        for name in ROW_ARRAYS:  # views: they stay valid as long as the batch keeps its arrays
            setattr(self, name, getattr(batch, name)[i : i + 1])

    def __getattr__(self, name: str) -> Any:
        if name in SHARED:
            return getattr(self.batch, name)
        raise AttributeError(f"BatchMember has no attribute {name!r}")

    @property
    def k(self) -> int:
        """The batch's tick count (every member steps together)."""
        return self.batch.k

    @property
    def faults(self) -> list[FaultSchedule]:
        return [self.batch.faults[self.index]]

    @property
    def obs_params(self) -> np.ndarray:
        return self.batch.obs_params

    @obs_params.setter
    def obs_params(self, _value: np.ndarray) -> None:
        raise SharedInBatch(
            "the observer's design is shared by every vehicle of this scenario in the swarm; "
            "fly the vehicle alone (quadftc vehicle) to change it"
        )

    def advance(self, n_ticks: int, ref_rows: np.ndarray | None = None) -> None:
        raise SharedInBatch("a member of a batch steps with its batch (Simulation.advance)")

    def take_log(self) -> np.ndarray:
        raise SharedInBatch("a member's log rows come from its batch's take_log()")

    def inject_fault(self, seg: FaultSegment, vehicles: Sequence[int] | None = None) -> int:
        """Add ``seg`` to this vehicle alone (:meth:`Simulation.inject_fault`)."""
        return self.batch.inject_fault(seg, vehicles=[self.index])

    def clear_faults(self, channel: str | None = None) -> int:
        """End this vehicle's active or future segments of ``channel`` (None: all) now."""
        return self.batch.clear_faults(channel, vehicles=[self.index])

    def active_faults(self, vehicle: int = 0) -> list[FaultSegment]:
        return self.batch.active_faults(self.index)

    def stopped_because(self, i: int = 0) -> str | None:
        return self.batch.stopped_because(self.index)
