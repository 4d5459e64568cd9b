"""The two in-process runners: determinism, and fast path == roles with message semantics.

The fast path (:class:`swarmrt.runtime.episode.fast.FastRunner`) steps all robots / swarm
agents / system agents of many worlds with one kernel call per level; the in-process runner
(:class:`swarmrt.runtime.episode.inproc.InprocRunner`) steps every role as an object over a
message log. For the same config and seed they must give the same trajectory, step for step.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from swarmrt.runtime.config import from_dict
from swarmrt.runtime.episode.fast import FastRunner
from swarmrt.runtime.episode.inproc import InprocRunner
from swarmrt.runtime.episode.record import EpisodeRecord
from swarmrt.sim.maps import builtin_map

IMPAIRED = [{"loss": 0.3}, {"delay": 3}]


def config(method: str = "B", env: str = "A", robots: int = 20, seed: int = 3, **sections):
    return from_dict({"run": {"method": method, "env": env, "robots": robots, "seed": seed},
                      **sections})


def fast(cfg, steps: int, seeds=None, fail: dict[int, list[int]] | None = None):
    runner = FastRunner(cfg, builtin_map(cfg.run.env), seeds or [cfg.run.seed])
    for t in range(steps):
        for r in (fail or {}).get(t, []):
            for w in range(runner.world.n_worlds):
                runner.world.fail(w, r)
        runner.step()
    return runner.finish()


def inproc(cfg, steps: int, fail: dict[int, list[int]] | None = None) -> EpisodeRecord:
    runner = InprocRunner(cfg, builtin_map(cfg.run.env))
    for t in range(steps):
        for r in (fail or {}).get(t, []):
            runner.world.fail(0, r)
        runner.step()
    return runner.record


def assert_same(a: EpisodeRecord, b: EpisodeRecord) -> None:
    """Identical trajectories: positions, swarm membership and leaders at every step."""
    assert len(a.positions) == len(b.positions)
    pa, pb = np.array(a.positions), np.array(b.positions)
    if not np.array_equal(pa, pb):
        step = int(np.flatnonzero((pa != pb).any(axis=(1, 2)))[0])
        pytest.fail(f"positions differ from step {step} on")
    assert a.explored == b.explored
    assert np.array_equal(np.array(a.swarm_ids), np.array(b.swarm_ids))
    assert np.array_equal(np.array(a.leaders), np.array(b.leaders))
    assert [(e["step"], e["kind"], e["swarm"], e["detail"]) for e in a.events] == \
        [(e["step"], e["kind"], e["swarm"], e["detail"]) for e in b.events]


def kinds(rec: EpisodeRecord) -> list[str]:
    return [e["kind"] for e in rec.events]


@pytest.fixture(scope="module")
def method_b_fast() -> EpisodeRecord:
    return fast(config("B"), 400)[0]


@pytest.fixture(scope="module")
def method_b_inproc() -> EpisodeRecord:
    return inproc(config("B"), 400)


# -- determinism ------------------------------------------------------------------------------


def test_fast_path_is_deterministic(method_b_fast):
    assert_same(fast(config("B"), 400)[0], method_b_fast)
    assert method_b_fast.explored[-1] > method_b_fast.explored[0]


def test_inproc_is_deterministic():
    cfg = config("B", robots=12)
    assert_same(inproc(cfg, 150), inproc(cfg, 150))


def test_another_seed_gives_another_trajectory(method_b_fast):
    other = fast(config("B", seed=4), 400)[0]
    assert not np.array_equal(np.array(other.positions), np.array(method_b_fast.positions))


# -- fast path == roles ------------------------------------------------------------------------


def test_fast_equals_inproc_method_a():
    cfg = config("A", env="B", robots=10, seed=1)
    a, b = fast(cfg, 200)[0], inproc(cfg, 200)
    assert_same(a, b)
    assert kinds(a) == []  # Method A never restructures
    assert set(np.unique(np.array(a.swarm_ids))) == {0}


def test_fast_equals_inproc_method_b_with_branches(method_b_fast, method_b_inproc):
    assert_same(method_b_fast, method_b_inproc)
    assert "branch" in kinds(method_b_fast)  # the comparison covers restructuring
    assert len(set(method_b_fast.swarm_ids[-1].tolist())) >= 2


def test_fast_equals_inproc_when_robots_fail():
    cfg = config("B", robots=20)
    fail = {60: [0, 7]}  # the leader of the first swarm and a follower stop working
    a, b = fast(cfg, 200, fail=fail)[0], inproc(cfg, 200, fail=fail)
    assert_same(a, b)
    assert {"lost", "leader"} <= set(kinds(a))


def test_batched_worlds_equal_each_seed_run_alone():
    cfg = config("B", robots=20)
    seeds = [1, 2, 5]
    together = fast(cfg, 250, seeds)
    for seed, rec in zip(seeds, together, strict=True):
        alone = fast(cfg, 250, [seed])[0]
        assert rec.seed == seed
        assert_same(rec, alone)
    assert len({tuple(r.explored) for r in together}) == len(seeds)


# -- impairment ---------------------------------------------------------------------------------


def test_impaired_inproc_runs_is_deterministic_and_differs(method_b_inproc):
    cfg = config("B", impairment=IMPAIRED)
    assert cfg.impairment == tuple(IMPAIRED)
    a, b = inproc(cfg, 150), inproc(cfg, 150)
    assert_same(a, b)
    assert a.explored[-1] > a.explored[0]
    clean = np.array(method_b_inproc.positions[: len(a.positions)])
    assert not np.array_equal(np.array(a.positions), clean)


# -- impairment in the fast path -----------------------------------------------------------------

# loss + delay with jitter + bursts on the reports + a partition of three robots from every
# agent for 150 steps: every mechanism of the impairment model at once
STORM = [
    {"loss": 0.2},
    {"delay": 2, "jitter": 3},
    {"burst": {"p_good_to_bad": 0.05, "p_bad_to_good": 0.3}, "keys": ["radio/robot/*/report"]},
    {"partition": True, "between": [["robot/3", "robot/4", "robot/5"],
                                    ["swarm-agent/*", "system"]],
     "from_step": 100, "to_step": 250},
]


def assert_same_links(fast_rec: EpisodeRecord, runner: InprocRunner) -> None:
    assert fast_rec.extra["links"] == runner.links.as_dict()


def inproc_runner(cfg, steps: int) -> InprocRunner:
    runner = InprocRunner(cfg, builtin_map(cfg.run.env))
    runner.run(steps)
    return runner


def test_fast_equals_inproc_under_loss_delay_bursts_and_a_partition():
    cfg = config("B", seed=2, impairment=STORM)  # a seed whose swarm branches by step 450
    runner = inproc_runner(cfg, 450)
    a = fast(cfg, 450)[0]
    assert_same(a, runner.record)
    assert_same_links(a, runner)
    # the partition cut robots 3-5 off: lost, then back in a swarm they found or join
    assert {"branch", "lost", "join", "form"} <= set(kinds(a))
    radio = a.extra["links"]["radio"]
    assert radio["dropped"] > 0.2 * (radio["delivered"] + radio["dropped"])


def test_swarms_form_again_after_the_radio_was_down_the_same_in_both_runners():
    """Every swarm dissolves in a 60-step radio outage; once robots are heard again a swarm
    forms around the first and the others join it (agents.system, ``reform``), the same
    step for step in process and on the fast path; without ``reform`` nobody is in a swarm
    at the end."""
    down = [{"from_step": 20, "to_step": 80, "partition": True}]
    cfg = config("B", robots=10, impairment=down)
    runner = inproc_runner(cfg, 200)
    a = fast(cfg, 200)[0]
    assert_same(a, runner.record)
    events = [e for e in a.events if e["kind"] != "fault"]
    assert [e["kind"] for e in events[:2]] == ["lost", "dissolve"]
    formed = [e for e in events if e["kind"] == "form"]
    assert formed and all(e["step"] > 80 for e in formed)
    assert any(e["kind"] == "join" and e["step"] > formed[0]["step"] for e in events)
    assert (np.array(a.swarm_ids[-1]) >= 0).sum() >= 2  # robots in swarms again
    off = fast(config("B", robots=10, impairment=down, system={"reform": False}), 200)[0]
    assert "form" not in kinds(off) and (np.array(off.swarm_ids[-1]) < 0).all()


def test_impaired_worlds_batched_equal_each_seed_run_in_process():
    cfg = config("B", robots=12, impairment=STORM)
    seeds = [2, 7]
    together = fast(cfg, 300, seeds)
    for seed, rec in zip(seeds, together, strict=True):
        runner = inproc_runner(replace(cfg, run=replace(cfg.run, seed=seed)), 300)
        assert_same(rec, runner.record)
        assert_same_links(rec, runner)


def test_fast_equals_inproc_impaired_when_robots_fail():
    cfg = config("B", impairment=[{"loss": 0.5}, {"delay": 1}])
    fail = {60: [0, 7]}
    a, b = fast(cfg, 220, fail=fail)[0], inproc(cfg, 220, fail=fail)
    assert_same(a, b)


def test_a_rule_that_never_acts_changes_nothing(method_b_fast):
    cfg = config("B", impairment=[{"loss": 0.0}, {"delay": 0}])
    assert_same(fast(cfg, 400)[0], method_b_fast)


def test_fast_equals_inproc_with_the_geometry_radio_in_a_cave():
    # seed 8: the swarm goes deep enough into the tube that robots lose the base station
    # (from step 470), which is what this test is about
    cfg = config("B", env="C", seed=8, impairment=[{"geometry": {}}, {"loss": 0.05}])
    runner = inproc_runner(cfg, 700)
    a = fast(cfg, 700)[0]
    assert_same(a, runner.record)
    assert_same_links(a, runner)
    assert "lost" in kinds(a)


# -- the random-walk reference ------------------------------------------------------------------


@pytest.mark.parametrize("runner", ["fast", "inproc"])
def test_method_random_has_no_swarm(runner):
    cfg = config("random", robots=8)
    rec = fast(cfg, 120)[0] if runner == "fast" else inproc(cfg, 120)
    assert (np.array(rec.swarm_ids) == -1).all()
    assert not np.array(rec.leaders).any()
    assert rec.events == []
    moved = np.hypot(*(rec.positions[-1] - rec.positions[0]).T)
    assert (moved > 0.05).sum() >= 6  # every robot walks on its own
    assert rec.explored[-1] > rec.explored[0]


def test_a_delay_longer_than_the_episode_is_a_radio_that_never_delivers_in_both_runners():
    """Such a delay used to size the rings (a delay of 10**9 steps: an allocation of GiB)."""
    cfg = from_dict({"run": {"method": "B", "env": "A", "robots": 6, "seed": 1, "steps": 60},
                     "impairment": [{"delay": 10**9}]})
    runner = inproc_runner(cfg, 60)
    a = fast(cfg, 60)[0]
    assert_same(a, runner.record)
    assert_same_links(a, runner)
    # no report ever arrives: the system agent loses every robot and the swarm dissolves
    assert {"lost", "dissolve"} <= set(kinds(a)) and a.result()["final_swarms"] == 0
    with pytest.raises(ValueError, match="beyond the episode's 60 steps"):
        runner.step()
