"""A plug-in's step turned into what the compiled tick calls: a numba ``cfunc`` of the declared
signature (:data:`~firmware_sim.fcs.plugin.CONTROLLER_SIGNATURE`,
:data:`~firmware_sim.fcs.plugin.OBSERVER_SIGNATURE`).

The chunk kernel takes the step as a first-class function argument, so it is compiled once for
every plug-in (and cached on disk); each plug-in's step is compiled once per process (and cached
on disk too when numba can cache its file). With ``NUMBA_DISABLE_JIT=1`` the kernel itself is
plain Python and calls the step's Python source. A plain-Python step (``jit=False``) is not
compiled: :class:`~firmware_sim.sim.simulation.Simulation` flies it one tick at a time.

The cfunc is handed to the kernel wrapped in a :class:`CompiledStep`, whose numba type is built
once: numba types a bare cfunc argument anew on every call (a ``FunctionType`` built from its
signature, tens of microseconds), which the real-time vehicle, calling the kernel every tick,
paid twice per tick.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

from numba import cfunc, config
from numba.core import types
from numba.core.errors import NumbaError, NumbaWarning
from numba.extending import typeof_impl

from firmware_sim.fcs.plugin import (
    CONTROLLER_SIGNATURE,
    OBSERVER_SIGNATURE,
    ControllerPlugin,
    ObserverPlugin,
    PluginError,
)

_compiled: dict[tuple[Callable[..., None], bool], Any] = {}


class CompiledStep(types.WrapperAddressProtocol):
    """A plug-in step's cfunc as the kernel takes it: numba's wrapper-address protocol (the
    kernel calls the cfunc's machine code through its address) with the numba type made once.
    Calling it from Python calls the cfunc."""

    def __init__(self, fn: Any) -> None:
        self.cfunc = fn  # kept alive: the kernel holds only its address
        self.numba_type = types.FunctionType(fn._sig)

    def __wrapper_address__(self) -> int:
        return self.cfunc.address

    def signature(self) -> Any:
        return self.cfunc._sig

    def __call__(self, *args: Any) -> Any:
        return self.cfunc(*args)


@typeof_impl.register(CompiledStep)
def _typeof_compiled_step(val: CompiledStep, c: Any) -> Any:
    return val.numba_type


def compiled_step(plugin: ControllerPlugin | ObserverPlugin) -> Any:
    """The plug-in's step as a ``cfunc`` of its kind's signature (built once per process),
    wrapped in a :class:`CompiledStep`.

    Raises:
        PluginError: the step does not compile for the signature (the message quotes numba's
            first line).
    """
    controller = isinstance(plugin, ControllerPlugin)
    key = (plugin.step, controller)
    if key in _compiled:
        return _compiled[key]
    signature = CONTROLLER_SIGNATURE if controller else OBSERVER_SIGNATURE
    python = getattr(plugin.step, "py_func", plugin.step)  # an @njit dispatcher's source
    if config.DISABLE_JIT:  # NUMBA_DISABLE_JIT=1: the kernel is plain Python and calls it so
        return python
    try:
        try:
            fn = cfunc(signature, cache=True)(python)
        except RuntimeError as e:  # no cache locator (a function typed at a prompt)
            if "cannot cache" not in str(e):
                raise
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", NumbaWarning)
                fn = cfunc(signature)(python)
    except (NumbaError, TypeError) as e:  # TypeError: the arguments do not match the signature
        kind = "controller" if controller else "observer"
        raise PluginError(
            plugin.name,
            f"step does not compile as a numba {kind} step ({_numba_reason(e)}); check its "
            "signature (docs/plugins.md) or declare jit=False for plain Python",
        ) from e
    _compiled[key] = step = CompiledStep(fn)
    return step


def _numba_reason(e: Exception) -> str:
    """numba's reason in one line: what failed (past its "Failed in ... pipeline" header), the
    signature it could not match and the step's file and line."""
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    if not lines:
        return type(e).__name__
    what = lines[1:2] if lines[0].startswith("Failed in") and len(lines) > 1 else lines[:1]
    what += [ln for ln in lines[2:3] if ln.startswith(">>>")]
    what += [ln.rstrip(":") for ln in lines if ln.startswith("File ")][:1]
    return " ".join(what)
