"""Message schemas and the msgpack codec, validated at the boundary (docs/design.md §3).

Every message is a msgpack map ``{"v": SCHEMA_VERSION, "type": <name>, "step": int, ...}``.
The schemas below are the one place where message types are documented (units: metres,
radians, steps). :func:`encode` validates before packing; :func:`decode` never raises anything
but :class:`Rejected`, whose ``kind`` is one of :data:`DECODE_KINDS`:

- ``oversized``: payload longer than :data:`MAX_PAYLOAD` (checked before unpacking),
- ``malformed``: not msgpack, not a map, trailing bytes, an extension type, or beyond the
  unpacker's size limits,
- ``version``: ``v`` missing or not :data:`SCHEMA_VERSION`,
- ``type``: ``type`` missing, unknown, or not the expected one,
- ``schema``: a field missing, extra, or of the wrong type,
- ``nonfinite``: NaN or infinity in a float field,
- ``range``: a number outside its range, a string or list longer than allowed.

Receivers add kinds of their own (:data:`RECEIVER_KINDS`): ``stale`` (a step older than the
one awaited), ``future`` (a step too far ahead of the receiver's) and ``sender`` (a message
whose id disagrees with its key, or an unknown id).
:class:`Rejections` counts rejections per (role, kind) and logs the first of each.

Two validators are built from each schema, and they agree. The *typed* one is a msgspec
Struct per message type (``v`` and ``type`` as literal fields, every bound a constraint), so a
valid message is unpacked and checked in C in one pass, and a valid message is packed from the
checked Struct: the bytes are those of a plain msgpack map in schema order, as a foreign client
sends them. The *reference* one is the Python checker per field below; it runs only when the
typed one refuses a payload, to name the rejection's kind and path exactly. The typed path
accepts a subset of what the reference accepts (free maps get a conservative extra check), and
whatever it refuses goes to the reference, so the two together accept and reject exactly what
the reference alone does (tests/test_codec.py checks this under hypothesis).

To add or change a message type, edit the ``SCHEMAS`` table at the bottom of this module (both
validators and docs/protocol.md's tables follow from it); bump :data:`SCHEMA_VERSION` when an
existing field changes meaning.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import numbers
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import msgpack
import msgspec
import numpy as np

SCHEMA_VERSION = 1
MAX_PAYLOAD = 64 * 1024
MAX_STR_BYTES = 4096
MAX_ARRAY = 16384
MAX_MAP = 1024
FREE_MAP_DEPTH = 4

FIELD_KINDS = ("int", "float", "bool", "str", "list", "tuple", "map", "free")
DECODE_KINDS = ("oversized", "malformed", "version", "type", "schema", "nonfinite", "range")
RECEIVER_KINDS = ("stale", "future", "sender")
KINDS = DECODE_KINDS + RECEIVER_KINDS

log = logging.getLogger(__name__)


class Rejected(ValueError):
    """A message that failed validation; ``kind`` is one of :data:`KINDS`."""

    def __init__(self, kind: str, detail: str) -> None:
        if kind not in KINDS:
            raise ValueError(f"unknown rejection kind {kind!r}; use one of {KINDS}")
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


@dataclass(frozen=True)
class Field:
    """One field of a message.

    ``kind`` is "int", "float", "bool", "str", "list" (items described by ``item``), "tuple"
    (fixed positions described by ``fields``), "map" (named ``fields``) or "free" (a map of
    strings to JSON-like values, e.g. fault arguments). ``lo``/``hi`` bound numbers (inclusive),
    ``max_len`` bounds strings, lists and free maps. ``nullable`` admits None; ``optional``
    lets the field be absent, in which case it decodes as ``default``.
    """

    name: str
    kind: str
    lo: float | None = None
    hi: float | None = None
    max_len: int | None = None
    nullable: bool = False
    optional: bool = False
    default: Any = None
    item: Field | None = None
    fields: tuple[Field, ...] = ()
    doc: str = ""

    def __post_init__(self) -> None:
        if self.kind not in FIELD_KINDS:
            raise ValueError(f"field {self.name!r}: unknown kind {self.kind!r}")
        if self.kind == "list" and self.item is None:
            raise ValueError(f"list field {self.name!r} needs an item spec")


@dataclass(frozen=True)
class Schema:
    """A message type: its name, its fields (``step`` first) and what it means."""

    name: str
    fields: tuple[Field, ...]
    doc: str = ""
    _check: Callable[[Any], dict[str, Any]] = dataclasses.field(
        init=False, repr=False, compare=False)
    typed: Typed = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_check", _map_checker(self.fields))
        object.__setattr__(self, "typed", Typed(self))

    def field_names(self) -> tuple[str, ...]:
        """Names of the fields, in declaration order."""
        return tuple(f.name for f in self.fields)

    def validate(self, data: dict[str, Any]) -> dict[str, Any]:
        """``data`` checked and normalised: exactly these fields, each valid; else Rejected."""
        try:
            return self._check(data)
        except _Invalid as err:
            where = self.name + "".join(reversed(err.segments))
            raise Rejected(err.kind, f"{where}: {err.what}") from None


def Int(name: str, lo: int, hi: int, doc: str = "", **kw: Any) -> Field:
    """An integer field in [lo, hi]."""
    return Field(name, "int", lo=lo, hi=hi, doc=doc, **kw)


def Float(name: str, lo: float, hi: float, doc: str = "", **kw: Any) -> Field:
    """A finite float field in [lo, hi]."""
    return Field(name, "float", lo=lo, hi=hi, doc=doc, **kw)


def Bool(name: str, doc: str = "", **kw: Any) -> Field:
    """A boolean field."""
    return Field(name, "bool", doc=doc, **kw)


def Str(name: str, max_len: int, doc: str = "", **kw: Any) -> Field:
    """A string field of at most ``max_len`` characters."""
    return Field(name, "str", max_len=max_len, doc=doc, **kw)


def ListOf(name: str, item: Field, max_len: int, doc: str = "", **kw: Any) -> Field:
    """A list of at most ``max_len`` items, each validated by ``item``."""
    return Field(name, "list", item=item, max_len=max_len, doc=doc, **kw)


def TupleOf(name: str, *items: Field, doc: str = "", **kw: Any) -> Field:
    """A fixed-length list whose positions are validated by ``items``."""
    return Field(name, "tuple", fields=items, doc=doc, **kw)


def MapOf(name: str, *fields: Field, doc: str = "", **kw: Any) -> Field:
    """A nested map with exactly the named ``fields``."""
    return Field(name, "map", fields=fields, doc=doc, **kw)


def FreeMap(name: str, max_len: int, doc: str = "", **kw: Any) -> Field:
    """A map of strings to JSON-like values (None, bool, int, finite float, str, list, map)."""
    return Field(name, "free", max_len=max_len, doc=doc, **kw)


# ---------------------------------------------------------------------------------- validation
# Each Field compiles to a checker closure (built once per schema). Paths such as
# "report.contacts[2][1]" are only built for invalid values: _Invalid collects the segments on
# its way up and Schema.validate turns it into a Rejected.

Checker = Callable[[Any], Any]


class _Invalid(Exception):
    def __init__(self, kind: str, what: str) -> None:
        super().__init__(what)
        self.kind, self.what, self.segments = kind, what, []

    def at(self, segment: str) -> _Invalid:
        self.segments.append(segment)
        return self


def _tname(value: Any) -> str:
    return type(value).__name__


def _null(f: Field) -> None:
    if not f.nullable:
        raise _Invalid("schema", "null is not allowed here")


def _to_int(x: Any) -> int:
    if isinstance(x, numbers.Integral) and not isinstance(x, bool | np.bool_):
        return int(x)
    raise _Invalid("schema", f"expected int, got {_tname(x)}")


def _to_float(x: Any) -> float:
    if isinstance(x, numbers.Real) and not isinstance(x, bool | np.bool_):
        return float(x)
    raise _Invalid("schema", f"expected float, got {_tname(x)}")


def _to_list(x: Any) -> list[Any]:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, tuple):
        return list(x)
    raise _Invalid("schema", f"expected list, got {_tname(x)}")


def _bounds(f: Field) -> tuple[float, float]:
    return (-math.inf if f.lo is None else f.lo), (math.inf if f.hi is None else f.hi)


def _out_of_range(f: Field, x: float) -> _Invalid:
    return _Invalid("range", f"{x!r} outside [{f.lo}, {f.hi}]")


def _int_checker(f: Field) -> Checker:
    lo, hi = _bounds(f)

    def check(x: Any) -> int | None:
        if type(x) is not int:
            if x is None:
                return _null(f)
            x = _to_int(x)
        if x < lo or x > hi:
            raise _out_of_range(f, x)
        return x

    return check


def _float_checker(f: Field) -> Checker:
    lo, hi, isfinite = *_bounds(f), math.isfinite

    def check(x: Any) -> float | None:
        if type(x) is not float:
            if x is None:
                return _null(f)
            x = _to_float(x)
        if not isfinite(x):
            raise _Invalid("nonfinite", f"{x!r} is not finite")
        if x < lo or x > hi:
            raise _out_of_range(f, x)
        return x

    return check


def _bool_checker(f: Field) -> Checker:
    def check(x: Any) -> bool | None:
        if type(x) is bool:
            return x
        if x is None:
            return _null(f)
        if isinstance(x, np.bool_):
            return bool(x)
        raise _Invalid("schema", f"expected bool, got {_tname(x)}")

    return check


def _str_checker(f: Field) -> Checker:
    max_len = math.inf if f.max_len is None else f.max_len

    def check(x: Any) -> str | None:
        if type(x) is not str:
            if x is None:
                return _null(f)
            if not isinstance(x, str):
                raise _Invalid("schema", f"expected str, got {_tname(x)}")
        if len(x) > max_len:
            raise _Invalid("range", f"string of {len(x)} characters, at most {max_len}")
        return x

    return check


def _first_bad(checkers: Any, items: list[Any], err: _Invalid) -> _Invalid:
    """Locate the failing item (only on the error path) and add its index to the path."""
    for i, (c, x) in enumerate(zip(checkers, items, strict=False)):
        try:
            c(x)
        except _Invalid:
            return err.at(f"[{i}]")
    return err


def _list_checker(f: Field) -> Checker:
    item = _compile(f.item)
    max_len = math.inf if f.max_len is None else f.max_len

    def check(x: Any) -> list[Any] | None:
        if type(x) is not list:
            if x is None:
                return _null(f)
            x = _to_list(x)
        if len(x) > max_len:
            raise _Invalid("range", f"list of {len(x)} items, at most {max_len}")
        try:
            return [item(v) for v in x]
        except _Invalid as err:
            raise _first_bad(itertools.repeat(item), x, err) from None

    return check


def _tuple_checker(f: Field) -> Checker:
    items = [_compile(s) for s in f.fields]

    def check(x: Any) -> list[Any] | None:
        if type(x) is not list:
            if x is None:
                return _null(f)
            x = _to_list(x)
        if len(x) != len(items):
            raise _Invalid("schema", f"expected {len(items)} items, got {len(x)}")
        try:
            return [c(v) for c, v in zip(items, x, strict=True)]
        except _Invalid as err:
            raise _first_bad(items, x, err) from None

    return check


def _map_checker(fields: tuple[Field, ...], nullable: bool = False) -> Checker:
    names = frozenset(f.name for f in fields)
    specs = [(f.name, _compile(f), f.optional, f.default) for f in fields]

    def check(d: Any) -> dict[str, Any] | None:
        if type(d) is not dict:
            if d is None and nullable:
                return None
            raise _Invalid("schema", "null is not allowed here" if d is None
                           else f"expected map, got {_tname(d)}")
        if not d.keys() <= names:
            extra = [k for k in d if k not in names]
            raise _Invalid("schema", f"unexpected field(s) {extra!r}; expected "
                                     f"{[f.name for f in fields]}")
        out = {}
        for name, c, optional, default in specs:
            if name not in d:
                if not optional:
                    raise _Invalid("schema", "missing field").at(f".{name}")
                out[name] = list(default) if isinstance(default, list) else default
                continue
            try:
                out[name] = c(d[name])
            except _Invalid as err:
                raise err.at(f".{name}") from None
        return out

    return check


def _free_value(value: Any, depth: int) -> Any:
    if value is None or isinstance(value, bool | str):
        if isinstance(value, str) and len(value) > MAX_STR_BYTES:
            raise _Invalid("range", f"string of {len(value)} characters")
        return value
    if isinstance(value, numbers.Integral) and not isinstance(value, np.bool_):
        return int(value)
    if isinstance(value, numbers.Real):
        return _ANY_FLOAT(value)
    if depth >= FREE_MAP_DEPTH:
        raise _Invalid("range", f"nested deeper than {FREE_MAP_DEPTH}")
    if isinstance(value, dict):
        return _free_map(value, depth + 1)
    items, out = value if isinstance(value, list) else _to_list(value), []
    for i, x in enumerate(items):
        try:
            out.append(_free_value(x, depth + 1))
        except _Invalid as err:
            raise err.at(f"[{i}]") from None
    return out


def _free_map(value: dict[Any, Any], depth: int) -> dict[str, Any]:
    out = {}
    for k, x in value.items():
        if not isinstance(k, str):
            raise _Invalid("schema", f"map key {k!r} is not a string")
        try:
            out[k] = _free_value(x, depth)
        except _Invalid as err:
            raise err.at(f".{k}") from None
    return out


def _free_checker(f: Field) -> Checker:
    max_len = math.inf if f.max_len is None else f.max_len

    def check(x: Any) -> dict[str, Any] | None:
        if not isinstance(x, dict):
            if x is None:
                return _null(f)
            raise _Invalid("schema", f"expected map, got {_tname(x)}")
        if len(x) > max_len:
            raise _Invalid("range", f"map of {len(x)} entries, at most {max_len}")
        return _free_map(x, 1)

    return check


def _compile(f: Field) -> Checker:
    if f.kind == "map":
        return _map_checker(f.fields, f.nullable)
    return _BUILDERS[f.kind](f)


_BUILDERS: dict[str, Callable[[Field], Checker]] = {
    "int": _int_checker, "float": _float_checker, "bool": _bool_checker, "str": _str_checker,
    "list": _list_checker, "tuple": _tuple_checker, "free": _free_checker,
}
_ANY_FLOAT = _float_checker(Field("value", "float"))


# ------------------------------------------------------------------------ typed structs (C path)
# Each Schema also compiles to a msgspec Struct: one C pass unpacks and checks a valid message.
# Free maps (JSON-like values) are typed dict[str, Any] and then walked by _plain_value, which
# refuses anything the reference checker or the reference unpacker's limits might not accept;
# whatever the typed path refuses is decided by the reference path, which names the kind.

_FINITE = 1.7976931348623157e308  # the largest float: bounds that refuse inf and NaN


class _Refused(Exception):
    """The typed path cannot accept a value (the reference path decides what it is)."""


def _bounded(base: type, f: Field) -> Any:
    lo = f.lo if f.lo is not None else (-_FINITE if base is float else None)
    hi = f.hi if f.hi is not None else (_FINITE if base is float else None)
    if base is float:
        lo, hi = float(lo), float(hi)
    return Annotated[base, msgspec.Meta(ge=lo, le=hi)] if lo is not None else base


def _plain_value(value: Any, depth: int) -> None:
    """Refuse a free-map value unless the reference path surely accepts it unchanged."""
    t = type(value)
    if value is None or t is bool or t is int:
        return
    if t is float:
        if not math.isfinite(value):
            raise _Refused
        return
    if t is str:
        if len(value) > MAX_STR_BYTES // 4 and len(value.encode()) > MAX_STR_BYTES:
            raise _Refused
        return
    if depth >= FREE_MAP_DEPTH:
        raise _Refused
    if t is list and len(value) <= MAX_ARRAY:
        for x in value:
            _plain_value(x, depth + 1)
    elif t is dict:
        _plain_map(value, depth + 1)
    else:
        raise _Refused


def _plain_map(value: dict[Any, Any], depth: int) -> dict[Any, Any]:
    if len(value) > MAX_MAP:
        raise _Refused
    for k, x in value.items():
        if type(k) is not str or len(k.encode()) > MAX_STR_BYTES:
            raise _Refused
        _plain_value(x, depth)
    return value


Convert = Callable[[Any], Any] | None


def _struct_to_dict(fields: tuple[Field, ...]) -> Callable[[Any], dict]:
    """A converter of a decoded Struct to the plain map the roles read (lists, not tuples)."""
    special = [(f.name, c) for f in fields if (c := _converter(f)) is not None]
    asdict = msgspec.structs.asdict

    def to_dict(obj: Any) -> dict[str, Any]:
        out = asdict(obj)
        for name, convert in special:
            value = out[name]
            if value is not None:
                out[name] = convert(value)
        return out

    return to_dict


def _has_free(fields: tuple[Field, ...]) -> bool:
    """Whether any field, at any depth, is a free map (which needs the extra check)."""
    return any(f.kind == "free" or _has_free(f.fields) or (f.item is not None and
                                                           _has_free((f.item,)))
               for f in fields)


def _converter(f: Field) -> Convert:
    if f.kind == "tuple":
        return list
    if f.kind == "free":
        return lambda value: _plain_map(value, 1)
    if f.kind == "map":
        return _struct_to_dict(f.fields)
    if f.kind == "list":
        item = _converter(f.item)
        return None if item is None else (lambda values: [item(x) for x in values])
    return None


def _annotation(f: Field, owner: str) -> Any:
    if f.kind in ("int", "float"):
        t = _bounded(int if f.kind == "int" else float, f)
    elif f.kind == "bool":
        t = bool
    elif f.kind == "str":
        t = Annotated[str, msgspec.Meta(max_length=f.max_len)] if f.max_len else str
    elif f.kind == "list":
        t = Annotated[list[_annotation(f.item, owner)], msgspec.Meta(max_length=f.max_len)]
    elif f.kind == "tuple":
        t = tuple[tuple(_annotation(p, owner) for p in f.fields)]
    elif f.kind == "map":
        t = _struct(f"{owner}.{f.name}", f.fields)
    else:
        t = Annotated[dict[str, Any], msgspec.Meta(max_length=f.max_len)]
    return t | None if f.nullable else t


def _struct(name: str, fields: tuple[Field, ...], head: tuple = ()) -> type:
    spec = [*head]
    for f in fields:
        t = _annotation(f, name)
        spec.append((f.name, t, f.default) if f.optional else (f.name, t))
    return msgspec.defstruct(name.replace(".", "_"), spec, kw_only=True,
                             forbid_unknown_fields=True)


class Typed:
    """A schema's msgspec Struct with its decoder, and the converter to a plain map."""

    def __init__(self, schema: Schema) -> None:
        head = (("v", Literal[SCHEMA_VERSION]), ("type", Literal[schema.name]))
        self.struct = _struct(schema.name, schema.fields, head)
        self.decoder = msgspec.msgpack.Decoder(self.struct)
        self.to_dict = _struct_to_dict(schema.fields)
        self.free = _has_free(schema.fields)

    def decode(self, payload: bytes) -> dict[str, Any]:
        """The checked plain map of a valid message of this type; raises on anything else."""
        return self.to_dict(self.decoder.decode(payload))

    def encode(self, message: dict[str, Any]) -> bytes:
        """The bytes of a valid message of this type, checked in C; raises on anything else.

        The map is converted to the checked Struct in C (ints in float fields become floats),
        and the Struct is what goes on the wire. Numpy values, which the conversion refuses,
        are packed once and the packing checked instead."""
        try:
            checked = msgspec.convert(message, self.struct)
        except msgspec.ValidationError:
            checked = self.decoder.decode(_ENCODER.encode(message))
        if self.free:
            self.to_dict(checked)  # the free maps' extra check
        return _ENCODER.encode(checked)


def _numpy_hook(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise NotImplementedError(f"cannot pack {_tname(value)}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_numpy_hook)
_TYPED_FAILURES = (msgspec.MsgspecError, _Refused, TypeError, ValueError, OverflowError)


class _TypeOnly(msgspec.Struct):
    type: str


_PEEK = msgspec.msgpack.Decoder(_TypeOnly)


# ------------------------------------------------------------------------------- encode/decode


def schema_of(msg_type: Any) -> Schema:
    """The registered schema named ``msg_type``; raises Rejected("type") otherwise."""
    schema = SCHEMAS.get(msg_type) if isinstance(msg_type, str) else None
    if schema is None:
        raise Rejected("type", f"unknown message type {msg_type!r}; known: {sorted(SCHEMAS)}")
    return schema


def encode(msg_type: str, /, **fields: Any) -> bytes:
    """Validate ``fields`` against the schema of ``msg_type`` and pack them.

    Raises :class:`Rejected` (a ValueError) naming the field when the message is invalid.
    """
    schema = schema_of(msg_type)
    try:
        payload = schema.typed.encode({"v": SCHEMA_VERSION, "type": msg_type, **fields})
    except _TYPED_FAILURES:
        body = schema.validate(fields)  # names what is wrong (or packs what C refused)
        payload = msgpack.packb({"v": SCHEMA_VERSION, "type": msg_type, **body},
                                use_bin_type=True)
    if len(payload) > MAX_PAYLOAD:
        raise Rejected("oversized", f"{msg_type}: {len(payload)} bytes > {MAX_PAYLOAD}")
    return payload


def _no_ext(code: int, data: bytes) -> Any:
    # max_ext_len=0 refuses extension types with data; this refuses the zero-length ones too,
    # which msgpack would otherwise hand over as ExtType, a 2-tuple a list field unpacks
    raise ValueError(f"extension type {code} (no extension types are allowed)")


def _unpack(payload: Any) -> dict[Any, Any]:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise Rejected("malformed", f"payload of type {_tname(payload)}, expected bytes")
    if len(payload) > MAX_PAYLOAD:
        raise Rejected("oversized", f"{len(payload)} bytes > {MAX_PAYLOAD}")
    try:
        obj = msgpack.unpackb(
            payload, raw=False, strict_map_key=True, use_list=True, max_str_len=MAX_STR_BYTES,
            max_bin_len=MAX_PAYLOAD, max_array_len=MAX_ARRAY, max_map_len=MAX_MAP, max_ext_len=0,
            ext_hook=_no_ext,
        )
    except Exception as exc:  # any failure of the unpacker means the bytes are not a message
        raise Rejected("malformed", f"not a msgpack message ({_tname(exc)}: {exc})") from None
    if not isinstance(obj, dict):
        raise Rejected("malformed", f"top level is {_tname(obj)}, expected a map")
    return obj


def decode(payload: bytes, expected_type: str | None = None) -> dict[str, Any]:
    """Unpack and validate one message; return its map (with ``v``, ``type`` and fields).

    Raises only :class:`Rejected`. With ``expected_type``, any other type is rejected ("type").
    """
    if isinstance(payload, bytes | bytearray | memoryview) and len(payload) <= MAX_PAYLOAD:
        try:
            name = expected_type if expected_type is not None else _PEEK.decode(payload).type
            return SCHEMAS[name].typed.decode(payload)
        except (*_TYPED_FAILURES, KeyError):
            pass
    return reference_decode(payload, expected_type)


def reference_decode(payload: bytes, expected_type: str | None = None) -> dict[str, Any]:
    """:func:`decode` by the reference checkers alone (the path that names rejections)."""
    obj = _unpack(payload)
    version = obj.pop("v", None)
    if type(version) is not int or version != SCHEMA_VERSION:
        raise Rejected("version", f"schema version {version!r}; this build speaks {SCHEMA_VERSION}")
    msg_type = obj.pop("type", None)
    schema = schema_of(msg_type)
    if expected_type is not None and msg_type != expected_type:
        raise Rejected("type", f"got a {msg_type!r} message where {expected_type!r} is expected")
    body = schema.validate(obj)
    return {"v": SCHEMA_VERSION, "type": msg_type, **body}


# ---------------------------------------------------------------------------------- accounting


class Rejections:
    """Counts rejected messages per (role, kind); logs the first of each (role, kind) once.

    Thread-safe: Zenoh handlers run on Zenoh's threads.
    """

    def __init__(self, logger: logging.Logger | None = None) -> None:
        self._log = logger or log
        self._counts: Counter[tuple[str, str]] = Counter()
        self._lock = threading.Lock()

    def record(self, role: str, error: Rejected, key: str = "") -> None:
        """Count one rejection by ``role``; log it if it is the first of its kind there."""
        with self._lock:
            self._counts[(role, error.kind)] += 1
            first = self._counts[(role, error.kind)] == 1
        if first:
            where = f" on {key}" if key else ""
            self._log.warning("%s rejected a message%s: %s (further %r rejections by %s are "
                              "counted, not logged)", role, where, error, error.kind, role)

    def decode(self, role: str, key: str, payload: bytes,
               expected_type: str | None = None) -> dict[str, Any] | None:
        """:func:`decode`, recording a rejection and returning None instead of raising."""
        try:
            return decode(payload, expected_type)
        except Rejected as err:
            self.record(role, err, key)
            return None

    def count(self, role: str | None = None, kind: str | None = None) -> int:
        """Rejections so far, optionally restricted to one role and/or one kind."""
        with self._lock:
            return sum(n for (r, k), n in self._counts.items()
                       if role in (None, r) and kind in (None, k))

    def as_dict(self) -> dict[str, dict[str, int]]:
        """``{role: {kind: count}}`` for result.json."""
        out: dict[str, dict[str, int]] = {}
        with self._lock:
            for (role, kind), n in sorted(self._counts.items()):
                out.setdefault(role, {})[kind] = n
        return out


# ------------------------------------------------------------------------------------- schemas

MAX_STEP = 2**31 - 1
MAX_ID = 65535
MAX_MEMBERS = 1024
MAX_SWARMS = 1024
MAX_LINKS = 4096
"""Most entries of the geometry radio's link table in one clock (agents x places)."""
TAU = 2.0 * math.pi
COORD = 1.0e4  # metres; any position or range beyond this is garbage
MOTION = 1.0e3  # metres (drive) or radians (rotate) per step

ODOM_KINDS = {0: "drive", 1: "rotate", 2: "idle"}


def _step() -> Field:
    return Int("step", 0, MAX_STEP, "control step the message was produced in")


def _robot(name: str = "robot", doc: str = "robot id") -> Field:
    return Int(name, 0, MAX_ID, doc)


def _maybe_id(name: str, doc: str) -> Field:
    return Int(name, -1, MAX_ID, doc + " (-1: none)")


def _angle(name: str, doc: str, **kw: Any) -> Field:
    return Float(name, -TAU, TAU, doc + " [rad]", **kw)


def _members() -> Field:
    return ListOf("members", _robot("member"), MAX_MEMBERS, "robot ids of the swarm")


def _schema(name: str, doc: str, *fields: Field) -> Schema:
    return Schema(name, (_step(), *fields), doc)


MAX_RULES = 128
_RULE = FreeMap("rule", 16, "an impairment rule as a [[impairment]] table "
                "(runtime/bus/impairment.py)")

_ODOM = (
    Int("odom_kind", 0, 2, "commanded motion of the last step: 0 drive, 1 rotate, 2 idle"),
    Float("odom_value", -MOTION, MOTION, "its magnitude: metres (drive) or radians (rotate)"),
)

SCHEMAS: dict[str, Schema] = {
    s.name: s
    for s in (
        _schema(
            "obs", "sensor readings of one robot at the start of step t (sim -> robot)",
            _robot(),
            Bool("alive", "false once the robot is dead (failed or removed)"),
            Float("ir", 0.0, COORD, "forward IR range [m]; null: nothing within range",
                  nullable=True),
            Bool("collided", "the last commanded move was blocked"),
            *_ODOM,
            MapOf("uwb",
                  _robot("target", "the robot the UWB range is to (the leader)"),
                  Float("range", 0.0, COORD, "distance [m]"),
                  _angle("bearing", "direction of the target in the robot's frame"),
                  _angle("rel_heading", "target heading minus own heading"),
                  nullable=True, doc="UWB fix of the leader; null when out of range"),
        ),
        _schema(
            "cmd", "motion command of one robot for step t (robot -> sim)",
            _robot(),
            Int("kind", 0, 2, "0 drive, 1 rotate, 2 idle"),
            Float("value", -MOTION, MOTION, "metres (drive) or radians (rotate)"),
            _maybe_id("uwb_target", "robot to range with UWB next step"),
        ),
        _schema(
            "report", "a robot's radio broadcast of its state in step t (robot -> agents)",
            _robot(),
            _maybe_id("swarm", "swarm the robot believes it belongs to"),
            _maybe_id("leader", "leader the robot follows"),
            Int("role", 0, 2, "what it does this step: 0 alone, 1 follower, 2 leader"),
            Bool("ready", "a leader waiting for a heading decision"),
            TupleOf("pos", Float("x", -COORD, COORD), Float("y", -COORD, COORD),
                    nullable=True, doc="position in the leader's frame [m]; null: no UWB fix"),
            _angle("rel_heading", "leader heading minus own heading", nullable=True),
            Float("ir", 0.0, COORD, "forward IR range [m]; null: nothing in range",
                  nullable=True),
            Bool("collided", "the last move was blocked"),
            *_ODOM,
            TupleOf("contact", _robot("target", "robot ranged by UWB (not the own leader)"),
                    Float("range", 0.0, COORD, "its distance [m]"), nullable=True,
                    doc="a UWB contact with another swarm's leader; null: none"),
        ),
        _schema(
            "swarm_cmd", "a swarm agent's command to its members (swarm agent -> robots)",
            Int("swarm", 0, MAX_ID, "swarm id"),
            _maybe_id("leader", "leader robot"),
            _angle("heading", "heading decision for the leader, in the leader's frame"),
            Float("leg", 0.0, COORD, "distance the leader drives [m]; 0: hold (gather)"),
            Int("answers", -1, MAX_STEP, "stamp of the leader report it answers (a leg the "
                "leader has not been seen taking is sent again with the same value); -1: none"),
            _members(),
            ListOf("located", _robot("member"), MAX_MEMBERS, "members with a known position"),
            ListOf("positions", Float("coord", -COORD, COORD), 2 * MAX_MEMBERS,
                   "their leader-frame positions, flattened x0, y0, x1, y1, ... [m]"),
        ),
        _schema(
            "swarm_stats", "one swarm's statistics (swarm agent -> system agent)",
            Int("swarm", 0, MAX_ID, "swarm id"),
            _maybe_id("leader", "leader robot"),
            _members(),
            ListOf("sectors", Int("sector", -1, 360), MAX_MEMBERS,
                   "each member's mobility sector around the leader (-1: none)"),
            ListOf("scores", Float("score", -COORD, COORD), MAX_MEMBERS,
                   "each member's mobility score s_m (eq. 1)"),
            ListOf("sector_scores", Float("score", -COORD, COORD, nullable=True), 360,
                   "mean s_m per sector; null: no member there"),
            Float("mean_score", -COORD, COORD, "mean s_m of the members", nullable=True),
            ListOf("open", Float("openness", 0.0, 1.0), 360,
                   "per sector: mean fuzzy membership mu of its VFH sectors (1: open)"),
            _angle("back", "bearing of the way the swarm came, leader frame; null: not moved",
                   nullable=True),
        ),
        _schema(
            "plan", "swarm memberships and branch/merge events (system agent -> all)",
            ListOf("swarms", MapOf("swarm", Int("swarm", 0, MAX_ID), _maybe_id("leader", "leader"),
                                   _members(), Int("agent", 0, MAX_ID, "serving pool agent"),
                                   TupleOf("toward", _step(), _angle("angle", "direction"),
                                           nullable=True, optional=True,
                                           doc="after a branch: the swarm's direction, in its "
                                               "leader's frame of the reports of that step; "
                                               "null: none")),
                   MAX_SWARMS, "every swarm and its members"),
            ListOf("events", MapOf("event", _step(), Str("kind", 32, "branch, merge, ..."),
                                   _maybe_id("swarm", "swarm concerned"), Str("detail", 256)),
                   256, "events decided in this step"),
            TupleOf("thresholds", Int("th_b", 0, MAX_MEMBERS, "branch threshold"),
                    Int("th_i", 0, MAX_MEMBERS, "integrate threshold"), nullable=True,
                    doc="Method C: the (th_b, th_i) in force, the system policy's (with an "
                        "eq. 7 policy, the config's); null in A, B"),
        ),
        _schema(
            "clock", "step barrier: step t is open (sim -> all)",
            ListOf("alive", _robot("robot"), MAX_MEMBERS * 4, "robot ids alive in step t"),
            ListOf("reported", _robot("robot"), MAX_MEMBERS * 4,
                   "robots that published their report stamped t-1"),
            ListOf("swarms", Int("swarm", 0, MAX_ID), MAX_SWARMS,
                   "swarms whose agent published cmd and stats stamped t-1"),
            Bool("planned", "the system agent published its plan stamped t-1"),
            ListOf("faults", FreeMap("fault", 64), 64,
                   "live faults, each with the step it takes effect (runtime/bus/impairment.py)"),
            Bool("final", "the episode is over: every role exits"),
            MapOf("links",
                  ListOf("swarms", Int("swarm", 0, MAX_ID), MAX_SWARMS,
                         "swarm agents with a place, in row order after the system agent"),
                  ListOf("places", Int("place", -1, MAX_ID), MAX_SWARMS,
                         "each one's place: the robot it rides on, -1 the base station"),
                  Int("robots", 1, MAX_ID, "robots of the run (places 0..robots-1, then the base)"),
                  ListOf("loss", Float("p", 0.0, 1.0), MAX_LINKS,
                         "loss probability of a copy sent in step t, agent row by place column"),
                  nullable=True,
                  doc="the geometry radio's link state of step t (runtime/bus/impairment.py "
                      "LinkState); null without a geometry rule"),
        ),
        _schema("probe", "before step 0: the sim asks every role to answer (sim -> all)",
                Int("round", 1, MAX_STEP, "probe round; each role answers every round once")),
        _schema("ready", "a role's answer to a probe, sent on each of its sessions (role -> sim)",
                Str("role", 64, "e.g. robot/3"), Int("round", 1, MAX_STEP, "the probe's round"),
                ListOf("links", Str("link", 16, "body or radio"), 2,
                       "the links the answering session carries")),
        _schema("done", "a role finished step t (role -> sim)", Str("role", 64, "e.g. robot/3"),
                ListOf("swarms", Int("swarm", 0, MAX_ID), MAX_SWARMS,
                       "swarms whose cmd and stats this role published in step t")),
        _schema("frame", "what the telemetry shows of one step (sim -> telemetry)",
                Float("sim_time", 0.0, 1e9, "simulated time [s]"),
                ListOf("positions", Float("coord", -COORD, COORD), 2 * MAX_MEMBERS,
                       "robot positions, flattened x0, y0, x1, y1, ... [m] (world frame)"),
                ListOf("headings", Float("heading", -TAU, TAU), MAX_MEMBERS, "[rad]"),
                ListOf("swarm_ids", Int("swarm", -1, MAX_ID), MAX_MEMBERS, "-1: alone"),
                ListOf("leaders", Bool("leader"), MAX_MEMBERS, "leads its swarm"),
                ListOf("alive", Bool("alive"), MAX_MEMBERS, "robot works"),
                ListOf("explored", Int("cell", 0, 2**31 - 1), MAX_ARRAY,
                       "flat indices (row * cols + col) of cells explored since the last frame"),
                FreeMap("scalars", 64, "named scalars: exploration_rate, swarm_count, ...")),
        _schema("event", "a branch / merge / fault / failover event (sim -> telemetry)",
                Str("kind", 32,
                    "branch, merge, join, lost, dissolve, form, leader, failover, fault, ..."),
                _maybe_id("swarm", "swarm concerned"), Str("detail", 256)),
        _schema("role_stats", "a role's counters at exit (role -> sim)",
                Str("role", 64, "e.g. robot/3"),
                FreeMap("links", 64, "sent / delivered / dropped / lost per link class"),
                FreeMap("rejected", 64, "rejected messages per kind"),
                ListOf("late", TupleOf("copy", _step(), Str("key", 32, "key family")), 64,
                       "the first copies this role waited for in vain: step, key family",
                       optional=True, default=[])),
        _schema(
            "fault", "an operator's command: a radio fault, heal or show on admin/fault, a "
            "network fault to record on admin/net (operator -> sim; step: 0)",
            Str("id", 64, "request id, one chunk of [A-Za-z0-9_.-]: the sim answers on "
                "admin/ack/<nonce> and applies a repeated id only once"),
            Str("action", 32, "loss, delay, jitter, burst, partition, heal, show; on admin/net "
                "cut-radio, pause, ..."),
            FreeMap("args", 64, "arguments of the action (see runtime/bus/impairment.py)"),
        ),
        _schema(
            "fault_ack", "the sim's answer to one operator command (sim -> operator)",
            Str("id", 64, "the command's request id"),
            Str("action", 32, "the command's action"),
            Bool("accepted", "applied (show: answered); false: refused, nothing changed"),
            Int("from_step", -1, MAX_STEP, "first step the command acts on; -1: none"),
            Str("reason", 256, "why it was refused (empty when accepted)"),
            ListOf("rules", _RULE, MAX_RULES, "every impairment rule of the run after the "
                   "command, in order (config and live)"),
        ),
        _schema(
            "status", "a live run's state, published twice a second (sim -> operator)",
            Str("phase", 16, "starting (waiting for the roles), running, ended"),
            Int("steps", 0, MAX_STEP, "episode length"),
            Str("method", 16, "A, B, random"),
            Str("env", 256, "the environment"),
            Float("elapsed", 0.0, 1e9, "seconds since step 0 [s]"),
            Float("rate", 0.0, 1e9, "steps per second over the last few seconds"),
            Float("exploration_rate", 0.0, 1.0, "R(t) of eq. 9"),
            ListOf("swarms", MapOf("swarm", Int("swarm", 0, MAX_ID), _maybe_id("leader", "leader"),
                                   _members(), Int("agent", 0, MAX_ID, "serving pool agent")),
                   MAX_SWARMS, "every swarm of the plan in force"),
            ListOf("roles", MapOf("role", Str("role", 64, "robot/3, swarm-agent/1, system, "
                                              "telemetry"),
                                  Bool("alive", "its liveliness token is present"),
                                  Int("last_step", -1, MAX_STEP, "newest step whose message of "
                                      "it the sim applied (-1: none yet; telemetry: -1)")),
                   MAX_MEMBERS * 4, "every role of the run"),
            ListOf("rules", _RULE, MAX_RULES, "every impairment rule (config and live)"),
            Bool("exact", "the lockstep verdict so far: no step had a late message or a failed "
                 "robot outside an injected fault (result.json's lockstep)"),
            Int("degraded_steps", 0, MAX_STEP, "steps with such an issue so far"),
            Int("last_degraded", -1, MAX_STEP, "the newest such step (-1: none)"),
            ListOf("waiting", Str("role", 64), MAX_MEMBERS * 4,
                   "roles the open step still waits for"),
            Float("waiting_for", 0.0, 1e9, "seconds the open step has waited so far [s]"),
        ),
        _schema(
            "join", "a robot process asks the sim for an id (robot -> sim)",
            Str("nonce", 64, "unique per process; the answer comes on body/join/<nonce>"),
            _maybe_id("want", "the id asked for"),
        ),
        _schema(
            "join_ack", "the sim's answer to a join request (sim -> robot)",
            Str("nonce", 64, "the request's nonce"),
            _robot(doc="the id granted"),
        ),
    )
}
