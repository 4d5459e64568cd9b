"""`swarmrt train` stopped by Ctrl-C (or SIGTERM / SIGHUP) says in its one line which
checkpoint file the output dir keeps and the episode it is from, or that none was written."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from test_train_bad_input import checkpoint, config  # noqa: E402

from swarmrt.runtime.cli import main  # noqa: E402
from swarmrt.runtime.learn.method_c import Trainer  # noqa: E402


def _stop_in_episode(episode: int, monkeypatch, stop=None) -> None:
    """The (1-based) ``episode`` is interrupted before it steps: ``stop()`` (default: raise
    KeyboardInterrupt, as Ctrl-C does)."""
    real = Trainer.run_episode

    def run_episode(self):
        if self.episode + 1 == episode:
            if stop is None:
                raise KeyboardInterrupt
            stop()
        return real(self)

    monkeypatch.setattr(Trainer, "run_episode", run_episode)


def _last_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    return lines[-1]


def test_ctrl_c_names_the_checkpoint_it_kept_and_its_episode(tmp_path: Path, monkeypatch,
                                                            capsys) -> None:
    _stop_in_episode(3, monkeypatch)
    out = tmp_path / "out"
    assert main(["train", "--config", str(config(tmp_path)), "--out", str(out)]) == 130
    line = _last_line(capsys.readouterr().err)
    assert line == (f"swarmrt train: interrupted (SIGINT); kept {out / 'checkpoint.pt'} "
                    f"(episode 2): --resume continues from there")
    assert checkpoint(out)["episode"] == 2


def test_ctrl_c_between_checkpoints_names_the_older_checkpoint(tmp_path: Path, monkeypatch,
                                                              capsys) -> None:
    # checkpoint_every = 2: episode 2 is on disk, episode 3 is not when 4 is interrupted
    _stop_in_episode(4, monkeypatch)
    out = tmp_path / "out"
    cfg = config(tmp_path, train={"checkpoint_every": 2}, a2c={"total_timesteps": 160})
    assert main(["train", "--config", str(cfg), "--out", str(out)]) == 130
    line = _last_line(capsys.readouterr().err)
    assert line == (f"swarmrt train: interrupted (SIGINT); kept {out / 'checkpoint.pt'} "
                    f"(episode 2): --resume continues from there (and runs the 1 episode "
                    f"finished after it again)")
    assert checkpoint(out)["episode"] == 2


def test_ctrl_c_before_any_checkpoint_says_none_was_written(tmp_path: Path, monkeypatch,
                                                           capsys) -> None:
    _stop_in_episode(1, monkeypatch)
    out = tmp_path / "out"
    assert main(["train", "--config", str(config(tmp_path)), "--out", str(out)]) == 130
    line = _last_line(capsys.readouterr().err)
    assert line == (f"swarmrt train: interrupted (SIGINT); no checkpoint was written "
                    f"({out / 'checkpoint.pt'} does not exist): start again without --resume")
    assert not (out / "checkpoint.pt").exists()


def test_a_resumed_training_names_the_checkpoint_it_resumed_from(tmp_path: Path, monkeypatch,
                                                                capsys) -> None:
    out = tmp_path / "out"
    first = config(tmp_path, "first.toml", a2c={"total_timesteps": 80})
    assert main(["train", "--config", str(first), "--out", str(out)]) == 0
    _stop_in_episode(3, monkeypatch)
    assert main(["train", "--config", str(config(tmp_path)), "--out", str(out),
                 "--resume"]) == 130
    line = _last_line(capsys.readouterr().err)
    assert line.endswith(f"; kept {out / 'checkpoint.pt'} (episode 2): --resume continues "
                         f"from there")


def test_sigterm_takes_ctrl_cs_path(tmp_path: Path, monkeypatch, capsys) -> None:
    before = signal.getsignal(signal.SIGTERM)

    def sigterm() -> None:
        # without a handler of the training's own, SIGTERM would end the test process
        assert signal.getsignal(signal.SIGTERM) != before, "training takes no SIGTERM"
        os.kill(os.getpid(), signal.SIGTERM)

    _stop_in_episode(2, monkeypatch, stop=sigterm)
    out = tmp_path / "out"
    assert main(["train", "--config", str(config(tmp_path)), "--out", str(out)]) == 143
    line = _last_line(capsys.readouterr().err)
    assert line == (f"swarmrt train: interrupted (SIGTERM); kept {out / 'checkpoint.pt'} "
                    f"(episode 1): --resume continues from there")
    assert signal.getsignal(signal.SIGTERM) == before
