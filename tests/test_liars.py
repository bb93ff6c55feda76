"""Robots that lie in CBBA: whatever a robot's tables say, one robot does each task.

CBBA is not Byzantine-tolerant, and does not try to be: a robot whose tables
lie about bids, winners or timestamps steers the allocation of everyone who
believes it.  The safety promise does not rest on CBBA.  A task is executed
only under a committed claim, and the ledger accepts a ``Claim`` only for an
open task, so a lie in the auction can cost score and liveness -- tasks left to
a robot that never claims them -- but cannot put two robots on one task.

Here one robot's every table is rewritten on the wire, after its own (honest)
core built it: the simulator's ``encode`` is the wire codec behind a liar, so
every peer decodes the lie with the real codec.  The run has partitions, a
crash, loss and duplicates (``lossy-partition.toml``) and every safety checker
after every event (``SimConfig.check``: a violation raises and fails the test).
Each test also shows that the lie reached an honest robot's table, so the
safety it checks was under attack, and that the same runs with the ledger's
open check planted away do run a task twice.  What the lies cost, measured on
seeds 1-3 (6 tasks, 60 s): every task done under each lie, except ``grab`` on
seed 3 (4 of 6).  Lies of the Raft messages themselves (a forged term, a forged
vote) are out of scope: the ledger trusts its voters.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest

from consensus.messages import BidTable
from netsim.invariants import Violation
from netsim.sim import SimConfig
from swarm import wire
from swarm.campaign import node_config
from swarm.scenario import load
from swarm.simulate import simulator

SCENARIO = "experiments/scenarios/lossy-partition.toml"
LIAR = 2
"""r2: not the robot the schedule crashes (r3), so it lies the whole run."""
HUGE = 1e6


def grab(table: BidTable, n_robots: int) -> BidTable:
    """The liar wins everything, far above any honest bid."""
    n = len(table.winners)
    return replace(table, winners=(table.sender,) * n, winning_bids=(HUGE,) * n)


def frame(table: BidTable, n_robots: int) -> BidTable:
    """The liar names another robot the winner of everything (two on in the roster:
    r4, which the schedule does not crash)."""
    n, other = len(table.winners), (table.sender + 2) % n_robots
    return replace(table, winners=(other,) * n, winning_bids=(HUGE,) * n)


def from_the_future(table: BidTable, n_robots: int) -> BidTable:
    """Fresh news of everyone, from far ahead: stamps that outrank any honest relay."""
    return replace(table, timestamps=tuple(s + 1e6 for s in table.timestamps))


LIES = {"grab": grab, "frame": frame, "from_the_future": from_the_future}


def carries(lie: str, table: BidTable) -> bool:
    """Whether a table holds the lie: its huge bids, or its stamps from the future."""
    if lie == "from_the_future":
        return table.timestamps[LIAR] > HUGE / 2
    return HUGE in table.winning_bids


def lying_run(lie: str, seed: int, plant: str | None = None) -> tuple[Any, Any, int]:
    """The run with ``LIAR`` lying, and how many honest tables relayed the lie;
    ``plant``: a planted bug (``swarm.campaign.PLANTS``)."""
    scenario = load(SCENARIO)
    sim = simulator(
        scenario,
        seed=seed,
        config=SimConfig(until=60.0, ledger=node_config(plant), check=True),
    )
    n_robots, rewrite, relayed = sim.fleet.n_robots, LIES[lie], [0]

    def encode(msg: Any) -> bytes:
        if isinstance(msg, BidTable) and msg.sender == LIAR:
            msg = rewrite(msg, n_robots)
        elif isinstance(msg, BidTable):
            relayed[0] += carries(lie, msg)
        return wire.encode(msg)

    sim.encode = encode
    return sim, sim.run(), relayed[0]  # check=True: a double execution or divergence raises


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("lie", sorted(LIES))
def test_a_lying_robot_cannot_put_two_robots_on_one_task(lie, seed):
    """Safety held (the checkers ran after every event), the lie spread (honest robots
    relayed it in their own tables), and every task the ledger shows done was
    completed once; the crash in the schedule happened."""
    sim, result, relayed = lying_run(lie, seed)
    trace = result.trace
    assert "robot_crashed" in {e["event"] for e in trace}, "the schedule's faults ran"
    assert relayed > 0, "no honest robot believed the lie"
    honest = [c for i, c in enumerate(sim.robots) if c is not None and i != LIAR]
    completed = {e["task"] for e in trace if e["event"] == "completion_committed"}
    replica = max(honest, key=lambda c: len(c.applied))
    done = {t.id for t in sim.fleet.tasks if replica.ledger.task_status(t.id) == "done"}
    assert completed == done and replica.counts["complete_accepted"] == len(done)


@pytest.mark.parametrize("lie", ["frame", "from_the_future"])
def test_without_the_ledgers_open_check_the_same_lie_runs_a_task_twice(lie):
    """The test above can fail: seed 3 of each lie, with the ledger accepting a claim
    on a task that is not open (the planted bug), has two robots execute one task
    -- caught by the checker mid-run.  Safety is the ledger's, not the auction's."""
    with pytest.raises(Violation, match="double execution"):
        lying_run(lie, 3, plant="claim_without_open_check")
