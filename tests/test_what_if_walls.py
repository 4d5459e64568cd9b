"""experiments/what_if_walls.py: the swarm agents' hit memory replaced by the true walls."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from swarmrt.runtime import config
from swarmrt.runtime.episode.fast import FastRunner
from swarmrt.sim.maps import builtin_map

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def what_if():
    spec = importlib.util.spec_from_file_location("what_if_walls",
                                                  ROOT / "experiments" / "what_if_walls.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_memory_holds_the_true_walls_around_the_leader(what_if) -> None:
    cfg = config.from_dict({"run": {"method": "A"}})
    grid = builtin_map("C")
    runner = what_if.WallOracleRunner(cfg, grid, [1000], wall_range=1.0, rays=72)
    runner.step()
    slot, leader = int(runner.binding.slots[0]), int(runner.binding.leaders[0])
    runner._true_walls(slot, leader)  # what every step does before the agents decide
    x, y = runner.world.pos[0, leader]
    heading = runner.world.heading[0, leader]
    mem = runner.memory
    seen = mem.hw[slot, :72] > 0
    assert seen.sum() > 36  # the start room's wall is within 1 m all round but its exit
    for k in np.flatnonzero(seen)[::7]:
        angle = heading + math.atan2(mem.hy[slot, k], mem.hx[slot, k])
        dist = math.hypot(mem.hx[slot, k], mem.hy[slot, k])
        inside = grid.occupied_at(np.array([x + (dist - 0.03) * math.cos(angle)]),
                                  np.array([y + (dist - 0.03) * math.sin(angle)]))
        on = grid.occupied_at(np.array([x + dist * math.cos(angle)]),
                              np.array([y + dist * math.sin(angle)]))
        assert on[0] and not inside[0]


def test_range_zero_is_the_plain_run_and_the_row_is_printed(what_if, capsys) -> None:
    plain = what_if.run("B", "A", [1000, 1001], 120, 0.0, 72, [])
    cfg = config.from_dict({"run": {"method": "A"}})
    runner = FastRunner(cfg, builtin_map("B"), [1000, 1001])
    runner.run(120)
    assert [r["final_exploration_rate"] for r in plain] == \
        [rec.result()["final_exploration_rate"] for rec in runner.records]
    assert what_if.main(["--env", "B", "--seeds", "1000:1003", "--steps", "120", "--range",
                         "1.0", "--set", "swarm.k_e_after_stop=1.0", "--against"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert what_if.run("B", "A", [1000, 1001], 120, 1.0, 72, []) != plain
    row = json.loads(lines[-1])
    assert row["n"] == 3 and row["set"] == ["swarm.k_e_after_stop=1.0"]
    assert {"median", "q1", "q3", "stalled", "plain_mean", "wilcoxon_p"} <= row.keys()
    assert lines[0].startswith("env B method A range 1.0")


def test_bad_input_is_a_clear_error(what_if, capsys) -> None:
    with pytest.raises(SystemExit, match=r"section\.key=value"):
        what_if.main(["--set", "k_e_after_stop"])
    for args, said in ((["--seeds", "10:5"], "--seeds wants first:stop"),
                       (["--env", "Z"], "Z"),
                       (["--set", "swarm.th=7"], "out of range"),
                       (["--rays", "0"], "must be positive")):
        with pytest.raises(SystemExit) as exit_:
            what_if.main([*args, "--steps", "5"])
        assert exit_.value.code == 2 and said in capsys.readouterr().err
