"""Coverage feedback for the fuzzer: line arcs of the vehicle, its MAVLink node, the codec and
the generated dialect, recorded by coverage.py's C tracer or, without it, by ``sys.settrace``;
and the executable lines that the reported coverage figures count."""

from __future__ import annotations

import inspect
import sys
from pathlib import Path
from types import CodeType
from typing import Any

import link.codec
from link.dialect import (
    MODULE_PATH,
)

ROOT = Path(__file__).resolve().parents[2]
CODEC_PATH = Path(link.codec.__file__).resolve()

#: files whose line arcs guide the fuzzer
VEHICLE_DIR = ROOT / "firmware_sim" / "vehicle"
TRACED = {
    *(str(p) for p in sorted(VEHICLE_DIR.rglob("*.py"))),  # the node, the vehicle, run resets
    str(ROOT / "firmware_sim" / "model" / "faults.py"),
    str(CODEC_PATH),
    str(Path(MODULE_PATH).resolve()),
}
MAVLINK_FILES = sorted((VEHICLE_DIR / "mavlink").rglob("*.py"))
#: the node's rooms that only build outgoing telemetry from the vehicle's state: no input is
#: handled there, so the input path's figure leaves them out (a short run reaches none of them)
TELEMETRY_ONLY = ("batch_payloads.py", "flight_messages.py", "state_frames.py")
#: files whose line coverage is reported: name -> (files, class or None for the whole file); a
#: figure over several files is that of all their lines
REPORTED: dict[str, tuple[list[Path], str | None]] = {
    "firmware_sim/vehicle/mavlink/": (MAVLINK_FILES, None),
    "firmware_sim/vehicle/mavlink/ input path": (
        [p for p in MAVLINK_FILES if p.name not in TELEMETRY_ONLY],
        None,
    ),
    "link/codec.py": ([CODEC_PATH], None),
    "link/codec.py Codec": ([CODEC_PATH], "Codec"),
}


# ---- coverage ------------------------------------------------------------------------------
class ArcTracer:
    """Line arcs (previous line, line) per traced file, via ``sys.settrace``."""

    def __init__(self, files: set[str]) -> None:
        self.files = files
        self.arcs: set[tuple[str, int, int]] = set()
        self.lines: dict[str, set[int]] = {f: set() for f in files}
        self._new = 0

    def _global(self, frame: Any, event: str, arg: Any) -> Any:
        fn = frame.f_code.co_filename
        if fn not in self.files:
            return None
        lines = self.lines[fn]
        arcs = self.arcs
        prev = [frame.f_lineno]

        def local(frame: Any, event: str, arg: Any) -> Any:
            if event == "line":
                ln = frame.f_lineno
                key = (fn, prev[0], ln)
                if key not in arcs:
                    arcs.add(key)
                    lines.add(ln)
                    self._new += 1
                prev[0] = ln
            return local

        return local

    def reset(self) -> None:
        """Zero the count of new arcs (:attr:`new`)."""
        self._new = 0

    @property
    def new(self) -> int:
        """Arcs first seen since :meth:`reset`."""
        return self._new

    def start(self) -> None:
        sys.settrace(self._global)

    def stop(self) -> None:
        sys.settrace(None)


class CArcTracer:
    """:class:`ArcTracer`'s arcs recorded by coverage.py's C tracer (``coverage.tracer.CTracer``,
    the one ``coverage run --branch`` uses; about ten times cheaper per traced line than a
    Python ``settrace`` function). It records arcs as coverage.py packs them (two line numbers
    in one integer, negative for a code object's entry and exit); :attr:`lines` unpacks them.
    coverage.py documents no API for driving its tracer alone: :func:`arc_tracer` falls back
    to :class:`ArcTracer` when this one cannot be set up."""

    def __init__(self, files: set[str]) -> None:
        from coverage.tracer import CFileDisposition, CTracer

        def disposition(filename: str) -> Any:
            d = CFileDisposition()
            d.original_filename = d.canonical_filename = filename
            d.trace = filename in files
            d.source_filename = filename if d.trace else None
            d.reason, d.file_tracer, d.has_dynamic_filename = "", None, False
            return d

        self.files = files
        self.data: dict[str, set[int]] = {}
        tracer = CTracer()
        tracer.data = self.data
        tracer.lock_data = tracer.unlock_data = lambda: None
        tracer.trace_arcs = True
        tracer.should_trace = lambda filename, _frame: disposition(filename)
        tracer.should_trace_cache = {}
        tracer.warn = lambda msg, slug=None: print(f"coverage: {msg}", file=sys.stderr)
        for name in ("concur_id_func", "check_include", "should_start_context", "switch_context"):
            setattr(tracer, name, None)
        tracer.file_tracers = {}
        tracer.disable_plugin = None
        self._tracer = tracer
        self._seen = 0

    def _count(self) -> int:
        return sum(len(arcs) for arcs in self.data.values())

    def reset(self) -> None:
        """Zero the count of new arcs (:attr:`new`)."""
        self._seen = self._count()

    @property
    def new(self) -> int:
        """Arcs first seen since :meth:`reset`."""
        return self._count() - self._seen

    @property
    def arcs(self) -> set[tuple[str, int]]:
        """Every arc seen (file, packed arc)."""
        return {(f, a) for f, arcs in self.data.items() for a in arcs}

    @property
    def lines(self) -> dict[str, set[int]]:
        """Lines reached per traced file (both ends of every arc, entries and exits left out)."""
        out: dict[str, set[int]] = {f: set() for f in self.files}
        for f, arcs in self.data.items():
            for arc in arcs:
                out[f].update(line for line in _unpack(arc) if line > 0)
        return out

    def start(self) -> None:
        self._tracer.start()

    def stop(self) -> None:
        self._tracer.stop()


def _unpack(arc: int | tuple[int, int]) -> tuple[int, int]:
    """An arc as coverage.py's C tracer records it: a pair of line numbers (before 7.x) or both
    packed in one integer, 28 bits each, bits 56 and 57 their signs (tracer.c's
    ``CTracer_record_pair``)."""
    if isinstance(arc, tuple):
        return arc
    first, second = arc & 0xFFFFFFF, (arc >> 28) & 0xFFFFFFF
    return (-first if arc & (1 << 56) else first, -second if arc & (1 << 57) else second)


def _probe() -> int:
    return 1


def arc_tracer(files: set[str]) -> ArcTracer | CArcTracer:
    """coverage.py's C tracer if it is installed and can be set up, else the Python one."""
    try:
        tracer = CArcTracer(files)
        probe = CArcTracer({__file__})
        probe.start()
        _probe()
        probe.stop()
        if not probe.data:
            raise RuntimeError("the C tracer recorded nothing")
        return tracer
    except Exception as e:  # not installed, or its internals moved
        print(
            f"fuzz: coverage.py's C tracer unavailable ({e!r}); the Python tracer is slower",
            file=sys.stderr,
        )
        return ArcTracer(files)


def executable_lines(path: Path, cls: str | None = None) -> set[int]:
    """Line numbers that hold code of functions and methods in ``path`` (from the compiled code
    objects; the module's and the classes' own bodies run at import, before any input, so no
    input can reach them); with ``cls``, only those inside that top-level class."""
    import ast

    src = path.read_text()
    code = compile(src, str(path), "exec")
    span = (0, 1 << 30)
    if cls is not None:
        node = next(n for n in ast.parse(src).body if isinstance(n, ast.ClassDef) and n.name == cls)
        span = (node.lineno, node.end_lineno or node.lineno)
    out: set[int] = set()
    todo: list[CodeType] = [code]
    while todo:
        c = todo.pop()
        if c.co_flags & inspect.CO_OPTIMIZED:  # a function's code
            out.update(ln for _, _, ln in c.co_lines() if ln is not None)
        todo.extend(k for k in c.co_consts if isinstance(k, CodeType))
    return {ln for ln in out if span[0] <= ln <= span[1]}
