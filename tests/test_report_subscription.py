"""When a pool swarm agent hears the robots' reports (runtime/roles/swarm_agent.py).

An agent serving no swarm hears them only around decision steps (when the plan may hand it a
new swarm) and after a serving agent's process is gone; the window must cover every copy the
new swarm's first step can need, from a subscription declared early enough to be in place.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from swarmrt.runtime.roles.swarm_agent import SUBSCRIBE_LEAD, ReportSubscription


def subscription(period: int, depth: int) -> ReportSubscription:
    node = SimpleNamespace(cfg=SimpleNamespace(system=SimpleNamespace(decision_period=period)),
                           mail=SimpleNamespace(depth=depth))
    return ReportSubscription(node, 1, {"swarms": []})


def test_a_standby_hears_reports_only_in_the_window_of_each_decision():
    sub = subscription(period=10, depth=1)
    heard = [t for t in range(45) if sub.wanted(t, serving=False)]
    assert heard == [7, 8, 9, 10, 17, 18, 19, 20, 27, 28, 29, 30, 37, 38, 39, 40]


def test_serving_or_a_failover_means_every_report():
    sub = subscription(period=10, depth=1)
    assert all(sub.wanted(t, serving=True) for t in range(30))
    sub.dead.add(0)
    assert all(sub.wanted(t, serving=False) for t in range(30))


@pytest.mark.parametrize("period", [1, 2, 3, 5, 10, 17])
@pytest.mark.parametrize("depth", [1, 2, 4])
def test_the_window_covers_every_copy_a_new_swarm_can_need(period, depth):
    """A swarm branched in the plan of decision d is served from d + 1 with the newest
    visible reports, stamped d - depth + 1 .. d. A subscription declared after step t is
    counted on from stamp t + SUBSCRIBE_LEAD, and must last until the plan of d is in (the
    agent's step d + 1 decides whether it serves)."""
    sub = subscription(period, depth)
    on = {t for t in range(-5, 200) if sub.wanted(t, serving=False)}
    for d in range(period, 150, period):
        first = d - depth + 1
        declared = first - SUBSCRIBE_LEAD  # the latest step that can still declare it
        assert all(t in on for t in range(max(declared, 0), d + 1)), (d, sorted(on))
    # and not right after a decision, when the period leaves room for a gap at all
    if period > depth + SUBSCRIBE_LEAD + 1:
        assert not {d + 1 for d in range(period, 150, period)} & on, sorted(on)
