"""The claim ledger: the deterministic state machine every replica applies (DESIGN §3).

Theory of operation
-------------------
CBBA decides who *should* do a task; this ledger decides who *may*.  Raft
commits ``consensus.ledger_commands`` in one order; every replica feeds each
committed command to ``Ledger.apply(index, command)`` exactly once, in index
order, and gets the same ``Applied`` verdict and the same state (``digest``).
A rejected command is a no-op (only ``last_applied`` moves).  ``apply`` reads
no clock and no randomness; every time it records travels in the command.

State: tasks (``open`` -> ``claimed`` -> ``done``, or back to ``open`` on
Release/Expire; ``done`` is terminal), robots (capabilities, ``live``, lease),
the voter/learner policy.  Rules, checked in the order listed (the first that
fails is the ``reason``):

=============  ==================================================================
command        accepted only if
=============  ==================================================================
``AddTask``    the id is new (``duplicate task``)
``Claim``      ``unknown task``, ``unknown robot``, ``task not open``,
               ``robot not live``, ``robot incapable`` (``consensus.fleet.capable``:
               skill, payload, battery floor), ``over capacity`` (holds
               ``capacity`` claims already) all pass; token = the log index
``Complete``   ``unknown task``, ``unknown robot``, ``task done``, ``task not
``Release``    claimed``, ``wrong robot`` (another holds it), ``stale token``
               (not the current token) all pass.  Complete -> done; Release -> open
``Renew``      the robot joined; makes an expired robot live again (rejoin)
``Renewals``   always; each of its Renews is applied as above, in order
               (``Applied.renewed``: the robots whose Renew was accepted)
``Expire``     the robot joined and is live; all its claims reopen
``Join``       always; a re-Join updates capabilities and makes the robot live
``SetVoters``  every id joined, every voter live
=============  ==================================================================

Invariants kept after every apply: at most one holder per task and it is
live; a robot's claims are exactly the tasks naming it holder; a done task is
never claimed again, so it has at most one completion; a task's fencing tokens
strictly increase (they are log indices); an expired robot holds nothing.

Leases and self-fencing
-----------------------
Symbols: true time ``t`` (unobservable); robot ``r``'s monotonic clock
``C_r(t)``; the leader's ``C_l(t)``; ``L`` = ``lease_s``; ``rho`` =
``max_drift``, the bound on the *relative* rate of two clocks: over any
interval the leader's clock advances at most ``(1 + rho)`` times as much as
the robot's, so a lease of ``L`` on the robot's clock spans at most
``L (1 + rho)`` on the leader's.  (Clocks each within ``+-e`` of true rate give
``rho = relative_drift(e) = 2e / (1 - e)``, not ``e``.)

Robot: reads ``s = C_r(t_s)``, sends ``Renew(sent_at=s, lease_s=L)``, and
counts that renewal once it has applied it as accepted.  It executes a task
only while it holds the task's current token in its own applied ledger and
``robot_may_execute(s, L, C_r(t))``, i.e. ``C_r(t) < s + L``.  It fences at the
true time ``F`` with ``C_r(F) = s + L``.

Leader: on *receiving* that Renew at true ``t_r`` records
``seen = C_l(t_r)`` (``renew_seen``), and proposes ``Expire(r)`` only at a true
time ``E`` with ``expiry_due``::

    C_l(E) >= seen + L (1 + rho) + margin,   margin > 0.

Claim: ``F < E``.  The renewal was sent before the leader saw it, ``t_s <= t_r``.
Suppose ``E <= F``.  As ``C_l(E) > seen``, ``t_r < E``; so ``[t_r, E]`` lies
inside ``[t_s, F]`` and, clocks being monotone, ``C_l(E) - C_l(t_r) <= C_l(F) -
C_l(t_s) <= (1 + rho)(C_r(F) - C_r(t_s)) = (1 + rho) L``, contradicting
``C_l(E) - C_l(t_r) >= (1 + rho) L + margin > (1 + rho) L``.  Hence ``F < E``.
With several renewals the robot fences at the latest ``s_i + L_i``
(``lease_deadline``); the argument holds for each, as ``seen`` only grows and
every ``L_i <= L``.  Expire commits after ``E``; another robot's claim on a
reopened task has a larger index, so it commits, and that robot starts, after
``E > F``: the two executions never overlap (DESIGN §4.5).  Delays only help:
the proof never bounds ``t_r - t_s`` or any commit latency.

Obligations on the drivers (not checkable here): monotonic clocks that never
step; ``renew_seen[r]`` is the leader's clock at receipt of the latest Renew (or
Join) from ``r``, and a new leader seeds it with its own clock for every live
robot (a committed renewal it did not receive itself was already in its log
when it was elected, so it was sent earlier); every robot renews with
``lease_s`` no longer than the ``lease_s`` given to ``expirable`` (which also uses
the longest lease the ledger recorded); ``margin`` covers the robot's stop
latency (control period and braking) times ``1 + rho``.  A Renew that commits
after an Expire is applied after it, so the robot sees its claims gone first.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from consensus.errors import PeerError, UsageError
from consensus.fleet import capable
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
from consensus.messages import KIND_OF

OK = "ok"
DUPLICATE_TASK = "duplicate task"
UNKNOWN_TASK = "unknown task"
UNKNOWN_ROBOT = "unknown robot"
TASK_NOT_OPEN = "task not open"
ROBOT_NOT_LIVE = "robot not live"
ROBOT_INCAPABLE = "robot incapable"
OVER_CAPACITY = "over capacity"
TASK_DONE = "task done"
TASK_NOT_CLAIMED = "task not claimed"
WRONG_ROBOT = "wrong robot"
STALE_TOKEN = "stale token"
NOT_A_COMMAND = "not a ledger command"
MALFORMED = "malformed command"

OPEN, CLAIMED, DONE = "open", "claimed", "done"
STATE_VERSION = 1


@dataclass(frozen=True, slots=True, kw_only=True)
class LedgerBugs:
    """Planted bugs, for tests that prove the property checkers catch them.  Never in use."""

    claim_without_open_check: bool = False
    expire_without_drift_margin: bool = False


NO_BUGS = LedgerBugs()


@dataclass(frozen=True, slots=True, kw_only=True)
class Applied:
    """The verdict on one log entry, identical on every replica.

    ``token``: the fencing token granted (Claim) or ended (Complete, Release).
    ``reopened``: tasks that went back to open (Release, Expire), sorted.
    ``renewed``: robots whose Renew inside a ``Renewals`` was accepted, in order.
    """

    index: int
    kind: str
    accepted: bool
    reason: str
    token: int | None = None
    reopened: tuple[str, ...] = ()
    renewed: tuple[str, ...] = ()


def robot_may_execute(sent_at_local: float, lease_s: float, now_local: float) -> bool:
    """The robot's self-fencing rule, all on its own clock: ``now < sent_at + lease``."""
    return now_local < sent_at_local + lease_s


def relative_drift(per_clock_drift: float) -> float:
    """``max_drift`` for clocks each within ``+-per_clock_drift`` of true rate."""
    if not 0 <= per_clock_drift < 1:
        raise UsageError(f"per_clock_drift: must be in [0, 1), got {per_clock_drift}")
    return (1 + per_clock_drift) / (1 - per_clock_drift) - 1


def expiry_due(
    last_renew_seen_at: float,
    lease_s: float,
    now: float,
    max_drift: float,
    margin: float,
    *,
    bugs: LedgerBugs = NO_BUGS,
) -> bool:
    """May the leader propose Expire?  All times on the leader's clock (module docstring)."""
    if not (lease_s > 0 and max_drift >= 0 and margin > 0):
        raise UsageError(
            "expiry_due: need lease_s > 0, max_drift >= 0 and margin > 0, "
            f"got {lease_s}, {max_drift}, {margin}"
        )
    if bugs.expire_without_drift_margin:
        return now >= last_renew_seen_at + lease_s
    return now >= last_renew_seen_at + lease_s * (1 + max_drift) + margin


@dataclass(slots=True)
class _TaskRecord:
    spec: TaskSpec
    status: str = OPEN
    holder: str | None = None
    token: int | None = None
    bid: float | None = None
    since: float | None = None  # proposer's clock at the last claim, completion or release

    def settle(self, status: str, at: float) -> None:
        """End the active claim (if any): the task becomes ``status`` at ``at``."""
        self.status, self.holder, self.token, self.bid, self.since = status, None, None, None, at


@dataclass(slots=True)
class _RobotRecord:
    spec: RobotSpec
    live: bool = True
    lease_until: float | None = None  # the robot's own clock: max of sent_at + lease_s
    lease_s: float | None = None  # longest lease granted since it last became live
    held: set[str] = field(default_factory=set)  # derived from the tasks; not in snapshots


@dataclass(frozen=True, slots=True)
class _Verdict:
    reason: str
    token: int | None = None
    reopened: tuple[str, ...] = ()
    renewed: tuple[str, ...] = ()


class Ledger:
    """The replicated claim ledger.  Feed it committed commands in index order."""

    def __init__(self, *, bugs: LedgerBugs = NO_BUGS) -> None:
        self._bugs = bugs
        self._last_applied = 0
        self._tasks: dict[str, _TaskRecord] = {}
        self._robots: dict[str, _RobotRecord] = {}
        self._voters: tuple[str, ...] = ()
        self._learners: tuple[str, ...] = ()

    # -- applying ---------------------------------------------------------------

    @property
    def last_applied(self) -> int:
        return self._last_applied

    def apply(self, index: int, command: object) -> Applied:
        """Apply the command committed at ``index`` (> ``last_applied``)."""
        self._advance(index)
        return self._apply(index, command)

    def apply_encoded(self, index: int, data: bytes, decode: Callable[[bytes], object]) -> Applied:
        """Decode (the caller hands in ``swarm.wire.decode``) and apply; junk is rejected."""
        self._advance(index)
        try:
            command = decode(data)
        except PeerError:
            return Applied(index=index, kind="?", accepted=False, reason=MALFORMED)
        return self._apply(index, command)

    def _advance(self, index: int) -> None:
        if type(index) is not int or index <= self._last_applied:
            raise UsageError(
                f"index: must be an int > last_applied ({self._last_applied}), got {index!r}"
            )
        self._last_applied = index

    def _apply(self, index: int, command: object) -> Applied:
        handler = _HANDLERS.get(type(command))
        if handler is None:
            kind = KIND_OF.get(type(command), type(command).__name__)
            return Applied(index=index, kind=kind, accepted=False, reason=NOT_A_COMMAND)
        verdict = handler(self, index, command)
        return Applied(
            index=index,
            kind=KIND_OF[type(command)],
            accepted=verdict.reason == OK,
            reason=verdict.reason,
            token=verdict.token,
            reopened=verdict.reopened,
            renewed=verdict.renewed,
        )

    def _add_task(self, index: int, cmd: AddTask) -> _Verdict:
        if cmd.task.id in self._tasks:
            return _Verdict(DUPLICATE_TASK)
        self._tasks[cmd.task.id] = _TaskRecord(spec=cmd.task)
        return _Verdict(OK)

    def _claim(self, index: int, cmd: Claim) -> _Verdict:
        refusal = self._claim_refusal(cmd)
        if refusal is not None:
            return _Verdict(refusal)
        task = self._tasks[cmd.task]
        task.status, task.holder, task.token = CLAIMED, cmd.robot, index
        task.bid, task.since = cmd.bid, cmd.at
        self._robots[cmd.robot].held.add(cmd.task)
        return _Verdict(OK, token=index)

    def _claim_refusal(self, cmd: Claim) -> str | None:
        task, robot = self._tasks.get(cmd.task), self._robots.get(cmd.robot)
        if task is None:
            return UNKNOWN_TASK
        if robot is None:
            return UNKNOWN_ROBOT
        if task.status != OPEN and not self._bugs.claim_without_open_check:
            return TASK_NOT_OPEN
        if not robot.live:
            return ROBOT_NOT_LIVE
        if not capable(robot.spec.to_robot(), task.spec.to_task()):
            return ROBOT_INCAPABLE
        if len(robot.held) >= robot.spec.capacity:
            return OVER_CAPACITY
        return None

    def _finish(self, index: int, cmd: Complete | Release) -> _Verdict:
        refusal = self._token_refusal(cmd)
        if refusal is not None:
            return _Verdict(refusal)
        self._robots[cmd.robot].held.discard(cmd.task)
        done = isinstance(cmd, Complete)
        self._tasks[cmd.task].settle(DONE if done else OPEN, cmd.at)
        return _Verdict(OK, token=cmd.token, reopened=() if done else (cmd.task,))

    def _token_refusal(self, cmd: Complete | Release) -> str | None:
        task = self._tasks.get(cmd.task)
        if task is None:
            return UNKNOWN_TASK
        if cmd.robot not in self._robots:
            return UNKNOWN_ROBOT
        if task.status == DONE:
            return TASK_DONE
        if task.status == OPEN:
            return TASK_NOT_CLAIMED
        if task.holder != cmd.robot:
            return WRONG_ROBOT
        return STALE_TOKEN if task.token != cmd.token else None

    def _renew(self, index: int, cmd: Renew) -> _Verdict:
        robot = self._robots.get(cmd.robot)
        if robot is None:
            return _Verdict(UNKNOWN_ROBOT)
        until = cmd.sent_at + cmd.lease_s
        if robot.live and robot.lease_until is not None and robot.lease_s is not None:
            until, lease = max(until, robot.lease_until), max(cmd.lease_s, robot.lease_s)
        else:
            lease = cmd.lease_s
        robot.live, robot.lease_until, robot.lease_s = True, until, lease
        return _Verdict(OK)

    def _renewals(self, index: int, cmd: Renewals) -> _Verdict:
        renewed = [r.robot for r in cmd.renewals if self._renew(index, r).reason == OK]
        return _Verdict(OK, renewed=tuple(renewed))

    def _expire(self, index: int, cmd: Expire) -> _Verdict:
        robot = self._robots.get(cmd.robot)
        if robot is None:
            return _Verdict(UNKNOWN_ROBOT)
        if not robot.live:
            return _Verdict(ROBOT_NOT_LIVE)
        reopened = tuple(sorted(robot.held))
        for task_id in reopened:
            self._tasks[task_id].settle(OPEN, cmd.at)
        robot.held.clear()
        robot.live, robot.lease_until, robot.lease_s = False, None, None
        return _Verdict(OK, reopened=reopened)

    def _join(self, index: int, cmd: Join) -> _Verdict:
        robot = self._robots.get(cmd.robot.id)
        if robot is None:
            self._robots[cmd.robot.id] = _RobotRecord(spec=cmd.robot)
        else:
            robot.spec, robot.live = cmd.robot, True
        return _Verdict(OK)

    def _set_voters(self, index: int, cmd: SetVoters) -> _Verdict:
        for robot_id in cmd.voters + cmd.learners:
            if robot_id not in self._robots:
                return _Verdict(UNKNOWN_ROBOT)
        if not all(self._robots[v].live for v in cmd.voters):
            return _Verdict(ROBOT_NOT_LIVE)
        self._voters, self._learners = cmd.voters, cmd.learners
        return _Verdict(OK)

    # -- queries ----------------------------------------------------------------

    def tasks(self) -> tuple[str, ...]:
        return tuple(sorted(self._tasks))

    def open_tasks(self) -> tuple[str, ...]:
        return tuple(t for t in sorted(self._tasks) if self._tasks[t].status == OPEN)

    def task_status(self, task: str) -> str | None:
        """``open``, ``claimed``, ``done``, or None for an unknown task."""
        record = self._tasks.get(task)
        return None if record is None else record.status

    def task_spec(self, task: str) -> TaskSpec | None:
        record = self._tasks.get(task)
        return None if record is None else record.spec

    def holder(self, task: str) -> tuple[str, int] | None:
        """``(robot, token)`` of the active claim on ``task``, if any."""
        record = self._tasks.get(task)
        if record is None or record.holder is None or record.token is None:
            return None
        return record.holder, record.token

    def claims_of(self, robot: str) -> tuple[tuple[str, int], ...]:
        """``(task, token)`` of every active claim ``robot`` holds, by task id."""
        record = self._robots.get(robot)
        held = sorted(record.held) if record is not None else []
        return tuple((t, self._tasks[t].token or 0) for t in held)

    def robots(self) -> tuple[str, ...]:
        return tuple(sorted(self._robots))

    def robot_spec(self, robot: str) -> RobotSpec | None:
        record = self._robots.get(robot)
        return None if record is None else record.spec

    def is_live(self, robot: str) -> bool:
        record = self._robots.get(robot)
        return record is not None and record.live

    def lease_deadline(self, robot: str) -> float | None:
        """On the robot's own clock: the latest ``sent_at + lease_s`` it renewed to."""
        record = self._robots.get(robot)
        return None if record is None or not record.live else record.lease_until

    def may_execute(self, robot: str, task: str, token: int, now_local: float) -> bool:
        """The robot's check before acting: it holds ``token`` and its lease is valid."""
        deadline = self.lease_deadline(robot)
        return self.holder(task) == (robot, token) and deadline is not None and now_local < deadline

    def voters(self) -> tuple[str, ...]:
        return self._voters

    def learners(self) -> tuple[str, ...]:
        return self._learners

    def expirable(
        self,
        now: float,
        lease_s: float,
        max_drift: float,
        margin: float,
        renew_seen: Mapping[str, float],
    ) -> tuple[str, ...]:
        """Live robots the leader may Expire now (its clock).  Unseen robots: not yet."""
        due = []
        for robot_id in sorted(self._robots):
            record, seen = self._robots[robot_id], renew_seen.get(robot_id)
            if not record.live or seen is None:
                continue
            lease = max(lease_s, record.lease_s or 0.0)
            if expiry_due(seen, lease, now, max_drift, margin, bugs=self._bugs):
                due.append(robot_id)
        return tuple(due)

    # -- snapshots ----------------------------------------------------------------

    def to_state(self) -> dict[str, Any]:
        """The whole state as plain JSON-able data (lists, dicts, str, numbers, None)."""
        return {
            "version": STATE_VERSION,
            "last_applied": self._last_applied,
            "tasks": {t: _record_state(self._tasks[t], _TASK_FIELDS) for t in sorted(self._tasks)},
            "robots": {
                r: _record_state(self._robots[r], _ROBOT_FIELDS) for r in sorted(self._robots)
            },
            "voters": list(self._voters),
            "learners": list(self._learners),
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any], *, bugs: LedgerBugs = NO_BUGS) -> Ledger:
        """Rebuild from ``to_state()``; a malformed snapshot raises ``PeerError``."""
        try:
            return cls._rebuild(state, bugs)
        except PeerError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise PeerError(f"ledger snapshot: {type(exc).__name__}: {exc}") from None

    @classmethod
    def _rebuild(cls, state: Mapping[str, Any], bugs: LedgerBugs) -> Ledger:
        if state["version"] != STATE_VERSION or type(state["last_applied"]) is not int:
            raise PeerError("ledger snapshot: unknown version or bad last_applied")
        ledger = cls(bugs=bugs)
        ledger._last_applied = state["last_applied"]
        ledger._robots = {r: _robot_record(d) for r, d in sorted(state["robots"].items())}
        ledger._tasks = {t: _task_record(d) for t, d in sorted(state["tasks"].items())}
        for task_id, task in sorted(ledger._tasks.items()):
            if task.status != CLAIMED:
                continue
            holder = ledger._robots.get(str(task.holder))
            if holder is None or not holder.live:
                raise PeerError(f"ledger snapshot: task {task_id} held by no live robot")
            holder.held.add(task_id)
        voters, learners = tuple(state["voters"]), tuple(state["learners"])
        if voters or learners:  # never set: both empty, which SetVoters refuses
            SetVoters(voters=voters, learners=learners)
        ledger._voters, ledger._learners = voters, learners
        return ledger

    def digest(self) -> str:
        """sha256 (hex) of the canonical JSON of ``to_state()``: equal iff states are equal."""
        text = json.dumps(self.to_state(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()


_HANDLERS: dict[type[Any], Callable[[Ledger, int, Any], _Verdict]] = {
    AddTask: Ledger._add_task,
    Claim: Ledger._claim,
    Complete: Ledger._finish,
    Release: Ledger._finish,
    Renew: Ledger._renew,
    Renewals: Ledger._renewals,
    Expire: Ledger._expire,
    Join: Ledger._join,
    SetVoters: Ledger._set_voters,
}


_NUMBER = (int, float, type(None))
_TASK_FIELDS = {"status": (str,), "holder": (str, type(None)), "token": (int, type(None)),
                "bid": _NUMBER, "since": _NUMBER}  # fmt: skip
_ROBOT_FIELDS = {"live": (bool,), "lease_until": _NUMBER, "lease_s": _NUMBER}


def _fields_of(data: Mapping[str, Any], types: Mapping[str, tuple[type, ...]]) -> dict[str, Any]:
    """The named snapshot fields, each of an allowed type (bool is not a number here)."""
    values = {name: data[name] for name in types}
    for name, value in values.items():
        if type(value) not in types[name]:
            raise PeerError(f"ledger snapshot: {name} is {type(value).__name__}")
    return values


def _spec_state(spec: TaskSpec | RobotSpec) -> dict[str, Any]:
    values = {f.name: getattr(spec, f.name) for f in fields(spec)}
    return {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}


def _spec_args(data: Mapping[str, Any]) -> dict[str, Any]:
    return {str(k): tuple(v) if isinstance(v, list) else v for k, v in data.items()}


def _record_state(record: _TaskRecord | _RobotRecord, names: Mapping[str, Any]) -> dict[str, Any]:
    return {"spec": _spec_state(record.spec), **{n: getattr(record, n) for n in names}}


def _task_record(data: Mapping[str, Any]) -> _TaskRecord:
    spec = TaskSpec(**_spec_args(data["spec"]))
    record = _TaskRecord(spec=spec, **_fields_of(data, _TASK_FIELDS))
    claimed = record.status == CLAIMED
    if record.status not in (OPEN, CLAIMED, DONE) or claimed != (type(record.token) is int):
        raise PeerError(f"ledger snapshot: task {spec.id} has a bad status or token")
    return record


def _robot_record(data: Mapping[str, Any]) -> _RobotRecord:
    spec = RobotSpec(**_spec_args(data["spec"]))
    return _RobotRecord(spec=spec, **_fields_of(data, _ROBOT_FIELDS))
