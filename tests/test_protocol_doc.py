"""docs/protocol.md: its generated regions are the bus declaration, every key name it quotes is a
key of ROUTES, and it covers every key and field.

The document is prose written by hand with two regions (``keys``, ``messages``) that
:mod:`swarmrt.runtime.bus.protocol_doc` owns: ``python -m swarmrt.runtime.bus.protocol_doc
--write`` rewrites them in place, ``--check`` fails when they are stale or when a quoted key name
anywhere in the document is not a key of ``ROUTES``. These tests run ``--check`` on the
repository's file, prove on a copy that an edit inside a region is caught and undone by
``--write`` while an edit in the prose is kept, that ``admin/bogus``, ``telemetry/x/y`` and
``ctl/done/nobody`` fail the key check, and that broken markers are a clear error (exit 2).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from swarmrt.runtime.bus import fields, protocol_doc
from swarmrt.runtime.bus.keys import ROUTES
from swarmrt.runtime.bus.messages import SCHEMAS
from swarmrt.runtime.bus.protocol_doc import (
    END,
    REGIONS,
    field_type,
    regions,
    unknown_keys,
)

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "protocol.md"


def region(text: str, name: str) -> str:
    """The body of region ``name`` of ``text``."""
    r = next(r for r in regions(text) if r.name == name)
    return text[r.start:r.end]


def prose(text: str) -> str:
    """``text`` without the bodies of its regions."""
    out, pos = [], 0
    for r in regions(text):
        out.append(text[pos:r.start])
        pos = r.end
    return "".join(out) + text[pos:]


def check(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """``--check`` on ``path`` in this process: (exit status, what it printed on stderr)."""
    status = protocol_doc.main(["--check", str(path)])
    return status, capsys.readouterr().err


# -- the generator and the repository's document --------------------------------------------------


def test_the_repository_document_passes_check() -> None:
    """The documented command, run as documented (from the repository's root)."""
    done = subprocess.run([sys.executable, "-m", "swarmrt.runtime.bus.protocol_doc", "--check"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "keys, messages current" in done.stdout


def test_an_edit_in_a_region_is_caught_and_undone_and_an_edit_in_the_prose_is_kept(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    original = DOC.read_text()
    row = next(line for line in region(original, "keys").splitlines() if "`sim/clock`" in line)
    field = "| `nonce` | str (<= 64 chars) | the request's nonce |"
    assert field in region(original, "messages")
    note = "A sentence an author added to the prose, which no generator may erase.\n"
    edited = (original.replace(row, row.replace("| control |", "| radio |"))
              .replace(field, field.replace("64", "65"))
              .replace("## Joining\n", "## Joining\n\n" + note, 1))
    copy = tmp_path / "protocol.md"
    copy.write_text(edited)

    status, err = check(copy, capsys)
    assert status == 1
    assert "region 'keys' is stale" in err and "region 'messages' is stale" in err
    assert "-" + row.replace("| control |", "| radio |") in err and "+" + row in err
    assert copy.read_text() == edited  # --check changes nothing

    assert protocol_doc.main(["--write", str(copy)]) == 0
    rewritten = copy.read_text()
    assert rewritten == original.replace("## Joining\n", "## Joining\n\n" + note, 1)
    assert note in rewritten and row in rewritten and field in rewritten
    assert check(copy, capsys) == (0, "")


def test_write_changes_nothing_outside_the_regions(tmp_path: Path) -> None:
    """Stale regions with prose before, between and after them: only region bodies change."""
    names = list(REGIONS)
    text = ("# head\n\nprose `sim/clock`\n"
            + "".join(f"<!-- generated: {n} -->\nold {n}\n{END}\nbetween {n}\n" for n in names)
            + "tail, no newline at the end")
    copy = tmp_path / "doc.md"
    copy.write_text(text)
    assert protocol_doc.main(["--write", str(copy)]) == 0
    out = copy.read_text()
    assert prose(out) == prose(text)
    for name in names:
        assert region(out, name) == REGIONS[name]()


@pytest.mark.parametrize("name", ["admin/bogus", "telemetry/x/y", "ctl/done/nobody"])
def test_a_key_name_that_is_no_key_of_routes_fails_the_check(
        name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Anywhere in the document: a paragraph, the roles table, a region."""
    original = DOC.read_text()
    for place, edit in (("\n## Faults\n", f"\n## Faults\n\nSee `{name}`.\n"),
                        ("| `alive/sim` (on every session) |",
                         f"| `alive/sim` (on every session), `{name}` |"),
                        ("| `sim/clock` |", f"| `sim/clock`, `{name}` |")):
        assert place in original
        copy = tmp_path / "protocol.md"
        copy.write_text(original.replace(place, edit, 1))
        status, err = check(copy, capsys)
        assert status == 1, place
        assert f"`{name}` is not a key of ROUTES" in err, (place, err)
        assert err.count("is not a key of ROUTES") == 1, err


def test_the_key_check_sees_every_kind_of_key_name() -> None:
    """The three bogus names of the issue and their near misses fail; the shapes the document
    uses (wildcards, placeholders, role names, numbers, the run prefix) pass."""
    bad = ["admin/bogus", "telemetry/x/y", "ctl/done/nobody", "ctl/done/telemetry",
           "alive/system", "ctl/done/system-agent", "body/<k>/obs", "admin/<role>",
           "radio/swarm/<id>/cmd", "body/join/x/y", "sim/clock/x", "ctl/stats",
           "body/<its id>/obs", "swarmrt/r1/admin/bogus", "radio/**/nope", "admin/state",
           "admin/ack/x/y"]
    good = ["admin/fault", "admin/net", "admin/ack/r1", "admin/ack/<nonce>", "admin/status",
            "telemetry/frame", "telemetry/**",
            "ctl/done/**", "alive/system-agent", "ctl/*/system", "radio/swarm/*/...",
            "body/3/obs", "ctl/ready/telemetry", "alive/<name>", "admin/*", "ctl/stats/<role>",
            "ctl/stats/swarm-agent/0", "swarmrt/r1/body/3/cmd", "body/join/<nonce>"]
    text = "\n".join(f"- `{n}`" for n in bad + good) + "\n- `sim/world.py`, `robot/3`, `/radio/`"
    assert [span for _, span in unknown_keys(text)] == bad
    assert protocol_doc.families("ctl/*/system") == ["ready", "done", "role_stats"]
    assert protocol_doc.families("radio/**") == ["report", "swarm_cmd", "swarm_stats", "plan"]
    assert protocol_doc.families("alive/<role>") == ["alive"]
    assert protocol_doc.families("body/join/<nonce>") == ["join_ack"]


def test_every_family_is_named_in_the_prose() -> None:
    """The hand-written part names a key of every family (so the check has something to check
    everywhere, and the prose says who uses each key)."""
    names = [protocol_doc.key_name(m) for m in re.findall(r"`([^`\n]+)`", prose(DOC.read_text()))]
    named = {family for n in names if n is not None for family in protocol_doc.families(n)}
    assert len([n for n in names if n is not None]) >= 100
    assert named == set(ROUTES)


def test_the_declared_topics_are_the_ones_the_code_uses() -> None:
    """``Route.topics``, which the key check trusts, against every ``keys.admin("...")`` and
    ``keys.telemetry("...")`` of the runtime."""
    used: dict[str, set[str]] = {"admin": set(), "telemetry": set()}
    for path in (ROOT / "runtime").rglob("*.py"):
        for family, topic in re.findall(r"\.(admin|telemetry)\(\"([^\"]+)\"\)",
                                        path.read_text()):
            used[family].add(topic)
    for family, topics in used.items():
        assert set(ROUTES[family].topics) == topics, family


@pytest.mark.parametrize("mangle, message", [
    (lambda t: t[:t.rindex(END)], "has no <!-- end --> line"),
    (lambda t: t.replace(f"{END}\n", "", 1), "starts inside region 'keys'"),
    (lambda t: t.replace("<!-- generated: messages -->\n", ""), "outside any region"),
    (lambda t: t.replace("<!-- generated: keys -->", "<!-- generated: roles -->"),
     "not the start of a known region"),
    (lambda t: t.replace("<!-- generated: keys -->",
                         "<!-- generated: python tests/test_protocol_doc.py -->"),
     "not the start of a known region"),
    (lambda t: t + "<!-- generated: keys -->\nx\n<!-- end -->\n", "appears twice"),
    (lambda t: t.replace(f"{END}\n", "", 1).replace("<!-- generated: messages -->\n", ""),
     "no region ['messages']"),
])
def test_broken_markers_are_a_clear_error_and_nothing_is_written(
        mangle, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "protocol.md"
    broken = mangle(DOC.read_text())
    copy.write_text(broken)
    for mode in ("--check", "--write"):
        assert protocol_doc.main([mode, str(copy)]) == 2
        assert message in capsys.readouterr().err
        assert copy.read_text() == broken


def test_a_missing_file_is_a_clear_error(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert protocol_doc.main(["--check", str(tmp_path / "nope.md")]) == 2
    assert "nope.md" in capsys.readouterr().err


# -- what the document covers ----------------------------------------------------------------------


def test_every_route_and_every_field_is_documented() -> None:
    text = DOC.read_text()
    keys = region(text, "keys")
    for route in ROUTES.values():
        row = next((line for line in keys.splitlines() if f"| `{route.pattern}` |" in line),
                   None)
        assert row is not None, route.pattern
        assert route.link in row and all(p in row for p in route.publishers)
        assert all(s in row for s in route.subscribers)
        assert all(f"`{t}`" in row for t in route.topics)
    sections = re.split(r"^### ", region(text, "messages"), flags=re.M)[1:]
    documented = {s.split("`")[1]: s for s in sections}
    assert set(documented) == set(SCHEMAS)
    for name, schema in SCHEMAS.items():
        for field in schema.fields:
            row = f"| `{field.name}` | {field_type(field)} | {field.doc} |"
            assert row in documented[name], (name, field.name)


def test_every_nested_field_has_its_type_and_range() -> None:
    """Nested maps and tuples (the UWB fix, a plan's swarms, positions) list every part, with
    its range: a client can be written from the tables alone."""
    body = region(DOC.read_text(), "messages")

    def walk(field):
        yield field
        for sub in field.fields:
            yield from walk(sub)
        if field.item is not None:
            yield from walk(field.item)

    for schema in SCHEMAS.values():
        for top in schema.fields:
            for f in walk(top):
                if f.kind in ("int", "float") and f.lo is not None:
                    assert f"{f.name}: {f.kind} in [" in body or f"| `{f.name}` | {f.kind} in ["\
                        in body or f"of {f.kind} in [" in body, (schema.name, f.name)


def test_the_prose_covers_what_a_client_must_know() -> None:
    head = prose(DOC.read_text())
    for section in ("## Transport", "## Roles, tokens and subscriptions", "## Joining",
                    "## Lockstep", "## Visibility", "## Validation at the receiving boundary",
                    "## Faults", "## Liveliness and failures", "## What a forged message can do"):
        assert section in head, section
    # every rejection kind, the limits and the size bounds the codec enforces
    for kind in fields.KINDS:
        assert f"`{kind}`" in head, kind
    assert f"{fields.MAX_PAYLOAD // 1024} KiB" in head and str(fields.MAX_STR_BYTES) in head
    assert str(fields.MAX_ARRAY) in head and str(fields.MAX_MAP) in head
