"""Impairment: a pure, deterministic function of (seed, key, receiver, stamp) and the rules."""

from __future__ import annotations

import multiprocessing
import random

import numpy as np
import pytest

from swarmrt.runtime.bus import codec
from swarmrt.runtime.bus.impairment import (
    ConfigError,
    ImpairmentModel,
    LinkStats,
    parse_rule,
    parse_rules,
)
from swarmrt.runtime.bus.keys import Keys

K = Keys("imp")
ROBOTS = [f"robot/{i}" for i in range(6)]
AGENTS = [f"swarm-agent/{s}" for s in range(3)]
RECEIVERS = [*ROBOTS, *AGENTS, "system"]
RADIO = [*(K.report(i) for i in range(6)), *(K.swarm_cmd(s) for s in range(3)),
         *(K.swarm_stats(s) for s in range(3)), K.plan()]

MIXED = [
    {"loss": 0.2, "keys": ["radio/robot/*/report"]},
    {"delay": 1, "jitter": 2, "from_step": 5, "to_step": 40},
    {"burst": {"p_good_to_bad": 0.1, "p_bad_to_good": 0.3}, "to": ["system"]},
    {"partition": True, "between": [["robot/0", "robot/1"], "swarm-agent/*"],
     "from_step": 20, "to_step": 30},
]


def table(model: ImpairmentModel, stamps: range = range(60),
          keys: list[str] = RADIO) -> dict[tuple[str, str, int], int | None]:
    return {(k, r, s): model.visible_from(k, r, s) for k in keys for r in RECEIVERS
            for s in stamps}


def _child_table(seed: int, out: multiprocessing.Queue) -> None:
    out.put(table(ImpairmentModel.from_config(seed, MIXED)))


# ----------------------------------------------------------------------------------- determinism


def test_same_inputs_same_outputs_in_any_query_order() -> None:
    forward = table(ImpairmentModel.from_config(11, MIXED))
    model, queries = ImpairmentModel.from_config(11, MIXED), list(forward)
    random.Random(3).shuffle(queries)
    assert {q: model.visible_from(*q) for q in queries} == forward
    assert None in forward.values()
    assert any(v is not None and v > s + 1 for (_, _, s), v in forward.items())
    assert table(ImpairmentModel.from_config(12, MIXED)) != forward


def test_the_function_is_the_same_in_another_process() -> None:
    ctx = multiprocessing.get_context("spawn")
    out = ctx.Queue()
    child = ctx.Process(target=_child_table, args=(11, out))
    child.start()
    theirs = out.get(timeout=30)
    child.join(10)
    assert theirs == table(ImpairmentModel.from_config(11, MIXED))


def test_the_run_id_does_not_change_the_draws() -> None:
    model, other = ImpairmentModel.from_config(5, MIXED), Keys("another-run")
    for i in range(6):
        for s in range(50):
            assert model.visible_from(K.report(i), "system", s) == model.visible_from(
                other.report(i), "system", s)


def test_no_rules_means_one_step_for_radio_and_none_for_the_rest() -> None:
    model = ImpairmentModel(1)
    assert set(table(model, range(3)).values()) == {1, 2, 3}
    assert model.visible_from(K.obs(1), "robot/1", 7) == 7


def test_only_radio_keys_are_impaired() -> None:
    model = ImpairmentModel.from_config(1, [{"partition": True, "keys": ["**"]}])
    assert all(v is None for v in table(model, range(5)).values())
    for key in (K.obs(1), K.cmd(1), K.clock(), K.done("robot/1"), K.telemetry("x"),
                K.admin("fault")):
        assert model.visible_from(key, "robot/1", 9) == 9


# ----------------------------------------------------------------------------------- statistics


def _drops(model: ImpairmentModel, receiver: str, n: int, key: str = K.report(0)) -> np.ndarray:
    return np.array([model.visible_from(key, receiver, s) is None for s in range(n)])


def test_iid_loss_rate_is_within_statistical_bounds() -> None:
    p, n = 0.3, 4000
    model = ImpairmentModel.from_config(2, [{"loss": p}])
    rate = np.mean([_drops(model, r, n).mean() for r in ("system", "swarm-agent/0")])
    assert abs(rate - p) < 5 * np.sqrt(p * (1 - p) / (2 * n))


def test_jitter_spreads_uniformly_over_its_range() -> None:
    model = ImpairmentModel.from_config(3, [{"delay": 2, "jitter": 3}])
    extra = np.array([model.visible_from(K.plan(), "robot/2", s) - s - 1 for s in range(4000)])
    assert extra.min() == 2 and extra.max() == 5
    counts = np.bincount(extra - 2)
    assert np.all(np.abs(counts / len(extra) - 0.25) < 0.03), counts


def _burst_lengths(drops: np.ndarray) -> list[int]:
    lengths, run = [], 0
    for dropped in drops:
        if dropped:
            run += 1
        elif run:
            lengths.append(run)
            run = 0
    return lengths


def test_gilbert_elliott_produces_bursts_of_mean_length_one_over_p_bad_to_good() -> None:
    p_gb, p_bg, n = 0.05, 0.2, 8000
    model = ImpairmentModel.from_config(4, [{"burst": {"p_good_to_bad": p_gb,
                                                       "p_bad_to_good": p_bg}}])
    drops = _drops(model, "system", n)
    lengths = _burst_lengths(drops)
    assert abs(np.mean(lengths) - 1 / p_bg) < 0.2 / p_bg, np.mean(lengths)
    assert abs(drops.mean() - p_gb / (p_gb + p_bg)) < 0.06
    iid = _drops(ImpairmentModel.from_config(4, [{"loss": float(drops.mean())}]), "system", n)
    assert np.mean(_burst_lengths(iid)) < np.mean(lengths) / 2


def test_loss_inside_the_good_and_bad_states() -> None:
    ge = {"p_good_to_bad": 0.0, "p_bad_to_good": 1.0, "loss_in_good": 0.5, "loss_in_bad": 1.0}
    drops = _drops(ImpairmentModel.from_config(6, [{"burst": ge}]), "system", 4000)
    assert abs(drops.mean() - 0.5) < 0.04  # never leaves Good


# ----------------------------------------------------------------------------- partitions, time


def _endpoint_of(key: str) -> str:
    family, ident = K.parse(key)
    return {"report": f"robot/{ident}", "plan": "system"}.get(family, f"swarm-agent/{ident}")


def test_partition_drops_exactly_the_cross_group_pairs() -> None:
    group_a = {"robot/0", "robot/1", "robot/2", "swarm-agent/0"}
    group_b = {"robot/3", "swarm-agent/1", "system"}
    model = ImpairmentModel.from_config(1, [{"partition": True, "between": [
        ["robot/0", "robot/1", "robot/2", "swarm-agent/0"],
        ["robot/3", "swarm-agent/1", "system"]]}])
    for (key, receiver, stamp), visible in table(model, range(2)).items():
        sender = _endpoint_of(key)
        cross = {sender, receiver} & group_a and {sender, receiver} & group_b and (
            (sender in group_a) != (receiver in group_a))
        assert (visible is None) == bool(cross), (key, receiver)
        if visible is not None:
            assert visible == stamp + 1


def test_from_and_to_select_one_direction() -> None:
    model = ImpairmentModel.from_config(1, [{"partition": True, "from": "robot/*",
                                             "to": ["system"]}])
    assert model.visible_from(K.report(2), "system", 0) is None
    assert model.visible_from(K.report(2), "swarm-agent/0", 0) == 1
    assert model.visible_from(K.plan(), "robot/2", 0) == 1


def test_windows_are_respected() -> None:
    model = ImpairmentModel.from_config(1, [{"partition": True, "from_step": 10, "to_step": 20},
                                            {"delay": 3, "from_step": 30}])
    for s in range(60):
        visible = model.visible_from(K.swarm_cmd(1), "robot/4", s)
        assert visible == (None if 10 <= s < 20 else s + 1 + (3 if s >= 30 else 0)), s


def test_live_fault_changes_only_stamps_from_its_step_and_heal_restores() -> None:
    model = ImpairmentModel.from_config(9, MIXED[:3])
    before = table(model)
    fault = codec.decode(codec.encode("fault", step=25, id="r1", action="loss",
                                      args={"loss": 0.5, "between": ["robot/*", "system"]}))
    rules = model.apply_fault(fault)
    assert rules[-1]["loss"] == 0.5 and rules[-1]["from_step"] == 25
    after = table(model)
    changed = {q for q in before if before[q] != after[q]}
    assert changed and all(s >= 25 for _, _, s in changed)
    model.apply_fault({"step": 40, "action": "heal", "args": {"kind": "loss"}})
    healed = table(model)
    assert all(healed[q] == after[q] for q in before if q[2] < 40)
    # the loss rules end at 40; the delay rule had ended, the burst rule still runs
    assert [r.kind for r in model.rules] == ["loss", "delay", "burst", "loss"]
    assert model.rules[0].to_step == 40 and model.rules[2].to_step is None
    reference = ImpairmentModel(9, model.rules)
    assert table(reference) == healed


def test_heal_everything_and_show() -> None:
    model = ImpairmentModel.from_config(9, MIXED)
    shown = model.apply_fault({"step": 3, "action": "show"})
    assert shown == model.describe() and len(shown) == 4
    model.apply_fault({"step": 3, "action": "heal"})
    assert all(model.visible_from(k, "system", s) == s + 1 for k in RADIO for s in range(3, 50))


def test_live_partition_and_jitter_faults() -> None:
    model = ImpairmentModel(1)
    model.apply_fault({"step": 10, "action": "partition", "args": {"between": ["robot/1",
                                                                              "swarm-agent/0"]}})
    model.apply_fault({"step": 10, "action": "jitter", "args": {"jitter": 2}})
    assert model.visible_from(K.report(1), "swarm-agent/0", 9) == 10
    assert model.visible_from(K.report(1), "swarm-agent/0", 10) is None
    assert 11 <= model.visible_from(K.report(1), "system", 10) <= 13


# ---------------------------------------------------------------------------------- validation


@pytest.mark.parametrize("cfg, where", [
    ({"loss": 1.5}, "impairment.loss"),
    ({"loss": True}, "impairment.loss"),
    ({"los": 0.1}, "impairment.los"),
    ({"from_step": 0}, "no effect"),
    ({"loss": 0.1, "partition": True}, "impairment.partition"),
    ({"delay": -1}, "impairment.delay"),
    ({"jitter": 1.5}, "impairment.jitter"),
    ({"loss": 0.1, "from_step": 5, "to_step": 5}, "impairment.to_step"),
    ({"loss": 0.1, "from_step": "5"}, "impairment.from_step"),
    ({"loss": 0.1, "keys": ["body/**"]}, r"impairment.keys\[0\]"),
    ({"loss": 0.1, "keys": ["radio/ro*"]}, r"impairment.keys\[0\]"),
    ({"loss": 0.1, "between": ["swarm/2", "system"]}, r"impairment.between\[0\]\[0\]"),
    ({"loss": 0.1, "between": ["system"]}, "impairment.between"),
    ({"loss": 0.1, "between": ["system", "robot/1"], "to": "system"}, "impairment.to"),
    ({"loss": 0.1, "to": ["robot/x"]}, r"impairment.to\[0\]"),
    # ids spelt as no endpoint is named, and keys no radio key has: such a rule would never act
    ({"loss": 0.1, "to": ["robot/01"]}, r"impairment.to\[0\]: unknown endpoint"),
    ({"loss": 0.1, "to": ["robot/\u00b2"]}, r"impairment.to\[0\]: unknown endpoint"),
    ({"loss": 0.1, "from": ["swarm-agent/1/2"]}, r"impairment.from\[0\]: unknown endpoint"),
    ({"loss": 0.1, "keys": ["radio/robot/1/reprot"]}, r"impairment.keys\[0\].*matches no"),
    ({"loss": 0.1, "keys": ["radio/foo"]}, r"impairment.keys\[0\].*matches no"),
    # a delay beyond the step range wrapped round in the compiled table: visible at once
    ({"delay": 2**63}, r"impairment.delay: expected an integer in \[0, 2147483647\]"),
    ({"jitter": 10**30}, "impairment.jitter"),
    ({"loss": 0.1, "to_step": 2**63 - 1}, "impairment.to_step"),
    ({"loss": 0.1, "from": []}, "impairment.from"),
    ({"partition": False}, "impairment.partition"),
    ({"burst": {"p_good_to_bad": 0.1}}, "impairment.burst.p_bad_to_good"),
    ({"burst": {"p_good_to_bad": 0.1, "p_bad_to_good": 0.2, "x": 1}}, "impairment.burst.x"),
    ({"burst": {"p_good_to_bad": 0.1, "p_bad_to_good": 2}}, "impairment.burst.p_bad_to_good"),
    ({"geometry": 1}, "impairment.geometry"),
    ({"geometry": {"walls": 2}}, "impairment.geometry.walls"),
    ({"geometry": {"path_loss_exponent": 0.2}}, "impairment.geometry.path_loss_exponent"),
    ({"geometry": {"max_range": True}}, "impairment.geometry.max_range"),
    ({"geometry": {"base": [1.0]}}, "impairment.geometry.base"),
    ({"geometry": {"base": "entrance"}}, "impairment.geometry.base"),
    ({"geometry": {"swarm_agents": "cloud"}}, "impairment.geometry.swarm_agents"),
    ({"geometry": {"retries": 4}}, "impairment.geometry.retries"),
    ({"geometry": {"retry_delay": -1}}, "impairment.geometry.retry_delay"),
])
def test_config_errors_name_the_key(cfg: dict, where: str) -> None:
    with pytest.raises(ConfigError, match=where):
        parse_rule(cfg)


@pytest.mark.parametrize("keys", ["radio/robot/7/report", "**/plan", "radio/*/*/cmd", "**",
                                  "radio/swarm/3/**"])
def test_key_patterns_that_match_a_radio_key_are_accepted(keys: str) -> None:
    assert parse_rule({"loss": 0.1, "keys": keys}).keys == (keys,)


def test_the_horizon_is_cut_to_the_episode_and_a_step_beyond_it_is_refused() -> None:
    """A delay of 2**31 - 1 steps used to size the fast radio's rings (16 GiB a world)."""
    from swarmrt.runtime.bus.inbox import check_within_horizon, horizon

    huge = ImpairmentModel.from_config(1, [{"delay": 2**31 - 1}])
    assert horizon(huge, 100) == 101 and horizon(ImpairmentModel.from_config(1, MIXED), 100) < 100
    check_within_horizon(99, huge, 100)
    with pytest.raises(ValueError, match="beyond the episode's 100 steps"):
        check_within_horizon(100, huge, 100)
    check_within_horizon(100, ImpairmentModel.from_config(1, [{"delay": 3}]), 100)


def test_the_largest_delay_a_rule_may_have_keeps_the_copy_invisible() -> None:
    model = ImpairmentModel.from_config(1, [{"delay": 2**31 - 1}, {"delay": 2**31 - 1}])
    assert model.visible_from(K.plan(), "robot/1", 5) == 5 + 1 + 2 * (2**31 - 1)


def test_rule_lists_are_indexed_in_errors_and_round_trip_through_describe() -> None:
    with pytest.raises(ConfigError, match=r"impairment\[1\]\.loss"):
        parse_rules([{"loss": 0.1}, {"loss": -0.1}])
    model = ImpairmentModel.from_config(2, [*MIXED, {"geometry": {"base": [1, 2],
                                                                   "retries": 2}}])
    assert parse_rules(model.describe()) == list(model.rules)


def test_a_run_has_one_radio() -> None:
    with pytest.raises(ConfigError, match=r"impairment\[2\]\.geometry: a run has one radio"):
        parse_rules([{"geometry": {}}, {"loss": 0.1}, {"geometry": {"max_range": 3}}])


@pytest.mark.parametrize("command, where", [
    ({"action": "loss"}, "fault.step"),
    ({"step": 1, "action": "explode"}, "fault.action"),
    ({"step": 1, "action": "loss", "args": {}}, "fault.args.loss"),
    ({"step": 5, "action": "loss", "args": {"loss": 0.1, "from_step": 2}}, "fault.args.from_step"),
    ({"step": 5, "action": "delay", "args": {"delay": 1, "loss": 0.1}}, "fault.args"),
    ({"step": 5, "action": "heal", "args": {"kind": "noise"}}, "fault.args.kind"),
    ({"step": 5, "action": "loss", "args": [1]}, "fault.args"),
    ({"step": 5, "action": "geometry", "args": {"geometry": {}}}, "fault.action"),
])
def test_fault_errors_name_the_key(command: dict, where: str) -> None:
    with pytest.raises(ConfigError, match=where):
        ImpairmentModel(1).apply_fault(command)


def test_unknown_receivers_are_rejected() -> None:
    for bad in ("swarm/2", "robot/x", "system/1", "sim"):
        with pytest.raises(ValueError, match="unknown receiver"):
            ImpairmentModel(1).visible_from(K.plan(), bad, 0)
    with pytest.raises(ValueError, match="stamp"):
        ImpairmentModel(1).visible_from(K.plan(), "system", -1)


# ----------------------------------------------------------------------- the batched decision


def _scan_against_views(rules: list[dict], seeds: list[int], steps: int, rng: random.Random
                        ) -> int:
    """Drive the fast path's view scan and inbox.View side by side over random publications
    and random gaps in who looks; returns how many copies the views took."""
    from swarmrt.runtime.bus.inbox import Published, View
    from swarmrt.runtime.config import from_dict
    from swarmrt.runtime.episode.radio import FastRadio
    from swarmrt.sim.maps import builtin_map

    cfg = from_dict({"run": {"robots": 3}, "impairment": rules})
    radio = FastRadio(cfg, builtin_map("A"), seeds, [])
    links = [(rel, receiver) for (rel, receiver) in radio.link_index
             if "swarm/" not in rel or rel.split("/")[2] in ("0", "1")]
    models = [ImpairmentModel.from_config(s, rules) for s in seeds]
    published = [Published() for _ in seeds]
    views = {(w, link): View(link[1], models[w], cfg.run.steps)
             for w in range(len(seeds)) for link in links}
    took = 0
    for t in range(steps):
        if t > 0:
            for w in range(len(seeds)):
                for key in {rel for rel, _ in links}:
                    if rng.random() < 0.9:
                        radio.pub[w, radio.key_index[key], (t - 1) % radio.ring] = t - 1
                        published[w].add(f"swarmrt/imp/{key}", t - 1)
        asked = [(w, link) for (w, link) in views if rng.random() < 0.7]
        ws = np.array([w for w, _ in asked], np.int64)
        ls = np.array([radio.link_index[link] for _, link in asked], np.int64)
        new, _ = radio._scan(t, ws, ls)
        for q, (w, (rel, receiver)) in enumerate(asked):
            key = f"swarmrt/imp/{rel}"
            msg = views[(w, (rel, receiver))].refresh(
                key, t, published[w], lambda _k, s: {"step": s})
            held = -1 if msg is None else msg["step"]
            assert int(radio.views.cur[w, ls[q]]) == held, (t, w, rel, receiver)
            took += int(new[q] >= 0)
    return took


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_fast_paths_scan_takes_the_copies_inbox_views_take(seed: int) -> None:
    rules = [*MIXED, {"delay": 2, "keys": ["radio/system/plan"], "to_step": 35},
             {"burst": {"p_good_to_bad": 0.2, "p_bad_to_good": 0.4, "loss_in_good": 0.1},
              "from_step": 12, "from": ["swarm-agent/*"]}]
    assert _scan_against_views(rules, [seed, seed + 100], 60, random.Random(seed)) > 100


# ------------------------------------------------------------------------------------ counting


def test_link_stats_count_merge_and_export() -> None:
    stats, other = LinkStats(), LinkStats()
    stats.add_key(K.report(1), "sent", 3)
    stats.add_key(K.report(1), "dropped")
    stats.add("body", "delivered", 2)
    other.add("radio", "lost", 4)
    stats.merge(other)
    stats.merge({"radio": {"sent": 1}})
    data = stats.as_dict()
    assert data["radio"] == {"sent": 4, "delivered": 0, "dropped": 1, "lost": 4}
    assert data["body"]["delivered"] == 2 and set(data) == {"body", "radio", "control",
                                                            "telemetry", "admin"}
    assert stats.get("radio", "sent") == 4
    with pytest.raises(ValueError, match="link"):
        stats.add("wifi", "sent")


def test_a_rule_naming_a_robot_the_run_does_not_have_is_refused() -> None:
    """``swarmrt fault partition --between robot/99 system`` on a run of 4 robots was
    accepted, and selected nothing."""
    from swarmrt.runtime.config import ConfigError as RunConfigError
    from swarmrt.runtime.config import from_dict

    fault = {"step": 5, "action": "partition", "args": {"between": ["robot/99", "system"]}}
    with pytest.raises(ConfigError, match=r"robot/99 is no robot of this run \(.* robot/3\)"):
        ImpairmentModel(1).apply_fault(fault, robots=4)
    assert ImpairmentModel(1).apply_fault(fault)  # no run to check against: accepted
    ImpairmentModel(1).apply_fault({**fault, "args": {"between": ["robot/3", "system"]}}, robots=4)
    with pytest.raises(RunConfigError, match=r"impairment\[1\]: robot/4 is no robot"):
        from_dict({"run": {"robots": 4}, "impairment": [{"loss": 0.1, "to": "robot/*"},
                                                         {"loss": 0.1, "from": "robot/4"}]})


@pytest.mark.parametrize("keys, ok", [
    (["radio/robot/999/report"], False),
    (["radio/robot/4/report"], False),
    (["radio/robot/3/report"], True),
    (["radio/robot/*/report", "radio/robot/7/**"], False),
    (["radio/**"], True),
    (["radio/swarm/999/cmd"], True),  # swarm ids are made during the run: any may come
    (["radio/*/999/*"], True),  # swarm 999's command and stats
])
def test_a_key_pattern_must_select_a_radio_key_of_the_runs_robots(keys, ok) -> None:
    """``swarmrt fault loss --keys radio/robot/999/report`` on a run of 4 robots was accepted:
    a rule that selects nothing, a live-fault slot used, an event recorded."""
    fault = {"step": 5, "action": "loss", "args": {"loss": 0.5, "keys": keys}}
    if ok:
        assert ImpairmentModel(1).apply_fault(fault, robots=4)
    else:
        with pytest.raises(ConfigError, match=r"key pattern 'radio/robot/\d+/.*' selects no "
                                              r"radio key of this run \(its robots are "
                                              r"robot/0 \.\. robot/3\)"):
            ImpairmentModel(1).apply_fault(fault, robots=4)
    assert ImpairmentModel(1).apply_fault(fault)  # no run to check against: accepted


def test_a_config_rule_on_a_robot_key_the_run_lacks_is_refused() -> None:
    from swarmrt.runtime.config import ConfigError as RunConfigError
    from swarmrt.runtime.config import from_dict

    with pytest.raises(RunConfigError, match=r"impairment\[0\]: key pattern "
                                             r"'radio/robot/4/report' selects no radio key"):
        from_dict({"run": {"robots": 4},
                   "impairment": [{"loss": 0.1, "keys": ["radio/robot/4/report"]}]})
