"""Tests for the dialect (generation and caching), the codec, signing and .tlog records."""

from __future__ import annotations

import importlib.util
import math
import os
import re
import struct
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil

from link.codec import Codec, Payload, _now_signing_timestamp, signing_key_from_passphrase, trimmed
from link.dialect import (
    DIALECT_NAME,
    ID_RANGE,
    MESSAGE_CLASSES,
    MODULE_PATH,
    MSG_IDS,
    XML_PATH,
    dialect,
    make,
    mavsdk_xml,
)
from link.dialect.generate import dialect_hash, generate
from link.tlog import tlog_read, tlog_write

REPO = Path(__file__).resolve().parents[1]
KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
mav = dialect()

EXPECTED = {
    "QFTC_FAULT_ESTIMATE": 54000,
    "QFTC_FAULT_TRUTH": 54001,
    "QFTC_FAULT_INJECT": 54002,
    "QFTC_FAULT_CLEAR": 54003,
    "QFTC_FAULT_ACK": 54004,
    "QFTC_FAULT_STATUS": 54005,
    "QFTC_CONTROLLER_STATE": 54006,
    "QFTC_LOOP_STATS": 54007,
    "QFTC_SCENARIO_CHUNK": 54008,
    "QFTC_RUN_STATUS": 54009,
}


def _heartbeat():
    return mav.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3)


def _command_long():
    return mav.MAVLink_command_long_message(1, 1, 400, 0, 1, *([math.nan] * 6))


# ---- the dialect -------------------------------------------------------------------------------
def test_ids_match_the_xml_and_the_private_range():
    assert MSG_IDS == EXPECTED
    root = ET.parse(XML_PATH).getroot()
    xml_ids = {m.get("name"): int(m.get("id")) for m in root.iter("message")}
    assert xml_ids == EXPECTED
    assert all(ID_RANGE[0] <= i <= ID_RANGE[1] for i in MSG_IDS.values())


def test_no_bundled_dialect_uses_our_range():
    bundled = Path(mavutil.__file__).resolve().parent / "dialects"
    files = list(bundled.glob("v*/*.xml"))
    assert files
    for f in files:
        ids = [int(i) for i in re.findall(r'<message\s+id="(\d+)"', f.read_text("utf-8"))]
        assert not [i for i in ids if ID_RANGE[0] <= i <= ID_RANGE[1]], f.name


def test_every_message_and_field_has_a_description():
    root = ET.parse(XML_PATH).getroot()
    for m in root.iter("message"):
        assert (m.findtext("description") or "").strip(), m.get("name")
        for f in m.iter("field"):
            assert (f.text or "").strip(), (m.get("name"), f.get("name"))
    for e in root.iter("enum"):
        for entry in e.iter("entry"):
            assert entry.get("value") is not None
            assert (entry.findtext("description") or "").strip(), entry.get("name")


def test_enums_are_exposed():
    assert mav.QFTC_FAULT_TYPE_BIAS == 1
    assert mav.QFTC_FAULT_TYPE_NOISE == 7
    assert mav.QFTC_FAULT_UNITS_INPUT == 1
    assert mav.QFTC_FAULT_RESULT_DENIED == 2
    assert mav.QFTC_FAULT_RESULT_UNSUPPORTED == 3
    assert mav.QFTC_FAULT_CHANNEL_ALL == 255


def test_generated_module_is_mavlink2_and_is_mavutils_dialect():
    assert mav.WIRE_PROTOCOL_VERSION == "2.0"
    assert os.environ.get("MAVLINK20") == "1"
    assert mavutil.mavlink is mav
    assert sys.modules["pymavlink.dialects.v20.quadftc"] is mav
    mavutil.set_dialect(DIALECT_NAME)  # importable by name: no regeneration attempt
    assert mavutil.mavlink is mav
    assert MODULE_PATH.parent.name == dialect_hash()


def test_regenerated_module_matches_the_cached_one(tmp_path):
    py = generate(tmp_path / "gen")
    spec = importlib.util.spec_from_file_location("quadftc_mavlink_regen_test", py)
    fresh = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fresh)
    ours = {i: (c.msgname, c.crc_extra) for i, c in mav.mavlink_map.items()}
    theirs = {i: (c.msgname, c.crc_extra) for i, c in fresh.mavlink_map.items()}
    assert ours == theirs
    assert py.read_bytes() == MODULE_PATH.read_bytes()


def test_hash_changes_with_the_xml(tmp_path):
    xml = tmp_path / "quadftc.xml"
    text = XML_PATH.read_text("utf-8")
    xml.write_text(text)
    assert dialect_hash(xml) == dialect_hash()
    xml.write_text(text.replace('name="rtf"', 'name="rtf2"'))
    assert dialect_hash(xml) != dialect_hash()


def test_two_processes_generating_at_once(tmp_path):
    env = dict(os.environ, QUADFTC_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(REPO))
    code = "import link.dialect as m; print(m.MODULE_PATH); print(len(m.MSG_IDS))"
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=60) for p in procs]
    for p, (_out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err.decode()
    paths = {o.decode().split()[0] for o, _ in outs}
    assert len(paths) == 1
    assert {o.decode().split()[1] for o, _ in outs} == {str(len(EXPECTED))}
    entries = list((tmp_path / "cache" / "mavlink").iterdir())
    assert [e.name for e in entries] == [dialect_hash()]  # no temporary leftovers


def test_generated_module_is_byte_compiled_where_python_writes_no_bytecode(tmp_path):
    """With PYTHONDONTWRITEBYTECODE (as on many CI runners) the import writes no .pyc: the
    generation writes it, so later processes load the 1.9 MB module without compiling it; its
    code names the final path (not the temporary folder it was generated in)."""
    env = dict(
        os.environ,
        QUADFTC_CACHE_DIR=str(tmp_path / "cache"),
        PYTHONPATH=str(REPO),
        PYTHONDONTWRITEBYTECODE="1",
    )
    code = "import link.dialect as m; print(m.MODULE_PATH); print(m.dialect().__spec__.cached)"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, timeout=60)
    assert r.returncode == 0, r.stderr.decode()
    py, pyc = r.stdout.decode().split()
    assert Path(pyc).is_file() and Path(pyc).parent == Path(py).parent / "__pycache__"
    data = Path(pyc).read_bytes()
    assert py.encode() in data and b".tmp-" not in data
    Path(pyc).unlink()  # a cache generated before this: compiled at the next import
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, timeout=60)
    assert r.returncode == 0 and Path(pyc).is_file(), r.stderr.decode()


def test_unwritable_cache_falls_back_to_temp(tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    env = dict(
        os.environ, QUADFTC_CACHE_DIR=str(blocker), TMPDIR=str(tmp_path), PYTHONPATH=str(REPO)
    )
    code = "import link.dialect as m; print(m.MODULE_PATH)"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, timeout=60)
    assert r.returncode == 0, r.stderr.decode()
    assert r.stdout.decode().strip().startswith(str(tmp_path / "quadftc-"))


def test_mavutil_imported_first_still_gets_our_dialect():
    code = (
        "from pymavlink import mavutil\n"
        "import link.dialect as m\n"
        "assert mavutil.mavlink is m.dialect() and mavutil.mavlink20()\n"
        "c = mavutil.mavlink_connection('udpout:127.0.0.1:9')\n"
        "assert c.mav.__class__.__module__ == 'quadftc_mavlink'\n"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("MAVLINK20", None)
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, timeout=60)
    assert r.returncode == 0, r.stderr.decode()


def test_mavsdk_xml_has_no_include_and_all_messages():
    text = mavsdk_xml()
    root = ET.fromstring(text)
    assert root.findall("include") == []
    assert {m.get("name") for m in root.iter("message")} == set(EXPECTED)


def test_docs_list_every_message_field_and_enum_entry():
    doc = (REPO / "docs" / "mavlink.md").read_text("utf-8")
    root = ET.parse(XML_PATH).getroot()
    for m in root.iter("message"):
        assert f"### {m.get('name')} ({m.get('id')})" in doc
        for f in m.iter("field"):
            assert f"`{f.get('name')}`" in doc, (m.get("name"), f.get("name"))
    for entry in root.iter("entry"):
        assert f"`{entry.get('name')}`" in doc


# ---- encode / parse ----------------------------------------------------------------------------
def _random_fields(name: str, rng: np.random.Generator) -> dict:
    cls = mav.mavlink_map[MSG_IDS[name]]
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    out = {}
    for f in cls.fieldnames:
        t, n = types[f], lengths[f]
        if t == "char":
            out[f] = "fault ok " * 3
        elif t == "float":
            v = rng.normal(size=n or 1).astype(np.float32)
            out[f] = v if n else float(v[0])
        else:
            bits = {"uint8_t": 8, "uint16_t": 16, "uint32_t": 32, "uint64_t": 62}[t]
            v = rng.integers(1, 2**bits - 1, size=n or 1)
            out[f] = [int(x) for x in v] if n else int(v[0])
    return out


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_round_trip_every_quadftc_message(name):
    rng = np.random.default_rng(MSG_IDS[name])
    fields = _random_fields(name, rng)
    tx, rx = Codec(1, 1), Codec(255, 190)
    data = tx.encode(make(name, **fields))
    msgs = rx.parse(data)
    assert len(msgs) == 1 and rx.stats["decoded"] == 1
    m = msgs[0]
    assert m.get_type() == name
    assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
    for f, v in fields.items():
        got = getattr(m, f)
        if isinstance(v, str):
            assert got == v
        else:
            np.testing.assert_array_equal(np.asarray(got, dtype=float), np.asarray(v, dtype=float))


def test_nan_and_inf_survive():
    msg = make("QFTC_FAULT_INJECT", defaults=True, channel=4, fault_type=1, value=0.5)
    msg.duration_s = math.inf
    (m,) = Codec(255, 190).parse(Codec(1, 1).encode(msg))
    assert math.isnan(m.start_s) and math.isinf(m.duration_s) and m.value == 0.5
    assert m.channel == 4 and m.units == 0


def test_make_validates():
    with pytest.raises(ValueError):
        make("QFTC_FAULT_ESTIMATE", time_usec=1, f_hat_a=[0.0] * 3, f_hat_s=[0] * 6,
             fdot_hat_a=[0] * 4, fdot_hat_s=[0] * 6)  # fmt: skip
    with pytest.raises(TypeError):
        make("QFTC_FAULT_CLEAR", defaults=True, nonsense=1)
    with pytest.raises(TypeError):
        make("QFTC_FAULT_CLEAR", channel=1)  # missing fields
    with pytest.raises(KeyError):
        make("NO_SUCH_MESSAGE")
    with pytest.raises(ValueError):
        Codec(1, 1).encode(make("QFTC_FAULT_CLEAR", defaults=True, channel=300))


def test_sequence_numbers_and_ids():
    tx, rx = Codec(7, 42), Codec(1, 1)
    seqs = [rx.parse(tx.encode(_heartbeat()))[0].get_seq() for _ in range(300)]
    assert seqs[:3] == [0, 1, 2] and seqs[256] == 0
    assert tx.stats["encoded"] == 300
    assert repr(tx).startswith("Codec(sysid=7, compid=42")


def test_several_messages_in_one_datagram():
    tx, rx = Codec(1, 1), Codec(255, 190)
    data = tx.encode(_heartbeat()) + tx.encode(_command_long()) + tx.encode(_heartbeat())
    assert [m.get_type() for m in rx.parse(data)] == ["HEARTBEAT", "COMMAND_LONG", "HEARTBEAT"]


# ---- bad input ---------------------------------------------------------------------------------
def test_garbage_before_a_packet_is_skipped_and_counted():
    rx = Codec(255, 190)
    good = Codec(1, 1).encode(_heartbeat())
    msgs = rx.parse(b"\x00\x01hello" + good)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert rx.stats["garbage_bytes"] == 7


def test_truncated_packet_in_a_datagram():
    rx = Codec(255, 190)
    good = Codec(1, 1).encode(_command_long())
    assert rx.parse(good[:-5]) == []
    assert rx.stats["bad_frames"] == 1
    # the parser is clean again for the next datagram
    assert [m.get_type() for m in rx.parse(good)] == ["COMMAND_LONG"]


def test_stream_mode_joins_split_packets():
    rx = Codec(255, 190, stream=True)
    good = Codec(1, 1).encode(_command_long())
    assert rx.parse(good[:9]) == []
    assert [m.get_type() for m in rx.parse(good[9:])] == ["COMMAND_LONG"]
    assert rx.stats["bad_frames"] == 0


def test_bad_crc_is_counted():
    rx = Codec(255, 190)
    bad = bytearray(Codec(1, 1).encode(_command_long()))
    bad[12] ^= 0xFF
    assert rx.parse(bytes(bad)) == []
    assert rx.stats["bad_crc"] == 1


def _v2_frame(msgid: int, payload: bytes, seq: int = 0) -> bytes:
    hdr = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, 1, 1, msgid & 0xFFFF, msgid >> 16
    )
    return hdr + payload + b"\x00\x00"  # CRC cannot be checked for an unknown id


def test_unknown_id_is_counted():
    rx = Codec(255, 190)
    assert rx.parse(_v2_frame(54049, b"\x01\x02\x03")) == []
    assert rx.stats["unknown_ids"] == 1


def test_bad_incompat_flags_are_counted():
    rx = Codec(255, 190)
    good = bytearray(Codec(1, 1).encode(_heartbeat()))
    good[2] = 0x02  # an incompatibility flag we do not know
    assert rx.parse(bytes(good)) == []
    assert rx.stats["bad_frames"] == 1


def test_mavlink1_packets_are_dropped():
    """MAVLink 2 only: MAVLink 1 packets are framed, then dropped and counted."""
    rx = Codec(255, 190)
    v1 = _heartbeat().pack(mav.MAVLink(None, 1, 1), force_mavlink1=True)
    assert v1[0] == 0xFE
    good = Codec(1, 1).encode(_heartbeat())
    msgs = rx.parse(v1 + good)
    assert len(msgs) == 1 and msgs[0].get_msgbuf()[0] == 0xFD
    assert rx.stats["mavlink1_rejected"] == 1


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400), st.booleans(), st.booleans())
def test_random_bytes_never_raise(data, stream, keyed):
    rx = Codec(255, 190, signing_key=KEY if keyed else None, stream=stream)
    good = Codec(1, 1, signing_key=KEY if keyed else None).encode(_heartbeat())
    out = rx.parse(data)
    out += rx.parse(data + good)
    assert all(m.get_type() != "BAD_DATA" for m in out)
    assert all(v >= 0 for v in rx.stats.values())


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 200), st.integers(0, 255))
def test_corrupted_packets_never_raise(pos, value):
    good = bytearray(Codec(1, 1).encode(make("QFTC_FAULT_ACK", defaults=True, reason="x" * 40)))
    good[pos % len(good)] = value
    rx = Codec(255, 190)
    rx.parse(bytes(good))
    rx.parse(bytes(good[: pos % len(good)]))


# ---- signing -----------------------------------------------------------------------------------
def test_unsigned_command_rejected_signed_accepted():
    vehicle = Codec(1, 1, signing_key=KEY)
    assert vehicle.parse(Codec(255, 190).encode(_command_long())) == []
    assert vehicle.stats["unsigned_rejected"] == 1
    gcs = Codec(255, 190, signing_key=KEY)
    (m,) = vehicle.parse(gcs.encode(_command_long()))
    assert m.get_type() == "COMMAND_LONG" and m._signed
    assert vehicle.stats["decoded"] == 1


def test_wrong_key_rejected():
    vehicle = Codec(1, 1, signing_key=KEY)
    assert vehicle.parse(Codec(255, 190, signing_key=OTHER_KEY).encode(_command_long())) == []
    assert vehicle.stats["bad_signature"] == 1
    assert vehicle.stats["replay_rejected"] == 0


def test_replayed_packet_rejected():
    vehicle = Codec(1, 1, signing_key=KEY)
    data = Codec(255, 190, signing_key=KEY).encode(_command_long())
    assert len(vehicle.parse(data)) == 1
    assert vehicle.parse(data) == []
    assert vehicle.stats["replay_rejected"] == 1


def test_old_timestamp_on_a_new_stream_rejected():
    vehicle = Codec(1, 1, signing_key=KEY)
    now = _now_signing_timestamp()
    stale = Codec(255, 190, signing_key=KEY, timestamp_10us=now - 120 * 100_000)  # 2 min old
    assert vehicle.parse(stale.encode(_command_long())) == []
    assert vehicle.stats["replay_rejected"] == 1
    fresh = Codec(255, 190, signing_key=KEY)
    assert len(vehicle.parse(fresh.encode(_command_long()))) == 1


def test_forged_future_timestamp_does_not_lock_out_the_real_sender():
    vehicle = Codec(1, 1, signing_key=KEY)
    future = _now_signing_timestamp() + 10**12
    forger = Codec(255, 190, signing_key=OTHER_KEY, timestamp_10us=future)
    assert vehicle.parse(forger.encode(_command_long())) == []
    assert len(vehicle.parse(Codec(255, 190, signing_key=KEY).encode(_command_long()))) == 1


def test_unsigned_heartbeat_accepted():
    vehicle = Codec(1, 1, signing_key=KEY)
    (m,) = vehicle.parse(Codec(255, 190).encode(_heartbeat()))
    assert m.get_type() == "HEARTBEAT"
    strict = Codec(1, 1, signing_key=KEY, unsigned_allowed=())
    assert strict.parse(Codec(255, 190).encode(_heartbeat())) == []
    assert strict.stats["unsigned_rejected"] == 1


def test_signed_packets_carry_the_signature_and_link_id():
    data = Codec(1, 1, signing_key=KEY, link_id=9).encode(_heartbeat())
    assert data[2] & 0x01 and data[-13] == 9
    # a codec without a key accepts signed packets (it ignores the signature)
    assert len(Codec(255, 190).parse(data)) == 1


def test_key_is_never_shown():
    c = Codec(1, 1, signing_key=KEY)
    for text in (repr(c), str(c), repr(c.stats)):
        assert KEY.hex() not in text and repr(KEY) not in text and "secret" not in text
    assert c.signing and "signing=on" in repr(c)
    with pytest.raises(ValueError) as e:
        Codec(1, 1, signing_key=b"short key")
    assert "short key" not in str(e.value)


def test_passphrase_key():
    k = signing_key_from_passphrase("quadftc")
    assert len(k) == 32 and k == signing_key_from_passphrase("quadftc")


# ---- .tlog -------------------------------------------------------------------------------------
def _write_log(path: Path) -> list[float]:
    tx = Codec(1, 1)
    times = [1_700_000_000.0 + 0.25 * i for i in range(4)]
    with path.open("wb") as fh:
        tlog_write(fh, tx.encode(_heartbeat()), times[0])
        tlog_write(fh, tx.encode(make("QFTC_LOOP_STATS", defaults=True, rtf=1.0)), times[1])
        both = tx.encode(_heartbeat()) + tx.encode(make("QFTC_FAULT_ACK", defaults=True))
        assert tlog_write(fh, both, times[2]) == 2
    return times


def test_tlog_format_and_our_reader(tmp_path):
    path = tmp_path / "run.tlog"
    times = _write_log(path)
    raw = path.read_bytes()
    assert struct.unpack(">Q", raw[:8])[0] == int(times[0] * 1e6) and raw[8] == 0xFD
    recs = list(tlog_read(path.open("rb")))
    assert [round(t, 6) for t, _ in recs] == [times[0], times[1], times[2], times[2]]
    types = [m.get_type() for _, f in recs for m in Codec(255, 190).parse(f)]
    assert types == ["HEARTBEAT", "QFTC_LOOP_STATS", "HEARTBEAT", "QFTC_FAULT_ACK"]
    with pytest.raises(ValueError):
        tlog_write(path.open("ab"), b"\xfd\x09garbage", times[0])
    with pytest.raises(ValueError):
        tlog_write(path.open("ab"), Codec(1, 1).encode(_heartbeat()), -1.0)


def test_tlog_is_read_by_mavutil(tmp_path):
    path = tmp_path / "run.tlog"
    times = _write_log(path)
    conn = mavutil.mavlink_connection(str(path))
    got = []
    while (m := conn.recv_match()) is not None:
        got.append((m.get_type(), round(m._timestamp, 6)))
    conn.close()
    assert got == [
        ("HEARTBEAT", times[0]),
        ("QFTC_LOOP_STATS", times[1]),
        ("HEARTBEAT", times[2]),
        ("QFTC_FAULT_ACK", times[2]),
    ]


def test_tlog_is_read_by_mavlogdump(tmp_path):
    path = tmp_path / "run.tlog"
    _write_log(path)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    tool = Path(mavutil.__file__).resolve().parent / "tools" / "mavlogdump.py"
    # stock mavlogdump, stock dialect: the common messages are read
    stock = subprocess.run(
        [sys.executable, str(tool), str(path)], env=env, capture_output=True, timeout=60
    )
    assert stock.returncode == 0, stock.stderr.decode()
    assert stock.stdout.decode().count("HEARTBEAT") == 2
    # through our wrapper, with our dialect: our messages too
    ours = subprocess.run(
        [sys.executable, "-m", "link.mavlink", "dump", str(path)],
        env=env,
        capture_output=True,
        timeout=60,
        cwd=str(REPO),
    )
    out = ours.stdout.decode()
    assert ours.returncode == 0, ours.stderr.decode()
    assert "QFTC_LOOP_STATS" in out and "QFTC_FAULT_ACK" in out and out.count("HEARTBEAT") == 2


def test_fault_enums_match_the_models_codes():
    """The dialect's QFTC_FAULT_TYPE / QFTC_FAULT_CHANNEL (where the ground station and the
    vehicle's node take their codes from) agree with the fault model's own codes."""
    from firmware_sim.model.faults import ACTUATOR_CHANNELS, KIND_CODES, SENSOR_CHANNELS
    from link.dialect import enum_codes

    assert enum_codes("QFTC_FAULT_TYPE") == KIND_CODES
    assert tuple(enum_codes("QFTC_FAULT_CHANNEL")) == ACTUATOR_CHANNELS + SENSOR_CHANNELS


@settings(max_examples=60, deadline=None)
@given(
    seqs=st.tuples(st.integers(0, 255), st.integers(0, 255)),
    fields=st.lists(st.floats(-1e6, 1e6, width=32), min_size=6, max_size=6),
    boot_ms=st.integers(0, 2**32 - 1),
)
def test_a_second_link_reusing_a_frame_sends_the_bytes_of_its_own_pack(seqs, fields, boot_ms):
    """A vehicle's two links encode one message: the second reuses the first's payload and
    sets its own sequence number and checksum, byte for byte what a pack of its own gives."""
    mav = dialect()
    first, second, alone = Codec(7, 1), Codec(7, 1), Codec(7, 1)
    first.mav.seq, (second.mav.seq, alone.mav.seq) = seqs[0], (seqs[1], seqs[1])
    msg = mav.MAVLink_attitude_message(boot_ms, *fields)
    first.encode(msg)
    shared = second.encode(msg)
    assert shared == alone.encode(mav.MAVLink_attitude_message(boot_ms, *fields))
    assert [m.get_type() for m in Codec(1, 1).parse(shared)] == ["ATTITUDE"]
    # another system's codec, or a signing one, packs its own
    other = Codec(8, 1)
    assert other.encode(msg)[5] == 8
    signed = Codec(7, 1, signing_key=bytes(32))
    assert len(signed.encode(msg)) == len(shared) + 13


@settings(max_examples=80, deadline=None)
@given(
    name=st.sampled_from(sorted(MESSAGE_CLASSES)),
    ids=st.tuples(st.integers(1, 255), st.integers(0, 255), st.integers(0, 255)),
    signed=st.booleans(),
    cut=st.integers(0, 300),
)
def test_a_packed_payload_frames_into_the_bytes_of_its_message(name, ids, signed, cut):
    """A :class:`Payload` (a message packed elsewhere, as the swarm packs its telemetry per
    batch) framed by a codec is byte for byte the frame of the message itself: header, sequence
    number, checksum and signature; also where the payload's trailing zero bytes were cut."""
    sysid, compid, seq = ids
    msg = make(name, defaults=True)
    key = bytes(range(32)) if signed else None
    theirs, ours = (Codec(sysid, compid, signing_key=key, timestamp_10us=99) for _ in range(2))
    theirs.mav.seq = ours.mav.seq = seq
    frame = theirs.encode(msg)
    payload = frame[10 : 10 + frame[1]]
    # a payload cut short of its zeros at random: the wire form of a message with those zeros
    raw = payload + bytes(max(0, cut - len(payload)))
    packed = Payload(MESSAGE_CLASSES[name], trimmed(raw))
    assert ours.encode(packed) == frame
    assert ours.mav.seq == theirs.mav.seq and ours.stats["encoded"] == 1
    if signed:
        assert ours.mav.signing.timestamp == theirs.mav.signing.timestamp
    (back,) = Codec(255, 190, signing_key=key, timestamp_10us=99).parse(frame)
    assert back.get_type() == name == packed.get_type() and packed.get_msgId() == msg.get_msgId()
