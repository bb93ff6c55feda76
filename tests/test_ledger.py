"""The claim ledger's rules (DESIGN §3), command by command and reason by reason.

Every row of ``REJECTIONS`` builds a small history, applies one more command,
and checks the verdict *and* that a rejected command changed nothing but
``last_applied`` -- the no-op promise replicas rely on.  The lease arithmetic
is checked at its boundaries, and with the counter-example that shows why
per-clock drift must be converted with ``relative_drift``.
"""

from __future__ import annotations

import json
import math
from typing import Any

import pytest

from consensus.errors import PeerError, UsageError
from consensus.fleet import BATTERY_FLOOR, Robot, Task
from consensus.ledger import (
    NO_BUGS,
    Applied,
    Ledger,
    LedgerBugs,
    expiry_due,
    relative_drift,
    robot_may_execute,
)
from consensus.ledger_commands import (
    COMMANDS,
    AddTask,
    Claim,
    Complete,
    Expire,
    Join,
    Release,
    Renew,
    Renewals,
    RobotSpec,
    SetVoters,
    TaskSpec,
)
from consensus.messages import KIND_OF, BidTable
from swarm import wire


def task(tid: str, skill: str = "lift", payload: float = 0.0, **kw: Any) -> TaskSpec:
    fields = dict(position=(1.0, 2.0), value=10.0, discount=0.1, earliest=0.0, latest=60.0)
    fields.update(kw)
    return TaskSpec(id=tid, skill=skill, duration=5.0, payload=payload, **fields)


def robot(
    rid: str,
    skills: tuple[str, ...] = ("lift", "scan"),
    payload: float | None = 10.0,
    battery: float = 80.0,
    capacity: int = 2,
) -> RobotSpec:
    return RobotSpec(id=rid, skills=skills, max_payload=payload, battery=battery, capacity=capacity)


BASE = (
    AddTask(task=task("t1", payload=5.0)),
    AddTask(task=task("t2", skill="scan")),
    AddTask(task=task("t3")),
    Join(robot=robot("r1")),
    Join(robot=robot("r2", capacity=1)),
    Join(robot=robot("weak", battery=BATTERY_FLOOR - 0.5)),
    Join(robot=robot("small", payload=4.0)),
    Join(robot=robot("scanner", skills=("scan",))),
)
"""Indices 1..8.  Later commands in a row get indices 9, 10, ..."""


def claim(t: str, r: str) -> Claim:
    return Claim(task=t, robot=r, bid=1.0, at=0.0)


def complete(t: str, r: str, token: int) -> Complete:
    return Complete(task=t, robot=r, token=token, at=1.0)


def release(t: str, r: str, token: int) -> Release:
    return Release(task=t, robot=r, token=token, at=1.0)


def run(*commands: object, ledger: Ledger | None = None) -> tuple[Ledger, list[Applied]]:
    ledger = Ledger() if ledger is None else ledger
    start = ledger.last_applied
    return ledger, [ledger.apply(start + i, c) for i, c in enumerate(commands, 1)]


def without_index(state: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in state.items() if k != "last_applied"}


# (name, history after BASE, command, expected reason, expected token)
REJECTIONS = [
    ("add duplicate", [], AddTask(task=task("t1")), "duplicate task", None),
    ("add new", [], AddTask(task=task("t9")), "ok", None),
    ("claim ok: token is the index", [], claim("t1", "r1"), "ok", 9),
    ("claim unknown task", [], claim("nope", "r1"), "unknown task", None),
    ("claim unknown robot", [], claim("t1", "ghost"), "unknown robot", None),
    ("claim held task", [claim("t1", "r1")], claim("t1", "r2"), "task not open", None),
    ("claim own held task", [claim("t1", "r1")], claim("t1", "r1"), "task not open", None),
    ("claim done task", [claim("t1", "r1"), complete("t1", "r1", 9)], claim("t1", "r2"),
     "task not open", None),
    ("claim by expired robot", [Expire(robot="r1", at=5.0)], claim("t1", "r1"),
     "robot not live", None),
    ("claim without skill", [], claim("t1", "scanner"), "robot incapable", None),
    ("claim over payload", [], claim("t1", "small"), "robot incapable", None),
    ("claim payload at limit", [], claim("t3", "small"), "ok", 9),
    ("claim below battery floor", [], claim("t3", "weak"), "robot incapable", None),
    ("claim over capacity", [claim("t1", "r2")], claim("t2", "r2"), "over capacity", None),
    ("claim at capacity-1", [claim("t1", "r1")], claim("t2", "r1"), "ok", 10),
    ("complete ok", [claim("t1", "r1")], complete("t1", "r1", 9), "ok", 9),
    ("complete unknown task", [], complete("nope", "r1", 9), "unknown task", None),
    ("complete unknown robot", [claim("t1", "r1")], complete("t1", "ghost", 9),
     "unknown robot", None),
    ("complete twice", [claim("t1", "r1"), complete("t1", "r1", 9)], complete("t1", "r1", 9),
     "task done", None),
    ("complete open task", [], complete("t1", "r1", 1), "task not claimed", None),
    ("complete by non-holder", [claim("t1", "r1")], complete("t1", "r2", 9), "wrong robot", None),
    ("complete stale token", [claim("t1", "r1"), release("t1", "r1", 9), claim("t1", "r1")],
     complete("t1", "r1", 9), "stale token", None),
    ("complete after expiry", [claim("t1", "r1"), Expire(robot="r1", at=5.0)],
     complete("t1", "r1", 9), "task not claimed", None),
    ("complete after reassignment",
     [claim("t1", "r1"), Expire(robot="r1", at=5.0), claim("t1", "r2")],
     complete("t1", "r1", 9), "wrong robot", None),
    ("release ok", [claim("t1", "r1")], release("t1", "r1", 9), "ok", 9),
    ("release unknown task", [], release("nope", "r1", 9), "unknown task", None),
    ("release unknown robot", [claim("t1", "r1")], release("t1", "ghost", 9),
     "unknown robot", None),
    ("release done task", [claim("t1", "r1"), complete("t1", "r1", 9)], release("t1", "r1", 9),
     "task done", None),
    ("release open task", [], release("t1", "r1", 1), "task not claimed", None),
    ("release by non-holder", [claim("t1", "r1")], release("t1", "r2", 9), "wrong robot", None),
    ("release stale token", [claim("t1", "r1")], release("t1", "r1", 8), "stale token", None),
    ("renew ok", [], Renew(robot="r1", sent_at=1.0, lease_s=3.0), "ok", None),
    ("renew unknown robot", [], Renew(robot="ghost", sent_at=1.0, lease_s=3.0),
     "unknown robot", None),
    ("renew rejoins expired", [Expire(robot="r1", at=5.0)],
     Renew(robot="r1", sent_at=6.0, lease_s=3.0), "ok", None),
    ("renewals ok", [], Renewals(renewals=(Renew(robot="r1", sent_at=1.0, lease_s=3.0),)),
     "ok", None),
    ("renewals with a stranger", [],
     Renewals(renewals=(Renew(robot="ghost", sent_at=1.0, lease_s=3.0),
                        Renew(robot="r2", sent_at=1.0, lease_s=3.0))), "ok", None),
    ("expire ok", [], Expire(robot="r1", at=5.0), "ok", None),
    ("expire unknown robot", [], Expire(robot="ghost", at=5.0), "unknown robot", None),
    ("expire twice", [Expire(robot="r1", at=5.0)], Expire(robot="r1", at=6.0),
     "robot not live", None),
    ("join new", [], Join(robot=robot("r9")), "ok", None),
    ("join again", [], Join(robot=robot("r1", battery=50.0)), "ok", None),
    ("voters ok", [], SetVoters(voters=("r1", "r2"), learners=("small",)), "ok", None),
    ("voters unknown voter", [], SetVoters(voters=("ghost", "r1"), learners=()),
     "unknown robot", None),
    ("voters unknown learner", [], SetVoters(voters=("r1",), learners=("ghost",)),
     "unknown robot", None),
    ("voters expired voter", [Expire(robot="r2", at=1.0)],
     SetVoters(voters=("r1", "r2"), learners=()), "robot not live", None),
    ("expired learner is fine", [Expire(robot="r2", at=1.0)],
     SetVoters(voters=("r1",), learners=("r2",)), "ok", None),
    ("not a ledger command", [],
     BidTable(sender=0, winning_bids=(), winners=(), timestamps=(0.0,)),
     "not a ledger command", None),
]  # fmt: skip


@pytest.mark.parametrize(
    "history, command, reason, token",
    [row[1:] for row in REJECTIONS],
    ids=[row[0] for row in REJECTIONS],
)
def test_rule_table(history: list[object], command: object, reason: str, token: int | None):
    ledger, _ = run(*BASE, *history)
    before = ledger.to_state()
    index = ledger.last_applied + 1
    applied = ledger.apply(index, command)
    assert (applied.index, applied.reason, applied.token) == (index, reason, token)
    assert applied.accepted == (reason == "ok")
    assert applied.kind == KIND_OF[type(command)]
    if not applied.accepted:
        assert ledger.to_state() == {**before, "last_applied": index}, "a rejection changed state"
    else:
        assert without_index(ledger.to_state()) != without_index(before), "accepted, no effect"


def test_every_command_kind_has_a_row():
    kinds = {type(row[2]) for row in REJECTIONS}
    assert set(COMMANDS) <= kinds


def test_renewals_apply_each_renew_in_order_exactly_as_alone():
    """A batch is its Renews one by one: same state, and ``renewed`` names those
    accepted (a stranger's is refused inside an accepted batch)."""
    renews = (
        Renew(robot="r2", sent_at=4.0, lease_s=3.0),
        Renew(robot="ghost", sent_at=4.0, lease_s=3.0),
        Renew(robot="r1", sent_at=6.0, lease_s=2.0),
    )
    alone, _ = run(*BASE, Expire(robot="r1", at=5.0), *renews)
    batched, _ = run(*BASE, Expire(robot="r1", at=5.0))
    verdict = batched.apply(batched.last_applied + 1, Renewals(renewals=renews))
    assert verdict.accepted and verdict.renewed == ("r2", "r1")
    assert without_index(batched.to_state()) == without_index(alone.to_state())
    assert batched.lease_deadline("r1") == 8.0 and batched.is_live("r1")


@pytest.mark.parametrize(
    "renews, match",
    [((), "1 to"), ((Renew(robot="r1", sent_at=1.0, lease_s=3.0),) * 2, "one renewal per")],
)
def test_a_bad_renewals_batch_is_refused_on_construction(renews, match) -> None:
    with pytest.raises(UsageError, match=match):
        Renewals(renewals=renews)


def test_claim_grants_the_index_as_token_and_records_the_holder():
    ledger, applied = run(*BASE, claim("t1", "r1"), claim("t2", "r1"))
    assert [a.token for a in applied[-2:]] == [9, 10]
    assert ledger.holder("t1") == ("r1", 9) and ledger.holder("t2") == ("r1", 10)
    assert ledger.claims_of("r1") == (("t1", 9), ("t2", 10))
    assert ledger.open_tasks() == ("t3",)
    assert ledger.task_status("t1") == "claimed" and ledger.task_status("nope") is None


def test_complete_is_terminal_and_single():
    ledger, applied = run(*BASE, claim("t1", "r1"), complete("t1", "r1", 9))
    assert applied[-1].accepted and ledger.task_status("t1") == "done"
    assert ledger.holder("t1") is None and ledger.claims_of("r1") == ()
    assert "t1" not in ledger.open_tasks()
    _, later = run(claim("t1", "r2"), complete("t1", "r1", 9), ledger=ledger)
    assert [a.reason for a in later] == ["task not open", "task done"]


def test_release_reopens_and_a_new_claim_gets_a_larger_token():
    ledger, applied = run(*BASE, claim("t1", "r1"), release("t1", "r1", 9), claim("t1", "r2"))
    assert applied[-2].reopened == ("t1",) and applied[-1].token == 11
    assert ledger.holder("t1") == ("r2", 11)
    _, late = run(complete("t1", "r1", 9), ledger=ledger)
    assert late[0].reason == "wrong robot" and ledger.holder("t1") == ("r2", 11)


def test_expire_returns_every_claim_and_renew_rejoins():
    renew = Renew(robot="r1", sent_at=2.0, lease_s=3.0)
    ledger, applied = run(*BASE, renew, claim("t3", "r1"), claim("t1", "r1"))
    assert ledger.lease_deadline("r1") == 5.0
    _, (expired,) = run(Expire(robot="r1", at=9.0), ledger=ledger)
    assert expired.accepted and expired.reopened == ("t1", "t3")
    assert not ledger.is_live("r1") and ledger.claims_of("r1") == ()
    assert ledger.lease_deadline("r1") is None
    assert ledger.open_tasks() == ("t1", "t2", "t3")
    _, after = run(Renew(robot="r1", sent_at=10.0, lease_s=2.0), claim("t1", "r1"), ledger=ledger)
    assert all(a.accepted for a in after) and ledger.is_live("r1")
    assert ledger.lease_deadline("r1") == 12.0, "a rejoin starts a fresh lease"
    assert ledger.holder("t1") == ("r1", after[-1].token)


def test_renew_keeps_the_latest_deadline_while_live():
    early = Renew(robot="r1", sent_at=1.0, lease_s=3.0)
    late = Renew(robot="r1", sent_at=2.0, lease_s=5.0)
    ledger, _ = run(*BASE, late, early)  # reordered renewals must not shorten the lease
    assert ledger.lease_deadline("r1") == 7.0


def test_rejoin_updates_capabilities_but_keeps_claims():
    ledger, _ = run(*BASE, claim("t1", "r1"), Join(robot=robot("r1", battery=10.0)))
    assert ledger.claims_of("r1") == (("t1", 9),)
    assert ledger.robot_spec("r1") == robot("r1", battery=10.0)
    _, (refused,) = run(claim("t3", "r1"), ledger=ledger)
    assert refused.reason == "robot incapable"


def test_rejoin_after_expiry_makes_the_robot_live():
    ledger, _ = run(*BASE, Expire(robot="r1", at=1.0), Join(robot=robot("r1")))
    assert ledger.is_live("r1") and ledger.lease_deadline("r1") is None


def test_battery_floor_comes_from_the_fleet_rule():
    at_floor = robot("edge", battery=BATTERY_FLOOR)
    ledger, applied = run(*BASE, Join(robot=at_floor), claim("t3", "edge"))
    assert applied[-1].accepted
    assert ledger.robots() == ("edge", "r1", "r2", "scanner", "small", "weak")


def test_unlimited_payload_robot_takes_any_payload():
    heavy = task("heavy", payload=1e6)
    ledger, applied = run(*BASE, AddTask(task=heavy), Join(robot=robot("crane", payload=None)))
    _, (ok,) = run(claim("heavy", "crane"), ledger=ledger)
    assert ok.accepted and ledger.task_spec("heavy") == heavy


def test_set_voters_is_recorded():
    ledger, _ = run(*BASE, SetVoters(voters=("r1", "r2"), learners=("small", "weak")))
    assert ledger.voters() == ("r1", "r2") and ledger.learners() == ("small", "weak")


@pytest.mark.parametrize("bad", [0, 8, -1, True, 9.0])
def test_index_must_increase(bad: object):
    ledger, _ = run(*BASE)
    with pytest.raises(UsageError, match="last_applied"):
        ledger.apply(bad, claim("t1", "r1"))  # type: ignore[arg-type]
    assert ledger.last_applied == 8 and ledger.holder("t1") is None


def test_index_gaps_are_allowed():
    ledger = Ledger()
    ledger.apply(3, Join(robot=robot("r1")))
    ledger.apply(10, AddTask(task=task("t1")))
    assert ledger.apply(42, claim("t1", "r1")).token == 42 and ledger.last_applied == 42


def test_apply_encoded_decodes_with_the_wire_codec_and_rejects_junk():
    ledger, _ = run(*BASE)
    ok = ledger.apply_encoded(9, wire.encode(claim("t1", "r1")), wire.decode)
    junk = ledger.apply_encoded(10, b"\x93garbage", wire.decode)
    assert (ok.accepted, ok.token) == (True, 9)
    assert (junk.accepted, junk.reason, junk.kind) == (False, "malformed command", "?")
    assert ledger.last_applied == 10 and ledger.holder("t1") == ("r1", 9)


def test_may_execute_needs_the_current_token_and_a_valid_lease():
    ledger, _ = run(*BASE, Renew(robot="r1", sent_at=100.0, lease_s=2.0), claim("t1", "r1"))
    assert ledger.may_execute("r1", "t1", 10, now_local=101.9)
    assert not ledger.may_execute("r1", "t1", 10, now_local=102.0), "deadline is exclusive"
    assert not ledger.may_execute("r1", "t1", 9, now_local=101.0), "stale token"
    assert not ledger.may_execute("r2", "t1", 10, now_local=101.0), "not the holder"
    run(Expire(robot="r1", at=0.0), ledger=ledger)
    assert not ledger.may_execute("r1", "t1", 10, now_local=100.5)


def test_robot_without_a_renewal_may_not_execute():
    ledger, _ = run(*BASE, claim("t1", "r1"))
    assert not ledger.may_execute("r1", "t1", 9, now_local=0.0)


# -- leases ---------------------------------------------------------------------


def test_robot_may_execute_is_strict():
    assert robot_may_execute(10.0, 5.0, 14.999)
    assert not robot_may_execute(10.0, 5.0, 15.0)


@pytest.mark.parametrize(
    "now, bugs, due",
    [
        (100.0 + 10 * 1.01 + 0.5, NO_BUGS, True),
        (100.0 + 10 * 1.01 + 0.499, NO_BUGS, False),
        (110.0, NO_BUGS, False),
        (110.0, LedgerBugs(expire_without_drift_margin=True), True),
        (109.99, LedgerBugs(expire_without_drift_margin=True), False),
    ],
)
def test_expiry_due_threshold(now: float, bugs: LedgerBugs, due: bool):
    assert expiry_due(100.0, 10.0, now, 0.01, 0.5, bugs=bugs) is due


@pytest.mark.parametrize(
    "lease, drift, margin", [(0.0, 0.0, 1.0), (1.0, -0.1, 1.0), (1.0, 0.0, 0.0)]
)
def test_expiry_due_refuses_unsafe_parameters(lease: float, drift: float, margin: float):
    with pytest.raises(UsageError, match="expiry_due"):
        expiry_due(0.0, lease, 100.0, drift, margin)


def test_relative_drift():
    assert relative_drift(0.0) == 0.0
    assert relative_drift(0.1) == pytest.approx(1.1 / 0.9 - 1)
    assert relative_drift(1e-4) == pytest.approx(2e-4, rel=1e-3)
    with pytest.raises(UsageError):
        relative_drift(1.0)


def test_per_clock_drift_passed_as_max_drift_is_unsafe():
    """Robot clock 10% slow, leader 10% fast, instant delivery, lease 10 s, margin 10 ms."""
    slow, fast, lease, margin = 0.9, 1.1, 10.0, 0.01
    fence_true = lease / slow  # the robot's clock reaches sent_at + lease
    leader_at_fence = fence_true * fast  # leader's clock then, renewal seen at 0
    assert expiry_due(0.0, lease, leader_at_fence, 0.1, margin), "naive drift: expiry before fence"
    assert not expiry_due(0.0, lease, leader_at_fence, relative_drift(0.1), margin)


def test_expirable_lists_only_live_seen_robots_past_their_lease():
    ledger, _ = run(*BASE, Renew(robot="r2", sent_at=0.0, lease_s=20.0), Expire(robot="weak", at=0))
    seen = {"r1": 0.0, "r2": 0.0, "weak": 0.0, "small": 50.0}
    assert ledger.expirable(15.0, 10.0, 0.0, 1.0, seen) == ("r1",)
    assert ledger.expirable(21.0, 10.0, 0.0, 1.0, seen) == ("r1", "r2"), "longest recorded lease"
    assert ledger.expirable(1e9, 10.0, 0.0, 1.0, {}) == (), "never seen: not expirable"


def test_expirable_uses_the_planted_bug():
    ledger, _ = run(*BASE)
    buggy = Ledger.from_state(ledger.to_state(), bugs=LedgerBugs(expire_without_drift_margin=True))
    assert ledger.expirable(10.5, 10.0, 0.1, 1.0, {"r1": 0.0}) == ()
    assert buggy.expirable(10.5, 10.0, 0.1, 1.0, {"r1": 0.0}) == ("r1",)


# -- commands and snapshots ------------------------------------------------------------


def every_command() -> list[object]:
    return [
        *BASE,
        AddTask(task=task("open-ended", latest=None)),
        claim("t1", "r1"),
        complete("t1", "r1", 9),
        release("t2", "r2", 3),
        Renew(robot="r1", sent_at=1.5, lease_s=2.0),
        Expire(robot="r1", at=3.0),
        SetVoters(voters=("r1", "r2"), learners=("weak",)),
    ]


def test_every_command_round_trips_through_the_wire():
    for command in every_command():
        assert wire.decode(wire.encode(command)) == command


def test_task_spec_mirrors_fleet_task():
    t = Task(
        id="t", position=(1.0, 2.0), skill="lift", value=5.0, discount=0.2, earliest=1.0,
        latest=math.inf, duration=3.0, payload=2.0, priority=5, arrival=0.5,
    )  # fmt: skip
    spec = TaskSpec.from_task(t)
    assert spec.latest is None and spec.to_task() == t
    assert {f for f in Task.__dataclass_fields__} == {f for f in TaskSpec.__dataclass_fields__}


def test_robot_spec_from_fleet_robot():
    r = Robot(id="r", position=(0.0, 0.0), speed=1.0, skills=frozenset({"b", "a"}), battery=50.0)
    spec = RobotSpec.from_robot(r, capacity=3)
    assert spec == RobotSpec(id="r", skills=("a", "b"), max_payload=None, battery=50.0, capacity=3)
    assert spec.to_robot().max_payload == math.inf and spec.to_robot().skills == r.skills


@pytest.mark.parametrize(
    "build",
    [
        lambda: task("", skill="lift"),
        lambda: task("t", skill=""),
        lambda: task("t", earliest=5.0, latest=4.0),
        lambda: task("t", value=0.0),
        lambda: task("t", payload=-1.0),
        lambda: task("t", latest=math.inf),
        lambda: robot("r", skills=("a", "a")),
        lambda: robot("r", battery=101.0),
        lambda: robot("r", payload=-1.0),
        lambda: robot("r", capacity=-1),
        lambda: Claim(task="", robot="r", bid=1.0, at=0.0),
        lambda: Claim(task="t", robot="r", bid=math.nan, at=0.0),
        lambda: Complete(task="t", robot="r", token=0, at=0.0),
        lambda: Release(task="t", robot="r", token=-3, at=0.0),
        lambda: Renew(robot="r", sent_at=0.0, lease_s=0.0),
        lambda: Expire(robot="", at=0.0),
        lambda: SetVoters(voters=(), learners=()),
        lambda: SetVoters(voters=("b", "a"), learners=()),
        lambda: SetVoters(voters=("a",), learners=("a",)),
    ],
)
def test_malformed_commands_are_refused(build: Any):
    with pytest.raises(UsageError):
        build()


def test_state_round_trips_through_json():
    ledger, _ = run(*every_command())
    state = json.loads(json.dumps(ledger.to_state(), allow_nan=False))
    clone = Ledger.from_state(state)
    assert clone.to_state() == ledger.to_state() and clone.digest() == ledger.digest()
    assert clone.claims_of("r2") == ledger.claims_of("r2") and clone.last_applied == 15
    index = ledger.last_applied + 1
    assert clone.apply(index, claim("t3", "r2")) == ledger.apply(index, claim("t3", "r2"))
    assert clone.digest() == ledger.digest()


def test_digest_changes_with_state():
    a, _ = run(*BASE)
    b, _ = run(*BASE)
    assert a.digest() == b.digest()
    b.apply(9, claim("t1", "r1"))
    assert a.digest() != b.digest()


def corrupt(path: tuple[str, ...], value: object) -> dict[str, Any]:
    ledger, _ = run(*BASE, claim("t1", "r1"))
    state = json.loads(json.dumps(ledger.to_state()))
    node = state
    for key in path[:-1]:
        node = node[key]
    if not path:
        return value  # type: ignore[return-value]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return state  # type: ignore[no-any-return]


@pytest.mark.parametrize(
    "path, value",
    [
        (("version",), 99),
        (("last_applied",), "9"),
        (("tasks", "t1", "status"), "lost"),
        (("tasks", "t1", "token"), None),
        (("tasks", "t1", "holder"), "ghost"),
        (("tasks", "t2", "spec", "value"), -1.0),
        (("robots", "r1", "live"), False),
        (("robots", "r1", "spec"), KeyError),
        (("robots", "r1", "lease_s"), "long"),
        (("robots", "r2", "live"), "yes"),
        (("tasks", "t1", "bid"), True),
        ((), []),
        (("voters",), ["b", "a"]),
    ],
)
def test_malformed_snapshot_is_a_peer_error(path: tuple[str, ...], value: object):
    with pytest.raises(PeerError, match="ledger snapshot"):
        Ledger.from_state(corrupt(path, value))
