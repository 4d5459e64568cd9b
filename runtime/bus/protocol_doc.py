"""The generated regions of docs/protocol.md, and the check that the whole document names only
keys the bus declares (keys.ROUTES) and tables that are current (keys.ROUTES, messages.SCHEMAS).

docs/protocol.md is prose written by hand, with regions this module owns. A region is the lines
between ``<!-- generated: NAME -->`` and ``<!-- end -->``, each marker a line of its own:

- ``keys``: every key family of :data:`~swarmrt.runtime.bus.keys.ROUTES` (pattern, link class,
  publishers, subscribers, message type, meaning, the topics of a ``<topic>`` family);
- ``messages``: every message type of :data:`~swarmrt.runtime.bus.messages.SCHEMAS` with every
  field, its type, range and meaning, and whether it may be absent (``optional``, with the
  value it then decodes as).

From the repository's root (the path is optional, ``docs/protocol.md`` by default):

- ``python -m swarmrt.runtime.bus.protocol_doc --write [PATH]`` rewrites the body of every
  region in place and leaves every other line of the file as it is;
- ``python -m swarmrt.runtime.bus.protocol_doc --check [PATH]`` changes nothing, and exits 1 when
  a region's body differs from what the code declares (it prints the diff) or when a key name
  anywhere in the document, prose and regions alike, is not a key of ROUTES (it prints each with
  its line). Both exit 2, changing nothing, when the file is missing or its markers are broken:
  a region missing, twice, unknown, unclosed or nested.

A *key name* is a span in backquotes whose first chunk is the first chunk of a ROUTES pattern
(``body``, ``sim``, ``ctl``, ``alive``, ``radio``, ``telemetry``, ``admin``) followed by ``/``,
optionally below ``swarmrt/<run_id>/`` (file names such as ``sim/world.py`` are not keys). It
must match at least one key of a family, where ``<role>`` stands for the role names of the
family's publishers (``robot/<id>``, ``swarm-agent/<k>``, ``system``, ``sim``, ``telemetry``;
their liveliness tokens in ``alive/<role>``: ``system-agent`` for the system agent) and
``<topic>`` for the family's declared topics (``Route.topics``). In a key name, ``*`` is one
chunk and ``**`` any number (Zenoh), ``...`` one or more; a number stands where an id does;
the placeholders are ``<id>``, ``<robot>``, ``<i>`` (a robot id), ``<k>`` (a pool agent's
index), ``<sid>``, ``<swarm>`` (a swarm id), ``<nonce>``, and ``<role>``, ``<name>`` for a whole
role name and ``<topic>`` for a whole topic. So ``admin/bogus``, ``telemetry/x/y``,
``ctl/done/nobody`` and ``ctl/done/telemetry`` (the bridge sends no ``done``) are errors.
tests/test_protocol_doc.py runs ``--check`` on the repository's file.
"""

from __future__ import annotations

import argparse
import difflib
import re
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from swarmrt.runtime.bus.fields import Field
from swarmrt.runtime.bus.keys import ROUTES, Route
from swarmrt.runtime.bus.messages import SCHEMAS
from swarmrt.runtime.bus.security import roster

DEFAULT_PATH = Path("docs/protocol.md")
END = "<!-- end -->"
_BEGIN_RE = re.compile(r"^<!-- generated: ([a-z][a-z-]*) -->$")


def field_type(f: Field) -> str:
    """A short type description of a field."""
    if f.kind in ("int", "float"):
        span = f" in [{_num(f.lo)}, {_num(f.hi)}]" if f.lo is not None else ""
        text = f"{f.kind}{span}"
    elif f.kind == "str":
        text = f"str (<= {f.max_len} chars)"
    elif f.kind == "list":
        text = f"list (<= {f.max_len}) of {field_type(f.item)}"
    elif f.kind == "tuple":
        text = "[" + ", ".join(f"{p.name}: {field_type(p)}" for p in f.fields) + "]"
    elif f.kind == "map":
        text = "map {" + ", ".join(f"{p.name}: {field_type(p)}" for p in f.fields) + "}"
    elif f.kind == "free":
        text = f"map of str to JSON-like values (<= {f.max_len} entries)"
    else:
        text = f.kind
    if f.nullable:
        text += " or null"
    if f.optional:
        text += f" (optional; absent: {_value(f.default)})"
    return text


def _value(x: object) -> str:
    """A default value as the tables write it (msgpack's JSON-like values)."""
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, list | tuple):
        return "[" + ", ".join(_value(v) for v in x) + "]"
    return repr(x) if isinstance(x, str) else _num(x)


def _num(x: float | None) -> str:
    if x is None:
        return "-inf"
    return f"{x:g}" if isinstance(x, float) else str(x)


def routes_table() -> str:
    """Every key family: pattern, link class, publishers, subscribers, message type."""
    rows = ["## Keys", "", "| key (below swarmrt/<run_id>/) | link | published by | "
            "subscribed by | message | meaning |", "|---|---|---|---|---|---|"]
    for r in ROUTES.values():
        topics = (f"; `<topic>` is one of {', '.join(f'`{t}`' for t in r.topics)}"
                  if r.topics else "")
        rows.append(f"| `{r.pattern}` | {r.link} | {', '.join(r.publishers)} | "
                    f"{', '.join(r.subscribers)} | {r.message or '(none)'} | {r.doc}{topics} |")
    return "\n".join(rows) + "\n"


def schemas_section() -> str:
    """Every message type with every field, its type, range and unit."""
    out = ["## Messages", ""]
    for name, schema in SCHEMAS.items():
        out += [f"### `{name}`", "", schema.doc, "", "| field | type | meaning |",
                "|---|---|---|"]
        for f in schema.fields:
            out.append(f"| `{f.name}` | {field_type(f)} | {f.doc} |")
        out.append("")
    return "\n".join(out)


REGIONS: dict[str, Callable[[], str]] = {"keys": routes_table, "messages": schemas_section}
"""Every region of the document, by name, and the function that writes its body."""


# -- regions -------------------------------------------------------------------------------------


class MarkerError(ValueError):
    """The document's region markers are broken (missing, twice, unknown, unclosed, nested)."""


@dataclass(frozen=True)
class Region:
    """One generated region: its name and the character span of its body in the document."""

    name: str
    start: int
    end: int


def regions(text: str) -> list[Region]:
    """Every region of ``text`` in order; :class:`MarkerError` naming the line when the markers
    are broken or a region of :data:`REGIONS` is absent."""
    found: list[Region] = []
    open_name, open_line, body_start, pos = None, 0, 0, 0
    for number, line in enumerate(text.splitlines(keepends=True), 1):
        bare = line.rstrip("\n")
        if bare.startswith("<!-- generated"):
            m = _BEGIN_RE.match(bare)
            if m is None or m.group(1) not in REGIONS:
                raise MarkerError(f"line {number}: {bare!r} is not the start of a known region "
                                  f"(<!-- generated: NAME -->, NAME one of {sorted(REGIONS)})")
            if open_name is not None:
                raise MarkerError(f"line {number}: region {m.group(1)!r} starts inside region "
                                  f"{open_name!r} (opened on line {open_line})")
            if any(r.name == m.group(1) for r in found):
                raise MarkerError(f"line {number}: region {m.group(1)!r} appears twice")
            open_name, open_line, body_start = m.group(1), number, pos + len(line)
        elif bare == END:
            if open_name is None:
                raise MarkerError(f"line {number}: {END} outside any region")
            found.append(Region(open_name, body_start, pos))
            open_name = None
        pos += len(line)
    if open_name is not None:
        raise MarkerError(f"region {open_name!r} (line {open_line}) has no {END} line")
    missing = sorted(set(REGIONS) - {r.name for r in found})
    if missing:
        raise MarkerError(f"no region {missing}: add <!-- generated: NAME --> and {END} lines")
    return found


def render(text: str) -> str:
    """``text`` with the body of every region rewritten from the code, the rest unchanged."""
    out, pos = [], 0
    for r in regions(text):
        out += [text[pos:r.start], REGIONS[r.name]()]
        pos = r.end
    return "".join(out) + text[pos:]


def stale(text: str) -> list[tuple[str, str]]:
    """``(name, unified diff)`` of every region whose body differs from what the code says."""
    out = []
    for r in regions(text):
        have, want = text[r.start:r.end], REGIONS[r.name]()
        if have != want:
            diff = difflib.unified_diff(have.splitlines(keepends=True),
                                        want.splitlines(keepends=True),
                                        f"{r.name} (in the document)", f"{r.name} (from the code)")
            out.append((r.name, "".join(diff)))
    return out


# -- key names -----------------------------------------------------------------------------------

_HEADS = frozenset(r.pattern.split("/", 1)[0] for r in ROUTES.values())
_FILE_RE = re.compile(r"\.(py|md|json|toml|ya?ml|txt|png|sh)$")
_SPAN_RE = re.compile(r"`([^`\n]+)`")
_ONE_OF = {"<id>": "robot", "<robot>": "robot", "<i>": "robot", "<k>": "pool", "<sid>": "swarm",
           "<swarm>": "swarm", "<nonce>": "nonce"}
_WHOLE = {"<role>": "role", "<name>": "role", "<topic>": "topic"}


@dataclass(frozen=True)
class _Chunk:
    """One chunk of a family's key: a literal, or a placeholder of type ``kind``; ``slot`` is
    "role" or "topic" when the chunk is part of that placeholder's value."""

    text: str
    kind: str = "literal"
    slot: str | None = None


def _role_names(route: Route) -> list[list[_Chunk]]:
    """The values ``<role>`` takes in ``route``: the names (for ``alive``, the liveliness tokens)
    of its publishers, a robot's id and a pool agent's index as typed chunks."""
    out = []
    for who in roster(1, 1):
        name = who.token if route.family == "alive" else who.name
        if who.kind not in route.publishers or name is None:
            continue
        chunks = name.split("/")
        if who.number is not None:
            chunks[-1] = f"<{'robot' if who.kind == 'robot' else 'pool'}>"
        out.append([_Chunk(c, c[1:-1] if c.startswith("<") else "literal", "role")
                    for c in chunks])
    return out


def _instances(route: Route) -> Iterator[list[_Chunk]]:
    """Every shape of a key of ``route`` (one per role name or topic its placeholder takes)."""
    shapes: list[list[_Chunk]] = [[]]
    for chunk in route.pattern.split("/"):
        if chunk == "<role>":
            values = _role_names(route)
        elif chunk == "<topic>":
            values = [[_Chunk(t, "literal", "topic")] for t in route.topics]
        elif chunk.startswith("<"):
            values = [[_Chunk(chunk, chunk[1:-1])]]
        else:
            values = [[_Chunk(chunk)]]
        shapes = [s + v for s in shapes for v in values]
    yield from shapes


def _one(doc: str, key: _Chunk) -> bool:
    """Whether one chunk of a key name stands for one chunk of a family's key."""
    if doc == "*":
        return True
    if doc in _ONE_OF:
        return key.kind == _ONE_OF[doc]
    if key.kind in ("robot", "pool", "swarm"):
        return re.fullmatch(r"0|[1-9][0-9]{0,8}", doc) is not None
    if key.kind == "nonce":
        return re.fullmatch(r"[A-Za-z0-9_.-]+", doc) is not None
    return doc == key.text


def _fits(doc: list[str], key: list[_Chunk]) -> bool:
    """Whether the key name's chunks ``doc`` match the family key's chunks ``key``."""
    if not doc:
        return not key
    head, rest = doc[0], doc[1:]
    if head in ("**", "..."):
        least = 0 if head == "**" else 1
        return any(_fits(rest, key[n:]) for n in range(least, len(key) + 1))
    if head in _WHOLE:
        slot = _WHOLE[head]
        n = 0
        while n < len(key) and key[n].slot == slot:
            n += 1
        return n > 0 and _fits(rest, key[n:])
    return bool(key) and _one(head, key[0]) and _fits(rest, key[1:])


def key_name(span: str) -> str | None:
    """The key of a backquoted span below ``swarmrt/<run_id>/``, or None if it is no key name."""
    chunks = span.split("/")
    if chunks[0] == "swarmrt" and len(chunks) >= 2:
        rest = chunks[2:]
        return None if rest in ([], ["<rest>"], ["**"]) else "/".join(rest)
    if chunks[0] in _HEADS and len(chunks) > 1 and not _FILE_RE.search(span):
        return span
    return None


def families(name: str) -> list[str]:
    """The ROUTES families with a key the key name ``name`` (below ``swarmrt/<run_id>/``)
    matches; none when it names no key of the bus."""
    doc = name.split("/")
    return [route.family for route in ROUTES.values()
            if any(_fits(doc, shape) for shape in _instances(route))]


def is_declared(name: str) -> bool:
    """Whether the key name ``name`` (below ``swarmrt/<run_id>/``) matches a key of ROUTES."""
    return bool(families(name))


def unknown_keys(text: str) -> list[tuple[int, str]]:
    """``(line, span)`` of every backquoted key name of ``text`` that is no key of ROUTES."""
    out = []
    for number, line in enumerate(text.splitlines(), 1):
        for m in _SPAN_RE.finditer(line):
            name = key_name(m.group(1))
            if name is not None and not is_declared(name):
                out.append((number, m.group(1)))
    return out


# -- command line --------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """``--write`` or ``--check`` one document; the exit status as described above."""
    parser = argparse.ArgumentParser(
        prog="python -m swarmrt.runtime.bus.protocol_doc",
        description="Rewrite (--write) or check (--check) the generated regions of the protocol "
                    "document, and check every key name it quotes against keys.ROUTES.")
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--write", action="store_true", help="rewrite the regions in place")
    mode.add_argument("--check", action="store_true",
                      help="exit 1 if a region is stale or a key name unknown")
    parser.add_argument("path", nargs="?", type=Path, default=DEFAULT_PATH)
    args = parser.parse_args(argv)
    try:
        text = args.path.read_text(encoding="utf-8")
        if args.write:
            new = render(text)
            if new != text:
                args.path.write_text(new, encoding="utf-8")
            names = ", ".join(r.name for r in regions(new))
            print(f"{args.path}: regions {names} "
                  f"{'rewritten' if new != text else 'already current'}")
            return 0
        problems = stale(text)
        unknown = unknown_keys(text)
    except (OSError, UnicodeDecodeError, MarkerError) as err:
        print(f"{args.path}: {err}", file=sys.stderr)
        return 2
    for name, diff in problems:
        print(f"{args.path}: region {name!r} is stale (run --write):\n{diff}", file=sys.stderr)
    for number, span in unknown:
        print(f"{args.path}:{number}: `{span}` is not a key of ROUTES (runtime/bus/keys.py)",
              file=sys.stderr)
    if problems or unknown:
        return 1
    print(f"{args.path}: regions {', '.join(r.name for r in regions(text))} current; every key "
          "name is a key of ROUTES")
    return 0


if __name__ == "__main__":
    sys.exit(main())
