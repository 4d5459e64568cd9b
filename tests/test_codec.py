"""Codec: every schema round-trips; every bad payload is Rejected with the right kind."""

from __future__ import annotations

import logging
import math
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmrt.runtime.bus import codec, fields, messages
from swarmrt.runtime.bus.codec import Rejections, decode, encode
from swarmrt.runtime.bus.fields import DECODE_KINDS, MAX_PAYLOAD, SCHEMA_VERSION, Field, Rejected
from swarmrt.runtime.bus.keys import ROUTES
from swarmrt.runtime.bus.messages import SCHEMAS


def strategy(f: Field) -> st.SearchStrategy[Any]:
    """Values valid for ``f``, derived from its spec."""
    if f.kind == "int":
        base = st.integers(int(f.lo), int(f.hi))
    elif f.kind == "float":
        base = st.floats(f.lo, f.hi, allow_nan=False, allow_infinity=False)
    elif f.kind == "bool":
        base = st.booleans()
    elif f.kind == "str":
        base = st.text(max_size=min(f.max_len, 20))
    elif f.kind == "list":
        base = st.lists(strategy(f.item), max_size=min(f.max_len, 5))
    elif f.kind == "tuple":
        base = st.tuples(*(strategy(s) for s in f.fields)).map(list)
    elif f.kind == "map":
        base = st.fixed_dictionaries({s.name: strategy(s) for s in f.fields})
    else:
        leaf = st.none() | st.booleans() | st.integers(-5, 5) | st.text(max_size=5)
        base = st.dictionaries(st.text(max_size=5), leaf | st.lists(leaf, max_size=3),
                               max_size=4)
    return st.none() | base if f.nullable else base


def message(name: str) -> st.SearchStrategy[dict[str, Any]]:
    """Valid field maps for message type ``name``."""
    return st.fixed_dictionaries({f.name: strategy(f) for f in SCHEMAS[name].fields})


def example(name: str) -> dict[str, Any]:
    """One deterministic valid field map of ``name`` (each field at its lower bound)."""
    return _minimal(SCHEMAS[name].fields)


def _minimal(fields: tuple[Field, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields:
        if f.kind == "int":
            out[f.name] = int(f.lo)
        elif f.kind == "float":
            out[f.name] = float(f.lo)
        elif f.kind == "bool":
            out[f.name] = True
        elif f.kind == "str":
            out[f.name] = "x"
        elif f.kind == "list":
            out[f.name] = []
        elif f.kind == "tuple":
            out[f.name] = list(_minimal(f.fields).values())
        elif f.kind == "map":
            out[f.name] = _minimal(f.fields)
        else:
            out[f.name] = {}
    return out


def raw(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def valid_map(name: str, **changes: Any) -> dict[str, Any]:
    return {"v": SCHEMA_VERSION, "type": name, **example(name), **changes}


def kind_of(payload: bytes, expected: str | None = None) -> str:
    with pytest.raises(Rejected) as info:
        decode(payload, expected)
    return info.value.kind


# ------------------------------------------------------------------------- what the spec expects
# The fuzz cases compare decode() with this oracle, written from the rules the codec documents
# (codec's docstring, docs/protocol.md "Validation"): a payload is accepted with exactly this
# output, or rejected with exactly this kind. The checks run in the documented order: size,
# msgpack, version, type, then the fields in schema order (the first bad one decides; within a
# field: type, then finiteness, then range or length, then its items or parts in order).


class Expect(Exception):
    """The spec rejects the payload with ``kind``."""

    def __init__(self, kind: str) -> None:
        super().__init__(kind)
        self.kind = kind


def _no_ext(code: int, data: bytes) -> Any:
    raise Expect("malformed")  # "no msgpack extension types", zero-length ones included


def spec(payload: bytes) -> tuple[str, Any]:
    """``("accepted", message)`` or ``("rejected", kind)``, as the documented rules say."""
    try:
        if len(payload) > MAX_PAYLOAD:
            raise Expect("oversized")
        try:
            obj = msgpack.unpackb(payload, raw=False, strict_map_key=True,
                                  max_str_len=fields.MAX_STR_BYTES, max_bin_len=MAX_PAYLOAD,
                                  max_array_len=fields.MAX_ARRAY, max_map_len=fields.MAX_MAP,
                                  ext_hook=_no_ext)
        except Expect:
            raise
        except Exception:
            raise Expect("malformed") from None
        if type(obj) is not dict:
            raise Expect("malformed")
        body = dict(obj)
        v, name = body.pop("v", None), body.pop("type", None)
        if type(v) is not int or v != SCHEMA_VERSION:
            raise Expect("version")
        if type(name) is not str or name not in SCHEMAS:
            raise Expect("type")
        return "accepted", {"v": v, "type": name, **_spec_map(SCHEMAS[name].fields, body)}
    except Expect as e:
        return "rejected", e.kind


def outcome(payload: bytes) -> tuple[str, Any]:
    """What decode() did with ``payload``, in the form of :func:`spec`."""
    try:
        return "accepted", decode(payload)
    except Rejected as err:
        return "rejected", err.kind


def _spec_map(fields: tuple[Field, ...], x: Any) -> dict[str, Any]:
    if type(x) is not dict or not set(x) <= {f.name for f in fields}:
        raise Expect("schema")
    out = {}
    for f in fields:
        if f.name in x:
            out[f.name] = _spec_value(f, x[f.name])
        elif f.optional:
            out[f.name] = f.default
        else:
            raise Expect("schema")
    return out


def _spec_range(f: Field, x: float) -> float:
    if (f.lo is not None and x < f.lo) or (f.hi is not None and x > f.hi):
        raise Expect("range")
    return x


def _spec_value(f: Field, x: Any) -> Any:
    if x is None:
        if f.nullable:
            return None
        raise Expect("schema")
    if f.kind == "map":
        return _spec_map(f.fields, x)
    wanted = {"int": (int,), "float": (int, float), "bool": (bool,), "str": (str,),
              "list": (list,), "tuple": (list,), "free": (dict,)}[f.kind]
    if type(x) not in wanted:
        raise Expect("schema")  # bool is no number, bytes no list, a float no int
    if f.kind == "int":
        return _spec_range(f, x)
    if f.kind == "float":
        if not math.isfinite(x):
            raise Expect("nonfinite")
        return _spec_range(f, float(x))
    if f.kind == "tuple":
        if len(x) != len(f.fields):
            raise Expect("schema")
        return [_spec_value(p, v) for p, v in zip(f.fields, x, strict=True)]
    if f.kind in ("str", "list", "free") and len(x) > f.max_len:
        raise Expect("range")
    if f.kind == "list":
        return [_spec_value(f.item, v) for v in x]
    if f.kind == "free":
        return _spec_free(x, 1)
    return x


def _spec_free(x: dict[Any, Any], depth: int) -> dict[str, Any]:
    out = {}
    for k, v in x.items():
        if type(k) is not str:
            raise Expect("schema")
        out[k] = _spec_json(v, depth)
    return out


def _spec_json(x: Any, depth: int) -> Any:
    """A value in a free map: JSON-like, finite, nested at most FREE_MAP_DEPTH deep."""
    if x is None or type(x) in (bool, int, str):
        return x
    if type(x) is float:
        if not math.isfinite(x):
            raise Expect("nonfinite")
        return x
    if depth >= fields.FREE_MAP_DEPTH:
        raise Expect("range")
    if type(x) is dict:
        return _spec_free(x, depth + 1)
    if type(x) is list:
        return [_spec_json(v, depth + 1) for v in x]
    raise Expect("schema")  # bytes


# ---------------------------------------------------------------------------------- round trip


@pytest.mark.parametrize("name", sorted(SCHEMAS))
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_every_schema_round_trips(name: str, data: st.DataObject) -> None:
    fields = data.draw(message(name))
    out = decode(encode(name, **fields), expected_type=name)
    assert out == {"v": SCHEMA_VERSION, "type": name, **fields}


def test_round_trip_of_a_realistic_report() -> None:
    fields = dict(step=12, robot=3, swarm=1, leader=0, role=1, ready=False, pos=[0.12, -0.3],
                  rel_heading=0.5, ir=None, collided=False, odom_kind=0, odom_value=0.02,
                  contact=[5, 1.25])
    msg = decode(encode("report", **fields), "report")
    assert msg["pos"] == [0.12, -0.3] and msg["contact"] == [5, 1.25]
    assert msg["step"] == 12 and msg["type"] == "report" and msg["v"] == SCHEMA_VERSION


def test_encode_accepts_numpy_values_and_returns_plain_python() -> None:
    fields = example("swarm_cmd") | dict(step=np.int64(4), heading=np.float32(0.5),
                                         members=np.arange(3), positions=np.zeros(6))
    msg = decode(encode("swarm_cmd", **fields))
    assert msg["members"] == [0, 1, 2] and msg["positions"] == [0.0] * 6
    assert type(msg["step"]) is int and type(msg["heading"]) is float


def test_int_is_accepted_for_a_float_field_and_comes_back_as_float() -> None:
    msg = decode(raw(valid_map("cmd", value=1)))
    assert msg["value"] == 1.0 and type(msg["value"]) is float


def test_every_route_message_has_a_schema() -> None:
    for route in ROUTES.values():
        assert route.message is None or route.message in SCHEMAS, route


def test_optional_field_decodes_as_its_default(monkeypatch: pytest.MonkeyPatch) -> None:
    schema = messages.Schema("probe", (fields.Int("step", 0, 10),
                                    fields.Int("n", 0, 5, optional=True, default=3)))
    monkeypatch.setitem(SCHEMAS, "probe", schema)
    assert decode(raw({"v": SCHEMA_VERSION, "type": "probe", "step": 1}))["n"] == 3
    assert decode(encode("probe", step=1, n=4))["n"] == 4


# ---------------------------------------------------------------------------------- rejections


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_are_decided_as_the_spec_says(payload: bytes) -> None:
    assert outcome(payload) == spec(payload)
    assert outcome(payload)[0] == "rejected"  # random bytes are no message
    assert outcome(payload)[1] in DECODE_KINDS


@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    """A valid payload with a bit flipped, a byte replaced, inserted or deleted, or cut short."""
    name = draw(st.sampled_from(sorted(SCHEMAS)))
    data = bytearray(encode(name, **draw(message(name))))
    for _ in range(draw(st.integers(1, 2))):
        at = draw(st.integers(0, len(data)))
        # mostly one flipped bit: it keeps the framing, so the fields' own checks are reached
        edit = draw(st.sampled_from(["flip"] * 6 + ["replace", "insert", "delete", "cut"]))
        byte = draw(st.integers(0, 255) | st.sampled_from([0xc0, 0xc2, 0xc3, 0xc7, 0xd4, 0xcb]))
        if edit == "flip" and at < len(data):
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif edit == "insert":
            data[at:at] = bytes([byte])
        elif edit == "cut":
            del data[at:]
        elif at < len(data):
            if edit == "replace":
                data[at] = byte
            else:
                del data[at]
    return bytes(data)


@settings(max_examples=400, deadline=None)
@given(mutated())
def test_a_mutated_payload_is_accepted_or_rejected_as_the_spec_says(payload: bytes) -> None:
    """Reaches every kind but ``oversized``: a flipped type byte, a truncated string, a number
    pushed out of range, a field name changed, an extension type (0xc7, 0xd4) slipped in."""
    assert outcome(payload) == spec(payload)


_json = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats() | st.text()
    | st.binary(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                 max_size=4),
    max_leaves=12,
)


def near(f: Field) -> st.SearchStrategy[Any]:
    """Values at and just beyond ``f``'s bounds: its limits, NaN and infinities, a string or a
    list one item too long (a list of the longest allowed floats is also over 64 KiB)."""
    if f.kind == "int":
        return st.sampled_from([int(f.lo) - 1, int(f.lo), int(f.hi), int(f.hi) + 1])
    if f.kind == "float":
        lo, hi = float(f.lo), float(f.hi)
        return st.sampled_from([math.nextafter(lo, -math.inf), lo, hi,
                                math.nextafter(hi, math.inf), math.nan, math.inf, -math.inf])
    if f.kind == "str":
        return st.sampled_from(["x" * f.max_len, "x" * (f.max_len + 1)])
    if f.kind == "list":
        item = _minimal((f.item,))[f.item.name]
        return st.sampled_from([[item] * f.max_len, [item] * (f.max_len + 1)])
    return strategy(f)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(SCHEMAS)), st.data())
def test_a_field_replaced_by_any_value_is_accepted_or_rejected_as_the_spec_says(
        name: str, data: st.DataObject) -> None:
    field = data.draw(st.sampled_from(SCHEMAS[name].field_names()))
    f = next(f for f in SCHEMAS[name].fields if f.name == field)
    value = data.draw(_json | strategy(f) | near(f))
    payload = raw(valid_map(name, **{field: value}))
    expected = spec(payload)
    assert outcome(payload) == expected
    if expected[0] == "accepted":  # the value came through unchanged (an int equals its float)
        assert expected[1] == valid_map(name, **{field: value})


@pytest.mark.parametrize("payload, kind", [
    (b"\xc1", "malformed"),
    (b"", "malformed"),
    (raw([1, 2, 3]), "malformed"),
    (raw("text"), "malformed"),
    (raw(valid_map("done")) + b"\x00", "malformed"),
    (b"\x81\xa1v\xa2\xff\xfe", "malformed"),  # invalid UTF-8 in a string
    (raw({1: 2}), "malformed"),  # strict_map_key
    (msgpack.packb(msgpack.ExtType(5, b"xx")), "malformed"),
    # a zero-length extension type, where a list goes (msgpack would hand over (5, b""))
    (raw(valid_map("done"))[:-1] + b"\xc7\x00\x05", "malformed"),
    (raw(valid_map("fault", args={"a": 1}))[:-1] + b"\xc7\x00\x05", "malformed"),
    (raw({"type": "done", "step": 0, "role": "sim"}), "version"),
    (raw({**valid_map("done"), "v": 2}), "version"),
    (raw({**valid_map("done"), "v": "1"}), "version"),
    (raw({**valid_map("done"), "v": True}), "version"),
    (raw({"v": SCHEMA_VERSION, "step": 0, "role": "sim"}), "type"),
    (raw(valid_map("done", type="nope")), "type"),
    (raw(valid_map("done", type=7)), "type"),
])
def test_rejection_kinds(payload: bytes, kind: str) -> None:
    assert kind_of(payload) == kind


def test_oversized_is_checked_before_unpacking() -> None:
    assert kind_of(b"\xc1" * (MAX_PAYLOAD + 1)) == "oversized"
    with pytest.raises(Rejected) as info:
        encode("role_stats", step=0, role="sim",
               links={f"k{i}": "r" * 1100 for i in range(64)}, rejected={})
    assert info.value.kind == "oversized"


def test_unexpected_type_is_rejected() -> None:
    assert kind_of(encode("done", step=1, role="sim", swarms=[]), expected="cmd") == "type"


def test_non_bytes_payload_is_malformed() -> None:
    assert kind_of("not bytes") == "malformed"  # type: ignore[arg-type]


def _fields_with_kind(kinds: tuple[str, ...]) -> list[tuple[str, str]]:
    return [(s.name, f.name) for s in SCHEMAS.values() for f in s.fields if f.kind in kinds]


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_missing_and_extra_fields_are_schema_errors(name: str) -> None:
    for f in SCHEMAS[name].fields:
        body = valid_map(name)
        del body[f.name]
        if f.optional:  # an optional field may be absent: it decodes as its default
            assert decode(raw(body))[f.name] == f.default, f.name
        else:
            assert kind_of(raw(body)) == "schema", f.name
    assert kind_of(raw(valid_map(name, surplus=1))) == "schema"


@pytest.mark.parametrize("name, field", _fields_with_kind(("int", "float", "bool", "str",
                                                            "list", "map", "free", "tuple")))
def test_wrong_types_are_schema_errors(name: str, field: str) -> None:
    f = next(f for f in SCHEMAS[name].fields if f.name == field)
    wrong = [0] if f.kind in ("int", "float", "bool", "str") else "text"
    assert kind_of(raw(valid_map(name, **{field: wrong}))) == "schema"
    if f.kind in ("int", "float"):
        assert kind_of(raw(valid_map(name, **{field: True}))) == "schema"
    if not f.nullable:
        assert kind_of(raw(valid_map(name, **{field: None}))) == "schema"


@pytest.mark.parametrize("name, field", _fields_with_kind(("float",)))
def test_nan_and_inf_are_nonfinite(name: str, field: str) -> None:
    for bad in (math.nan, math.inf, -math.inf):
        assert kind_of(raw(valid_map(name, **{field: bad}))) == "nonfinite"
        with pytest.raises(Rejected, match="nonfinite"):
            encode(name, **(example(name) | {field: bad}))


@pytest.mark.parametrize("name, field", _fields_with_kind(("int", "float")))
def test_numbers_out_of_range_are_range_errors(name: str, field: str) -> None:
    f = next(f for f in SCHEMAS[name].fields if f.name == field)
    for bad in (f.lo - 1, f.hi + 1):
        bad = int(bad) if f.kind == "int" else float(bad)
        assert kind_of(raw(valid_map(name, **{field: bad}))) == "range"


def test_nested_errors_name_their_path() -> None:
    body = valid_map("report", contact=[2, math.nan])
    with pytest.raises(Rejected, match=r"report\.contact\[1\]") as info:
        decode(raw(body))
    assert info.value.kind == "nonfinite"
    uwb = {"target": 1, "range": 1.0, "bearing": 0.0}
    assert kind_of(raw(valid_map("obs", uwb=uwb))) == "schema"
    assert kind_of(raw(valid_map("report", pos=[1.0]))) == "schema"
    assert kind_of(raw(valid_map("done", role="r" * 65))) == "range"
    assert kind_of(raw(valid_map("swarm_stats", sector_scores=[0.0] * 361))) == "range"


def test_free_map_rejects_nonfinite_and_too_deep_values() -> None:
    assert kind_of(raw(valid_map("fault", args={"loss": math.nan}))) == "nonfinite"
    with pytest.raises(Rejected, match="does not fit in 64 bits") as err:  # was OverflowError
        encode("fault", step=0, id="r1", action="delay", args={"delay": 2**70})
    assert err.value.kind == "range"
    assert kind_of(raw(valid_map("fault", args={"a": [[[[[1]]]]]}))) == "range"
    args = {"loss": 0.4, "between": [["robot/1", "robot/2"], "system"]}
    assert decode(encode("fault", step=3, id="r1", action="loss", args=args))["args"] == args


def test_every_kind_of_rule_fits_an_answer_and_a_status() -> None:
    """``show`` used to fail whenever a ``between`` rule was live: the rules went nested one
    level too deep inside the fault's free map. Now each rule is a free map of its own."""
    from swarmrt.runtime.bus.impairment import ImpairmentModel

    model = ImpairmentModel(0)
    for step, (action, args) in enumerate([
            ("loss", {"loss": 0.9, "between": ["swarm-agent/0", "system"], "to_step": 90}),
            ("delay", {"delay": 2, "jitter": 1, "from": ["robot/*"], "to": ["system"]}),
            ("burst", {"burst": {"p_good_to_bad": 0.1, "p_bad_to_good": 0.3},
                       "keys": ["radio/robot/*/report"]}),
            ("partition", {"between": [["robot/1", "robot/2"], ["swarm-agent/*"]]}),
            ("heal", {"kind": "loss"})]):
        model.apply_fault({"step": step + 10, "action": action, "args": args})
    rules = model.describe()
    assert len(rules) == 4
    answer = encode("fault_ack", step=12, id="r1", action="show", accepted=True, from_step=-1,
                    reason="", rules=rules)
    assert decode(answer, "fault_ack")["rules"] == rules
    status = {**example("status"), "rules": rules}
    assert decode(encode("status", **status), "status")["rules"] == rules


def test_rejected_only_takes_known_kinds() -> None:
    with pytest.raises(ValueError, match="unknown rejection kind"):
        Rejected("weird", "x")


# ---------------------------------------------------------------------------------- accounting


def test_rejections_count_all_and_log_the_first_of_each_kind_once(
        caplog: pytest.LogCaptureFixture) -> None:
    rej = Rejections()
    with caplog.at_level(logging.WARNING, logger="swarmrt.runtime.bus.codec"):
        for payload in (b"\xc1", b"\xc1", raw(valid_map("done", v=9)), b"\xc1"):
            assert rej.decode("robot/1", "k", payload) is None
        assert rej.decode("system", "k", b"\xc1") is None
        assert rej.decode("system", "k", encode("done", step=0, role="a", swarms=[])) is not None
    rej.record("robot/1", Rejected("stale", "step 3 < 4"))
    assert rej.as_dict() == {"robot/1": {"malformed": 3, "stale": 1, "version": 1},
                             "system": {"malformed": 1}}
    assert rej.count() == 6 and rej.count(kind="malformed") == 4
    assert rej.count(role="robot/1", kind="version") == 1
    assert len(caplog.records) == 4


# ------------------------------------------------------------------- typed path == reference path


def _reference(payload: bytes) -> dict[str, Any] | str:
    try:
        return codec.reference_decode(payload)
    except Rejected as err:
        return err.kind


def _typed(payload: bytes, name: str) -> dict[str, Any] | None:
    try:
        return SCHEMAS[name].typed.decode(payload)
    except Exception:
        return None


@pytest.mark.parametrize("name", sorted(SCHEMAS))
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_typed_path_accepts_valid_messages_as_the_reference_does(
        name: str, data: st.DataObject) -> None:
    fields = data.draw(message(name))
    payload = encode(name, **fields)
    reference = msgpack.packb({"v": SCHEMA_VERSION, "type": name,
                               **SCHEMAS[name].validate(fields)}, use_bin_type=True)
    assert payload == reference  # the typed packing is the reference's, byte for byte
    assert _typed(payload, name) == _reference(payload)


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(sorted(SCHEMAS)), st.data(), _json)
def test_typed_path_never_accepts_what_the_reference_rejects(
        name: str, data: st.DataObject, value: Any) -> None:
    field = data.draw(st.sampled_from(SCHEMAS[name].field_names()))
    payload = raw(valid_map(name, **{field: value}))
    typed = _typed(payload, name)
    if typed is not None:
        assert typed == _reference(payload)
    assert decode(payload) == _reference(payload) if isinstance(_reference(payload), dict) \
        else kind_of(payload) == _reference(payload)


@pytest.mark.parametrize("value", [
    [[[[1]]]], "x" * 5000, "é" * 3000, {"k": b"bin"}, {1: 2}, msgpack.ExtType(1, b"x"),
    list(range(20000)), math.inf,
])
def test_free_map_values_beyond_the_reference_limits_take_the_reference_path(value: Any) -> None:
    payload = raw(valid_map("fault", args={"a": value}))
    assert _typed(payload, "fault") is None
    assert isinstance(_reference(payload), str)


def test_a_duplicate_key_is_decided_as_the_reference_decides() -> None:
    body = raw(valid_map("done"))  # a map of 5 entries: append a second "step"
    payload = bytes([body[0] + 1]) + body[1:] + raw("step") + raw(7)
    assert decode(payload) == _reference(payload)
