"""The per-robot write-ahead log (swarm.wal) and the simulator's storage (netsim.storage).

Every durable state is compared with ``Reference``, a deliberately dumb model
of the ``Ready`` storage contract (a dict of entries, rebuilt on each save),
written independently of ``netsim.storage.StoredLog`` which both stores use.
Torn tails and flipped bytes are tried at every byte of the damaged batch;
fsync is observed by wrapping ``os.fsync``.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from consensus.errors import UsageError
from consensus.raft import HardState, PersistentState, RaftConfig, RaftNode, Ready
from consensus.raft_messages import (
    ENTRY_COMMAND,
    ENTRY_NOOP,
    Entry,
    Membership,
    RequestVote,
    Snapshot,
    VoteResponse,
)
from netsim import storage as storage_module
from netsim.storage import MemoryStorage
from swarm import wal as wal_module
from swarm.wal import LOG_NAME, MAGIC, TEMP_NAME, Recovery, WriteAheadLog

SETTINGS = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
MEMBERS = Membership(voters=("r1",), learners=())
Save = tuple[HardState | None, tuple[Entry, ...], Snapshot | None]


@dataclass
class Reference:
    """The Ready contract, spelled out as simply as possible."""

    hard: HardState = HardState(term=0, vote=None, commit=0)
    snapshot: Snapshot | None = None
    log: dict[int, Entry] = field(default_factory=dict)

    @property
    def offset(self) -> int:
        return self.snapshot.index if self.snapshot else 0

    @property
    def last(self) -> int:
        return max(self.log, default=self.offset)

    def term_at(self, index: int) -> int | None:
        if index == self.offset:
            return self.snapshot.term if self.snapshot else 0
        return self.log[index].term if index in self.log else None

    def save(self, hard: HardState | None, entries: tuple[Entry, ...], snap: Snapshot | None):
        if snap is not None:  # §7: keep what follows the snapshot only if we hold its entry
            holds = self.term_at(snap.index) == snap.term
            self.log = {i: e for i, e in self.log.items() if i > snap.index} if holds else {}
            self.snapshot = snap
        self.hard = hard or self.hard
        for entry in entries:
            if entry.index > self.offset:
                self.log = {i: e for i, e in self.log.items() if i < entry.index}
                self.log[entry.index] = entry

    def state(self) -> PersistentState:
        return PersistentState(
            self.hard, tuple(self.log[i] for i in sorted(self.log)), self.snapshot
        )

    def copy(self) -> Reference:
        return Reference(self.hard, self.snapshot, dict(self.log))


def entries(first: int, terms: list[int]) -> tuple[Entry, ...]:
    return tuple(
        Entry(term=t, index=first + k, command=f"c{first + k}".encode())
        for k, t in enumerate(terms)
    )


def snap(index: int, term: int, data: bytes = b"state") -> Snapshot:
    return Snapshot(index=index, term=term, membership=MEMBERS, data=data)


@st.composite
def saves(draw: st.DrawFn, ref: Reference) -> Save:
    """One valid save against ``ref``: hard state, a (maybe overwriting) run, a snapshot."""
    snapshot, last = None, ref.last
    kind = draw(st.sampled_from(["none", "none", "compact", "install"]))
    if kind == "compact":  # a point we hold: later entries survive
        index = draw(st.integers(ref.offset, last))
        snapshot = snap(index, ref.term_at(index) or 0)
    elif kind == "install":  # a point we do not hold: the log is replaced
        index = draw(st.integers(ref.offset, last + 3))
        term = draw(st.integers(1, 9).filter(lambda t: t != ref.term_at(index)))
        snapshot, last = snap(index, term, draw(st.binary(max_size=8))), index
    hard = draw(st.none() | hard_state())
    floor = snapshot.index if snapshot else ref.offset  # entries at <= floor are ignored
    first = draw(st.integers(max(1, floor - 1), last + 1))
    terms = sorted(draw(st.lists(st.integers(1, 9), max_size=4)))
    kinds = draw(st.lists(st.sampled_from([ENTRY_COMMAND, ENTRY_NOOP]), min_size=len(terms)))
    run = tuple(
        Entry(term=t, index=first + k, command=draw(st.binary(max_size=6)), kind=kinds[k])
        for k, t in enumerate(terms)
    )
    return hard, run, snapshot


def hard_state() -> st.SearchStrategy[HardState]:
    return st.builds(
        HardState,
        term=st.integers(0, 2**64 - 1),
        vote=st.none() | st.sampled_from(["r1", "r2", "ünïcode", ""]),
        commit=st.integers(0, 30),
    )


# ---- round trip and the reference model ------------------------------------------------


def test_round_trip_hard_state_entries_snapshot(tmp_path: Path) -> None:
    with WriteAheadLog.open(tmp_path) as wal:
        assert wal.recovery == Recovery(records=0, cut_bytes=0)
        wal.save(HardState(term=2, vote="r2", commit=1), entries(1, [1, 2, 2]))
        wal.save(None, (), snap(1, 1))
        expected = PersistentState(HardState(2, "r2", 1), entries(1, [1, 2, 2])[1:], snap(1, 1))
        assert wal.load() == expected
    with WriteAheadLog.open(tmp_path) as wal:
        assert wal.load() == expected
        assert wal.recovery == Recovery(records=4, cut_bytes=0)  # rewritten: snap, hard, 2, 3


def test_new_leader_overwrites_a_conflicting_suffix(tmp_path: Path) -> None:
    with WriteAheadLog.open(tmp_path) as wal:
        wal.save(HardState(1, "r1", 0), entries(1, [1, 1, 1, 1]))
        wal.save(HardState(2, None, 0), entries(3, [2]))  # §5.3: 3 and 4 go, the new 3 stays
        assert wal.load().entries == entries(1, [1, 1]) + entries(3, [2])


@given(data=st.data())
@SETTINGS
def test_wal_matches_the_reference_after_every_save_and_reopen(
    tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    path, ref = tmp_path_factory.mktemp("wal"), Reference()
    wal = WriteAheadLog.open(path)
    for _ in range(data.draw(st.integers(1, 10))):
        save = data.draw(saves(ref))
        ref.save(*save)
        wal.save(*save)
        assert wal.load() == ref.state()
        if data.draw(st.booleans()):
            wal.close()
            wal = WriteAheadLog.open(path)
            assert wal.recovery.cut_bytes == 0
            assert wal.load() == ref.state()
    wal.close()


@pytest.mark.parametrize(
    ("save", "why"),
    [
        ((None, entries(4, [1]), None), "leaves a gap"),
        ((None, entries(1, [1]) + entries(3, [1]), None), "follows"),
        ((None, (), snap(1, 1)), "older than the stored one"),
        ((HardState(-1, None, 0), (), None), "u64"),
    ],
)
def test_an_impossible_save_is_refused_and_writes_nothing(
    tmp_path: Path, save: Save, why: str
) -> None:
    with WriteAheadLog.open(tmp_path) as wal:
        wal.save(HardState(1, None, 0), entries(1, [1, 1]), None)
        wal.save(None, (), snap(2, 1))
        size = (tmp_path / LOG_NAME).stat().st_size
        with pytest.raises(UsageError, match=why):
            wal.save(*save)
        assert (tmp_path / LOG_NAME).stat().st_size == size


def test_an_entry_too_big_for_a_frame_is_refused_and_the_wal_stays_usable(tmp_path) -> None:
    huge = Entry(term=1, index=1, command=b"x" * (1 << 20))
    with WriteAheadLog.open(tmp_path) as wal:
        with pytest.raises(UsageError, match="MAX_FRAME"):
            wal.save(HardState(1, None, 0), (huge,))
        wal.save(HardState(1, None, 0), entries(1, [1]))
        assert wal.load() == PersistentState(HardState(1, None, 0), entries(1, [1]))


# ---- torn tails and corruption ---------------------------------------------------------


@pytest.fixture(name="history")
def _history(tmp_path: Path) -> tuple[bytes, list[int], list[PersistentState]]:
    """A log of five saves: its bytes, its size and state after each save (index 0: empty)."""
    ref, sizes, states = Reference(), [len(MAGIC)], [Reference().state()]
    plan: list[Save] = [
        (HardState(1, "r1", 0), entries(1, [1, 1]), None),
        (HardState(1, "r1", 2), entries(3, [1]), None),
        (HardState(2, "r2", 2), (), None),
        (None, entries(3, [2, 2, 2]), None),
        (HardState(2, "r2", 5), entries(6, [2]), None),
    ]
    with WriteAheadLog.open(tmp_path / "src") as wal:
        for save in plan:
            wal.save(*save)
            ref.save(*save)
            sizes.append((tmp_path / "src" / LOG_NAME).stat().st_size)
            states.append(ref.state())
    return (tmp_path / "src" / LOG_NAME).read_bytes(), sizes, states


def _reopen(directory: Path, data: bytes) -> WriteAheadLog:
    directory.mkdir()
    (directory / LOG_NAME).write_bytes(data)
    return WriteAheadLog.open(directory)


def _check_cut(directory: Path, data: bytes, sizes: list[int], states, batch: int) -> None:
    """Opening ``data`` keeps batches 1..``batch`` and cuts the file right after them."""
    with _reopen(directory, data) as wal:
        assert wal.load() == states[batch]
        assert wal.recovery.cut_bytes == len(data) - sizes[batch]
        assert (directory / LOG_NAME).stat().st_size == sizes[batch]
        wal.save(HardState(9, None, 0))  # the cut log takes new saves
        assert wal.load().hard_state == HardState(9, None, 0)


def test_a_torn_last_save_is_cut_at_every_byte(tmp_path: Path, history) -> None:
    data, sizes, states = history
    for end in range(sizes[-2], sizes[-1]):
        _check_cut(tmp_path / f"t{end}", data[:end], sizes, states, len(sizes) - 2)


@given(end=st.integers(len(MAGIC), 480))
@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
def test_a_tail_torn_anywhere_keeps_the_whole_saves_before_it(
    tmp_path_factory: pytest.TempPathFactory, history, end: int
) -> None:
    data, sizes, states = history
    end = min(end, len(data))
    whole = max(k for k, size in enumerate(sizes) if size <= end)
    _check_cut(tmp_path_factory.mktemp("torn") / "w", data[:end], sizes, states, whole)


@pytest.mark.parametrize("batch", [5, 2], ids=["last", "middle"])
def test_a_flipped_byte_cuts_its_save_and_everything_after(
    tmp_path: Path, history, batch: int
) -> None:
    """etcd's rule: stop at the first bad record, even if valid records follow it."""
    data, sizes, states = history
    for position in range(sizes[batch - 1], sizes[batch]):
        damaged = bytearray(data)
        damaged[position] ^= 0x5A
        _check_cut(tmp_path / f"f{position}", bytes(damaged), sizes, states, batch - 1)


@pytest.mark.parametrize("header", [b"", b"SWRM", b"NOTAWAL!", b"\x00" * 8])
def test_a_file_without_the_magic_header_is_refused_naming_it(tmp_path: Path, header) -> None:
    with pytest.raises(UsageError, match=LOG_NAME):
        _reopen(tmp_path / "w", header + b"\x00" * 20)


@pytest.mark.parametrize(
    "record", [(wal_module.ENTRY, b"not msgpack"), (99, b""), (wal_module.COMMIT, b"\0\0\0\7")]
)
def test_a_record_with_a_good_crc_but_bad_contents_is_a_bug_not_a_tear(
    tmp_path: Path, record: tuple[int, bytes]
) -> None:
    frame = wal_module._frame(*record)
    with pytest.raises(UsageError, match=LOG_NAME):
        _reopen(tmp_path / "w", MAGIC + frame + wal_module._frame(wal_module.COMMIT, b"\0\0\0\1"))


# ---- fsync -------------------------------------------------------------------------------


@dataclass
class FsyncSpy:
    """Wraps os.fsync: what each call made durable (size of a file, or a directory)."""

    calls: list[tuple[str, int]] = field(default_factory=list)

    def __call__(self, fd: int) -> None:
        info = os.fstat(fd)
        self.calls.append(("dir" if stat.S_ISDIR(info.st_mode) else "file", info.st_size))
        _REAL_FSYNC(fd)


_REAL_FSYNC = os.fsync


@pytest.fixture(name="spy")
def _spy(monkeypatch: pytest.MonkeyPatch) -> FsyncSpy:
    spy = FsyncSpy()
    monkeypatch.setattr(os, "fsync", spy)
    return spy


def test_each_save_fsyncs_its_bytes_before_returning(tmp_path: Path, spy: FsyncSpy) -> None:
    with WriteAheadLog.open(tmp_path) as wal:
        assert spy.calls[-1][0] == "dir"  # creation: the rename is durable too
        for term in range(1, 6):
            before = len(spy.calls)
            wal.save(HardState(term, "r1", 0), entries(term, [term]))
            size = (tmp_path / LOG_NAME).stat().st_size
            assert spy.calls[before:] == [("file", size)]  # one fsync, after the last write


def test_an_empty_save_writes_and_fsyncs_nothing(tmp_path: Path, spy: FsyncSpy) -> None:
    with WriteAheadLog.open(tmp_path) as wal:
        before, size = len(spy.calls), (tmp_path / LOG_NAME).stat().st_size
        wal.save(None, (), None)
        assert len(spy.calls) == before and (tmp_path / LOG_NAME).stat().st_size == size


def test_a_save_that_only_moves_the_commit_index_is_written_but_not_fsynced(
    tmp_path: Path, spy: FsyncSpy
) -> None:
    """etcd's MustSync: entries, a new term or a new vote are promises and are fsynced;
    a commit index alone is not, yet it is on disk for the next open to read."""
    with WriteAheadLog.open(tmp_path) as wal:
        wal.save(HardState(1, "r1", 0), entries(1, [1, 1]))
        before = len(spy.calls)
        wal.save(HardState(1, "r1", 2))
        assert spy.calls[before:] == []
        wal.save(HardState(1, "r2", 2))  # a new vote
        wal.save(HardState(2, "r2", 2))  # a new term
        wal.save(HardState(2, "r2", 2), entries(3, [2]))
        assert len(spy.calls) == before + 3
    with WriteAheadLog.open(tmp_path) as wal:
        assert wal.load().hard_state == HardState(2, "r2", 2)


def test_a_crash_after_an_unsynced_commit_keeps_every_promise(tmp_path: Path) -> None:
    """Losing an unsynced commit-only batch (its bytes torn off the tail) leaves the
    state of the last fsync: same term, vote and entries, an older commit index."""
    with WriteAheadLog.open(tmp_path) as wal:
        wal.save(HardState(1, "r1", 0), entries(1, [1, 1]))
        synced = (tmp_path / LOG_NAME).stat().st_size
        wal.save(HardState(1, "r1", 2))
    data = (tmp_path / LOG_NAME).read_bytes()
    for cut in range(synced, len(data)):
        (tmp_path / LOG_NAME).write_bytes(data[:cut])
        with WriteAheadLog.open(tmp_path) as wal:
            state = wal.load()
        assert state.hard_state == HardState(1, "r1", 0)
        assert state.entries == entries(1, [1, 1])


def test_a_compaction_fsyncs_the_new_file_then_the_directory(tmp_path: Path, spy) -> None:
    with WriteAheadLog.open(tmp_path) as wal:
        wal.save(HardState(1, "r1", 3), entries(1, [1, 1, 1, 1]))
        before = len(spy.calls)
        wal.save(None, (), snap(3, 1))
        size = (tmp_path / LOG_NAME).stat().st_size
        assert spy.calls[before:] == [("file", size), ("dir", spy.calls[-1][1])]
        assert not (tmp_path / TEMP_NAME).exists()


def test_a_failed_fsync_poisons_the_wal_until_reopened(tmp_path: Path, monkeypatch) -> None:
    wal = WriteAheadLog.open(tmp_path)
    wal.save(HardState(1, "r1", 0), entries(1, [1]))
    monkeypatch.setattr(os, "fsync", _raise_eio)
    with pytest.raises(OSError):
        wal.save(HardState(2, None, 0))
    monkeypatch.setattr(os, "fsync", _REAL_FSYNC)
    with pytest.raises(UsageError, match="earlier write failed"):
        wal.save(HardState(3, None, 0))
    wal.close()
    with WriteAheadLog.open(tmp_path) as again:  # the unsynced batch may or may not be there
        assert again.load().hard_state in (HardState(1, "r1", 0), HardState(2, None, 0))


def _raise_eio(*args: object) -> None:
    raise OSError(5, "Input/output error")


# ---- compaction --------------------------------------------------------------------------


def test_compaction_keeps_later_entries_and_drops_earlier_ones(tmp_path: Path) -> None:
    log = entries(1, [1, 1, 2, 2, 2, 3, 3, 3, 3, 3])
    with WriteAheadLog.open(tmp_path) as wal:
        wal.save(HardState(3, "r1", 8), log)
        full = (tmp_path / LOG_NAME).stat().st_size
        wal.save(None, (), snap(6, 3))
        assert wal.load() == PersistentState(HardState(3, "r1", 8), log[6:], snap(6, 3))
        assert (tmp_path / LOG_NAME).stat().st_size < full
    with WriteAheadLog.open(tmp_path) as wal:
        assert wal.recovery == Recovery(records=1 + 1 + 4, cut_bytes=0)
        assert wal.load().entries == log[6:]


def test_an_installed_snapshot_replaces_a_log_that_lacks_its_entry(tmp_path: Path) -> None:
    with WriteAheadLog.open(tmp_path) as wal:
        wal.save(HardState(2, None, 1), entries(1, [1, 1, 1]))
        wal.save(HardState(3, None, 5), entries(6, [3]), snap(5, 3))  # term 3 at 5: not ours
        assert wal.load() == PersistentState(HardState(3, None, 5), entries(6, [3]), snap(5, 3))


def test_a_crash_before_the_rename_leaves_the_old_log(tmp_path: Path, monkeypatch) -> None:
    wal = WriteAheadLog.open(tmp_path)
    wal.save(HardState(1, "r1", 2), entries(1, [1, 1, 1]))
    before = wal.load()
    monkeypatch.setattr(os, "replace", _raise_eio)
    with pytest.raises(OSError):
        wal.save(None, (), snap(2, 1))
    monkeypatch.undo()
    wal.close()
    assert (tmp_path / TEMP_NAME).exists()  # the crash left the half-done rotation behind
    with WriteAheadLog.open(tmp_path) as again:
        assert again.load() == before and not (tmp_path / TEMP_NAME).exists()


def test_a_torn_temp_file_is_deleted_durably(tmp_path: Path, spy: FsyncSpy) -> None:
    with WriteAheadLog.open(tmp_path) as wal:
        wal.save(HardState(1, "r1", 0), entries(1, [1]))
        before = wal.load()
    (tmp_path / TEMP_NAME).write_bytes(MAGIC + b"\x00\x00\x01")
    spy.calls.clear()
    with WriteAheadLog.open(tmp_path) as wal:
        assert wal.load() == before and not (tmp_path / TEMP_NAME).exists()
        assert spy.calls[0][0] == "dir"  # the unlink is made durable


def test_damage_behind_an_open_wal_is_reported_by_load(tmp_path: Path) -> None:
    with WriteAheadLog.open(tmp_path) as wal:
        wal.save(HardState(1, "r1", 0), entries(1, [1, 1]))
        data = bytearray((tmp_path / LOG_NAME).read_bytes())
        data[-12] ^= 0xFF
        (tmp_path / LOG_NAME).write_bytes(bytes(data))
        with pytest.raises(UsageError, match="damaged while open"):
            wal.load()


def test_a_closed_wal_refuses_saves(tmp_path: Path) -> None:
    wal = WriteAheadLog.open(tmp_path)
    wal.close()
    with pytest.raises(UsageError, match="closed"):
        wal.save(HardState(1, None, 0))


# ---- the simulator's storage -------------------------------------------------------------


@given(data=st.data())
@settings(max_examples=80, deadline=None)
def test_memory_storage_crash_loses_exactly_the_unsynced_suffix(data: st.DataObject) -> None:
    storage, head, durable = MemoryStorage(), Reference(), Reference()
    for _ in range(data.draw(st.integers(1, 25))):
        op = data.draw(st.sampled_from(["save", "save", "sync", "crash"]))
        if op == "save":
            save = data.draw(saves(head))
            head.save(*save)
            storage.save(*save)
        elif op == "sync":
            storage.sync()
            durable = head.copy()
        else:
            storage.crash()
            head = durable.copy()
            assert storage.pending == 0
        assert storage.load() == durable.state()
    storage.sync()
    assert storage.load() == head.state()


def test_memory_storage_is_pure_and_has_the_planted_bug_switch() -> None:
    source = Path(storage_module.__file__).read_text()
    for forbidden in ("import os", "import time", "import random", "numpy", "open("):
        assert forbidden not in source
    assert MemoryStorage().send_before_sync is False
    assert MemoryStorage(send_before_sync=True).send_before_sync is True


# ---- a real RaftNode through the WAL -----------------------------------------------------


def _persist(wal: WriteAheadLog, ready: Ready) -> Ready:
    wal.save(ready.hard_state, ready.entries, ready.snapshot)
    return ready


def test_a_raft_node_restarts_from_its_wal(tmp_path: Path) -> None:
    node = RaftNode("r1", ["r1"], [], np.random.default_rng(1), RaftConfig())
    applied: list[bytes] = []
    with WriteAheadLog.open(tmp_path) as wal:
        _persist(wal, node.campaign())
        assert node.role == "leader"
        for command in (b"a", b"b", b"c"):
            ready = _persist(wal, node.propose(command))
            applied += [e.command for e in ready.committed if e.kind == ENTRY_COMMAND]
    assert applied == [b"a", b"b", b"c"]
    with WriteAheadLog.open(tmp_path) as wal:
        restored = wal.load()
        again = RaftNode("r1", ["r1"], [], np.random.default_rng(2), restore=restored)
        assert (again.term, again.vote, again.log) == (node.term, node.vote, node.log)
        assert again.commit_index == node.commit_index == node.last_index
        redelivered = _persist(wal, again.campaign())
        assert [e.command for e in redelivered.committed if e.kind == ENTRY_COMMAND] == applied
        ready = _persist(wal, again.propose(b"d"))
        assert [e.index for e in ready.committed] == [again.last_index]
        assert again.term == node.term + 1
    with WriteAheadLog.open(tmp_path) as wal:
        assert wal.load().entries == again.log and wal.load().hard_state == again.hard_state


def test_a_vote_survives_a_restart_so_no_second_vote_in_that_term(tmp_path: Path) -> None:
    voters, config = ["r1", "r2", "r3"], RaftConfig(pre_vote=False)
    node = RaftNode("r1", voters, [], np.random.default_rng(1), config)
    with WriteAheadLog.open(tmp_path) as wal:
        ready = _persist(wal, node.campaign())  # persisted before the RequestVotes go out
    assert ready.hard_state == HardState(term=1, vote="r1", commit=0) and ready.messages
    with WriteAheadLog.open(tmp_path) as wal:
        again = RaftNode("r1", voters, [], np.random.default_rng(2), config, restore=wal.load())
    ask = RequestVote(term=1, last_log_index=0, last_log_term=0, pre_vote=False)
    replies = [s.msg for s in again.step("r2", ask).messages]
    assert replies == [VoteResponse(term=1, granted=False, pre_vote=False)]


def test_a_compacted_raft_node_restarts_from_snapshot_and_later_entries(tmp_path: Path) -> None:
    node = RaftNode("r1", ["r1"], [], np.random.default_rng(1))
    with WriteAheadLog.open(tmp_path) as wal:
        _persist(wal, node.campaign())
        for command in (b"a", b"b", b"c", b"d"):
            _persist(wal, node.propose(command))
        node.compact(3, b"state through 3")
        wal.save(snapshot=node.snapshot)
    with WriteAheadLog.open(tmp_path) as wal:
        restored = wal.load()
    again = RaftNode("r1", ["r1"], [], np.random.default_rng(2), restore=restored)
    assert again.snapshot == node.snapshot and again.log == node.log
    assert again.commit_index == node.commit_index


def test_save_all_is_the_saves_in_order_with_one_fsync(tmp_path: Path, monkeypatch) -> None:
    readies = [
        Ready(hard_state=HardState(1, "r1", 0), entries=entries(1, [1, 1, 1, 1])),
        Ready(hard_state=HardState(2, None, 0), entries=entries(3, [2])),  # overwrites 3, 4
        Ready(entries=entries(4, [2, 2])),
    ]
    with WriteAheadLog.open(tmp_path / "one-by-one") as wal:
        for r in readies:
            wal.save(r.hard_state, r.entries, r.snapshot)
        expected = wal.load()
    syncs: list[int] = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (syncs.append(fd), real_fsync(fd)))
    with WriteAheadLog.open(tmp_path / "batched") as wal:
        syncs.clear()
        wal.save_all(readies)
        assert len(syncs) == 1
        assert (
            wal.load()
            == expected
            == PersistentState(
                HardState(2, None, 0), entries(1, [1, 1]) + entries(3, [2, 2, 2]), None
            )
        )
    with WriteAheadLog.open(tmp_path / "batched") as wal:
        assert wal.load() == expected
