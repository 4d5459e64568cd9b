"""`swarmrt train` on bad input: a diverging training stops in one line and keeps only finite
weights, an empty output path is refused, and --resume allows what cannot change the
training's numbers and names the setting that can."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from swarmrt.runtime.cli import main  # noqa: E402
from swarmrt.runtime.config import ConfigError  # noqa: E402
from swarmrt.runtime.learn import a2c, method_c  # noqa: E402
from swarmrt.runtime.learn.a2c import A2CArgs, TrainingDiverged  # noqa: E402
from swarmrt.runtime.learn.method_c import Trainer, train_config  # noqa: E402

SMALL = {"train": {"env": "A", "robots": 5, "episode_steps": 40},
         "a2c": {"num_envs": 1, "n_steps": 2, "total_timesteps": 120, "seed": 2}}
"""Three episodes of one small world: about a second each."""


def toml(data: dict) -> str:
    lines = []
    for section, values in data.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def config(tmp_path: Path, name: str = "c.toml", **sections: dict) -> Path:
    """SMALL with ``sections``' keys set over it, as a file."""
    data = {s: {**SMALL.get(s, {}), **sections.get(s, {})} for s in {*SMALL, *sections}}
    path = tmp_path / name
    path.write_text(toml(data))
    return path


def curve(out: Path) -> list[dict[str, str]]:
    with (out / "curve.csv").open() as f:
        return [{k: v for k, v in row.items() if k != "seconds"} for row in csv.DictReader(f)]


def policy_arrays(out: Path, name: str = "policy.npz") -> dict[str, np.ndarray]:
    with np.load(out / name) as data:
        return {k: data[k] for k in data.files if k != "meta"}


def checkpoint(out: Path) -> dict:
    return torch.load(out / "checkpoint.pt", weights_only=True)


def all_finite(state: dict) -> bool:
    return all(bool(torch.isfinite(t).all()) for net in ("system", "swarm")
               for t in state[net].values())


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert "Traceback" not in err
    return lines[-1]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of SMALL (3 episodes) and one of its first 2 episodes."""
    tmp = tmp_path_factory.mktemp("ref")
    outs = {}
    for name, budget in (("three", 120), ("two", 80)):
        cfg = config(tmp, f"{name}.toml", a2c={"total_timesteps": budget})
        assert main(["train", "--config", str(cfg), "--out", str(tmp / name)]) == 0
        outs[name] = tmp / name
    return outs


# -- 1. divergence ------------------------------------------------------------------------


def _inf_rewards_from(episode: int, monkeypatch) -> None:
    """Rewards become inf from the (0-based) ``episode`` on: the returns and the loss too."""
    real = Trainer._reward

    def reward(self, before, after):
        r = real(self, before, after)
        return np.full_like(r, np.inf) if self.episode >= episode else r

    monkeypatch.setattr(Trainer, "_reward", reward)


def test_a_diverging_loss_stops_in_one_line_and_keeps_the_last_finite_checkpoint(
        reference, tmp_path, monkeypatch, capsys):
    _inf_rewards_from(1, monkeypatch)
    out = tmp_path / "out"
    assert main(["train", "--config", str(config(tmp_path)), "--out", str(out)]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "swarmrt train: error: training diverged at episode 2 (" in line
    assert "_loss inf" in line or "_loss nan" in line or "loss nan" in line
    assert "lower [a2c] learning_rate or the [reward] weights" in line
    assert f"kept {out / 'checkpoint.pt'} and {out / 'policy.npz'} (episode 1, the last " \
           "finished one)" in line
    state = checkpoint(out)
    assert state["episode"] == 1 and all_finite(state)
    weights = [v for v in policy_arrays(out).values() if v.dtype.kind == "f"]
    assert weights and all(np.isfinite(v).all() for v in weights)
    assert len(curve(out)) == 1 and not (out / "summary.json").exists()
    assert all(math.isfinite(float(r["value_loss"])) for r in curve(out))


def test_divergence_in_the_first_episode_writes_nothing(tmp_path, monkeypatch, capsys):
    _inf_rewards_from(0, monkeypatch)
    out = tmp_path / "out"
    assert main(["train", "--config", str(config(tmp_path)), "--out", str(out)]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "training diverged at episode 1 (" in line and "nothing was written" in line
    assert not (out / "checkpoint.pt").exists() and not (out / "policy.npz").exists()


def test_divergence_between_checkpoints_saves_the_last_finished_episode(
        reference, tmp_path, monkeypatch, capsys):
    # checkpoint_every = 5: episodes 1 and 2 are not on disk when episode 3 diverges
    _inf_rewards_from(2, monkeypatch)
    out = tmp_path / "out"
    cfg = config(tmp_path, train={"checkpoint_every": 5})
    assert main(["train", "--config", str(cfg), "--out", str(out)]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "diverged at episode 3" in line
    assert f"kept {out / 'checkpoint.pt'} and {out / 'policy.npz'} (episode 2," in line
    assert checkpoint(out)["episode"] == 2
    assert curve(out) == curve(reference["two"])
    a, b = policy_arrays(out), policy_arrays(reference["two"])
    assert all(np.array_equal(a[k], b[k]) for k in a)


def _break_after_step(monkeypatch, breaker) -> None:
    """Every update's step is followed by ``breaker(params)``."""
    real = method_c.optimise

    def optimise(params, optimizer, loss, max_grad_norm):
        real(params, optimizer, loss, max_grad_norm)
        breaker(params)

    monkeypatch.setattr(method_c, "optimise", optimise)


def test_non_finite_parameters_stop_training_before_they_are_saved(tmp_path, monkeypatch,
                                                                   capsys):
    _break_after_step(monkeypatch, lambda params: params[0].data.fill_(float("nan")))
    out = tmp_path / "out"
    assert main(["train", "--config", str(config(tmp_path)), "--out", str(out)]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "training diverged at episode 1 (pi_s's log_std is not finite)" in line
    assert not (out / "checkpoint.pt").exists()


def test_a_gaussian_whose_std_overflows_has_diverged(tmp_path, monkeypatch):
    trainer = Trainer(train_config(SMALL), tmp_path / "out")
    _break_after_step(monkeypatch, lambda params: trainer.swarm.log_std.data.fill_(1e30))
    with pytest.raises(TrainingDiverged, match=r"episode 1 \(pi_w's standard deviation is "
                                               r"\[inf, inf, inf\]\)"):
        trainer.train()
    assert not trainer.checkpoint_path.exists()


@pytest.mark.parametrize("log_std", [200.0, -200.0])  # exp overflows / vanishes in float32
def test_a_policy_whose_outputs_are_not_finite_is_refused_when_it_acts(log_std, tmp_path):
    trainer = Trainer(train_config(SMALL), tmp_path / "out")
    with torch.no_grad():
        trainer.system.log_std.fill_(log_std)
    with pytest.raises(TrainingDiverged, match=r"episode 1 \(pi_s's action distribution is "
                                               r"not finite\)"):
        trainer.train()


def test_the_plain_a2c_loop_stops_on_divergence(monkeypatch):
    gym = pytest.importorskip("gymnasium")
    real = a2c.optimise

    def optimise(params, optimizer, loss, max_grad_norm):
        real(params, optimizer, loss, max_grad_norm)
        params[-1].data.fill_(float("inf"))

    monkeypatch.setattr(a2c, "optimise", optimise)
    args = A2CArgs(total_timesteps=20, num_envs=2, n_steps=5, seed=0)
    with pytest.raises(TrainingDiverged, match=r"training diverged at update 1 \(the agent's"):
        a2c.train(lambda: gym.make("CartPole-v1"), args)


@pytest.mark.parametrize("section, values, message", [
    ("reward", {"coverage": 1e308}, "[reward] coverage must be a number in [0, 1000]"),
    ("reward", {"coverage": -5.0}, "[reward] coverage must be a number in [0, 1000]"),
    ("reward", {"collisions": -1e9}, "[reward] collisions must be a number in [0, 1000]"),
    ("reward", {"alone": 1001}, "[reward] alone must be a number in [0, 1000]"),
    ("a2c", {"learning_rate": 1e30}, "[a2c] learning_rate must be in (0, 1]"),
    ("a2c", {"learning_rate": 1.5}, "[a2c] learning_rate must be in (0, 1]"),
])
def test_reward_weights_and_learning_rate_out_of_range_are_config_errors(section, values,
                                                                        message):
    with pytest.raises(ConfigError) as info:
        train_config({**SMALL, section: {**SMALL.get(section, {}), **values}})
    assert message in str(info.value)


def test_a_huge_reward_weight_fails_the_command_in_one_line(tmp_path, capsys):
    cfg = config(tmp_path, reward={"coverage": 1e308})
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "out")]) == 2
    assert "[reward] coverage must be a number in [0, 1000]" in one_error_line(
        capsys.readouterr().err)
    assert not (tmp_path / "out").exists()


def test_a_checkpoint_with_non_finite_weights_is_refused_on_resume(reference, tmp_path,
                                                                   capsys):
    out = tmp_path / "out"
    shutil.copytree(reference["two"], out)
    state = checkpoint(out)
    state["system"]["log_std"][0] = float("nan")
    torch.save(state, out / "checkpoint.pt")
    before = (out / "policy.npz").read_bytes()
    assert main(["train", "--config", str(config(tmp_path)), "--out", str(out),
                 "--resume"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "is not a readable training checkpoint (its system network's log_std is not " \
           "finite" in line
    assert (out / "policy.npz").read_bytes() == before


# -- 2. an empty output path -------------------------------------------------------------


@pytest.mark.parametrize("out", ["", "   "])
def test_an_empty_train_out_is_refused(out, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match=r"\[train\] out must be a non-empty path"):
        train_config({**SMALL, "train": {**SMALL["train"], "out": out}})
    cfg = config(tmp_path, train={"out": out})
    assert main(["train", "--config", str(cfg)]) == 2
    assert "[train] out must be a non-empty path" in one_error_line(capsys.readouterr().err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


def test_a_blank_out_option_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--config", str(config(tmp_path)), "--out", "   "]) == 2
    assert "--out must be a non-empty path" in one_error_line(capsys.readouterr().err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


# -- 3. --resume: what may change, and what differs --------------------------------------


def test_resume_may_change_where_and_how_often_outputs_are_written(reference, tmp_path):
    out = tmp_path / "out"
    first = config(tmp_path, "first.toml", a2c={"total_timesteps": 80},
                   train={"out": "results/one", "checkpoint_every": 1})
    assert main(["train", "--config", str(first), "--out", str(out)]) == 0
    # another [train] out, checkpoint cadence, and validation (none was logged yet, so its
    # worlds may be chosen now): the trained numbers are those of the uninterrupted run
    again = config(tmp_path, "again.toml", train={"out": "results/two", "checkpoint_every": 2,
                                                  "validate_every": 1,
                                                  "validate_episodes": 1})
    assert main(["train", "--config", str(again), "--out", str(out), "--resume"]) == 0
    assert curve(out) == curve(reference["three"])
    a, b = policy_arrays(out), policy_arrays(reference["three"])
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert (out / "validation.csv").exists() and (out / "best_policy.npz").exists()
    assert checkpoint(out)["config"]["train"]["checkpoint_every"] == 2


def _saved_untrained(tmp_path: Path, data: dict, validations: list | None = None) -> Path:
    """A checkpoint of ``data`` at episode 0 (no training needed to compare configs)."""
    out = tmp_path / "out"
    trainer = Trainer(train_config(data), out)
    trainer.validations = validations or []
    trainer.save()
    return out


def _with(section: str, **values) -> dict:
    return {**SMALL, section: {**SMALL.get(section, {}), **values}}


@pytest.mark.parametrize("old, new, named", [
    (SMALL, _with("a2c", learning_rate=0.002), "[a2c] learning_rate: 0.0007 there, 0.002 here"),
    (SMALL, _with("train", robots=6), "[train] robots: 5 there, 6 here"),
    (SMALL, _with("reward", collisions=0.1), "[reward] collisions: 0.5 there, 0.1 here"),
    (SMALL, _with("swarm", core_fraction=0.6), "[swarm] core_fraction: 0.5 there, 0.6 here"),
    (_with("a2c", anneal_lr=True), {**SMALL, "a2c": {**SMALL["a2c"], "anneal_lr": True,
                                                     "total_timesteps": 240}},
     "[a2c] total_timesteps: 120 there, 240 here"),
])
def test_resume_names_the_setting_that_differs(old, new, named, tmp_path, capsys):
    out = _saved_untrained(tmp_path, old)
    before = (out / "checkpoint.pt").read_bytes()
    cfg = tmp_path / "new.toml"
    cfg.write_text(toml(new))
    assert main(["train", "--config", str(cfg), "--out", str(out), "--resume"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "was written by another training config (" in line and named in line
    assert line.count(" there, ") == 1
    assert (out / "checkpoint.pt").read_bytes() == before


def test_validation_worlds_may_not_change_once_a_validation_is_logged(tmp_path, capsys):
    row = {"episode": 1, "env_steps": 40, "rate_mean": 0.1, "rate_median": 0.1,
           "rate_min": 0.1, "best": True}
    out = _saved_untrained(tmp_path, _with("train", validate_every=1), [row])
    cfg = tmp_path / "new.toml"
    cfg.write_text(toml(_with("train", validate_every=1, validate_seed=501)))
    assert main(["train", "--config", str(cfg), "--out", str(out), "--resume"]) == 2
    assert "[train] validate_seed: 500 there, 501 here" in one_error_line(
        capsys.readouterr().err)


def test_a_malformed_config_in_a_checkpoint_is_unreadable(tmp_path, capsys):
    out = _saved_untrained(tmp_path, SMALL)
    state = checkpoint(out)
    state["config"] = ["not", "a", "config"]
    torch.save(state, out / "checkpoint.pt")
    assert main(["train", "--config", str(config(tmp_path)), "--out", str(out),
                 "--resume"]) == 2
    assert "is not a readable training checkpoint (its config is a list)" in one_error_line(
        capsys.readouterr().err)
