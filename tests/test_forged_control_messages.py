"""Forged or malformed control messages and tokens: each is refused at the receiving boundary,
counted per kind and logged once, never raised (docs/design.md §3, docs/protocol.md
"Validation at the receiving boundary").

What each test pins down: a ``role_stats`` whose counters have another shape is refused before
result.json sums it; a plan of more swarms than ``[system] swarm_agents`` is refused before
the sim's clock has to carry a link row for each; the lockstep verdict's expected issues
follow the faults in force per target; a robot neither may put nor is heard on
``ctl/done/<role>``; ``role_stats`` and ``ready`` obey the mailbox's stamp rule; token and
role names are parsed by ``runtime/bus/keys.py`` (``"²".isdigit()`` is true, ``int("²")``
raises); the impairment model's rules are never changed under a reader; plan members the run
does not have never reach a swarm agent's kernels.
"""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import pytest
from test_distributed import small_config

from swarmrt.agents.roles import initial_plan
from swarmrt.runtime.bus import codec
from swarmrt.runtime.bus.impairment import ImpairmentModel
from swarmrt.runtime.bus.keys import ROUTES, BadKey, Keys, parse_role
from swarmrt.runtime.bus.node import Node
from swarmrt.runtime.bus.security import identity, may_publish
from swarmrt.runtime.bus.transport import start_router
from swarmrt.runtime.config import from_dict
from swarmrt.runtime.roles.checks import content_check, pool_agent_token
from swarmrt.runtime.roles.operator_desk import OperatorDesk, faults_in_force
from swarmrt.runtime.roles.sim import Simulator
from swarmrt.runtime.roles.swarm_agent import ReportSubscription

RUN = "t1"
K = Keys(RUN)


@pytest.fixture(scope="module")
def router():
    with start_router() as r:
        yield r


def make_sim(router, tmp_path, **sections) -> Simulator:
    cfg = from_dict(small_config(robots=3, **sections))
    return Simulator(Node("sim", RUN, cfg, body=router.endpoint), tmp_path, pool=3)


@pytest.fixture
def sim(router, tmp_path):
    """A sim (not stepping) of 3 robots and a pool of 3 on a router in this process."""
    simulator = make_sim(router, tmp_path)
    try:
        yield simulator
    finally:
        simulator.node.close(send_stats=False)


def stats(step: int = 0, role: str = "robot/1", **fields) -> bytes:
    body = {"links": {}, "rejected": {}, "late": [], **fields}
    return codec.encode("role_stats", step=step, role=role, **body)


def rejected(node: Node, role: str = "sim") -> dict[str, int]:
    return node.rejections.as_dict().get(role, {})


# -- 1. role_stats counters of another shape ---------------------------------------------------


@pytest.mark.parametrize("links", [{"body": {"sent": "x"}}, {"wifi": {"sent": 1}}, {"body": 5},
                                   {"body": {"sent": -1}}, {"body": {"sent": True}},
                                   {"body": {"heard": 1}}])
def test_role_stats_with_misshapen_links_are_refused_and_the_result_is_written(sim, links):
    sim._on_stats(K.role_stats("robot/1"), stats(links=links))
    assert "robot/1" not in sim.role_stats
    assert rejected(sim.node) == {"schema": 1}
    sim.started, sim.started_at = time.perf_counter(), time.time()
    sim._write(partial=True)  # used to raise in LinkStats.merge


@pytest.mark.parametrize("counts", [{"robot/1": 3}, {"robot/1": {"bogus": 1}},
                                    {"robot/1": {"schema": "many"}}])
def test_role_stats_with_misshapen_rejection_counts_are_refused(sim, counts):
    sim._on_stats(K.role_stats("robot/1"), stats(rejected=counts))
    assert "robot/1" not in sim.role_stats and rejected(sim.node) == {"schema": 1}


def test_genuine_role_stats_are_kept_and_summed(sim):
    sim._on_stats(K.role_stats("robot/1"), stats(
        links={"radio": {"sent": 4, "delivered": 2}}, rejected={"robot/1": {"stale": 1}}))
    assert "robot/1" in sim.role_stats and rejected(sim.node) == {}
    sim.started, sim.started_at = time.perf_counter(), time.time()
    result = sim._write(partial=True)
    assert result["links"]["radio"]["sent"] >= 4 and result["rejected"]["robot/1"] == {
        "stale": 1}


# -- 2. a plan of more swarms than the pool serves ---------------------------------------------


def big_plan(swarms: int) -> bytes:
    return codec.encode("plan", step=0, events=[], thresholds=None, swarms=[
        {"swarm": s, "leader": s, "members": [s], "agent": 0} for s in range(swarms)])


def test_a_plan_of_more_swarms_than_swarm_agents_is_refused():
    cfg = from_dict(small_config(robots=4))  # [system] swarm_agents = 2
    check = content_check("plan", cfg)
    assert check(K.plan(), codec.decode(big_plan(2))) is None
    problem = check(K.plan(), codec.decode(big_plan(3)))
    assert problem is not None and problem.startswith("range:")
    # with no pool to speak of, the first plan's one swarm still passes
    lone = from_dict(small_config(robots=4, system={"swarm_agents": 0}))
    assert content_check("plan", lone)(K.plan(), codec.decode(big_plan(1))) is None


def test_the_sim_keeps_its_plan_and_publishes_its_clock_after_an_oversized_plan(router,
                                                                               tmp_path):
    sim = make_sim(router, tmp_path, impairment=[{"geometry": {}}])
    try:
        node = sim.node
        node.mail.handler("plan", content_check("plan", node.cfg))(K.plan(), big_plan(900))
        assert rejected(node) == {"range": 1}
        reported, swarms, planned = sim._collect(0, [])
        assert not planned and len(sim.plan["swarms"]) == 1
        sim._publish_step(1, [0, 1, 2], reported, swarms, planned)  # used to raise
    finally:
        sim.node.close(send_stats=False)


# -- 3. expected issues: the faults in force, per target ---------------------------------------


def net(at: int, action: str, container: str, **args) -> tuple:
    return at, action, {"container": container, **args}


def expected(net_faults, step: int) -> bool:
    return OperatorDesk.expected(SimpleNamespace(net_faults=net_faults), step)


def test_a_restart_ends_the_kill_of_its_container():
    notes = [net(10, "kill", "robot-1"), net(20, "restart", "robot-1")]
    assert not expected(notes, 9) and expected(notes, 10) and expected(notes, 19)
    assert not expected(notes, 20) and not expected(notes, 5000)


def test_healing_one_container_ends_nothing_on_another():
    notes = [net(10, "pause", "a"), net(11, "cut-radio", "b", network="radio"),
             net(12, "heal-radio", "b", network="radio")]
    assert expected(notes, 13)  # a is still paused
    assert faults_in_force(notes, 13) == {("a", "paused", None)}
    notes.append(net(14, "unpause", "a"))
    assert not expected(notes, 14) and not expected(notes, 100)


def test_a_cut_is_healed_on_its_own_network_and_shaping_by_net_heal():
    notes = [net(5, "cut-radio", "c", network="body"), net(6, "heal-radio", "c", network="radio"),
             net(7, "net-loss", "d", network="radio", loss=0.5)]
    assert faults_in_force(notes, 7) == {("c", "cut", "body"), ("d", "shaped", "radio")}
    notes += [net(8, "heal-radio", "c", network="body"), net(9, "net-heal", "d", network="radio")]
    assert faults_in_force(notes, 9) == set()


def test_a_failed_action_was_never_in_force():
    notes = [net(10, "cut-radio", "c", network="radio"),
             net(10, "cut-radio-failed", "c", network="radio", error="no such network")]
    assert not expected(notes, 10) and not expected(notes, 5000)
    # a heal that failed leaves the fault in force
    notes = [net(10, "pause", "c"), net(20, "unpause", "c"), net(20, "unpause-failed", "c")]
    assert expected(notes, 30)


def test_the_verdict_follows_the_notes_the_sim_records(sim):
    def note(action: str, container: str, request: str) -> None:
        payload = codec.encode("fault", step=0, id=request, action=action,
                               args={"container": container, "service": "robot"})
        sim.desk.on_admin(K.admin("net"), payload, net=True)

    steps = iter(range(100))

    def step() -> int:
        t = next(steps)
        sim._publish_step(t, [], [], [], False)
        return t

    step()
    note("kill", "robot-1", "n1")
    killed = step()
    sim._issue(killed, "failed", "robot", ["robot/1"])
    note("restart", "robot-1", "n2")
    step()
    later = step()
    sim._issue(later, "late", "cmd", ["robot/2"])
    assert [(t, a, args["container"]) for t, a, args in sim.desk.net_faults] == [
        (1, "kill", "robot-1"), (2, "restart", "robot-1")]
    result = sim.lockstep()
    assert result["lockstep"] == "degraded" and result["lockstep_unexpected"] == 1
    assert [(i["step"], i["expected"]) for i in result["lockstep_issues"]] == [
        (killed, True), (later, False)]
    assert sim.verdict() == (False, 1, later)


# -- 4. robots send no done --------------------------------------------------------------------


def test_a_robot_may_not_put_done_and_an_agent_may():
    assert "robot" not in ROUTES["done"].publishers
    assert not may_publish(identity("robot/1"), RUN, K.done("robot/1"))
    assert may_publish(identity("swarm-agent/1"), RUN, K.done("swarm-agent/1"))
    assert may_publish(identity("system"), RUN, K.done("system"))


def test_a_done_on_a_robots_key_is_refused_and_adds_no_swarm(sim):
    handler = sim.node.mail.handler("done", sim._done_check)
    handler(K.done("robot/1"), codec.encode("done", step=0, role="robot/1", swarms=[7, 8]))
    handler(K.done("swarm-agent/0"), codec.encode("done", step=0, role="swarm-agent/0",
                                                  swarms=[0]))
    assert rejected(sim.node) == {"sender": 1}
    _, swarms, _ = sim._collect(0, [])
    assert swarms == [0]


# -- 5. stamps of role_stats and ready ---------------------------------------------------------


def test_role_stats_stamped_far_ahead_are_future_before_any_clock(sim):
    sim._on_stats(K.role_stats("robot/2"), stats(step=2**31 - 1, role="robot/2"))
    assert "robot/2" not in sim.role_stats and rejected(sim.node) == {"future": 1}


def test_role_stats_stamped_long_ago_are_stale_and_the_final_ones_are_kept(sim):
    sim.node.mail.step, sim.clock_step = 100, 100
    sim._on_stats(K.role_stats("robot/2"), stats(step=10, role="robot/2"))
    assert "robot/2" not in sim.role_stats and rejected(sim.node) == {"stale": 1}
    sim._on_stats(K.role_stats("robot/2"), stats(step=101, role="robot/2"))  # final clock's
    assert "robot/2" in sim.role_stats


def test_ready_is_judged_by_the_stamp_rule_against_the_probes_step(sim):
    def ready(step: int) -> bytes:
        return codec.encode("ready", step=step, role="robot/0", round=1, links=["body"])

    sim._on_ready(K.ready("robot/0"), ready(2**31 - 1))
    assert rejected(sim.node) == {"future": 1} and sim.answers == {}
    sim.node.mail.step, sim.clock_step = 100, 100
    sim._on_ready(K.ready("robot/0"), ready(0))  # a late answer to the last probe: not stale
    assert rejected(sim.node) == {"future": 1} and sim.answers == {1: {"robot/0": {"body"}}}


# -- 6. token and role names parsed by keys.py -------------------------------------------------


@pytest.mark.parametrize("name", ["robot/²", "robot/x", "robot/007", "robot/-1", "swarm-agent/",
                                  "nobody", "robot/1/2", ""])
def test_a_malformed_role_name_is_a_bad_key(name):
    with pytest.raises(BadKey):
        parse_role(name)


def test_role_names_parse_into_kind_and_id():
    assert parse_role("robot/3") == ("robot", 3)
    assert parse_role("swarm-agent/0") == ("swarm-agent", 0)
    assert parse_role("system-agent") == ("system-agent", None)
    assert parse_role("system") == ("system", None)


@pytest.mark.parametrize("token", ["robot/²", "robot/9", "swarm-agent/²", "swarm-agent/3"])
def test_the_sim_counts_a_bad_token_and_ignores_it(sim, token):
    key = f"swarmrt/{RUN}/alive/{token}"
    sim._on_alive(key, True, "body")
    sim._on_alive(key, True, "radio")
    sim._on_alive(key, False, "body")
    assert rejected(sim.node) == {"sender": 2}
    assert sim.robot_alive == set() and sim.agents_alive == set()


def test_the_sim_still_follows_genuine_tokens(sim):
    sim._on_alive(K.alive("robot/2"), True, "body")
    sim._on_alive(K.alive("swarm-agent/1"), True, "radio")
    sim._on_alive(K.alive("system-agent"), True, "radio")
    assert sim.robot_alive == {2} and sim.agents_alive == {"swarm-agent/1"} and sim.system_alive
    sim._on_alive(K.alive("robot/2"), False, "body")
    assert sim.robot_alive == set() and rejected(sim.node) == {}


@pytest.fixture
def agent_node(router):
    cfg = from_dict(small_config(robots=3))  # a pool of 3
    node = Node("swarm-agent/0", RUN, cfg, radio=router.endpoint)
    try:
        yield node
    finally:
        node.close(send_stats=False)


def test_pool_agent_tokens_are_parsed_and_bad_ones_counted(agent_node):
    key = f"swarmrt/{RUN}/alive/swarm-agent/²"
    assert pool_agent_token(agent_node, key, True, 3) is None
    assert pool_agent_token(agent_node, K.alive("swarm-agent/3"), True, 3) is None
    assert pool_agent_token(agent_node, key, False, 3) is None  # counted when it appears only
    assert rejected(agent_node, "swarm-agent/0") == {"sender": 2}
    assert pool_agent_token(agent_node, K.alive("swarm-agent/2"), False, 3) == 2
    assert pool_agent_token(agent_node, K.alive("robot/1"), True, 3) is None
    assert rejected(agent_node, "swarm-agent/0") == {"sender": 2}


def test_a_swarm_agent_ignores_a_vanished_token_it_cannot_parse(agent_node):
    reports = ReportSubscription(agent_node, 1, initial_plan(agent_node.cfg))
    reports.on_alive(f"swarmrt/{RUN}/alive/swarm-agent/²", False)  # used to raise
    reports.on_alive(K.alive("swarm-agent/0"), False)  # serves the first plan's swarm
    assert reports.dead == {0} and reports.subscription is not None


# -- 7. the impairment model's rules, read while faults are applied ----------------------------


def test_visible_from_is_consistent_while_faults_are_applied():
    model = ImpairmentModel(1, [])
    model.apply_fault({"step": 0, "action": "loss", "args": {"loss": 0.1}})
    errors: list[str] = []
    stop = threading.Event()

    def reader() -> None:
        s = 0
        while not stop.is_set():
            s += 1
            try:
                model.visible_from(K.report(s % 50), f"robot/{s % 7}", s)
            except Exception as err:  # any error is the failure
                errors.append(repr(err))
                stop.set()

    thread = threading.Thread(target=reader)
    thread.start()
    try:
        for _ in range(1000):
            if stop.is_set():
                break
            model.apply_fault({"step": 10**6, "action": "loss", "args": {"loss": 0.01}})
    finally:
        stop.set()
        thread.join()
    assert errors == []


def test_a_reader_keeps_the_rules_it_took():
    model = ImpairmentModel(1, [])
    before = model._rules
    model.apply_fault({"step": 0, "action": "loss", "args": {"loss": 0.1}})
    model.apply_fault({"step": 5, "action": "heal", "args": {}})
    assert before == [] and model._rules is not before and len(model.rules) == 1


def test_the_dead_receiver_helpers_are_gone():
    from swarmrt.runtime.bus import impairment

    assert not hasattr(impairment, "robot_receiver")
    assert not hasattr(impairment, "swarm_agent_receiver")


# -- 8. plan members the run does not have -----------------------------------------------------


def test_a_swarm_agent_refuses_a_plan_naming_robots_the_run_does_not_have(agent_node):
    """The plan subscription of ``run_swarm_agent`` (``content_check("plan")``) counts it; the
    plan never reaches ``_serve`` and the numba kernels (which do not check bounds)."""
    handler = agent_node.mail.handler("plan", content_check("plan", agent_node.cfg))
    for entry in ({"swarm": 0, "leader": 0, "members": [0, 1, 3], "agent": 0},
                  {"swarm": 0, "leader": 3, "members": [0, 1], "agent": 0},
                  {"swarm": 0, "leader": 0, "members": [0, 65535], "agent": 0}):
        handler(K.plan(), codec.encode("plan", step=0, swarms=[entry], events=[],
                                       thresholds=None))
    assert rejected(agent_node, "swarm-agent/0") == {"sender": 3}
    assert agent_node.mail.store.get(K.plan(), {}) == {}


@pytest.mark.parametrize("swarms, problem", [
    ([{"swarm": 0, "leader": -1, "members": [0, 1], "agent": 0}], "leader -1 is not a member"),
    ([{"swarm": 0, "leader": 2, "members": [0, 1], "agent": 0}], "leader 2 is not a member"),
    ([{"swarm": 0, "leader": 0, "members": [0, 1], "agent": 0},
      {"swarm": 1, "leader": 2, "members": [1, 2], "agent": 1}], "robot 1 in two swarms"),
])
def test_a_plan_with_a_leader_outside_its_swarm_or_a_robot_in_two_swarms_is_refused(
        swarms, problem):
    """A leader of -1 used to mark the last robot as a leader in the sim's record."""
    check = content_check("plan", from_dict(small_config(robots=4)))
    msg = codec.decode(codec.encode("plan", step=0, swarms=swarms, events=[], thresholds=None))
    found = check(K.plan(), msg)
    assert found.startswith("schema: ") and problem in found, found


def test_plan_beliefs_mark_no_leader_for_a_swarm_without_one():
    from swarmrt.agents.roles import plan_beliefs

    plan = {"swarms": [{"swarm": 3, "leader": -1, "members": [0, 1]}]}
    swarm_ids, leaders = plan_beliefs(plan, 4)
    assert swarm_ids.tolist() == [3, 3, -1, -1] and not leaders.any()
