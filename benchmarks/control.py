"""Control targets over seeds: divergence counts and RMSE spread per scenario and controller.

Flies the paper's three scenarios with every controller for the given seeds (one batch per
scenario and controller, metrics only) and prints a table; ``--json`` prints the rows.

    python benchmarks/control.py [--seeds 0-9] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

from firmware_sim.config.scenario import load_scenario, paper_scenario_path
from firmware_sim.sim.simulation import Simulation

CONTROLLERS = ("absmc", "absmc-paper", "absmc-nofe", "pid")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0-9", help='e.g. "0-9" or "0,3,5"')
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    from firmware_sim.config.seeds import parse_seeds

    seeds = parse_seeds(a.seeds)
    rows = []
    t0 = time.perf_counter()
    for c in CONTROLLERS:
        for n in (1, 2, 3):
            sc = load_scenario(paper_scenario_path(n))
            r = Simulation(sc, seeds=seeds, controller=c, log_every=0).run()
            div = [d for d in r.diverged_at_s if d is not None]
            ok = [i for i, d in enumerate(r.diverged_at_s) if d is None]
            row = {"controller": c, "scenario": n, "seeds": len(seeds), "diverged": len(div),
                   "diverged_at_s": [min(div), max(div)] if div else None}  # fmt: skip
            for ax in ("x", "y", "z", "phi"):
                v = [r.rmse(i)[ax] for i in ok]
                row[f"{ax}_mean"] = statistics.fmean(v) if v else None
                row[f"{ax}_max"] = max(v) if v else None
            rows.append(row)
    wall = time.perf_counter() - t0
    if a.json:
        print(json.dumps({"rows": rows, "wall_s": wall}))
        return 0
    print(f"seeds {a.seeds}: RMSE over the seeds that completed (mean / worst) [m, rad]")
    print("controller   sc  diverged        x mean   x max    y mean   y max    z mean   phi mean")
    for r in rows:
        d = f"{r['diverged']}/{r['seeds']}"
        if r["diverged_at_s"]:
            d += f" ({r['diverged_at_s'][0]:.1f}-{r['diverged_at_s'][1]:.1f} s)"
        vals = ("x_mean", "x_max", "y_mean", "y_max", "z_mean", "phi_mean")
        cells = "  ".join("   -   " if r[k] is None else f"{r[k]:.4f}" for k in vals)
        print(f"{r['controller']:12s} {r['scenario']}   {d:15s} {cells}")
    print(f"wall {wall:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
