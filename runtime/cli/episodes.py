"""``swarmrt run``, ``up``, ``maps``, ``calibrate``, ``experiment``, ``study``, ``report`` and
``train``: episodes, the lab, and Method C's training."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from swarmrt.runtime.cli.roles import seconds
from swarmrt.runtime.config import METHODS
from swarmrt.sim.maps import MAX_PICTURE_PIXELS

if TYPE_CHECKING:
    from swarmrt.runtime.config import RunConfig

DEFAULT_OUT = Path("results/latest")
PROGRESS_EVERY = 10.0
"""Seconds between two plain progress lines when stderr is not a terminal."""


def _run_overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    run = {k: getattr(args, k) for k in ("env", "method", "robots", "steps", "seed", "mode")
           if getattr(args, k, None) is not None}
    return {"run": run} if run else {}


def add_run_options(p: argparse.ArgumentParser) -> None:
    """The options every episode command takes (config, env, method, size, out, telemetry)."""
    p.add_argument("--config", type=Path, help="run config (TOML); defaults reproduce Method A")
    p.add_argument("--env", help="A, B, C, cave:SEED, or a map file (.yaml ROS map, .png)")
    p.add_argument("--method", choices=METHODS,
                   help="A, B, C, random, or a reference method of mode fast: levy, frontier")
    p.add_argument("--robots", type=int)
    p.add_argument("--steps", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output directory")
    p.add_argument("--json", action="store_true", help="print result.json to stdout")
    p.add_argument("--rerun", choices=("save", "spawn", "connect", "web", "off"),
                   help="telemetry: save run.rrd (default), spawn a viewer, connect to one "
                        "(URL), serve the web viewer, or off")
    p.add_argument("--url", help="viewer URL for --rerun connect, e.g. "
                                 "rerun+http://127.0.0.1:9876/proxy")
    p.add_argument("--quiet", "-q", action="store_true",
                   help="no progress line (step, steps/s, R, swarms, faults, ETA) on stderr")
    p.add_argument("--progress-every", type=seconds, default=PROGRESS_EVERY,
                   help="when stderr is not a terminal: seconds between two progress lines, "
                        f"0: none (default {PROGRESS_EVERY:.0f})")


def load(path: Path | None, overrides: dict[str, dict[str, Any]]) -> RunConfig:
    """The run config (imported here: it brings the kernels, which ``swarmrt status`` and
    ``swarmrt fault`` do not need)."""
    from swarmrt.runtime.config import load as load_config

    return load_config(path, overrides)


def progress_of(args: argparse.Namespace, cfg: RunConfig):
    """The progress display of an episode command (None with --quiet)."""
    from swarmrt.runtime.progress import Progress

    if args.quiet:
        return None
    return Progress(cfg.run.steps, "run", "step", every=args.progress_every)


def cmd_run(args: argparse.Namespace) -> int:
    """``swarmrt run``: one episode, outputs in --out."""
    from swarmrt.runtime.run import run_episode

    overrides = _run_overrides(args)
    cfg = load(args.config, overrides)
    if cfg.run.mode == "distributed":
        return cmd_up(args)
    result = run_episode(cfg, args.out, rerun=args.rerun, url=args.url,
                         progress=progress_of(args, cfg))
    if args.json:
        print(json.dumps(result, indent=2))
        _warn_on_stderr(result)
    else:
        print(summary(result, args.out))
    return 0


def summary(result: dict[str, Any], out: Path) -> str:
    """The few lines ``swarmrt run`` and ``swarmrt up`` print at the end of a run."""
    def pct(x):
        return f"{x:.1%}"

    s50 = result["steps_to_50"] if result["steps_to_50"] is not None else "not reached"
    s80 = result["steps_to_80"] if result["steps_to_80"] is not None else "not reached"
    return (f"Method {result['method']} on {result['env']} ({result['robots']} robots, "
            f"{result['steps']} steps, seed {result['seed']}, mode {result['mode']}):\n"
            f"  exploration rate {pct(result['final_exploration_rate'])}, 50% at step {s50}, "
            f"80% at step {s80}\n"
            f"  efficiency {result['efficiency']:.2e}/step, collisions {result['collisions']}, "
            f"branches {result['branches']}, merges {result['merges']}\n"
            f"  outputs in {out}/: result.json coverage.csv events.csv final_map.png"
            + (" run.rrd" if _recorded(out / "run.rrd") else "") + degraded_warning(result)
            + telemetry_warning(result))


def _recorded(rrd: Path) -> bool:
    """Whether the run left a recording: run.rrd is a file with something in it."""
    try:
        return rrd.is_file() and rrd.stat().st_size > 0
    except OSError:
        return False


def telemetry_warning(result: dict[str, Any]) -> str:
    """A warning line when the telemetry failed (result.json ``telemetry.errors``): the
    episode's result stands (the exit status stays 0), its recording is short or missing."""
    telemetry = result.get("telemetry") or {}
    errors = telemetry.get("errors", 0) if isinstance(telemetry, dict) else 0
    if not errors:
        return ""
    return (f"\n  WARNING: telemetry failed: {errors} errors, "
            f"{telemetry.get('frames_logged', 0)} frames logged; the recording (run.rrd or "
            f"the viewer) is incomplete or missing (see telemetry in result.json)")


def _warn_on_stderr(result: dict[str, Any]) -> None:
    """With --json, the summary's warnings (telemetry failed, lockstep degraded) on stderr."""
    for line in (degraded_warning(result) + telemetry_warning(result)).splitlines():
        if line.strip():
            print(f"swarmrt: {line.strip()}", file=sys.stderr)


def degraded_warning(result: dict[str, Any]) -> str:
    """A warning line when the run did not stay exact (result.json ``lockstep``)."""
    if result.get("lockstep") != "degraded":
        return ""
    issues = [i for i in result.get("lockstep_issues", []) if not i["expected"]]
    first = issues[0] if issues else {"step": "?", "kind": "?", "what": "?", "roles": []}
    return (f"\n  WARNING: lockstep degraded: {result.get('lockstep_unexpected', len(issues))} "
            f"late or lost, first at step {first['step']} ({first['kind']} {first['what']} of "
            f"{', '.join(first['roles'][:5])}); this is not the exact result of seed "
            f"{result['seed']} (see lockstep_issues in result.json)")


def cmd_up(args: argparse.Namespace) -> int:
    """``swarmrt up`` (and ``swarmrt run --mode distributed``, which has no --secure): run
    the local swarm of processes."""
    from swarmrt.runtime.roles.launcher import RunFailed, run_distributed

    overrides = _run_overrides(args)
    overrides.setdefault("run", {})["mode"] = "distributed"
    cfg = load(args.config, overrides)
    keys = None
    if getattr(args, "secure", False) or getattr(args, "keys", None) is not None:
        from swarmrt.runtime.ops.keys import run_keys

        keys = run_keys(args.keys, args.out, cfg.run.robots, cfg.system.swarm_agents + 1)
    try:
        result = run_distributed(cfg, args.out, rerun=args.rerun, url=args.url, keys=keys,
                                 progress=progress_of(args, cfg))
    except RunFailed as err:
        print(f"swarmrt up: error: {err}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result, indent=2))
        _warn_on_stderr(result)
    else:
        print(summary(result, args.out))
        print(f"  {result['steps_per_second']} steps/s; logs in {args.out}/logs/")
    return 0



def cmd_maps(args: argparse.Namespace) -> int:
    """``swarmrt maps``: write every built-in map as a PNG."""
    from swarmrt.sim.maps import write_builtin_pngs

    for path in write_builtin_pngs(args.out, scale=args.scale):
        print(path)
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    """``swarmrt calibrate``: find the episode length at which Method A reaches the target."""
    from swarmrt.runtime.lab.calibrate import calibrate

    run = {"method": "A"} if args.env is None else {"method": "A", "env": args.env}
    cfg = load(args.config, {"run": run})
    report = calibrate(cfg, args.episodes, args.low, args.high, args.max_steps,
                       config=args.config)
    print(json.dumps(report, indent=2))
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    """``swarmrt experiment``: methods x environments x episodes, in parallel."""
    from swarmrt.runtime.lab.experiment import load_experiment, run_experiment
    from swarmrt.runtime.lab.note import check_doc, write_doc

    if args.doc is not None:
        check_doc(args.doc)  # a note it cannot rewrite fails now, not after the runs
    report = run_experiment(args.config, args.out, workers=args.workers,
                            episodes=args.episodes, steps=args.steps)
    if args.doc is not None:
        command = " ".join(["swarmrt experiment", args.config.as_posix(),
                            *(["--out", args.out.as_posix()] if args.out else []),
                            *(["--episodes", str(args.episodes)] if args.episodes else []),
                            *(["--steps", str(args.steps)] if args.steps else []),
                            "--doc", args.doc.as_posix()])
        exp = load_experiment(args.config, episodes=args.episodes, steps=args.steps,
                              out=args.out)
        write_doc(args.doc, command, exp, report["summary"])
        print(f"rewrote the generated block of {args.doc}")
    return 0


def cmd_study(args: argparse.Namespace) -> int:
    """``swarmrt study``: the communication-constraint study, or how long it would take."""
    from swarmrt.runtime.lab.study import (
        StudyError,
        check_fraction,
        estimate_sweep,
        load_study,
        run_study,
    )

    fraction = check_fraction(args.fraction, args.estimate)  # --fraction needs --estimate
    if args.estimate and args.report is not None:
        raise StudyError("--report writes the report of a study that ran; --estimate runs "
                         "none (drop one of them)")
    if args.estimate:
        study = load_study(args.config, episodes=args.episodes, steps=args.steps, out=args.out,
                           only_methods=args.methods)
        workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
        if workers < 1:  # as `swarmrt study` without --estimate says
            raise StudyError(f"--workers must be at least 1, got {workers}")
        print(f"timing one batch of each cost class of {study.source} ...", file=sys.stderr)
        estimate = estimate_sweep(study, workers, fraction)
        print(json.dumps(estimate, indent=2))
        print(f"the whole study: {estimate['runs']} runs, {estimate['world_steps']:,} "
              f"world-steps, about {estimate['estimated_seconds'] / 60:.1f} min on "
              f"{workers} worker(s) at this machine's current load (timed in "
              f"{estimate['timing_seconds']:.0f} s)", file=sys.stderr)
        return 0
    if args.report is not None:
        from swarmrt.runtime.lab.report import check_report_path

        check_report_path(args.report)  # a report it cannot write fails now, not after the runs
    summary = run_study(args.config, args.out, workers=args.workers, episodes=args.episodes,
                        steps=args.steps, only_methods=args.methods)
    if args.report is not None:
        from swarmrt.runtime.lab.report import write_report

        print(write_report(Path(summary["out"]), args.report))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """``swarmrt report``: a study's report and its figures from its results."""
    from swarmrt.runtime.lab.report import write_report

    path = write_report(args.results, args.out)
    print(path)
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    """``swarmrt train``: train Method C's policies (needs the ``learn`` extra: torch)."""
    try:
        from swarmrt.runtime.learn.method_c import run_training
    except ModuleNotFoundError as err:
        if err.name not in ("torch", "gymnasium"):
            raise
        print(f"swarmrt train: error: {err.name} is not installed; training needs the learn "
              f"extra: pip install 'swarmrt[learn]'", file=sys.stderr)
        return 2
    summary = run_training(args.config, args.out, resume=args.resume)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        rate = summary["final_rate_mean"]
        print(f"trained {summary['episodes']} episodes ({summary['env_steps']} env steps) in "
              f"{summary['seconds']} s, {summary['seconds_per_1k_env_steps']} s per 1k env "
              f"steps; last R(T) mean "
              f"{'n/a' if rate is None else f'{rate:.1%}'}\n"
              f"  outputs in {summary['out']}/: curve.csv curve.png checkpoint.pt policy.npz"
              + (" validation.csv best_policy.npz" if "best_policy" in summary else ""))
        best = summary.get("best_validation")
        if best is not None:
            print(f"  best validated policy: episode {best['episode']}, R(T) mean "
                  f"{best['rate_mean']:.1%} on the validation worlds")
    return 0


def add_commands(sub) -> None:
    """Register the episode and lab subcommands."""
    p = sub.add_parser("run", help="run one episode (fast, inproc or distributed)")
    add_run_options(p)
    p.add_argument("--mode", choices=("fast", "inproc", "distributed"))
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("maps", help="write every built-in map as a PNG")
    p.add_argument("--out", type=Path, default=Path("results/maps"))
    p.add_argument("--scale", type=int, default=4,
                   help="pixels per cell (default 4); a picture has at most "
                        f"{MAX_PICTURE_PIXELS:,} pixels (Pillow's decompression-bomb limit)")
    p.set_defaults(func=cmd_maps)

    p = sub.add_parser("calibrate", help="episode length at which Method A reaches 50-60%%")
    p.add_argument("--config", type=Path)
    p.add_argument("--env", help="A, B, C, cave:SEED, or a map file (default: the "
                                 "config's [run] env, else A)")
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--low", type=float, default=0.50)
    p.add_argument("--high", type=float, default=0.60)
    p.add_argument("--max-steps", type=int, default=8000)
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("experiment", help="methods x environments x episodes, resumable")
    p.add_argument("config", type=Path, help="experiment config, e.g. experiments/paper.toml")
    p.add_argument("--out", type=Path, help="output dir (default: the config's [experiment] out)")
    p.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    p.add_argument("--episodes", type=int, help="override episodes per method x environment")
    p.add_argument("--steps", type=int, help="override the episode length")
    p.add_argument("--doc", type=Path,
                   help="then rewrite the generated block of this note (e.g. "
                        "docs/experiments.md) from the summary, its figures copied beside it")
    p.set_defaults(func=cmd_experiment)


    p = sub.add_parser("study", help="the communication-constraint study: methods under "
                                     "radio loss, delay, bursts, partitions; resumable")
    p.add_argument("config", type=Path, help="study config, e.g. experiments/comm.toml")
    p.add_argument("--out", type=Path, help="output dir (default: the config's [study] out)")
    p.add_argument("--methods", type=lambda text: [m for m in text.split(",") if m],
                   help="run only these of the study's methods now, e.g. A,B (a later run "
                        "without it resumes and runs the rest)")
    p.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    p.add_argument("--episodes", type=int, help="override episodes per cell")
    p.add_argument("--steps", type=int, help="override the episode length")
    p.add_argument("--estimate", action="store_true",
                   help="run one batch of each cost class and print how long the whole "
                        "study would take (writes no results)")
    p.add_argument("--report", type=Path, metavar="PATH",
                   help="then write the report to PATH (e.g. docs/study.md), as `swarmrt "
                        "report` does")
    p.add_argument("--fraction", type=float, default=None,
                   help="with --estimate: the share of an episode's steps timed for the "
                        "impaired classes (default 0.1; 1: time every class to the end)")
    p.set_defaults(func=cmd_study)

    p = sub.add_parser("report", help="write a study's report and its figures from its results")
    p.add_argument("results", type=Path, help="a study's output dir, e.g. results/comm")
    p.add_argument("--out", type=Path,
                   help="the report, e.g. docs/study.md (default: RESULTS/report.md); its "
                        "figures go to a folder of the same stem beside it")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("train", help="train Method C's policies (hierarchical A2C)")
    p.add_argument("--config", type=Path, required=True,
                   help="training config, e.g. experiments/method_c.toml")
    p.add_argument("--out", type=Path, help="output dir (default: the config's [train] out)")
    p.add_argument("--resume", action="store_true",
                   help="continue from the checkpoint in the output dir")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("up", help="run a local swarm of processes over Zenoh")
    add_run_options(p)
    p.add_argument("--secure", action="store_true",
                   help="TLS with a certificate per role and the router's access control "
                        "(fresh certificates in OUT/keys unless --keys)")
    p.add_argument("--keys", type=Path,
                   help="secure, with the certificates of this directory (`swarmrt keys`)")
    p.set_defaults(func=cmd_up)
