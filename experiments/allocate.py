"""One entry point for every allocator: ``allocate(scenario, algorithm)``.

Returns the allocation result of DESIGN §5 as a plain dict (``algorithm``,
``assignment``, ``paths``, ``start_times``, ``score``, ``rounds``,
``messages``, ``bytes``, ``converged``, ``wall_s``).  ``wall_s`` covers only
the allocation itself, not loading or importing.  Centralised allocators
exchange no messages here (they see the fleet directly): rounds, messages and
bytes are 0 for them; the networked central allocator belongs to the
experiments issue.
"""

from __future__ import annotations

import time
from typing import Any

from consensus.allocation import Allocation
from consensus.cbba import GAINS
from consensus.errors import UsageError
from consensus.fleet import Fleet
from experiments import baselines
from netsim.synchronous import run_synchronous
from swarm import wire
from swarm.scenario import Scenario
from swarm.world import roadmap_fleet

ALGORITHMS = ("cbba", "sga", "hungarian", "cnp", "greedy", "optimal")


def allocate(
    scenario: Scenario, algorithm: str, gain: str = "standard", fleet: Fleet | None = None
) -> dict[str, Any]:
    """Run ``algorithm`` on the scenario and return the result record; ``fleet``: the
    scenario's, already built (default ``roadmap_fleet``)."""
    if algorithm not in ALGORITHMS:
        raise UsageError(f"--algorithm: expected one of {', '.join(ALGORITHMS)}, got {algorithm!r}")
    if gain not in GAINS:
        raise UsageError(f"--gain: expected one of {', '.join(GAINS)}, got {gain!r}")
    fleet = roadmap_fleet(scenario) if fleet is None else fleet
    graph = scenario.graph() if algorithm == "cbba" else None
    began = time.perf_counter()
    if algorithm == "cbba":
        rounds = run_synchronous(
            fleet, graph, scenario.bundle_limit, wire.encode, wire.decode, gain=gain
        )
        allocation, traffic = rounds.allocation, (rounds.rounds, rounds.messages, rounds.bytes)
        converged = rounds.converged
    else:
        allocation = Allocation.from_paths(fleet, _central(algorithm, fleet, scenario, gain))
        traffic, converged = (0, 0, 0), True
    wall = time.perf_counter() - began
    return _record(algorithm, allocation, traffic, converged, wall)


def _central(algorithm: str, fleet: Any, scenario: Scenario, gain: str) -> list[list[int]]:
    limit = scenario.bundle_limit
    if algorithm == "sga":
        return baselines.sga(fleet, limit, gain)
    if algorithm == "hungarian":
        return baselines.hungarian(fleet, limit)
    if algorithm == "cnp":
        return baselines.cnp(fleet, limit)
    if algorithm == "greedy":
        return baselines.greedy(fleet, limit)
    return baselines.optimal(fleet, limit)


def _record(
    algorithm: str,
    allocation: Allocation,
    traffic: tuple[int, int, int],
    converged: bool,
    wall: float,
) -> dict[str, Any]:
    rounds, messages, size = traffic
    return {
        "algorithm": algorithm,
        "assignment": allocation.assignment,
        "paths": {r: list(p) for r, p in allocation.paths.items()},
        "start_times": allocation.start_times,
        "score": allocation.score,
        "rounds": rounds,
        "messages": messages,
        "bytes": size,
        "converged": converged,
        "conflicts": list(allocation.conflicts),
        "wall_s": wall,
    }
