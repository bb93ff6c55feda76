"""One run of an experiment: a generated fleet, one algorithm, one seed, one CSV row.

Theory of operation
-------------------
``run_trial(spec)`` is a pure function of its ``Trial`` (and the code): it
generates the fleet from the base scenario, builds the simulator for the
algorithm, runs it to the horizon with an ``experiments.execution.Watcher``
attached, and returns the row's metrics.  It runs in worker processes.

Fleets from the base scenario's kinds (``scaled_fleet``): robot ``i`` is a copy
of base robot ``i mod n`` (speed, skills, payload, battery, availability), task
``j`` a copy of base task ``j mod m`` (skill, value, discount, window,
duration, payload, priority, arrival).  Copies in the first cycle keep their
ids; later cycles get ``<id>~<cycle>``.  Every position, the first cycle's
too, is jittered by a uniform offset of up to ``JITTER`` of the floor's size
on each axis (clipped to the floor), drawn from the seed: different seeds are
different fleets of the same kinds.

Algorithms (``ALGORITHMS``): ``cbba`` (asynchronous CBBA, ``netsim.sim``
as ``swarm sim`` runs it), ``cbba-ledger`` (CBBA + Raft + the claim ledger,
every safety checker on), and the central allocators of
``experiments.central`` (``sga``, ``hungarian``, ``cnp``, ``greedy``) over the
same links.  Topology shapes CBBA's graph; the central allocator's star is
described in ``experiments.central``.

References: ``best_central`` is the best score of the four centralised
algorithms run offline on the whole fleet with every task known at once (no
network, no arrivals); ``score_ratio = score / best_central``.  With at most
``baselines.OPTIMAL_MAX_TASKS`` tasks the exact optimum is also computed and
``optimal_ratio = score / optimal``.  ``score`` is the plan held at the
horizon, scored by the shared model (the simulator's rule: live robots only, a
task two robots hold counts once).  ``converged_s`` (the simulator's rule, plus
``central_agrees`` for central runs) counts from t = 0, so it includes the
arrival period; ``settle_s`` counts from the last task's arrival (0 when nothing
changed after it).

Fault schedules name robots by id, or symbolically: ``@robot`` (robot 0 of
the generated roster, the same robot under every algorithm), ``@robot:K``,
and ``@allocator``: the central node under a central algorithm; under
``cbba-ledger`` the Raft leader at the time of the first fault that names it
(found by a dry run of the same seed up to that time -- the run is
deterministic, so the real run has the same leader then); under ``cbba``
there is no single allocator to lose and such faults are dropped.

Ledger runs execute in the ledger's own model (work starts once a claim has
committed and the task's window is open, lasts the task's duration, no travel;
a claim whose window closes first is given back), so their
``tasks_completed``, ``makespan_s`` and ``deadline_misses`` come from the trace
and are *not* comparable one-to-one with the travel model of the other rows
(they are more lenient); their ``claim_p50_s``/``claim_p95_s`` are arrival to
committed claim.  Their ``score`` columns are empty: claimed and finished tasks
leave the auction, so the plan at the horizon holds only unclaimed work and
its score says nothing about the allocation.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from typing import Any

import networkx as nx
import numpy as np

from consensus.allocation import Allocation
from consensus.errors import UsageError
from consensus.fleet import Fleet
from consensus.robot import NodeConfig
from experiments import baselines
from experiments.central import (
    ALLOCATORS,
    CENTRAL_ID,
    central_agrees,
    central_cores,
    run_allocator,
    star_graph,
    with_central,
)
from experiments.execution import Outcome, Watcher, percentile
from netsim.faults import FaultSchedule
from netsim.invariants import Violation
from netsim.links import LinkModel
from netsim.sim import SimConfig, Simulator
from netsim.topology import TOPOLOGIES, build_graph
from swarm import wire
from swarm.scenario import Scenario, load

ALGORITHMS = ("cbba", "cbba-ledger", *ALLOCATORS)
JITTER = 0.1
"""Position jitter, as a fraction of the floor's width and height."""


@dataclass(frozen=True)
class Trial:
    """Everything one run depends on (picklable, for worker processes)."""

    scenario: str
    algorithm: str
    robots: int
    tasks: int
    topology: str
    loss: float
    latency_ms: float
    faults: str
    schedule: tuple[Mapping[str, Any], ...]
    seed: int
    until_s: float
    bundle_limit: int
    range_m: float | None = None


@lru_cache(maxsize=8)
def base_scenario(path: str) -> Scenario:
    return load(path)


# -- the fleet ----------------------------------------------------------------------------
def scaled_fleet(base: Scenario, robots: int, tasks: int, seed: int) -> Fleet:
    """``robots`` robots and ``tasks`` tasks of the base scenario's kinds (module docstring)."""
    rng = np.random.default_rng([seed, 0x5CA1E])
    width, height = base.world.size
    if not base.tasks:
        raise UsageError(f"{base.source}: the base scenario has no [[tasks]] to copy")

    def jitter(position: tuple[float, float]) -> tuple[float, float]:
        dx, dy = rng.uniform(-JITTER, JITTER, 2) * (width, height)
        return (
            float(np.clip(position[0] + dx, 0, width)),
            float(np.clip(position[1] + dy, 0, height)),
        )

    def name(item_id: str, n: int, count: int) -> str:
        return item_id if n < count else f"{item_id}~{n // count}"

    roster = tuple(
        replace(r, id=name(r.id, i, len(base.robots)), position=jitter(r.position))
        for i, r in ((i, base.robots[i % len(base.robots)]) for i in range(robots))
    )
    catalogue = tuple(
        replace(t, id=name(t.id, j, len(base.tasks)), position=jitter(t.position))
        for j, t in ((j, base.tasks[j % len(base.tasks)]) for j in range(tasks))
    )
    return Fleet(roster, catalogue)


@dataclass(frozen=True)
class References:
    best_central: float
    best_algorithm: str
    optimal: float | None
    allocatable: frozenset[int]
    """Tasks the best offline allocation serves."""


@lru_cache(maxsize=32)
def references(scenario: str, robots: int, tasks: int, seed: int, limit: int) -> References:
    fleet = scaled_fleet(base_scenario(scenario), robots, tasks, seed)
    scored = []
    for algorithm in ALLOCATORS:
        allocation = Allocation.from_paths(fleet, run_allocator(algorithm, fleet, limit))
        scored.append((allocation.score, algorithm, allocation))
    best, algorithm, allocation = max(scored, key=lambda s: s[0])
    optimal = None
    if fleet.n_tasks <= baselines.OPTIMAL_MAX_TASKS:
        try:
            optimal = Allocation.from_paths(fleet, baselines.optimal(fleet, limit)).score
        except UsageError:
            optimal = None  # too many orderings: exact search refused
    served = frozenset(fleet.task_index[t] for t, r in allocation.assignment.items() if r)
    return References(best, algorithm, optimal, served)


# -- the network and the faults -------------------------------------------------------------
def link_model(base: Scenario, trial: Trial) -> LinkModel:
    return LinkModel.from_config(
        {"latency_ms": trial.latency_ms, "loss": trial.loss}, "grid", base.network.link
    )


def robot_graph(fleet: Fleet, trial: Trial, base: Scenario) -> nx.Graph:
    if trial.topology not in TOPOLOGIES or trial.topology == "edges":
        allowed = ", ".join(t for t in TOPOLOGIES if t != "edges")
        raise UsageError(f"grid.topology: expected one of {allowed}, got {trial.topology!r}")
    range_m = trial.range_m if trial.range_m is not None else base.network.range_m
    return build_graph(trial.topology, [r.position for r in fleet.robots], range_m=range_m)


def resolve_faults(trial: Trial, ids: Sequence[str], leader_at: Any) -> FaultSchedule:
    """The schedule with ``@robot``/``@allocator`` replaced by robot ids (module docstring)."""
    entries: list[dict[str, Any]] = []
    allocator: str | None = None
    for n, entry in enumerate(trial.schedule):
        target = entry.get("robot")
        if isinstance(target, str) and target == "@allocator":
            if trial.algorithm == "cbba":
                continue
            if allocator is None:
                allocator = CENTRAL_ID if trial.algorithm in ALLOCATORS else None
                if allocator is None:
                    allocator = leader_at(float(entry["at"]), entries)
            if allocator is None:
                continue  # no leader at that moment: nothing to crash
            entry = {**entry, "robot": allocator}
        elif isinstance(target, str) and target.startswith("@robot"):
            entry = {**entry, "robot": ids[robot_index(target, len(ids), n)]}
        entries.append(dict(entry))
    return FaultSchedule.from_config(entries, ids, f"faults.{trial.faults}")


def robot_index(target: str, robots: int, n: int) -> int:
    _, _, index = target.partition(":")
    k = int(index) if index.isdigit() else 0 if not index else -1
    if not 0 <= k < robots:
        raise UsageError(f"faults[{n}].robot: {target!r} names no robot of {robots}")
    return k


# -- one run --------------------------------------------------------------------------------
@dataclass
class _Setup:
    fleet: Fleet
    graph: nx.Graph
    factory: Any
    config: SimConfig


def _setup(trial: Trial, fleet: Fleet, base: Scenario) -> _Setup:
    if trial.algorithm not in ALGORITHMS:
        raise UsageError(
            f"grid.algorithm: expected one of {', '.join(ALGORITHMS)}, got {trial.algorithm!r}"
        )
    if trial.algorithm in ALLOCATORS:
        sim_fleet = with_central(fleet, base.world.size)
        factory = central_cores(trial.algorithm, trial.bundle_limit)
        return _Setup(sim_fleet, star_graph(sim_fleet), factory, SimConfig(until=trial.until_s))
    ledger = trial.algorithm == "cbba-ledger"
    config = SimConfig(until=trial.until_s, ledger=NodeConfig() if ledger else None, check=ledger)
    return _Setup(fleet, robot_graph(fleet, trial, base), None, config)


def _simulator(
    trial: Trial,
    setup: _Setup,
    base: Scenario,
    faults: FaultSchedule,
    until: float,
    observer: Any = None,
) -> Simulator:
    return Simulator(
        setup.fleet,
        setup.graph,
        trial.bundle_limit,
        wire.encode,
        wire.decode,
        seed=trial.seed,
        link=link_model(base, trial),
        faults=faults,
        config=replace(setup.config, until=until),
        observer=observer,
        core_factory=setup.factory,
    )


def run_trial(trial: Trial) -> dict[str, Any]:
    """Run one grid point and seed; return its metrics (the CSV's non-grid columns)."""
    began = time.perf_counter()
    base = base_scenario(trial.scenario)
    fleet = scaled_fleet(base, trial.robots, trial.tasks, trial.seed)
    refs = references(trial.scenario, trial.robots, trial.tasks, trial.seed, trial.bundle_limit)
    setup = _setup(trial, fleet, base)
    ids = [r.id for r in setup.fleet.robots]

    def leader_at(at: float, earlier: list[dict[str, Any]]) -> str | None:
        before = [e for e in earlier if float(e["at"]) < at]
        dry = _simulator(trial, setup, base, FaultSchedule.from_config(before, ids), at)
        dry.run()
        return _leader(dry)

    faults = resolve_faults(trial, ids, leader_at)
    watcher = Watcher(setup.fleet, fleet.n_robots, execute=trial.algorithm != "cbba-ledger")
    sim = _simulator(trial, setup, base, faults, trial.until_s, watcher)
    violation, result = None, None
    try:
        result = sim.run()
    except Violation as exc:
        violation = exc
    end = trial.until_s if violation is None else sim.now
    outcome = watcher.finish(sim, end, refs.allocatable)
    row = _metrics(trial, sim, result, watcher, outcome, refs)
    if violation is not None:
        row.update(violations=1, violation=str(violation))
    if trial.algorithm == "cbba-ledger":
        row.update(_ledger_metrics(sim, fleet, end))
    row["wall_s"] = round(time.perf_counter() - began, 4)
    return row


def _leader(sim: Simulator) -> str | None:
    leaders = [c.raft for c in sim.robots if c is not None and c.raft.role == "leader"]
    return max(leaders, key=lambda raft: raft.term).id if leaders else None


def _metrics(
    trial: Trial, sim: Simulator, result: Any, watcher: Watcher, outcome: Outcome, refs: References
) -> dict[str, Any]:
    converged = bool(result is not None and result.converged)
    if converged and trial.algorithm in ALLOCATORS:
        converged = central_agrees(sim)
    score = result.allocation.score if result is not None else None
    return {
        **score_columns(score, refs),
        "converged": converged,
        "converged_s": result.converged_at_s if converged else None,
        "settle_s": _settle(sim, result) if converged else None,
        "rounds": watcher.allocator_runs if trial.algorithm in ALLOCATORS else None,
        "messages": sim.traffic.sent,
        "delivered": sim.traffic.delivered,
        "dropped": sum(sim.traffic.dropped.values()),
        "bytes": sim.traffic.bytes,
        "conflicts": len(result.allocation.conflicts) if result is not None else None,
        "live": len(result.live) if result is not None else None,
        "tasks_completed": outcome.tasks_completed,
        "realised_score": outcome.realised_score,
        "makespan_s": outcome.makespan_s,
        "distance_m": outcome.distance_m,
        "deadline_misses": outcome.deadline_misses,
        "violations": outcome.violations,
        "assign_p50_s": outcome.assign_p50_s,
        "assign_p95_s": outcome.assign_p95_s,
        "availability": outcome.availability,
        "completion_times": _times(outcome.completion_times),
        "events": sim.handled,
    }


def _ledger_metrics(sim: Simulator, fleet: Fleet, end: float) -> dict[str, Any]:
    """Completions and claims from the ledger's own trace (module docstring)."""
    done: dict[str, float] = {}
    claimed: dict[str, float] = {}
    for e in sim.trace:
        if e["event"] == "completion_committed":
            done.setdefault(e["task"], e["t"])
        elif e["event"] == "claim_committed":
            claimed.setdefault(e["task"], e["t"])
    arrival = {t.id: t.arrival for t in fleet.tasks}
    latest = {t.id: t.latest for t in fleet.tasks}
    waits = [t - arrival[task] for task, t in claimed.items()]
    return {
        "score": None,
        "score_ratio": None,
        "optimal_ratio": None,
        "tasks_completed": len(done),
        "makespan_s": max(done.values(), default=None),
        "deadline_misses": sum(
            1 for t, a in arrival.items() if a <= end and t not in done and latest[t] < end
        ),
        "realised_score": None,
        "distance_m": None,
        "claim_p50_s": percentile(waits, 50),
        "claim_p95_s": percentile(waits, 95),
        "completion_times": _times(sorted(done.values())),
    }


def _settle(sim: Simulator, result: Any) -> float:
    """Convergence measured from the last task arrival (0 if it settled before)."""
    last = max((t.arrival for t in sim.fleet.tasks), default=0.0)
    return max(0.0, float(result.converged_at_s) - last)


def score_columns(score: float | None, refs: References) -> dict[str, Any]:
    """The score, its ratios to the references, and the references themselves."""
    return {
        "score": score,
        "score_ratio": ratio(score, refs.best_central),
        "optimal_ratio": ratio(score, refs.optimal),
        "best_central": refs.best_central,
        "best_central_algorithm": refs.best_algorithm,
    }


def ratio(score: float | None, reference: float | None) -> float | None:
    if score is None or reference is None or reference <= 0:
        return None
    return score / reference


def _times(times: Sequence[float]) -> str:
    return ";".join(f"{t:.2f}" for t in times)


# -- identity -------------------------------------------------------------------------------
def scenario_hash(trial: Trial, mode: str = "sim") -> str:
    """A digest of everything the run's world depends on (not the algorithm), and of
    the runtime when it is not the simulator (sim digests stay what they were)."""
    base = base_scenario(trial.scenario)
    fleet = scaled_fleet(base, trial.robots, trial.tasks, trial.seed)
    world = {
        "robots": [_plain(asdict(r)) for r in fleet.robots],
        "tasks": [_plain(asdict(t)) for t in fleet.tasks],
        "topology": trial.topology,
        "range_m": trial.range_m if trial.range_m is not None else base.network.range_m,
        "link": link_model(base, trial).to_config(),
        "faults": [dict(e) for e in trial.schedule],
        "until_s": trial.until_s,
        "bundle_limit": trial.bundle_limit,
        "seed": trial.seed,
    }
    if mode != "sim":
        world["mode"] = mode
    text = json.dumps(world, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _plain(item: dict[str, Any]) -> dict[str, Any]:
    return {k: sorted(v) if isinstance(v, frozenset) else v for k, v in item.items()}
