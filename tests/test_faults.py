"""Fault schedules: parsing, every error message, shapes, state over time, random schedules."""

from __future__ import annotations

import math
import re
from typing import Any

import numpy
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from consensus.errors import UsageError
from netsim.faults import (
    ALL_KINDS,
    RANDOM_KINDS,
    Cuts,
    Fault,
    FaultSchedule,
    FaultState,
    cuts_between,
    random_schedule,
    resolve_shape,
    state_at,
)

ROBOTS = ["r0", "r1", "r2", "r3", "r4"]


def schedule(*entries: dict[str, Any], robots: list[str] = ROBOTS) -> FaultSchedule:
    return FaultSchedule.from_config(list(entries), robots)


def both_ways(*pairs: tuple[str, str]) -> set[tuple[str, str]]:
    return set(pairs) | {(b, a) for a, b in pairs}


def reachable(cuts: Cuts, robots: list[str] = ROBOTS) -> set[tuple[str, str]]:
    return {(a, b) for a in robots for b in robots if a != b and not cuts.blocked(a, b)}


# --- parsing -------------------------------------------------------------------------


EVERY_KIND = [
    {"at": 5.0, "kind": "partition", "groups": [["r0", "r1", "r2"], ["r3", "r4"]]},
    {"at": 5.0, "kind": "partition", "shape": "bridge", "robot": "r2", "one_way": True},
    {"at": 6.0, "kind": "partition", "shape": "ring"},
    {"at": 8.0, "kind": "crash", "robot": "r3"},
    {"at": 9.0, "kind": "pause", "robot": "r1"},
    {"at": 10.0, "kind": "clock_skew", "robot": "r2", "rate": 0.001},
    {"at": 11.0, "kind": "loss_burst", "until": 14.0, "loss": 0.5, "robots": ["r0"]},
    {"at": 11.5, "kind": "loss_burst", "until": 14.0, "loss": 0.0, "links": [["r1", "r2"]]},
    {"at": 12.0, "kind": "flap", "src": "r0", "dst": "r4", "period": 0.5, "until": 16.0},
    {"at": 13.0, "kind": "resume", "robot": "r1"},
    {"at": 15.0, "kind": "restart", "robot": "r3"},
    {"at": 16.0, "kind": "lie", "robot": "r4", "lie": "grab", "until": 18.0},
    {"at": 20.0, "kind": "heal"},
]


def test_every_kind_round_trips_through_config() -> None:
    parsed = schedule(*EVERY_KIND)
    assert {f.kind for f in parsed.faults} == ALL_KINDS
    assert parsed.to_config() == EVERY_KIND
    assert FaultSchedule.from_config(parsed.to_config(), ROBOTS) == parsed


def test_faults_are_sorted_by_time_and_stable() -> None:
    parsed = schedule(
        {"at": 3, "kind": "crash", "robot": "r1"},
        {"at": 1, "kind": "crash", "robot": "r2"},
        {"at": 3, "kind": "restart", "robot": "r1"},
        {"at": 1, "kind": "crash", "robot": "r0"},
    )
    assert [(f.at, f.robot, f.kind) for f in parsed.faults] == [
        (1.0, "r2", "crash"),
        (1.0, "r0", "crash"),
        (3.0, "r1", "crash"),
        (3.0, "r1", "restart"),
    ]


PARTITION = {"at": 1, "kind": "partition"}
ERRORS = [
    (
        {"at": 0, "kind": "explode"},
        "faults[0].kind: expected one of clock_skew|crash|flap|heal|lie|loss_burst|partition|"
        "pause|restart|resume, got 'explode'",
    ),
    (
        {"at": 0},
        "faults[0].kind: expected one of clock_skew|crash|flap|heal|lie|loss_burst|"
        "partition|pause|restart|resume, got None",
    ),
    ("crash", "faults[0]: expected a table with at and kind, got 'crash'"),
    ({"at": 1, "kind": "crash", "robot": "r9"}, "faults[0].robot: unknown robot 'r9'"),
    ({"at": 1, "kind": "crash"}, "faults[0].robot: missing (required for kind 'crash')"),
    ({"kind": "heal"}, "faults[0].at: missing (required for kind 'heal')"),
    ({"at": -1, "kind": "heal"}, "faults[0].at: expected a finite number >= 0, got -1"),
    (
        {"at": 1, "kind": "heal", "robot": "r1"},
        "faults[0].robot: unknown key for kind 'heal' (expected only at and kind)",
    ),
    (
        {"at": 1, "kind": "crash", "robot": "r1", "until": 3},
        "faults[0].until: unknown key for kind 'crash' (expected robot)",
    ),
    ({**PARTITION}, "faults[0].groups: give exactly one of groups or shape"),
    (
        {**PARTITION, "groups": [["r0"]], "shape": "ring"},
        "faults[0].groups: give exactly one of groups or shape",
    ),
    (
        {**PARTITION, "groups": [["r0", "r1"]]},
        "faults[0].groups: expected at least two groups of robots, got [['r0', 'r1']]",
    ),
    ({**PARTITION, "groups": [["r0"], ["r9"]]}, "faults[0].groups[1][0]: unknown robot 'r9'"),
    (
        {**PARTITION, "groups": [["r0"], []]},
        "faults[0].groups[1]: expected a non-empty list of robot ids, got []",
    ),
    (
        {**PARTITION, "groups": [["r0", "r1"], ["r1"]]},
        "faults[0].groups: robot 'r1' is in two groups",
    ),
    (
        {**PARTITION, "groups": [["r0", "r0"], ["r1"]]},
        "faults[0].groups[0]: a robot is listed twice in ['r0', 'r0']",
    ),
    (
        {**PARTITION, "groups": [["r0"], ["r1"]], "robot": "r0"},
        "faults[0].robot: only used with a shape, not with groups",
    ),
    (
        {**PARTITION, "groups": [["r0"], ["r1"]], "one_way": 1},
        "faults[0].one_way: expected true or false, got 1",
    ),
    (
        {**PARTITION, "shape": "star"},
        "faults[0].shape: expected one of isolate_one|minority_majority|bridge|ring, got 'star'",
    ),
    (
        {**PARTITION, "shape": "ring", "one_way": True},
        "faults[0].one_way: not defined for shape 'ring'",
    ),
    (
        {**PARTITION, "shape": "ring", "robot": "r1"},
        "faults[0].robot: not defined for shape 'ring'",
    ),
    ({**PARTITION, "shape": "isolate_one", "robot": "r7"}, "faults[0].robot: unknown robot 'r7'"),
    (
        {"at": 1, "kind": "clock_skew", "robot": "r0", "rate": 1.5},
        "faults[0].rate: expected a drift rate in (-1, 1), got 1.5",
    ),
    (
        {"at": 1, "kind": "clock_skew", "robot": "r0", "rate": -1},
        "faults[0].rate: expected a finite number > -1, got -1",
    ),
    (
        {"at": 5, "kind": "loss_burst", "until": 5, "loss": 0.2},
        "faults[0].until: expected a time after at (5), got 5",
    ),
    (
        {"at": 5, "kind": "loss_burst", "loss": 0.2},
        "faults[0].until: missing (required for kind 'loss_burst')",
    ),
    (
        {"at": 5, "kind": "loss_burst", "until": 6, "loss": 2},
        "faults[0].loss: expected a probability in [0, 1], got 2",
    ),
    (
        {
            "at": 5,
            "kind": "loss_burst",
            "until": 6,
            "loss": 0.1,
            "robots": ["r0"],
            "links": [["r0", "r1"]],
        },
        "faults[0].links: give robots or links, not both",
    ),
    (
        {"at": 5, "kind": "loss_burst", "until": 6, "loss": 0.1, "links": [["r0"]]},
        "faults[0].links[0]: expected [src, dst] of two robots, got ['r0']",
    ),
    (
        {"at": 5, "kind": "loss_burst", "until": 6, "loss": 0.1, "robots": "r0"},
        "faults[0].robots: expected a non-empty list of robot ids, got 'r0'",
    ),
    (
        {"at": 1, "kind": "flap", "src": "r0", "dst": "r0", "period": 1},
        "faults[0].dst: expected a robot other than src 'r0'",
    ),
    (
        {"at": 1, "kind": "flap", "src": "r0", "dst": "r1", "period": 0},
        "faults[0].period: expected a finite number > 0, got 0",
    ),
    (
        {"at": 1, "kind": "flap", "src": "r0", "dst": "r1", "period": 1, "until": 0.5},
        "faults[0].until: expected a time after at (1), got 0.5",
    ),
    (
        {"at": 1, "kind": "lie", "robot": "r0", "lie": "boast"},
        "faults[0].lie: expected one of frame|from_the_future|grab, got 'boast'",
    ),
    ({"at": 1, "kind": "lie", "robot": "r0"}, "faults[0].lie: missing (required for kind 'lie')"),
    ({"at": 1, "kind": "lie", "robot": "r9", "lie": "grab"}, "faults[0].robot: unknown robot 'r9'"),
]


@pytest.mark.parametrize(("entry", "message"), ERRORS, ids=lambda v: str(v)[:50])
def test_every_config_error_names_the_field(entry: Any, message: str) -> None:
    with pytest.raises(UsageError, match=f"^{re.escape(message)}$"):
        FaultSchedule.from_config([entry], ROBOTS)


def test_errors_name_the_entry_index_and_shape_size() -> None:
    entries = [
        {"at": 1, "kind": "heal"},
        {"at": 2, "kind": "heal"},
        {"at": 3, "kind": "crash", "robot": "r9"},
    ]
    with pytest.raises(UsageError, match=r"^faults\[2\]\.robot: unknown robot 'r9'$"):
        FaultSchedule.from_config(entries, ROBOTS)
    with pytest.raises(UsageError, match="'ring' needs at least 4 robots, the scenario has 3"):
        FaultSchedule.from_config([{**PARTITION, "shape": "ring"}], ROBOTS[:3])


# --- partition shapes for five robots ------------------------------------------------


SHAPE_CASES = [
    ("isolate_one", None, (("r0",), ("r1", "r2", "r3", "r4"))),
    ("isolate_one", "r3", (("r3",), ("r0", "r1", "r2", "r4"))),
    ("minority_majority", None, (("r0", "r1"), ("r2", "r3", "r4"))),
    ("minority_majority", "r4", (("r0", "r4"), ("r1", "r2", "r3"))),
    ("bridge", None, (("r1", "r2"), ("r3", "r4"))),
    ("bridge", "r2", (("r0", "r1"), ("r3", "r4"))),
]


@pytest.mark.parametrize(("shape", "pivot", "groups"), SHAPE_CASES)
def test_shapes_resolve_to_groups_and_two_way_cuts(
    shape: str, pivot: str | None, groups: tuple[tuple[str, ...], ...]
) -> None:
    resolved, cuts = resolve_shape(shape, ROBOTS, pivot)
    assert resolved == groups
    assert cuts == {(a, b) for a in groups[0] for b in groups[1]} | {
        (b, a) for a in groups[0] for b in groups[1]
    }


def test_bridge_node_sees_both_halves_which_do_not_see_each_other() -> None:
    cuts = state_at(schedule({**PARTITION, "shape": "bridge", "robot": "r2"}), 1.0)
    assert not any(cuts.blocked("r2", r) or cuts.blocked(r, "r2") for r in ROBOTS if r != "r2")
    assert cuts.blocked("r0", "r3") and cuts.blocked("r4", "r1")
    assert not cuts.blocked("r0", "r1") and not cuts.blocked("r3", "r4")


def test_ring_leaves_each_robot_only_its_two_neighbours() -> None:
    cuts = state_at(schedule({**PARTITION, "shape": "ring"}), 1.0)
    ring = both_ways(("r0", "r1"), ("r1", "r2"), ("r2", "r3"), ("r3", "r4"), ("r4", "r0"))
    assert reachable(cuts) == ring


def test_minority_majority_leaves_a_strict_majority() -> None:
    for size in range(3, 9):
        robots = [f"r{i}" for i in range(size)]
        minority, majority = resolve_shape("minority_majority", robots)[0]
        assert len(majority) > size / 2 and len(minority) >= 1
        assert sorted(minority + majority) == sorted(robots)


def test_one_way_cuts_only_from_earlier_to_later_groups() -> None:
    groups = [["r0", "r1"], ["r2"], ["r3"]]
    cuts = state_at(schedule({**PARTITION, "groups": groups, "one_way": True}), 1.0)
    assert cuts.blocked("r0", "r2") and cuts.blocked("r1", "r3") and cuts.blocked("r2", "r3")
    assert (
        not cuts.blocked("r2", "r0")
        and not cuts.blocked("r3", "r1")
        and not cuts.blocked("r3", "r2")
    )
    assert not cuts.blocked("r4", "r0") and not cuts.blocked("r0", "r4")  # r4 is in no group
    assert cuts.partition_cuts == cuts_between(groups, one_way=True)


def test_one_way_shape_cuts_minority_to_majority_only() -> None:
    cuts = state_at(
        schedule({**PARTITION, "shape": "isolate_one", "robot": "r1", "one_way": True}), 1
    )
    assert all(cuts.blocked("r1", r) and not cuts.blocked(r, "r1") for r in ROBOTS if r != "r1")


# --- state over time -----------------------------------------------------------------


def test_partitions_add_up_until_a_heal() -> None:
    plan = schedule(
        {**PARTITION, "at": 5, "shape": "isolate_one", "robot": "r0"},
        {**PARTITION, "at": 7, "shape": "isolate_one", "robot": "r4"},
        {"at": 20, "kind": "heal"},
    )
    assert not state_at(plan, 4.99).blocked("r0", "r1")
    assert state_at(plan, 5.0).blocked("r0", "r1") and not state_at(plan, 5.0).blocked("r4", "r3")
    assert state_at(plan, 19.9).blocked("r0", "r1") and state_at(plan, 19.9).blocked("r4", "r3")
    assert reachable(state_at(plan, 20.0)) == reachable(Cuts())


def test_crash_restart_pause_resume() -> None:
    plan = schedule(
        {"at": 1, "kind": "pause", "robot": "r1"},
        {"at": 2, "kind": "crash", "robot": "r1"},
        {"at": 3, "kind": "pause", "robot": "r1"},
        {"at": 4, "kind": "restart", "robot": "r1"},
        {"at": 5, "kind": "pause", "robot": "r2"},
        {"at": 6, "kind": "resume", "robot": "r2"},
    )
    seen = [(state_at(plan, t).is_down("r1"), state_at(plan, t).is_paused("r1")) for t in range(6)]
    assert seen == [
        (False, False),
        (False, True),
        (True, False),
        (True, False),
        (False, False),
        (False, False),
    ]
    assert state_at(plan, 5.5).paused == {"r2"} and state_at(plan, 6).paused == frozenset()


def test_clock_skew_sets_a_rate_per_robot() -> None:
    plan = schedule(
        {"at": 1, "kind": "clock_skew", "robot": "r1", "rate": 0.001},
        {"at": 2, "kind": "clock_skew", "robot": "r1", "rate": -0.002},
    )
    assert state_at(plan, 0.5).clock_rate("r1") == 1.0
    assert state_at(plan, 1.5).clock_rate("r1") == pytest.approx(1.001)
    assert state_at(plan, 2.5).clock_rate("r1") == pytest.approx(0.998)
    assert state_at(plan, 2.5).clock_rate("r0") == 1.0


def test_loss_bursts_are_scoped_timed_and_combine_independently() -> None:
    plan = schedule(
        {"at": 1, "kind": "loss_burst", "until": 3, "loss": 0.5},
        {"at": 2, "kind": "loss_burst", "until": 4, "loss": 0.2, "robots": ["r1"]},
        {"at": 2, "kind": "loss_burst", "until": 4, "loss": 0.9, "links": [["r3", "r4"]]},
    )
    assert state_at(plan, 0.9).extra_loss("r0", "r1") == 0.0
    assert state_at(plan, 1.0).extra_loss("r0", "r1") == 0.5
    assert state_at(plan, 2.5).extra_loss("r0", "r1") == pytest.approx(1 - 0.5 * 0.8)
    assert state_at(plan, 2.5).extra_loss("r1", "r2") == pytest.approx(1 - 0.5 * 0.8)
    assert state_at(plan, 3.0).extra_loss("r0", "r1") == pytest.approx(0.2)
    assert state_at(plan, 3.0).extra_loss("r0", "r2") == 0.0
    assert state_at(plan, 3.0).extra_loss("r3", "r4") == pytest.approx(0.9)
    assert state_at(plan, 3.0).extra_loss("r4", "r3") == 0.0
    assert state_at(plan, 4.0).extra_loss("r3", "r4") == 0.0


def test_flap_alternates_every_period_until_its_end() -> None:
    plan = schedule(
        {"at": 10, "kind": "flap", "src": "r0", "dst": "r1", "period": 0.5, "until": 12}
    )
    down = [
        state_at(plan, t).blocked("r0", "r1")
        for t in (9.9, 10.0, 10.4, 10.5, 10.9, 11.0, 11.7, 12.0)
    ]
    assert down == [False, True, True, False, False, True, False, False]
    assert state_at(plan, 10.2).blocked("r1", "r0") and not state_at(plan, 10.2).blocked("r0", "r2")


def test_one_way_flap_and_heal_stops_a_flap() -> None:
    plan = schedule(
        {"at": 0, "kind": "flap", "src": "r0", "dst": "r1", "period": 1, "one_way": True},
        {"at": 6.5, "kind": "heal"},
    )
    assert state_at(plan, 6.2).blocked("r0", "r1") and not state_at(plan, 6.2).blocked("r1", "r0")
    assert not state_at(plan, 8.2).blocked("r0", "r1")


def test_the_incremental_applier_matches_state_at_and_refuses_to_go_back() -> None:
    plan = schedule(*EVERY_KIND)
    state = FaultState()
    for fault in plan.faults:
        state.apply(fault)
        assert state.at(fault.at) == state_at(plan, fault.at)
    with pytest.raises(UsageError, match="before the last fault applied"):
        state.apply(Fault(at=1.0, kind="heal"))


# --- last_heal_at --------------------------------------------------------------------


LAST_HEAL = [
    ([], 0.0),
    ([{**PARTITION, "shape": "ring"}], math.inf),
    ([{**PARTITION, "shape": "ring"}, {"at": 9, "kind": "heal"}], 9.0),
    ([{"at": 3, "kind": "crash", "robot": "r1"}], 3.0),
    ([{"at": 3, "kind": "crash", "robot": "r1"}, {"at": 5, "kind": "restart", "robot": "r1"}], 5.0),
    ([{"at": 3, "kind": "restart", "robot": "r1"}], 0.0),
    ([{"at": 3, "kind": "pause", "robot": "r1"}], math.inf),
    ([{"at": 3, "kind": "loss_burst", "until": 7, "loss": 0.5}], 7.0),
    ([{"at": 3, "kind": "flap", "src": "r0", "dst": "r1", "period": 1}], math.inf),
    (
        [
            {"at": 3, "kind": "flap", "src": "r0", "dst": "r1", "period": 1, "until": 30},
            {"at": 4, "kind": "heal"},
        ],
        4.0,
    ),
    ([{"at": 3, "kind": "clock_skew", "robot": "r1", "rate": 0.001}], 3.0),
    ([{**PARTITION, "shape": "ring"}, {"at": 9, "kind": "heal"}, {"at": 12, "kind": "heal"}], 9.0),
]


@pytest.mark.parametrize(("entries", "expected"), LAST_HEAL, ids=lambda v: str(v)[:60])
def test_last_heal_at(entries: list[dict[str, Any]], expected: float) -> None:
    assert schedule(*entries).last_heal_at == expected


# --- random schedules ----------------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    size=st.integers(1, 8),
    horizon=st.floats(1.0, 500.0),
    max_faults=st.integers(0, 12),
)
def test_random_schedules_always_heal_by_heal_by(
    seed: int, size: int, horizon: float, max_faults: int
) -> None:
    robots = [f"r{i}" for i in range(size)]
    plan = random_schedule(robots, numpy.random.default_rng(seed), horizon, max_faults=max_faults)
    heal_by = 0.7 * horizon
    assert (
        len([f for f in plan.faults if f.kind in RANDOM_KINDS - {"clock_skew"}]) <= 2 * max_faults
    )
    assert plan.last_heal_at <= heal_by
    after = state_at(plan, heal_by)
    assert after.quiet and not after.down
    assert all(after.clock_rate(r) == 1.0 for r in robots)
    assert FaultSchedule.from_config(plan.to_config(), robots) == plan


def test_random_schedules_are_deterministic_and_use_only_the_kinds_asked() -> None:
    def draw(seed: int, **options: Any) -> FaultSchedule:
        return random_schedule(ROBOTS, numpy.random.default_rng(seed), 60.0, **options)

    assert draw(3) == draw(3)
    assert len({draw(seed) for seed in range(10)}) == 10
    kinds = {f.kind for seed in range(20) for f in draw(seed, kinds={"crash"}).faults}
    assert kinds == {"crash", "restart"}
    assert all(draw(seed, heal_by=10.0).last_heal_at <= 10.0 for seed in range(20))
    kinds = {f.kind for seed in range(50) for f in draw(seed, max_faults=10).faults}
    assert kinds == ALL_KINDS - {"lie"}, "lies only when asked"
    asked = RANDOM_KINDS | {"lie"}
    lies = [f for s in range(30) for f in draw(s, kinds=asked, max_faults=10).faults]
    assert {f.lie for f in lies if f.kind == "lie"} == {"grab", "frame", "from_the_future"}
    assert all(f.until is not None and f.until <= 42.0 for f in lies if f.kind == "lie")


RANDOM_ERRORS = [
    ({"horizon": 0.0}, "horizon: expected a finite number > 0, got 0.0"),
    ({"heal_by": 100.0}, "heal_by: expected at most the horizon (60), got 100"),
    ({"max_faults": -1}, "max_faults: expected an integer >= 0, got -1"),
    (
        {"kinds": {"heal"}},
        "kinds: expected a subset of clock_skew|crash|flap|lie|loss_burst|partition|pause, "
        "got 'heal'",
    ),
]


@pytest.mark.parametrize(("options", "message"), RANDOM_ERRORS, ids=lambda v: str(v)[:40])
def test_random_schedule_errors(options: dict[str, Any], message: str) -> None:
    arguments: dict[str, Any] = {"horizon": 60.0, **options}
    horizon = arguments.pop("horizon")
    with pytest.raises(UsageError, match=f"^{re.escape(message)}$"):
        random_schedule(ROBOTS, numpy.random.default_rng(0), horizon, **arguments)


def test_a_lone_robot_gets_no_partitions_or_flaps() -> None:
    kinds = {
        f.kind
        for s in range(30)
        for f in random_schedule(["r0"], numpy.random.default_rng(s), 9).faults
    }
    assert kinds and not kinds & {"partition", "flap", "heal"}


def test_a_directly_built_fault_checks_its_kind_and_time() -> None:
    with pytest.raises(UsageError, match=r"^fault\.kind: expected one of .*, got 'explode'$"):
        Fault(at=1.0, kind="explode")
    with pytest.raises(UsageError, match=r"^fault\.at: expected a finite number >= 0, got -2$"):
        Fault(at=-2, kind="heal")


def test_a_lie_is_in_force_from_at_to_until_whatever_the_heals():
    """One lie per robot at a time (the later replaces the earlier), untouched by a
    heal, and no network fault: ``quiet`` ignores it, but ``last_heal_at`` counts its
    end as a change."""
    plan = schedule(
        {"at": 2.0, "kind": "lie", "robot": "r1", "lie": "grab", "until": 9.0},
        {"at": 3.0, "kind": "heal"},
        {"at": 4.0, "kind": "lie", "robot": "r1", "lie": "frame"},
        {"at": 5.0, "kind": "lie", "robot": "r2", "lie": "from_the_future", "until": 6.0},
    )
    told = {t: (state_at(plan, t).lie_of("r1"), state_at(plan, t).lie_of("r2")) for t in range(8)}
    assert told[1] == (None, None) and told[2] == told[3] == ("grab", None)
    assert told[4] == ("frame", None) and told[5] == ("frame", "from_the_future")
    assert told[6] == told[7] == ("frame", None)
    assert state_at(plan, 5.0).quiet
    assert plan.last_heal_at == 6.0
