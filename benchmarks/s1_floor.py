"""What sets the ABSMC's scenario-1 x and y RMSE: the wind or the parametric uncertainty.

Scenario 1 (60 s, no faults, no sensor noise) is flown with a gains file on the held-out seeds
as the paper sets it, and again with each disturbance source removed: the mean wind (the Von
Karman turbulence kept), the whole wind (both generators and the mean), the parametric
uncertainty (the truth airframe set to the nominal one), and both. For each variant it prints
the mean and largest x and y RMSE over the seeds beside the paper's Table 3 (1.22e-3 and
1.24e-3 m): docs/tune.md ("Table 3 cell by cell") quotes it.

Usage::

    python benchmarks/s1_floor.py [--gains FILE] [--seeds 10-12] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from firmware_sim.config.controller import load_gains_file
from firmware_sim.config.errors import ConfigError
from firmware_sim.config.scenario import Scenario, load_scenario, paper_scenario_path
from firmware_sim.sim.simulation import Simulation
from ground_station.lab.campaign.reader import parse_seed_spec

ROOT = Path(__file__).resolve().parents[1]
#: the gains flown unless --gains says otherwise: the third ABSMC tune stage's
DEFAULT_GAINS = ROOT / "scenarios" / "tune" / "results" / "absmc-table3" / "gains.toml"
#: the paper's Table 3, scenario 1 [m]
PAPER = {"x": 1.22e-3, "y": 1.24e-3}


def variants(base: Scenario) -> dict[str, Scenario]:
    """Scenario 1 as the paper sets it and with each disturbance source removed (it has no
    sensor noise)."""
    no_wind = dataclasses.replace(base.wind, enabled=False)
    no_mean = dataclasses.replace(base.wind, include_mean=False)
    nominal = {"truth": base.airframe, "uncertainty": {}}
    return {
        "as the paper": base,
        "turbulence only (no mean wind)": dataclasses.replace(base, wind=no_mean),
        "no wind": dataclasses.replace(base, wind=no_wind),
        "no uncertainty": dataclasses.replace(base, **nominal),
        "neither wind nor uncertainty": dataclasses.replace(base, wind=no_wind, **nominal),
    }


def fly(gains_path: Path, seeds: list[int]) -> list[dict]:
    """One row per variant: x and y RMSE [m] (mean and largest over ``seeds``), divergences."""
    base = load_scenario(paper_scenario_path(1))
    base = dataclasses.replace(base, controller=load_gains_file(gains_path))
    rows = []
    for name, sc in variants(base).items():
        res = Simulation(sc, seeds=seeds, log_every=0).run()
        row: dict = {"variant": name, "diverged": sum(t is not None for t in res.diverged_at_s)}
        for axis in ("x", "y"):
            vals = np.array([res.rmse(i)[axis] for i in range(len(seeds))])
            row[f"{axis}_mean"] = float(vals.mean())
            row[f"{axis}_max"] = float(vals.max())
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gains", type=Path, default=DEFAULT_GAINS, help="a gains.toml")
    ap.add_argument("--seeds", default="10-12", help='e.g. "10-12" (default: the held-out seeds)')
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:
        seeds = parse_seed_spec(args.seeds, "command line", "--seeds")
        t0 = time.perf_counter()
        rows = fly(args.gains, seeds)
    except ConfigError as e:
        ap.error(str(e))
    if args.json:
        print(json.dumps({"rows": rows, "seeds": seeds, "wall_s": time.perf_counter() - t0}))
        return 0
    print(f"| scenario 1 ({len(seeds)} seeds) | x RMSE mean (max) [m] | y RMSE mean (max) [m] |")
    print("|---|---|---|")
    print(f"| paper, Table 3 | {PAPER['x']:.2e} | {PAPER['y']:.2e} |")
    for r in rows:
        div = f" ({r['diverged']} diverged)" if r["diverged"] else ""
        print(
            f"| {r['variant']}{div} | {r['x_mean']:.2e} ({r['x_max']:.2e}) "
            f"| {r['y_mean']:.2e} ({r['y_max']:.2e}) |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
