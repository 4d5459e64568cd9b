"""Limits on map and command sizes, ROS YAML numbers, Ctrl-C at start-up, radio rules for
methods without a radio: each bad input is one clear error, never a traceback or a machine
out of memory. The limits are tested with maps just over them, or with the limit lowered."""

from __future__ import annotations

import ctypes
import json
import logging
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageFile

from swarmrt.runtime import cli
from swarmrt.runtime.config import MAX_BATCH, MAX_STEPS, ConfigError, from_dict
from swarmrt.runtime.lab.calibrate import check_budget
from swarmrt.sim import maps
from swarmrt.sim.geometry import FINE_PER_CELL, blocked_field, distance_to_cells
from swarmrt.sim.maps import (
    MAX_MAP_CELLS,
    MAX_PICTURE_PIXELS,
    GridMap,
    MapError,
    builtin_map,
    generate_cave,
    load_map,
    save_png,
    save_ros_map,
    write_builtin_pngs,
)

# -- 1. map size ------------------------------------------------------------------------------


def _white_png(path: Path, width: int, height: int) -> Path:
    Image.new("L", (width, height), 255).save(path)
    return path


@pytest.fixture
def small_limit(monkeypatch: pytest.MonkeyPatch) -> int:
    """MAX_MAP_CELLS lowered to 40 x 40 cells, so maps just over it are cheap."""
    monkeypatch.setattr(maps, "MAX_MAP_CELLS", 1600)
    return 1600


def test_the_limit_is_what_the_docstring_says() -> None:
    assert MAX_MAP_CELLS == 2000 * 2000
    assert builtin_map("C").occupied.size * 100 < MAX_MAP_CELLS


def test_a_png_just_over_the_limit_is_refused_before_it_is_decoded(
        tmp_path: Path, small_limit: int, monkeypatch: pytest.MonkeyPatch) -> None:
    assert load_map(_white_png(tmp_path / "fits.png", 40, 40)).occupied.size == small_limit
    wide = _white_png(tmp_path / "wide.png", 41, 40)
    monkeypatch.setattr(ImageFile.ImageFile, "load", lambda self: pytest.fail("decoded"))
    with pytest.raises(MapError) as err:
        load_map(wide)
    message = str(err.value)
    assert "wide.png" in message and "40 x 41 = 1,640 cells" in message
    assert "MAX_MAP_CELLS = 1,600" in message


def test_a_ros_map_just_over_the_limit_is_refused(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    occupied = np.zeros((41, 40), dtype=bool)
    occupied[0] = True
    save_ros_map(GridMap("big", occupied, 0.05, (1.0, 1.0)), tmp_path / "big.yaml")
    monkeypatch.setattr(maps, "MAX_MAP_CELLS", 1600)
    with pytest.raises(MapError, match=r"big\.yaml: image .*big\.pgm: 41 x 40 = 1,640 cells"):
        load_map(tmp_path / "big.yaml")


def test_a_cave_of_too_many_cells_is_refused_before_it_is_carved(
        small_limit: int, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(maps, "carve_cave", lambda *a: pytest.fail("carved"))
    with pytest.raises(MapError, match=r"cave:3: 80 x 100 = 8,000 cells .* 1,600"):
        generate_cave(3, resolution=0.1)
    with pytest.raises(MapError, match=r"cave:3: size must be finite"):
        generate_cave(3, width_m=float("inf"))


def test_a_cave_of_a_fine_resolution_is_refused_at_the_real_limit() -> None:
    with pytest.raises(MapError, match=r"cave:1: 8000 x 10000 = 80,000,000 cells"):
        generate_cave(1, resolution=0.001)


def test_any_grid_map_over_the_limit_is_refused(small_limit: int) -> None:
    with pytest.raises(MapError, match=r"map 'x': 41 x 40 = 1,640 cells"):
        GridMap("x", np.zeros((41, 40), dtype=bool), 0.05, (1.0, 1.0))


def test_pillows_decompression_bomb_is_a_map_error(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 100)  # Pillow refuses above 2 x 100 pixels
    with pytest.raises(MapError, match=r"bomb\.png: image of more than 200 pixels .* "
                                       r"decompression bomb"):
        load_map(_white_png(tmp_path / "bomb.png", 15, 15))


def test_pillows_bomb_warning_is_not_shown(tmp_path: Path, small_limit: int,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 1000)  # 41 x 40 is over it: a warning
    png = _white_png(tmp_path / "w.png", 41, 40)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        with pytest.raises(MapError, match="1,640 cells"):
            load_map(png)
    assert not seen, [str(w.message) for w in seen]


def test_a_truncated_png_header_is_a_map_error(tmp_path: Path) -> None:
    whole = _white_png(tmp_path / "x.png", 20, 20).read_bytes()
    (tmp_path / "cut.png").write_bytes(whole[:30])
    with pytest.raises(MapError, match=r"cut\.png: not a readable image"):
        load_map(tmp_path / "cut.png")


def test_the_cli_refuses_a_map_over_the_limit_in_one_line(tmp_path: Path, small_limit: int,
                                                          capsys) -> None:
    png = _white_png(tmp_path / "wide.png", 41, 40)
    assert cli.main(["run", "--env", str(png), "--steps", "2", "--out", str(tmp_path / "o"),
                     "-q", "--rerun", "off"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "1,640 cells" in err and "1,600" in err


# -- blocked_field: the same field at a fraction of the memory ---------------------------------


def _blocked_field_whole_grid(occupied: np.ndarray, resolution: float,
                              radius: float) -> np.ndarray:
    """The former blocked_field: one pass over the whole fine grid (2 kB a map cell)."""
    fine = resolution / FINE_PER_CELL
    reach = radius + fine * np.sqrt(0.5)
    pad = int(np.ceil(reach / resolution)) + 1
    padded = np.pad(occupied, pad, constant_values=True)
    rows, cols = occupied.shape
    fi, fj = np.mgrid[0 : rows * FINE_PER_CELL, 0 : cols * FINE_PER_CELL]
    px, py = (fj + 0.5) * fine, (fi + 0.5) * fine
    cell_r, cell_c = fi // FINE_PER_CELL, fj // FINE_PER_CELL
    clearance = np.full(px.shape, np.inf)
    for dr in range(-pad, pad + 1):
        for dc in range(-pad, pad + 1):
            r, c = cell_r + dr, cell_c + dc
            d = distance_to_cells(px, py, c, r, resolution)
            np.minimum(clearance, np.where(padded[r + pad, c + pad], d, np.inf), out=clearance)
    return clearance < reach


@pytest.mark.parametrize("radius", [0.005, 0.04, 0.0375, 0.1])
def test_blocked_field_is_the_whole_grid_pass_bit_for_bit(radius: float) -> None:
    rng = np.random.default_rng(7)
    cases = [(builtin_map("B").occupied, 0.05), (rng.random((23, 31)) < 0.2, 0.07),
             (rng.random((17, 19)) < 0.3, 1 / 3)]
    for occupied, resolution in cases:
        field = blocked_field(occupied, resolution, radius)
        assert np.array_equal(field.blocked,
                              _blocked_field_whole_grid(occupied, resolution, radius))


def test_blocked_field_needs_under_100_bytes_a_cell() -> None:
    import tracemalloc

    occupied = np.zeros((200, 200), dtype=bool)
    occupied[[0, -1]] = occupied[:, [0, -1]] = True
    tracemalloc.start()
    blocked_field(occupied, 0.05, 0.04)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak / occupied.size < 100  # the whole-grid pass: 2065


# -- 2. swarmrt maps --scale ------------------------------------------------------------------


def test_save_png_refuses_a_picture_over_the_pixel_limit(tmp_path: Path) -> None:
    grid = builtin_map("A")  # 120 x 120: scale 78 is 88.0 M pixels, 79 is 89.9 M
    with pytest.raises(MapError, match=r"scale 79 makes a picture of 9480 x 9480 = "
                                       r"89,870,400 pixels, more than 89,478,485 .* at most 78"):
        save_png(grid, tmp_path / "a.png", scale=79)
    assert not (tmp_path / "a.png").exists()


def test_maps_scale_is_refused_in_one_line_before_any_picture_is_written(
        tmp_path: Path, capsys) -> None:
    out = tmp_path / "maps"
    assert cli.main(["maps", "--out", str(out), "--scale", "100000"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"more than {MAX_PICTURE_PIXELS:,}" in err
    assert "at most 52" in err  # the bound of the largest map (C, 200 x 160), not of A's
    assert not out.exists()


def test_write_builtin_pngs_checks_every_picture_first(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(maps, "MAX_PICTURE_PIXELS", 20_000)  # A (14 400 cells) fits, C not
    with pytest.raises(MapError, match=r"C\.png"):
        write_builtin_pngs(tmp_path, scale=1)
    assert not list(tmp_path.iterdir())


def test_running_out_of_memory_is_one_line(monkeypatch, tmp_path: Path, capsys) -> None:
    def exhausted(*_args, **_kwargs):
        raise MemoryError

    monkeypatch.setattr(maps, "write_builtin_pngs", exhausted)
    assert cli.main(["maps", "--out", str(tmp_path)]) == 1
    assert capsys.readouterr().err == ("swarmrt maps: error: out of memory; use a smaller "
                                       "map, fewer robots, episodes or steps\n")


# -- 3. and 4. swarmrt calibrate ----------------------------------------------------------------


def test_calibrate_bounds_episodes_and_steps() -> None:
    check_budget(MAX_BATCH, 0.5, 0.6, MAX_STEPS)
    with pytest.raises(ConfigError, match=f"--episodes must be 1 to {MAX_BATCH}"):
        check_budget(MAX_BATCH + 1, 0.5, 0.6, 10)
    with pytest.raises(ConfigError, match=f"--max-steps must be 1 to {MAX_STEPS}"):
        check_budget(8, 0.5, 0.6, MAX_STEPS + 1)


def test_calibrate_bounds_the_world_cells_of_its_batch(monkeypatch, capsys) -> None:
    from swarmrt.runtime.lab import calibrate

    monkeypatch.setattr(calibrate, "MAX_BATCH_CELLS", 3 * 14_400)  # 3 worlds of A
    monkeypatch.setattr("swarmrt.runtime.episode.fast.FastRunner",
                        lambda *a, **k: pytest.fail("ran"))
    assert cli.main(["calibrate", "--episodes", "4", "--max-steps", "2"]) == 2
    err = capsys.readouterr().err
    assert "--episodes 4 x 14,400 cells of map A = 57,600 world-cells" in err
    assert "use at most 3 episodes" in err


@pytest.mark.parametrize("args", [["--episodes", "300000", "--max-steps", "10"],
                                  ["--max-steps", "999999999999"]])
def test_calibrate_refuses_a_huge_budget_in_one_line(args: list[str], capsys) -> None:
    assert cli.main(["calibrate", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "must be 1 to" in err


def _calibrated_env(args: list[str], capsys) -> str:
    assert cli.main(["calibrate", "--episodes", "1", "--max-steps", "2", *args]) == 0
    return json.loads(capsys.readouterr().out)["env"]


def test_calibrate_uses_the_configs_env_unless_env_is_given(tmp_path: Path, capsys) -> None:
    config = tmp_path / "b.toml"
    config.write_text('[run]\nenv = "B"\nrobots = 4\n')
    assert _calibrated_env(["--config", str(config)], capsys) == "B"
    assert _calibrated_env(["--config", str(config), "--env", "cave:2"], capsys) == "cave:2"
    assert _calibrated_env([], capsys) == "A"


# -- 5. ROS map YAML numbers, flags and unknown keys -------------------------------------------


def _ros(tmp_path: Path, **keys: str | None) -> Path:
    """A ROS map of 30 x 30 cells, obstacles in its left half, with ``keys`` replacing (or,
    with None, removing) those ``save_ros_map`` writes."""
    occupied = np.zeros((30, 30), dtype=bool)
    occupied[:, :15] = True
    save_ros_map(GridMap("r", occupied, 0.05, (1.1, 0.75)), tmp_path / "r.yaml")
    lines = [line for line in (tmp_path / "r.yaml").read_text().splitlines()
             if line.split(":")[0] not in keys]
    lines += [f"{k}: {v}" for k, v in keys.items() if v is not None]
    (tmp_path / "r.yaml").write_text("\n".join(lines) + "\n")
    return tmp_path / "r.yaml"


def test_numbers_without_a_dot_are_numbers_as_for_map_server(tmp_path: Path) -> None:
    grid = load_map(_ros(tmp_path, resolution="5e-2", origin="[-1e-1, 0, 0]",
                         free_thresh="'1.96E-1'", occupied_thresh="6.5e-1",
                         start="[1e0, 7.5e-1]"))
    assert grid.resolution == 0.05 and grid.start == pytest.approx((1.1, 0.75))


@pytest.mark.parametrize(("key", "value", "phrase"), [
    ("resolution", "1e999", "resolution must be a number, got '1e999'"),
    ("resolution", "5e-2x", "resolution must be a number"),
    ("resolution", "true", "resolution must be a number, got True"),
    ("resolution", "1" + "0" * 400, "resolution must be a number"),
    ("origin", "[0, 1e, 0]", "origin must be a list of 3 numbers"),
    ("negate", "2", "negate must be 0 or 1"),
    ("negate", "maybe", "negate must be 0 or 1"),
])
def test_bad_numbers_are_still_refused(tmp_path: Path, key: str, value: str,
                                       phrase: str) -> None:
    with pytest.raises(MapError, match=phrase.replace("(", r"\(")):
        load_map(_ros(tmp_path, **{key: value}))


@pytest.mark.parametrize(("value", "negated"), [
    ("yes", True), ("Yes", True), ("on", True), ("true", True), ("y", True), ("Y", True),
    ("1", True), ("'1'", True), ("no", False), ("OFF", False), ("n", False), ("0", False)])
def test_negate_takes_what_map_server_takes(tmp_path: Path, value: str, negated: bool) -> None:
    grid = load_map(_ros(tmp_path, negate=value, start=None))
    assert grid.occupied[:, 0].all() != negated and grid.occupied[:, -1].all() == negated


def test_an_unknown_key_is_one_warning_naming_it(tmp_path: Path, caplog) -> None:
    with caplog.at_level(logging.WARNING, logger="swarmrt.sim.maps"):
        load_map(_ros(tmp_path, bogus="1"))
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and "r.yaml: ignoring unknown key 'bogus'" in lines[0], lines
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="swarmrt.sim.maps"):
        load_map(_ros(tmp_path))
    assert not caplog.records


# -- 6. Ctrl-C before the command started -------------------------------------------------------


def test_an_interrupt_while_building_the_parser_is_one_line(monkeypatch, capsys) -> None:
    def interrupted():
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "build_parser", interrupted)
    assert cli.main(["run", "--steps", "100"]) == 130
    assert capsys.readouterr().err == ("swarmrt run: interrupted (SIGINT) before the command "
                                       "started\n")


def test_the_cli_package_imports_no_subcommand_module() -> None:
    probe = subprocess.run(
        [sys.executable, "-c", "import sys, swarmrt.runtime.cli; "
         "print(sorted(m for m in sys.modules if m.startswith('swarmrt.runtime.')))"],
        capture_output=True, text=True, check=True)
    assert "episodes" not in probe.stdout and "numpy" not in probe.stdout, probe.stdout


def _swallowed_interrupt() -> None:
    """Ctrl-C inside a callback from C, as in numba's cache callback: ctypes swallows it."""
    def interrupted() -> None:
        raise KeyboardInterrupt

    ctypes.CFUNCTYPE(None)(interrupted)()


def test_an_interrupt_swallowed_in_a_callback_is_sent_again(monkeypatch, capsys) -> None:
    def importing():
        _swallowed_interrupt()
        time.sleep(10)  # the imports and compiles that would go on
        pytest.fail("the interrupt was lost")

    monkeypatch.setattr(cli, "build_parser", importing)
    assert cli.main(["run"]) == 130
    err = capsys.readouterr().err
    assert err == "swarmrt run: interrupted (SIGINT) before the command started\n", err
    assert sys.unraisablehook is not None and not isinstance(sys.unraisablehook,
                                                             cli._CallbackInterrupts)


def test_numba_failing_after_a_swallowed_interrupt_is_one_line(monkeypatch, capsys) -> None:
    def compiling():
        _swallowed_interrupt()
        raise RuntimeError("no compiled object yet for <Library 'uniform_at'>")

    monkeypatch.setattr(cli, "build_parser", compiling)
    assert cli.main(["run"]) == 130
    assert capsys.readouterr().err == ("swarmrt run: interrupted (SIGINT) while numba compiled "
                                       "its kernels\n")


@pytest.mark.parametrize("delay", [0.0, 0.3, 1.0])
def test_ctrl_c_early_in_swarmrt_run_is_one_line(tmp_path: Path, delay: float) -> None:
    """SIGINT once the interpreter runs our code (before, it is Python's own start-up):
    while the subcommands' modules are imported, or as the run starts."""
    script = ("import sys; from swarmrt.runtime.cli import main; print('ready', flush=True); "
              "sys.exit(main())")
    proc = subprocess.Popen(
        [sys.executable, "-c", script, "run", "--steps", "100", "--out", str(tmp_path / "o"),
         "-q", "--rerun", "off"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "ready\n"
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert len(err.strip().splitlines()) == 1 and "interrupted (SIGINT)" in err, err


# -- 7. radio rules for methods without a radio ----------------------------------------------


@pytest.mark.parametrize("method", ["random", "levy", "frontier"])
def test_impairment_with_a_method_without_radio_is_refused(method: str) -> None:
    with pytest.raises(ConfigError, match=rf"\[\[impairment\]\] with \[run\] method = "
                                          rf"'{method}': it has no radio"):
        from_dict({"run": {"method": method}, "impairment": [{"loss": 0.5}]})
    assert from_dict({"run": {"method": method}}).impairment == ()
    assert from_dict({"run": {"method": "B"}, "impairment": [{"loss": 0.5}]}).impairment


def test_the_cli_refuses_impairment_for_random_in_one_line(tmp_path: Path, capsys) -> None:
    config = tmp_path / "imp.toml"
    config.write_text('[run]\nmethod = "random"\nsteps = 3\n[[impairment]]\nloss = 0.9\n')
    assert cli.main(["run", "--config", str(config), "--out", str(tmp_path / "o"), "-q",
                     "--rerun", "off"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "it has no radio" in err
    assert not (tmp_path / "o").exists()
