"""One Raft replica's state, its read-only views, and the assembly of each ``Ready``.

Theory of operation
-------------------
``NodeState`` holds everything a replica knows (paper Figure 2): persistent
state (``term``, ``vote``, the log), volatile state (commit index, role,
leader, timers) and the per-role state (``RoleState``: votes of a campaign, or
a leader's ``Tracker``).  ``consensus.raft.RaftNode`` adds the transitions.
Outputs accumulate in an outbox and an effects list while one input is
handled; ``_ready`` then hands them out together with the hard state (if it
changed), the entries not yet handed to storage, and the newly committed
entries, and clears them.

Invariants: ``applied <= commit <= last_index``; ``unstable_from - 1`` is the
last index storage has been told about (entries from there on go in the next
``Ready``); after ``_ready`` the outbox and effects are empty; the membership
is always the latest configuration in the log (thesis §4.1), else the
snapshot's, else the bootstrap voters and learners.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from consensus.errors import UsageError
from consensus.raft_log import RaftLog
from consensus.raft_messages import (
    ENTRY_CONFIG,
    Entry,
    Membership,
    RaftMessage,
    Snapshot,
    decode_membership,
)
from consensus.raft_progress import Tracker
from consensus.raft_types import (
    CompactionDue,
    Effect,
    HardState,
    PersistentState,
    RaftConfig,
    Ready,
    Send,
)

FOLLOWER = "follower"
PRE_CANDIDATE = "pre_candidate"
CANDIDATE = "candidate"
LEADER = "leader"
LEARNER = "learner"


@dataclass
class RoleState:
    """Per-role volatile state, reset on every role change."""

    votes: dict[str, bool] = field(default_factory=dict)
    progress: Tracker = field(default_factory=Tracker)


class NodeState:
    """The state of one replica; see consensus.raft.RaftNode for the transitions."""

    def __init__(
        self,
        node_id: str,
        voters: Sequence[str],
        learners: Sequence[str],
        rng: np.random.Generator,
        config: RaftConfig = RaftConfig(),  # noqa: B008 -- frozen, so sharing is safe
        restore: PersistentState | None = None,
    ) -> None:
        if type(node_id) is not str or not node_id:
            raise UsageError("RaftNode.node_id: must be a non-empty string")
        self._id, self._rng, self._config = node_id, rng, config
        self._bootstrap = Membership(voters=tuple(sorted(voters)), learners=tuple(sorted(learners)))
        restore = restore or PersistentState(HardState(term=0, vote=None, commit=0))
        self._log = RaftLog(restore.snapshot, restore.entries)
        hard = restore.hard_state
        self._term, self._vote = hard.term, hard.vote
        self._commit = min(max(hard.commit, self._log.offset), self._log.last_index)
        self._applied = self._log.offset  # the application restores the snapshot itself
        self._persisted = hard
        self._unstable_from = self._log.last_index + 1
        self._membership = self._membership_at(self._log.last_index)
        self._leader: str | None = None
        self._role = self._follower_role()
        self._state = RoleState()
        self._pending_config_index = 0
        self._compaction_asked = self._log.offset
        self._election_elapsed = self._heartbeat_elapsed = self._randomized_timeout = 0
        self._heartbeats = (
            0  # sent by this leader: every learner_heartbeat_every-th reaches learners
        )
        self._outbox: list[Send] = []
        self._effects: list[Effect] = []
        self._installed: Snapshot | None = None
        self._reset_election_timer()

    # ---- observers -------------------------------------------------------------------

    @property
    def id(self) -> str:
        return self._id

    @property
    def term(self) -> int:
        return self._term

    @property
    def vote(self) -> str | None:
        return self._vote

    @property
    def role(self) -> str:
        return self._role

    @property
    def leader(self) -> str | None:
        return self._leader

    @property
    def commit_index(self) -> int:
        return self._commit

    @property
    def last_index(self) -> int:
        return self._log.last_index

    @property
    def voters(self) -> tuple[str, ...]:
        return self._membership.voters

    @property
    def learners(self) -> tuple[str, ...]:
        return self._membership.learners

    @property
    def membership(self) -> Membership:
        return self._membership

    @property
    def log(self) -> tuple[Entry, ...]:
        """Entries after the snapshot (for tests and storage checks)."""
        return tuple(self._log.entries)

    @property
    def snapshot(self) -> Snapshot | None:
        return self._log.snapshot

    @property
    def hard_state(self) -> HardState:
        return HardState(term=self._term, vote=self._vote, commit=self._commit)

    @property
    def progress(self) -> dict[str, tuple[int, int]]:
        """Leader only: peer -> (match_index, next_index)."""
        return {p: (pr.match, pr.next) for p, pr in sorted(self._state.progress.peers.items())}

    def _membership_at(self, index: int) -> Membership:
        for entry in reversed(self._log.slice(self._log.offset + 1, index)):
            if entry.kind == ENTRY_CONFIG:
                return decode_membership(entry.command)
        snapshot = self._log.snapshot
        return snapshot.membership if snapshot is not None else self._bootstrap

    def _promotable(self) -> bool:
        return self._id in self._membership.voters

    def _follower_role(self) -> str:
        return FOLLOWER if self._promotable() else LEARNER

    def _quorum(self) -> int:
        return len(self._membership.voters) // 2 + 1

    def _peers(self, with_learners: bool = True) -> list[str]:
        members = self._membership.voters + (self._membership.learners if with_learners else ())
        return sorted(m for m in members if m != self._id)

    def _send(self, to: str, msg: RaftMessage) -> None:
        self._outbox.append(Send(to=to, msg=msg))

    def _ready(self) -> Ready:
        hard = self.hard_state
        changed = hard if hard != self._persisted else None
        self._persisted = hard
        entries = self._log.slice(self._unstable_from, self._log.last_index)
        self._unstable_from = self._log.last_index + 1
        committed = self._log.slice(self._applied + 1, self._commit)
        self._applied = self._commit
        self._ask_compaction()
        ready = Ready(
            changed, entries, tuple(self._outbox), committed, self._installed, tuple(self._effects)
        )
        self._outbox, self._effects, self._installed = [], [], None
        return ready

    def _ask_compaction(self) -> None:
        threshold = self._config.snapshot_threshold
        if threshold is not None and self._applied - self._compaction_asked >= threshold:
            self._compaction_asked = self._applied
            self._effects.append(CompactionDue(applied_index=self._applied))

    def _reset_election_timer(self) -> None:
        """§5.2: a fresh random timeout in [election_ticks, 2 * election_ticks)."""
        ticks = self._config.election_ticks
        self._election_elapsed = 0
        self._randomized_timeout = ticks + int(self._rng.integers(0, ticks))
