"""Tests of swarmrt.runtime.files: a file is written whole or not at all."""

from __future__ import annotations

import pytest

from swarmrt.runtime.files import atomic_path, write_atomic


def test_write_atomic_writes_text_and_bytes_and_creates_the_folder(tmp_path):
    write_atomic(tmp_path / "a" / "b.json", "{}\n")
    write_atomic(tmp_path / "a" / "c.bin", b"\x00\x01")
    assert (tmp_path / "a" / "b.json").read_text() == "{}\n"
    assert (tmp_path / "a" / "c.bin").read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["b.json", "c.bin"]


def test_a_writer_that_fails_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "result.json"
    target.write_text("old")
    with pytest.raises(RuntimeError, match="killed"), atomic_path(target) as tmp:
        tmp.write_text("half a fi")
        raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]


def test_the_temporary_keeps_the_suffix_and_hides_beside_the_target(tmp_path):
    with atomic_path(tmp_path / "final_map.png") as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".png" and tmp.name.startswith(".")
        tmp.write_bytes(b"png")
    assert (tmp_path / "final_map.png").read_bytes() == b"png"
