"""Safety checkers run after every simulated step (DESIGN §4, properties 5 and 6).

``RaftChecker`` verifies Figure 3 of the Raft paper over a whole history:

* election safety: at most one leader per term, ever;
* leader append-only: a leader never overwrites or deletes its entries;
* log matching: two logs with an entry of the same index and term agree on
  the whole prefix up to it (a digest chain keyed by (index, term));
* leader completeness: an entry committed in term T is in every leader of a
  later term;
* state machine safety: replicas apply the same entry at each index, each a
  gap-free prefix -- so every replica's applied log is a prefix of every other's.

``ExecutionChecker`` reads trace events: a robot's execution of a task runs
from its ``task_started`` to its ``task_completed``/``task_released`` or to
its ``fenced``, ``lease_expired`` or ``robot_crashed``; no two robots may
execute one task at overlapping times, and at most one completion of a task
may commit (``completion_committed``).

Both raise ``Violation(property, detail)``; they keep only what they need to
check incrementally, so calling them after every event stays cheap.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import islice
from typing import Any, Protocol

from consensus.raft import Entry, RaftNode
from consensus.raft_messages import Snapshot

ENDS = frozenset({"task_completed", "task_released"})
STOPS = frozenset({"fenced", "lease_expired", "robot_crashed", "robot_paused", "estop"})
"""A paused (SIGSTOPped) robot issues no commands, and the world halts a robot whose
velocity commands go stale (a watchdog), so a pause ends an execution; on resume
the robot re-announces ``task_started`` only if its lease still allows it."""


class Violation(AssertionError):
    def __init__(self, prop: str, detail: str) -> None:
        super().__init__(f"{prop}: {detail}")
        self.prop, self.detail = prop, detail


class NodeView(Protocol):
    """What the checker reads of a Raft node (``consensus.raft.RaftNode``)."""

    @property
    def id(self) -> str: ...
    @property
    def role(self) -> str: ...
    @property
    def term(self) -> int: ...
    @property
    def commit_index(self) -> int: ...
    @property
    def last_index(self) -> int: ...
    @property
    def log(self) -> tuple[Entry, ...]: ...
    @property
    def snapshot(self) -> Snapshot | None: ...


@dataclass(frozen=True)
class _Chained:
    """A log the checker has chained: from the prefix ending at ``start``, its entries
    and the digest after each (``RaftChecker._log_matching``)."""

    start: tuple[int, int]
    log: tuple[Entry, ...]
    digests: list[int]


@dataclass
class RaftChecker:
    """Figure 3's properties over the whole history of one cluster.

    Incremental, so that checking every node after every event stays cheap: what
    was checked of a node's log at its last check is not checked again while it
    holds (the same entries, by value), only what changed since.  Each shortcut
    rests on a property this checker has itself verified -- the digest chain only
    ever grows, a leader's log only grows in its term (append-only, checked first)
    -- so its verdicts are those of checking everything every time
    (``tests/test_invariants.py`` compares the two on random histories).  Positions
    are read as indices (entry k of a log holds index first + k): ``RaftLog`` keeps
    its entries without gaps by construction, and the checker relies on that."""

    leaders: dict[int, str] = field(default_factory=dict)
    leader_logs: dict[tuple[str, int], tuple[Entry, ...]] = field(default_factory=dict)
    """(leader, term) -> its log at its last check as leader in that term."""
    complete: dict[tuple[str, int], int] = field(default_factory=dict)
    """(leader, term) -> how many of ``committed`` (in commit order) it was shown to hold."""
    chain: dict[tuple[int, int], int] = field(default_factory=dict)
    chained: dict[str, _Chained] = field(default_factory=dict)
    committed: dict[int, tuple[Entry, int]] = field(default_factory=dict)
    applied: dict[int, Entry] = field(default_factory=dict)
    commits: dict[str, int] = field(default_factory=dict)
    seen_applied: dict[str, tuple[Sequence[Entry], int]] = field(default_factory=dict)

    def check(self, nodes: Mapping[str, RaftNode], applied: Mapping[str, Sequence[Entry]]) -> None:
        """Check every node (all of ``nodes``, each with its applied entries)."""
        for node_id, node in sorted(nodes.items()):
            self.check_node(node, applied.get(node_id, ()))

    def check_node(self, node: NodeView, applied: Sequence[Entry]) -> None:
        log = node.log  # a copy of the node's entries: read it once
        self._election_safety(node)
        self._log_matching(node, log)
        self._commits(node, log)
        self._state_machine(node.id, applied)
        if node.role == "leader":
            self._leader_append_only(node, log)
            self._leader_completeness(node, log)

    def forget(self, node_id: str) -> None:
        """A node crashed: its next incarnation replays its applied log from 0."""
        self.seen_applied.pop(node_id, None)
        self.commits.pop(node_id, None)
        self.chained.pop(node_id, None)

    def _election_safety(self, node: NodeView) -> None:
        if node.role == "leader" and self.leaders.setdefault(node.term, node.id) != node.id:
            raise Violation(
                "election safety", f"{self.leaders[node.term]} and {node.id} lead {node.term}"
            )

    def _leader_append_only(self, node: NodeView, log: tuple[Entry, ...]) -> None:
        """Every entry the leader held at its last check in this term, and has not
        compacted since, is still in its log, unchanged; its log did not shrink."""
        key = (node.id, node.term)
        before = self.leader_logs.get(key, ())
        self.leader_logs[key] = log
        if not before:
            return
        first = log[0].index if log else node.last_index + 1
        kept = before[max(0, first - before[0].index) :]  # not compacted since
        if log[: len(kept)] != kept:  # entries carry their index: equal means in place
            now = {e.index: e for e in log}
            for entry in kept:
                if now.get(entry.index) != entry:
                    raise Violation("leader append-only", f"{node.id} changed index {entry.index}")
        if before[-1].index > node.last_index:
            raise Violation("leader append-only", f"{node.id} shrank its log")

    def _log_matching(self, node: NodeView, log: tuple[Entry, ...]) -> None:
        """The digest chain keyed by (index, term): a log whose entry at some index
        and term follows another prefix than a log seen before breaks it.  Entries
        chained at the node's last check and still its log's prefix keep their
        digests (the chain's keys are only ever added)."""
        snap = node.snapshot
        start = (snap.index, snap.term) if snap is not None else (0, 0)
        digest = self.chain.get(start, hash("empty log") if start == (0, 0) else None)
        if digest is None:
            self.chained.pop(node.id, None)
            return  # a snapshot of entries never seen in any log: no prefix to compare
        known = self.chained.get(node.id)
        digests: list[int] = []
        if known is not None and known.start == start:
            same = _common_prefix(log, known.log)
            digests = known.digests[:same]
            digest = digests[-1] if same else digest
        for entry in log[len(digests) :]:
            digest = hash((digest, entry.term, entry.index, entry.kind, entry.command))
            if self.chain.setdefault((entry.index, entry.term), digest) != digest:
                raise Violation(
                    "log matching", f"{node.id} differs before ({entry.term},{entry.index})"
                )
            digests.append(digest)
        self.chained[node.id] = _Chained(start, log, digests)

    def _commits(self, node: NodeView, log: tuple[Entry, ...]) -> None:
        before = self.commits.get(node.id, 0)
        if node.commit_index < before:
            raise Violation("state machine safety", f"{node.id} commit went back")
        if node.commit_index == before:
            return
        self.commits[node.id] = node.commit_index
        for entry in log:
            if before < entry.index <= node.commit_index:
                known, _ = self.committed.setdefault(entry.index, (entry, node.term))
                if known != entry:
                    raise Violation("state machine safety", f"two entries commit at {entry.index}")

    def _leader_completeness(self, node: NodeView, log: tuple[Entry, ...]) -> None:
        """Every entry committed in an earlier term is in the leader's log (unless it
        compacted it).  Those shown at an earlier check of this leader and term stay
        shown: its log only grows in its term (append-only, checked just before)."""
        key = (node.id, node.term)
        shown = self.complete.get(key, 0)
        self.complete[key] = len(self.committed)
        if shown == len(self.committed):
            return
        first = log[0].index if log else node.last_index + 1
        now: dict[int, Entry] | None = None
        for index, (entry, term) in islice(self.committed.items(), shown, None):
            if term >= node.term or index < first:
                continue
            position = index - first
            if position < len(log) and log[position] == entry:
                continue  # entries carry their index: equal means present
            now = now if now is not None else {e.index: e for e in log}
            if now.get(index) != entry:
                raise Violation(
                    "leader completeness", f"leader {node.id}/{node.term} lacks {index}"
                )

    def _state_machine(self, node_id: str, applied: Sequence[Entry]) -> None:
        seen, count = self.seen_applied.get(node_id, (applied, 0))
        start = count if seen is applied else 0
        for k in range(start, len(applied)):
            entry = applied[k]
            if k > 0 and entry.index != applied[k - 1].index + 1:
                raise Violation("state machine safety", f"{node_id} applied with a gap")
            if self.applied.setdefault(entry.index, entry) != entry:
                raise Violation("state machine safety", f"{node_id} applied another {entry.index}")
        self.seen_applied[node_id] = (applied, len(applied))


def _common_prefix(a: tuple[Entry, ...], b: tuple[Entry, ...]) -> int:
    """How many leading entries ``a`` and ``b`` share (by value)."""
    n = min(len(a), len(b))
    if a[:n] == b[:n]:  # one C loop when nothing changed (identical entries)
        return n
    return next(k for k in range(n) if a[k] != b[k])


@dataclass
class ExecutionChecker:
    """No overlapping executions of one task; at most one committed completion.

    A ``Violation`` leaves the checker's state whole: the execution that caused a
    double execution is recorded as running, the first completion stays the one
    later ones are compared with.  So checking can go on past a violation and still
    see every later one (``violations``), each once: a robot re-announcing a task it
    already executes makes no new overlap, and a second completion every replica
    commits is one violation, not one per replica."""

    running: dict[str, dict[str, tuple[float, Any]]] = field(default_factory=dict)
    completions: dict[str, Any] = field(default_factory=dict)
    reported: set[tuple[str, Any]] = field(default_factory=set)
    """(task, token) of each other completion already reported."""

    def feed(self, events: Iterable[Mapping[str, Any]]) -> None:
        """Raise at the first violation (the events after it are not read)."""
        for event in events:
            self._event(event)

    def violations(self, events: Iterable[Mapping[str, Any]]) -> list[Violation]:
        """Every violation in ``events``, in order, reading on past each."""
        found = []
        for event in events:
            try:
                self._event(event)
            except Violation as exc:
                found.append(exc)
        return found

    def _event(self, e: Mapping[str, Any]) -> None:
        kind, robot = e["event"], str(e.get("robot"))
        if kind == "task_started":
            holders = self.running.setdefault(e["task"], {})
            others = {r: v for r, v in holders.items() if r != robot}
            again = robot in holders  # already executing: no overlap it did not make before
            holders[robot] = (e["t"], e["token"])
            if others and not again:
                raise _double_execution(e, robot, others)
        elif kind in ENDS:
            self.running.get(e["task"], {}).pop(robot, None)
        elif kind in STOPS:
            for holders in self.running.values():
                holders.pop(robot, None)
        elif kind == "completion_committed":
            task, token = e["task"], e["token"]
            first = self.completions.setdefault(task, token)
            if first != token and (task, token) not in self.reported:
                self.reported.add((task, token))
                raise Violation(
                    "double completion", f"{task} completed with tokens {first} and {token}"
                )


def _double_execution(
    e: Mapping[str, Any], robot: str, others: Mapping[str, tuple[float, Any]]
) -> Violation:
    who = ", ".join(f"{r} (token {tok}, since {t:g})" for r, (t, tok) in others.items())
    verb = "executes" if len(others) == 1 else "execute"
    return Violation(
        "double execution",
        f"{robot} started {e['task']} (token {e['token']}) at {e['t']:g} while {who} {verb} it",
    )
