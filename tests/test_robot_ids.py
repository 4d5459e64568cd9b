"""The sim's join desk (runtime/roles/robot_ids.py): a failed robot's id is claimed back once,
and a claim whose process never comes up lapses instead of losing the id for good."""

from __future__ import annotations

from swarmrt.runtime.roles.robot_ids import RobotIds


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def desk(clock: FakeClock) -> RobotIds:
    ids = RobotIds(4, secure=False, claim_timeout=60.0, clock=clock)
    for i in range(4):
        assert ids.join(f"first-{i}", i) == i
    ids.fail(3)
    return ids


def test_a_failed_robot_is_claimed_back_by_one_process_at_a_time() -> None:
    clock = FakeClock()
    ids = desk(clock)
    assert ids.join("restart", 3) == 3
    assert ids.join("restart", 3) == 3  # a repeated request gets the same answer
    clock.now = 30.0
    assert ids.join("second", 3) is None  # the claim stands: every id is taken
    assert ids.back({0, 1, 2, 3}) == [3] and ids.failed == set()


def test_a_claim_whose_process_never_comes_up_lapses() -> None:
    """The restarted process died before its token appeared: without the lapse, robot 3
    stayed 'taken' for the rest of the run and no later restart could bring it back."""
    clock = FakeClock()
    ids = desk(clock)
    assert ids.join("died-starting", 3) == 3
    assert ids.back({0, 1, 2}) == []
    clock.now = 61.0
    assert ids.join("third", 3) == 3
    assert ids.back({0, 1, 2, 3}) == [3] and ids.failed == set() and ids.rejoining == {}
