"""Where a tune's generations fly: in this process (one batch per training scenario, the batch
kernel on every core), on a local process pool (``--workers N``) or on a Dask cluster
(``--scheduler URL``), each worker flying a slice of the candidates as one batch. Every vehicle
flies the same numbers wherever it flies and whatever its batch (docs/tune.md, "Where it
flies")."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

import numpy as np

from firmware_sim import registry
from firmware_sim.config.errors import ConfigError
from firmware_sim.config.scenario import Scenario
from ground_station.lab.campaign.executors import dask_client, pool_context
from ground_station.lab.campaign.units import set_kernel_threads
from ground_station.lab.tune.objective import Flight, fly, fly_scenario
from ground_station.lab.tune.spec import Objective, TuneSpec

__all__ = ["Batch", "Flights", "FlightsLost", "InlineFlights", "fly_batch", "open_flights"]


class FlightsLost(RuntimeError):
    """A worker, or the cluster, failed while a generation flew: the tune stops; the state of
    the last finished generation is saved, so ``--resume`` goes on from it."""


@dataclass(frozen=True)
class Batch:
    """What one worker flies: these candidates on these seeds of one training scenario
    (``scenario_id``, the validated ``scenario`` itself), with the tune's controller (by name:
    the worker looks it up in the registry), its starting gains and objective; the multi-core
    kernel on ``threads`` threads (None: every core)."""

    controller: str
    start: dict[str, float]
    objective: Objective
    scenario_id: str
    scenario: Scenario
    candidates: tuple[dict[str, float], ...]
    seeds: tuple[int, ...]
    threads: int | None = None


def fly_batch(b: Batch) -> tuple[list[list[Flight]], float]:
    """Fly one :class:`Batch` (in a worker): the flights per candidate and the batch's wall
    time [s], as :func:`~ground_station.lab.tune.objective.fly` returns them."""
    if b.threads:
        set_kernel_threads(b.threads)
    plugin = registry.controller(b.controller)  # the registry keeps what it loaded
    return fly_scenario(
        plugin, b.controller, b.start, b.objective, b.scenario, b.candidates, b.seeds
    )


class InlineFlights:
    """In this process: one batch per training scenario (every candidate, every seed)."""

    def fly(
        self, spec: TuneSpec, candidates: Sequence[dict[str, float]], seeds: Sequence[int]
    ) -> tuple[dict[str, list[list[Flight]]], float]:
        """``{scenario id: flights per candidate}`` and the batches' wall time [s]."""
        out: dict[str, list[list[Flight]]] = {}
        wall = 0.0
        for ts in spec.scenarios:
            out[ts.id], w = fly(spec, ts, candidates, seeds)
            wall += w
        return out, wall

    def close(self) -> None:
        """Nothing to release."""


class _Distributed:
    """Slices every scenario's candidates over ``slots`` workers, flies the slices as batches
    there and joins them in candidate order; subclasses say how a list of batches is mapped."""

    slots: int
    threads: int | None

    def _map(self, batches: list[Batch]) -> list[tuple[list[list[Flight]], float]]:
        raise NotImplementedError

    def fly(
        self, spec: TuneSpec, candidates: Sequence[dict[str, float]], seeds: Sequence[int]
    ) -> tuple[dict[str, list[list[Flight]]], float]:
        """As :meth:`InlineFlights.fly`; the wall time is the whole map's."""
        slices = [
            s for s in np.array_split(np.arange(len(candidates)), self.slots) if s.size
        ]  # contiguous, in order
        batches = [
            Batch(spec.controller, dict(spec.start), spec.objective, ts.id, ts.scenario,
                  tuple(dict(candidates[int(c)]) for c in s), tuple(seeds), self.threads)
            for ts in spec.scenarios
            for s in slices
        ]  # fmt: skip
        t0 = time.perf_counter()
        results = self._map(batches)
        wall = time.perf_counter() - t0
        out: dict[str, list[list[Flight]]] = {ts.id: [] for ts in spec.scenarios}
        for b, (flights, _w) in zip(batches, results, strict=True):
            out[b.scenario_id].extend(flights)
        return out, wall


class PoolFlights(_Distributed):
    """A local :class:`~concurrent.futures.ProcessPoolExecutor` of ``workers`` processes
    (forkserver, else spawn), each kernel on its share of the cores."""

    def __init__(self, workers: int) -> None:
        self.slots = workers
        self.threads = max(1, (os.cpu_count() or 1) // workers)
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=pool_context())

    def _map(self, batches: list[Batch]) -> list[tuple[list[list[Flight]], float]]:
        try:
            return list(self._pool.map(fly_batch, batches))
        except BrokenProcessPool as e:
            raise FlightsLost(f"a worker of the process pool died ({e})") from None

    def close(self) -> None:
        """Stop the workers."""
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskFlights(_Distributed):
    """Batches as tasks on a Dask distributed cluster, one per worker thread, each kernel on
    one thread."""

    def __init__(self, scheduler: Any) -> None:
        self.client, self._own = dask_client(scheduler)
        self.slots = max(1, sum(self.client.nthreads().values()))
        self.threads = 1

    def _map(self, batches: list[Batch]) -> list[tuple[list[list[Flight]], float]]:
        futures = self.client.map(fly_batch, batches, pure=False)
        try:
            return self.client.gather(futures)
        except Exception as e:  # KilledWorker, a lost scheduler, a worker's error
            lines = [x.strip() for x in str(e).splitlines() if x.strip()] or [type(e).__name__]
            raise FlightsLost(f"the Dask cluster failed: {type(e).__name__}: {lines[0]}") from None

    def close(self) -> None:
        """Close the client if this object opened it."""
        if self._own:
            self.client.close()


#: where a tune flies (:func:`open_flights`)
Flights = InlineFlights | PoolFlights | DaskFlights


def open_flights(workers: int = 1, scheduler: Any = None) -> Flights:
    """Where a tune flies: ``scheduler`` (a Dask address or Client), else ``workers`` local
    processes (1: this process, the batch kernel on every core). Raises :class:`ConfigError`
    for a count below 1 or both given."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError("--workers", "workers", f"got {workers!r}", "an integer >= 1")
    if scheduler is not None:
        if workers != 1:
            raise ConfigError(
                "--workers", "workers", "given with --scheduler", "one of --workers, --scheduler"
            )
        return DaskFlights(scheduler)
    return InlineFlights() if workers == 1 else PoolFlights(workers)
