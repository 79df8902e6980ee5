"""One unit of work: one vectorised :class:`~firmware_sim.sim.simulation.Simulation` call over a
batch of seeds of one variant, one controller and one observer, and the records it yields
(docs/campaigns.md, "Running")."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba

from firmware_sim.config.scenario import parse_scenario
from firmware_sim.sim.kernel import FAIL_COMMAND, FAIL_DIVERGED, FAIL_REASONS
from firmware_sim.sim.simulation import Simulation
from ground_station.lab.campaign.entries import run_hash, tuned_document
from ground_station.lab.campaign.results import STATUS_LOST
from ground_station.lab.campaign.variants import Variant, run_document
from ground_station.lab.metrics import position_rmse

#: a record's ``outcome`` (:func:`outcome`)
OUTCOMES = ("ok", "over", "diverged", "error")


@dataclass(frozen=True)
class Unit:
    """A run unit: one vectorised Simulation call (variant, controller, observer, seed batch);
    ``observer`` None: the scenario's own."""

    variant: Variant
    controller: str
    seeds: tuple[int, ...]
    observer: str | None = None
    #: a table entry of ``controllers`` (:meth:`~.entries.ControllerEntry.to_json`): ``controller``
    #: is then its label, and the unit flies the entry's controller with its gains
    tuned: dict[str, Any] | None = None

    def payload(self, metrics: Sequence[str], fail_above: dict, threads: int | None) -> dict:
        """What a worker needs to fly the unit (:func:`run_unit`): plain, picklable values."""
        v = self.variant
        flown = self.tuned["controller"] if self.tuned else self.controller
        doc = tuned_document(v.doc, self.tuned)
        out = {
            "variant": v.id,
            "scenario": v.scenario_id,
            "params": v.params,
            "hash": run_hash(v.hash, self.tuned),
            "doc": run_document(doc, v.gains, flown, self.observer),
            "source": v.source,
            "controller": self.controller,
            "observer": self.observer,
            "seeds": list(self.seeds),
            "metrics": list(metrics),
            "fail_above": fail_above,
            "threads": threads,
        }
        if self.tuned:
            out["flown_controller"] = flown
        return out


def outcome(rec: dict[str, Any], fail_above: dict[str, dict[str, float]]) -> tuple[str, list[str]]:
    """``ok``, ``over`` (a metric over its ``fail_above`` threshold: the list names them),
    ``diverged`` or ``error`` for one record."""
    if rec.get("status") != "ok":
        return "error", []
    if rec.get("diverged"):
        return "diverged", []
    over = []
    for group, tab in fail_above.items():
        vals = rec.get(group) or {}
        for q, thr in tab.items():
            v = rec.get("pos_rmse") if (group == "rmse" and q == "pos") else vals.get(q)
            if v is None or not math.isfinite(v) or v > thr:
                over.append(f"{group}.{q}")
    return ("over" if over else "ok"), over


def base_record(p: dict, seed: int) -> dict[str, Any]:
    """The key fields of the record of one seed of a unit payload."""
    return {
        "variant": p["variant"],
        "scenario": p["scenario"],
        "params": p["params"],
        "controller": p["controller"],
        "observer": p.get("observer"),
        "seed": int(seed),
        "hash": p["hash"],
        **({"flown_controller": p["flown_controller"]} if "flown_controller" in p else {}),
    }


def set_kernel_threads(n: int) -> None:
    """Threads of the multi-core kernel for what this thread flies next: a campaign's units, a
    tune's batches (numba's setting is per thread, so Dask worker threads each get their own)."""
    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))


def run_unit(p: dict[str, Any]) -> list[dict[str, Any]]:
    """Fly one run unit (a payload from :meth:`Unit.payload`) and return one record per seed.

    Never raises for a bad run: an exception (an invalid variant, a controller that cannot be
    built, a failing solve) becomes an ``error`` record for every seed of the unit."""
    t0 = time.perf_counter()
    seeds = p["seeds"]
    try:
        if p.get("threads"):
            set_kernel_threads(int(p["threads"]))
        sc = parse_scenario(p["doc"], p["source"])
        sim = Simulation(
            sc,
            seeds=seeds,
            controller=p.get("flown_controller", p["controller"]),
            observer=p.get("observer"),
            log_every=0,
        )
        res = sim.run()
    except Exception as e:  # recorded, the campaign goes on
        wall = time.perf_counter() - t0
        out = []
        for s in seeds:
            r = base_record(p, s)
            r.update(
                status="error",
                error=f"{type(e).__name__}: {e}",
                outcome="error",
                wall_s=wall / len(seeds),
                batch=len(seeds),
            )
            out.append(r)
        return out
    wall = time.perf_counter() - t0
    out = []
    metrics = p["metrics"]
    for i, s in enumerate(seeds):
        div = res.diverged_at_s[i]
        r = base_record(p, s)
        failed = plugin_failure(sim, i)
        if failed is not None:  # the kernel stopped it: the plug-in's fault, not a divergence
            r.update(
                status="error",
                error=failed,
                outcome="error",
                stopped_at_s=div,
                wall_s=wall / len(seeds),
                batch=len(seeds),
            )
            out.append(r)
            continue
        r.update(status="ok", error=None, diverged=div is not None, diverged_at_s=div)
        if "rmse" in metrics:
            rm = res.rmse(i)
            r["rmse"] = rm
            r["pos_rmse"] = position_rmse(rm)
        if "fe_rmse" in metrics:
            r["fe_rmse"] = res.fe_rmse(i)
        if "fe_rmse_lumped" in metrics:
            r["fe_rmse_lumped"] = res.fe_rmse(i, lumped=True)
        r["sim_s"] = res.ticks * res.dt if div is None else div
        r["outcome"], r["over"] = outcome(r, p["fail_above"])
        r["wall_s"] = wall / len(seeds)
        r["batch"] = len(seeds)
        out.append(r)
    return out


def plugin_failure(sim: Simulation, i: int) -> str | None:
    """Why the kernel stopped vehicle i of a flown run, when a plug-in stopped it (a non-finite
    command or estimate, or a plain-Python step that raised: :meth:`Simulation.stopped_because`),
    naming the plug-in; None when it flew to the end or its state diverged."""
    why = sim.stopped_because(i)
    if why is None or why == FAIL_REASONS[FAIL_DIVERGED]:
        return None
    who = sim.controller if why.startswith(FAIL_REASONS[FAIL_COMMAND]) else sim.observer
    return f"{who}: {why}, stopped by the kernel at t = {sim.div_k[i] * sim.dt:g} s"


def lost_records(p: dict, why: str) -> list[dict[str, Any]]:
    """Records for the seeds of a unit whose worker died under it: ``status: "lost"``,
    ``error: "worker lost: <why>"``. Not a result: ``--resume`` flies them again."""
    out = []
    for s in p["seeds"]:
        r = base_record(p, s)
        r.update(
            status=STATUS_LOST,
            error=f"worker lost: {why}",
            outcome="error",
            wall_s=0.0,
            batch=len(p["seeds"]),
        )
        out.append(r)
    return out
