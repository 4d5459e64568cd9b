"""The typed validators: each message type compiled to a msgspec Struct, checked in C.

``v`` and ``type`` are literal fields and every bound a constraint, so a valid message is
unpacked and checked in one C pass, and packed from the checked Struct: the bytes are those of
a plain msgpack map in schema order, as a foreign client sends them. Free maps (JSON-like
values) are typed ``dict[str, Any]`` and then walked by ``_plain_value``, which refuses anything
the reference checker (runtime/bus/reference.py) or the reference unpacker's limits might not
accept; whatever the typed path refuses is decided by the reference path, which names the kind.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from swarmrt.runtime.bus.fields import (
    FREE_MAP_DEPTH,
    MAX_ARRAY,
    MAX_MAP,
    MAX_STR_BYTES,
    MSGPACK_INTS,
    SCHEMA_VERSION,
    Field,
    type_name,
)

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
    if value is None or t is bool:
        return
    if t is int:
        if not MSGPACK_INTS[0] <= value <= MSGPACK_INTS[1]:
            raise _Refused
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

    def __init__(self, name: str, fields: tuple[Field, ...]) -> None:
        head = (("v", Literal[SCHEMA_VERSION]), ("type", Literal[name]))
        self.struct = _struct(name, fields, head)
        self.decoder = msgspec.msgpack.Decoder(self.struct)
        self.to_dict = _struct_to_dict(fields)
        self.free = _has_free(fields)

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
            checked = self.decoder.decode(ENCODER.encode(message))
        if self.free:
            self.to_dict(checked)  # the free maps' extra check
        return ENCODER.encode(checked)


def _numpy_hook(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise NotImplementedError(f"cannot pack {type_name(value)}")


ENCODER = msgspec.msgpack.Encoder(enc_hook=_numpy_hook)
TYPED_FAILURES = (msgspec.MsgspecError, _Refused, TypeError, ValueError, OverflowError)


class _TypeOnly(msgspec.Struct):
    type: str


_PEEK = msgspec.msgpack.Decoder(_TypeOnly)


def peek_type(payload: bytes) -> str:
    """The ``type`` of a payload without decoding the rest; raises on anything else."""
    return _PEEK.decode(payload).type
