"""Fuzzing the vehicle's MAVLink input: the CI versions of ``benchmarks/fuzz.py``.

* a hypothesis test: valid frames of every message the vehicle handles, with any float32 (NaN,
  +-inf, denormals, extremes), any integer of the field's type and any target, through the real
  path (UDP on 127.0.0.1 -> ``node.poll()`` -> ``Codec.parse`` -> ``MavNode.handle``, then two
  ticks and ``node.emit()``);
* a short seeded coverage-guided run of the fuzzer (a few thousand inputs: structured, raw and
  mutated, kept when they reach new line arcs).

After every input the fuzzer's invariants hold (``Target.run``): nothing raised, the loop's
signals are finite (or the failsafe tripped), every parameter is within its spec, every fault
segment is within the parser's limits, every datagram was counted, and known-bad inputs were
refused and counted. The long run is ``python benchmarks/fuzz.py --seconds 300``.
"""

from __future__ import annotations

import importlib.util

import pytest
from benchmark_scripts import load_benchmark
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

fuzz = load_benchmark("fuzz")
inputs = load_benchmark("fuzzing.inputs")
tracing = load_benchmark("fuzzing.tracing")
Target = load_benchmark("fuzzing.target").Target


@pytest.fixture(scope="module")
def target():
    t = Target()
    yield t
    t.close()


F32 = st.floats(width=32, allow_nan=True, allow_infinity=True)


def _field(ftype: str, n: int, name: str, params: list[str]) -> st.SearchStrategy:
    if ftype == "char":
        return st.one_of(
            st.sampled_from([p.encode() for p in params]), st.binary(min_size=0, max_size=n)
        )
    if ftype in ("float", "double"):
        one = F32 if ftype == "float" else st.floats(allow_nan=True, allow_infinity=True)
    elif name == "target_system":
        one = st.sampled_from([1, 1, 1, 0, 2, 255])
    elif name == "target_component":
        one = st.sampled_from([1, 1, 0, 190])
    else:
        lo, hi = inputs.INT_RANGES[ftype]
        one = st.one_of(st.integers(lo, hi), st.integers(max(lo, -3), min(hi, 600)))
    return st.lists(one, min_size=n, max_size=n) if n else one


def message(name: str, params: list[str]) -> st.SearchStrategy:
    cls = inputs.CLASSES[name]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    fields = {
        f: _field(t, lengths[f], f, params)
        for f, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)
    }
    if name == "SETUP_SIGNING":  # a random key would lock the rest of the run out
        fields["secret_key"] = st.just([0] * 32)
    if name in ("COMMAND_LONG", "COMMAND_INT"):
        fields["command"] = st.one_of(st.sampled_from(inputs.KNOWN_COMMANDS), st.integers(0, 65535))
    if name == "PARAM_SET":
        fields["param_id"] = st.sampled_from([p.encode() for p in params])
    return st.builds(cls, **fields)


PARAMS = [s.name for s in __import__("firmware_sim.vehicle.params").vehicle.params.PARAMS]
ANY_MSG = st.one_of([message(n, PARAMS) for n in (*inputs.HANDLED, *inputs.UNHANDLED)])


# derandomize: CI explores the same examples every run (a failure reproduces on the next run);
# the long, randomised exploration is `python benchmarks/fuzz.py` (docs/reliability.md)
@settings(
    max_examples=1500,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(msgs=st.lists(ANY_MSG, min_size=1, max_size=4))
def test_any_handled_message_with_any_fields(target, msgs):
    problems = target.send(*msgs)
    assert problems == [], [m.get_type() for m in msgs]


@settings(
    max_examples=500,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(data=st.binary(min_size=0, max_size=600))
def test_any_bytes(target, data):
    assert target.run(inputs.Case(data, "hypothesis")) == []


def test_the_c_tracer_records_the_lines_the_python_tracer_does(tmp_path):
    """coverage.py's C tracer (the fuzzer's, installed with the test extra) is set up, and its
    packed arcs unpack to the lines the ``settrace`` tracer records for the same calls."""
    src = tmp_path / "probe_mod.py"
    src.write_text(
        "def f(x):\n    if x > 1:\n        y = 2\n    else:\n        y = 3\n"
        "    for _ in range(2):\n        y += 1\n    return y\n"
    )
    spec = importlib.util.spec_from_file_location("probe_mod", src)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    files = {str(src)}
    c_tracer = tracing.arc_tracer(files)
    assert isinstance(c_tracer, tracing.CArcTracer)
    lines = {}
    for tracer in (c_tracer, tracing.ArcTracer(files)):
        tracer.reset()
        tracer.start()
        mod.f(5)
        tracer.stop()
        assert tracer.new > 0
        lines[type(tracer).__name__] = tracer.lines[str(src)]
    assert lines["CArcTracer"] == lines["ArcTracer"] == {2, 3, 6, 7, 8}
    c_tracer.reset()
    c_tracer.start()
    mod.f(5)  # the same path again: nothing new
    c_tracer.stop()
    assert c_tracer.new == 0


def test_short_coverage_guided_run():
    """From a fresh vehicle (not the module's, whose state depends on which of this module's
    tests pytest-xdist ran before on the same worker). The run itself still varies a little:
    the vehicle's timeouts (offboard, commands, uploads) run on the wall clock."""
    rep = fuzz.fuzz(max_execs=1500, seed=0)
    d = rep.as_dict()
    assert d["crashes"] == 0, d["crash_examples"]
    assert d["executions"] == 1500
    # the feedback works: inputs were kept for new arcs and mutated
    assert d["corpus"] > 20 and d["inputs_by_source"]["mutation"] > 300
    r = d["rejections"]
    for reason in ("wrong_target", "command_unsupported", "fault_rejected", "frame_bad_crc"):
        assert r.get(reason, 0) > 0, r
    assert d["coverage"]["firmware_sim/vehicle/mavlink/ input path"]["percent"] > 40


def test_the_oracle_reports_what_did_not_happen(target):
    """The invariant checks can fail: an accepted PARAM_SET declared as "must be refused", and
    a datagram the vehicle never receives, are both reported."""
    ok = inputs.CLASSES["PARAM_SET"](1, 1, b"MPC_XY_CRUISE", 1.5, 9)
    problems = target.send(ok, expect=[inputs.Expect("param", ("MPC_XY_CRUISE",), "in range")])
    assert any("expected a param rejection" in p for p in problems)
    assert any("refused PARAM_SET changed MPC_XY_CRUISE" in p for p in problems)
    port, target.port = target.port, ("127.0.0.1", 9)  # the discard port: nothing arrives
    try:
        assert target.run(inputs.Case(b"\xfd\x00", "test")) == [
            "datagram not accounted for by the codec"
        ]
    finally:
        target.port = port
