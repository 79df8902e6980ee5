"""The tests' way to import what ``benchmarks/`` holds: its scripts (``fuzz.py``, ``flood.py``)
and its packages (``fuzzing/``). ``benchmarks/`` is not put on ``sys.path``, where a script such
as ``control.py`` would shadow an installed package of that name; each script is loaded from its
file under the name ``benchmark_<stem>``, and each package under its own name, as a script run
from ``benchmarks/`` imports it."""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _exec(name: str, path: Path, package: Path | None = None) -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        name, path, submodule_search_locations=[str(package)] if package else None
    )
    assert spec is not None and spec.loader is not None, path
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def load_benchmark(name: str) -> ModuleType:
    """``"fuzz"``: ``benchmarks/fuzz.py``; ``"fuzzing.target"``: that module of the package
    ``benchmarks/fuzzing/``. Loaded once per process; the packages are registered first, so a
    script's ``from fuzzing.inputs import ...`` finds them."""
    for package in sorted(BENCHMARKS.glob("*/__init__.py")):
        if package.parent.name not in sys.modules:
            _exec(package.parent.name, package, package.parent)
    top = name.partition(".")[0]
    if (BENCHMARKS / top).is_dir():
        return importlib.import_module(name)
    module_name = f"benchmark_{name}"
    return sys.modules.get(module_name) or _exec(module_name, BENCHMARKS / f"{name}.py")
