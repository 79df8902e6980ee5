"""Reading a campaign file: every key checked, every error naming the file, the key and what
was expected; loading executes nothing (docs/campaigns.md, "Campaign files")."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

import numpy as np

import scenarios
from firmware_sim.config.errors import ConfigError
from firmware_sim.config.files import read_data_file, read_toml
from firmware_sim.config.keys import check_keys
from firmware_sim.config.observer import resolve_observer
from firmware_sim.config.scenario import PAPER_SCENARIOS, paper_scenario_path, parse_scenario
from firmware_sim.config.seeds import parse_seeds
from firmware_sim.config.values import name_and_description
from firmware_sim.fcs.lmi import PRESETS
from firmware_sim.fcs.plugin import Gain
from firmware_sim.model.faults import KIND_PARAMS, SEGMENT_KEYS
from firmware_sim.registry import controller as find_controller
from ground_station.lab.campaign.entries import parse_entries
from ground_station.lab.campaign.spec import (
    FAULT_KINDS,
    GAIN_SECTIONS,
    METRICS,
    SWEEP_KINDS,
    Campaign,
    ScenarioEntry,
    Sweep,
    SweepParam,
    gain_target,
    is_number,
)
from ground_station.lab.campaign.variants import (
    MAGNITUDE_FIELDS,
    expand_variants,
    fmt_value,
    selected_faults,
)
from ground_station.lab.metrics import FE_CHANNELS, RMSE_NAMES

#: the keys of a campaign file's top level, of a ``[[scenarios]]`` table, a ``[[sweeps]]`` table
#: and a ``[[sweeps.params]]`` table
TOP_KEYS = {
    "name",
    "description",
    "scenarios",
    "scenario_overrides",
    "controllers",
    "observers",
    "seeds",
    "sweeps",
    "metrics",
    "output",
    "run",
}
SCENARIO_ENTRY_KEYS = {"path", "id", "set", "faults"}
SWEEP_KEYS = {"name", "mode", "samples", "seed", "scenarios", "params"}
PARAM_KEYS = {
    "name",
    "kind",
    "fault",
    "channel",
    "type",
    "field",
    "values",
    "range",
    "steps",
    "log",
    "keep_length",
    "key",
}
#: a gain sweep's targets: ``{key: [(plug-in name, its Gain), ...]}`` for every gain a
#: controller (observer) of the campaign declares, ``key`` as ``controller.gains.NAME``
GainTable = dict[str, list[tuple[str, Gain]]]
#: ``run.batch_size``: seeds per vectorised call, by default and at most
DEFAULT_BATCH = 50
MAX_BATCH = 1000


def safe_relative(value: Any, source: str, key: str) -> PurePosixPath:
    """Check an output path from a campaign file: relative, no ``..``, not empty.

    Raises :class:`ConfigError` naming ``key`` otherwise (output paths cannot escape the output
    folder)."""
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(source, key, f"got {value!r}", "a non-empty relative path")
    p = PurePosixPath(value.replace("\\", "/"))
    w = PureWindowsPath(value)
    if p.is_absolute() or w.is_absolute() or w.drive or value.startswith("~"):
        raise ConfigError(
            source, key, f"{value!r} is absolute", "a path relative to the output folder"
        )
    if any(part == ".." for part in p.parts):
        raise ConfigError(
            source, key, f"{value!r} leaves the output folder", "a relative path without '..'"
        )
    if not p.parts or all(part == "." for part in p.parts):
        raise ConfigError(source, key, f"got {value!r}", "a sub-folder name")
    return p


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``base`` with ``over`` merged in: tables merge recursively, anything else
    (numbers, strings, arrays) replaces."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_seed_spec(value: Any, source: str, key: str = "seeds") -> list[int]:
    """Seeds from a list of integers or a string such as ``"0-99"`` or ``"0,3,5-7"``."""
    if isinstance(value, str):
        try:
            return parse_seeds(value)
        except ConfigError:
            raise ConfigError(
                source, key, f"got {value!r}", 'a list of integers >= 0 or a range such as "0-99"'
            ) from None
    if isinstance(value, list) and value:
        if all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value):
            if len(set(value)) != len(value):
                raise ConfigError(source, key, "duplicated seeds", "distinct seeds")
            return [int(s) for s in value]
    raise ConfigError(
        source, key, f"got {value!r}", 'a list of integers >= 0 or a range such as "0-99"'
    )


def paper_campaign_path() -> Path:
    """``scenarios/campaigns/paper.toml``: the paper's scenarios x the compared controllers."""
    return Path(scenarios.__file__).resolve().parent / "campaigns" / "paper.toml"


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file; raises :class:`ConfigError` naming the file and key.

    Loading executes nothing: the campaign and its scenario files are parsed with
    :mod:`tomllib` and validated (every scenario and every sweep target is checked)."""
    doc, source = read_toml(path)
    return parse_campaign(doc, source, Path(path).resolve().parent)


def read_scenario_doc(
    path: Any, base_dir: Path, source: str, key: str
) -> tuple[dict[str, Any], str, int | None]:
    """A scenario entry's document, its file and its paper number (``paper:N`` or the shipped
    file), for the campaign and the tune readers. Input paths are read-only: ``paper:N``, or a
    file relative to the reading file's folder (``..`` allowed) or absolute; symlinks are
    followed; ``~`` and ``$VARS`` are not expanded; it must be a regular TOML file
    (docs/campaigns.md). Errors name ``source`` and ``key``."""
    if not isinstance(path, str) or not path:
        raise ConfigError(source, key, f"got {path!r}", "a scenario path or paper:N")
    if path.startswith("paper:"):
        n_txt = path[len("paper:") :]
        if not n_txt.isdigit() or int(n_txt) not in PAPER_SCENARIOS:
            raise ConfigError(source, key, f"got {path!r}", "paper:1, paper:2 or paper:3")
        n = int(n_txt)
        file = paper_scenario_path(n)
    else:
        file = Path(path)
        if not file.is_absolute():
            file = base_dir / file
        file = file.resolve()
        n = None
        for k in PAPER_SCENARIOS:
            if file == paper_scenario_path(k):
                n = k
    try:
        text = read_data_file(file)  # a regular file of bounded size: no FIFO, no /dev/zero
    except ConfigError as e:
        raise ConfigError(
            source, key, f"cannot read scenario {str(file)!r}: {e.problem}", "a scenario file"
        ) from None
    try:
        sdoc = tomllib.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(source, key, f"{file}: not a valid TOML file ({e})", "TOML") from None
    return sdoc, str(file), n


def _parse_scenarios(doc: dict, source: str, base_dir: Path) -> list[ScenarioEntry]:
    raw = doc.get("scenarios")
    if not isinstance(raw, list) or not raw:
        raise ConfigError(
            source,
            "scenarios",
            "missing or empty" if raw is None else f"got {raw!r}",
            'an array of scenario paths ("paper:1", "mine.toml") or [[scenarios]] tables',
        )
    over = doc.get("scenario_overrides", {})
    if not isinstance(over, dict):
        raise ConfigError(source, "scenario_overrides", f"got {over!r}", "a table")
    out: list[ScenarioEntry] = []
    seen: set[str] = set()
    for i, e in enumerate(raw):
        key = f"scenarios[{i}]"
        if isinstance(e, str):
            e = {"path": e}
        if not isinstance(e, dict):
            raise ConfigError(source, key, f"got {e!r}", "a path string or a table")
        check_keys(e, SCENARIO_ENTRY_KEYS, source, f"{key}.")
        path = e.get("path")
        sdoc, file, paper_n = read_scenario_doc(path, base_dir, source, f"{key}.path")
        sets = e.get("set", {})
        if not isinstance(sets, dict):
            raise ConfigError(source, f"{key}.set", f"got {sets!r}", "a table of scenario keys")
        merged = deep_merge(deep_merge(sdoc, over), sets)
        if "faults" in e:
            if not isinstance(e["faults"], list):
                raise ConfigError(source, f"{key}.faults", "not an array", "an array of tables")
            merged["faults"] = copy.deepcopy(e["faults"])
        changed = set(over) | set(sets) | ({"faults"} if "faults" in e else set())
        if changed - {"duration_s", "name", "description"}:
            paper_n = None  # no longer the paper's scenario
        sid = e.get("id")
        if sid is None:
            sid = f"s{paper_n}" if path.startswith("paper:") else Path(file).stem
        if not isinstance(sid, str) or not sid or any(c in sid for c in "[]|,=\n"):
            raise ConfigError(
                source, f"{key}.id", f"got {sid!r}", "a non-empty id without [ ] | , ="
            )
        if sid in seen:
            raise ConfigError(source, f"{key}.id", f"duplicate id {sid!r}", "distinct ids")
        seen.add(sid)
        try:
            sc = parse_scenario(merged, file)
        except ConfigError as err:
            raise ConfigError(source, key, f"invalid scenario: {err}", "a valid scenario") from None
        out.append(ScenarioEntry(sid, path, file, merged, paper_n, sc.duration_s))
    return out


def _check_targets(p: SweepParam, entry: ScenarioEntry, source: str) -> None:
    if p.kind not in FAULT_KINDS:
        return
    for i in selected_faults(p, entry, source):
        f = entry.doc["faults"][i]
        kind = f.get("type")
        if p.kind == "fault_scale" and kind not in MAGNITUDE_FIELDS:
            raise ConfigError(
                source,
                f"{p.key}.fault",
                f"faults[{i}] of scenario {entry.id!r} is a {kind!r} fault, which has no magnitude",
                "a fault of type " + ", ".join(MAGNITUDE_FIELDS),
            )
        if p.kind == "fault_field":
            allowed = (SEGMENT_KEYS | set(KIND_PARAMS.get(kind, {}))) - {"note", "type"}
            if p.fieldname not in allowed:
                raise ConfigError(
                    source,
                    f"{p.key}.field",
                    f"{p.fieldname!r} is not a field of faults[{i}] ({kind}) of {entry.id!r}",
                    "one of " + ", ".join(sorted(allowed)),
                )


def _gain_of(
    d: dict, gains: GainTable, source: str, key: str
) -> tuple[str, list[tuple[str, Gain]]]:
    """A gain sweep's ``key`` and the (plug-in, Gain) pairs of the campaign that declare it;
    ConfigError naming ``<key>.key`` when it is malformed or nothing declares it."""
    target = d.get("key")
    section, name = gain_target(target) if isinstance(target, str) else ("", "")
    if section not in GAIN_SECTIONS or not name:
        raise ConfigError(
            source, f"{key}.key", f"got {target!r}", "controller.gains.NAME or observer.gains.NAME"
        )
    declared = gains.get(target, [])
    if not declared:
        known = sorted(k for k in gains if k.startswith(section + "."))
        raise ConfigError(
            source,
            f"{key}.key",
            f"no {section} of the campaign declares a gain {name!r}",
            ("one of " + ", ".join(known))
            if known
            else f"a gain that a {section} of the campaign declares (`quadftc plugins NAME`)",
        )
    return target, declared


def _check_gain_values(
    declared: list[tuple[str, Gain]],
    values: tuple[Any, ...] | None,
    rng: Any,
    source: str,
    key: str,
) -> None:
    """Every swept value inside the declared range of each plug-in that declares the gain
    (:meth:`Gain.contains`; a choices gain takes its names, a range only a continuous gain);
    ConfigError naming the value (``values[j]``, or ``range`` for the ends and points of a
    range: ``rng``, the file's ``[low, high]``)."""
    for plugin, g in declared:
        if rng is not None and (g.choices or g.integer):
            raise ConfigError(
                source, f"{key}.range", f"{plugin}'s gain {g.name} is not continuous",
                "values = [...]",
            )  # fmt: skip
        points = [v for v in rng if is_number(v)] if rng is not None else values or ()
        for j, v in enumerate(points):
            ok = v in g.choices if g.choices else is_number(v) and g.contains(float(v))
            if not ok:
                raise ConfigError(
                    source, f"{key}.range" if rng is not None else f"{key}.values[{j}]",
                    f"got {v!r}: outside {plugin}'s gain {g.name}", g.expected(),
                )  # fmt: skip


def _parse_param(d: Any, source: str, key: str, mode: str, gains: GainTable) -> SweepParam:
    if not isinstance(d, dict):
        raise ConfigError(source, key, f"got {d!r}", "a table")
    check_keys(d, PARAM_KEYS, source, f"{key}.")
    kind = d.get("kind")
    if kind not in SWEEP_KINDS:
        raise ConfigError(
            source, f"{key}.kind", f"got {kind!r}", "one of " + ", ".join(SWEEP_KINDS)
        )
    if kind != "gain" and "key" in d:
        raise ConfigError(source, f"{key}.key", f"not used by a {kind} sweep", "no such key")
    fault = channel = ftype = fieldname = gain = None
    declared: list[tuple[str, Gain]] = []
    if kind == "gain":
        gain, declared = _gain_of(d, gains, source, key)
    if kind in FAULT_KINDS:
        if "fault" in d:
            fv = d["fault"]
            fl = fv if isinstance(fv, list) else [fv]
            if not fl or not all(
                isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in fl
            ):
                raise ConfigError(
                    source,
                    f"{key}.fault",
                    f"got {fv!r}",
                    "an index into faults[] or a list of them",
                )
            fault = tuple(fl)
        channel, ftype = d.get("channel"), d.get("type")
        for k, v in (("channel", channel), ("type", ftype)):
            if v is not None and not isinstance(v, str):
                raise ConfigError(source, f"{key}.{k}", f"got {v!r}", "a string")
        if fault is None and channel is None and ftype is None:
            raise ConfigError(
                source, f"{key}.fault", "missing", "fault = INDEX or a channel/type selector"
            )
        if kind == "fault_field":
            fieldname = d.get("field")
            if not isinstance(fieldname, str):
                raise ConfigError(
                    source, f"{key}.field", f"got {fieldname!r}", "a fault field name"
                )
    else:
        for k in ("fault", "channel", "type", "field", "keep_length"):
            if k in d:
                raise ConfigError(
                    source, f"{key}.{k}", f"not used by a {kind} sweep", "no such key"
                )
    keep = d.get("keep_length", True)
    if not isinstance(keep, bool):
        raise ConfigError(source, f"{key}.keep_length", f"got {keep!r}", "true or false")
    log = d.get("log", False)
    if not isinstance(log, bool):
        raise ConfigError(source, f"{key}.log", f"got {log!r}", "true or false")
    numeric = kind != "observer_preset" and not (
        kind == "fault_field" and fieldname in ("units", "channel", "time_origin")
    )
    if kind == "gain":
        numeric = not any(g.choices for _, g in declared)
    values: tuple[Any, ...] | None = None
    rng: tuple[float, float] | None = None
    if "values" in d:
        vs = d["values"]
        if not isinstance(vs, list) or not vs:
            raise ConfigError(source, f"{key}.values", f"got {vs!r}", "a non-empty array")
        for j, v in enumerate(vs):
            if numeric and not is_number(v):
                raise ConfigError(source, f"{key}.values[{j}]", f"got {v!r}", "a finite number")
            if not numeric and not isinstance(v, str):
                raise ConfigError(source, f"{key}.values[{j}]", f"got {v!r}", "a string")
            if kind == "observer_preset" and v not in PRESETS:
                raise ConfigError(
                    source, f"{key}.values[{j}]", f"got {v!r}", "one of " + ", ".join(PRESETS)
                )
        values = tuple(float(v) if numeric else v for v in vs)
        if len({fmt_value(v) for v in values}) != len(values):
            raise ConfigError(source, f"{key}.values", "duplicated values", "distinct values")
    if kind == "gain":  # before the generic checks: they would not name the gain
        vs, r = d.get("values"), d.get("range")
        lists = (vs if isinstance(vs, list) else None, r if isinstance(r, list) else None)
        _check_gain_values(declared, *lists, source, key)
    if "range" in d:
        r = d["range"]
        if values is not None:
            raise ConfigError(source, f"{key}.range", "both values and range", "one of them")
        if not numeric or not (
            isinstance(r, list) and len(r) == 2 and all(is_number(v) for v in r) and r[0] < r[1]
        ):
            raise ConfigError(source, f"{key}.range", f"got {r!r}", "[low, high] with low < high")
        if log and r[0] <= 0:
            raise ConfigError(source, f"{key}.range", f"got {r!r}", "low > 0 with log = true")
        rng = (float(r[0]), float(r[1]))
        if mode == "grid":
            steps = d.get("steps")
            if not isinstance(steps, int) or isinstance(steps, bool) or steps < 2:
                raise ConfigError(
                    source, f"{key}.steps", f"got {steps!r}", "an integer >= 2 for a grid range"
                )
            pts = np.geomspace(rng[0], rng[1], steps) if log else np.linspace(rng[0], rng[1], steps)
            values, rng = tuple(float(v) for v in pts), None
    elif "steps" in d:
        raise ConfigError(source, f"{key}.steps", "without range", "range = [low, high]")
    if values is None and rng is None:
        raise ConfigError(source, f"{key}.values", "missing", "values = [...] or range = [lo, hi]")
    name = d.get("name")
    if name is None:
        name = {"fault_scale": "scale", "fault_onset": "onset", "wind_speed": "wind"}.get(kind)
        name = name or {"uncertainty": "uncertainty", "observer_preset": "observer"}.get(kind)
        name = name or fieldname or (gain and gain_target(gain)[1])
    if not isinstance(name, str) or not name or any(c in name for c in "[]|,=\n"):
        raise ConfigError(source, f"{key}.name", f"got {name!r}", "a name without [ ] | , =")
    return SweepParam(
        name=name,
        kind=kind,
        key=key,
        fault=fault,
        channel=channel,
        ftype=ftype,
        fieldname=fieldname,
        gain=gain,
        values=values,
        range=rng,
        log=log,
        keep_length=keep,
    )


def _parse_sweeps(
    doc: dict, source: str, entries: list[ScenarioEntry], gains: GainTable
) -> list[Sweep]:
    raw = doc.get("sweeps", [])
    if isinstance(raw, dict):
        raw = [raw]
    if not isinstance(raw, list):
        raise ConfigError(source, "sweeps", f"got {raw!r}", "an array of [[sweeps]] tables")
    ids = [e.id for e in entries]
    out: list[Sweep] = []
    for i, s in enumerate(raw):
        key = f"sweeps[{i}]"
        if not isinstance(s, dict):
            raise ConfigError(source, key, f"got {s!r}", "a table")
        check_keys(s, SWEEP_KEYS, source, f"{key}.")
        mode = s.get("mode", "grid")
        if mode not in ("grid", "random"):
            raise ConfigError(source, f"{key}.mode", f"got {mode!r}", "grid or random")
        samples = s.get("samples", 0)
        seed = s.get("seed", 0)
        if mode == "random":
            if not isinstance(samples, int) or isinstance(samples, bool) or samples < 1:
                raise ConfigError(source, f"{key}.samples", f"got {samples!r}", "an integer >= 1")
            if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
                raise ConfigError(source, f"{key}.seed", f"got {seed!r}", "an integer >= 0")
        elif "samples" in s:
            raise ConfigError(source, f"{key}.samples", "only for mode = random", "no samples")
        scen = s.get("scenarios")
        if scen is not None:
            if not isinstance(scen, list) or not scen:
                raise ConfigError(source, f"{key}.scenarios", f"got {scen!r}", "scenario ids")
            for j, sid in enumerate(scen):
                if sid not in ids:
                    raise ConfigError(
                        source, f"{key}.scenarios[{j}]", f"got {sid!r}", "one of " + ", ".join(ids)
                    )
            scen = tuple(scen)
        params_raw = s.get("params")
        if not isinstance(params_raw, list) or not params_raw:
            raise ConfigError(source, f"{key}.params", "missing or empty", "[[sweeps.params]]")
        params = tuple(
            _parse_param(p, source, f"{key}.params[{j}]", mode, gains)
            for j, p in enumerate(params_raw)
        )
        names = [p.name for p in params]
        if len(set(names)) != len(names):
            raise ConfigError(source, f"{key}.params", f"duplicate names {names}", "distinct names")
        name = s.get("name", f"sweep{i}")
        if not isinstance(name, str):
            raise ConfigError(source, f"{key}.name", f"got {name!r}", "a string")
        sw = Sweep(name, mode, params, int(samples), int(seed), scen)
        for e in entries:
            if scen is None or e.id in scen:
                for p in params:
                    _check_targets(p, e, source)
        out.append(sw)
    return out


def parse_campaign(doc: dict[str, Any], source: str, base_dir: Path | None = None) -> Campaign:
    """Validate a parsed campaign document; scenario paths are relative to ``base_dir``."""
    base_dir = Path(base_dir) if base_dir is not None else Path(source).resolve().parent
    check_keys(doc, TOP_KEYS, source, "")
    name, desc = name_and_description(doc, source)
    entries = _parse_scenarios(doc, source, base_dir)
    ctrls, tuned = parse_entries(doc.get("controllers"), source, base_dir)
    ctrl_plugins = [find_controller(tuned[c].controller if c in tuned else c) for c in ctrls]
    obs = doc.get("observers", [])
    if not isinstance(obs, list) or ("observers" in doc and not obs):
        raise ConfigError(source, "observers", f"got {obs!r}", "an array of observer names")
    obs_plugins = [resolve_observer(o, source, f"observers[{i}]") for i, o in enumerate(obs)]
    if len(set(obs)) != len(obs):
        raise ConfigError(source, "observers", "duplicated observers", "distinct names")
    if not obs:  # every run flies its scenario's own observer
        obs_plugins = [
            resolve_observer(e.doc.get("observer", {}).get("type", "nuio"), e.source, "observer")
            for e in entries
        ]
    gains: GainTable = {}
    for section, plugins in (("controller", ctrl_plugins), ("observer", obs_plugins)):
        for pl in {id(p): p for p in plugins}.values():
            for g in pl.gains:
                gains.setdefault(f"{section}.gains.{g.name}", []).append((pl.name, g))
    if "seeds" not in doc:
        raise ConfigError(source, "seeds", "missing", 'a list of integers or a range "0-99"')
    seeds = parse_seed_spec(doc["seeds"], source)
    sweeps = _parse_sweeps(doc, source, entries, gains)

    met = doc.get("metrics", {})
    if not isinstance(met, dict):
        raise ConfigError(source, "metrics", f"got {met!r}", "a table")
    check_keys(met, {"collect", "fail_above"}, source, "metrics.")
    collect = met.get("collect", list(METRICS))
    if not isinstance(collect, list) or not all(m in METRICS for m in collect):
        raise ConfigError(
            source, "metrics.collect", f"got {collect!r}", "an array of " + ", ".join(METRICS)
        )
    collect = list(dict.fromkeys(["diverged", *collect]))
    fa_raw = met.get("fail_above", {})
    if not isinstance(fa_raw, dict):
        raise ConfigError(source, "metrics.fail_above", f"got {fa_raw!r}", "a table")
    fail_above: dict[str, dict[str, float]] = {}
    for group, tab in fa_raw.items():
        k = f"metrics.fail_above.{group}"
        if group not in ("rmse", "fe_rmse", "fe_rmse_lumped"):
            raise ConfigError(source, k, "unknown metric", "rmse, fe_rmse or fe_rmse_lumped")
        if group not in collect:
            raise ConfigError(source, k, f"{group} is not collected", "it in metrics.collect")
        if not isinstance(tab, dict):
            raise ConfigError(source, k, f"got {tab!r}", "a table of name = threshold")
        names = RMSE_NAMES if group == "rmse" else FE_CHANNELS
        fail_above[group] = {}
        for q, v in tab.items():
            if q not in names:
                raise ConfigError(
                    source, f"{k}.{q}", "unknown quantity", "one of " + ", ".join(names)
                )
            if not is_number(v) or v <= 0:
                raise ConfigError(source, f"{k}.{q}", f"got {v!r}", "a threshold > 0")
            fail_above[group][q] = float(v)

    outp = doc.get("output", {})
    if not isinstance(outp, dict):
        raise ConfigError(source, "output", f"got {outp!r}", "a table")
    check_keys(outp, {"dir", "report"}, source, "output.")
    out_dir = str(safe_relative(outp.get("dir", name), source, "output.dir"))
    report_dir = str(safe_relative(outp.get("report", "report"), source, "output.report"))

    run = doc.get("run", {})
    if not isinstance(run, dict):
        raise ConfigError(source, "run", f"got {run!r}", "a table")
    check_keys(run, {"batch_size"}, source, "run.")
    batch = run.get("batch_size", DEFAULT_BATCH)
    if not isinstance(batch, int) or isinstance(batch, bool) or not 1 <= batch <= MAX_BATCH:
        raise ConfigError(
            source, "run.batch_size", f"got {batch!r}", f"an integer in 1..{MAX_BATCH}"
        )
    c = Campaign(
        name=name,
        description=desc,
        source=source,
        scenarios=entries,
        controllers=list(ctrls),
        tuned=tuned,
        observers=list(obs),
        seeds=seeds,
        sweeps=sweeps,
        metrics=collect,
        fail_above=fail_above,
        output_dir=out_dir,
        report_dir=report_dir,
        batch_size=int(batch),
        doc=doc,
    )
    expand_variants(c)  # catches colliding ids now
    return c
