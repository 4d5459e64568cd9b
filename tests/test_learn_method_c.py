"""Method C's training: `swarmrt train` end to end on a tiny budget (outputs, determinism,
--resume), and the export round trip (torch and numpy policies act alike)."""

from __future__ import annotations

import copy
import csv
import json
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from swarmrt.agents.policy import load_policy, scale_action, thresholds_of  # noqa: E402
from swarmrt.runtime.cli import main  # noqa: E402
from swarmrt.runtime.config import ConfigError  # noqa: E402
from swarmrt.runtime.learn.method_c import (  # noqa: E402
    Trainer,
    episode_seeds,
    max_seed,
    train_config,
)

ROOT = Path(__file__).resolve().parents[1]
TINY = """
[train]
env = "C"
episode_steps = 60
[a2c]
num_envs = 2
n_steps = 2
total_timesteps = {budget}
seed = 3
"""


def tiny(tmp_path, budget: int = 240, name: str = "tiny.toml"):
    path = tmp_path / name
    path.write_text(TINY.format(budget=budget))
    return path


def curve(out):
    with (out / "curve.csv").open() as f:
        return [{k: v for k, v in row.items() if k != "seconds"} for row in csv.DictReader(f)]


def policy_arrays(out):
    with np.load(out / "policy.npz") as data:
        return {k: data[k] for k in data.files if k != "meta"}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("train")
    out = tmp / "a"
    assert main(["train", "--config", str(tiny(tmp)), "--out", str(out)]) == 0
    return tmp, out


def test_train_writes_curve_checkpoint_and_policy(trained):
    _, out = trained
    rows = curve(out)
    assert [int(r["episode"]) for r in rows] == [1, 2]
    assert [int(r["env_steps"]) for r in rows] == [120, 240]
    assert all(0 < float(r["final_rate_mean"]) < 1 for r in rows)
    assert all(np.isfinite(float(r["value_loss"])) for r in rows)
    assert (out / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "checkpoint.pt").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 2 and summary["seconds_per_1k_env_steps"] > 0


def test_training_is_deterministic_for_a_seed(trained):
    tmp, out = trained
    again = tmp / "b"
    assert main(["train", "--config", str(tiny(tmp)), "--out", str(again)]) == 0
    assert curve(again) == curve(out)
    a, b = policy_arrays(out), policy_arrays(again)
    assert a.keys() == b.keys()
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_resume_continues_where_the_run_stopped(trained):
    tmp, out = trained
    cut = tmp / "c"
    assert main(["train", "--config", str(tiny(tmp, 120, "half.toml")), "--out", str(cut)]) == 0
    assert len(curve(cut)) == 1
    assert main(["train", "--config", str(tiny(tmp)), "--out", str(cut), "--resume"]) == 0
    assert curve(cut) == curve(out)
    a, b = policy_arrays(out), policy_arrays(cut)
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_resume_refuses_another_config_and_a_missing_checkpoint(trained, tmp_path, capsys):
    _, out = trained
    other = tmp_path / "other.toml"
    other.write_text(TINY.format(budget=240).replace("seed = 3", "seed = 4"))
    assert main(["train", "--config", str(other), "--out", str(out), "--resume"]) == 2
    assert "another training config" in capsys.readouterr().err
    assert main(["train", "--config", str(other), "--out", str(tmp_path / "none"),
                 "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_a_new_run_refuses_an_out_that_holds_one(trained, capsys):
    tmp, out = trained
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert main(["train", "--config", str(tiny(tmp, 120, "again.toml")), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{out} holds a training run (checkpoint.pt); pass --resume" in err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


def _bad_checkpoint(kind, good):
    if kind == "truncated":
        return good.read_bytes()[: good.stat().st_size // 2]
    if kind == "text":
        return b"12 not a checkpoint at all\n"
    state = torch.load(good, weights_only=True)
    if kind == "no config":
        del state["config"]
    elif kind == "not a dict":
        state = [1, 2, 3]
    elif kind == "other shapes":  # e.g. written by a version with more features
        w = state["swarm"]["actor.0.weight"]
        state["swarm"]["actor.0.weight"] = torch.zeros(w.shape[0], w.shape[1] + 2)
    elif kind == "other optimiser":
        exp = state["optimizer"]["state"][0]["exp_avg"]
        state["optimizer"]["state"][0]["exp_avg"] = torch.zeros(exp.shape[0] + 1, *exp.shape[1:])
    elif kind == "pickled object":
        state["curve"] = Path("x")  # refused by weights_only: no code runs on load
    path = good.with_name("bad.pt")
    torch.save(state, path)
    return path.read_bytes()


@pytest.mark.parametrize("kind, why", [
    ("truncated", "PytorchStreamReader"), ("text", "UnpicklingError"),
    ("no config", "it lacks config"), ("not a dict", "it holds a list"),
    ("other shapes", "swarm network's actor.0.weight is"),
    ("other optimiser", "optimiser state exp_avg"), ("pickled object", "UnpicklingError")])
def test_resume_refuses_a_damaged_or_foreign_checkpoint(kind, why, trained, tmp_path, capsys):
    tmp, out = trained
    cut = tmp_path / "cut"
    shutil.copytree(out, cut)
    (cut / "checkpoint.pt").write_bytes(_bad_checkpoint(kind, out / "checkpoint.pt"))
    before = (cut / "curve.csv").read_text()
    assert main(["train", "--config", str(tiny(tmp)), "--out", str(cut), "--resume"]) == 2
    err = capsys.readouterr().err
    assert f"{cut / 'checkpoint.pt'} is not a readable training checkpoint" in err
    assert why in err and "start a new --out" in err and len(err.splitlines()) == 1
    assert (cut / "curve.csv").read_text() == before


def test_a_refused_checkpoint_changes_nothing_in_the_trainer(trained, tmp_path):
    tmp, out = trained
    shutil.copytree(out, tmp_path / "o")
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    w = state["swarm"]["critic.4.weight"]  # the system network fits, the swarm's does not
    state["swarm"]["critic.4.weight"] = torch.zeros(w.shape[0] + 1, w.shape[1])
    torch.save(state, tmp_path / "o" / "checkpoint.pt")
    trainer = Trainer(train_config(tomllib.loads(tiny(tmp).read_text())), tmp_path / "o")
    nets = copy.deepcopy([trainer.system.state_dict(), trainer.swarm.state_dict()])
    with pytest.raises(ConfigError, match=r"critic\.4\.weight"):
        trainer.resume()
    for net, saved in zip((trainer.system, trainer.swarm), nets, strict=True):
        assert all(torch.equal(v, saved[k]) for k, v in net.state_dict().items())
    assert trainer.episode == 0 and trainer.curve == [] and trainer.optimizer.state == {}


def test_the_seed_bound_keeps_every_world_seed_in_int64():
    data = {"train": {"episode_steps": 60}, "a2c": {"num_envs": 3, "total_timesteps": 1800}}
    top = max_seed(10, 3)
    cfg = train_config({**data, "a2c": {**data["a2c"], "seed": top}})
    last = episode_seeds(cfg.a2c.seed, 9, 3)  # the budget's last episode
    assert np.asarray(last, dtype=np.int64).tolist() == last
    with pytest.raises(OverflowError):
        np.asarray(episode_seeds(top + 1, 9, 3), dtype=np.int64)
    with pytest.raises(ConfigError, match=f"seed must be at most {top}"):
        train_config({**data, "a2c": {**data["a2c"], "seed": top + 1}})


@pytest.mark.parametrize("data, message", [
    ({"trian": {}}, "unknown section [trian]"),
    ({"a2c": {"n_stepz": 3}}, "unknown key 'n_stepz' in [a2c]"),
    ({"a2c": {"gamma": "high"}}, "[a2c] gamma must be float"),
    ({"a2c": {"num_envs": 0}}, "[a2c] num_envs must be in [1, 1024], got 0"),
    ({"a2c": {"num_envs": 5000}}, "[a2c] num_envs must be in [1, 1024], got 5000"),
    ({"a2c": {"hidden": -3}}, "[a2c] hidden must be in [1, 1024], got -3"),
    ({"a2c": {"hidden": 0}}, "[a2c] hidden must be in [1, 1024], got 0"),
    ({"a2c": {"max_grad_norm": -0.5}}, "[a2c] max_grad_norm must be > 0, got -0.5"),
    ({"a2c": {"max_grad_norm": 0}}, "[a2c] max_grad_norm must be > 0, got 0"),
    ({"a2c": {"vf_coef": -1}}, "[a2c] vf_coef must be >= 0, got -1"),
    ({"a2c": {"ent_coef": -5.0}}, "[a2c] ent_coef must be >= 0, got -5"),
    ({"a2c": {"log_std_init": 500.0}}, "[a2c] log_std_init must be in [-5, 2]"),
    ({"a2c": {"log_std_init": -6}}, "[a2c] log_std_init must be in [-5, 2]"),
    ({"a2c": {"seed": 10**14}}, "[a2c] seed = 100000000000000 is too large"),
    ({"a2c": {"total_timesteps": 10**12}}, "episodes; at most 100003 (beyond that a seed's"),
    ({"a2c": {"anneal_lr": 1}}, "[a2c] anneal_lr must be bool, got 1"),
    ({"actions": {"th_max": 2.0}}, "th_max <= 1"),
    ({"system": {"th_b": 1}}, "[system] th_b"),
    ({"actions": {"system": "rule"}}, "[actions] system must be one of thresholds, eq7"),
    ({"train": {"validate_seed": 1000}}, "[train] validate_seed must be in [0, 1000)"),
])
def test_bad_training_configs_name_the_key(data, message):
    with pytest.raises(ConfigError) as info:
        train_config(data)
    assert message in str(info.value)


def test_torch_and_numpy_policies_give_the_same_actions(tmp_path):
    trainer = Trainer(train_config({"train": {"episode_steps": 60}}), tmp_path)
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():  # weights far from their near-zero initial output layer
        for p in [*trainer.system.parameters(), *trainer.swarm.parameters()]:
            p.copy_(torch.randn(p.shape, generator=gen) * 0.7)
    path = trainer.export(tmp_path / "policy.npz")
    policy = load_policy(path, trainer.features["system"], trainer.features["swarm"])
    rng = np.random.default_rng(1)
    for level, agent, actor, bounds in (
            ("system", trainer.system, policy.pi_s, trainer.cfg.actions.system_bounds()),
            ("swarm", trainer.swarm, policy.pi_w, trainer.cfg.actions.swarm())):
        obs = rng.uniform(-1, 2, (500, len(trainer.features[level])))
        with torch.no_grad():
            mean32 = agent.deterministic_action(torch.as_tensor(obs, dtype=torch.float32))
            mean64 = copy.deepcopy(agent).double().deterministic_action(torch.as_tensor(obs))
        torch_act = scale_action(mean64.numpy(), *bounds)
        numpy_act = actor.act(obs)
        assert np.abs(numpy_act - torch_act).max() < 1e-9
        assert np.abs(actor.raw(obs) - mean32.numpy()).max() < 1e-4
        assert (np.abs(actor.raw(obs)) > 1).any() and (np.abs(actor.raw(obs)) < 1).any()
        if level == "system":
            assert [thresholds_of(a) for a in numpy_act] == [thresholds_of(a) for a in torch_act]
    for obs in (rng.uniform(-1, 2, (1, 23)), rng.uniform(-1, 2, (7, 23))):  # batch-independent
        assert np.array_equal(policy.pi_s.act(obs)[-1:], policy.pi_s.act(obs[-1:]))


def test_a_trained_policy_runs_method_c_without_torch(trained, tmp_path):
    _, out = trained
    config = tmp_path / "c.toml"
    config.write_text(f'[run]\nmethod = "C"\nenv = "B"\nsteps = 40\n'
                      f'[policy]\nfile = "{out / "policy.npz"}"\n')
    code = (f"import sys\nfrom swarmrt.runtime.cli import main\n"
            f"for mode in ('fast', 'inproc'):\n"
            f"    assert main(['run', '--config', {str(config)!r}, '--mode', mode, '--rerun',"
            f" 'off', '--out', {str(tmp_path)!r} + '/' + mode]) == 0\n"
            f"assert 'torch' not in sys.modules, 'running Method C imported torch'\n")
    done = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True,
                          timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    fast = json.loads((tmp_path / "fast" / "result.json").read_text())
    inproc = json.loads((tmp_path / "inproc" / "result.json").read_text())
    assert fast["method"] == "C"
    assert fast["final_exploration_rate"] == inproc["final_exploration_rate"]


def test_the_shipped_training_config_trains(tmp_path):
    """experiments/method_c.toml as it is, on a budget of one short episode."""
    data = tomllib.loads((ROOT / "experiments" / "method_c.toml").read_text())
    data["train"].update(episode_steps=40, out=str(tmp_path))
    data["a2c"]["total_timesteps"] = 1
    trainer = Trainer(train_config(data))
    assert trainer.total_episodes() == 1
    trainer.train()
    assert (tmp_path / "policy.npz").exists() and len(trainer.curve) == 1


def test_the_hierarchical_update_learns_both_levels(tmp_path):
    """A bandit on the update alone: the team reward is highest when pi_s outputs 0.5 and
    every pi_w -0.3; the joint-advantage update must move both deterministic actions there."""
    from swarmrt.runtime.learn.method_c import Rollout

    trainer = Trainer(train_config({"a2c": {"num_envs": 16, "n_steps": 1, "gamma": 0.0,
                                            "learning_rate": 3e-3, "log_std_init": -0.5}}),
                      tmp_path)
    gen = torch.Generator().manual_seed(0)
    n_s, n_w = len(trainer.features["system"]), len(trainer.features["swarm"])
    for _ in range(400):
        rollout = Rollout()
        step = rollout.open()
        system_obs, swarm_obs = torch.rand((16, n_s), generator=gen), torch.rand((40, n_w),
                                                                                generator=gen)
        world = torch.randint(0, 16, (40,), generator=gen)
        with torch.no_grad():
            u_s = trainer.system.distribution(system_obs).sample()
            u_w = trainer.swarm.distribution(swarm_obs).sample()
        step.update(system_obs=system_obs, system_act=u_s, swarm_obs=swarm_obs,
                    swarm_act=u_w, swarm_world=world)
        swarm_cost = torch.zeros(16).index_add(0, world, ((u_w + 0.3) ** 2).sum(-1))
        step["reward"] = -((u_s - 0.5) ** 2).sum(-1) - swarm_cost / 5
        trainer.update(rollout, last=True)
    with torch.no_grad():
        a_s = trainer.system.deterministic_action(torch.rand((64, n_s), generator=gen))
        a_w = trainer.swarm.deterministic_action(torch.rand((64, n_w), generator=gen))
    assert (a_s.mean(0) - 0.5).abs().max() < 0.15, a_s.mean(0)
    assert (a_w.mean(0) + 0.3).abs().max() < 0.25, a_w.mean(0)


def test_an_eq7_system_policy_exports_and_acts_alike_in_torch_and_numpy(tmp_path):
    trainer = Trainer(train_config({"train": {"episode_steps": 60},
                                    "actions": {"system": "eq7"}}), tmp_path)
    assert trainer.system.discrete and not trainer.swarm.discrete
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in trainer.system.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * 0.7)
    policy = load_policy(trainer.export(tmp_path / "policy.npz"), trainer.features["system"],
                         trainer.features["swarm"])
    assert policy.pi_s.kind == "eq7" and policy.pi_w.kind == "thresholds"
    obs = np.random.default_rng(2).uniform(-1, 2, (500, len(trainer.features["system"])))
    with torch.no_grad():
        chosen = trainer.system.deterministic_action(torch.as_tensor(obs).float()).numpy()
    numpy_choice = policy.pi_s.act(obs)
    assert numpy_choice.shape == (500, 1)
    assert np.array_equal(numpy_choice[:, 0], chosen.astype(np.float64))
    assert set(chosen.tolist()) == {0, 1, 2}


def test_training_an_eq7_policy_records_its_choices(tmp_path):
    config = tmp_path / "eq7.toml"
    config.write_text(TINY.format(budget=240) + '[actions]\nsystem = "eq7"\n')
    assert main(["train", "--config", str(config), "--out", str(tmp_path / "o")]) == 0
    rows = curve(tmp_path / "o")
    assert len(rows) == 2
    for row in rows:
        shares = float(row["branch_share"]), float(row["integrate_share"])
        assert all(0.0 <= x <= 1.0 for x in shares) and sum(shares) <= 1.0
        assert float(row["th_b_mean"]) == 10.0  # the config's th_b: a size bound only
    with np.load(tmp_path / "o" / "policy.npz") as data:
        assert str(data["system/kind"]) == "eq7"


def test_validation_keeps_the_best_deployed_policy_and_leaves_training_unchanged(tmp_path):
    plain = tiny(tmp_path, budget=480, name="plain.toml")
    checked = tmp_path / "checked.toml"
    checked.write_text(TINY.format(budget=480).replace(
        "[a2c]", "validate_every = 1\nvalidate_episodes = 3\n[a2c]"))
    assert main(["train", "--config", str(plain), "--out", str(tmp_path / "p")]) == 0
    assert main(["train", "--config", str(checked), "--out", str(tmp_path / "v")]) == 0
    assert curve(tmp_path / "p") == curve(tmp_path / "v")  # validation draws nothing
    with (tmp_path / "v" / "validation.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["episode"]) for r in rows] == [1, 2, 3, 4]
    means = [float(r["rate_mean"]) for r in rows]
    best = int(np.argmax(means))
    assert [r["best"] == "True" for r in rows][best] and rows[0]["best"] == "True"
    summary = json.loads((tmp_path / "v" / "summary.json").read_text())
    assert summary["best_validation"]["episode"] == best + 1
    with np.load(tmp_path / "v" / "best_policy.npz") as data:
        assert json.loads(str(data["meta"]))["episodes"] == best + 1
    assert not (tmp_path / "v" / "candidate.npz").exists()
