"""Method C's hooks: the learned policies act in every mode on the same features, and A and B
are untouched by them.

The policy here is a random one written with :func:`swarmrt.agents.policy.save_policy` (no
torch needed): what is tested is the wiring, not the learning (tests/test_learn_*.py).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from swarmrt.agents.features import swarm_feature_names, system_feature_names
from swarmrt.agents.policy import (
    PolicyError,
    load_policy,
    policy_for,
    save_policy,
    thresholds_of,
)
from swarmrt.runtime.bus.codec import decode, encode
from swarmrt.runtime.config import from_dict
from swarmrt.runtime.episode.fast import FastRunner
from swarmrt.runtime.episode.inproc import InprocRunner
from swarmrt.sim.maps import builtin_map

K = 8  # mobility sectors of the default config
SYSTEM_BOUNDS = ([4.0, 1.0], [16.0, 6.0])
SWARM_BOUNDS = ([0.2, 0.0, 1.0], [0.8, 20.0, 15.0])


def random_policy(path, seed: int = 0, hidden: int = 16, scale: float = 2.0,
                  kind: str = "thresholds"):
    """A policy with random weights, large enough that its actions vary with the state;
    ``kind`` eq7: pi_s chooses eq. 7's directive."""
    rng = np.random.default_rng(seed)

    def actor(features, n_out, bounds):
        sizes = [len(features), hidden, hidden, n_out]
        return {"weights": [rng.normal(0, scale / np.sqrt(a), (b, a))
                            for a, b in itertools.pairwise(sizes)],
                "biases": [rng.normal(0, 0.5, b) for b in sizes[1:]],
                "low": bounds[0], "high": bounds[1], "features": features}

    system = actor(system_feature_names(K), 3, (np.zeros(3), np.full(3, 2.0))) \
        if kind == "eq7" else actor(system_feature_names(K), 2, SYSTEM_BOUNDS)
    return save_policy(path, {"system": {**system, "kind": kind},
                              "swarm": actor(swarm_feature_names(K), 3, SWARM_BOUNDS)},
                       {"trained": "no: random weights for the tests"})


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory):
    return random_policy(tmp_path_factory.mktemp("policy") / "random.npz")


@pytest.fixture(scope="module")
def eq7_policy_file(tmp_path_factory):
    """pi_s chooses maintain / branch / integrate itself; seed 5 chooses each of them in
    the runs below."""
    return random_policy(tmp_path_factory.mktemp("policy") / "eq7.npz", seed=5, kind="eq7")


def config(method: str, policy_file=None, env: str = "B", seed: int = 3, steps: int = 2222):
    data = {"run": {"method": method, "env": env, "seed": seed, "steps": steps}}
    if policy_file is not None:
        data["policy"] = {"file": str(policy_file)}
    return from_dict(data)


def _fast(cfg, steps, seeds=None):
    runner = FastRunner(cfg, builtin_map(cfg.run.env), seeds or [cfg.run.seed])
    thresholds = []
    for _ in range(steps):
        runner.step()
        thresholds.append([s.thresholds for s in runner.systems])
    return runner, thresholds


def _inproc(cfg, steps):
    runner = InprocRunner(cfg, builtin_map(cfg.run.env))
    plans = []
    for _ in range(steps):
        runner.step()
        plans.append(runner.plan)
    return runner.record, plans


def _same(a, b):
    assert np.array_equal(np.array(a.positions), np.array(b.positions))
    assert a.explored == b.explored
    assert [(e["step"], e["kind"], e["detail"]) for e in a.events] == \
        [(e["step"], e["kind"], e["detail"]) for e in b.events]


def test_fast_equals_inproc_for_method_c(policy_file):
    cfg = config("C", policy_file)
    runner, thresholds = _fast(cfg, 260)
    rec, plans = _inproc(cfg, 260)
    _same(runner.records[0], rec)
    assert [tuple(p["thresholds"]) for p in plans] == [t[0] for t in thresholds]
    chosen = {t[0] for t in thresholds}
    assert len(chosen) > 1, "the system policy never changed its thresholds"
    assert len({tuple(v) for v in runner.vfh[:20].round(6).tolist()}) > 1


def test_fast_equals_inproc_for_an_eq7_policy_that_branches_and_merges_itself(eq7_policy_file):
    cfg = config("C", eq7_policy_file)
    runner, thresholds = _fast(cfg, 400)
    rec, _ = _inproc(cfg, 400)
    _same(runner.records[0], rec)
    assert {t[0] for t in thresholds} == {(cfg.system.th_b, cfg.system.th_i)}
    kinds = [(e["kind"], e["detail"].split(":")[0]) for e in rec.events]
    assert ("branch", "pi_s chose branch") in kinds or \
        ("branch", "pi_s chose branch, open directions") in kinds
    assert all(e["detail"].startswith("pi_s chose") for e in rec.events
               if e["kind"] in ("branch", "merge")), "the rule restructured on its own"
    choices = policy_for(cfg).pi_s.act(np.random.default_rng(0).uniform(0, 1, (200, 23)))
    assert set(choices[:, 0].tolist()) == {0.0, 1.0, 2.0}


# loss + delay with jitter + bursts + a partition of three robots from every agent
STORM = [
    {"loss": 0.2},
    {"delay": 2, "jitter": 3},
    {"burst": {"p_good_to_bad": 0.05, "p_bad_to_good": 0.3}, "keys": ["radio/robot/*/report"]},
    {"partition": True, "between": [["robot/3", "robot/4", "robot/5"],
                                    ["swarm-agent/*", "system"]],
     "from_step": 60, "to_step": 160},
]


def test_fast_equals_inproc_for_method_c_under_impairment(policy_file):
    """Impaired, each swarm agent's a_u is the one its newest visible plan carries (stale
    under delay), and the system agent dead-reckons only the reports it got."""
    cfg = from_dict({"run": {"method": "C", "env": "B", "seed": 3, "steps": 2222},
                     "policy": {"file": str(policy_file)}, "impairment": STORM})
    runner, thresholds = _fast(cfg, 240)
    rec, plans = _inproc(cfg, 240)
    _same(runner.records[0], rec)
    assert [tuple(p["thresholds"]) for p in plans] == [t[0] for t in thresholds]
    assert len({t[0] for t in thresholds}) > 1
    assert runner.finish()[0].extra["links"]["radio"]["dropped"] > 0


def test_method_c_batched_worlds_equal_each_world_alone(policy_file):
    cfg = config("C", policy_file)
    together, _ = _fast(cfg, 120, seeds=[3, 4, 5])
    for w, seed in enumerate((3, 4, 5)):
        alone, _ = _fast(config("C", policy_file, seed=seed), 120)
        _same(together.records[w], alone.records[0])


def test_method_c_policy_changes_the_trajectory(policy_file):
    c, _ = _fast(config("C", policy_file), 200)
    b, _ = _fast(config("B"), 200)
    assert not np.array_equal(np.array(c.records[0].positions), np.array(b.records[0].positions))


def test_plan_with_thresholds_round_trips_the_codec():
    plan = {"step": 10, "swarms": [{"swarm": 0, "leader": 0, "members": [0, 1], "agent": 0}],
            "events": [], "thresholds": [12, 3]}
    assert decode(encode("plan", **plan), "plan")["thresholds"] == [12, 3]
    plan["thresholds"] = None  # Methods A and B
    assert decode(encode("plan", **plan), "plan")["thresholds"] is None


def test_missing_policy_file_says_what_to_do(tmp_path):
    with pytest.raises(PolicyError, match="swarmrt train"):
        policy_for(config("C", tmp_path / "none.npz"))
    with pytest.raises(PolicyError, match="swarmrt train"):
        FastRunner(config("C", tmp_path / "none.npz"), builtin_map("B"), [0])


def test_policy_trained_on_other_features_is_refused(policy_file, tmp_path):
    with pytest.raises(PolicyError, match="retrain"):
        load_policy(policy_file, system_feature_names(6), swarm_feature_names(8))
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(PolicyError, match="cannot be read"):
        load_policy(bad, system_feature_names(K), swarm_feature_names(K))
    np.savez(tmp_path / "other.npz", x=np.zeros(2))
    with pytest.raises(PolicyError, match="not a swarmrt-method-c"):
        load_policy(tmp_path / "other.npz", system_feature_names(K), swarm_feature_names(K))


def _damaged(kind: str, good: Path, path: Path) -> Path:
    """A copy of the policy file ``good`` damaged one way."""
    data = good.read_bytes()
    with np.load(good) as npz:
        arrays = {k: npz[k] for k in npz.files}
    if kind == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif kind == "bad member":  # the first member's compressed bytes, overwritten
        import zipfile

        with zipfile.ZipFile(good) as z:
            info = z.infolist()[0]
        start = info.header_offset + 30 + len(info.filename) + len(info.extra)
        data = bytearray(data)
        data[start + 10: start + 60] = bytes(50)
        path.write_bytes(bytes(data))
    elif kind == "npy":
        with path.open("wb") as f:
            np.save(f, np.zeros(3))
    else:
        if kind == "no meta":
            del arrays["meta"]
        else:
            arrays["meta"] = np.array({"meta not JSON": "{oops", "meta a list": "[1, 2]"}[kind])
        np.savez(path, **arrays)
    return path


@pytest.mark.parametrize("kind, message", [
    ("truncated", "cannot be read as .npz"), ("bad member", "cannot be read as .npz"),
    ("npy", "not an archive"), ("no meta", "lacks meta"), ("meta not JSON", "meta is not JSON"),
    ("meta a list", "meta must be a JSON object")])
def test_a_damaged_policy_file_is_one_policy_error(kind, message, policy_file, tmp_path):
    from swarmrt.agents.policy import policy_identity

    bad = _damaged(kind, policy_file, tmp_path / "bad.npz")
    with pytest.raises(PolicyError, match=message) as info:
        load_policy(bad, system_feature_names(K), swarm_feature_names(K))
    assert str(bad) in str(info.value)
    identity = policy_identity(bad)
    assert identity["file"] == str(bad)
    assert ("error" in identity) == (kind != "no meta")  # no meta: no training facts


def test_a_damaged_policy_file_fails_a_run_in_one_line(policy_file, tmp_path, capsys):
    from swarmrt.runtime.cli import main

    bad = _damaged("truncated", policy_file, tmp_path / "cut.npz")
    config = tmp_path / "c.toml"
    config.write_text(f'[run]\nmethod = "C"\nsteps = 5\n[policy]\nfile = "{bad}"\n')
    assert main(["run", "--mode", "fast", "--config", str(config), "--out",
                 str(tmp_path / "out"), "--rerun", "off", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "cut.npz cannot be read as .npz" in err and "Traceback" not in err


def test_save_policy_replaces_the_file_whole(policy_file, tmp_path, monkeypatch):
    target = tmp_path / "p.npz"
    random_policy(target, seed=1)
    before = target.read_bytes()

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", killed)
    with pytest.raises(KeyboardInterrupt):
        random_policy(target, seed=2)
    assert target.read_bytes() == before  # the earlier file, whole
    assert [p.name for p in tmp_path.iterdir()] == ["p.npz"]  # and no temporary left


def test_thresholds_are_robot_counts_with_th_i_below_th_b():
    assert thresholds_of(np.array([9.6, 2.4])) == (10, 2)
    assert thresholds_of(np.array([3.0, 7.0])) == (3, 2)
    assert thresholds_of(np.array([0.2, -4.0])) == (2, 0)


def always_branch(path, base):
    """An eq. 7 policy whose pi_s chooses branch whatever the state (its last bias)."""
    with np.load(base) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["system/b2"] = np.array([0.0, 50.0, 0.0], np.float32)
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["thresholds", "eq7"])
def test_distributed_method_c_follows_the_inproc_trajectory(kind, policy_file, eq7_policy_file,
                                                            tmp_path):
    """Every role a process: the system and swarm agent processes run the policy too. The
    eq. 7 policy branches as soon as the swarm has travelled (step 150 in Environment B)."""
    from test_distributed import Run, no_tracebacks, run_inproc, small_config

    if kind == "eq7":
        eager = always_branch(tmp_path / "branch.npz", eq7_policy_file)
        cfg = small_config(steps=170, robots=8, run={"method": "C", "env": "B"},
                           policy={"file": str(eager)}, system={"th_b": 4, "th_i": 2})
    else:
        cfg = small_config(steps=60, robots=8, run={"method": "C"},
                           policy={"file": str(policy_file)})
    run = Run(cfg, tmp_path / "dist", command=("run", "--mode", "distributed"))
    try:
        run.connect()
        assert run.wait() == 0, run.stderr.read_text()[-2000:]
    finally:
        run.stop()
    ref = run_inproc(cfg, tmp_path / "inproc")
    assert (run.out / "coverage.csv").read_text() == \
        (tmp_path / "inproc" / "coverage.csv").read_text()
    assert (run.out / "events.csv").read_text() == \
        (tmp_path / "inproc" / "events.csv").read_text()
    assert run.result()["final_exploration_rate"] == ref["final_exploration_rate"]
    if kind == "eq7":
        assert "pi_s chose branch" in (run.out / "events.csv").read_text()
    no_tracebacks(run.logs())


def test_the_shipped_policy_is_a_trained_one_for_these_features():
    """swarmrt ships a policy trained by `swarmrt train` on the current state features."""
    from swarmrt.agents.policy import SHIPPED, policy_identity

    policy = policy_for(config("C"))  # refuses a policy trained on other features
    ident = policy_identity()
    assert ident["shipped"] and ident["file"] == str(SHIPPED)
    assert ident["trained_on"] == "C" and ident["episodes"] > 0 and ident["env_steps"] > 0
    assert policy.meta["config"]["train"]["episode_steps"] == 956  # the experiments' T
    assert policy.pi_s.kind == "eq7"  # experiments/method_c_eq7.toml, as docs/method_c.md says
    assert policy.meta["config"]["a2c"]["total_timesteps"] == 2_294_400
    assert policy.meta["episodes"] == 150  # best_policy.npz: the best validation
    thresholds = load_policy(SHIPPED.with_name("method_c_thresholds.npz"),
                             system_feature_names(K), swarm_feature_names(K))
    assert thresholds.pi_s.kind == "thresholds" and thresholds.meta["episodes"] > 0


@pytest.mark.slow
def test_method_c_runs_distributed_with_the_shipped_policy(tmp_path):
    """`swarmrt run --method C --mode distributed` with no [policy] file: every role a process,
    the system and swarm agent processes on the shipped policy, the same run as in fast mode;
    result.json names the policy it ran."""
    from test_distributed import Run, no_tracebacks, small_config

    from swarmrt.agents.policy import policy_identity
    from swarmrt.runtime.cli import main

    cfg = small_config(steps=50, robots=8)  # Method B in the file; --method C overrides it
    run = Run(cfg, tmp_path / "dist", "--method", "C", command=("run", "--mode", "distributed"))
    try:
        run.connect()
        assert run.wait() == 0, run.stderr.read_text()[-2000:]
    finally:
        run.stop()
    config = tmp_path / "dist.toml"
    assert main(["run", "--config", str(config), "--method", "C", "--mode", "fast",
                 "--out", str(tmp_path / "fast"), "--rerun", "off"]) == 0
    for name in ("coverage.csv", "events.csv"):
        assert (run.out / name).read_text() == (tmp_path / "fast" / name).read_text()
    result = run.result()
    assert result["method"] == "C" and result["lockstep"] == "exact"
    assert result["policy"] == policy_identity() and result["policy"]["shipped"]
    no_tracebacks(run.logs())


@pytest.mark.parametrize("command", [["run", "--mode", "fast"], ["run", "--mode", "inproc"],
                                     ["up"]])
def test_run_without_a_policy_is_one_clear_error(command, tmp_path, capsys):
    from swarmrt.runtime.cli import main

    config = tmp_path / "c.toml"
    config.write_text(f'[run]\nmethod = "C"\nsteps = 5\n[policy]\nfile = "{tmp_path}/no.npz"\n')
    assert main([*command, "--config", str(config), "--out", str(tmp_path / "out"),
                 "--rerun", "off"]) == 2
    err = capsys.readouterr().err
    assert "no.npz does not exist" in err and "swarmrt train" in err
    assert not (tmp_path / "out" / "result.json").exists()
