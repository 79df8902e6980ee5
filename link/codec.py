"""The MAVLink 2 codec of one link end: encoding with our ids, robust parsing, signing.

:class:`Codec` wraps pymavlink's parser for our dialect, counts what it rejects and signs and
verifies packets when given a key (docs/mavlink.md, "Signing").
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import struct
import time
from collections.abc import Iterable
from typing import Any

from fastcrc.crc16 import mcrf4xx

from link.dialect import MESSAGE_CLASSES, dialect
from link.tlog import MAGIC_V1

log = logging.getLogger(__name__)

_generated = dialect()
# signing: timestamps are in units of 10 us since 2015-01-01T00:00:00Z (MAVLink 2 spec)
_SIGNING_EPOCH_UNIX_S = 1420070400.0
_SIGNING_KEY_LEN = 32


# ---- signing -----------------------------------------------------------------------------------
def signing_key_from_passphrase(passphrase: str) -> bytes:
    """32-byte signing key = sha256(passphrase), as MAVProxy's ``signing setup`` derives it."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def _now_signing_timestamp() -> int:
    """Current time as a MAVLink 2 signing timestamp [10 us since 2015-01-01 UTC]."""
    return max(0, int((time.time() - _SIGNING_EPOCH_UNIX_S) * 100_000))


_CRC = struct.Struct("<H")
_CRC_EXTRA_BYTE = [bytes([b]) for b in range(256)]


class _Parser(_generated.MAVLink):  # type: ignore[misc, name-defined]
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


# ---- packed payloads ---------------------------------------------------------------------------
_HEADER = struct.Struct("<BBBBBBBHB")
_SIGN_TAIL = struct.Struct("<BQ")
_IFLAG_SIGNED = 0x01


class Payload:
    """A message already packed: its class (a pymavlink message class of our dialect) and its
    payload, the fields in wire order with MAVLink 2's trailing zero bytes cut off (at least one
    byte kept). :meth:`Codec.encode` frames it, signed or not, into the same bytes as a pack of
    the message itself; a sender that packs many vehicles' payloads at once (the swarm's
    telemetry) so skips a message object per vehicle."""

    __slots__ = ("cls", "payload")

    def __init__(self, cls: Any, payload: bytes) -> None:
        self.cls = cls
        self.payload = payload

    def get_msgId(self) -> int:
        """The message id (pymavlink's name for it, which every sender reads)."""
        return int(self.cls.id)

    def get_type(self) -> str:
        """The message name."""
        return str(self.cls.msgname)

    def __repr__(self) -> str:
        return f"Payload({self.get_type()}, {len(self.payload)} bytes)"


def trimmed(payload: bytes) -> bytes:
    """A payload with MAVLink 2's trailing zero bytes cut off (at least one byte kept)."""
    return payload.rstrip(b"\0") or payload[:1]


#: message class -> (the position in its constructor's arguments, the array length or 0) of each
#: field in wire order
_WIRE_ORDER: dict[Any, tuple[tuple[int, int], ...]] = {}


def pack_payload(cls: Any, fields: tuple | list) -> Payload:
    """The :class:`Payload` of a message of class ``cls`` from its fields in the constructor's
    order (``cls(*fields)`` builds the same message), packed by the class's own ``struct``
    format without a message object. Raises ``struct.error`` or OverflowError where a field does
    not fit its wire type, as packing the message does."""
    order = _WIRE_ORDER.get(cls)
    if order is None:
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        position = {name: i for i, name in enumerate(cls.fieldnames)}
        order = _WIRE_ORDER[cls] = tuple(  # a char array is packed whole, as bytes
            (position[name], 0 if types[name] == "char" else lengths[name])
            for name in cls.ordered_fieldnames
        )
    flat: list[Any] = []
    for i, n in order:
        if n:
            flat.extend(fields[i][:n])
        else:
            flat.append(fields[i])
    return Payload(cls, trimmed(cls.unpacker.pack(*flat)))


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
        accept_mavlink1: also accept MAVLink 1 packets on input (a vehicle does, as PX4 does:
            QGroundControl falls back to MAVLink 1 when a vehicle does not answer its protocol
            request); see below.

    ``stats`` counts (all ints): ``encoded``, ``decoded`` (accepted), ``bad_crc``, ``bad_frames``
    (bad length or flags, truncated), ``garbage_bytes`` (bytes skipped looking for a packet
    start), ``unknown_ids``, ``unsigned_rejected``, ``bad_signature``, ``replay_rejected`` and
    ``mavlink1_rejected``; ``mavlink1_accepted`` counts the MAVLink 1 packets among ``decoded``.
    MAVLink 1 packets are always framed (so the parser stays in sync); they are dropped unless
    ``accept_mavlink1`` is set, and even then, with a signing key, only the ``unsigned_allowed``
    messages (MAVLink 1 cannot be signed). We always send MAVLink 2.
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
        "mavlink1_accepted",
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
        accept_mavlink1: bool = False,
    ) -> None:
        for label, v in (("sysid", sysid), ("compid", compid), ("link_id", link_id)):
            if not 0 <= int(v) <= 255:
                raise ValueError(f"{label} must be in 0..255, got {v}")
        self._p = _Parser(int(sysid), int(compid))
        self._stream = bool(stream)
        self._accept_v1 = bool(accept_mavlink1)
        self.stats: dict[str, int] = dict.fromkeys(self.STAT_KEYS, 0)
        names = {n.upper() for n in unsigned_allowed}
        missing = names - set(MESSAGE_CLASSES)
        if missing:
            raise ValueError(f"unknown message name(s) in unsigned_allowed: {sorted(missing)}")
        self._unsigned_ids = frozenset(MESSAGE_CLASSES[n].id for n in names)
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
        when a key is set). Raises ValueError if a field does not fit its type.

        Unsigned, the frame is kept on the message: another codec of the same sysid and compid
        (a vehicle's other link) then reuses its payload, setting only its own sequence number
        and checksum, the same bytes as a pack of its own at a fraction of the cost. So a message
        must not be changed once encoded: build a new one (the telemetry builds each anew)."""
        p = self._p
        if type(msg) is Payload:
            return self._frame(msg)
        unsigned = p.signing.secret_key is None
        kept = getattr(msg, "_quadftc_frame", None) if unsigned else None
        if kept is not None and kept[5] == p.srcSystem and kept[6] == p.srcComponent:
            buf = bytearray(kept)
            buf[4] = p.seq
            # MAVLink's X.25 checksum (CRC-16/MCRF4XX) over the frame after its magic byte,
            # then the message's CRC_EXTRA: one C call, pymavlink's own checksum
            crc = mcrf4xx(buf[1:-2])
            buf[-2:] = _CRC.pack(mcrf4xx(_CRC_EXTRA_BYTE[msg.crc_extra], crc))
        else:
            try:
                buf = msg.pack(p)
            except (struct.error, TypeError, IndexError) as e:
                raise ValueError(f"cannot encode {msg.get_type()}: {e}") from e
            if unsigned:
                msg._quadftc_frame = bytes(buf)
        p.seq = (p.seq + 1) % 256
        self.stats["encoded"] += 1
        return bytes(buf)

    def _frame(self, packed: Payload) -> bytes:
        """Frame a packed payload with our ids and the next sequence number (signed when a key
        is set), as pymavlink's ``MAVLink_message.pack`` frames a message."""
        p = self._p
        signing = p.signing
        mid = packed.cls.id
        payload = packed.payload
        buf = _HEADER.pack(
            253,
            len(payload),
            _IFLAG_SIGNED if signing.sign_outgoing else 0,
            0,
            p.seq,
            p.srcSystem,
            p.srcComponent,
            mid & 0xFFFF,
            mid >> 16,
        )
        buf += payload
        crc = mcrf4xx(_CRC_EXTRA_BYTE[packed.cls.crc_extra], mcrf4xx(buf[1:]))
        buf += _CRC.pack(crc)
        if signing.sign_outgoing:
            buf += _SIGN_TAIL.pack(signing.link_id, signing.timestamp)[:7]
            buf += hashlib.sha256(bytes(signing.secret_key) + buf).digest()[:6]
            signing.timestamp += 1
        p.seq = (p.seq + 1) % 256
        self.stats["encoded"] += 1
        return buf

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
        if isinstance(m, _generated.MAVLink_bad_data):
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
        if isinstance(m, _generated.MAVLink_unknown):
            st["unknown_ids"] += 1
            return
        buf = m.get_msgbuf()
        if buf and buf[0] == MAGIC_V1:
            if not self._accept_v1 or (self.signing and m.get_msgId() not in self._unsigned_ids):
                st["mavlink1_rejected"] += 1
                return
            st["mavlink1_accepted"] += 1
        st["decoded"] += 1
        out.append(m)

    def _reset_parser(self) -> None:
        p = self._p
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = _generated.HEADER_LEN_V1 + 2
        p.have_prefix_error = False
