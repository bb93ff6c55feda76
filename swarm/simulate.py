"""Glue: run a scenario through the deterministic simulator (``swarm sim``).

Hands netsim the real wire codec, the scenario's link model and fault
schedule, and shapes the result into the JSON summary of the netsim issue:
``converged``, ``converged_at_s``, ``assignment``, ``paths``, ``start_times``,
``score`` (robots alive at the end), ``messages`` {sent, delivered, dropped,
duplicated, corrupted}, ``bytes``, ``trace_digest``, plus ``live``, ``events``,
``seed``, ``until`` and ``wall_s``; with the ledger, ``ledger``
(``ledger_summary``: null figures when no robot is alive at the end).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import networkx as nx

from consensus.async_cbba import AsyncConfig
from consensus.errors import UsageError
from netsim.faults import FaultSchedule
from netsim.sim import SimConfig, SimResult, Simulator
from netsim.topology import failure_timeout_for, holdoff_for
from swarm import wire
from swarm.scenario import Scenario
from swarm.world import roadmap_fleet, unreachable


def simulate(
    scenario: Scenario,
    *,
    seed: int | None = None,
    until: float | None = None,
    faults: FaultSchedule | None = None,
    config: SimConfig | None = None,
) -> tuple[SimResult, dict[str, Any]]:
    """Run the scenario; return the raw result and the JSON summary (``summary``, and
    ``unreachable``: what the floor leaves without a route, ``swarm.world.unreachable``)."""
    seed = scenario.seed if seed is None else seed
    until = scenario.duration_s if until is None else until
    if not (math.isfinite(until) and until > 0):
        raise UsageError(f"--until: expected a positive number of seconds, got {until}")
    if until > MAX_UNTIL_S:
        raise UsageError(
            f"--until: {until:g} s is more than swarm sim runs ({MAX_UNTIL_S:g} s, a day "
            "of virtual time: every robot ticks and rebroadcasts through it)"
        )
    _refuse_too_many_tasks(scenario, until)
    config = replace(config or SimConfig(), until=until)
    sim = simulator(scenario, seed=seed, faults=faults, config=config)
    began = time.perf_counter()
    result = sim.run()
    wall = time.perf_counter() - began
    report = {**summary(result, seed, until, wall), "unreachable": unreachable(sim.fleet)}
    if config.ledger is not None:
        report["ledger"] = ledger_summary(sim)
    return result, report


MAX_UNTIL_S = 86_400.0
"""Longest horizon ``swarm sim`` takes: a day.  Robots tick every 0.1 s and
rebroadcast every 0.5 s however quiet the fleet, so the cost grows with the horizon
(the 3-robot demo: 2.8 s of wall time per 10,000 virtual s); at 1e12 it never ended."""
MAX_TASKS = 5000
"""Most tasks ``swarm sim`` takes, streamed ones included.  The fleet keeps a distance
for every pair of tasks (``consensus.fleet.Fleet``: about 40 bytes a pair at its peak
while it computes them -- 0.4 GB at 3,000 tasks, 1.4 GB at 6,000, 36 GB at the 30,000
that ``warehouse.toml --until 100000`` streams), and every CBBA table is as wide as
the task list, so traffic grows with its square (a 3,000 s warehouse run, 961 tasks,
encodes 1 GB).  At this cap a run needs about 2 GB."""


def _refuse_too_many_tasks(scenario: Scenario, until: float) -> None:
    """UsageError, before any memory is spent, when the run would exceed ``MAX_TASKS``;
    with a task stream it is the horizon that sets the count, so it names ``--until``."""
    count = len(scenario.tasks)
    if count <= MAX_TASKS:
        return
    rate = scenario.task_rate_per_s
    if rate > 0:
        raise UsageError(
            f"--until: {until:g} s streams {count} tasks at task_rate_per_s {rate:g}; "
            f"swarm sim takes at most {MAX_TASKS} (a distance for every pair of tasks), "
            f"e.g. --until {0.95 * MAX_TASKS / rate:.0f}"  # 5 % below: Poisson, listed tasks
        )
    raise UsageError(
        f"tasks: {count} tasks; swarm sim takes at most {MAX_TASKS} "
        "(a distance for every pair of tasks)"
    )


LEDGER_COUNTS: tuple[tuple[str, str], ...] = (
    ("claims_accepted", "claim_accepted"),
    ("claims_rejected", "claim_rejected"),
    ("completions", "complete_accepted"),
    ("completions_rejected", "complete_rejected"),
    ("expiries", "expire_accepted"),
    ("reassignments", "reassignments"),
)
"""Summary key -> the replica's counter it reports."""


def ledger_summary(sim: Simulator) -> dict[str, Any]:
    """Claims, commits, rejections and reassignments, from the most advanced replica
    alive at the end (``replica``: its robot), and each task's ledger status with
    its robot (``tasks``: the claim's holder, or for a done task the robot whose
    ``task_completed`` the trace holds).  With the ledger, claimed and finished
    tasks leave CBBA's auction, so the summary's ``assignment`` and ``score`` --
    the auction at the end -- hold only what is still open: ``tasks`` is the outcome.
    A replica is a live robot's applied ledger; when every robot is down there is
    none to read, so ``replica`` and every figure read from it are None -- unknown,
    not zero: the claims committed before the crashes are in the robots' durable
    logs, which nobody applies until a restart."""
    cores = [c for c in sim.robots if c is not None]
    if not cores:
        unknown = [key for key, _ in LEDGER_COUNTS]
        unknown += ["committed_entries", "tasks_done", "leader", "term", "voters", "tasks"]
        return {"replica": None, **dict.fromkeys(unknown), "checked": sim.config.check}
    replica = max(cores, key=lambda c: len(c.applied))
    did = {e["task"]: e["robot"] for e in sim.trace if e["event"] == "task_completed"}
    tasks = {}
    for task in sim.fleet.tasks:
        status, held = replica.ledger.task_status(task.id), replica.ledger.holder(task.id)
        robot = held[0] if held is not None else did.get(task.id) if status == "done" else None
        tasks[task.id] = {"status": status, "robot": robot}
    return {
        "replica": replica.id,
        **{key: replica.counts[counter] for key, counter in LEDGER_COUNTS},
        "committed_entries": len(replica.applied),
        "tasks_done": sum(1 for t in sim.fleet.tasks if replica.ledger.task_status(t.id) == "done"),
        "leader": replica.raft.leader,
        "term": replica.raft.term,
        "voters": list(replica.raft.voters),
        "checked": sim.config.check,
        "tasks": tasks,
    }


def simulator(
    scenario: Scenario,
    *,
    seed: int,
    config: SimConfig,
    faults: FaultSchedule | None = None,
    observer: Any = None,
    floor: bool = True,
) -> Simulator:
    """The scenario's fleet, graph, link models and faults (or ``faults``) in a Simulator,
    with CBBA's holdoff and failure detector sized for its graph (``sized``).  Travel
    follows the floor's roadmap (``swarm.world.roadmap_fleet``), as the live agents'
    on a floor; ``floor=False``: straight lines, as agents run without a floor."""
    graph = scenario.graph()
    return Simulator(
        roadmap_fleet(scenario) if floor else scenario.fleet(),
        graph,
        scenario.bundle_limit,
        wire.encode,
        wire.decode,
        seed=seed,
        link=scenario.network.link,
        overrides=dict(scenario.network.overrides),
        faults=scenario.faults if faults is None else faults,
        config=replace(config, cbba=sized(scenario, graph, config.cbba)),
        observer=observer,
    )


def sized(scenario: Scenario, graph: nx.Graph, cbba: AsyncConfig) -> AsyncConfig:
    """``cbba`` sized for the graph, as the live agents size it and more:

    * the holdoff grows with the degree beyond a 20-robot mesh (``holdoff_for``);
    * the failure detector is the scenario's ``failure_timeout_s``, or ``cbba``'s own
      (one hop's) scaled for the graph's diameter and repair fan-out
      (``failure_timeout_for``): on a line or a sparse range graph news of a far
      robot is relayed several times, and the one-hop timeout would suspect it
      falsely and re-auction its tasks.  A full graph keeps the one-hop timeout."""
    timeout = scenario.failure_timeout_s
    if timeout is None:
        timeout = failure_timeout_for(graph, cbba.repair_fanout, cbba.failure_timeout_s)
    holdoff = holdoff_for(graph, cbba.holdoff_s)
    return replace(cbba, failure_timeout_s=timeout, holdoff_s=holdoff)


def summary(result: SimResult, seed: int, until: float, wall: float) -> dict[str, Any]:
    traffic = result.traffic.as_dict()
    return {
        "converged": result.converged,
        "converged_at_s": result.converged_at_s,
        "assignment": result.allocation.assignment,
        "paths": {r: list(p) for r, p in result.allocation.paths.items()},
        "start_times": result.allocation.start_times,
        "score": result.allocation.score,
        "conflicts": list(result.allocation.conflicts),
        "live": list(result.live),
        "messages": traffic,
        "bytes": result.traffic.bytes,
        "trace_digest": result.trace_digest,
        "events": result.events,
        "seed": seed,
        "until": until,
        "wall_s": wall,
    }


def write_trace(trace: SimResult | Sequence[Mapping[str, Any]], path: str | Path) -> None:
    """A trace (or a result's) as JSONL (one event a line, DESIGN §5)."""
    events = trace.trace if isinstance(trace, SimResult) else trace
    with open(path, "w", encoding="utf-8") as out:
        for event in events:
            out.write(json.dumps(event, sort_keys=True) + "\n")
