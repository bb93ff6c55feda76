"""The deterministic simulator and asynchronous CBBA (netsim issue, requirement 6).

Property tests draw a fleet, a graph and a random fault schedule from seeds
(loss up to 50 %, delay up to 1 s, duplicates, reordering, corruption,
partitions, crashes, pauses and clock skew, all lifted by ``heal_by``), run
the simulator to ``heal_by + SETTLE_BOUND_S`` and check:

* after every event: bundles within the limit, only capable robots hold
  tasks, every path is feasible, each robot's bundle is exactly the tasks it
  believes it wins (the per-step invariants of CBBA);
* at the end: converged (quiet and agreed), so all live connected robots hold
  one winners table; the allocation is conflict-free; every message is
  accounted for; small cases score >= 0.5 x the exact optimum.

The stated bound: SETTLE_BOUND_S = 30 virtual seconds after the last heal.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections import Counter
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import stats

from consensus.allocation import Allocation
from consensus.async_cbba import AsyncBidder, AsyncConfig, Output, destination
from consensus.cbba import NONE, RESET, UPDATE, Bidder, BidState, apply_actions, resolve
from consensus.cbba_fast import consensus, new_board, sent_of
from consensus.errors import UsageError
from consensus.fleet import Fleet, Robot, Task
from consensus.messages import BidTable
from consensus.robot import NodeConfig
from experiments.baselines import optimal
from netsim.faults import FaultSchedule, random_schedule
from netsim.links import LinkModel
from netsim.sim import SimConfig, Simulator, first_instant
from netsim.topology import (
    HOLDOFF_CAP_S,
    RepairRotation,
    build_graph,
    failure_timeout_for,
    holdoff_for,
    in_range,
)
from swarm import wire
from swarm.scenario import load
from swarm.simulate import simulator
from tests.fleets import random_fleet, random_graph
from tests.reference import assert_bidder_invariants, may_take, rescore
from tests.test_cbba_properties import windowless

SETTLE_BOUND_S = 30.0
HEAL_BY_S = 20.0
CONNECTED_KINDS = ("full", "line", "ring", "grid", "edges")


def per_step_invariants(limit):
    def observe(sim: Simulator) -> None:
        for core in sim.robots:
            if core is None:
                continue
            where = f"t={sim.now:.3f} robot {core.robot}"
            assert_bidder_invariants(sim.fleet, core.bidder, limit, where)

    return observe


def run(seed, n_robots, n_tasks, kind, limit, link, faults, until, observe=True, **config):
    fleet = random_fleet(seed, n_robots, n_tasks, tight=False)
    graph = random_graph(seed, kind, fleet)
    sim = Simulator(
        fleet,
        graph,
        limit,
        wire.encode,
        wire.decode,
        seed=seed,
        link=link,
        faults=faults,
        config=SimConfig(until=until, **config),
        observer=per_step_invariants(limit) if observe else None,
    )
    return fleet, graph, sim.run()


def accounted(traffic) -> bool:
    copies = traffic.sent - sum(
        traffic.dropped[r] for r in ("partition", "loss", "burst", "loss_burst")
    )
    copies += traffic.duplicated
    after = traffic.delivered + traffic.dropped["down"] + traffic.dropped["malformed"]
    return copies == after + traffic.in_flight


links = st.builds(
    lambda loss, mean, dup, reorder, corrupt: LinkModel.from_config(
        {
            "latency_ms": {"dist": "uniform", "low": 0.0, "high": 2 * mean},
            "loss": loss,
            "duplicate": dup,
            "reorder": reorder,
            "corrupt": corrupt,
        }
    ),
    st.floats(0.0, 0.5),
    st.floats(1.0, 500.0),
    st.floats(0.0, 0.1),
    st.floats(0.0, 0.2),
    st.floats(0.0, 0.05),
)


def fleets(max_robots: int, max_tasks: int) -> st.SearchStrategy:
    """(seed, robots, tasks, graph kind, bundle limit) on connected graphs."""
    return st.tuples(
        st.integers(0, 2**31),
        st.integers(2, max_robots),
        st.integers(1, max_tasks),
        st.sampled_from(CONNECTED_KINDS),
        st.integers(1, 3),
    )


cases = fleets(6, 10)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases, links)
def test_after_the_last_heal_live_robots_agree_conflict_free(case, link):
    agree_after_the_last_heal(case, link)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases, links, st.integers(1, 3))
def test_repairs_sent_to_a_few_neighbours_in_turn_still_agree(case, link, fanout):
    """``AsyncConfig.repair_fanout``: a periodic rebroadcast reaches only ``fanout``
    neighbours, in turn, so a link carries one every ``ceil(d / fanout)`` periods;
    relayed news repairs every loss within the bound, with the detector dimensioned
    for it (``detector_for``)."""
    agree_after_the_last_heal(case, link, fanout)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(fleets(8, 10).map(lambda case: (*case[:3], "full", case[4])), links, st.integers(1, 3))
def test_narrow_relays_on_a_full_mesh_still_agree(case, link, fanout):
    """``AsyncConfig.narrow_relays`` (the live agents' full mesh): relayed news goes only
    to the winners it names and the repair rotation; every loss is still repaired --
    by the rotation, which reaches each neighbour every ``ceil(d / fanout)`` periods --
    within the bound, through crashes, partitions and heals."""
    agree_after_the_last_heal(case, link, fanout, narrow=True)


def test_a_relayed_change_names_only_its_new_winners():
    """Robot 0 of three hears robot 1 win a task robot 0 cannot do: that change is news
    for robot 1 alone (robot 0 acknowledges its bid) -- ``named`` is (1,).  Losing a
    task of its own is news for everyone: ``named`` None, a full broadcast."""
    robots = [
        Robot(id=f"r{i}", position=(float(i), 0.0), speed=1.0, skills=frozenset(skills))
        for i, skills in enumerate(("b", "ab", "ab"))
    ]
    tasks = [
        Task(
            id=f"t{j}",
            position=(5.0, 0.0),
            skill=skill,
            value=10.0,
            discount=0.0,
            earliest=0.0,
            latest=100.0,
            duration=1.0,
        )
        for j, skill in enumerate("ab")
    ]
    fleet = Fleet(robots, tasks)
    config = AsyncConfig(narrow_relays=True, repair_fanout=1)
    me = AsyncBidder(fleet, 0, 2, 0.0, config=config, known=np.ones(2, dtype=bool))
    first = me.on_start(0.0)
    assert first.named is None and me.bidder.bundle == [1], "a first bundle: everyone"

    def from_robot_1(bids: tuple[float, float], winners: tuple[int, int], t: float) -> BidTable:
        return BidTable(sender=1, winning_bids=bids, winners=winners, timestamps=(0.0, t, 0.0))

    relayed = me.on_messages([from_robot_1((50.0, 0.0), (1, NONE), 1.0)], 1.0)
    assert relayed.broadcast is not None and relayed.named == (1,)
    lost = me.on_messages([from_robot_1((50.0, 99.0), (1, 1), 2.0)], 2.0)
    assert me.bidder.bundle == [] and lost.broadcast is not None and lost.named is None
    plain = AsyncBidder(fleet, 0, 2, 0.0, config=AsyncConfig(), known=np.ones(2, dtype=bool))
    plain.on_start(0.0)
    assert plain.on_messages([from_robot_1((50.0, 0.0), (1, NONE), 1.0)], 1.0).named is None


def test_where_one_table_goes_after_several_outputs():
    """``destination``: a repair only if all were; narrowed to the union of what the
    changes name unless one of them goes to everyone."""
    table = BidTable(sender=0, winning_bids=(1.0,), winners=(0,), timestamps=(1.0,))
    repair, full = Output(broadcast=table, repair=True), Output(broadcast=table)
    one, two = Output(broadcast=table, named=(2,)), Output(broadcast=table, named=(1, 2))
    assert destination([repair, repair]) == (True, None)
    assert destination([repair, one, two]) == (False, (1, 2))
    assert destination([one, full, repair]) == (False, None)
    assert destination([]) == (False, None)


def detector_for(graph: nx.Graph, fanout: int | None) -> tuple[AsyncConfig, float]:
    """The failure detector dimensioned for ``graph`` (``failure_timeout_for``), and how
    much later it settles: twice the extra timeout -- a crash's detection, and the
    quiet window that defines convergence."""
    base = AsyncConfig()
    timeout = failure_timeout_for(graph, fanout, base.failure_timeout_s)
    config = AsyncConfig(repair_fanout=fanout, failure_timeout_s=timeout)
    return config, 2 * (timeout - base.failure_timeout_s)


def test_the_failure_timeout_grows_with_hops_and_fanout_turns():
    one_hop = AsyncConfig().failure_timeout_s
    assert failure_timeout_for(nx.complete_graph(6), None, one_hop) == one_hop
    assert failure_timeout_for(nx.path_graph(5), None, one_hop) == 4 * one_hop
    assert failure_timeout_for(nx.star_graph(6), 2, one_hop) == 2 * 3 * one_hop
    assert failure_timeout_for(nx.star_graph(6), 6, one_hop) == 2 * one_hop
    cut = nx.union(nx.path_graph(4), nx.path_graph(2), rename=("a", "b"))
    assert failure_timeout_for(cut, None, one_hop) == 3 * one_hop  # the widest part's
    assert failure_timeout_for(nx.empty_graph(3), 2, one_hop) == one_hop


def test_the_holdoff_grows_with_the_degree_beyond_a_twenty_robot_mesh():
    base = AsyncConfig().holdoff_s
    for graph in (nx.empty_graph(1), nx.path_graph(5), nx.complete_graph(20)):
        assert holdoff_for(graph, base) == base
    assert holdoff_for(nx.complete_graph(39), base) == pytest.approx(2 * base)
    assert holdoff_for(nx.complete_graph(100), base) == HOLDOFF_CAP_S
    assert holdoff_for(nx.complete_graph(100), 0.4) == 0.4, "never below the base"
    assert HOLDOFF_CAP_S < AsyncConfig().rebroadcast_s


def line_of_five(extra: str = "") -> str:
    robots = "".join(
        f'[[robots]]\nid = "r{i}"\nposition = [{10 * i}.0, 0.0]\nskills = ["s"]\nspeed = 1.0\n'
        for i in range(5)
    )
    tasks = "".join(
        f'[[tasks]]\nid = "t{j}"\nposition = [{7 * j}.0, 3.0]\nskill = "s"\nduration = 1.0\n'
        for j in range(6)
    )
    return (
        f"[scenario]\nseed = 1\nduration_s = 120.0\n[allocation]\nbundle_limit = 2\n{extra}\n"
        f'[network]\ntopology = "line"\nloss = 0.5\n{robots}{tasks}'
    )


def test_swarm_sim_sizes_the_detector_so_a_lossy_line_suspects_nobody(monkeypatch):
    """``swarm sim`` on a line of five at 50 % loss: news of the far end is relayed
    four times, and the one-hop timeout (what the scenario may still ask for)
    suspects live robots, re-auctioning their tasks; sized for the line, no one."""
    from consensus import async_cbba
    from swarm.scenario import loads
    from swarm.simulate import simulator

    suspicions = Counter()
    suspect = async_cbba.AsyncBidder._suspect

    def counted(self, robot):
        suspicions[self.robot, robot] += 1
        suspect(self, robot)

    monkeypatch.setattr(async_cbba.AsyncBidder, "_suspect", counted)
    one_hop = AsyncConfig().failure_timeout_s
    found = {}
    for extra, timeout in (("", 4 * one_hop), (f"failure_timeout_s = {one_hop}", one_hop)):
        suspicions.clear()
        for seed in range(12):
            sim = simulator(loads(line_of_five(extra)), seed=seed, config=SimConfig(until=120.0))
            assert sim.config.cbba.failure_timeout_s == timeout
            assert sim.run().converged, f"seed={seed} {extra!r}"
        found[timeout] = sum(suspicions.values())
    assert found[4 * one_hop] == 0, found
    assert found[one_hop] > 0, found  # the hazard is real: without it this test proves nothing


def agree_after_the_last_heal(case, link, fanout=None, narrow=False):
    seed, n_robots, n_tasks, kind, limit = case
    cbba, later = detector_for(
        random_graph(seed, kind, random_fleet(seed, n_robots, n_tasks, tight=False)), fanout
    )
    cbba = dataclasses.replace(cbba, narrow_relays=narrow)
    config = {"cbba": cbba}
    robots = [f"r{i}" for i in range(n_robots)]
    faults = random_schedule(robots, np.random.default_rng(seed), 2 * HEAL_BY_S, heal_by=HEAL_BY_S)
    until = faults.last_heal_at if math.isfinite(faults.last_heal_at) else HEAL_BY_S
    until = max(until, HEAL_BY_S) + SETTLE_BOUND_S + later
    fleet, graph, result = run(seed, n_robots, n_tasks, kind, limit, link, faults, until, **config)
    tag = f"seed={seed} case={case} faults={faults.to_config()} {config}"
    assert result.converged, tag
    assert result.converged_at_s is not None and result.converged_at_s <= until
    assert result.allocation.conflicts == (), tag
    assert accounted(result.traffic), tag
    for robot, path in result.allocation.paths.items():
        r = fleet.robot_index[robot]
        assert rescore(fleet, r, [fleet.task_index[t] for t in path]) is not None, tag


small = fleets(4, 7)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small, st.floats(0.0, 0.3))
def test_small_cases_score_at_least_half_the_optimum(case, loss):
    """Where the 50 % bound is a theorem: re-timed (true marginal) gains and no
    time windows (tests/test_cbba_properties.py gives the counterexamples)."""
    seed, n_robots, n_tasks, kind, limit = case
    link = LinkModel.from_config({"latency_ms": 50, "loss": loss})
    fleet = windowless(random_fleet(seed, n_robots, n_tasks, tight=False))
    graph = random_graph(seed, kind, fleet)
    config = SimConfig(until=30.0, gain="retimed")
    sim = Simulator(
        fleet, graph, limit, wire.encode, wire.decode, seed=seed, link=link, config=config
    )
    result = sim.run()
    assert result.converged, f"seed={seed}"
    best = Allocation.from_paths(fleet, optimal(fleet, limit)).score
    assert result.allocation.score >= 0.5 * best - 1e-9, f"seed={seed} {case}"


def test_same_seed_same_trace_different_seed_different_trace():
    faults = FaultSchedule.from_config(
        [
            {"at": 2.0, "kind": "partition", "groups": [["r0", "r1"], ["r2", "r3"]]},
            {"at": 6.0, "kind": "heal"},
        ],
        ["r0", "r1", "r2", "r3"],
    )
    link = LinkModel.from_config(
        {
            "latency_ms": {"dist": "normal", "mean": 30, "std": 10},
            "loss": 0.2,
            "duplicate": 0.05,
            "reorder": 0.1,
        }
    )
    digests = [run(7, 4, 8, "ring", 2, link, faults, 20.0)[2].trace_digest for _ in range(2)]
    other = Simulator(
        random_fleet(7, 4, 8, tight=False),
        random_graph(7, "ring", random_fleet(7, 4, 8)),
        2,
        wire.encode,
        wire.decode,
        seed=8,
        link=link,
        faults=faults,
        config=SimConfig(until=20.0),
    ).run()
    assert digests[0] == digests[1]
    assert other.trace_digest != digests[0]


def test_a_lossless_runs_trace_ends_with_its_outcome_so_seeds_that_differ_digest_apart():
    """CBBA alone on a lossless network records no drops, so its other events are the
    tasks alone; the closing ``sim_ended`` holds the outcome (the summary's values),
    and two seeds whose runs went otherwise get different digests (the fleet course:
    seeds 1 and 2 deliver 1160 and 1157 frames)."""
    scenario = load(Path(__file__).resolve().parents[1] / "experiments/scenarios/fleet-course.toml")
    config = SimConfig(until=scenario.duration_s)
    results = [simulator(scenario, seed=seed, config=config).run() for seed in (1, 2)]
    for result in results:
        assert not any(e["event"] == "message_dropped" for e in result.trace)
        *_, last = result.trace
        assert last["event"] == "sim_ended" and last["t"] == scenario.duration_s
        assert last["converged"] == result.converged
        assert last["converged_at_s"] == result.converged_at_s
        assert last["assignment"] == result.allocation.assignment
        assert last["messages"] == result.traffic.as_dict()
        assert not any(e["event"] == "applied_log" for e in result.trace)  # no ledger
    assert results[0].traffic.as_dict() != results[1].traffic.as_dict()
    assert results[0].trace[:-1] == results[1].trace[:-1]  # the tasks alone, as before
    assert results[0].trace_digest != results[1].trace_digest


def test_batched_receive_changes_timing_only_and_stays_deterministic():
    """``receive_s`` moves when robots read their buffers: traces differ between
    read quanta, never between runs of one; every run agrees and accounts."""
    link = LinkModel.from_config({"latency_ms": 20, "loss": 0.2, "duplicate": 0.05})
    faults = FaultSchedule.from_config(
        [{"at": 1.0, "kind": "pause", "robot": "r2"}, {"at": 3.0, "kind": "resume", "robot": "r2"}],
        [f"r{i}" for i in range(5)],
    )
    results = {
        receive_s: [run(4, 5, 9, "grid", 2, link, faults, 25.0, receive_s=receive_s)[2]]
        for receive_s in (None, 0.01, 0.1)
    }
    results[0.01].append(run(4, 5, 9, "grid", 2, link, faults, 25.0, receive_s=0.01)[2])
    digests = {receive_s: {r.trace_digest for r in rs} for receive_s, rs in results.items()}
    assert len(digests[0.01]) == 1, "same seed and quantum, same trace"
    assert len(set().union(*digests.values())) == 3, "each quantum times reads its own way"
    for rs in results.values():
        assert rs[0].converged and accounted(rs[0].traffic) and not rs[0].allocation.conflicts


def test_a_quiet_fleet_sends_each_repair_to_fanout_neighbours():
    """Full mesh of 8: once nothing changes, each robot's periodic rebroadcast goes to 2
    of its 7 neighbours, so the quiet traffic is 2/7 of what it was."""
    counts = {}
    for fanout in (None, 2):
        fleet = random_fleet(3, 8, 6, tight=False)
        config = SimConfig(until=30.0, cbba=AsyncConfig(repair_fanout=fanout))
        quiet = [None, None]

        def observe(sim, quiet=quiet):
            if quiet[0] is None and sim.now >= 10.0:
                quiet[0] = sim.traffic.sent
            quiet[1] = sim.traffic.sent

        graph = nx.complete_graph(8)
        sim = Simulator(
            fleet, graph, 2, wire.encode, wire.decode, seed=3, config=config, observer=observe
        )
        result = sim.run()
        assert result.converged and result.converged_at_s < 10.0
        assert result.allocation.conflicts == ()
        counts[fanout] = quiet[1] - quiet[0]
    assert counts[2] == pytest.approx(counts[None] * 2 / 7, rel=0.05), counts


@pytest.mark.parametrize("fanout", [1, 2, 3, 4])
def test_repairs_reach_every_neighbour_once_per_turn(fanout):
    """``ceil(d / fanout)`` rebroadcasts in a row reach every one of d neighbours, each
    of them ``fanout`` distinct neighbours, consecutive in neighbour order."""
    neighbours = ["a", "b", "c", "d", "e"]
    rotation = RepairRotation(fanout, np.random.default_rng(fanout))
    turns = math.ceil(len(neighbours) / fanout)
    for _ in range(20):
        picks = [rotation.targets(neighbours) for _ in range(turns)]
        assert {n for pick in picks for n in pick} == set(neighbours), picks
        for pick in picks:
            first = neighbours.index(pick[0])
            assert pick == [neighbours[(first + i) % 5] for i in range(fanout)]


def test_repairs_reach_all_neighbours_when_fanout_is_none_or_large():
    rng = np.random.default_rng(0)
    neighbours = ["a", "b", "c"]
    assert RepairRotation(None, rng).targets(neighbours) == neighbours
    assert RepairRotation(3, rng).targets(neighbours) == neighbours
    assert RepairRotation(1, rng).targets([]) == []
    with pytest.raises(UsageError):
        AsyncConfig(repair_fanout=0)


def test_tasks_of_one_instant_reach_each_robot_in_one_call():
    """As the live drivers announce them (``swarm.arrivals``): one ``on_tasks`` per
    robot per arrival instant, so the first broadcast bids on all of them."""
    from dataclasses import replace

    base = random_fleet(5, 3, 5, tight=False)
    arrivals = (0.0, 0.0, 2.0, 2.0, 2.0)
    tasks = tuple(replace(t, arrival=a) for t, a in zip(base.tasks, arrivals))
    fleet = Fleet(base.robots, tasks)
    calls: list[tuple[int, float, list[int]]] = []

    class Recording(AsyncBidder):
        def on_tasks(self, tasks, now):
            calls.append((self.robot, round(now, 6), list(tasks)))
            return super().on_tasks(tasks, now)

    def factory(sim, robot):
        return Recording(fleet, robot, 2, sim.local(robot), known=sim.arrived, sole_writer=True)

    graph = nx.complete_graph(3)
    Simulator(
        fleet, graph, 2, wire.encode, wire.decode, seed=1, core_factory=factory,
        config=SimConfig(until=3.0),
    ).run()  # fmt: skip
    late = sorted(c for c in calls if c[1] > 0)
    assert [(robot, tasks) for robot, _, tasks in late] == [(r, [2, 3, 4]) for r in range(3)]


def test_receive_s_must_be_positive():
    for bad in (0.0, -0.01, math.inf, math.nan):
        with pytest.raises(UsageError, match="receive_s"):
            SimConfig(receive_s=bad)


def test_until_must_be_finite():
    for bad in (math.inf, -math.inf, math.nan, -1.0):
        with pytest.raises(UsageError, match="until"):
            SimConfig(until=bad)


@pytest.mark.parametrize(
    "at", [0.0, 0.013, 0.5, 7.3, 59.99, 1e6 + 0.01, 1e17, 1e300, sys.float_info.max]
)
@pytest.mark.parametrize(("phase", "period"), [(0.0, 0.02), (0.037, 0.02), (0.01, 0.25)])
def test_first_instant_is_the_first_not_before_any_finite_arrival(at, phase, period):
    """Exactly the first instant for ordinary times (as the plain ``n += 1`` loop gave),
    and an answer rather than a hang where one instant is below the float spacing;
    None where no float instant can be named."""
    n = first_instant(phase, period, at)
    if n is None:
        assert not math.isfinite((at - phase) / period)
        return
    assert phase + n * period >= at
    if at < 1e15:
        assert phase + (n - 1) * period < at
        plain = math.ceil((at - phase) / period)
        while phase + plain * period < at:
            plain += 1
        assert n == plain


HEAVY_LINKS = {
    "lognormal-inf": {"latency_ms": {"dist": "lognormal", "mu": 1000.0, "sigma": 0.5}},
    "jitter-1e300": {"jitter_ms": 1e300},
    "pareto-0.01": {"latency_ms": {"dist": "pareto", "scale": 10, "shape": 0.01}},
    "lognormal-reorder": {
        "latency_ms": {"dist": "lognormal", "mu": 1000.0, "sigma": 0.5},
        "reorder": 0.5,
    },
}


@pytest.mark.parametrize("ledger", [False, True], ids=["cbba", "ledger"])
@pytest.mark.parametrize("receive_s", [0.02, None], ids=["batched", "per-frame"])
@pytest.mark.parametrize("table", HEAVY_LINKS.values(), ids=HEAVY_LINKS.keys())
def test_a_copy_arriving_past_the_horizon_is_in_flight_not_scheduled(table, receive_s, ledger):
    """Heavy-tailed delays (inf, or finite but astronomically late) neither crash nor
    hang the run: such a copy is counted in flight and every message is accounted for."""
    fleet = random_fleet(1, 2, 1, tight=False)
    config = SimConfig(until=10.0, receive_s=receive_s, ledger=NodeConfig() if ledger else None)
    sim = Simulator(
        fleet, nx.complete_graph(2), 1, wire.encode, wire.decode, seed=3,
        link=LinkModel.from_config(table), config=config,
    )  # fmt: skip
    traffic = sim.run().traffic
    assert traffic.sent > 0 and traffic.in_flight > 0
    assert accounted(traffic)
    assert all(at <= 10.0 for at, _, kind, _ in sim.heap if kind in ("deliver", "receive"))


@pytest.mark.parametrize("until", ["inf", "nan", "-1", "0", "1e400", "soon"])
def test_swarm_sim_refuses_an_until_that_is_not_a_positive_finite_time(until, capsys):
    """``--until inf`` ran forever; now it, like any non-positive or non-finite horizon,
    is argparse's error naming the flag (exit 2), before the scenario is read."""
    from swarm.cli import main

    with pytest.raises(SystemExit) as stopped:
        main(["sim", "experiments/scenarios/demo.toml", "--until", until])
    assert stopped.value.code == 2
    errors = capsys.readouterr().err.strip().splitlines()
    assert errors[-1].endswith(
        f"argument --until: expected a positive number of seconds, got {until!r}"
    )
    assert "Traceback" not in "".join(errors)


def test_swarm_sim_refuses_a_horizon_beyond_a_day(capsys):
    """``--until 1e12`` was accepted and never ended (the bug hunt): the robots tick
    through every virtual second.  Beyond a day it is refused, saying why."""
    from swarm.cli import main
    from swarm.simulate import MAX_UNTIL_S

    assert main(["sim", "experiments/scenarios/demo.toml", "--until", "1e12"]) == 2
    assert "--until: 1e+12 s is more than swarm sim runs (86400 s" in capsys.readouterr().err
    assert MAX_UNTIL_S == 86_400.0


def test_swarm_sim_refuses_a_horizon_streaming_more_tasks_than_it_can_hold(monkeypatch, capsys):
    """The warehouse's stream over ``--until 100000`` is 30,101 tasks, whose pairwise
    distances alone need 36 GB: refused in one line naming --until, before the fleet is
    built.  Shown at a lowered cap so the run it replaces stays small."""
    from swarm import simulate
    from swarm.cli import main

    monkeypatch.setattr(simulate, "MAX_TASKS", 100)
    code = main(["sim", "experiments/scenarios/warehouse.toml", "--until", "1000"])
    errors = capsys.readouterr().err.splitlines()
    assert code == 2 and len(errors) == 1, errors
    assert errors[0].startswith("swarm: --until: 1000 s streams 307 tasks at task_rate_per_s 0.3")
    assert errors[0].endswith("at most 100 (a distance for every pair of tasks), e.g. --until 317")
    assert main(["sim", "experiments/scenarios/demo.toml", "--until", "5"]) == 0


def test_delivered_delays_follow_the_configured_distribution():
    """KS test on one-way delays measured inside the simulator, in virtual time."""
    mu, sigma = math.log(40.0), 0.5
    link = LinkModel.from_config(
        {"latency_ms": {"dist": "lognormal", "mu": mu, "sigma": sigma}, "loss": 0.2}
    )
    fleet = random_fleet(1, 2, 3, tight=False)
    sim = Simulator(
        fleet,
        nx.complete_graph(2),
        1,
        wire.encode,
        wire.decode,
        seed=5,
        link=link,
        config=SimConfig(until=1500.0, measure_latency=True),
    )
    result = sim.run()
    delays_ms = np.array(result.traffic.latencies) * 1e3
    assert len(delays_ms) > 2000
    ks = stats.kstest(delays_ms, stats.lognorm(s=sigma, scale=math.exp(mu)).cdf)
    assert ks.pvalue > 0.001, ks
    offered = result.traffic.sent
    lost = result.traffic.dropped["loss"]
    ci = stats.binomtest(lost, offered, 0.2).proportion_ci(0.999)
    assert ci.low <= 0.2 <= ci.high, (lost, offered)
    wrong = stats.kstest(delays_ms, stats.norm(loc=40, scale=20).cdf)
    assert wrong.pvalue < 0.001, "the KS test must be able to tell distributions apart"


def test_crashed_robot_tasks_are_reauctioned():
    """A robot that dies holding tasks: survivors suspect it and take its tasks."""
    fleet = random_fleet(2, 4, 8, tight=False)  # r0 holds tasks others can also do
    faults = FaultSchedule.from_config(
        [{"at": 5.0, "kind": "crash", "robot": "r0"}], [r.id for r in fleet.robots]
    )
    before = Simulator(
        fleet,
        nx.complete_graph(4),
        3,
        wire.encode,
        wire.decode,
        seed=1,
        config=SimConfig(until=4.9),
    ).run()
    held = before.allocation.paths["r0"]
    assert held, "fixture: r0 should hold tasks before it crashes"
    after = Simulator(
        fleet,
        nx.complete_graph(4),
        3,
        wire.encode,
        wire.decode,
        seed=1,
        faults=faults,
        config=SimConfig(until=30.0),
    ).run()
    assert "r0" not in after.live and after.converged
    assert after.allocation.paths["r0"] == ()
    taken = {t for r, p in after.allocation.paths.items() for t in p}
    capable_elsewhere = [
        t for t in held if any(may_take(fleet, r, fleet.task_index[t]) for r in range(1, 4))
    ]
    assert capable_elsewhere, "fixture: some of r0's tasks must suit another robot"
    assert set(capable_elsewhere) & taken, "survivors must pick up r0's tasks"


def test_garbage_and_corruption_are_counted_never_fatal():
    link = LinkModel.from_config({"corrupt": 0.5, "latency_ms": 10})
    fleet, _, result = run(3, 3, 5, "full", 2, link, FaultSchedule(), 20.0)
    assert result.traffic.corrupted > 0
    assert result.traffic.dropped["malformed"] > 0
    assert accounted(result.traffic)
    assert result.converged


@pytest.mark.parametrize("receive_s", [None, 0.01, 0.25])
@pytest.mark.parametrize("kind", ["pause", "crash"])
def test_pause_and_crash_account_for_every_message(kind, receive_s):
    robots = ["r0", "r1", "r2"]
    second = {"pause": "resume", "crash": "restart"}[kind]
    faults = FaultSchedule.from_config(
        [{"at": 3.0, "kind": kind, "robot": "r1"}, {"at": 9.0, "kind": second, "robot": "r1"}],
        robots,
    )
    link = LinkModel.from_config({"latency_ms": 20, "loss": 0.1})
    _, _, result = run(9, 3, 6, "line", 2, link, faults, 25.0, receive_s=receive_s)
    assert accounted(result.traffic)
    assert result.traffic.dropped["down"] > 0 or kind == "pause"
    assert result.converged and set(result.live) == set(robots)


# -- the fast paths of the simulator's core give exactly the plain algorithm ---------
class PlainBidder(AsyncBidder):
    """Asynchronous CBBA as first written, without the fast paths of
    ``consensus.async_cbba`` (sparse, compiled Table 1, the memo of
    ``release_outbid`` + ``build_bundle``, memoised bids): ``Bidder.receive`` on
    every fresh table, a full rebuild after every handler."""

    def __init__(self, fleet, robot, bundle_limit, now, **kwargs):
        super().__init__(fleet, robot, bundle_limit, now, **kwargs)
        known = self.bidder.known
        self.bidder = Bidder(fleet, robot, bundle_limit, kwargs.get("gain", "standard"))
        self.bidder.known = known
        self.bidder.state.timestamps[robot] = now

    def on_message(self, msg, now, sender=""):
        return self.on_messages([msg], now)

    def on_messages(self, msgs, now):
        """``Bidder.receive`` on every fresh table of the batch, in order; then one
        full rebuild if any was received."""
        stamps, before, received = self.state.timestamps.copy(), self._fingerprint(), False
        self.changed = False
        for msg in msgs:
            received = self._receive_plain(msg) or received
        advanced = self.state.timestamps > stamps  # robots heard of anew in the batch
        self.heard_at[advanced], self.suspected[advanced] = now, False
        return self._after_change(now, before) if received else Output()

    def _receive_plain(self, msg):
        fleet = self.bidder.fleet
        if len(msg.winners) != fleet.n_tasks or len(msg.timestamps) != fleet.n_robots:
            return False
        k = msg.sender
        if k == self.robot or msg.timestamps[k] < self.state.timestamps[k]:
            return False
        same = msg.winners == tuple(self.state.winners.tolist()) and msg.winning_bids == tuple(
            self.state.winning_bids.tolist()
        )
        if same:
            np.maximum(self.state.timestamps, msg.timestamps, out=self.state.timestamps)
            return False
        self.bidder.known |= (np.asarray(msg.winners) != NONE) & ~self.closed
        self.bidder.receive(msg)
        return True

    def on_tick(self, now):
        before = self._fingerprint()
        silent = (now - self.heard_at > self.config.failure_timeout_s) & ~self.suspected
        silent[self.robot] = False
        for m in np.flatnonzero(silent):
            self._suspect(int(m))
        changed = self._after_change(now, before)
        if changed.broadcast is not None:
            return changed
        due = self.config.holdoff_s if self.pending else self.config.rebroadcast_s
        return self._broadcast(now) if now - self.last_broadcast >= due else Output()

    def _after_change(self, now, before):
        self.bidder.release_outbid()
        self.bidder.build_bundle()
        self.changed = self._fingerprint() != before
        if not self.changed:
            return Output()
        grew = not set(self.bidder.bundle) <= set(before[2])  # a new bid of its own
        if grew or now - self.last_broadcast >= self.config.holdoff_s:
            return self._broadcast(now)
        self.pending = True
        return Output()


def plain_cores(limit, gain="standard"):
    def make(sim, robot):
        return PlainBidder(
            sim.fleet,
            robot,
            limit,
            sim.local(robot),
            gain=gain,
            config=sim.config.cbba,
            known=sim.arrived,
        )

    return make


near = st.sampled_from([0.0, -0.0, 1.0, 1.0 + 4e-6, 1.0 - 4e-6, 1.0 + 2e-5, 2.5])
stamp = st.sampled_from([0.0, 1.0, 2.0, 2.0 + 1e-9])


@st.composite
def table1_cases(draw):
    n_robots, n_tasks = draw(st.integers(2, 5)), draw(st.integers(1, 12))
    receiver, sender = draw(
        st.lists(st.integers(0, n_robots - 1), min_size=2, max_size=2, unique=True)
    )

    def row(items, size):
        return draw(st.lists(items, min_size=size, max_size=size))

    winner = st.integers(-1, n_robots - 1)
    mine = BidState(
        np.array(row(near, n_tasks)),
        np.array(row(winner, n_tasks), dtype=np.int64),
        np.array(row(stamp, n_robots)),
    )
    msg = BidTable(
        sender=sender,
        winning_bids=tuple(row(near, n_tasks)),
        winners=tuple(row(winner, n_tasks)),
        timestamps=tuple(row(stamp, n_robots)),
    )
    if draw(st.booleans()):  # many cells equal, as between neighbours of a converging swarm
        keep = row(st.booleans(), n_tasks)
        mine.winners[keep] = np.array(msg.winners)[keep]
        mine.winning_bids[keep] = np.array(msg.winning_bids)[keep]
    return receiver, mine, msg


@settings(max_examples=800, deadline=None)
@given(table1_cases(), st.data())
def test_compiled_table1_is_exactly_resolve_and_apply(case, data):
    """The compiled merge against the plain rules, cell for cell and bit for bit: the
    same winners, bids and stamps as ``resolve`` + ``apply_actions``, except that
    nothing is done -- only stamps merged -- when the tables are equal in value (and
    only then); the tasks the table names become known unless closed, if a cell ran."""
    receiver, mine, msg = case
    n_tasks = len(msg.winners)
    rows = BidState(
        mine.winning_bids[None, :].copy(),
        mine.winners[None, :].copy(),
        mine.timestamps[None, :].copy(),
    )
    incoming = BidState.of(msg)
    apply_actions(rows, resolve(np.array([receiver]), rows, msg.sender, incoming), incoming)
    closed = np.array(data.draw(st.lists(st.booleans(), min_size=n_tasks, max_size=n_tasks)))
    known = np.zeros(n_tasks, dtype=bool)
    equal = msg.winners == tuple(mine.winners.tolist()) and msg.winning_bids == tuple(
        mine.winning_bids.tolist()
    )
    acted = consensus(receiver, mine, msg, known, closed)
    assert mine.winners.tolist() == rows.winners[0].tolist()
    assert mine.timestamps.tolist() == rows.timestamps[0].tolist()
    assert (acted is None) == equal
    if equal:  # nothing done: equal in value to what resolve copies (-0.0 over 0.0)
        assert mine.winning_bids.tolist() == rows.winning_bids[0].tolist() and not known.any()
    else:
        assert mine.winning_bids.tobytes() == rows.winning_bids[0].tobytes()
        assert known.tolist() == ((np.array(msg.winners) != NONE) & ~closed).tolist()


def test_the_compiled_kernels_are_built_from_the_current_source():
    """An edited ``.pyx`` runs only once rebuilt: a module older than its source is
    stale (reinstall: ``python3 -m pip install -e .``)."""
    from consensus.compiled import KERNELS

    for kernel in KERNELS:
        built = Path(kernel.__file__)
        source = built.parent / (kernel.__name__.rsplit(".", 1)[1] + ".pyx")
        assert built.suffix == ".so" and source.exists(), built
        assert built.stat().st_mtime >= source.stat().st_mtime, f"{built} is older than {source}"


def test_a_table_with_int_bids_merges_as_floats_and_compares_as_sent():
    """Ints are legal on the wire: one that survives as a float is that float (an
    equal table still does nothing); one that does not differs from every float of
    ours, so its cell runs -- and Table 1 sees the float it converts to."""
    big = 2**53 + 1  # float(big) == 2**53
    mine = BidState(np.array([3.0, float(2**53)]), np.array([1, 1]), np.array([0.0, 0.0]))
    known, closed = np.zeros(2, dtype=bool), np.zeros(2, dtype=bool)
    same = BidTable(sender=0, winning_bids=(3, float(2**53)), winners=(1, 1), timestamps=(0, 1))
    assert consensus(1, mine, same, known, closed) is None
    assert mine.timestamps.tolist() == [0.0, 1.0] and not known.any()
    inexact = BidTable(sender=0, winning_bids=(3.0, big), winners=(1, 0), timestamps=(2.0, 0.0))
    assert consensus(1, mine, inexact, known, closed) is True  # a tie the sender's index wins
    assert mine.winners.tolist() == [1, 0] and mine.winning_bids.tolist() == [3.0, float(2**53)]
    assert mine.timestamps.tolist() == [2.0, 1.0] and known.tolist() == [True, True]


def test_a_batch_step_skips_what_merge_would_not_read_and_hears_advanced_stamps():
    """``Board.step``, one table of a batch: -4 and nothing touched for our own table,
    a stale one (older than what we hold from its sender) and one of another
    catalogue; otherwise ``merge``, with every robot whose stamp advanced heard at
    ``now`` and cleared of suspicion; ``before`` gives the batch's start whatever
    the tables changed."""
    mine = BidState(np.array([1.0, 0.0]), np.array([0, -1]), np.array([5.0, 3.0, 1.0]))
    known, closed = np.zeros(2, dtype=bool), np.zeros(2, dtype=bool)
    heard_at, suspected = np.zeros(3), np.array([False, True, True])
    board = new_board()
    board.take(mine.winners, mine.winning_bids, mine.timestamps, known, closed, heard_at, suspected)
    board.begin()
    start = (mine.winning_bids.tobytes(), mine.winners.tobytes())

    def table(sender, bids, winners, stamps):
        return sent_of(
            BidTable(sender=sender, winning_bids=bids, winners=winners, timestamps=stamps)
        )

    skipped = (
        table(0, (2.0, 2.0), (0, 0), (9.0, 9.0, 9.0)),  # our own
        table(1, (2.0, 2.0), (1, 1), (9.0, 2.0, 9.0)),  # stale: 2.0 < 3.0 from robot 1
        table(2, (2.0,), (2,), (9.0, 9.0, 9.0)),  # another catalogue
    )
    for sent in skipped:
        assert board.step(0, sent, 7.0) == -4
    assert mine.timestamps.tolist() == [5.0, 3.0, 1.0] and not heard_at.any() and not known.any()
    assert board.step(0, table(2, (1.0, 4.0), (0, 2), (5.0, 3.0, 2.0)), 7.0) == 1
    assert mine.winners.tolist() == [0, 2] and mine.winning_bids.tolist() == [1.0, 4.0]
    assert heard_at.tolist() == [0.0, 0.0, 7.0] and suspected.tolist() == [False, True, False]
    assert known.tolist() == [True, True] and board.before() == start
    board.begin()
    assert board.before() == (mine.winning_bids.tobytes(), mine.winners.tobytes())


def test_every_table1_cell_compiled_matches_the_table():
    """Row by row: each (sender category, receiver category, conditions) of Table 1,
    one task at a time through the compiled merge, against ``resolve``'s action."""
    receiver, sender, third, fourth = 0, 1, 2, 3
    winners = {"sender": sender, "receiver": receiver, "other": third, "none": NONE}
    for s_cat, z_k in winners.items():
        for r_cat in ("receiver", "sender", "same_other", "different_other", "none"):
            z_i = {
                "receiver": receiver,
                "sender": sender,
                "none": NONE,
                "same_other": z_k if s_cat == "other" else third,
                "different_other": fourth,
            }[r_cat]
            if r_cat == "different_other" and s_cat != "other":
                continue
            for y_k, y_i in ((2.0, 1.0), (1.0, 2.0)):
                for s_k in ([0.0, 0.0, 2.0, 2.0], [0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]):
                    s_i = [0.0, 0.0, 1.0, 1.0]
                    mine = BidState(np.array([y_i]), np.array([z_i]), np.array(s_i))
                    msg = BidState(np.array([y_k]), np.array([z_k]), np.array(s_k))
                    rows = BidState(
                        mine.winning_bids[None].copy(),
                        mine.winners[None].copy(),
                        mine.timestamps[None].copy(),
                    )
                    action = resolve(np.array([receiver]), rows, sender, msg)
                    apply_actions(rows, action, msg)
                    table = BidTable(
                        sender=sender, winning_bids=(y_k,), winners=(z_k,), timestamps=tuple(s_k)
                    )
                    none = np.zeros(1, dtype=bool)
                    acted = consensus(receiver, mine, table, none, none.copy())
                    cell = (s_cat, r_cat, y_k, y_i, s_k)
                    assert (mine.winners[0], mine.winning_bids[0]) == (
                        rows.winners[0, 0],
                        rows.winning_bids[0, 0],
                    ), cell
                    assert acted == (action[0, 0] in (UPDATE, RESET)), cell


@pytest.mark.parametrize("receive_s", [None, SimConfig().receive_s, 0.2])
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_the_fast_core_gives_the_plain_cores_trace(seed, receive_s):
    """Same seed, same everything: fast paths change the cost, never a decision."""
    rng = np.random.default_rng(seed)
    n_robots, n_tasks, limit = int(rng.integers(3, 8)), int(rng.integers(2, 14)), 1 + seed % 3
    robots = [f"r{i}" for i in range(n_robots)]
    faults = random_schedule(robots, np.random.default_rng(seed), 30.0, heal_by=15.0)
    link = LinkModel.from_config(
        {
            "latency_ms": {"dist": "uniform", "low": 0, "high": 150},
            "loss": 0.2,
            "duplicate": 0.05,
            "reorder": 0.1,
            "corrupt": 0.02,
        }
    )
    fleet = random_fleet(seed, n_robots, n_tasks, tight=False)
    graph = random_graph(seed, CONNECTED_KINDS[seed % len(CONNECTED_KINDS)], fleet)
    gain = "retimed" if seed % 2 else "standard"
    results = [
        Simulator(
            fleet,
            graph,
            limit,
            wire.encode,
            wire.decode,
            seed=seed,
            link=link,
            faults=faults,
            config=SimConfig(until=40.0, gain=gain, receive_s=receive_s),
            core_factory=factory,
        ).run()
        for factory in (None, plain_cores(limit, gain))
    ]
    fast, plain = results
    assert fast.trace_digest == plain.trace_digest, f"seed={seed} receive_s={receive_s}"
    assert fast.allocation.paths == plain.allocation.paths
    assert (fast.converged, fast.converged_at_s) == (plain.converged, plain.converged_at_s)
    assert fast.traffic.as_dict() == plain.traffic.as_dict()
    assert fast.events == plain.events


def test_the_fast_core_under_the_ledger_gives_the_plain_cores_trace(monkeypatch):
    """RobotNode edits its core's tables (claims, reopenings): the memo must see it."""
    from consensus import robot as robot_module
    from consensus.robot import NodeConfig
    from swarm.scenario import load
    from swarm.simulate import simulator

    scenario = load("experiments/scenarios/lossy-partition.toml")

    def digest():
        config = SimConfig(until=30.0, ledger=NodeConfig(), check=True)
        sim = simulator(scenario, seed=3, faults=scenario.faults, config=config)
        result = sim.run()
        return result.trace_digest, result.allocation.paths

    fast = digest()
    monkeypatch.setattr(robot_module, "AsyncBidder", PlainBidder)
    assert digest() == fast


odd_bid = st.sampled_from([0.0, -0.0, 0, 1, 2**53 + 1, 0.5, 3.0, 3.0 + 4e-6, 40.0])


@st.composite
def core_scripts(draw):
    """A fleet and a script of steps for one core: peers' tables (with int and -0.0
    bids, stale stamps), alone or in batches, ticks, task arrivals, and a claim
    closing a task."""
    seed, n_robots, n_tasks = (
        draw(st.integers(0, 999)),
        draw(st.integers(2, 4)),
        draw(st.integers(1, 6)),
    )
    steps = []
    for t in range(draw(st.integers(1, 25))):
        kind = draw(st.sampled_from(["table", "table", "table", "batch", "tick", "task", "close"]))
        if kind == "table":
            steps.append(("table", draw(tables(n_robots, n_tasks, t))))
        elif kind == "batch":  # what a robot's socket buffer holds when it reads it
            batch = draw(st.lists(tables(n_robots, n_tasks, t), min_size=0, max_size=4))
            steps.append(("batch", tuple(batch)))
        else:
            steps.append((kind, draw(st.integers(0, n_tasks - 1))))
    return seed, n_robots, n_tasks, steps


@st.composite
def tables(draw, n_robots, n_tasks, t):
    """A peer's table at step ``t``, with int and -0.0 bids and stale stamps."""
    sender = draw(st.integers(1, n_robots - 1))
    winners = draw(st.lists(st.integers(-1, n_robots - 1), min_size=n_tasks, max_size=n_tasks))
    bids = draw(st.lists(odd_bid, min_size=n_tasks, max_size=n_tasks))
    stamps = draw(
        st.lists(st.sampled_from([0.0, t / 4, t / 4 + 1.0]), min_size=n_robots, max_size=n_robots)
    )
    return BidTable(
        sender=sender,
        winning_bids=tuple(bids),
        winners=tuple(winners),
        timestamps=tuple(stamps),
    )


@settings(max_examples=300, deadline=None)
@given(core_scripts(), st.sampled_from(["standard", "retimed"]))
def test_the_fast_core_steps_exactly_like_the_plain_one(script, gain):
    seed, n_robots, n_tasks, steps = script
    fleet = random_fleet(seed, n_robots, n_tasks, tight=False)
    known = np.zeros(n_tasks, dtype=bool)
    known[0] = True
    cores = [kind(fleet, 0, 2, 0.0, gain=gain, known=known) for kind in (AsyncBidder, PlainBidder)]
    outs = [core.on_start(0.0) for core in cores]
    for n, (kind, arg) in enumerate(steps):
        now = 0.05 * (n + 1)
        for c, core in enumerate(cores):
            if kind == "table":
                outs[c] = core.on_message(arg, now)
            elif kind == "batch":
                outs[c] = core.on_messages(arg, now)
            elif kind == "tick":
                outs[c] = core.on_tick(now + 9.0 * (arg % 2))  # sometimes past the timeout
            elif kind == "task":
                outs[c] = core.on_task(arg, now)
            else:  # what RobotNode._leave_auction does to a claimed task
                core.bidder.known[arg], core.closed[arg] = False, True
                if arg in core.bidder.bundle:
                    core.state.winners[arg], core.state.winning_bids[arg] = NONE, 0.0
                    core.bidder.release_outbid()
        fast, plain = cores
        where = f"step {n} {kind}"
        assert fast.state.winners.tolist() == plain.state.winners.tolist(), where
        assert fast.state.winning_bids.tobytes() == plain.state.winning_bids.tobytes(), where
        assert fast.state.timestamps.tolist() == plain.state.timestamps.tolist(), where
        assert fast.bidder.known.tolist() == plain.bidder.known.tolist(), where
        assert (fast.bidder.bundle, fast.bidder.path) == (plain.bidder.bundle, plain.bidder.path)
        assert (fast.changed, fast.pending) == (plain.changed, plain.pending), where
        assert fast.heard_at.tolist() == plain.heard_at.tolist(), where
        assert fast.suspected.tolist() == plain.suspected.tolist(), where
        assert outs[0].broadcast == outs[1].broadcast, where


def test_a_batch_releases_after_each_table_as_bidder_receive_does():
    """Robot 0 holds [a, b]; one table outbids it on a, the next names a low bidder on
    b.  Released after the first (as ``Bidder.receive`` releases), b is free and the
    second's winner takes it (Table 1: sender / none, update) until robot 0's rebuild
    bids on b again; the plain core (``Bidder.receive`` per table) is the reference."""
    fleet = random_fleet(2, 3, 4, tight=False)
    known = np.ones(4, dtype=bool)
    cores = [kind(fleet, 0, 2, 0.0, known=known) for kind in (AsyncBidder, PlainBidder)]
    for core in cores:
        core.on_start(0.0)
    first, then = cores[0].bidder.bundle
    assert len(cores[0].bidder.bundle) == 2, "fixture: robot 0 holds two tasks"
    bids, winners = cores[0].state.winning_bids.tolist(), cores[0].state.winners.tolist()

    def table(sender, task, bid):
        row_bids, row_winners = list(bids), list(winners)
        row_bids[task], row_winners[task] = bid, sender
        return BidTable(
            sender=sender,
            winning_bids=tuple(row_bids),
            winners=tuple(row_winners),
            timestamps=(0.0, 1.0, 1.0),
        )

    batch = (table(1, first, bids[first] + 10.0), table(2, then, bids[then] / 2))
    for core in cores:
        core.on_messages(batch, 1.0)
    fast, plain = cores
    assert fast.state.winners.tolist() == plain.state.winners.tolist()
    assert fast.state.winners[first] == 1
    assert fast.state.winning_bids.tobytes() == plain.state.winning_bids.tobytes()
    assert (fast.bidder.bundle, fast.bidder.path) == (plain.bidder.bundle, plain.bidder.path)


@pytest.mark.parametrize(
    "configs",
    [
        [{"latency_ms": 20, "loss": 0.1}],
        [
            {"latency_ms": {"dist": "uniform", "low": 1, "high": 90}, "jitter_ms": 4, "loss": 0.2},
            {"latency_ms": {"dist": "normal", "mean": 30, "std": 9}, "duplicate": 0.2},
            {"latency_ms": 10, "corrupt": 0.3, "reorder": 0.2, "duplicate": 0.1},
            {"burst": {"p_good_bad": 0.1, "p_bad_good": 0.4}, "bandwidth_kbps": 300},
        ],
    ],
)
def test_link_uniform_blocks_give_the_scalar_stream(configs):
    """``Link`` serves its ``rng.random()`` draws from blocks; the fates must be those
    of one scalar call per draw, through model swaps and non-uniform draws."""
    from netsim.links import Link

    blocked, scalar = (Link(LinkModel(), np.random.default_rng(11)) for _ in range(2))
    fates = [[], []]
    for n in range(1200):
        model = LinkModel.from_config(configs[(n // 300) % len(configs)])
        for c, link in enumerate((blocked, scalar)):
            link.model = model
            link._blocks = link._blocks and c == 0  # the scalar twin never uses blocks
            fates[c].append(link.send(b"frame-%d" % n, n * 0.01, 0.3 if n % 7 == 0 else 0.0))
    assert fates[0] == fates[1]
    assert blocked._uniforms, "the twin under test must really draw in blocks"


def test_the_compiled_merge_refuses_sizes_or_winners_it_cannot_index():
    """The kernel reads without bounds checks, so it checks what it will index first."""
    mine = BidState(np.zeros(2), np.array([-1, -1]), np.zeros(2))
    flags = np.zeros(2, dtype=bool)
    good = BidTable(sender=1, winning_bids=(1.0, 0.0), winners=(1, -1), timestamps=(0.0, 1.0))
    for bad in (
        dataclasses.replace(good, winning_bids=(1.0,), winners=(1,)),  # fewer tasks
        dataclasses.replace(good, timestamps=(0.0, 1.0, 2.0)),  # another roster
    ):
        with pytest.raises(ValueError, match="disagree"):
            consensus(0, mine, bad, flags, flags.copy())
    forged = object.__new__(BidTable)  # past the field checks, as no peer can get
    for name, value in (("sender", 1), ("winning_bids", (1.0, 0.0)), ("winners", (5, -1))):
        object.__setattr__(forged, name, value)
    object.__setattr__(forged, "timestamps", (0.0, 1.0))
    with pytest.raises(ValueError, match="outside the roster"):
        consensus(0, mine, forged, flags, flags.copy())
    assert mine.winners.tolist() == [-1, -1] and consensus(0, mine, good, flags, flags) is True


@given(
    st.lists(st.tuples(st.floats(0, 50), st.floats(0, 50)), min_size=1, max_size=12),
    st.floats(0.1, 60),
)
def test_in_range_is_the_range_graphs_neighbourhood(positions, range_m):
    """``in_range`` (which live agents apply to moving robots) and the ``range`` graph
    (built once from the scenario) are one rule: within ``range_m``, inclusive."""
    graph = build_graph("range", positions, range_m=range_m)
    for robot in range(len(positions)):
        assert in_range(positions, robot, range_m) == sorted(graph[robot])


def test_a_run_collects_garbage_less_often_and_restores_the_collector():
    """``fewer_collections``: the first threshold is at least ``YOUNG_THRESHOLD`` inside,
    never lowered, and restored afterwards -- after an error too."""
    import gc

    from netsim.sim import YOUNG_THRESHOLD, fewer_collections

    before = gc.get_threshold()
    with fewer_collections():
        assert gc.get_threshold() == (max(before[0], YOUNG_THRESHOLD), *before[1:])
    assert gc.get_threshold() == before
    gc.set_threshold(50_000, *before[1:])
    try:
        with pytest.raises(RuntimeError), fewer_collections():
            assert gc.get_threshold()[0] == 50_000  # a higher threshold is kept
            raise RuntimeError("inside")
        assert gc.get_threshold()[0] == 50_000
    finally:
        gc.set_threshold(*before)
