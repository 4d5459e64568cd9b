"""The reference validators: one Python checker per field, which names what is wrong.

Each :class:`~swarmrt.runtime.bus.fields.Field` compiles to a checker closure (built once per
schema) that returns the value normalised (ints in float fields become floats, numpy values
plain ones) or raises :class:`Invalid`. Paths such as "report.contacts[2][1]" are only built for
invalid values: Invalid collects the segments on its way up and ``Schema.validate`` turns it
into a :class:`~swarmrt.runtime.bus.fields.Rejected`. The typed path (runtime/bus/typed.py)
decides valid messages; this one decides, and names, everything the typed path refuses.
"""

from __future__ import annotations

import itertools
import math
import numbers
from collections.abc import Callable
from typing import Any

import numpy as np

from swarmrt.runtime.bus.fields import (
    FREE_MAP_DEPTH,
    MAX_STR_BYTES,
    MSGPACK_INTS,
    Field,
    type_name,
)

Checker = Callable[[Any], Any]


class Invalid(Exception):
    def __init__(self, kind: str, what: str) -> None:
        super().__init__(what)
        self.kind, self.what, self.segments = kind, what, []

    def at(self, segment: str) -> Invalid:
        self.segments.append(segment)
        return self



def _null(f: Field) -> None:
    if not f.nullable:
        raise Invalid("schema", "null is not allowed here")


def _to_int(x: Any) -> int:
    if isinstance(x, numbers.Integral) and not isinstance(x, bool | np.bool_):
        return int(x)
    raise Invalid("schema", f"expected int, got {type_name(x)}")


def _to_float(x: Any) -> float:
    if isinstance(x, numbers.Real) and not isinstance(x, bool | np.bool_):
        return float(x)
    raise Invalid("schema", f"expected float, got {type_name(x)}")


def _to_list(x: Any) -> list[Any]:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, tuple):
        return list(x)
    raise Invalid("schema", f"expected list, got {type_name(x)}")


def _bounds(f: Field) -> tuple[float, float]:
    return (-math.inf if f.lo is None else f.lo), (math.inf if f.hi is None else f.hi)


def _out_of_range(f: Field, x: float) -> Invalid:
    return Invalid("range", f"{x!r} outside [{f.lo}, {f.hi}]")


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
            raise Invalid("nonfinite", f"{x!r} is not finite")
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
        raise Invalid("schema", f"expected bool, got {type_name(x)}")

    return check


def _str_checker(f: Field) -> Checker:
    max_len = math.inf if f.max_len is None else f.max_len

    def check(x: Any) -> str | None:
        if type(x) is not str:
            if x is None:
                return _null(f)
            if not isinstance(x, str):
                raise Invalid("schema", f"expected str, got {type_name(x)}")
        if len(x) > max_len:
            raise Invalid("range", f"string of {len(x)} characters, at most {max_len}")
        return x

    return check


def _first_bad(checkers: Any, items: list[Any], err: Invalid) -> Invalid:
    """Locate the failing item (only on the error path) and add its index to the path."""
    for i, (c, x) in enumerate(zip(checkers, items, strict=False)):
        try:
            c(x)
        except Invalid:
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
            raise Invalid("range", f"list of {len(x)} items, at most {max_len}")
        try:
            return [item(v) for v in x]
        except Invalid as err:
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
            raise Invalid("schema", f"expected {len(items)} items, got {len(x)}")
        try:
            return [c(v) for c, v in zip(items, x, strict=True)]
        except Invalid as err:
            raise _first_bad(items, x, err) from None

    return check


def map_checker(fields: tuple[Field, ...], nullable: bool = False) -> Checker:
    names = frozenset(f.name for f in fields)
    specs = [(f.name, _compile(f), f.optional, f.default) for f in fields]

    def check(d: Any) -> dict[str, Any] | None:
        if type(d) is not dict:
            if d is None and nullable:
                return None
            raise Invalid("schema", "null is not allowed here" if d is None
                           else f"expected map, got {type_name(d)}")
        if not d.keys() <= names:
            extra = [k for k in d if k not in names]
            raise Invalid("schema", f"unexpected field(s) {extra!r}; expected "
                                     f"{[f.name for f in fields]}")
        out = {}
        for name, c, optional, default in specs:
            if name not in d:
                if not optional:
                    raise Invalid("schema", "missing field").at(f".{name}")
                out[name] = list(default) if isinstance(default, list) else default
                continue
            try:
                out[name] = c(d[name])
            except Invalid as err:
                raise err.at(f".{name}") from None
        return out

    return check


def _free_value(value: Any, depth: int) -> Any:
    if value is None or isinstance(value, bool | str):
        if isinstance(value, str) and len(value) > MAX_STR_BYTES:
            raise Invalid("range", f"string of {len(value)} characters")
        return value
    if isinstance(value, numbers.Integral) and not isinstance(value, np.bool_):
        if not MSGPACK_INTS[0] <= int(value) <= MSGPACK_INTS[1]:
            raise Invalid("range", f"integer {int(value)} does not fit in 64 bits")
        return int(value)
    if isinstance(value, numbers.Real):
        return _ANY_FLOAT(value)
    if depth >= FREE_MAP_DEPTH:
        raise Invalid("range", f"nested deeper than {FREE_MAP_DEPTH}")
    if isinstance(value, dict):
        return _free_map(value, depth + 1)
    items, out = value if isinstance(value, list) else _to_list(value), []
    for i, x in enumerate(items):
        try:
            out.append(_free_value(x, depth + 1))
        except Invalid as err:
            raise err.at(f"[{i}]") from None
    return out


def _free_map(value: dict[Any, Any], depth: int) -> dict[str, Any]:
    out = {}
    for k, x in value.items():
        if not isinstance(k, str):
            raise Invalid("schema", f"map key {k!r} is not a string")
        try:
            out[k] = _free_value(x, depth)
        except Invalid as err:
            raise err.at(f".{k}") from None
    return out


def _free_checker(f: Field) -> Checker:
    max_len = math.inf if f.max_len is None else f.max_len

    def check(x: Any) -> dict[str, Any] | None:
        if not isinstance(x, dict):
            if x is None:
                return _null(f)
            raise Invalid("schema", f"expected map, got {type_name(x)}")
        if len(x) > max_len:
            raise Invalid("range", f"map of {len(x)} entries, at most {max_len}")
        return _free_map(x, 1)

    return check


def _compile(f: Field) -> Checker:
    if f.kind == "map":
        return map_checker(f.fields, f.nullable)
    return _BUILDERS[f.kind](f)


_BUILDERS: dict[str, Callable[[Field], Checker]] = {
    "int": _int_checker, "float": _float_checker, "bool": _bool_checker, "str": _str_checker,
    "list": _list_checker, "tuple": _tuple_checker, "free": _free_checker,
}
_ANY_FLOAT = _float_checker(Field("value", "float"))
