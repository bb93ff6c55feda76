"""The ledger's promises (DESIGN §4.5, §4.6) over random command histories and clocks.

Two families of checks:

* **Replicated histories.**  A case is a list of abstract operations decoded
  into ledger commands (tokens and holders are picked from the history so far,
  so Complete/Release often carry the right token and sometimes a stale one).
  Three replicas apply it: directly, through ``swarm.wire`` bytes, and a clone
  rebuilt from a JSON snapshot mid-way.  After *every* step: identical
  ``Applied`` and digests (else ``ReplicaDivergence``); the verdict matches a
  dumb reference transcription of the rules (``ReferenceMismatch``); and the
  safety checker, which trusts only the stream of accepted commands, finds at
  most one execution right per task, at most one completion, strictly
  increasing tokens, nothing held by an expired robot, and a ledger that agrees
  with the history (``SafetyViolation``).

* **Leases under drift.**  Clocks run at constant rates within ``+-rho`` of true
  time; renewals and commits take arbitrary delays.  The robot's fencing
  instant (true time) must come strictly before the leader may expire it, and
  so before anyone else may execute its task.

Each planted bug (``LedgerBugs``) is shown caught by the *safety* checker alone
(reference checking off) within a stated number of derandomized hypothesis
examples, while the correct code passes the same budget.
"""

from __future__ import annotations

import json
import math
import os
import random
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st

from consensus.fleet import BATTERY_FLOOR
from consensus.ledger import NO_BUGS, Applied, Ledger, LedgerBugs, expiry_due, relative_drift
from consensus.ledger_commands import (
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
from swarm import wire

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = settings(
    max_examples=250,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    phases=[Phase.explicit, Phase.reuse, Phase.generate, Phase.shrink],  # no slow "explain"
)


class ReplicaDivergence(AssertionError):
    """Two replicas applied the same entries and disagree."""


class ReferenceMismatch(AssertionError):
    """The ledger's verdict differs from the reference transcription of the rules."""


class SafetyViolation(AssertionError):
    """Double execution, a second completion, a token going back, or an expired holder."""


# -- the universe a case draws from -----------------------------------------------------


def _task(tid: str, skill: str, payload: float) -> TaskSpec:
    return TaskSpec(
        id=tid, position=(1.0, 1.0), skill=skill, value=10.0, discount=0.1,
        earliest=0.0, latest=None, duration=1.0, payload=payload,
    )  # fmt: skip


TEMPLATES = [
    ("lift", 0.0),
    ("scan", 0.0),
    ("lift", 8.0),
    ("scan", 3.0),
    ("weld", 0.0),
    ("lift", 1.0),
]
TASKS = tuple(_task(f"t{i}", *TEMPLATES[i % len(TEMPLATES)]) for i in range(12))
ROBOT_IDS = ("r0", "r1", "r2", "r3")
VARIANTS = (  # skills, max_payload, battery, capacity
    (("lift", "scan"), 10.0, 90.0, 2),
    (("lift", "scan", "weld"), None, 60.0, 1),
    (("lift", "scan"), 10.0, BATTERY_FLOOR - 1.0, 3),
    (("scan",), 2.0, BATTERY_FLOOR, 3),
)
KINDS = ("claim",) * 5 + ("complete",) * 3 + ("release",) * 2 + ("renew",) * 2 + (
    "expire", "add", "add", "join", "join", "voters", "renewals",
)  # fmt: skip
WARMUP = [("join", i, 0, 0, 0, 0) for i in range(4)] + [("add", i, 0, 0, 0, 0) for i in range(3)]
"""Decoded ops every case starts with, so random claims find robots and tasks."""

Op = tuple[Any, ...]
"""``(kind, a, b, c, d, gap)``: ints from hypothesis (kind picks from KINDS), or a kind name."""
OPS = st.lists(st.tuples(*[st.integers(0, 2**16)] * 6), min_size=1, max_size=50)


def robot_spec(rid: str, variant: int) -> RobotSpec:
    skills, payload, battery, capacity = VARIANTS[variant % len(VARIANTS)]
    return RobotSpec(id=rid, skills=skills, max_payload=payload, battery=battery, capacity=capacity)


# -- the safety checker: trusts only the accepted-command stream ----------------------


@dataclass
class Safety:
    rights: dict[str, tuple[str, int]] = field(default_factory=dict)
    completed: set[str] = field(default_factory=set)
    granted: dict[str, list[int]] = field(default_factory=dict)
    tasks: set[str] = field(default_factory=set)

    def observe(self, command: object, applied: Applied) -> None:
        if not applied.accepted:
            return
        if isinstance(command, AddTask):
            self.tasks.add(command.task.id)
        elif isinstance(command, Claim):
            self._grant(command.task, command.robot, applied.index)
        elif isinstance(command, (Complete, Release)):
            self._end(command)
        elif isinstance(command, Expire):
            for task_id, (robot, _) in sorted(self.rights.items()):
                if robot == command.robot:
                    del self.rights[task_id]

    def _grant(self, task: str, robot: str, token: int) -> None:
        if task in self.rights:
            other, held = self.rights[task]
            raise SafetyViolation(f"double execution: {task} to {robot} while {other} holds {held}")
        if task in self.completed:
            raise SafetyViolation(f"{task} granted to {robot} after its completion")
        if self.granted.get(task, [0])[-1] >= token:
            raise SafetyViolation(f"token for {task} went from {self.granted[task][-1]} to {token}")
        self.granted.setdefault(task, []).append(token)
        self.rights[task] = (robot, token)

    def _end(self, command: Complete | Release) -> None:
        if self.rights.get(command.task) != (command.robot, command.token):
            raise SafetyViolation(f"{command} accepted without the current right")
        del self.rights[command.task]
        if isinstance(command, Complete):
            if command.task in self.completed:
                raise SafetyViolation(f"second completion of {command.task}")
            self.completed.add(command.task)

    def check(self, ledger: Ledger) -> None:
        """The ledger's view must be the history's, and expired robots hold nothing."""
        for task_id in sorted(self.tasks):
            if ledger.holder(task_id) != self.rights.get(task_id):
                raise SafetyViolation(f"{task_id}: ledger says {ledger.holder(task_id)}")
        for robot in ledger.robots():
            mine = tuple((t, k) for t, (r, k) in sorted(self.rights.items()) if r == robot)
            if ledger.claims_of(robot) != mine:
                raise SafetyViolation(f"{robot}: claims {ledger.claims_of(robot)} != {mine}")
            if mine and not ledger.is_live(robot):
                raise SafetyViolation(f"expired robot {robot} still holds {mine}")
        idle = sorted(self.tasks - set(self.rights) - self.completed)
        if list(ledger.open_tasks()) != idle:
            raise SafetyViolation(f"open tasks {ledger.open_tasks()} != {idle}")


# -- the dumb reference: the rules of DESIGN §3 written out again ------------------


@dataclass
class Reference:
    specs: dict[str, TaskSpec] = field(default_factory=dict)
    status: dict[str, str] = field(default_factory=dict)
    holder: dict[str, tuple[str, int]] = field(default_factory=dict)
    robots: dict[str, RobotSpec] = field(default_factory=dict)
    live: dict[str, bool] = field(default_factory=dict)

    def verdict(self, index: int, c: object) -> tuple[bool, str, int | None, tuple[str, ...]]:
        reason = self._reason(c)
        if reason != "ok":
            return False, reason, None, ()
        token = index if isinstance(c, Claim) else getattr(c, "token", None)
        reopened = self._update(index, c)
        return True, "ok", token, reopened

    def _reason(self, c: object) -> str:
        if isinstance(c, AddTask):
            return "duplicate task" if c.task.id in self.specs else "ok"
        if isinstance(c, Claim):
            return self._claim_reason(c)
        if isinstance(c, (Complete, Release)):
            return self._token_reason(c)
        if isinstance(c, Renew):
            return "ok" if c.robot in self.robots else "unknown robot"
        if isinstance(c, Expire):
            known = c.robot in self.robots
            return (
                "unknown robot" if not known else "ok" if self.live[c.robot] else "robot not live"
            )
        if isinstance(c, SetVoters):
            if any(r not in self.robots for r in c.voters + c.learners):
                return "unknown robot"
            return "ok" if all(self.live[v] for v in c.voters) else "robot not live"
        return "ok"  # Join

    def _claim_reason(self, c: Claim) -> str:
        if c.task not in self.specs:
            return "unknown task"
        if c.robot not in self.robots:
            return "unknown robot"
        t, r = self.specs[c.task], self.robots[c.robot]
        held = sum(1 for who, _ in self.holder.values() if who == c.robot)
        for failed, reason in [
            (self.status[c.task] != "open", "task not open"),
            (not self.live[c.robot], "robot not live"),
            (t.skill not in r.skills, "robot incapable"),
            (r.max_payload is not None and t.payload > r.max_payload, "robot incapable"),
            (r.battery < BATTERY_FLOOR, "robot incapable"),
            (held >= r.capacity, "over capacity"),
        ]:
            if failed:
                return reason
        return "ok"

    def _token_reason(self, c: Complete | Release) -> str:
        if c.task not in self.specs:
            return "unknown task"
        if c.robot not in self.robots:
            return "unknown robot"
        if self.status[c.task] in ("done", "open"):
            return "task done" if self.status[c.task] == "done" else "task not claimed"
        who, token = self.holder[c.task]
        return "wrong robot" if who != c.robot else "stale token" if token != c.token else "ok"

    def _update(self, index: int, c: object) -> tuple[str, ...]:
        if isinstance(c, AddTask):
            self.specs[c.task.id], self.status[c.task.id] = c.task, "open"
        elif isinstance(c, Claim):
            self.status[c.task], self.holder[c.task] = "claimed", (c.robot, index)
        elif isinstance(c, (Complete, Release)):
            self.status[c.task] = "done" if isinstance(c, Complete) else "open"
            del self.holder[c.task]
            return () if isinstance(c, Complete) else (c.task,)
        elif isinstance(c, Join):
            self.robots[c.robot.id], self.live[c.robot.id] = c.robot, True
        elif isinstance(c, (Renew, Expire)):
            self.live[c.robot] = isinstance(c, Renew)
            return self._expire(c.robot) if isinstance(c, Expire) else ()
        elif isinstance(c, Renewals):
            for r in c.renewals:
                if r.robot in self.robots:
                    self.live[r.robot] = True
        return ()

    def _expire(self, robot: str) -> tuple[str, ...]:
        gone = tuple(sorted(t for t, (who, _) in self.holder.items() if who == robot))
        for t in gone:
            self.status[t] = "open"
            del self.holder[t]
        return gone


# -- decoding a case and running it on three replicas --------------------------------


def realise(op: Sequence[int], safety: Safety) -> object:
    """One abstract op -> a ledger command; holders and tokens come from the history."""
    kind, a, b, c, d, _ = op
    name = kind if isinstance(kind, str) else KINDS[kind % len(KINDS)]
    known = sorted(safety.tasks)  # mostly aim at tasks the log has, sometimes at any
    task = known[a % len(known)] if known and a % 8 else TASKS[a % len(TASKS)].id
    robot = ROBOT_IDS[b % len(ROBOT_IDS)]
    if name == "add":
        return AddTask(task=TASKS[a % len(TASKS)])
    if name == "join":
        return Join(robot=robot_spec(ROBOT_IDS[a % len(ROBOT_IDS)], b))
    if name == "claim":
        return Claim(task=task, robot=robot, bid=c / 100, at=d / 10)
    if name in ("complete", "release"):
        holder, token = _pick_right(task, b, c, d, safety)
        cls = Complete if name == "complete" else Release
        return cls(task=task, robot=holder, token=token, at=d / 10)
    if name == "renew":
        return Renew(robot=ROBOT_IDS[a % len(ROBOT_IDS)], sent_at=c / 10, lease_s=1.0 + d % 10)
    if name == "expire":
        return Expire(robot=ROBOT_IDS[a % len(ROBOT_IDS)], at=c / 10)
    if name == "renewals":
        robots = [r for i, r in enumerate(ROBOT_IDS) if a >> i & 1] or [ROBOT_IDS[0]]
        renews = (Renew(robot=r, sent_at=c / 10, lease_s=1.0 + d % 10) for r in robots)
        return Renewals(renewals=tuple(renews))
    voters = tuple(r for i, r in enumerate(ROBOT_IDS) if a >> i & 1) or ("r0",)
    learners = tuple(r for i, r in enumerate(ROBOT_IDS) if b >> i & 1 and r not in voters)
    return SetVoters(voters=voters, learners=learners)


def _pick_right(task: str, b: int, c: int, d: int, safety: Safety) -> tuple[str, int]:
    current = safety.rights.get(task)
    robot = current[0] if current and b % 4 else ROBOT_IDS[c % len(ROBOT_IDS)]
    history = safety.granted.get(task, [])
    if current and d % 3:
        return robot, current[1]
    return robot, history[d % len(history)] if history and d % 2 else 1 + d % 40


def scripted_ops(n: int, seed: int = 0) -> list[Op]:
    """A fixed pseudo-random case from its own seeded RNG."""
    rng = random.Random(seed)
    return [tuple(rng.randrange(2**16) for _ in range(6)) for _ in range(n)]


def run_case(
    ops: Sequence[Op], clone_at: int, *, bugs: LedgerBugs = NO_BUGS, reference: bool = True
) -> tuple[Ledger, list[Applied]]:
    """Apply the case on three replicas, checking everything after every step."""
    replicas = [Ledger(bugs=bugs), Ledger(bugs=bugs)]
    safety, ref, index, verdicts = Safety(), Reference(), 0, []
    for step, op in enumerate([*WARMUP, *ops]):
        command, index = realise(op, safety), index + 1 + op[5] % 3
        if step == clone_at:  # a late joiner installs a snapshot, then carries on
            snapshot = json.loads(json.dumps(replicas[0].to_state(), allow_nan=False))
            replicas.append(Ledger.from_state(snapshot, bugs=bugs))
        before = replicas[0].to_state()
        applied = step_replicas(replicas, index, command)
        if reference and applied_key(applied) != ref.verdict(index, command):
            raise ReferenceMismatch(f"step {step} {command}: {applied} != {ref}")
        if not applied.accepted and replicas[0].to_state() != {**before, "last_applied": index}:
            raise ReplicaDivergence(f"step {step}: rejected {command} changed the state")
        safety.observe(command, applied)
        safety.check(replicas[0])
        verdicts.append(applied)
    return replicas[0], verdicts


def step_replicas(replicas: list[Ledger], index: int, command: object) -> Applied:
    frame = wire.encode(command)
    results = [
        replicas[0].apply(index, command),
        replicas[1].apply_encoded(index, frame, wire.decode),
    ]
    results += [r.apply(index, command) for r in replicas[2:]]
    digests = {r.digest() for r in replicas}
    if len(set(results)) != 1 or len(digests) != 1:
        raise ReplicaDivergence(f"index {index} {command}: {results}, {len(digests)} digests")
    return results[0]


def applied_key(a: Applied) -> tuple[bool, str, int | None, tuple[str, ...]]:
    return a.accepted, a.reason, a.token, a.reopened


@SETTINGS
@given(ops=OPS, clone_at=st.integers(0, 60))
def test_replicas_agree_and_the_ledger_is_safe(ops: list[Op], clone_at: int):
    ledger, _ = run_case(ops, clone_at)
    clone = Ledger.from_state(json.loads(json.dumps(ledger.to_state())))
    assert clone.to_state() == ledger.to_state() and clone.digest() == ledger.digest()


def test_the_generator_reaches_every_verdict():
    """Guard against a generator that never exercises a rule (the checks would be vacuous)."""
    seen: set[str] = set()
    for seed in range(100):
        _, applied = run_case(scripted_ops(40, seed), 99)
        seen.update(a.reason for a in applied)
    expected = {
        "ok", "duplicate task", "unknown task", "task not open", "robot not live",
        "robot incapable", "over capacity", "task done", "task not claimed", "wrong robot",
        "stale token",
    }  # fmt: skip
    assert expected <= seen, expected - seen


def test_digest_does_not_depend_on_hash_seed():
    """Sets and dicts are iterated sorted: another PYTHONHASHSEED gives the same digest."""
    script = (
        "from tests.test_ledger_properties import run_case;"
        "from tests.test_ledger_properties import scripted_ops;"
        "print(run_case(scripted_ops(400), 50)[0].digest())"
    )
    digests = set()
    for seed in ("1", "2", "3"):
        env = {**os.environ, "PYTHONHASHSEED": seed, "PYTHONPATH": str(ROOT)}
        out = subprocess.run(
            [sys.executable, "-c", script], env=env, cwd=ROOT, capture_output=True, text=True,
            check=True, timeout=60,
        )  # fmt: skip
        digests.add(out.stdout.strip())
    assert len(digests) == 1 and len(next(iter(digests))) == 64


# -- planted bug: claim without the open check ------------------------------------------------


def first_failure(
    strategy: st.SearchStrategy[Any], check: Callable[[Any], None], budget: int
) -> tuple[int | None, int]:
    """(1-based number of the first failing example or None, examples run), derandomized."""
    count = {"run": 0, "first": None}

    @settings(
        max_examples=budget, derandomize=True, database=None, deadline=None,
        phases=[Phase.generate], suppress_health_check=list(HealthCheck),
        report_multiple_bugs=False,
    )  # fmt: skip
    @given(case=strategy)
    def probe(case: Any) -> None:
        count["run"] += 1
        try:
            check(case)
        except SafetyViolation:
            if count["first"] is None:
                count["first"] = count["run"]
            raise

    try:
        probe()
    except SafetyViolation:
        pass
    return count["first"], count["run"]


CLAIM_BUG_BUDGET = 100


def test_claim_without_open_check_is_caught_as_double_execution():
    buggy = LedgerBugs(claim_without_open_check=True)
    first, _ = first_failure(
        OPS, lambda ops: run_case(ops, 99, bugs=buggy, reference=False), CLAIM_BUG_BUDGET
    )
    assert first is not None and first <= 40, f"caught at example {first}"
    clean, ran = first_failure(
        OPS, lambda ops: run_case(ops, 99, reference=False), CLAIM_BUG_BUDGET
    )
    assert clean is None and ran == CLAIM_BUG_BUDGET


def caught_by_seed(bugs: LedgerBugs, seeds: range) -> list[int]:
    caught = []
    for seed in seeds:
        try:
            run_case(scripted_ops(40, seed), 99, bugs=bugs, reference=False)
        except SafetyViolation:
            caught.append(seed)
    return caught


def test_claim_without_open_check_is_caught_by_most_seeds():
    """Seeded 40-op cases (independent of hypothesis' version): 91 of 100 catch it today."""
    caught = caught_by_seed(LedgerBugs(claim_without_open_check=True), range(100))
    assert len(caught) >= 80 and caught[0] == 0, caught
    assert caught_by_seed(NO_BUGS, range(100)) == []


def test_claim_without_open_check_regression():
    """Fixed case: two capable robots claim one task; the second grant is double execution."""
    ops = [("claim", 0, 0, 0, 0, 0), ("claim", 0, 1, 0, 0, 0)]
    with pytest.raises(SafetyViolation, match="double execution"):
        run_case(ops, 99, bugs=LedgerBugs(claim_without_open_check=True), reference=False)
    run_case(ops, 99)


# -- leases under drift -------------------------------------------------------------------------

unit = st.floats(-1.0, 1.0)


def clocks(min_delay: float = 0.0) -> st.SearchStrategy[dict[str, float]]:
    return st.fixed_dictionaries(
        {
            "rho": st.floats(0.0, 0.2),  # per-clock drift bound vs true time
            "robot_dev": unit,  # robot rate = 1 + rho * robot_dev
            "leader_dev": unit,
            "robot_offset": st.floats(-1e3, 1e3),
            "leader_offset": st.floats(-1e3, 1e3),
            "sent_true": st.floats(0.0, 1e3),
            "delay": st.floats(min_delay, 10.0),  # renewal's trip to the leader
            "lease": st.floats(0.01, 100.0),
            "margin": st.floats(1e-3, 5.0),
        }
    )


CLOCKS = clocks()
DELAYED = clocks(min_delay=0.05)
"""Renewals take >= 50 ms: without drift the planted bug would be safe, so only drift catches it."""


def fence_and_seen(c: dict[str, float]) -> tuple[float, float, Callable[[float], float], float]:
    """(robot's true fencing time, leader's seen stamp, leader clock, relative max_drift)."""
    rate_r, rate_l = 1 + c["rho"] * c["robot_dev"], 1 + c["rho"] * c["leader_dev"]

    def leader(t: float) -> float:
        return c["leader_offset"] + rate_l * t

    sent_local = c["robot_offset"] + rate_r * c["sent_true"]
    fence = (sent_local + c["lease"] - c["robot_offset"]) / rate_r
    return fence, leader(c["sent_true"] + c["delay"]), leader, relative_drift(c["rho"])


def check_fence_first(c: dict[str, float], bugs: LedgerBugs = NO_BUGS) -> None:
    fence, seen, leader, max_drift = fence_and_seen(c)
    rate_l = 1 + c["rho"] * c["leader_dev"]
    threshold = seen + c["lease"] * (1 + max_drift) + c["margin"]
    earliest_expiry = (threshold - c["leader_offset"]) / rate_l
    if expiry_due(seen, c["lease"], leader(fence), max_drift, c["margin"], bugs=bugs):
        raise SafetyViolation(f"leader may expire at true {fence} before the robot fences")
    if not fence < earliest_expiry:
        raise SafetyViolation(f"fence {fence} !< earliest expiry {earliest_expiry}")


EXTREME = dict(
    rho=0.2, robot_dev=-1.0, leader_dev=1.0, robot_offset=0.0, leader_offset=0.0,
    sent_true=0.0, delay=0.0, lease=100.0, margin=1e-3,
)  # fmt: skip


@SETTINGS
@given(c=CLOCKS)
@example(c=EXTREME)
def test_robot_fences_before_the_leader_may_expire(c: dict[str, float]):
    check_fence_first(c)


@SETTINGS
@given(
    rho=st.floats(0.0, 0.5),
    leader_rate=st.floats(0.5, 1.0),
    sent=st.floats(0.0, 1e3),
    delay=st.floats(0.0, 10.0),
    lease=st.floats(0.01, 100.0),
    margin=st.floats(1e-3, 5.0),
)
def test_exact_relative_bound(
    rho: float, leader_rate: float, sent: float, delay: float, lease: float, margin: float
):
    """Robot clock as reference; the leader at most (1 + rho) as fast: max_drift = rho is exact."""
    rate = leader_rate * (1 + rho)
    fence, seen = sent + lease, rate * (sent + delay)
    assert not expiry_due(seen, lease, rate * fence, rho, margin)
    assert fence < (seen + lease * (1 + rho) + margin) / rate


EXPIRE_BUG_BUDGET = 100


def test_expire_without_drift_margin_is_caught():
    buggy = LedgerBugs(expire_without_drift_margin=True)
    for strategy, within in [(CLOCKS, 5), (DELAYED, 40)]:
        first, _ = first_failure(strategy, lambda c: check_fence_first(c, buggy), EXPIRE_BUG_BUDGET)
        assert first is not None and first <= within, f"caught at example {first}"
        clean, ran = first_failure(strategy, check_fence_first, EXPIRE_BUG_BUDGET)
        assert clean is None and ran == EXPIRE_BUG_BUDGET


# -- leases end to end: ledger, renewals, leader polling, reassignment ------------------------


def scenarios(min_delay: float = 0.0, max_delay: float = 2.0) -> st.SearchStrategy[dict[str, Any]]:
    return st.fixed_dictionaries(
        {
            "rho": st.floats(0.0, 0.1),
            "robot_dev": unit,
            "leader_dev": unit,
            "robot_offset": st.floats(-100.0, 100.0),
            "leader_offset": st.floats(-100.0, 100.0),
            "lease": st.floats(0.5, 20.0),
            "margin": st.floats(1e-3, 1.0),
            "period": st.floats(0.1, 0.9),  # renewal period, as a fraction of the lease
            "delays": st.lists(st.floats(min_delay, max_delay), min_size=1, max_size=5),
            "tick": st.floats(0.01, 0.2),  # leader's polling period (its clock), fraction of lease
            "commit": st.floats(
                min_delay, max_delay / 2
            ),  # Expire proposed -> b's claim committed (true s)
        }
    )


SCENARIO = scenarios()
SCENARIO_DELAYED = scenarios(min_delay=0.05, max_delay=0.4)
"""Every renewal and commit takes 50-400 ms, so only clock drift can expose the planted bug."""


def reassignment(c: dict[str, Any], bugs: LedgerBugs = NO_BUGS) -> None:
    """Robot a holds t, renews, is cut off; the leader expires it; b takes t.  No overlap."""
    rate_r, rate_l = 1 + c["rho"] * c["robot_dev"], 1 + c["rho"] * c["leader_dev"]
    leader = Ledger(bugs=bugs)
    setup = [Join(robot=robot_spec("a", 0)), Join(robot=robot_spec("b", 0)), AddTask(task=TASKS[0])]
    for i, command in enumerate([*setup, Claim(task="t0", robot="a", bid=1.0, at=0.0)], 1):
        leader.apply(i, command)
    sends = [c["robot_offset"] + k * c["period"] * c["lease"] for k in range(len(c["delays"]))]
    arrivals = sorted(((s - c["robot_offset"]) / rate_r + d, s) for s, d in zip(sends, c["delays"]))
    for k, (_, sent_local) in enumerate(arrivals):  # the leader appends in arrival order
        leader.apply(5 + k, Renew(robot="a", sent_at=sent_local, lease_s=c["lease"]))
    seen = c["leader_offset"] + rate_l * arrivals[-1][0]
    deadline = leader.lease_deadline("a")  # what robot a computes from its own applied copy
    assert deadline is not None and leader.may_execute("a", "t0", 4, deadline - c["lease"] / 2)
    assert not leader.may_execute("a", "t0", 4, deadline)
    fence = (deadline - c["robot_offset"]) / rate_r  # true time a stops
    decided_local = first_due_tick(leader, seen, c)
    expire_true = (decided_local - c["leader_offset"]) / rate_l
    leader.apply(20, Expire(robot="a", at=decided_local))
    taken = leader.apply(21, Claim(task="t0", robot="b", bid=1.0, at=decided_local))
    assert taken.accepted and leader.claims_of("a") == () and not leader.is_live("a")
    if not fence < expire_true + c["commit"]:
        raise SafetyViolation(
            f"a executes until {fence}, b holds t0 from {expire_true + c['commit']}"
        )


def first_due_tick(ledger: Ledger, seen: float, c: dict[str, Any]) -> float:
    """The leader's clock at the first poll tick where ``expirable`` names robot a."""
    drift, renew_seen = relative_drift(c["rho"]), {"a": seen, "b": math.inf}
    tick = c["tick"] * c["lease"]
    k = math.ceil((seen + c["lease"] / 2) / tick)  # after seen, before any threshold
    assert ledger.expirable(k * tick, c["lease"], drift, c["margin"], renew_seen) == ()
    while "a" not in ledger.expirable(k * tick, c["lease"], drift, c["margin"], renew_seen):
        k += 1
    return float(k * tick)


@SETTINGS
@given(c=SCENARIO)
def test_expired_robot_has_stopped_before_its_task_is_reassigned(c: dict[str, Any]):
    reassignment(c)


def test_expire_bug_is_caught_end_to_end():
    buggy = LedgerBugs(expire_without_drift_margin=True)
    # Measured: the delayed strategy first catches it at example 19 or 55, depending on
    # the hypothesis version; the budget leaves room for that.
    for strategy, within in [(SCENARIO, 5), (SCENARIO_DELAYED, 80)]:
        first, _ = first_failure(strategy, lambda c: reassignment(c, buggy), EXPIRE_BUG_BUDGET)
        assert first is not None and first <= within, f"caught at example {first}"
        clean, ran = first_failure(strategy, reassignment, EXPIRE_BUG_BUDGET)
        assert clean is None and ran == EXPIRE_BUG_BUDGET
