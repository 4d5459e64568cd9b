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
