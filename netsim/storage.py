"""Raft durable state for the simulator: a log model, and storage that forgets on a crash.

Theory of operation
-------------------
Durable Raft state is replayed from *records*, applied in order to a
``StoredLog`` (the same rules serve this module and the on-disk
``swarm.wal.WriteAheadLog``, so the two cannot drift apart):

=============  ============================================================
record         effect on the stored log
=============  ============================================================
``HardState``  replaces the hard state (term, vote, commit): last one wins
``Entry``      deletes every stored entry with index >= ``entry.index``,
               then appends it (a new leader overwrote a conflicting
               suffix, §5.3); an entry already covered by the snapshot
               is ignored
``Snapshot``   §7: if the log holds the snapshot's last entry (same index
               and term) the entries after it are kept (compaction, after
               ``RaftNode.compact``), else every entry is dropped (an
               installed snapshot, ``Ready.snapshot``, which ``RaftNode``
               only emits when its log lacks that entry)
=============  ============================================================

``save(hard_state, entries, snapshot)`` turns one ``Ready`` into records in
the Ready's order (snapshot, hard state, entries) after checking they make
a log without gaps (``UsageError`` otherwise, and nothing is recorded).

``MemoryStorage`` keeps two views: *synced* records (durable) and *pending*
ones (written, not yet fsynced).  ``save`` appends to pending, ``sync``
makes pending durable, ``crash`` discards exactly the pending records, and
``load`` replays only the synced ones.  Pure: no files, clocks or randomness.

Simulator contract: for every ``Ready`` the simulator calls ``save`` then
``sync`` *before* sending the Ready's messages, so a vote or an
acknowledgement is never sent before the state it promises is durable
(Figure 2, "updated on stable storage before responding to RPCs").
``send_before_sync`` is a planted bug for tests elsewhere: when True the
simulator sends first and syncs afterwards, so a crash in between loses a
promise already made; the invariant checkers must catch it.  This module
only stores the switch.

Invariants: ``StoredLog.entries[k].index == offset + 1 + k``; after
``crash``, ``load()`` equals ``load()`` at the last ``sync``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from consensus.errors import UsageError
from consensus.raft_messages import Entry, Snapshot
from consensus.raft_types import HardState, PersistentState

Record = HardState | Entry | Snapshot
"""One durable record; see the table in the module docstring."""

INITIAL = HardState(term=0, vote=None, commit=0)


@dataclass
class StoredLog:
    """Durable Raft state rebuilt from records: hard state, snapshot, entries after it."""

    hard_state: HardState = INITIAL
    snapshot: Snapshot | None = None
    entries: list[Entry] = field(default_factory=list)

    @property
    def offset(self) -> int:
        """Index of the last entry the snapshot covers (0: no snapshot)."""
        return self.snapshot.index if self.snapshot is not None else 0

    @property
    def last_index(self) -> int:
        return self.offset + len(self.entries)

    def holds(self, snapshot: Snapshot) -> bool:
        """§7: does the log contain the snapshot's last entry (same index and term)?"""
        index = snapshot.index
        if index == self.offset:
            return (self.snapshot.term if self.snapshot is not None else 0) == snapshot.term
        return self.offset < index <= self.last_index and self.entry(index).term == snapshot.term

    def entry(self, index: int) -> Entry:
        return self.entries[index - self.offset - 1]

    def apply(self, record: Record) -> None:
        """Apply one record (the table in the module docstring); never fails."""
        if isinstance(record, HardState):
            self.hard_state = record
        elif isinstance(record, Entry):
            self._apply_entry(record)
        else:
            self._apply_snapshot(record)

    def _apply_entry(self, entry: Entry) -> None:
        if entry.index > self.offset:
            del self.entries[entry.index - self.offset - 1 :]
            self.entries.append(entry)

    def _apply_snapshot(self, snapshot: Snapshot) -> None:
        keep = self.entries[snapshot.index - self.offset :] if self.holds(snapshot) else []
        self.snapshot, self.entries = snapshot, keep

    def copy(self) -> StoredLog:
        return StoredLog(self.hard_state, self.snapshot, list(self.entries))

    def state(self) -> PersistentState:
        """What ``RaftNode(..., restore=...)`` takes."""
        return PersistentState(self.hard_state, tuple(self.entries), self.snapshot)


def batch(
    log: StoredLog,
    hard_state: HardState | None,
    entries: Sequence[Entry],
    snapshot: Snapshot | None,
) -> list[Record]:
    """The records of one save, in Ready order; ``UsageError`` if they would break ``log``."""
    if hard_state is not None:
        _check_hard_state(hard_state)
    last_index = log.last_index
    if snapshot is not None:
        _check_snapshot(log, snapshot)
        last_index = last_index if log.holds(snapshot) else snapshot.index
    _check_entries(entries, last_index)
    head: list[Record] = [snapshot] if snapshot is not None else []
    return head + ([hard_state] if hard_state is not None else []) + list(entries)


def must_sync(log: StoredLog, records: Sequence[Record]) -> bool:
    """Whether a batch written after ``log`` must be fsynced before the Ready's
    messages leave (etcd's ``MustSync``): it holds an entry or a snapshot, or a
    hard state whose term or vote differs from the stored one.  A batch that only
    advances ``commit`` need not be: the commit index is not a promise to anyone
    (a restarted node relearns it from the leader, and it never exceeds entries
    that were synced), so losing it in a crash is safe."""
    term, vote = log.hard_state.term, log.hard_state.vote
    for record in records:
        if not isinstance(record, HardState):
            return True
        if (record.term, record.vote) != (term, vote):
            return True
    return False


def _check_hard_state(hard: HardState) -> None:
    if not isinstance(hard, HardState):
        raise UsageError(f"save.hard_state: expected HardState, got {type(hard).__name__}")
    numbers_ok = all(type(n) is int and 0 <= n < 2**64 for n in (hard.term, hard.commit))
    if not numbers_ok or not (hard.vote is None or type(hard.vote) is str):
        raise UsageError(f"save.hard_state: term/commit must be u64, vote str or None: {hard}")


def _check_snapshot(log: StoredLog, snapshot: Snapshot) -> None:
    if not isinstance(snapshot, Snapshot):
        raise UsageError(f"save.snapshot: expected Snapshot, got {type(snapshot).__name__}")
    if snapshot.index < log.offset:
        raise UsageError(
            f"save.snapshot: index {snapshot.index} is older than the stored one ({log.offset})"
        )


def _check_entries(entries: Sequence[Entry], last_index: int) -> None:
    if any(not isinstance(e, Entry) for e in entries):
        raise UsageError("save.entries: expected a sequence of Entry")
    for previous, entry in zip(entries, entries[1:]):
        if entry.index != previous.index + 1:
            raise UsageError(f"save.entries: index {entry.index} follows {previous.index}")
    if entries and entries[0].index > last_index + 1:
        raise UsageError(
            f"save.entries: first index {entries[0].index} leaves a gap after {last_index}"
        )


@dataclass
class MemoryStorage:
    """Synced and pending records of one simulated robot (see the module docstring)."""

    send_before_sync: bool = False
    """PLANTED BUG, tests only: the simulator sends a Ready's messages before ``sync``."""

    _durable: StoredLog = field(default_factory=StoredLog)
    _head: StoredLog = field(default_factory=StoredLog)
    _pending: list[Record] = field(default_factory=list)

    def save(
        self,
        hard_state: HardState | None = None,
        entries: Sequence[Entry] = (),
        snapshot: Snapshot | None = None,
    ) -> None:
        """Record one Ready's state as pending (not durable until ``sync``)."""
        records = batch(self._head, hard_state, entries, snapshot)
        for record in records:
            self._head.apply(record)
        self._pending.extend(records)

    def sync(self) -> None:
        """Make every pending record durable (the simulated fsync)."""
        for record in self._pending:
            self._durable.apply(record)
        self._pending.clear()

    def crash(self) -> None:
        """Lose exactly what was not synced."""
        self._pending.clear()
        self._head = self._durable.copy()

    def load(self) -> PersistentState:
        """The durable state, as a restarting node reads it."""
        return self._durable.state()

    @property
    def pending(self) -> int:
        """How many records a crash now would lose."""
        return len(self._pending)
