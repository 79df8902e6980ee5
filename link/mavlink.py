"""quadftc's MAVLink 2 dialect, framing, signing and .tlog records.

The dialect is defined in ``link/dialect/quadftc.xml`` (it includes ``common.xml``). Its Python
module is *generated* from that XML by pymavlink's mavgen (``--lang=Python3
--wire-protocol=2.0``) the first time this module is imported, and cached in::

    $QUADFTC_CACHE_DIR/mavlink/<sha256>/quadftc_mavlink.py     (default ~/.cache/quadftc)

where ``<sha256>`` hashes the XML, the included ``common.xml`` family bundled with pymavlink and
pymavlink's version. Generation writes into a temporary directory next to the final one and
renames it into place, so two processes starting at once never see a half-written module (the
loser of the race throws its copy away). If the cache directory cannot be written, a per-user
directory under the system temp directory is used instead. The generated module is never edited
and never committed.

Importing this module sets ``MAVLINK20=1`` (before importing ``pymavlink.mavutil``), registers the
generated module as ``quadftc_mavlink`` and as ``pymavlink.dialects.v20.quadftc``, and calls
``mavutil.set_dialect("quadftc")``, so ``mavutil.mavlink_connection(...)`` speaks our dialect.

Usage::

    from link.mavlink import Codec, dialect, make
    mav = dialect()                              # the generated pymavlink module
    codec = Codec(sysid=1, compid=1)
    data = codec.encode(make("QFTC_FAULT_ACK", request_id=7, result=0, segment_id=3, reason="ok"))
    msgs = Codec(sysid=255, compid=190).parse(data)

``python -m link.mavlink info`` prints the cache path and our message ids; ``python -m link.mavlink
xml --mavsdk`` prints the XML for ``MavlinkDirect.load_custom_xml``; ``python -m link.mavlink dump
FILE.tlog`` runs pymavlink's mavlogdump with our dialect. See docs/mavlink.md.
"""

from __future__ import annotations

import os

# pymavlink.mavutil picks MAVLink 1 or 2 from this variable when it is imported and on every
# set_dialect call: set it first.
os.environ["MAVLINK20"] = "1"

import contextlib
import hashlib
import hmac
import importlib.util
import io
import json
import logging
import math
import re
import shutil
import struct
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any, BinaryIO

import pymavlink
import pymavlink.dialects.v20
from pymavlink import mavutil

__all__ = [
    "DIALECT_NAME",
    "ID_RANGE",
    "MODULE_NAME",
    "MODULE_PATH",
    "MSG_IDS",
    "XML_PATH",
    "Codec",
    "cache_root",
    "dialect",
    "dialect_hash",
    "generate",
    "make",
    "mavsdk_xml",
    "mavutil",
    "signing_key_from_passphrase",
    "split_frames",
    "tlog_read",
    "tlog_write",
]

log = logging.getLogger(__name__)

#: our dialect file (includes common.xml)
XML_PATH = Path(__file__).resolve().parent / "dialect" / "quadftc.xml"
#: name for ``mavutil.set_dialect`` / ``mavutil.mavlink_connection(..., dialect=...)``
DIALECT_NAME = "quadftc"
#: the generated module's own, unique import name
MODULE_NAME = "quadftc_mavlink"
#: message ids reserved for our dialect (inclusive)
ID_RANGE = (54000, 54049)
#: bump when the way we generate changes (goes into the cache key)
_GENERATOR_TAG = b"quadftc-mavgen-1"
_PYMAVLINK_V20 = Path(pymavlink.dialects.v20.__file__).resolve().parent

# signing: timestamps are in units of 10 us since 2015-01-01T00:00:00Z (MAVLink 2 spec)
_SIGNING_EPOCH_UNIX_S = 1420070400.0
_SIGNING_KEY_LEN = 32
_MAGIC_V1 = 0xFE
_MAGIC_V2 = 0xFD
_SIGNATURE_LEN = 13


# ---- generation and caching ------------------------------------------------------------------
def cache_root() -> Path:
    """The quadftc cache directory: ``$QUADFTC_CACHE_DIR``, else ``~/.cache/quadftc``."""
    env = os.environ.get("QUADFTC_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    return Path.home() / ".cache" / "quadftc"


def _includes(xml_path: Path) -> list[str]:
    """File names of the ``<include>`` elements of one dialect XML."""
    root = ET.parse(xml_path).getroot()
    return [(e.text or "").strip() for e in root.findall("include")]


def _include_closure(xml_path: Path) -> dict[str, Path]:
    """All files included (recursively) by ``xml_path``, looked up next to it first and then among
    pymavlink's bundled MAVLink 2 dialects. Returns {file name: path}."""
    found: dict[str, Path] = {}
    todo = [(xml_path.parent, name) for name in _includes(xml_path)]
    while todo:
        here, name = todo.pop()
        if name in found:
            continue
        for candidate in (here / name, _PYMAVLINK_V20 / name):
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
    for name, path in sorted(_include_closure(xml_path).items()):
        h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def generate(out_dir: Path, xml_path: Path = XML_PATH) -> Path:
    """Generate the Python module for ``xml_path`` into ``out_dir`` (created if needed) with
    pymavlink's mavgen (Python3, wire protocol 2.0, schema validation with strict units).

    The XML and every file it includes are copied to ``out_dir/xml/`` first, so that the
    ``<include>`` elements resolve. Returns the path of ``out_dir/quadftc_mavlink.py``. Not atomic:
    use :func:`dialect` (which caches atomically) unless you want a private copy.
    """
    from pymavlink.generator import mavgen

    out_dir = Path(out_dir)
    xml_dir = out_dir / "xml"
    xml_dir.mkdir(parents=True, exist_ok=True)
    for name, path in _include_closure(xml_path).items():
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


def _ensure_generated(xml_path: Path = XML_PATH) -> Path:
    """Path of the cached generated module, generating it (atomically) if needed."""
    digest = dialect_hash(xml_path)
    roots = [cache_root()]
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    roots.append(Path(tempfile.gettempdir()) / f"quadftc-{uid}")
    last_error: OSError | None = None
    for root in roots:
        final = root / "mavlink" / digest
        py = final / f"{MODULE_NAME}.py"
        if py.is_file():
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


def _load(py: Path) -> ModuleType:
    """Import the generated module under :data:`MODULE_NAME` and register it as pymavlink's
    ``dialects.v20.quadftc`` so that ``mavutil.set_dialect("quadftc")`` finds it."""
    mod = sys.modules.get(MODULE_NAME)
    if mod is None or Path(getattr(mod, "__file__", "")).resolve() != py.resolve():
        spec = importlib.util.spec_from_file_location(MODULE_NAME, py)
        if spec is None or spec.loader is None:
            raise ImportError(f"cannot import the generated MAVLink module {py}")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[MODULE_NAME] = mod
        try:
            spec.loader.exec_module(mod)
        except BaseException:
            del sys.modules[MODULE_NAME]
            raise
    sys.modules[f"pymavlink.dialects.v20.{DIALECT_NAME}"] = mod
    setattr(pymavlink.dialects.v20, DIALECT_NAME, mod)
    return mod


MODULE_PATH: Path = _ensure_generated()
_mav: Any = _load(MODULE_PATH)
mavutil.set_dialect(DIALECT_NAME)

#: our messages: name -> id
MSG_IDS: dict[str, int] = {
    cls.msgname: msgid
    for msgid, cls in sorted(_mav.mavlink_map.items())
    if ID_RANGE[0] <= msgid <= ID_RANGE[1]
}
_CLASSES: dict[str, Any] = {cls.msgname: cls for cls in _mav.mavlink_map.values()}


def dialect() -> Any:
    """The generated pymavlink module of our dialect (common.xml + quadftc.xml, MAVLink 2)."""
    return _mav


def enum_codes(enum: str) -> dict[str, int]:
    """The entries of a dialect enum as ``{short lower-case name: value}``, in value order,
    without its ``..._NONE``/``..._ALL`` and ``..._ENUM_END`` entries: for QFTC_FAULT_TYPE,
    ``{"bias": 1, "loe": 2, ...}``. The dialect XML is the one place these codes are written."""
    out: dict[str, int] = {}
    prefix = enum + "_"
    for value, entry in sorted(_mav.enums[enum].items()):
        short = entry.name.removeprefix(prefix)
        if short not in ("NONE", "ALL", "ENUM_END"):
            out[short.lower()] = int(value)
    return out


def mavsdk_xml(xml_path: Path = XML_PATH) -> str:
    """Our XML without its ``<include>`` elements, for MAVSDK's ``MavlinkDirect.load_custom_xml``
    (MAVSDK already knows common.xml and cannot resolve includes in an XML string)."""
    text = xml_path.read_text(encoding="utf-8")
    return re.sub(r"[ \t]*<include>[^<]*</include>[ \t]*\n?", "", text)


# ---- building messages -------------------------------------------------------------------------
_INT_TYPES = {"int8_t", "uint8_t", "int16_t", "uint16_t", "int32_t", "uint32_t", "int64_t"}
_INT_TYPES |= {"uint64_t", "uint8_t_mavlink_version"}


def make(name: str, /, *, defaults: bool = False, **fields: Any) -> Any:
    """Build a message of our dialect by name, e.g. ``make("QFTC_FAULT_ESTIMATE", time_usec=...,
    f_hat_a=array4, ...)``.

    Arrays may be numpy arrays or any sequence (they must have the field's length); ``char``
    fields take ``str`` (ASCII) or ``bytes``. With ``defaults=True`` missing fields are filled
    with 0 (integers), NaN (floats; MAVLink's "unused") or ``""`` (strings); otherwise every
    field must be given. Raises ``KeyError`` for an unknown message, ``TypeError`` for unknown or
    missing fields and ``ValueError`` for wrong array lengths.
    """
    cls = _CLASSES[name.upper()]
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    unknown = set(fields) - set(types)
    if unknown:
        raise TypeError(f"{cls.msgname} has no field(s) {sorted(unknown)}")
    kwargs: dict[str, Any] = {}
    for f in cls.fieldnames:
        ftype, n = types[f], lengths[f]
        if f not in fields:
            if not defaults:
                continue  # the constructor reports missing required fields
            if ftype == "char":
                kwargs[f] = b""
            else:
                fill: float | int = 0 if ftype in _INT_TYPES else math.nan
                kwargs[f] = [fill] * n if n else fill
            continue
        v = fields[f]
        if ftype == "char":
            kwargs[f] = v.encode("ascii", errors="replace") if isinstance(v, str) else bytes(v)
        elif n:
            seq = list(v)
            if len(seq) != n:
                raise ValueError(f"{cls.msgname}.{f} needs {n} values, got {len(seq)}")
            conv = int if ftype in _INT_TYPES else float
            kwargs[f] = [conv(x) for x in seq]
        else:
            kwargs[f] = int(v) if ftype in _INT_TYPES else float(v)
    return cls(**kwargs)


# ---- signing -----------------------------------------------------------------------------------
def signing_key_from_passphrase(passphrase: str) -> bytes:
    """32-byte signing key = sha256(passphrase), as MAVProxy's ``signing setup`` derives it."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def _now_signing_timestamp() -> int:
    """Current time as a MAVLink 2 signing timestamp [10 us since 2015-01-01 UTC]."""
    return max(0, int((time.time() - _SIGNING_EPOCH_UNIX_S) * 100_000))


class _Parser(_mav.MAVLink):  # type: ignore[misc, name-defined]
    """pymavlink's MAVLink class, with the reason for each rejected signature recorded and the
    signature verified *before* the timestamp is stored (pymavlink stores it first, so a forged
    packet with a far-future timestamp could lock a genuine stream out)."""

    def __init__(self, sysid: int, compid: int) -> None:
        super().__init__(None, sysid, compid)
        self.robust_parsing = True
        self.reject_reason: str | None = None

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        if key is None:  # pragma: no cover - only called with a key
            return False
        expected = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            self.reject_reason = "bad_signature"
            return False
        if not super().check_signature(msgbuf, srcSystem, srcComponent):
            self.reject_reason = "replay"  # timestamp not newer than the stream's last one
            return False
        return True


# ---- the codec ---------------------------------------------------------------------------------
class Codec:
    """MAVLink 2 encoder/decoder for one link end, with optional signing.

    Args:
        sysid, compid: our system and component ids (outgoing headers).
        signing_key: 32-byte secret key, or None for no signing. With a key every outgoing packet
            is signed, and incoming packets must carry a valid signature made with this key,
            except the message names in ``unsigned_allowed`` (default HEARTBEAT, as PX4). The key
            is kept only inside the parser and never appears in ``repr``, ``str`` or logs.
        link_id: signing link id (0..255) put into our signatures.
        unsigned_allowed: message names accepted without (or with a bad) signature.
        stream: False (default): each :meth:`parse` call holds whole packets (a UDP datagram or
            a Zenoh sample); bytes of an unfinished packet left at the end are counted in
            ``bad_frames`` and dropped. True: a byte stream (TCP, serial); an unfinished packet
            waits for the next call.
        timestamp_10us: initial signing timestamp [10 us since 2015-01-01 UTC]; default now.

    ``stats`` counts (all ints): ``encoded``, ``decoded`` (accepted), ``bad_crc``, ``bad_frames``
    (bad length or flags, truncated), ``garbage_bytes`` (bytes skipped looking for a packet
    start), ``unknown_ids``, ``unsigned_rejected``, ``bad_signature``, ``replay_rejected`` and
    ``mavlink1_rejected``. MAVLink 1 packets are framed (so the parser stays in sync) but always
    dropped: this link is MAVLink 2 only.
    """

    STAT_KEYS = (
        "encoded",
        "decoded",
        "bad_crc",
        "bad_frames",
        "garbage_bytes",
        "unknown_ids",
        "unsigned_rejected",
        "bad_signature",
        "replay_rejected",
        "mavlink1_rejected",
    )

    def __init__(
        self,
        sysid: int,
        compid: int,
        signing_key: bytes | None = None,
        link_id: int = 0,
        *,
        unsigned_allowed: Iterable[str] = frozenset({"HEARTBEAT"}),
        stream: bool = False,
        timestamp_10us: int | None = None,
    ) -> None:
        for label, v in (("sysid", sysid), ("compid", compid), ("link_id", link_id)):
            if not 0 <= int(v) <= 255:
                raise ValueError(f"{label} must be in 0..255, got {v}")
        self._p = _Parser(int(sysid), int(compid))
        self._stream = bool(stream)
        self.stats: dict[str, int] = dict.fromkeys(self.STAT_KEYS, 0)
        names = {n.upper() for n in unsigned_allowed}
        missing = names - set(_CLASSES)
        if missing:
            raise ValueError(f"unknown message name(s) in unsigned_allowed: {sorted(missing)}")
        self._unsigned_ids = frozenset(_CLASSES[n].id for n in names)
        if signing_key is not None:
            if not isinstance(signing_key, bytes | bytearray) or len(signing_key) != 32:
                raise ValueError(f"signing_key must be {_SIGNING_KEY_LEN} bytes")
            s = self._p.signing
            s.secret_key = bytes(signing_key)
            s.link_id = int(link_id)
            s.sign_outgoing = True
            s.timestamp = (
                _now_signing_timestamp() if timestamp_10us is None else int(timestamp_10us)
            )
            s.allow_unsigned_callback = self._allow_unsigned

    # -- properties
    @property
    def sysid(self) -> int:
        """Our system id."""
        return int(self._p.srcSystem)

    @property
    def compid(self) -> int:
        """Our component id."""
        return int(self._p.srcComponent)

    @property
    def signing(self) -> bool:
        """True when a signing key is set."""
        return self._p.signing.secret_key is not None

    @property
    def mav(self) -> Any:
        """The underlying pymavlink ``MAVLink`` object, for its ``*_encode`` helpers, e.g.
        ``codec.encode(codec.mav.heartbeat_encode(...))``. Do not call its ``send``."""
        return self._p

    def __repr__(self) -> str:
        return (
            f"Codec(sysid={self.sysid}, compid={self.compid}, "
            f"signing={'on' if self.signing else 'off'}, link_id={self._p.signing.link_id})"
        )

    __str__ = __repr__

    def _allow_unsigned(self, _mav: Any, msg_id: int) -> bool:
        if msg_id in self._unsigned_ids:
            self._p.reject_reason = None
            return True
        if self._p.reject_reason is None:
            self._p.reject_reason = "unsigned"
        return False

    # -- encoding
    def encode(self, msg: Any) -> bytes:
        """Pack a pymavlink message with our sysid/compid and the next sequence number (signed
        when a key is set). Raises ValueError if a field does not fit its type."""
        try:
            buf = msg.pack(self._p)
        except (struct.error, TypeError, IndexError) as e:
            raise ValueError(f"cannot encode {msg.get_type()}: {e}") from e
        self._p.seq = (self._p.seq + 1) % 256
        self.stats["encoded"] += 1
        return bytes(buf)

    # -- decoding
    def parse(self, data: bytes) -> list[Any]:
        """Feed bytes to the parser and return the accepted messages (never raises on bad input;
        see the class docstring for what is counted in ``stats``)."""
        out: list[Any] = []
        p = self._p
        chunk: bytes = bytes(data)
        while True:
            p.reject_reason = None
            try:
                m = p.parse_char(chunk)
            except Exception as e:  # pymavlink raised outside its robust path
                log.debug("MAVLink parser error: %s", e)
                self.stats["bad_frames"] += 1
                self._reset_parser()
                break
            chunk = b""
            if m is None:
                break
            self._classify(m, out)
        if not self._stream and p.buf_len() > 0:
            self.stats["bad_frames"] += 1  # an unfinished packet at the end of a datagram
            self._reset_parser()
        return out

    def _classify(self, m: Any, out: list[Any]) -> None:
        st = self.stats
        if isinstance(m, _mav.MAVLink_bad_data):
            reason = str(getattr(m, "reason", ""))
            if reason.startswith("Bad prefix"):
                st["garbage_bytes"] += len(m.data)
            elif "CRC" in reason:
                st["bad_crc"] += 1
            elif "signature" in reason.lower():
                key = {
                    "unsigned": "unsigned_rejected",
                    "replay": "replay_rejected",
                    "bad_signature": "bad_signature",
                }.get(self._p.reject_reason or "", "unsigned_rejected")
                st[key] += 1
            else:
                st["bad_frames"] += 1
            return
        if isinstance(m, _mav.MAVLink_unknown):
            st["unknown_ids"] += 1
            return
        buf = m.get_msgbuf()
        if buf and buf[0] == _MAGIC_V1:
            st["mavlink1_rejected"] += 1
            return
        st["decoded"] += 1
        out.append(m)

    def _reset_parser(self) -> None:
        p = self._p
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = _mav.HEADER_LEN_V1 + 2
        p.have_prefix_error = False


# ---- framing and .tlog -------------------------------------------------------------------------
def _frame_len(data: bytes | bytearray, i: int) -> int | None:
    """Length of the packet starting at ``data[i]`` from its header, or None if not a start."""
    if i + 3 > len(data):
        return None
    magic = data[i]
    if magic == _MAGIC_V2:
        n = 10 + data[i + 1] + 2
        if data[i + 2] & 0x01:
            n += _SIGNATURE_LEN
        return n
    if magic == _MAGIC_V1:
        return 6 + data[i + 1] + 2
    return None


def split_frames(data: bytes) -> list[bytes]:
    """Split back-to-back MAVLink packets by their headers (no CRC check). Raises ValueError if
    ``data`` is not a whole number of packets."""
    frames: list[bytes] = []
    i = 0
    while i < len(data):
        n = _frame_len(data, i)
        if n is None or i + n > len(data):
            raise ValueError(f"not a whole MAVLink packet at byte {i} of {len(data)}")
        frames.append(bytes(data[i : i + n]))
        i += n
    return frames


def tlog_write(fh: BinaryIO, data: bytes, t_unix_s: float) -> int:
    """Append ``.tlog`` records: for each packet in ``data``, a uint64 big-endian timestamp [us
    since the Unix epoch] followed by the raw packet (QGroundControl's and pymavlink's format).

    ``data`` is one packet (as :meth:`Codec.encode` returns, or ``msg.get_msgbuf()``) or several
    back to back; they get the same timestamp. Returns the number of records written. Raises
    ValueError for a negative or non-finite time or bytes that are not whole packets.
    """
    if not math.isfinite(t_unix_s) or t_unix_s < 0:
        raise ValueError(f"t_unix_s must be a finite time >= 0 s, got {t_unix_s}")
    stamp = struct.pack(">Q", int(round(t_unix_s * 1e6)))
    frames = split_frames(data)
    fh.write(b"".join(stamp + f for f in frames))
    return len(frames)


def tlog_read(fh: BinaryIO) -> Iterator[tuple[float, bytes]]:
    """Read ``.tlog`` records: yields ``(t_unix_s, raw_packet)`` until the end of the file or a
    truncated/garbled record."""
    while True:
        head = fh.read(11)
        if len(head) < 11:
            return
        (t_us,) = struct.unpack(">Q", head[:8])
        n = _frame_len(head, 8)
        if n is None:
            return
        rest = fh.read(n - 3)
        if len(rest) < n - 3:
            return
        yield t_us * 1e-6, head[8:] + rest


# ---- command line ------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    """``python -m link.mavlink {info | xml [--mavsdk] | dump FILE.tlog [mavlogdump args]}``."""
    import argparse
    import runpy

    ap = argparse.ArgumentParser(prog="python -m link.mavlink", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("info", help="print the generated module's path and our message ids")
    p_xml = sub.add_parser("xml", help="print our dialect XML")
    p_xml.add_argument("--mavsdk", action="store_true", help="without <include> (for MAVSDK)")
    p_dump = sub.add_parser("dump", help="run pymavlink's mavlogdump with our dialect")
    p_dump.add_argument("args", nargs=argparse.REMAINDER, help="mavlogdump arguments")
    a = ap.parse_args(argv)
    if a.cmd == "info":
        print(f"xml:       {XML_PATH}")
        print(f"module:    {MODULE_PATH}")
        print(f"pymavlink: {pymavlink.__version__}")
        for name, msgid in MSG_IDS.items():
            print(f"{msgid:6d}  {name}  (CRC_EXTRA {_CLASSES[name].crc_extra})")
        return 0
    if a.cmd == "xml":
        sys.stdout.write(mavsdk_xml() if a.mavsdk else XML_PATH.read_text(encoding="utf-8"))
        return 0
    tool = Path(mavutil.__file__).resolve().parent / "tools" / "mavlogdump.py"
    sys.argv = [str(tool), "--dialect", DIALECT_NAME, *a.args]
    try:
        runpy.run_path(str(tool), run_name="__main__")
    except SystemExit as e:
        return int(e.code or 0) if not isinstance(e.code, str) else 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
