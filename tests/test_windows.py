"""Time windows at execution (``consensus.robot``, module doc "Time windows").

A task's service must *start* inside its window ``[earliest, latest]``.  The
bids have always priced that; these tests pin what the robot does when it
executes: it waits for the window to open, and gives back (``Release``) a claim
whose window closed before service could start, which then stays out of the
auction.  The robots are ``RobotNode``s over the lossless in-test network of
``tests/test_submit.py``, ticked every 0.1 s, so times are exact to a tick.
"""

from __future__ import annotations

import math

from consensus.fleet import Fleet, Task
from consensus.robot import NodeConfig
from tests.test_submit import Swarm, robot


def windowed(earliest: float, latest: float = math.inf, duration: float = 1.0) -> Task:
    return Task(
        id="w",
        position=(1.0, 0.0),
        skill="pick",
        value=50.0,
        discount=0.0,
        earliest=earliest,
        latest=latest,
        duration=duration,
    )


def two_robots(task: Task, config: NodeConfig | None = None) -> Swarm:
    """r0 next to the task, r1 far off; the task announced to both at the start (the
    leader commits the catalogue once elected)."""
    swarm = Swarm(lambda: Fleet((robot("r0", 0.0), robot("r1", 30.0)), (task,)), 2, config=config)
    for node in swarm.nodes:
        swarm.perform(node, node.on_tasks([0], swarm.now))
    return swarm


def test_service_waits_for_the_window_to_open():
    """Claimed once a leader is up (about 2 s), started when the window opens (4 s),
    done a duration later."""
    swarm = two_robots(windowed(4.0))
    swarm.run(3.0)
    (claim,) = swarm.named("claim_committed")
    assert claim["robot"] == "r0" and claim["t"] < 3.0
    assert not swarm.named("task_started"), "the window is not open yet"
    swarm.run(3.0)
    (started,) = swarm.named("task_started")
    assert 4.0 <= started["t"] < 4.0 + 0.15
    assert swarm.named("task_completed")[0]["t"] >= 5.0
    assert {e["task"] for e in swarm.named("completion_committed")} == {"w"}


def test_a_claim_whose_window_closes_first_is_given_back_and_nobody_takes_it():
    """r0 holds the claim, waiting for the window [4, 5]; it is silenced over the
    whole window (a paused process) and wakes at 5.4, lease still good: it releases
    the claim (``task_released``, why ``window``), the release commits, and no robot
    claims or starts the task again."""
    swarm = two_robots(windowed(4.0, 5.0))
    swarm.run(3.0)
    assert [e["robot"] for e in swarm.named("claim_committed")] == ["r0"]
    swarm.asleep.add("r0")
    swarm.unreachable.add("r0")
    swarm.run(2.4)
    swarm.asleep.clear()
    swarm.unreachable.clear()
    swarm.run(4.0)
    (released,) = swarm.named("task_released")
    assert released["robot"] == "r0" and released["why"] == "window" and released["t"] > 5.0
    assert not swarm.named("task_started") and not swarm.named("fenced")
    assert len(swarm.named("claim_committed")) == 1, "nobody claims it past its window"
    assert all(n.ledger.task_status("w") == "open" for n in swarm.nodes)
    assert all("release:w" not in n.pending for n in swarm.nodes), "the release committed"
    assert all(not n.cbba.bidder.bundle for n in swarm.nodes), "out of every auction"


def test_on_a_floor_an_early_arrival_waits_and_a_late_one_gives_the_task_back():
    """With a driver (``NodeConfig.drive``) the robot sets off at once; arriving
    before the window opens, service starts at ``earliest``; arriving after it
    closed, the claim is given back and the execution ends (``task_released``)."""
    early = two_robots(windowed(6.0), NodeConfig(drive=True))
    early.run(3.0)
    (started,) = early.named("task_started")
    node = early.nodes[0]
    node.arrived(early.now)  # the world reports it at the task at 3 s
    assert node.work is not None and node.work.until == 6.0 + 1.0
    late = two_robots(windowed(0.0, 3.0), NodeConfig(drive=True))
    late.run(2.8)
    assert late.named("task_started")
    late.run(1.0)  # still driving when the window closes at 3 s
    (released,) = late.named("task_released")
    assert released["why"] == "window" and 3.0 < released["t"] < 3.2
    assert late.nodes[0].work is None
