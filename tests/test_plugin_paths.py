"""The two ways a plug-in is flown give the same numbers, and what the registry, the command line
and the vehicle make of a plug-in's declaration (docs/plugins.md)."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math

import numpy as np
import pytest
from numba import njit
from numba.core.errors import TypingError

from firmware_sim.config.errors import ConfigError
from firmware_sim.config.gains import parse_gains
from firmware_sim.config.scenario import load_scenario, paper_scenario_path, parse_scenario
from firmware_sim.fcs.absmc import ABSMC
from firmware_sim.fcs.pid import PID, pid_controller_step
from firmware_sim.fcs.plugin import ControllerPlugin, ObserverPlugin
from firmware_sim.registry import NUIO, controller
from firmware_sim.sim.kernel import FAIL_DIVERGED
from firmware_sim.sim.plugin_calls import call_controller, kernel_step
from firmware_sim.sim.simulation import Simulation
from firmware_sim.vehicle.config import VehicleConfig
from firmware_sim.vehicle.core import SimVehicle
from ground_station.cli import main

#: the PID with its compiled maths called from a plain-Python step: the staged path
PID_FROM_PYTHON = dataclasses.replace(
    PID, name="pid-from-python", step=pid_controller_step.py_func, jit=False
)
NUIO_FROM_PYTHON = dataclasses.replace(
    NUIO, name="nuio-from-python", step=NUIO.step.py_func, jit=False
)


@njit
def _control_once(step, y, est, ref, P_nom, params, state, U, out):
    call_controller(step, 7, 1e-3, y, est, ref, P_nom, 1200.0, params, state, U, out)


def test_a_step_called_by_its_address_writes_what_the_step_itself_writes():
    """The kernel calls a compiled step through its cfunc's address (sim/plugin_calls.py): the
    PID's outputs and state equal those of its numba function called directly, and of that
    function bound into compiled code (as benchmarks/step.py binds it). Arguments that do not have
    the signature's types are refused when the caller compiles, naming the argument."""
    sim = Simulation(_scenario(2, 0.1), controller="pid")
    rng = np.random.default_rng(3)
    y = rng.normal(0.0, 0.3, 12)
    est = rng.normal(0.0, 0.1, 32)
    ref = rng.normal(0.0, 1.0, 18)
    results = []
    for how in ("address", "function", "bound"):
        state, U, out = sim.ctrl_s[0].copy(), np.zeros(4), np.zeros(24)
        args = (y, est, ref, sim.Pn[0], sim.ctrl_p[0], state, U, out)
        if how == "address":
            _control_once(kernel_step(PID), *args)
        elif how == "function":
            pid_controller_step(7, 1e-3, *args[:4], 1200.0, *args[4:])
        else:
            _control_once(pid_controller_step, *args)
        results.append(np.concatenate([state, U, out]))
    assert np.isfinite(results[0][-28:-24]).all()
    assert results[0].tobytes() == results[1].tobytes() == results[2].tobytes()
    with pytest.raises(TypingError, match=r"plug-in step argument 2: got array\(float32"):
        _control_once(kernel_step(PID), y.astype(np.float32), *args[1:])


def _scenario(n: int, duration: float):
    return dataclasses.replace(load_scenario(paper_scenario_path(n)), duration_s=duration)


def _cli(*argv: str) -> tuple[int, str]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(list(argv))
    return code, buf.getvalue()


@pytest.mark.parametrize("n", [2, 3])
def test_staged_plain_python_path_equals_the_compiled_tick(n):
    """A plug-in flown one tick at a time through the stages (jit=False) gives the compiled
    chunk kernel's numbers bit for bit: same arithmetic, same random streams, same chunks."""
    sc = _scenario(n, 1.5)
    seeds = [0, 1]
    ref = Simulation(sc, seeds=seeds, controller="pid").run()
    name = f"{__name__}:PID_FROM_PYTHON"
    got = Simulation(sc, seeds=seeds, controller=name).run()
    assert np.array_equal(ref.log, got.log, equal_nan=True)
    assert np.array_equal(ref.metrics, got.metrics)
    obs = Simulation(sc, seeds=seeds, controller="pid", observer=f"{__name__}:NUIO_FROM_PYTHON")
    assert np.array_equal(ref.log, obs.run().log, equal_nan=True)


def test_the_registry_finds_module_attribute_and_reports_why_not():
    assert controller(f"{__name__}:PID_FROM_PYTHON") is PID_FROM_PYTHON
    sc_doc = {"duration_s": 1.0, "controller": {"type": "no_such_module:X"}}
    with pytest.raises(ConfigError, match=r"controller.type: cannot import no_such_module"):
        parse_scenario(sc_doc, "s.toml")
    sc_doc["controller"]["type"] = f"{__name__}:nothing_here"
    with pytest.raises(ConfigError, match=r"has no attribute nothing_here"):
        parse_scenario(sc_doc, "s.toml")
    sc_doc["controller"]["type"] = f"{__name__}:NUIO_FROM_PYTHON"
    with pytest.raises(ConfigError, match=r"is a ObserverPlugin, not a ControllerPlugin"):
        parse_scenario(sc_doc, "s.toml")


def test_one_gains_parser_for_every_plugin():
    v = parse_gains(ABSMC, {"phi": {"k": 3}, "velocity_source": "observer"}, "s.toml")
    assert v["phi.k"] == 3.0 and v["velocity_source"] == 1.0 and v["theta.k"] == 2.0
    with pytest.raises(ConfigError, match=r'velocity_source: got 1; expected "corrected" or'):
        parse_gains(ABSMC, {"velocity_source": 1}, "s.toml")
    with pytest.raises(ConfigError, match=r"phi: got 2; expected a table of gains"):
        parse_gains(ABSMC, {"phi": 2}, "s.toml")
    with pytest.raises(ConfigError, match=r"phi.delta: got 0; expected a number in \[0.0001"):
        parse_gains(ABSMC, {"phi": {"delta": 0}}, "s.toml")
    # the same numbers as before the plug-ins: the packed vectors of the defaults
    assert np.array_equal(
        ABSMC.params(ABSMC.default_values())[:48].reshape(6, 8)[0],
        [2.0, 15.0, 15.0, 0.0, 0.5, 0.01, 20.0, 0.05],
    )
    assert isinstance(PID, ControllerPlugin) and isinstance(NUIO, ObserverPlugin)


def test_quadftc_plugins_lists_and_shows():
    code, out = _cli("plugins", "--json")
    listing = json.loads(out)
    names = [r["name"] for r in listing["controllers"]]
    assert code == 0 and names[:5] == ["absmc", "absmc-paper", "absmc-nofe", "pid", "trim"]
    assert [r["name"] for r in listing["observers"]][:3] == ["nuio", "oracle", "none"]
    code, out = _cli("plugins", "pid")
    assert code == 0 and "MC_ROLLRATE_P" in out and "a number >= 0 [1/(rad/s)]" in out
    code, out = _cli("plugins", "pid", "--json")
    gains = {g["name"]: g for g in json.loads(out)["gains"]}
    assert gains["MC_AIRMODE"]["param"] == "MC_AIRMODE" and gains["MPC_XY_P"]["max"] is None
    assert _cli("plugins", "nope")[0] == 2


def test_run_with_another_observer_names_it(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('duration_s = 0.5\n[reference]\ntype = "hover"\n')
    code, out = _cli("run", str(p), "--observer", "oracle", "--json")
    d = json.loads(out)
    assert code == 0 and d["observer"] == "oracle" and d["stopped_because"] is None
    assert _cli("run", str(p), "--observer", "nope")[0] == 2


def test_a_divergence_is_named():
    res = Simulation(_scenario(3, 25.0), controller="pid", log_every=0).run()
    assert res.diverged_at_s[0] is not None and res.stopped_because == ["diverging state"]
    sim = Simulation(_scenario(3, 0.1), controller="trim")
    sim.run()
    assert sim.fail[0] in (0, FAIL_DIVERGED)


def test_every_gain_of_the_flown_controller_is_a_vehicle_parameter():
    doc = {"duration_s": 1.0, "controller": {"type": "pid", "gains": {"MPC_XY_P": 1.5}}}
    cfg = VehicleConfig(scenario=parse_scenario(doc, "s.toml"), gcs_udp=None, api_udp=None,
                        bind_gcs=None, bind_api=None)  # fmt: skip
    veh = SimVehicle(cfg)
    for g in PID.gains:
        assert g.name in veh.params, g.name
    spec = veh.params.spec("MC_AIRMODE")
    assert spec.kind == "int" and (spec.min, spec.max) == (0, 2)
    assert veh.params["MPC_XY_P"] == 1.5 and "QFTC_PHI_K" not in veh.params
    assert "MPC_TKO_SPEED" in veh.params  # the takeoff speed, PX4's name
    # the declared range with its open bounds, and the plug-in's own rules between gains
    assert veh.params.set("MC_YAWRATE_MAX", 0.0) == (
        False, "MC_YAWRATE_MAX: 0 is not a number > 0 [deg/s]"
    )  # fmt: skip
    ok, why = veh.params.set("MPC_THR_MIN", 1.0)
    assert not ok and "MPC_THR_MIN < MPC_THR_MAX" in why
    before = veh.sim.ctrl_p[0].copy()
    assert veh.params.set("MPC_XY_P", 0.5) == (True, "")
    veh.tuning.apply_pending()
    changed = np.flatnonzero(before != veh.sim.ctrl_p[0])
    # MPC_XY_P is the x and the y position gain (PX4 has one for both): two slots of the packed vector
    assert list(changed) == [0, 1] and (veh.sim.ctrl_p[0, changed] == 0.5).all()
    assert math.isclose(veh.tuning.controller_values["MPC_XY_P"], 0.5)


def test_internals_carry_units_and_a_wrong_count_is_refused():
    assert ABSMC.internals[3:5] == ("s1_phi", "s2_phi") and ABSMC.internal_units[3:5] == (
        "rad",
        "rad/s",
    )
    assert PID.internal_units == ("rad", "rad", "rad")  # the default: desired angles in rad
    with pytest.raises(ValueError, match=r"plug-in pid: internal_units: got \('rad',\); expected"):
        dataclasses.replace(PID, internal_units=("rad",))
