"""CBBA's promises (DESIGN §4, properties 1-4) over random fleets and graphs.

Each example is one seed; the seed and sizes are in the failure message, and
``random_fleet(seed, ...)`` rebuilds the case.  Invariants that must hold in
every round (bundle limit, capability, feasible paths, own bundle == own
winners) are checked after every round through the driver's observer; the
rest after convergence.
"""

from __future__ import annotations

import dataclasses
import math

import networkx as nx
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from consensus.allocation import Allocation
from consensus.cbba import NONE, Bidder
from consensus.fleet import Fleet, Robot
from consensus.scoring import ceiling_bids
from experiments.baselines import optimal
from netsim.synchronous import run_synchronous
from netsim.topology import diameter
from swarm import wire
from tests.fleets import KINDS, SKILLS, random_fleet, random_graph
from tests.reference import assert_bidder_invariants, may_take, rescore

SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def check_every_round(fleet, limit):
    def observe(round_no: int, bidders: list[Bidder]) -> None:
        for b in bidders:
            assert_bidder_invariants(fleet, b, limit, f"round {round_no} robot {b.robot}")

    return observe


def allocate(seed, n_robots, n_tasks, kind, limit, gain="standard"):
    fleet = random_fleet(seed, n_robots, n_tasks)
    graph = random_graph(seed, kind, fleet)
    result = run_synchronous(
        fleet,
        graph,
        limit,
        wire.encode,
        wire.decode,
        gain=gain,
        observer=check_every_round(fleet, limit),
    )
    return fleet, graph, result


cases = st.tuples(
    st.integers(0, 2**31),
    st.integers(2, 12),
    st.integers(1, 30),
    st.sampled_from(KINDS),
    st.integers(1, 4),
)


@SETTINGS
@given(cases)
def test_converged_tables_agree_and_are_conflict_free(case):
    seed, n_robots, n_tasks, kind, limit = case
    fleet, graph, result = allocate(*case)
    tag = f"seed={seed} robots={n_robots} tasks={n_tasks} graph={kind} L={limit}"
    assert result.converged, tag
    owners: dict[str, str] = {}
    connected = nx.is_connected(graph)
    for robot, path in result.allocation.paths.items():
        assert len(path) <= limit, tag
        for task in path:
            if connected:
                assert task not in owners, f"{tag}: {task} won by {owners[task]} and {robot}"
            owners.setdefault(task, robot)
    assert set(owners) == {t for t, r in result.allocation.assignment.items() if r}, tag
    if connected:
        assert result.allocation.conflicts == (), tag


@SETTINGS
@given(cases)
def test_score_is_what_an_independent_simulation_gives(case):
    seed, n_robots, n_tasks, kind, limit = case
    fleet, _, result = allocate(*case)
    total = 0.0
    for r, robot in enumerate(fleet.robots):
        path = [fleet.task_index[t] for t in result.allocation.paths[robot.id]]
        assert all(may_take(fleet, r, j) for j in path), f"seed={seed}"
        replay = rescore(fleet, r, path)
        assert replay is not None, f"seed={seed}: a window is missed on {robot.id}"
        for j, start in zip(path, replay[1]):
            task = fleet.tasks[j]
            if result.allocation.assignment[task.id] == robot.id:
                assert math.isclose(result.allocation.start_times[task.id], start, abs_tol=1e-6)
                total += task.value * math.exp(-task.discount * (start - task.earliest))
    assert math.isclose(result.allocation.score, total, rel_tol=1e-9, abs_tol=1e-9), f"seed={seed}"


@SETTINGS
@given(cases)
def test_rounds_within_the_paper_bound_on_connected_graphs(case):
    seed, n_robots, n_tasks, kind, limit = case
    fleet, graph, result = allocate(*case)
    hops = diameter(graph)
    if hops is None:
        return  # the bound is stated for connected graphs only
    bound = min(n_tasks, n_robots * limit) * max(hops, 1)
    assert result.rounds <= bound, f"seed={seed} {kind}: {result.rounds} rounds > bound {bound}"


small = st.tuples(
    st.integers(0, 2**31),
    st.integers(2, 5),
    st.integers(1, 8),
    st.sampled_from(KINDS),
    st.integers(1, 3),
)


@settings(max_examples=80, deadline=None)
@given(small)
def test_never_above_the_optimum(case):
    seed, n_robots, n_tasks, kind, limit = case
    fleet, graph, result = allocate(*case)
    if not nx.is_connected(graph):
        return  # disconnected robots may disagree; agreement is tested elsewhere
    best = Allocation.from_paths(fleet, optimal(fleet, limit)).score
    assert result.allocation.score <= best + 1e-6, f"seed={seed}: beat the optimum?"


def windowless(fleet: Fleet) -> Fleet:
    """The same fleet with every time window opened: [0, inf)."""
    opened = (dataclasses.replace(t, earliest=0.0, latest=math.inf) for t in fleet.tasks)
    return Fleet(fleet.robots, tuple(opened))


@settings(max_examples=80, deadline=None)
@given(small)
def test_at_least_half_the_optimum_where_it_is_a_theorem(case):
    """CBBA's 50 % bound needs diminishing marginal gains: true marginal gains
    (``gain="retimed"``) and no time windows.  It is *not* a property of the
    default no-delay insertion rule, nor of any rule with windows, and an
    earlier version of this test claimed it was: a sweep of about 20,000 cases
    each found the standard rule below half the optimum in 17 windowed cases
    (e.g. seed 54, 2 robots, 5 tasks, full graph, limit 2: 113.3 of 240.8)
    and in 2 windowless ones (seed 1696801945, 2 robots, 3 tasks, line, limit 3),
    and the re-timed rule in 8 windowed ones -- and the re-timed rule without
    windows in none."""
    seed, n_robots, n_tasks, kind, limit = case
    fleet = windowless(random_fleet(seed, n_robots, n_tasks))
    graph = random_graph(seed, kind, fleet)
    if not nx.is_connected(graph):
        return
    observer = check_every_round(fleet, limit)
    result = run_synchronous(
        fleet, graph, limit, wire.encode, wire.decode, gain="retimed", observer=observer
    )
    best = Allocation.from_paths(fleet, optimal(fleet, limit)).score
    assert result.allocation.score >= 0.5 * best - 1e-9, (
        f"seed={seed}: {result.allocation.score} < {best}/2"
    )
    assert result.allocation.score <= best + 1e-6, f"seed={seed}: beat the optimum?"


@SETTINGS
@given(cases)
def test_retimed_gains_converge_conflict_free(case):
    seed, n_robots, n_tasks, kind, limit = case
    fleet, graph, result = allocate(*case, gain="retimed")
    assert result.converged, f"seed={seed} {kind}"
    if nx.is_connected(graph):
        seen = [t for path in result.allocation.paths.values() for t in path]
        assert len(seen) == len(set(seen)), f"seed={seed}"
        assert result.allocation.conflicts == ()


def test_incapable_robots_never_win():
    """Robots below the battery floor, without the skill or too weak never win."""
    base = random_fleet(11, 6, 20, tight=False)
    nearest = Robot(
        id="flat",
        position=base.tasks[0].position,
        speed=9.0,
        skills=frozenset(SKILLS),
        battery=19.9,
    )
    weak = Robot(
        id="weak",
        position=base.tasks[1].position,
        speed=9.0,
        skills=frozenset(SKILLS),
        max_payload=0.0,
    )
    fleet = Fleet((nearest, weak, *base.robots), base.tasks)
    result = run_synchronous(fleet, nx.complete_graph(fleet.n_robots), 3, wire.encode, wire.decode)
    assert result.allocation.paths["flat"] == ()
    assert all(
        fleet.tasks[fleet.task_index[t]].payload == 0 for t in result.allocation.paths["weak"]
    )
    for robot, path in result.allocation.paths.items():
        r = fleet.robot_index[robot]
        assert all(may_take(fleet, r, fleet.task_index[t]) for t in path)
    assert sum(len(p) for p in result.allocation.paths.values()) > 0
    assert (fleet.capability[0] == False).all() and NONE == -1  # noqa: E712


@SETTINGS
@given(cases, st.sampled_from(["standard", "retimed"]), st.integers(0, 2**31))
def test_no_bid_ever_beats_the_robots_ceiling(case, gain, order_seed):
    """``scoring.ceiling_bids`` is what ``RobotNode`` trusts to skip the rivals that can
    never outbid a winner, so no bid may exceed it: bundles grown one task at a time
    with random tasks held out of reach by others, both bid rules, every task's next
    bid checked before every insertion and every placed bid after."""
    seed, n_robots, n_tasks, _, limit = case
    fleet = random_fleet(seed, n_robots, n_tasks)
    ceilings = np.array([ceiling_bids(fleet, j) for j in range(fleet.n_tasks)]).T
    rng = np.random.default_rng(order_seed)
    for robot in range(fleet.n_robots):
        bidder = Bidder(fleet, robot, 1, gain)
        held = rng.random(fleet.n_tasks) < 0.3
        bidder.state.winning_bids[held] = 1e9  # out of reach: the bundle goes elsewhere
        bidder.state.winners[held] = (robot + 1) % fleet.n_robots
        capable = fleet.capability[robot]
        for size in range(1, limit + 1):
            bids = bidder._bids().bids
            assert np.all(bids[capable] <= ceilings[robot, capable] + 1e-9), f"seed={seed} {gain}"
            assert np.all(bids[~capable] == -np.inf), f"seed={seed}"
            bidder.bundle_limit = size
            if not bidder.build_bundle():
                break
        placed = ceilings[robot, bidder.bundle] + 1e-9
        assert np.all(np.array(bidder.bundle_bids) <= placed), f"seed={seed} {gain}"
