"""The schema language of bus messages: fields, their bounds, and the rejection error.

A message type (:class:`~swarmrt.runtime.bus.messages.Schema`) is a tuple of :class:`Field`
built with the constructors below (:func:`Int`, :func:`Float`, ..., :func:`FreeMap`); the limits
here bound what any payload may hold, whatever its type. Each field compiles to two
validators that agree: a Python checker (runtime/bus/reference.py), which names what is wrong,
and a msgspec constraint (runtime/bus/typed.py), which checks a valid message in C.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

SCHEMA_VERSION = 1
MAX_PAYLOAD = 64 * 1024
MAX_STR_BYTES = 4096
MAX_ARRAY = 16384
MAX_MAP = 1024
FREE_MAP_DEPTH = 4
MSGPACK_INTS = (-(2**63), 2**64 - 1)
"""The integers msgpack can carry (int64 and uint64): a free-map integer outside is refused."""

FIELD_KINDS = ("int", "float", "bool", "str", "list", "tuple", "map", "free")
DECODE_KINDS = ("oversized", "malformed", "version", "type", "schema", "nonfinite", "range")
RECEIVER_KINDS = ("stale", "future", "sender")
SENDER_KINDS = DECODE_KINDS + RECEIVER_KINDS
"""What a sender's message can be rejected for."""
OWN_KINDS = ("handler",)
"""What a receiver's own bug is counted as: a valid message whose handler raised."""
KINDS = SENDER_KINDS + OWN_KINDS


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


def type_name(value: Any) -> str:
    """The name of ``value``'s type, for rejection details."""
    return type(value).__name__
