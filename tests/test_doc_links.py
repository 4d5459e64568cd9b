"""Every link in the README and the docs leads to a file of the repository (or the web).

A reader who cloned the repository has nothing else: a relative link that leaves it, or names
a file that is not there, is a broken promise.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def markdown_files() -> list[Path]:
    tracked = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "*.md"], cwd=ROOT,
                             capture_output=True, text=True, check=False).stdout.split()
    files = [ROOT / f for f in tracked] or sorted(ROOT.glob("**/*.md"))
    return [f for f in files if f.exists() and ".venv" not in f.parts]


def links(path: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)  # code blocks are not links
    return LINK.findall(text)


def heading_anchors(path: Path) -> set[str]:
    """The anchors GitHub gives a Markdown file's headings: lower case, punctuation dropped,
    spaces as hyphens, a repeated one suffixed -1, -2, ..."""
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    anchors: set[str] = set()
    for heading in re.findall(r"^#{1,6} +(.+?) *#*$", text, flags=re.M):
        base = re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")
        anchor, n = base, 0
        while anchor in anchors:
            n += 1
            anchor = f"{base}-{n}"
        anchors.add(anchor)
    return anchors


@pytest.mark.parametrize("doc", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve_inside_the_repository(doc: Path) -> None:
    broken = []
    for target in links(doc):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):
            continue  # a URL (http:, mailto:, rerun+http:)
        file_part, _, anchor = target.partition("#")
        path = (doc.parent / file_part).resolve() if file_part else doc
        if not path.is_relative_to(ROOT):
            broken.append(f"{target} leaves the repository")
        elif not path.exists():
            broken.append(f"{target} does not exist")
        elif anchor and path.suffix == ".md" and anchor not in heading_anchors(path):
            broken.append(f"{target}: no heading of {path.name} has the anchor #{anchor}")
    assert not broken, f"{doc.relative_to(ROOT)}: " + "; ".join(broken)


def test_heading_anchors_are_githubs() -> None:
    doc = ROOT / "docs" / "what_we_tried.md"
    anchors = heading_anchors(doc)
    assert "the-papers-p_e-after-a-blocked-leg" in anchors
    assert "one-parameter-at-a-time-what-moves-b--a-and-what-does-not" in anchors
    assert "the-core-fraction-taken-from-07-to-05" in anchors


def test_the_link_pattern_finds_links() -> None:
    assert links(ROOT / "README.md"), "the README has links; the pattern must find them"
    assert "docs/design.md" in links(ROOT / "README.md")


def test_no_doc_points_outside_the_repository_in_prose() -> None:
    """Not only links: no path that a clone does not have, such as ``../shared/``."""
    offenders = [str(p.relative_to(ROOT)) for p in markdown_files()
                 if "../shared" in p.read_text()]
    assert not offenders, f"these mention ../shared, which a clone does not have: {offenders}"
