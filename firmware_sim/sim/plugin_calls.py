"""A plug-in's step turned into what the compiled tick calls: a numba ``cfunc`` of the declared
signature (:data:`~firmware_sim.fcs.plugin.CONTROLLER_SIGNATURE`,
:data:`~firmware_sim.fcs.plugin.OBSERVER_SIGNATURE`), and the calls the kernel makes to it.

The chunk kernel takes each step as the address of its cfunc (an integer) and calls the machine
code there (:func:`call_observer`, :func:`call_controller`), so it is compiled once for every
plug-in (and cached on disk); each plug-in's step is compiled once per process (and cached on
disk too when numba can cache its file). With ``NUMBA_DISABLE_JIT=1`` the kernel itself is plain
Python and calls the step's Python source. A plain-Python step (``jit=False``) is not compiled:
:class:`~firmware_sim.sim.simulation.Simulation` flies it one tick at a time.

An integer is a type numba's dispatcher reads in C. A cfunc passed as a first-class function was
typed in Python on every call, and its address fetched in Python while the arguments were
unboxed; the real-time vehicle, which calls the kernel every tick, used 0.87 of its CPU once
that was gone (docs/benchmarks.md, "The real-time vehicle").
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

from llvmlite import ir
from numba import cfunc, config
from numba.core import types
from numba.core.errors import NumbaError, NumbaWarning, TypingError
from numba.extending import intrinsic, overload

from firmware_sim.fcs.plugin import (
    CONTROLLER_SIGNATURE,
    OBSERVER_SIGNATURE,
    ControllerPlugin,
    ObserverPlugin,
    PluginError,
)

_compiled: dict[tuple[Callable[..., None], bool], Any] = {}


class CompiledStep:
    """A plug-in step's cfunc, kept alive here, and its ``address``, which the kernel takes."""

    def __init__(self, fn: Any) -> None:
        self.cfunc = fn  # kept alive: the kernel holds only its address
        self.address: int = fn.address


def kernel_step(plugin: ControllerPlugin | ObserverPlugin) -> Any:
    """What the kernel takes for the plug-in's step: its cfunc's address (an ``int``), or with
    ``NUMBA_DISABLE_JIT=1`` the step's Python function (:func:`compiled_step`)."""
    step = compiled_step(plugin)
    return step.address if isinstance(step, CompiledStep) else step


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


# ---- the kernel's calls --------------------------------------------------------------------
def _call_at(signature: Any, address: Any, args: tuple[Any, ...]) -> Any:
    """The typing of an intrinsic ``call(address, *args)`` that calls the machine code at
    ``address`` as a cfunc of ``signature`` (void). The arguments must have the signature's
    types (a scalar is converted); anything else is a typing error, at compile time."""
    if not isinstance(address, types.Integer):
        return None
    want = tuple(signature.args)
    got = tuple(types.unliteral(t) for t in args)
    for n, (g, w) in enumerate(zip(got, want, strict=True)):
        if g != w and not (isinstance(g, types.Number) and isinstance(w, types.Number)):
            raise TypingError(f"plug-in step argument {n}: got {g}, expected {w}")

    def codegen(cgctx: Any, builder: Any, sig: Any, llargs: Any) -> Any:
        fnty = ir.FunctionType(ir.VoidType(), [cgctx.get_value_type(w) for w in want])
        fn = builder.inttoptr(llargs[0], fnty.as_pointer())
        values = [
            cgctx.cast(builder, v, g, w) if g != w else v
            for v, g, w in zip(llargs[1:], sig.args[1:], want, strict=True)
        ]
        builder.call(fn, values)
        return cgctx.get_dummy_value()

    return types.void(address, *got), codegen


@intrinsic
def _observer_at(
    context: Any,
    address: Any,
    k: Any,
    dt: Any,
    y: Any,
    u_prev: Any,
    om_prev: Any,
    P_nom: Any,
    params: Any,
    state: Any,
    est: Any,
    x_true: Any,
    fa_prev: Any,
    fs_true: Any,
) -> Any:
    args = (k, dt, y, u_prev, om_prev, P_nom, params, state, est, x_true, fa_prev, fs_true)
    return _call_at(OBSERVER_SIGNATURE, address, args)


@intrinsic
def _controller_at(
    context: Any,
    address: Any,
    k: Any,
    dt: Any,
    y: Any,
    est: Any,
    ref: Any,
    P_nom: Any,
    om_prev: Any,
    params: Any,
    state: Any,
    U: Any,
    out: Any,
) -> Any:
    args = (k, dt, y, est, ref, P_nom, om_prev, params, state, U, out)
    return _call_at(CONTROLLER_SIGNATURE, address, args)


def call_observer(
    step: Any,
    k: int,
    dt: float,
    y: Any,
    u_prev: Any,
    om_prev: float,
    P_nom: Any,
    params: Any,
    state: Any,
    est: Any,
    x_true: Any,
    fa_prev: Any,
    fs_true: Any,
) -> None:
    """The kernel's call of an observer step (:data:`OBSERVER_SIGNATURE`): ``step`` is its
    cfunc's address, or a function (a numba dispatcher bound into the kernel; in plain Python,
    the step itself)."""
    step(k, dt, y, u_prev, om_prev, P_nom, params, state, est, x_true, fa_prev, fs_true)


def call_controller(
    step: Any,
    k: int,
    dt: float,
    y: Any,
    est: Any,
    ref: Any,
    P_nom: Any,
    om_prev: float,
    params: Any,
    state: Any,
    U: Any,
    out: Any,
) -> None:
    """The kernel's call of a controller step (:data:`CONTROLLER_SIGNATURE`), as
    :func:`call_observer` calls an observer."""
    step(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out)


def _observer_by_address(  # type: ignore[no-untyped-def]
    step, k, dt, y, u_prev, om_prev, P_nom, params, state, est, x_true, fa_prev, fs_true
):
    _observer_at(
        step, k, dt, y, u_prev, om_prev, P_nom, params, state, est, x_true, fa_prev, fs_true
    )


def _controller_by_address(  # type: ignore[no-untyped-def]
    step, k, dt, y, est, ref, P_nom, om_prev, params, state, U, out
):
    _controller_at(step, k, dt, y, est, ref, P_nom, om_prev, params, state, U, out)


def _observer_by_call(  # type: ignore[no-untyped-def]
    step, k, dt, y, u_prev, om_prev, P_nom, params, state, est, x_true, fa_prev, fs_true
):
    step(k, dt, y, u_prev, om_prev, P_nom, params, state, est, x_true, fa_prev, fs_true)


def _controller_by_call(  # type: ignore[no-untyped-def]
    step, k, dt, y, est, ref, P_nom, om_prev, params, state, U, out
):
    step(k, dt, y, est, ref, P_nom, om_prev, params, state, U, out)


@overload(call_observer)
def _call_observer_typed(  # type: ignore[no-untyped-def]
    step, k, dt, y, u_prev, om_prev, P_nom, params, state, est, x_true, fa_prev, fs_true
):
    """By address when ``step`` is an integer, else a call of the function it is."""
    return _observer_by_address if isinstance(step, types.Integer) else _observer_by_call


@overload(call_controller)
def _call_controller_typed(  # type: ignore[no-untyped-def]
    step, k, dt, y, est, ref, P_nom, om_prev, params, state, U, out
):
    """By address when ``step`` is an integer, else a call of the function it is."""
    return _controller_by_address if isinstance(step, types.Integer) else _controller_by_call
