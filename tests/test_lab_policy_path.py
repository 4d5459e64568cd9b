"""``[policy] file`` follows the rule of the other paths a config file names (a study's
scenario configs, a ROS map's image): a relative path is relative to the config file that
names it. Configs written before the rule named it relative to the current directory (the
repository's root); such a path still resolves there when nothing of its name is beside the
config, and a policy found in neither place is one error naming both. Absolute paths stay as
they are, and a run's config.json holds the path as that run resolved it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from swarmrt.agents.policy import SHIPPED, policy_path
from swarmrt.runtime import cli
from swarmrt.runtime.config import ConfigError, load, resolve_policy_file
from swarmrt.runtime.lab.experiment import ExperimentError, load_experiment
from swarmrt.runtime.lab.study import StudyError, load_study

ROOT = Path(__file__).resolve().parents[1]


def _policy(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(SHIPPED, path)
    return path


def _run_config(path: Path, file: str, method: str = "C") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f'[run]\nmethod = "{method}"\nsteps = 5\nrobots = 5\n'
                    f'[policy]\nfile = "{file}"\n')
    return path


@pytest.fixture
def here(tmp_path: Path, monkeypatch) -> Path:
    """A current directory with a config directory ``cfg`` below it."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_a_relative_policy_is_relative_to_the_config_file(here: Path) -> None:
    _policy(here / "cfg" / "p.npz")
    cfg = load(_run_config(here / "cfg" / "c.toml", "p.npz"))
    assert policy_path(cfg).resolve() == (here / "cfg" / "p.npz").resolve()
    # the path stays relative (a config hash must not depend on where the checkout is)
    cfg = load(Path("cfg/c.toml"))
    assert cfg.policy.file == str(Path("cfg") / "p.npz")


def test_the_file_beside_the_config_wins_over_one_in_the_current_directory(here: Path) -> None:
    _policy(here / "cfg" / "p.npz")
    _policy(here / "p.npz")
    cfg = load(_run_config(here / "cfg" / "c.toml", "p.npz"))
    assert policy_path(cfg).resolve() == (here / "cfg" / "p.npz").resolve()


def test_a_path_relative_to_the_current_directory_still_resolves(here: Path) -> None:
    """An older config (experiments/x.toml naming results/.../best_policy.npz from the
    repository's root) keeps working."""
    _policy(here / "results" / "train" / "best_policy.npz")
    cfg = load(_run_config(here / "experiments" / "c.toml", "results/train/best_policy.npz"))
    assert cfg.policy.file == "results/train/best_policy.npz"


def test_absolute_and_empty_paths_stay_as_they_are(here: Path) -> None:
    absolute = _policy(here / "elsewhere" / "p.npz")
    assert load(_run_config(here / "cfg" / "c.toml", str(absolute))).policy.file == str(absolute)
    missing = here / "nowhere" / "p.npz"
    assert load(_run_config(here / "cfg" / "c.toml", str(missing))).policy.file == str(missing)
    assert load(_run_config(here / "cfg" / "c.toml", "")).policy.file == ""


def test_a_policy_in_neither_place_is_one_error_naming_both(here: Path) -> None:
    config = _run_config(here / "cfg" / "c.toml", "p.npz")
    with pytest.raises(ConfigError) as info:
        load(config)
    message = str(info.value)
    assert message.startswith(f"{config}: [policy] file = 'p.npz' exists neither relative to the "
                              f"config file ({here / 'cfg' / 'p.npz'}) nor to the current "
                              f"directory ({here / 'p.npz'})")
    # a method that does not read the policy does not need it
    assert load(config, {"run": {"method": "B"}}).run.method == "B"
    assert load(_run_config(here / "cfg" / "a.toml", "p.npz", method="A")).policy.file == "p.npz"
    # --method C on the command line needs it
    with pytest.raises(ConfigError, match="exists neither relative to the config file"):
        load(here / "cfg" / "a.toml", {"run": {"method": "C"}})


def test_swarmrt_run_opens_the_policy_beside_its_config(here: Path, capsys) -> None:
    _policy(here / "cfg" / "p.npz")
    config = _run_config(here / "cfg" / "c.toml", "p.npz")
    out = here / "out"
    assert cli.main(["run", "--config", str(config), "--out", str(out), "--rerun", "off",
                     "--quiet"]) == 0
    result = json.loads((out / "result.json").read_text())
    assert Path(result["policy"]["file"]).resolve() == (here / "cfg" / "p.npz").resolve()
    # the run's config.json holds the path as resolved; loading it opens the same file
    written = json.loads((out / "config.json").read_text())
    assert Path(written["policy"]["file"]).resolve() == (here / "cfg" / "p.npz").resolve()
    assert load(out / "config.json").policy.file == written["policy"]["file"]


def test_an_experiment_resolves_its_policy_beside_its_config(here: Path) -> None:
    _policy(here / "cfg" / "p.npz")
    config = here / "cfg" / "e.toml"
    config.write_text('[experiment]\nmethods = ["A", "C"]\nenvs = ["A"]\nepisodes = 1\n'
                      'steps = 5\n[policy]\nfile = "p.npz"\n')
    exp = load_experiment(config)
    assert policy_path(exp.run_config("A", "C")).resolve() == (here / "cfg" / "p.npz").resolve()
    (here / "cfg" / "p.npz").unlink()
    with pytest.raises(ExperimentError, match=r"\[policy\] file = 'p.npz' exists neither relative "
                                              r"to the config file"):
        load_experiment(config)
    config.write_text(config.read_text().replace('["A", "C"]', '["A", "B"]'))
    assert load_experiment(config).methods == ("A", "B")


def test_an_experiments_config_hash_does_not_depend_on_how_its_path_is_typed(
        here: Path, monkeypatch) -> None:
    """The same config on the same files, named by an absolute path, a relative one, or from
    its own directory: the same runs (a resumed experiment would refuse them otherwise)."""
    from swarmrt.runtime.lab.experiment import config_hash

    _policy(here / "cfg" / "p.npz")
    config = here / "cfg" / "e.toml"
    config.write_text('[experiment]\nmethods = ["A", "C"]\nenvs = ["A"]\nepisodes = 1\n'
                      'steps = 5\n[policy]\nfile = "p.npz"\n')

    def hashes(path: Path) -> list[str]:
        exp = load_experiment(path)
        return [config_hash(exp.run_config("A", m)) for m in ("A", "C")]

    typed = [hashes(config), hashes(Path("cfg/e.toml"))]
    monkeypatch.chdir(here / "cfg")
    typed.append(hashes(Path("e.toml")))
    assert typed[0] == typed[1] == typed[2]
    (here / "cfg" / "p.npz").write_bytes(b"another policy")  # Method C's runs know it
    assert hashes(Path("e.toml"))[0] == typed[0][0] and hashes(Path("e.toml"))[1] != typed[0][1]


def test_a_study_scenario_policy_is_relative_to_the_scenario_config(here: Path) -> None:
    _policy(here / "cfg" / "scenarios" / "p.npz")
    (here / "cfg" / "scenarios" / "s.toml").write_text('[policy]\nfile = "p.npz"\n')
    _policy(here / "cfg" / "q.npz")
    study = here / "cfg" / "study.toml"
    study.write_text('[study]\nmethods = ["C"]\nenvs = ["A"]\nepisodes = 1\nsteps = 5\n'
                     '[[study.scenario]]\nname = "own"\nconfig = "scenarios/s.toml"\n'
                     '[policy]\nfile = "q.npz"\n')
    s = load_study(study)
    cells = {c.condition.slug: c for c in s.cells()}
    assert policy_path(s.run_config(cells["clean"])).resolve() == \
        (here / "cfg" / "q.npz").resolve()
    assert policy_path(s.run_config(cells["own"])).resolve() == \
        (here / "cfg" / "scenarios" / "p.npz").resolve()
    (here / "cfg" / "scenarios" / "p.npz").unlink()
    with pytest.raises(StudyError, match=r"s\.toml: \[policy\] file = 'p.npz' exists neither "
                                         r"relative to the config file"):
        load_study(study)


def test_a_malformed_policy_file_is_left_for_the_config_check(here: Path) -> None:
    data = {"policy": {"file": 3}}
    assert resolve_policy_file(data, here / "c.toml", needed=True) is data
    config = here / "c.toml"
    config.write_text('[run]\nmethod = "C"\n[policy]\nfile = 3\n')
    with pytest.raises(ConfigError, match=r"\[policy\] file must be a string"):
        load(config)


@pytest.mark.parametrize("config", sorted((ROOT / "experiments").glob("*.toml")),
                         ids=lambda p: p.name)
def test_the_repositorys_configs_still_resolve(config: Path, monkeypatch) -> None:
    monkeypatch.chdir(ROOT)
    text = config.read_text()
    relative = config.relative_to(ROOT)
    if "[experiment]" in text:
        load_experiment(relative)
    elif "[study]" in text:
        load_study(relative)
    elif "[train]" in text:
        pytest.importorskip("torch")
        from swarmrt.runtime.learn.method_c import load_train_config

        load_train_config(relative)
    else:
        load(relative)
