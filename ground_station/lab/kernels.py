"""The first run after an install or an upgrade compiles the stepper's numba kernels (a minute
or more on a loaded 2-core machine): the commands say so, and time it apart from the flight;
``quadftc compile`` compiles every built-in one into the cache ahead of time."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable

from firmware_sim.config.scenario import Scenario, load_scenario, paper_scenario_path
from firmware_sim.fcs.reference.shaper import SetpointShaper
from firmware_sim.jit_cache import is_cached
from firmware_sim.registry import BUILTIN_CONTROLLERS, BUILTIN_OBSERVERS
from firmware_sim.sim.kernel import run_chunk, run_chunk_parallel
from firmware_sim.sim.simulation import PARALLEL_MIN_N, Simulation

__all__ = ["COMPILING", "compile_all", "compile_if_needed", "first_tick"]

COMPILING = (
    "compiling the simulation kernels (first run after an install or an upgrade; "
    "about a minute on 2 cores, then they load from the cache)..."
)


def compile_if_needed(sc: Scenario, n_vehicles: int = 1) -> float | None:
    """When numba's cache lacks a kernel that ``n_vehicles`` vehicles of ``sc`` will run (the
    serial one; the multi-core one too from ``PARALLEL_MIN_N`` vehicles), compile it here with
    one tick of a throwaway simulation, saying so on stderr, and return the time it took [s];
    else None at once. ``quadftc demo`` calls it before it starts a vehicle, whose first
    heartbeat would otherwise wait for the compile (a minute or more on a loaded 2-core machine)
    past the demo's start-up timeout; ``quadftc reproduce`` and a local campaign
    (:func:`~ground_station.lab.campaign.runner.run_campaign`) before they fly."""
    wanted = [run_chunk] + ([run_chunk_parallel] if n_vehicles >= PARALLEL_MIN_N else [])
    missing = [k for k in wanted if is_cached(k) is False and not k.signatures]
    if not missing:
        return None
    print(COMPILING, file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    for kernel in missing:
        _one_tick(sc, parallel=kernel is run_chunk_parallel)()
    took = time.perf_counter() - t0
    print(f"compiled the kernels in {took:.0f} s", file=sys.stderr, flush=True)
    return took


def first_tick(sim: Simulation) -> float:
    """Fly the first tick alone and return its wall time [s]: numba compiles the kernel (the
    first run after an install or an upgrade, said on stderr first) or loads it from its cache
    there, so the real-time factor of the rest measures the flight only. A tick at a time gives
    the same numbers as a chunk at a time (tests/test_sim.py)."""
    kernel = run_chunk_parallel if sim.parallel else run_chunk
    compiling = is_cached(kernel) is False and not kernel.signatures
    if compiling:
        print(COMPILING, file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    sim.advance(1)
    startup_s = time.perf_counter() - t0
    if compiling:
        print(f"compiled the kernels in {startup_s:.0f} s", file=sys.stderr, flush=True)
    return startup_s


def compile_all(progress: Callable[[str], None] | None = None) -> list[tuple[str, float]]:
    """Compile (or load from numba's cache) every kernel the built-ins fly: one tick of the
    paper's scenario 3 with each built-in controller (observer ``nuio``) and each built-in
    observer (controller ``absmc``) on the serial kernel, ``PARALLEL_MIN_N`` vehicles on the
    multi-core one, and a step of the vehicle's setpoint shaper. Returns ``(what, seconds)``
    per item, in that order; ``progress`` gets one line per item as it ends."""
    sc = load_scenario(paper_scenario_path(3))
    items: list[tuple[str, Callable[[], object]]] = []
    for name in BUILTIN_CONTROLLERS:
        items.append((f"controller {name} (observer nuio)", _one_tick(sc, name, "nuio")))
    for name in BUILTIN_OBSERVERS:
        if name != "nuio":
            items.append((f"observer {name} (controller absmc)", _one_tick(sc, "absmc", name)))
    items.append((f"{PARALLEL_MIN_N} vehicles on both cores", _one_tick(sc, "absmc", "nuio", True)))
    items.append(("the vehicle's setpoint shaper", lambda: SetpointShaper(sc.dt_s).step()))
    out = []
    for what, fly in items:
        t0 = time.perf_counter()
        fly()
        took = time.perf_counter() - t0
        out.append((what, took))
        if progress is not None:
            progress(f"  {what:<44} {took:6.1f} s")
    return out


def _one_tick(
    sc: Scenario,
    controller: str | None = None,
    observer: str | None = None,
    parallel: bool = False,
) -> Callable[[], None]:
    """One tick of ``sc`` (its own controller and observer unless named), for one vehicle on
    the serial kernel or ``PARALLEL_MIN_N`` on the multi-core one: what compiles them."""

    def fly() -> None:
        n = PARALLEL_MIN_N if parallel else 1
        sim = Simulation(
            sc,
            list(range(n)),
            controller=controller,
            observer=observer,
            log_capacity=4,
            unbounded=True,
            parallel=parallel,
        )
        sim.advance(1)

    return fly


def configure_compile_parser(p: argparse.ArgumentParser) -> None:
    """``quadftc compile`` takes no option."""


def cmd_compile(args: argparse.Namespace) -> int:
    """``quadftc compile``: compile every built-in kernel into the cache, one line each."""
    where = os.environ.get("NUMBA_CACHE_DIR") or "numba's default cache folder"
    print(f"the built-in kernels, compiled into (or loaded from) {where}:")
    t0 = time.perf_counter()
    compile_all(lambda line: print(line, flush=True))
    print(f"done in {time.perf_counter() - t0:.1f} s; every command loads them from there")
    return 0
