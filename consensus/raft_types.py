"""The Raft core's public value types: configuration, Ready, effects, membership changes.

Theory of operation
-------------------
``RaftNode`` (consensus.raft) takes a ``RaftConfig`` and, after a crash, a
``PersistentState``; each of its inputs returns a ``Ready`` whose fields are
what the caller must do, in order: persist, send, apply.  ``effects`` report
role and membership transitions for drivers and traces.  Membership changes
are single-server steps (Ongaro's thesis, §4.1); ``MembershipChange.apply_to``
keeps their legality rules as a table, one row per operation.

Invariants: every value here is frozen; a ``RaftConfig`` that exists has
``2 <= election_ticks``, ``1 <= heartbeat_ticks < election_ticks``; a
``MembershipChange`` only ever yields a valid ``Membership`` (at least one
voter, nobody both voter and learner) that differs from the current one by a
single server (``replace_voter``: add now, remove ``retiring`` in a later step).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from consensus.errors import UsageError
from consensus.raft_messages import Entry, Membership, RaftMessage, Snapshot


@dataclass(frozen=True)
class PlantedBugs:
    """TEST ONLY: deliberately broken rules, to prove the invariant checkers can fail."""

    commit_without_quorum: bool = False  # leader commits its own last entry alone (§5.3)
    skip_vote_term_check: bool = False  # grant a vote even after voting for another this term


@dataclass(frozen=True)
class RaftConfig:
    """Tunables; timeouts are in ticks (the election timeout is in [e, 2e), §5.2)."""

    election_ticks: int = 10
    heartbeat_ticks: int = 1
    learner_heartbeat_every: int = 1
    """Learners get every n-th heartbeat only.  They never campaign, so a heartbeat
    is for them only a retransmission and a commit carrier, and new entries and
    commits reach them at once anyway; with many learners the leader's fan-out
    is mostly these."""
    resend_every: int = 1
    """While a probing append to a peer is unacknowledged, every n-th heartbeat resends
    it (the others to that peer are skipped; keep it below ``election_ticks``)."""
    max_inflight: int = 1
    """Appends a replicating peer may have unacknowledged (etcd's MaxInflightMsgs);
    ``consensus.raft_progress`` explains the window."""
    pre_vote: bool = True
    check_quorum: bool = True
    max_entries_per_msg: int = 64
    snapshot_threshold: int | None = None  # ask for compaction after this many applied entries
    planted_bugs: PlantedBugs = PlantedBugs()

    def __post_init__(self) -> None:
        if self.election_ticks < 2:
            raise UsageError(f"RaftConfig.election_ticks: must be >= 2, got {self.election_ticks}")
        if not 1 <= self.heartbeat_ticks < self.election_ticks:
            raise UsageError("RaftConfig.heartbeat_ticks: must be in [1, election_ticks)")
        if not 1 <= self.resend_every < self.election_ticks:
            raise UsageError("RaftConfig.resend_every: must be in [1, election_ticks)")
        if self.learner_heartbeat_every < 1:
            raise UsageError("RaftConfig.learner_heartbeat_every: must be >= 1")
        if self.max_inflight < 1:
            raise UsageError("RaftConfig.max_inflight: must be >= 1")
        if self.max_entries_per_msg < 1:
            raise UsageError("RaftConfig.max_entries_per_msg: must be >= 1")
        if self.snapshot_threshold is not None and self.snapshot_threshold < 1:
            raise UsageError("RaftConfig.snapshot_threshold: must be None or >= 1")


@dataclass(frozen=True)
class HardState:
    """What must be on disk before any message is sent (§5, Figure 2 "persistent state")."""

    term: int
    vote: str | None
    commit: int


@dataclass(frozen=True)
class PersistentState:
    """What a restarting node reads back from its WAL."""

    hard_state: HardState
    entries: tuple[Entry, ...] = ()
    snapshot: Snapshot | None = None


@dataclass(frozen=True, slots=True)
class Send:
    to: str
    msg: RaftMessage


@dataclass(frozen=True, slots=True)
class BecameLeader:
    term: int


@dataclass(frozen=True, slots=True)
class BecameFollower:
    term: int
    leader: str | None


@dataclass(frozen=True, slots=True)
class LostLeadership:
    term: int


@dataclass(frozen=True, slots=True)
class MembershipChanged:
    voters: tuple[str, ...]
    learners: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class CompactionDue:
    """``snapshot_threshold`` entries were applied since the last snapshot: call ``compact``."""

    applied_index: int


Effect = BecameLeader | BecameFollower | LostLeadership | MembershipChanged | CompactionDue


@dataclass(frozen=True, slots=True)
class Ready:
    """What the caller must do after each input, in this order.

    1. Persist durably (fsync) before anything else -- a vote or an
       acknowledged entry must survive a crash: ``snapshot`` if set (it
       replaces the whole stored log: drop every stored entry), then
       ``hard_state`` if set, then ``entries``.  ``entries`` is a consecutive
       run whose first index may be <= the last stored index (a new leader
       overwrote a conflicting suffix, §5.3): delete every stored entry with
       index >= ``entries[0].index``, then append.
    2. Send ``messages`` (each ``Send.to`` a peer id).
    3. Apply: load ``snapshot.data`` into the state machine if set, then
       apply ``committed`` in index order, skipping entries whose ``kind`` is
       not ``"command"`` (no-ops and configuration entries).

    ``effects`` are notifications (role and membership changes, compaction
    due) for traces and drivers.  After ``RaftNode.compact`` the caller may
    persist ``node.snapshot`` and drop stored entries up to its index.  After
    a crash, rebuild the node with ``restore=PersistentState(hard_state,
    entries, snapshot)`` and load ``snapshot.data``; the next ``Ready``
    re-delivers the committed entries after the snapshot.
    """

    hard_state: HardState | None = None
    entries: tuple[Entry, ...] = ()
    messages: tuple[Send, ...] = ()
    committed: tuple[Entry, ...] = ()
    snapshot: Snapshot | None = None
    effects: tuple[Effect, ...] = ()


def _require(ok: bool, change: MembershipChange, why: str) -> None:
    if not ok:
        raise UsageError(f"propose_membership: cannot {change.op} {change.node!r}: {why}")


Members = tuple[frozenset[str], frozenset[str], str | None]


def _add_voter(v: frozenset[str], lr: frozenset[str], c: MembershipChange) -> Members:
    _require(c.node not in v | lr, c, "already a member (use promote_learner)")
    return v | {c.node}, lr, None


def _remove_voter(v: frozenset[str], lr: frozenset[str], c: MembershipChange) -> Members:
    _require(c.node in v and len(v) > 1, c, "not a voter, or the last voter")
    return v - {c.node}, lr, None


def _add_learner(v: frozenset[str], lr: frozenset[str], c: MembershipChange) -> Members:
    _require(c.node not in v | lr, c, "already a member")
    return v, lr | {c.node}, None


def _promote_learner(v: frozenset[str], lr: frozenset[str], c: MembershipChange) -> Members:
    _require(c.node in lr, c, "not a learner")
    return v | {c.node}, lr - {c.node}, None


def _remove_learner(v: frozenset[str], lr: frozenset[str], c: MembershipChange) -> Members:
    _require(c.node in lr, c, "not a learner")
    return v, lr - {c.node}, None


def _replace_voter(v: frozenset[str], lr: frozenset[str], c: MembershipChange) -> Members:
    _require(c.replaces in v and c.node not in v, c, f"{c.replaces!r} must vote, the node not")
    return v | {c.node}, lr - {c.node}, c.replaces


_CHANGES: dict[str, Callable[[frozenset[str], frozenset[str], MembershipChange], Members]] = {
    "add_voter": _add_voter,
    "remove_voter": _remove_voter,
    "add_learner": _add_learner,
    "promote_learner": _promote_learner,
    "remove_learner": _remove_learner,
    "replace_voter": _replace_voter,  # step 1 of 2; the leader proposes "remove retiring" next
}
"""The single-server changes (thesis §4.1), as a rule table: op -> new (voters, learners)."""


@dataclass(frozen=True)
class MembershipChange:
    """One single-server membership change; ``replaces`` only for ``replace_voter``."""

    op: str
    node: str
    replaces: str | None = None

    def __post_init__(self) -> None:
        if self.op not in _CHANGES:
            raise UsageError(f"MembershipChange.op: expected one of {sorted(_CHANGES)}")
        if (self.op == "replace_voter") != (self.replaces is not None):
            raise UsageError("MembershipChange.replaces: required by replace_voter, else None")

    def apply_to(self, current: Membership) -> Membership:
        voters, learners, retiring = _CHANGES[self.op](
            frozenset(current.voters), frozenset(current.learners), self
        )
        return Membership(
            voters=tuple(sorted(voters)), learners=tuple(sorted(learners)), retiring=retiring
        )
