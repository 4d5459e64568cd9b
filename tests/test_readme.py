"""Every command the README shows is a valid command of this project.

The commands themselves run in their own tests, each named in
test_documented_commands.RUN_BY (which fails for a documented command no test runs); this test
keeps the README from drifting: each
``swarmrt ...`` line must parse with the real argument parser, each ``make X`` must be a
Makefile target, and each linked document must exist.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from swarmrt.runtime.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _code_lines() -> list[str]:
    blocks = re.findall(r"```[a-z]*\n(.*?)```", README, flags=re.S)
    lines = []
    for block in blocks:
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                lines.append(line)
    return lines


SWARMRT = [line for line in _code_lines() if line.startswith("swarmrt ")]
MAKE = [line for line in _code_lines() if line.startswith("make ")]


def test_the_readme_shows_commands() -> None:
    assert len(SWARMRT) >= 6 and "make run" in MAKE and "make test" in MAKE


@pytest.mark.parametrize("line", SWARMRT)
def test_swarmrt_commands_parse(line: str) -> None:
    args = build_parser().parse_args(shlex.split(line)[1:])
    assert callable(args.func)


@pytest.mark.parametrize("line", MAKE)
def test_make_targets_exist(line: str) -> None:
    target = line.split()[1]
    assert re.search(rf"^{re.escape(target)}:", (ROOT / "Makefile").read_text(), re.M)


def test_quick_start_is_exactly_two_commands() -> None:
    quick = README.split("## Quick start", 1)[1].split("##", 1)[0]
    block = re.search(r"```\n(.*?)```", quick, flags=re.S).group(1)
    commands = [line.split("#")[0].strip() for line in block.splitlines() if line.strip()]
    assert commands == ["make run", "make test"]


@pytest.mark.parametrize("link", re.findall(r"\]\(((?:docs|deploy)/[^)]+)\)", README))
def test_linked_files_exist(link: str) -> None:
    assert (ROOT / link).exists(), link


# -- the README's figures are the generated table's ------------------------------------------


def _generated_rows() -> dict[tuple[str, str], dict[str, str]]:
    """docs/experiments.md's generated results table: (env, method) -> {column: cell}."""
    note = (ROOT / "docs" / "experiments.md").read_text()
    block = note[note.index("<!-- BEGIN generated"):note.index("<!-- END generated")]
    table = block[block.index("| Env | Method | n |"):].split("\n\n")[0].splitlines()
    header, _rule, *rows = [[c.strip() for c in line.strip("|").split("|")] for line in table]
    return {(cells[0], cells[1]): dict(zip(header, cells, strict=True)) for cells in rows}


def test_the_readmes_method_c_figures_are_the_generated_tables() -> None:
    """README.md quotes C − B (means) and its p for each environment; after
    `swarmrt experiment experiments/paper.toml --doc docs/experiments.md` rewrote the table,
    this fails until the README says what the table says."""
    rows = _generated_rows()
    means, ps = [], []
    for env in ("A", "B", "C"):
        cell = rows[(env, "C")]["C−B: means / medians (points); p R(T), p t50"]
        means.append(cell.split(" / ")[0].lstrip("+"))  # e.g. "+3.3 / +2.3; 0.17, 0.26"
        ps.append(cell.split("; ")[1].split(",")[0])
    assert f"ahead of Method B by {means[0]}, {means[1]} and {means[2]}" in README
    assert f"(p {ps[0]}, {ps[1]} and {ps[2]} on the 20 experiment seeds" in README


def test_the_readmes_environment_b_medians_are_the_generated_tables() -> None:
    """The study paragraph compares random walkers with A and B in Environment B by the
    table's medians."""
    rows = _generated_rows()
    median = {m: rows[("B", m)]["Median"].rstrip("%") for m in ("A", "B", "random")}
    assert (f"20 random walkers ({median['random']} %) already beat the swarm "
            f"({median['A']} % for A, {median['B']} % for B)") in " ".join(README.split())


def test_the_readmes_b_against_a_figures_are_the_generated_tables() -> None:
    """B − A (means) and its Mann–Whitney p per environment, and A's stalled episodes."""
    rows = _generated_rows()
    gains = [rows[(env, "B")]["−A: means / medians (points)"].split(" / ")[0].lstrip("+")
             for env in "ABC"]
    ps = [rows[(env, "B")]["p (MWU vs A)"] for env in "ABC"]
    stalled = [rows[(env, "A")]["Stalled"].split("/")[0] for env in "ABC"]
    text = " ".join(README.split())
    assert f"ahead of A by {gains[0]}, {gains[1]} and {gains[2]} points (means)" in text
    assert f"(Mann–Whitney p {ps[0]}, {ps[1]} and {ps[2]};" in text
    assert f"Method A stalls in {stalled[0]}, {stalled[1]} and {stalled[2]} of 20" in text
