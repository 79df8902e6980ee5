"""A tune file (docs/tune.md): which controller, which of its gains within which bounds, the
training scenarios and seeds, the held-out seeds, the objective and the optimiser's budget;
validated once, every error naming the file, the key and what was expected."""

from __future__ import annotations

import copy
import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_sim.config.controller import load_gains_file, resolve_controller
from firmware_sim.config.errors import ConfigError
from firmware_sim.config.files import read_toml
from firmware_sim.config.gains import parse_gains
from firmware_sim.config.keys import check_keys
from firmware_sim.config.scenario import (
    Scenario,
    parse_scenario,
)
from firmware_sim.fcs.plugin import ControllerPlugin, Gain
from ground_station.lab.campaign.reader import deep_merge, parse_seed_spec, read_scenario_doc
from ground_station.lab.metrics import QUANTITIES

TOP_KEYS = {
    "name",
    "description",
    "controller",
    "gains",
    "scenarios",
    "seeds",
    "objective",
    "optimiser",
    "start",
}
GAIN_KEYS = {"min", "max", "scale"}
SCENARIO_KEYS = {"path", "id", "set", "weight"}
SEEDS_KEYS = {"train", "held_out"}
OBJECTIVE_KEYS = {
    "weights",
    "normalise",
    "divergence",
    "saturation",
    "effort",
    "aggregate",
    "combine",
    "k",
    "q",
    "log_every",
}
OPTIMISER_KEYS = {"generations", "population", "seed", "sigma0"}
#: the per-axis terms of the objective: Table 3's tracking quantities
METRICS = QUANTITIES
NORMALISE = ("baseline", "paper")
AGGREGATES = ("mean_std", "quantile")
#: how a flight's per-quantity terms combine (docs/tune.md, "The objective")
COMBINES = ("sum", "max")
SCALES = ("linear", "log")


@dataclass(frozen=True)
class TunedGain:
    """One gain to tune: its declaration, the search bounds (inside the declared range, in the
    gain's unit) and whether it is searched on a linear or a log scale."""

    gain: Gain
    lo: float
    hi: float
    scale: str = "linear"

    def value(self, u: float) -> float:
        """The gain value at the normalised coordinate ``u`` in [0, 1]."""
        u = min(max(float(u), 0.0), 1.0)
        if self.scale == "log":
            v = self.lo * (self.hi / self.lo) ** u
        else:
            v = self.lo + (self.hi - self.lo) * u
        v = min(max(v, self.lo), self.hi)
        g = self.gain
        span = self.hi - self.lo
        if g.min_exclusive and v <= g.min:  # an open bound: stay just inside it
            v = g.min + 1e-9 * span
        if g.max_exclusive and v >= g.max:
            v = g.max - 1e-9 * span
        return v

    def coordinate(self, v: float) -> float:
        """The normalised coordinate of the gain value ``v`` (clipped into the bounds)."""
        v = min(max(float(v), self.lo), self.hi)
        if self.hi == self.lo:
            return 0.5
        if self.scale == "log":
            return math.log(v / self.lo) / math.log(self.hi / self.lo)
        return (v - self.lo) / (self.hi - self.lo)


@dataclass(frozen=True)
class TrainScenario:
    """A training scenario: its id, the path as written, the validated scenario (its
    ``[controller]`` set to the tuned controller), its weight and its paper number (Table 3's
    row) when it is the paper's scenario unchanged but for its name."""

    id: str
    path: str
    scenario: Scenario
    weight: float
    paper_n: int | None


@dataclass(frozen=True)
class Objective:
    """How a candidate is scored (docs/tune.md, "The objective")."""

    weights: dict[str, float]
    normalise: str = "baseline"
    divergence: float = 100.0
    saturation: float = 0.0
    effort: float = 0.0
    aggregate: str = "mean_std"
    #: how one flight's weighted normalised RMSEs combine: "sum", or "max" (the worst cell)
    combine: str = "sum"
    k: float = 1.0
    q: float = 0.9
    log_every: int = 50

    @property
    def needs_log(self) -> bool:
        """Whether the penalties need the (sparse) log: saturation or effort weighted."""
        return self.saturation > 0 or self.effort > 0


@dataclass(frozen=True)
class TuneSpec:
    """A validated tune file."""

    name: str
    description: str
    source: str
    controller: str
    plugin: ControllerPlugin
    start: dict[str, float]
    gains: tuple[TunedGain, ...]
    scenarios: tuple[TrainScenario, ...]
    train_seeds: tuple[int, ...]
    held_out_seeds: tuple[int, ...]
    objective: Objective
    generations: int
    population: int
    seed: int
    sigma0: float
    digest: str = field(default="")

    def values(self, u: Any) -> dict[str, float]:
        """Every gain's value at the normalised point ``u`` (the untuned ones at ``start``)."""
        out = dict(self.start)
        for g, x in zip(self.gains, u, strict=True):
            out[g.gain.name] = g.value(x)
        return out

    def x0(self) -> list[float]:
        """The starting point: the starting gains in normalised coordinates."""
        return [g.coordinate(self.start[g.gain.name]) for g in self.gains]


def _int(d: dict, key: str, source: str, path: str, default: int, lo: int) -> int:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ConfigError(source, path, f"got {v!r}", f"an integer >= {lo}")
    return v


def _num(d: dict, key: str, source: str, path: str, default: float, lo: float = 0.0) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < lo:
        raise ConfigError(source, path, f"got {v!r}", f"a finite number >= {lo:g}")
    return float(v)


def _parse_scenarios(
    raw: Any, controller: str, source: str, base_dir: Path
) -> tuple[TrainScenario, ...]:
    if not isinstance(raw, list) or not raw:
        raise ConfigError(source, "scenarios", f"got {raw!r}", "a non-empty array of tables")
    out: list[TrainScenario] = []
    seen: set[str] = set()
    for i, e in enumerate(raw):
        key = f"scenarios[{i}]"
        if isinstance(e, str):
            e = {"path": e}
        if not isinstance(e, dict):
            raise ConfigError(source, key, f"got {e!r}", "a path string or a table")
        check_keys(e, SCENARIO_KEYS, source, f"{key}.")
        doc, fsource, paper_n = read_scenario_doc(e.get("path"), base_dir, source, f"{key}.path")
        sets = e.get("set", {})
        if not isinstance(sets, dict):
            raise ConfigError(source, f"{key}.set", f"got {sets!r}", "a table of scenario keys")
        if set(sets) - {"name", "description"}:
            paper_n = None  # no longer the paper's scenario: no Table 3 row
        merged = deep_merge(doc, sets)
        dur = sets.get("duration_s")
        if isinstance(dur, int | float) and isinstance(merged.get("faults"), list):
            # a shortened run keeps the faults that start before its end
            merged["faults"] = [
                f for f in merged["faults"]
                if not isinstance(f, dict) or f.get("start_s", 0.0) < dur
            ]  # fmt: skip
        ctrl = merged.get("controller", {})
        if not isinstance(ctrl, dict):
            ctrl = {}
        if ctrl.get("type", "absmc") != controller:  # its gains belong to another controller
            merged["controller"] = {"type": controller}
        else:
            merged["controller"] = {**copy.deepcopy(ctrl), "type": controller}
        try:
            sc = parse_scenario(merged, fsource)
        except ConfigError as err:
            raise ConfigError(source, key, f"invalid scenario: {err}", "a valid scenario") from None
        sid = e.get("id", f"s{paper_n}" if paper_n else Path(fsource).stem)
        if not isinstance(sid, str) or not sid or sid in seen:
            raise ConfigError(source, f"{key}.id", f"got {sid!r}", "a distinct non-empty id")
        seen.add(sid)
        weight = _num(e, "weight", source, f"{key}.weight", 1.0)
        out.append(TrainScenario(sid, str(e.get("path")), sc, weight, paper_n))
    if not any(s.weight > 0 for s in out):
        raise ConfigError(source, "scenarios", "every weight is 0", "a weight > 0")
    return tuple(out)


def _parse_gains(
    raw: Any, plugin: ControllerPlugin, start: dict[str, float], source: str
) -> tuple[TunedGain, ...]:
    """``[gains]``: ``NAME = {}`` (the declared range), ``NAME = {min, max, scale}``; dotted
    names are written quoted (``"phi.k" = {min = 1, max = 20}``)."""
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(source, "gains", f"got {raw!r}", "a non-empty table of gains to tune")
    by_name = {g.name: g for g in plugin.gains}
    out: list[TunedGain] = []
    for name, b in raw.items():
        key = f'gains."{name}"' if "." in name else f"gains.{name}"
        if name not in by_name:
            raise ConfigError(
                source, key, f"{plugin.name} has no gain {name!r}", "one of " + ", ".join(by_name)
            )
        g = by_name[name]
        if g.choices or g.integer:
            raise ConfigError(
                source, key, f"{name} is {'a choice' if g.choices else 'an integer'}",
                "a continuous gain (set it in the scenario's [controller.gains] instead)",
            )  # fmt: skip
        if not isinstance(b, dict):
            raise ConfigError(source, key, f"got {b!r}", "a table {min, max, scale} (or {})")
        check_keys(b, GAIN_KEYS, source, f"{key}.")
        lo = _num(b, "min", source, f"{key}.min", g.min, -math.inf)
        hi = _num(b, "max", source, f"{key}.max", g.max, -math.inf)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ConfigError(
                source, key, f"the declared range of {name} is unbounded ({g.expected()})",
                "min and max given",
            )  # fmt: skip
        for bound, v in (("min", lo), ("max", hi)):
            if v < g.min or v > g.max:
                raise ConfigError(
                    source, f"{key}.{bound}", f"got {v:g}, outside {name}'s declared range",
                    g.expected(),
                )  # fmt: skip
        if lo >= hi:
            raise ConfigError(source, f"{key}.max", f"got {hi:g} <= min {lo:g}", "max > min")
        scale = b.get("scale", "linear")
        if scale not in SCALES:
            raise ConfigError(source, f"{key}.scale", f"got {scale!r}", '"linear" or "log"')
        if scale == "log" and lo <= 0:
            raise ConfigError(source, f"{key}.min", f"got {lo:g} with scale log", "min > 0")
        out.append(TunedGain(g, lo, hi, scale))
    return tuple(out)


def _parse_objective(raw: Any, source: str, scenarios: tuple[TrainScenario, ...]) -> Objective:
    if not isinstance(raw, dict):
        raise ConfigError(source, "objective", f"got {raw!r}", "a table")
    check_keys(raw, OBJECTIVE_KEYS, source, "objective.")
    w = raw.get("weights", {"x": 1.0, "y": 1.0, "z": 1.0})
    if not isinstance(w, dict) or not w:
        raise ConfigError(source, "objective.weights", f"got {w!r}", "a table metric = weight")
    weights = dict.fromkeys(METRICS, 0.0)
    for m in w:
        if m not in METRICS:
            raise ConfigError(
                source, f"objective.weights.{m}", "unknown metric", "one of " + ", ".join(METRICS)
            )
        weights[m] = _num(w, m, source, f"objective.weights.{m}", 0.0)
    if not any(weights.values()):
        raise ConfigError(source, "objective.weights", "every weight is 0", "a weight > 0")
    norm = raw.get("normalise", "baseline")
    if norm not in NORMALISE:
        raise ConfigError(source, "objective.normalise", f"got {norm!r}", '"baseline" or "paper"')
    if norm == "paper":
        for s in scenarios:
            if s.paper_n is None:
                raise ConfigError(
                    source, "objective.normalise",
                    f'"paper" but scenario {s.id!r} is not one of the paper\'s (unchanged)',
                    '"baseline", or only paper:N scenarios without set = {...}',
                )  # fmt: skip
    agg = raw.get("aggregate", "mean_std")
    if agg not in AGGREGATES:
        raise ConfigError(
            source, "objective.aggregate", f"got {agg!r}", '"mean_std" (mean + k std) or "quantile"'
        )
    combine = raw.get("combine", "sum")
    if combine not in COMBINES:
        raise ConfigError(
            source, "objective.combine", f"got {combine!r}", '"sum" or "max" (the worst cell)'
        )
    q = _num(raw, "q", source, "objective.q", 0.9)
    if q > 1:
        raise ConfigError(source, "objective.q", f"got {q:g}", "a quantile in [0, 1]")
    return Objective(
        weights=weights,
        normalise=norm,
        divergence=_num(raw, "divergence", source, "objective.divergence", 100.0),
        saturation=_num(raw, "saturation", source, "objective.saturation", 0.0),
        effort=_num(raw, "effort", source, "objective.effort", 0.0),
        aggregate=agg,
        combine=combine,
        k=_num(raw, "k", source, "objective.k", 1.0),
        q=q,
        log_every=_int(raw, "log_every", source, "objective.log_every", 50, 1),
    )


def parse_tune(doc: dict[str, Any], source: str, base_dir: Path) -> TuneSpec:
    """Validate a parsed tune file (``source`` names it; relative scenario paths are read from
    ``base_dir``). Raises :class:`ConfigError` naming the key, before anything flies."""
    check_keys(doc, TOP_KEYS, source, "")
    name = doc.get("name", Path(source).stem)
    desc = doc.get("description", "")
    if not isinstance(name, str) or not name or not isinstance(desc, str):
        raise ConfigError(source, "name", f"got {name!r}", "a non-empty string")
    if "controller" not in doc:
        raise ConfigError(source, "controller", "missing", "a controller name")
    ctrl = doc["controller"]
    plugin = resolve_controller(ctrl, source, "controller")
    scenarios = _parse_scenarios(doc.get("scenarios"), ctrl, source, base_dir)
    first = scenarios[0].scenario.controller
    start = dict(first.values) if first.name == ctrl else plugin.default_values()
    if "start" in doc:  # a gains file to start from (e.g. an earlier tune's gains.toml)
        path = doc["start"]
        if not isinstance(path, str) or not path:
            raise ConfigError(source, "start", f"got {path!r}", "the path of a gains file")
        file = Path(path) if Path(path).is_absolute() else base_dir / path
        try:
            given = load_gains_file(file)
        except ConfigError as e:
            raise ConfigError(
                source, "start", f"cannot use {path!r}: {e}", "a gains file"
            ) from None
        if given.plugin.gains != plugin.gains:
            raise ConfigError(
                source, "start", f"{path!r} holds gains of {given.name}", f"gains of {ctrl}"
            )
        start = dict(given.values)
    start = parse_gains(plugin, {}, source, base=start)
    gains = _parse_gains(doc.get("gains"), plugin, start, source)
    seeds = doc.get("seeds", {})
    if not isinstance(seeds, dict):
        raise ConfigError(source, "seeds", f"got {seeds!r}", "a table {train, held_out}")
    check_keys(seeds, SEEDS_KEYS, source, "seeds.")
    for k in SEEDS_KEYS:
        if k not in seeds:
            raise ConfigError(source, f"seeds.{k}", "missing", 'seeds, e.g. "0-3"')
    train = parse_seed_spec(seeds["train"], source, "seeds.train")
    held = parse_seed_spec(seeds["held_out"], source, "seeds.held_out")
    if set(train) & set(held):
        raise ConfigError(
            source, "seeds.held_out", f"shares seeds {sorted(set(train) & set(held))} with train",
            "seeds not used for training",
        )  # fmt: skip
    objective = _parse_objective(doc.get("objective", {}), source, scenarios)
    opt = doc.get("optimiser", {})
    if not isinstance(opt, dict):
        raise ConfigError(source, "optimiser", f"got {opt!r}", "a table")
    check_keys(opt, OPTIMISER_KEYS, source, "optimiser.")
    sigma0 = _num(opt, "sigma0", source, "optimiser.sigma0", 0.2)
    if not 0 < sigma0 <= 1:
        raise ConfigError(source, "optimiser.sigma0", f"got {sigma0:g}", "a step in (0, 1]")
    return TuneSpec(
        name=name,
        description=desc,
        source=source,
        controller=ctrl,
        plugin=plugin,
        start=start,
        gains=gains,
        scenarios=scenarios,
        train_seeds=tuple(train),
        held_out_seeds=tuple(held),
        objective=objective,
        generations=_int(opt, "generations", source, "optimiser.generations", 20, 1),
        population=_int(opt, "population", source, "optimiser.population", 8, 2),
        seed=_int(opt, "seed", source, "optimiser.seed", 0, 0),
        sigma0=sigma0,
    )


def load_tune(path: str | Path) -> TuneSpec:
    """Read and validate a tune file; raises :class:`ConfigError` naming the file and key."""
    doc, source = read_toml(path)
    spec = parse_tune(doc, source, Path(path).resolve().parent)
    text = Path(path).read_bytes()
    return _with_digest(spec, hashlib.sha256(text).hexdigest()[:16])


def _with_digest(spec: TuneSpec, digest: str) -> TuneSpec:
    return TuneSpec(**{**spec.__dict__, "digest": digest})
