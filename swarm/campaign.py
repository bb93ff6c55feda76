"""Fault-injection campaigns in the simulator: ``swarm faults --sim --seeds N``
(between real processes: ``swarm.live_campaign``).

Each seed builds the same small fleet (5 robots, 6 tasks whose windows open at
the start, ``open_at_start``; full graph) on a
network drawn from the seed (delay up to 120 ms, loss up to 30 %, duplicates,
reordering) and a random fault schedule (crash/restart, partitions of every
shape and one-way, pause/resume, clock skew, loss bursts, flaps) lifted by
20 s, runs 30 virtual seconds of CBBA + Raft + ledger with every safety
checker on after every event (``netsim.invariants``), and reports the
violations.  A failure names its seed and the command that replays it
(``--seed N --seeds 1``; ``--seed N`` alone also replays one seed), and counts the
tasks completed before the violation stopped it.

``--lies`` lets each seed's schedule also make a robot lie in CBBA for a while
(``netsim.lies``: grab every task, frame another robot, or stamp news from the
future); it is asked for, not the default, so the default seeds stay what they
were.  1,000 seeds with lies: 0 violations.

``--plant BUG`` turns on one planted bug to show the checkers catch it.  The
Raft bugs are caught within a few dozen seeds (``tests/test_ledger_sim.py``,
``RAFT_BUG_BUDGET``).  The ledger's are seldom reached from the whole system,
because robots claim only tasks their replica shows open and the leader expires
a lease only well after it ran out: ``claim_without_open_check`` was caught in 1
of seeds 0-199 (107; with ``--lies`` in 2, 54 and 107) and
``expire_without_drift_margin`` in none of them.
``tests/test_ledger_properties.py`` shows both caught by driving the ledger
directly.

Seeds run in worker processes (``--workers``, default: the machine's cores);
each seed is a pure function of its number.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import networkx as nx
import numpy as np

from consensus.errors import UsageError
from consensus.fleet import Fleet
from consensus.ledger import LedgerBugs
from consensus.raft import PlantedBugs
from consensus.robot import NodeConfig
from experiments.fleets import generated_fleet
from netsim.faults import drawn_kinds, random_schedule
from netsim.invariants import Violation
from netsim.links import LinkModel
from netsim.sim import SimConfig, SimResult, Simulator
from swarm import wire

PLANTS = {
    "commit_without_quorum": ("raft", "commit_without_quorum"),
    "skip_vote_term_check": ("raft", "skip_vote_term_check"),
    "expire_without_drift_margin": ("ledger", "expire_without_drift_margin"),
    "claim_without_open_check": ("ledger", "claim_without_open_check"),
}
HORIZON_S, HEAL_BY_S, ROBOTS, TASKS = 30.0, 20.0, 5, 6


@dataclass(frozen=True)
class Outcome:
    seed: int
    violation: str | None
    detail: str | None
    events: int
    done: int


def node_config(plant: str | None) -> NodeConfig:
    config = NodeConfig()
    if plant is None:
        return config
    if plant not in PLANTS:
        raise UsageError(f"--plant: expected one of {', '.join(PLANTS)}, got {plant!r}")
    layer, flag = PLANTS[plant]
    if layer == "raft":
        raft = replace(config.raft, planted_bugs=PlantedBugs(**{flag: True}))
        return replace(config, raft=raft)
    return replace(config, bugs=LedgerBugs(**{flag: True}))


def build(seed: int, plant: str | None = None, lies: bool = False) -> Simulator:
    """Seed ``seed``'s run; ``lies``: its random schedule may also make robots lie in
    CBBA (``netsim.lies``), which changes every draw after the first fault's."""
    rng = np.random.default_rng([seed, 0xFA17])
    fleet = open_at_start(generated_fleet(seed, ROBOTS, TASKS, "loose"))
    link = LinkModel.from_config(
        {
            "latency_ms": {"dist": "uniform", "low": 1.0, "high": float(rng.uniform(5, 120))},
            "loss": float(rng.uniform(0, 0.3)),
            "duplicate": float(rng.uniform(0, 0.05)),
            "reorder": float(rng.uniform(0, 0.1)),
        }
    )
    robots = [r.id for r in fleet.robots]
    faults = random_schedule(robots, rng, HORIZON_S, heal_by=HEAL_BY_S, kinds=drawn_kinds(lies))
    config = SimConfig(until=HORIZON_S, ledger=node_config(plant), check=True)
    graph = nx.complete_graph(ROBOTS)
    return Simulator(
        fleet,
        graph,
        2,
        wire.encode,
        wire.decode,
        seed=seed,
        link=link,
        faults=faults,
        config=config,
    )


def open_at_start(fleet: Fleet) -> Fleet:
    """The fleet with every window moved to open at 0 (same width): service starts
    only inside a window, and the generated loose windows open at 10-100 s, so in a
    30 s run few tasks would start -- and a campaign checks executions."""
    tasks = [replace(t, earliest=0.0, latest=t.latest - t.earliest) for t in fleet.tasks]
    return Fleet(fleet.robots, tuple(tasks))


def run_seed(seed: int, plant: str | None = None, lies: bool = False) -> Outcome:
    sim = build(seed, plant, lies)
    try:
        result: SimResult = sim.run()
    except Violation as exc:  # the run stops at the violation: count what it did so far
        return Outcome(seed, exc.prop, exc.detail, sim.handled, _completed(sim.trace))
    return Outcome(seed, None, None, result.events, _completed(result.trace))


def _completed(trace: Sequence[Mapping[str, Any]]) -> int:
    return sum(1 for e in trace if e["event"] == "task_completed")


def _run_one(args: tuple[int, str | None, bool]) -> Outcome:
    return run_seed(*args)


def campaign(
    seeds: range, plant: str | None, workers: int | None, lies: bool = False
) -> dict[str, Any]:
    began = time.perf_counter()
    jobs = [(s, plant, lies) for s in seeds]
    if workers is not None and workers < 1:
        raise UsageError(f"--workers: expected a positive count, got {workers}")
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        outcomes = [_run_one(j) for j in jobs]
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            outcomes = list(pool.map(_run_one, jobs, chunksize=8))
    failures = [o for o in outcomes if o.violation is not None]
    return {
        "seeds": len(outcomes),
        "first_seed": seeds.start,
        "plant": plant,
        "lies": lies,
        "violations": len(failures),
        "failures": [
            {
                "seed": o.seed,
                "property": o.violation,
                "detail": o.detail,
                "replay": f"swarm faults --sim --seed {o.seed} --seeds 1"
                + (f" --plant {plant}" if plant else "")
                + (" --lies" if lies else ""),
            }
            for o in failures
        ],
        "events": sum(o.events for o in outcomes),
        "tasks_completed": sum(o.done for o in outcomes),
        "wall_s": time.perf_counter() - began,
    }
