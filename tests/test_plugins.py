"""A plug-in that is broken gets a clear error naming it and what is wrong: before the run where
that can be known (the registry, the scenario check, ``Simulation(...)``, ``quadftc run`` exit 2),
and at run time the vehicle that flies it stops with the reason, in batch and on the real-time
vehicle (docs/plugins.md, "When a plug-in misbehaves")."""

from __future__ import annotations

import contextlib
import functools
import io
import json
import math
import re

import numpy as np
import pytest
from benchmark_scripts import load_benchmark
from numba import njit

from firmware_sim.config.errors import ConfigError
from firmware_sim.config.scenario import parse_scenario
from firmware_sim.fcs.pid import PID, PID_GAINS, pid_controller_step
from firmware_sim.fcs.plugin import ControllerPlugin, Gain, ObserverPlugin, PluginError
from firmware_sim.fcs.stand_in_observers import none_step
from firmware_sim.fcs.trim import trim_step
from firmware_sim.registry import controller
from firmware_sim.sim.kernel import FAIL_COMMAND, FAIL_ESTIMATE
from firmware_sim.sim.simulation import Simulation
from firmware_sim.vehicle.config import VehicleConfig
from firmware_sim.vehicle.core import SimVehicle
from ground_station.cli import main
from ground_station.lab.campaign.results import read_results
from ground_station.lab.campaign.runner import run_campaign

fuzz_target = load_benchmark("fuzzing.target")
CLASSES = load_benchmark("fuzzing.inputs").CLASSES

HERE = __name__  # module:attribute names of the plug-ins below start with it
ANGLES = ("phi_d", "theta_d", "psi_d")
HOVER = {"duration_s": 0.3, "reference": {"type": "hover", "position": [0.0, 0.0, 1.0]}}


def _trim_py(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out):
    trim_step.py_func(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out)


def _nan_after_100_py(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out):
    _trim_py(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out)
    if k >= 100:
        U[1] = math.nan


def _raises_after_100_py(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out):
    _trim_py(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out)
    if k >= 100:
        raise ZeroDivisionError("the gain matrix is singular")


@njit(cache=True)
def _inf_after_100(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out):
    trim_step(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out)
    if k >= 100:
        U[2] = np.inf


@njit(cache=True)
def _raises_after_100(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out):
    if k >= 100:
        raise ValueError("a numba step that raises")  # numba prints it; U stays NaN
    trim_step(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out)


@njit(cache=True)
def _four_arguments(k, dt, y, est):
    est[0] = 1.0


@njit(cache=True)
def _writes_a_string(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out):
    U[0] = "a string"


def _observer_raises_py(k, dt, y, u_prev, om_prev, P_nom, params, state, est, x, fa, fs):
    none_step.py_func(k, dt, y, u_prev, om_prev, P_nom, params, state, est, x, fa, fs)
    if k >= 50:
        raise KeyError("covariance")


@njit(cache=True)
def _observer_nan(k, dt, y, u_prev, om_prev, P_nom, params, state, est, x, fa, fs):
    none_step(k, dt, y, u_prev, om_prev, P_nom, params, state, est, x, fa, fs)
    if k >= 50:
        est[14] = np.nan


def _controller(name, step, jit=True, **kw):
    kw.setdefault("gains", ())
    kw.setdefault("internals", ANGLES)
    return ControllerPlugin(name=name, summary="a test plug-in", state_size=0, step=step, jit=jit,
                            **kw)  # fmt: skip


def _observer(name, step, jit=True):
    return ObserverPlugin(name=name, summary="a test observer", gains=(), state_size=0, step=step,
                          jit=jit)  # fmt: skip


NAN_PY = _controller("nan-py", _nan_after_100_py, jit=False)
RAISES_PY = _controller("raises-py", _raises_after_100_py, jit=False)
INF_NUMBA = _controller("inf-numba", _inf_after_100)
RAISES_NUMBA = _controller("raises-numba", _raises_after_100)
FOUR_ARGUMENTS = _controller("four-arguments", _four_arguments)
WRITES_A_STRING = _controller("writes-a-string", _writes_a_string)
OBSERVER_RAISES_PY = _observer("observer-raises-py", _observer_raises_py, jit=False)
OBSERVER_NAN = _observer("observer-nan", _observer_nan)
#: a PID whose pack fails for one value of its extra gain (a design without a solution)
PACK_FAILS = _controller(
    "pack-fails", _trim_py, jit=False,
    gains=(Gain("k", 1.0, 0.0, 10.0, "1/s", "fails at 3", param="TST_K"),),
    pack=lambda v: np.linalg.inv(np.diag([v["k"] - 3.0, 1.0])).ravel(),
)  # fmt: skip


# factories: a declaration that is itself wrong raises when it is built
def no_step():
    return ControllerPlugin(name="no-step", summary="s", gains=(), state_size=0, internals=ANGLES)


def no_summary():
    return ControllerPlugin(name="no-summary", summary=None, gains=(), state_size=0,
                            internals=ANGLES, step=_trim_py, jit=False)  # fmt: skip


def negative_state():
    return ControllerPlugin(name="negative-state", summary="s", gains=(), state_size=-1,
                            internals=ANGLES, step=_trim_py, jit=False)  # fmt: skip


def default_out_of_range():
    return _controller("oor", _trim_py, jit=False, gains=(Gain("k", 5.0, 0.0, 1.0, "1/s"),))


def long_parameter_name():
    gains = (Gain("a_rather_long_gain_name", 1.0, 0.0, 2.0),)
    return _controller("long-param", _trim_py, jit=False, gains=gains)


def lowercase_parameter():
    return _controller("lower", _trim_py, jit=False, gains=(Gain("k", 1, 0, 2, param="my_k"),))


def no_desired_angles():
    return _controller("no-angles", _trim_py, jit=False, internals=("u1", "u2", "u3"))


def not_a_plugin():
    return 42


def factory_raises():
    raise RuntimeError("needs a licence file")


def _cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


def _scenario(controller_type: str, **extra) -> object:
    return parse_scenario({**HOVER, "controller": {"type": controller_type}, **extra}, "s.toml")


# ---- before the run: the registry and the scenario reader ------------------------------------
@pytest.mark.parametrize(
    ("attribute", "message"),
    [
        ("no_step", rf"{HERE}:no_step\(\) raised TypeError: .*missing 1 required .*'step'"),
        ("no_summary", r"plug-in no-summary: summary: expected a one-line string"),
        ("negative_state", r"plug-in negative-state: state_size: got -1; expected an int >= 0"),
        ("default_out_of_range", r"plug-in oor: gain k: default 5 is outside its own range "
                                 r"\(a number in \[0, 1\] \[1/s\]\)"),
        ("long_parameter_name", r"plug-in long-param: gain a_rather_long_gain_name: parameter "
                                r"name 'LONG_PAR_A_RATHER_LONG_GAIN_NAME' is not 1-16 of A-Z"),
        ("lowercase_parameter", r"plug-in lower: gain k: parameter name 'my_k' is not 1-16"),
        ("no_desired_angles", r"plug-in no-angles: internals: got \('u1', 'u2', 'u3'\) first; "
                              r"expected \('phi_d', 'theta_d', 'psi_d'\)"),
        ("not_a_plugin", rf"{HERE}:not_a_plugin is a int, not a ControllerPlugin"),
        ("factory_raises", rf"{HERE}:factory_raises\(\) raised RuntimeError: needs a licence file"),
        ("nothing_here", rf"{HERE} has no attribute nothing_here"),
    ],
)  # fmt: skip
def test_a_broken_declaration_is_named_when_the_scenario_is_read(attribute, message):
    name = f"{HERE}:{attribute}"
    with pytest.raises(PluginError, match=message):
        controller(name)
    with pytest.raises(ConfigError, match=rf"s.toml: controller.type: .*{message}") as read:
        _scenario(name)
    assert attribute in str(read.value)  # what the scenario wrote
    with pytest.raises(ConfigError, match=message):
        Simulation(parse_scenario(HOVER, "s.toml"), controller=name)


def test_a_module_that_cannot_be_imported_is_named():
    with pytest.raises(ConfigError, match=r"controller.type: cannot import no_such_module_x: No "
                                          r"module named 'no_such_module_x'"):  # fmt: skip
        _scenario("no_such_module_x:LQR")
    with pytest.raises(ConfigError, match=r"observer.type: cannot import no_such_module_x"):
        parse_scenario({**HOVER, "observer": {"type": "no_such_module_x:KF"}}, "s.toml")


def test_an_installed_plugin_whose_module_raises_is_named(tmp_path, monkeypatch):
    """A real installed distribution (its metadata on sys.path) declaring entry points whose
    modules fail: one raises on import, one lacks the attribute named."""
    dist = tmp_path / "broken_plugins-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugins\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(
        "[quadftc.controllers]\nbroken = broken_plugin_mod:CONTROLLER\n"
        "missing = broken_plugin_ok:NOT_THERE\n"
    )
    (tmp_path / "broken_plugin_mod.py").write_text('raise RuntimeError("no GPU found")\n')
    (tmp_path / "broken_plugin_ok.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(PluginError, match=r"plug-in broken: its entry point "
                       r"broken_plugin_mod:CONTROLLER fails: no GPU found"):  # fmt: skip
        controller("broken")
    with pytest.raises(ConfigError, match=r"controller.type: its entry point "
                       r"broken_plugin_ok:NOT_THERE fails"):  # fmt: skip
        _scenario("missing")
    code, out, _ = _cli("plugins", "--json")  # listing them does not import them
    assert code == 0 and {"broken", "missing"} <= {
        r["name"] for r in json.loads(out)["controllers"]
    }


def test_a_module_that_raises_on_import_is_named(tmp_path, monkeypatch):
    (tmp_path / "raising_plugin_mod.py").write_text('raise OSError("weights.bin not found")\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError, match=r"cannot import raising_plugin_mod: it raised OSError: "
                                          r"weights.bin not found"):  # fmt: skip
        _scenario("raising_plugin_mod:CONTROLLER")


@pytest.mark.parametrize(
    ("attribute", "message"),
    [
        ("FOUR_ARGUMENTS", r"plug-in four-arguments: step does not compile as a numba controller "
                           r"step \(Signature mismatch: 11 argument types given, but function "
                           r"takes 4 arguments\)"),
        ("WRITES_A_STRING", r"plug-in writes-a-string: step does not compile as a numba "
                            r"controller step \(No implementation of function .*setitem.* "
                            r"File .*test_plugins.py\", line \d+\)"),
    ],
)  # fmt: skip
def test_a_numba_step_that_does_not_compile_is_named_before_the_run(tmp_path, attribute, message):
    name = f"{HERE}:{attribute}"
    with pytest.raises(PluginError, match=message):
        Simulation(_scenario(name))
    path = tmp_path / "s.toml"
    path.write_text(f'duration_s = 0.2\n[controller]\ntype = "{name}"\n')
    code, out, err = _cli("scenario", "check", str(path))
    assert code == 2 and out == "" and re.search(message, err), err
    code, out, err = _cli("run", str(path))
    assert code == 2 and re.search(message, err), err


def test_a_pack_that_fails_is_named_before_the_run(tmp_path):
    name = f"{HERE}:PACK_FAILS"
    sc = _scenario(name, controller={"type": name, "gains": {"k": 3.0}})
    with pytest.raises(PluginError, match=r"plug-in pack-fails: pack raised LinAlgError: Singular"):
        Simulation(sc)
    path = tmp_path / "s.toml"
    path.write_text(f'duration_s = 0.2\n[controller]\ntype = "{name}"\ngains = {{k = 3.0}}\n')
    code, _, err = _cli("scenario", "check", str(path))
    assert code == 2 and "pack raised LinAlgError" in err


def test_a_broken_plugin_named_on_the_command_line_or_in_a_campaign_stops_before_any_run(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('duration_s = 0.2\n[reference]\ntype = "hover"\nposition = [0.0, 0.0, 1.0]\n')
    code, out, err = _cli("run", str(path), "--controller", f"{HERE}:default_out_of_range")
    assert code == 2 and out == ""
    assert re.search(r"controller: .*plug-in oor: gain k: default 5 is outside its own range", err)
    (tmp_path / "c.toml").write_text(
        f'name = "broken"\ncontrollers = ["trim", "{HERE}:no_step", "no_such_module_x:LQR"]\n'
        'seeds = "0"\nscenarios = ["s.toml"]\n[output]\ndir = "broken"\n'
    )
    code, _, err = _cli("campaign", str(tmp_path / "c.toml"), "--out", str(tmp_path / "out"))
    assert code == 2 and "controllers[1]" in err and f"{HERE}:no_step() raised TypeError" in err
    assert not (tmp_path / "out").exists()  # nothing flown, nothing written


# ---- at run time, in batch -------------------------------------------------------------------
@pytest.mark.parametrize(
    ("attribute", "why"),
    [
        ("NAN_PY", "non-finite control input"),
        ("RAISES_PY", "non-finite control input (raises-py raised ZeroDivisionError: the gain "
                      "matrix is singular at t = 0.1 s)"),
        ("INF_NUMBA", "non-finite control input"),
        ("RAISES_NUMBA", "non-finite control input"),  # the NaN pre-fill catches it
    ],
)  # fmt: skip
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # numba prints it
def test_a_step_that_writes_a_non_finite_command_or_raises_stops_its_vehicle(attribute, why):
    sim = Simulation(_scenario(f"{HERE}:{attribute}"), seeds=[0, 1])
    res = sim.run()
    assert res.diverged_at_s == [0.1, 0.1] and res.stopped_because == [why, why]
    assert list(sim.fail) == [FAIL_COMMAND, FAIL_COMMAND]
    assert res.ticks == 300  # the run went on to its end; the stopped vehicles stayed stopped


def test_an_observer_that_raises_or_writes_nan_stops_its_vehicle():
    sc = parse_scenario(HOVER, "s.toml")
    sim = Simulation(sc, controller="pid", observer=f"{HERE}:OBSERVER_RAISES_PY")
    res = sim.run()
    assert res.diverged_at_s == [0.05] and sim.fail[0] == FAIL_ESTIMATE
    assert res.stopped_because == [
        "non-finite estimate (observer-raises-py raised KeyError: 'covariance' at t = 0.05 s)"
    ]
    sim = Simulation(sc, controller="pid", observer=f"{HERE}:OBSERVER_NAN")
    assert sim.run().stopped_because == ["non-finite estimate"] and sim.fail[0] == FAIL_ESTIMATE


def test_quadftc_run_names_why_a_plugin_stopped_the_vehicle(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(f'duration_s = 0.3\n[controller]\ntype = "{HERE}:RAISES_PY"\n')
    code, out, _ = _cli("run", str(path), "--json")
    summary = json.loads(out)
    assert code == 1 and summary["diverged_at_s"] == 0.1
    assert "raises-py raised ZeroDivisionError" in summary["stopped_because"]


def test_a_campaign_records_a_failing_plugin_as_an_error_and_goes_on(tmp_path):
    """A controller that writes NaN, an observer that raises: each of their runs is an error
    record naming the plug-in and why; the run beside them flies, the campaign completes."""
    hover = 'duration_s = 0.3\n[reference]\ntype = "hover"\nposition = [0.0, 0.0, 1.0]\n'
    (tmp_path / "hover.toml").write_text(hover)
    (tmp_path / "raising.toml").write_text(
        f'{hover}[observer]\ntype = "{HERE}:OBSERVER_RAISES_PY"\n'
    )
    (tmp_path / "c.toml").write_text(
        f'name = "bad-plugins"\ncontrollers = ["trim", "{HERE}:NAN_PY"]\nseeds = "0-1"\n'
        '[[scenarios]]\npath = "hover.toml"\n[[scenarios]]\npath = "raising.toml"\n'
        '[output]\ndir = "bad-plugins"\n'
    )
    res = run_campaign(tmp_path / "c.toml", tmp_path / "out", progress=False, report=True)
    assert res.complete and res.planned == 8 and res.errors == 6 and res.report is not None
    records = {(r["scenario"], r["controller"], r["seed"]): r for r in read_results(res.results)}
    observer_raised = (f"{HERE}:OBSERVER_RAISES_PY: non-finite estimate (observer-raises-py "
                       "raised KeyError: 'covariance' at t = 0.05 s), stopped by the kernel at "
                       "t = 0.05 s")  # fmt: skip
    for seed in (0, 1):
        ok = records[("hover", "trim", seed)]
        assert ok["status"] == "ok" and not ok["diverged"] and ok["sim_s"] == pytest.approx(0.3)
        nan = records[("hover", f"{HERE}:NAN_PY", seed)]
        assert nan["status"] == "error" and nan["outcome"] == "error"
        assert nan["error"] == (
            f"{HERE}:NAN_PY: non-finite control input, stopped by the kernel at t = 0.1 s"
        )
        for ctrl in ("trim", f"{HERE}:NAN_PY"):
            raised = records[("raising", ctrl, seed)]
            assert raised["status"] == "error" and raised["error"] == observer_raised


# ---- at run time, on the real-time vehicle ---------------------------------------------------
def _poisoned_pack(values):
    return np.append(PID.params(values), values["poison"])


@njit(cache=True)
def _poisoned_pid_step(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out):
    pid_controller_step(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out)
    if params[params.shape[0] - 1] > 0.5:
        U[0] = np.nan


#: the PID with one more gain: TST_POISON = 1 makes it command NaN thrust
POISONED_PID = ControllerPlugin(
    name="poisoned-pid",
    summary="the PID, commanding NaN thrust while TST_POISON = 1",
    gains=(*PID_GAINS, Gain("poison", 0, 0, 1, "", "1: command NaN", integer=True,
                            param="TST_POISON")),
    state_size=PID.state_size,
    internals=PID.internals,
    step=_poisoned_pid_step,
    pack=_poisoned_pack,
    check=PID.check,
)  # fmt: skip


def test_the_vehicle_fails_safe_when_a_plugin_commands_nan(tmp_path, monkeypatch):
    """Flown through module:attribute, a numba plug-in's NaN command trips the failsafe the
    built-ins have (motors off, STATUSTEXT, event); its gain is a parameter and set back over
    MAVLink, the vehicle arms and flies again; a PARAM_SET whose pack fails is refused."""
    doc = {"duration_s": 60.0, "controller": {"type": f"{HERE}:POISONED_PID", "gains": {"poison": 1}},
           "observer": {"type": "none"}, "reference": {"type": "hover", "position": [0.0, 0.0, 0.0]}}  # fmt: skip
    sc = parse_scenario(doc, "poisoned.toml")
    monkeypatch.setattr(fuzz_target, "VehicleConfig", functools.partial(VehicleConfig, scenario=sc))
    tg = fuzz_target.Target(log_dir=tmp_path, capture=True, rebuild=False)
    try:
        veh = tg.veh
        assert veh.params["TST_POISON"] == 1
        assert tg.send(CLASSES["COMMAND_LONG"](1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)) == []
        assert tg.fly(3) == []
        assert veh.failsafe == "non-finite control input" and not veh.armed
        text = "".join(m.text for m in tg.replies("STATUSTEXT"))
        assert "FAILSAFE: non-finite control input" in text
        events = [json.loads(s) for s in (tmp_path / "events.jsonl").read_text().splitlines()]
        assert [e["what"] for e in events if e["event"] == "failsafe"] == [
            "non-finite control input"
        ]
        assert tg.send(CLASSES["PARAM_SET"](1, 1, b"TST_POISON", 0.0, 6)) == []
        assert tg.send(CLASSES["COMMAND_LONG"](1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)) == []
        assert tg.fly(200) == []
        assert veh.armed and veh.failsafe is None and np.isfinite(veh.sim.ctrl_p[0]).all()
    finally:
        tg.close()


def test_a_gain_parameter_whose_pack_fails_is_refused_on_the_vehicle():
    sc = _scenario(f"{HERE}:PACK_FAILS")
    cfg = VehicleConfig(scenario=sc, gcs_udp=None, api_udp=None, bind_gcs=None, bind_api=None)
    veh = SimVehicle(cfg)
    try:
        ok, why = veh.params.set("TST_K", 3.0)
        assert not ok and why.startswith("TST_K: pack raised LinAlgError")
        assert veh.params.set("TST_K", 2.0) == (True, "")
    finally:
        veh.close()


def test_a_gain_parameter_named_like_a_vehicle_parameter_is_refused():
    def clash():
        gains = (Gain("alt", 2.5, 0.5, 10.0, "m", param="MIS_TAKEOFF_ALT"),)
        return _controller("clash", _trim_py, jit=False, gains=gains)

    globals()["clash"] = clash
    cfg = VehicleConfig(scenario=_scenario(f"{HERE}:clash"), gcs_udp=None, api_udp=None,
                        bind_gcs=None, bind_api=None)  # fmt: skip
    with pytest.raises(PluginError, match=r"plug-in clash: gain parameter MIS_TAKEOFF_ALT is "
                                          r"already a vehicle parameter"):  # fmt: skip
        SimVehicle(cfg)
