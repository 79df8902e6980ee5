"""The controller's and the observer's gains and the NUIO's design as vehicle parameters: their
specs, the checks a PARAM_SET passes, gain changes applied before the next tick, and the switch
of observer design.

Every plug-in's declared gains become parameters (docs/plugins.md); the parameters are listed in
docs/vehicle.md, "Controller and observer gains"; their specs are built in
:mod:`firmware_sim.vehicle.params`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

from firmware_sim.config.scenario import Scenario
from firmware_sim.design_cache import load_design
from firmware_sim.fcs.lmi import PRESETS, DesignError
from firmware_sim.fcs.nuio import discretise, pack_mats
from firmware_sim.fcs.plugin import (
    ControllerPlugin,
    Gain,
    ObserverContext,
    ObserverPlugin,
    PluginError,
    param_name,
    prefix_of,
)
from firmware_sim.registry import NUIO
from firmware_sim.sim.simulation import Simulation
from firmware_sim.vehicle.params import (
    OBS_PRESET_NAMES,
    PARAMS,
    ParamSpec,
    observer_param_specs,
    plugin_param_specs,
)
from firmware_sim.vehicle.px4_params import SHARED_WITH_CONTROLLERS

#: why a swarm's vehicle refuses an observer gain or design preset
OBSERVER_SHARED = (
    "refused in a swarm: the observer's design is shared by the vehicles of one scenario "
    "(fly this vehicle alone to change it)"
)


class Tuning:
    """What the gain and observer parameters of one simulation act on.

    Args:
        sim: the vehicle's simulation: accepted controller gains are packed into
            ``sim.ctrl_p[0]`` before the next step; observer gains (accepted only while
            disarmed) and a new NUIO design replace ``sim.obs_params`` and restart the observer.
        scenario: its scenario (the airframe and observer options the designs are for).

    Attributes:
        controller_values, observer_values: the gains in force, ``{gain name: value}``.
        obs_preset: QFTC_OBS_PRESET value of the active design (-1: the scenario's own).
        obs_gamma: the H-infinity level the active design certifies (NaN: none).
    """

    def __init__(self, sim: Simulation, scenario: Scenario) -> None:
        self.sim = sim
        #: a swarm's vehicle shares its observer's design with the others of its scenario
        #: (:class:`~firmware_sim.sim.batch_member.BatchMember`): its gains are read-only here
        self.observer_shared = sim.member_of_batch
        self.scenario = scenario
        self.controller: ControllerPlugin = sim.controller_plugin
        self.observer: ObserverPlugin = sim.observer_plugin
        spec = sim.controller_spec
        self.controller_values = dict(spec.values) if spec is not None else {}
        self.observer_values = dict(sim.observer_spec.values)
        #: parameter name -> (the plug-in, its gain)
        self.gains: dict[str, tuple[ControllerPlugin | ObserverPlugin, Gain]] = {}
        for plugin in (self.controller, self.observer):
            for g in plugin.gains:
                self.gains[param_name(g, prefix_of(plugin))] = (plugin, g)
        self._repack = False
        self.obs_preset = -1
        self.obs_gamma = math.nan

    def specs(self) -> tuple[ParamSpec, ...]:
        """:data:`~firmware_sim.vehicle.params.PARAMS`, the controller's and the observer's
        gains (defaults: the values the simulation flies) and, with the NUIO, its design.

        Raises:
            PluginError: a gain's parameter name is already one of the vehicle's own (other
                than PX4's velocity limits a controller shares, ``SHARED_WITH_CONTROLLERS``) or
                the other plug-in's.
        """
        specs = list(PARAMS)
        vehicle_own = {p.name: i for i, p in enumerate(PARAMS)}
        taken = {"QFTC_OBS_PRESET", "QFTC_OBS_GAMMA"}
        for plugin, values in (
            (self.controller, self.controller_values),
            (self.observer, self.observer_values),
        ):
            for p in plugin_param_specs(plugin, values):
                shared = p.name in SHARED_WITH_CONTROLLERS and plugin is self.controller
                if p.name in vehicle_own and shared and p.name not in taken:
                    # a PX4 velocity limit the vehicle's guidance reads too (the PID's
                    # MPC_Z_VEL_MAX_UP, MPC_XY_VEL_MAX ...): one parameter, both readers
                    i = vehicle_own[p.name]
                    specs[i] = _shared_spec(plugin.name, specs[i], p)
                elif p.name in vehicle_own:
                    raise PluginError(
                        plugin.name,
                        f"gain parameter {p.name} is already a vehicle parameter; give the Gain "
                        "another param= (docs/plugins.md)",
                    )
                elif p.name in taken:
                    raise PluginError(
                        plugin.name,
                        f"gain parameter {p.name} is already a parameter of the vehicle or of "
                        "the other plug-in; give the Gain another param= (docs/plugins.md)",
                    )
                else:
                    specs.append(p)
                taken.add(p.name)
        if self.observer is NUIO:
            opts = self.sim.observer_spec.design
            for i, name in enumerate(OBS_PRESET_NAMES):
                if PRESETS[name] == opts:
                    self.obs_preset = i
                    break
            # the simulation loaded this design a moment ago: a cache hit
            r = load_design(self.scenario.airframe, opts, self.sim.dt)
            self.obs_gamma = float(r.gamma) if r.gamma is not None else math.nan
            specs += observer_param_specs(self.obs_preset, self.obs_gamma)
        return tuple(specs)

    def checks(self) -> dict[str, Callable[[float], str]]:
        """A check per gain parameter (:attr:`Params.checks`): the declared range with its open
        bounds, the plug-in's rules between gains, and "disarmed only" for observer gains."""
        return {name: (lambda v, n=name: self._check(n, v)) for name in self.gains}

    def _check(self, name: str, value: float) -> str:
        plugin, gain = self.gains[name]
        if not gain.contains(value):
            return f"{name}: {value:g} is not {gain.expected()}"
        values = self._values_of(plugin)
        trial = {**values, gain.name: float(value)}
        if plugin.check is not None:
            problem = plugin.check(trial)
            if problem is not None:
                return f"{name}: {problem[1]}; expected {problem[2]}"
        if plugin is self.observer and self.observer_shared:
            return f"{name}: {OBSERVER_SHARED}"
        if plugin is self.observer and bool(self.sim.armed[0]):
            return f"{name}: refused while armed (disarm first)"
        if plugin is self.controller:
            try:  # a pack that fails for this value is refused now, not at the next tick
                plugin.params(trial)
            except PluginError as e:
                return f"{name}: {e.problem}"
        return ""

    def _values_of(self, plugin: ControllerPlugin | ObserverPlugin) -> dict[str, float]:
        return self.controller_values if plugin is self.controller else self.observer_values

    def gain_changed(self, name: str, value: float) -> None:
        """An accepted parameter: a controller gain is packed before the next step; an observer
        gain (disarmed) re-prepares the observer now, which restarts from the next measurement."""
        if name not in self.gains:
            return
        plugin, gain = self.gains[name]
        self._values_of(plugin)[gain.name] = float(value)
        if plugin is self.controller:
            self._repack = True
        else:
            self._prepare_observer()

    def apply_pending(self) -> None:
        """Pack the changed controller gains into its parameter vector (before a step)."""
        if self._repack:
            self.sim.ctrl_p[0] = self.controller.params(self.controller_values)
            self._repack = False

    def _prepare_observer(self) -> None:
        sim, sc = self.sim, self.scenario
        context = ObserverContext(
            self.observer_values, sc.airframe, sc.airframe.pack(), sim.dt, sim.observer_spec.design
        )
        sim.obs_params = self.observer.params(context)
        sim.obs_state[0] = 0.0
        sim.est[0] = 0.0

    def load_observer_preset(self, preset: int) -> tuple[str, Any]:
        """Load the design of QFTC_OBS_PRESET value ``preset`` (cached: milliseconds; uncached:
        a solve of seconds) and swap ``sim.obs_params``; the observer restarts from the next
        measurement. Returns ("", the design) or (the refusal reason, None)."""
        name = OBS_PRESET_NAMES[preset]
        dt = self.sim.dt
        try:
            r = load_design(self.scenario.airframe, PRESETS[name], dt)
            gains = discretise(r, dt)
        except (DesignError, ValueError) as e:
            return f"QFTC_OBS_PRESET: design {name} unavailable: {e}"[:200], None
        sim = self.sim
        sim.nuio_gains = gains
        sim.obs_params = pack_mats(gains)
        sim.obs_state[0] = 0.0  # restart the observer from the next measurement
        sim.est[0] = 0.0
        self.obs_preset = preset
        self.obs_gamma = float(r.gamma) if r.gamma is not None else math.nan
        return "", r


def _shared_spec(plugin: str, vehicle: ParamSpec, gain: ParamSpec) -> ParamSpec:
    """One parameter that a plug-in's gain and the vehicle's own code both read: the gain's value
    (the scenario's) within the range both accept.

    Raises:
        PluginError: the two disagree on the type, or the gain's value is outside the
            vehicle's range.
    """
    lo, hi = max(vehicle.min, gain.min), min(vehicle.max, gain.max)
    if vehicle.kind != gain.kind or not lo <= gain.default <= hi or vehicle.readonly:
        raise PluginError(
            plugin,
            f"gain parameter {gain.name} ({gain.kind}, {gain.default:g}) is also the vehicle's "
            f"{vehicle.kind} parameter of range {vehicle.min:g} .. {vehicle.max:g}; expected the "
            "same type and a value in that range, or another param= (docs/plugins.md)",
        )
    return dataclasses.replace(vehicle, default=gain.default, min=lo, max=hi)
