"""docs/protocol.md is generated from the bus declaration and lists every key and field."""

from __future__ import annotations

from pathlib import Path

from runtime.codec import SCHEMAS
from runtime.keys import ROUTES
from runtime.protocol_doc import document

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def test_the_committed_document_is_up_to_date() -> None:
    assert DOC.read_text() == document(), "regenerate: python -m runtime.protocol_doc > " \
                                          "docs/protocol.md"


def test_every_route_and_every_field_is_documented() -> None:
    text = DOC.read_text()
    for route in ROUTES.values():
        assert f"`{route.pattern}`" in text
    for name, schema in SCHEMAS.items():
        section = text.split(f"### `{name}`", 1)[1].split("### ", 1)[0]
        for field in schema.fields:
            assert f"| `{field.name}` |" in section, (name, field.name)
