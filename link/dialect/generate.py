"""Generating the dialect's Python module with pymavlink's mavgen, cached atomically.

The module is generated from ``quadftc.xml`` (which includes ``common.xml``) with ``--lang=Python3
--wire-protocol=2.0`` and kept in ``<cache>/mavlink/<sha256>/quadftc_mavlink.py``, where the hash
covers the XML, everything it includes and pymavlink's version (docs/mavlink.md, "The dialect").
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import json
import logging
import os
import py_compile
import shutil
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pymavlink
import pymavlink.dialects.v20
from pymavlink.generator import mavgen

from link.cache_dir import cache_root

log = logging.getLogger(__name__)

#: our dialect file (includes common.xml)
XML_PATH = Path(__file__).resolve().parent / "quadftc.xml"
#: the generated module's own, unique import name
MODULE_NAME = "quadftc_mavlink"
#: bump when the way we generate changes (goes into the cache key)
_GENERATOR_TAG = b"quadftc-mavgen-1"
_PYMAVLINK_V20 = Path(pymavlink.dialects.v20.__file__).resolve().parent


def _includes(xml_path: Path) -> list[str]:
    """File names of the ``<include>`` elements of one dialect XML."""
    root = ET.parse(xml_path).getroot()
    return [(e.text or "").strip() for e in root.findall("include")]


def include_closure(xml_path: Path) -> dict[str, Path]:
    """All files included (recursively) by ``xml_path``, looked up next to it first, then next
    to our own dialect (its ``upstream.xml``), then among pymavlink's bundled MAVLink 2
    dialects. Returns {file name: path}."""
    found: dict[str, Path] = {}
    todo = [(xml_path.parent, name) for name in _includes(xml_path)]
    while todo:
        here, name = todo.pop()
        if name in found:
            continue
        for candidate in (here / name, XML_PATH.parent / name, _PYMAVLINK_V20 / name):
            if candidate.is_file():
                found[name] = candidate
                todo.extend((candidate.parent, n) for n in _includes(candidate))
                break
        else:
            raise FileNotFoundError(f"included MAVLink XML {name!r} not found next to {here}")
    return found


def dialect_hash(xml_path: Path = XML_PATH) -> str:
    """sha256 (hex) of the dialect XML, everything it includes and pymavlink's version: the name
    of the cache directory of the generated module."""
    h = hashlib.sha256()
    h.update(_GENERATOR_TAG + b"\0")
    h.update(pymavlink.__version__.encode() + b"\0")
    h.update(xml_path.read_bytes() + b"\0")
    for name, path in sorted(include_closure(xml_path).items()):
        h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def generate(out_dir: Path, xml_path: Path = XML_PATH) -> Path:
    """Generate the Python module for ``xml_path`` into ``out_dir`` (created if needed) with
    pymavlink's mavgen (Python3, wire protocol 2.0, schema validation with strict units).

    The XML and every file it includes are copied to ``out_dir/xml/`` first, so that the
    ``<include>`` elements resolve. Returns the path of ``out_dir/quadftc_mavlink.py``. Not atomic:
    use :func:`ensure_generated` (which caches atomically) unless you want a private copy.
    """
    out_dir = Path(out_dir)
    xml_dir = out_dir / "xml"
    xml_dir.mkdir(parents=True, exist_ok=True)
    for name, path in include_closure(xml_path).items():
        shutil.copyfile(path, xml_dir / name)
    top = xml_dir / xml_path.name
    shutil.copyfile(xml_path, top)
    py = out_dir / f"{MODULE_NAME}.py"
    opts = mavgen.Opts(
        str(py), wire_protocol="2.0", language="Python3", validate=True, strict_units=True
    )
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            ok = mavgen.mavgen(opts, [str(top)])
    except SystemExit as e:  # mavgen exits on some validation errors
        raise RuntimeError(f"mavgen failed on {xml_path} (exit {e.code}):\n{buf.getvalue()}") from e
    if not ok or not py.is_file():
        raise RuntimeError(f"mavgen failed on {xml_path}:\n{buf.getvalue()}")
    return py


def _byte_compile(py: Path, shown_as: Path | None = None) -> None:
    """Write the generated module's bytecode next to it (``__pycache__``), if it is not there.
    Done here, not left to the import, because the import writes none when Python runs with
    ``PYTHONDONTWRITEBYTECODE`` (as CI runners often do): then every process would compile the
    1.9 MB module again, about 0.45 s each. ``shown_as``: the path tracebacks name (the final
    one, when compiling in the temporary folder). A cache that cannot be written is left as
    it is: the import compiles it in memory."""
    if Path(importlib.util.cache_from_source(str(py))).is_file():
        return
    try:
        py_compile.compile(str(py), dfile=str(shown_as or py), doraise=True)
    except (OSError, py_compile.PyCompileError) as e:
        log.warning("MAVLink module %s not byte-compiled (%s)", py, e)


def ensure_generated(xml_path: Path = XML_PATH) -> Path:
    """Path of the cached generated module, generating it (atomically) if needed.

    Generation writes into a temporary directory next to the final one and renames it into
    place, so two processes starting at once never see a half-written module (the loser of the
    race throws its copy away). If the cache directory cannot be written, a per-user directory
    under the system temp directory is used instead.
    """
    digest = dialect_hash(xml_path)
    roots = [cache_root()]
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    roots.append(Path(tempfile.gettempdir()) / f"quadftc-{uid}")
    last_error: OSError | None = None
    for root in roots:
        final = root / "mavlink" / digest
        py = final / f"{MODULE_NAME}.py"
        if py.is_file():
            _byte_compile(py)
            return py
        try:
            final.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{digest[:12]}-", dir=final.parent))
        except OSError as e:
            log.warning("MAVLink cache %s is not writable (%s); trying the next one", root, e)
            last_error = e
            continue
        try:
            generate(tmp, xml_path)
            _byte_compile(tmp / py.name, shown_as=py)
            manifest = {
                "xml": str(xml_path),
                "sha256": digest,
                "pymavlink": pymavlink.__version__,
                "generated_unix_s": time.time(),
            }
            (tmp / "MANIFEST.json").write_text(json.dumps(manifest, indent=2) + "\n")
            os.chmod(tmp, 0o755)  # mkdtemp makes it 0700; the cache may be shared read-only
            try:
                os.rename(tmp, final)  # atomic; fails if another process won the race
            except OSError:
                if not py.is_file():
                    raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        if py.is_file():
            return py
        raise RuntimeError(f"{final} exists but holds no {py.name}; delete it and retry")
    raise OSError(f"no writable cache directory for the MAVLink module: {last_error}")
