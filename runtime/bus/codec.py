"""The msgpack codec of bus messages, validated at the boundary (docs/design.md §3).

Every message is a msgpack map ``{"v": SCHEMA_VERSION, "type": <name>, "step": int, ...}`` of a
type in :data:`~swarmrt.runtime.bus.messages.SCHEMAS` (the one place where message types are
documented). :func:`encode` validates before packing; :func:`decode` never raises anything
but :class:`~swarmrt.runtime.bus.fields.Rejected`, whose ``kind`` is one of ``DECODE_KINDS``:

- ``oversized``: payload longer than ``MAX_PAYLOAD`` (checked before unpacking),
- ``malformed``: not msgpack, not a map, trailing bytes, an extension type, or beyond the
  unpacker's size limits,
- ``version``: ``v`` missing or not ``SCHEMA_VERSION``,
- ``type``: ``type`` missing, unknown, or not the expected one,
- ``schema``: a field missing, extra, or of the wrong type,
- ``nonfinite``: NaN or infinity in a float field,
- ``range``: a number outside its range, a string or list longer than allowed.

Receivers add kinds of their own (``RECEIVER_KINDS``): ``stale`` (a step older than the
one awaited), ``future`` (a step too far ahead of the receiver's) and ``sender`` (a message
whose id disagrees with its key, or an unknown id); and ``handler`` (``OWN_KINDS``: a valid
message whose handler raised, our bug, counted so that result.json shows it).
:class:`Rejections` counts rejections per (role, kind) and logs the first of each.

Two validators are built from each schema, and they agree. The *typed* one
(runtime/bus/typed.py) is a msgspec Struct per message type, so a valid message is unpacked and
checked in C in one pass, and packed from the checked Struct. The *reference* one
(runtime/bus/reference.py) is a Python checker per field; it runs only when the typed one
refuses a payload, to name the rejection's kind and path exactly. The typed path accepts a
subset of what the reference accepts (free maps get a conservative extra check), and whatever it
refuses goes to the reference, so the two together accept and reject exactly what the reference
alone does (tests/test_codec.py checks this under hypothesis).
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from typing import Any

import msgpack

from swarmrt.runtime.bus.fields import (
    MAX_ARRAY,
    MAX_MAP,
    MAX_PAYLOAD,
    MAX_STR_BYTES,
    SCHEMA_VERSION,
    Rejected,
    type_name,
)
from swarmrt.runtime.bus.messages import SCHEMAS, Schema
from swarmrt.runtime.bus.typed import TYPED_FAILURES, peek_type

log = logging.getLogger(__name__)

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
    except TYPED_FAILURES:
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
        raise Rejected("malformed", f"payload of type {type_name(payload)}, expected bytes")
    if len(payload) > MAX_PAYLOAD:
        raise Rejected("oversized", f"{len(payload)} bytes > {MAX_PAYLOAD}")
    try:
        obj = msgpack.unpackb(
            payload, raw=False, strict_map_key=True, use_list=True, max_str_len=MAX_STR_BYTES,
            max_bin_len=MAX_PAYLOAD, max_array_len=MAX_ARRAY, max_map_len=MAX_MAP, max_ext_len=0,
            ext_hook=_no_ext,
        )
    except Exception as exc:  # any failure of the unpacker means the bytes are not a message
        raise Rejected("malformed", f"not a msgpack message ({type_name(exc)}: {exc})") from None
    if not isinstance(obj, dict):
        raise Rejected("malformed", f"top level is {type_name(obj)}, expected a map")
    return obj


def decode(payload: bytes, expected_type: str | None = None) -> dict[str, Any]:
    """Unpack and validate one message; return its map (with ``v``, ``type`` and fields).

    Raises only :class:`Rejected`. With ``expected_type``, any other type is rejected ("type").
    """
    if isinstance(payload, bytes | bytearray | memoryview) and len(payload) <= MAX_PAYLOAD:
        try:
            name = expected_type if expected_type is not None else peek_type(payload)
            return SCHEMAS[name].typed.decode(payload)
        except (*TYPED_FAILURES, KeyError):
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
