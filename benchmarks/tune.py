"""Wall time of one ``quadftc tune`` generation: ``--population`` candidates x ``--seeds`` seeds
of the paper's scenario 3 (``--duration`` s, default its 60 s) in one batched Simulation with
per-vehicle gains, as :func:`ground_station.lab.tune.optimiser.fly_generation` flies it (the
ABSMC's ten gains of ``scenarios/tune/absmc.toml``, candidates drawn uniformly in their bounds).

One warm-up generation (compilation excluded), then the median of ``--repeat``. The machine's
load average is printed with the figures. ``--workers 1 2`` flies every generation once in this
process and once on a pool of two workers (``quadftc tune --workers 2``), alternating, the same
candidates both ways (their flights must be equal), and reports each; ``s_per_generation`` is
the first count's. Usage::

    python benchmarks/tune.py [--json] [--population 16] [--seeds 10] [--duration 60] [--repeat 1]
                              [--workers 1 [2 ...]]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from ground_station.lab.tune.flights import open_flights
from ground_station.lab.tune.optimiser import fly_generation
from ground_station.lab.tune.spec import load_tune

TUNE_FILE = Path(__file__).resolve().parents[1] / "scenarios" / "tune" / "absmc.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--population", type=int, default=16)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds simulated per run")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--workers", type=int, nargs="+", default=[1], help="worker counts to compare")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    spec = load_tune(TUNE_FILE)
    s3 = next(s for s in spec.scenarios if s.paper_n == 3)
    sc = s3.scenario
    if args.duration != sc.duration_s:
        sc = dataclasses.replace(sc, duration_s=args.duration, faults=[
            f for f in sc.faults if f.start_s < args.duration
        ])  # fmt: skip
    spec = dataclasses.replace(spec, scenarios=(dataclasses.replace(s3, scenario=sc),))
    rng = np.random.default_rng(0)
    seeds = tuple(range(args.seeds))

    where = {n: open_flights(n) for n in args.workers}

    def generation() -> dict[int, float]:
        cands = [spec.values(rng.uniform(size=len(spec.gains))) for _ in range(args.population)]
        walls, flown = {}, {}
        for n, flights in where.items():
            t0 = time.perf_counter()
            flown[n], _ = fly_generation(spec, cands, seeds, flights)
            walls[n] = time.perf_counter() - t0
        first = flown[args.workers[0]]
        assert all(f == first for f in flown.values()), "the flights differ between worker counts"
        return walls

    warm = dataclasses.replace(spec, scenarios=(dataclasses.replace(
        s3, scenario=dataclasses.replace(sc, duration_s=2 * sc.dt_s, faults=[])),))  # fmt: skip
    for flights in where.values():  # also starts the pools' workers
        fly_generation(warm, [spec.start] * args.population, seeds, flights)
    runs = [generation() for _ in range(args.repeat)]
    for flights in where.values():
        flights.close()
    by_workers = {n: statistics.median(r[n] for r in runs) for n in args.workers}
    walls = [r[args.workers[0]] for r in runs]
    vehicles = args.population * args.seeds
    out = {
        "s_per_generation": statistics.median(walls),
        "s_per_generation_by_workers": by_workers,
        "walls_s_by_workers": {n: [r[n] for r in runs] for n in args.workers},
        "population": args.population,
        "seeds": args.seeds,
        "vehicles": vehicles,
        "duration_s": args.duration,
        "vehicle_s_per_s": vehicles * args.duration / statistics.median(walls),
        "walls_s": walls,
        "load_average": os.getloadavg(),
        "cpus": os.cpu_count(),
        "machine": platform.machine(),
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"one generation: {vehicles} vehicles ({args.population} x {args.seeds} seeds) x "
            f"{args.duration:g} s of scenario 3 in {out['s_per_generation']:.1f} s wall "
            f"({out['vehicle_s_per_s']:.0f} simulated vehicle-s per s); load average "
            f"{out['load_average'][0]:.2f} on {out['cpus']} cpus"
        )
        base = by_workers[args.workers[0]]
        for n, w in by_workers.items():
            print(f"  --workers {n}: {w:.2f} s per generation (ratio {w / base:.2f})")


if __name__ == "__main__":
    main()
