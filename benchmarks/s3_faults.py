"""Which of the paper's scenario-3 fault groups a controller survives.

Scenario 3 (60 s) is flown with every subset of its four fault groups kept and the rest
removed: the actuator faults of Table 1 on f_a1 (roll) and f_a4 (thrust), and the sensor faults
of Table 2 on f_s1 (the measured phi_dot) and on f_s4 and f_s5 together (the measured x and y
velocities); each group includes its channels' noise segments. The wind, the uncertainty and
the reference are scenario 3's. For each controller and subset it prints how many seeds
diverged and when: docs/tune.md ("Why the PID and INDI diverge in scenario 3") quotes it.

Usage::

    python benchmarks/s3_faults.py [--controllers pid,indi] [--seeds 0-4] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time

from firmware_sim.config.errors import ConfigError
from firmware_sim.config.scenario import load_scenario, paper_scenario_path
from firmware_sim.sim.simulation import Simulation
from ground_station.lab.campaign.reader import parse_seed_spec

#: the fault groups of scenario 3, by the channels they act on
GROUPS = {"fa1": ("fa1",), "fa4": ("fa4",), "fs1": ("fs1",), "fs4+fs5": ("fs4", "fs5")}


def fly(controller: str, seeds: list[int]) -> list[dict]:
    """One row per subset of :data:`GROUPS` (fewest kept first): the groups kept, how many of
    ``seeds`` diverged and the earliest and latest divergence times [s]."""
    base = load_scenario(paper_scenario_path(3))
    rows = []
    for r in range(len(GROUPS) + 1):
        for kept in itertools.combinations(GROUPS, r):
            chans = {c for g in kept for c in GROUPS[g]}
            sc = dataclasses.replace(base, faults=[f for f in base.faults if f.channel in chans])
            res = Simulation(sc, seeds=seeds, controller=controller, log_every=0).run()
            times = [t for t in res.diverged_at_s if t is not None]
            rows.append(
                {
                    "controller": controller,
                    "kept": list(kept),
                    "diverged": len(times),
                    "of": len(seeds),
                    "first_s": min(times) if times else None,
                    "last_s": max(times) if times else None,
                }
            )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controllers", default="pid,indi", help="comma-separated (default pid,indi)")
    ap.add_argument("--seeds", default="0-4", help='e.g. "0-4" (default) or "0,3"')
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:
        seeds = parse_seed_spec(args.seeds, "command line", "--seeds")
    except ConfigError as e:
        ap.error(str(e))
    t0 = time.perf_counter()
    rows = [row for c in args.controllers.split(",") for row in fly(c.strip(), seeds)]
    if args.json:
        print(json.dumps({"rows": rows, "wall_s": round(time.perf_counter() - t0, 2)}))
        return 0
    print("| controller | fault groups kept | diverged | when [s] |")
    print("|---|---|---|---|")
    for r in rows:
        when = "" if r["first_s"] is None else f"{r['first_s']:.2f}-{r['last_s']:.2f}"
        kept = " + ".join(r["kept"]) or "none"
        print(f"| {r['controller']} | {kept} | {r['diverged']}/{r['of']} | {when} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
