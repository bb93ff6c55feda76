"""Per-robot write-ahead log on disk: Raft's term, vote, entries and snapshot survive a crash.

Theory of operation
-------------------
A robot's WAL is a directory holding one file, ``wal.log``: an 8-byte magic
header (``MAGIC``) followed by records, each::

    length  u32 big-endian   bytes of payload
    crc     u32 big-endian   CRC-32 of type byte + payload
    type    u8               HARD_STATE | ENTRY | SNAPSHOT | COMMIT
    payload                  see below

``ENTRY`` and ``SNAPSHOT`` payloads are ``swarm.wire.encode`` of the message;
``HARD_STATE`` is ``>QQB`` (term, commit, has-vote) then the vote as UTF-8;
``COMMIT`` is ``>I``, the number of records in the batch it closes.  The
records mean what ``netsim.storage`` says (a hard state replaces the last
one; an entry at index i first deletes stored entries >= i; a snapshot keeps
the entries after it only if the log holds its last entry, §7).

fsync points: ``save`` writes one *batch* (the Ready's records, then a
``COMMIT``), flushes, and calls ``os.fsync`` on the file once before it
returns, so the caller may then send the Ready's votes and acknowledgements
-- unless the batch only moves the commit index (``netsim.storage.must_sync``,
etcd's rule): that is written and flushed but not fsynced, and a crash may
lose it (a later fsync makes it durable with everything before it).
A save with a snapshot rotates instead: it writes the whole resulting state
(snapshot, hard state, later entries) to ``wal.log.tmp``, fsyncs it, renames
it over ``wal.log`` and fsyncs the directory; creating a new WAL does the
same, so ``wal.log`` always exists whole.  An empty save writes nothing.

Recovery rule (``open``): a leftover ``wal.log.tmp`` (a crash during
rotation) is deleted; the old ``wal.log`` is intact.  Records are read until
the first short record or CRC mismatch; only whole batches count, so a torn
save is lost entirely, never half-applied.  Like etcd, the scan stops at the
first bad record even when valid records follow it (corruption in the
middle cuts everything from that batch on): the file is truncated at the end
of the last whole batch and fsynced, and ``recovery`` reports it.  A file
without ``MAGIC``, or with a record whose CRC is right but whose contents are
not (a bug, not a crash), raises ``UsageError`` naming the file.

Limits: a snapshot or entry must fit one wire frame (``wire.MAX_FRAME``).
After an ``OSError`` in ``save`` the WAL refuses further writes: its file
may hold a partial batch (reopen to recover).  One process per directory.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from consensus.errors import MalformedMessage, UsageError
from consensus.raft_messages import Entry, Snapshot
from consensus.raft_types import HardState, PersistentState, Ready
from netsim.storage import Record, StoredLog, batch, must_sync
from swarm import wire

MAGIC = b"SWRMWAL\x01"
LOG_NAME, TEMP_NAME = "wal.log", "wal.log.tmp"
HARD_STATE, ENTRY, SNAPSHOT, COMMIT = 1, 2, 3, 4
HEADER = struct.Struct(">IIB")  # length, crc, type
HARD = struct.Struct(">QQB")  # term, commit, has-vote
COUNT = struct.Struct(">I")


@dataclass(frozen=True)
class Recovery:
    """What ``open`` found: records replayed (batch markers excluded), bytes cut off the tail."""

    records: int
    cut_bytes: int


@dataclass(frozen=True)
class Scan:
    """The whole batches of a log file; ``good_end`` is the offset just after the last one."""

    records: list[Record]
    good_end: int


class WriteAheadLog:
    """One robot's durable Raft state in a directory (see the module docstring)."""

    def __init__(self, path: Path, log: StoredLog, recovery: Recovery) -> None:
        self.path, self.recovery = path, recovery
        self._log = log
        self._file: BinaryIO | None = open(path / LOG_NAME, "ab")
        self._failed = False

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> WriteAheadLog:
        """Create the WAL in ``path``, or recover it; see ``recovery`` for what was cut."""
        directory = Path(path)
        directory.mkdir(parents=True, exist_ok=True)
        if (directory / TEMP_NAME).exists():
            (directory / TEMP_NAME).unlink()  # a rotation that never reached its rename
            _fsync_dir(directory)
        if not (directory / LOG_NAME).exists():
            _write_atomically(directory, b"")
        log, recovery = _recover(directory / LOG_NAME)
        return cls(directory, log, recovery)

    def save(
        self,
        hard_state: HardState | None = None,
        entries: Sequence[Entry] = (),
        snapshot: Snapshot | None = None,
    ) -> None:
        """Persist one Ready (snapshot, hard state, entries); durable when this returns."""
        writer = self._writable()
        records = batch(self._log, hard_state, entries, snapshot)
        if records and snapshot is not None:
            self._rotate(writer, records)
        elif records:
            self._append(writer, records)

    def save_all(self, readies: Sequence[Ready]) -> None:
        """Persist several Readys (in order) as one batch with one fsync; a Ready
        with a snapshot goes through ``save`` (it rewrites the file)."""
        if any(r.snapshot is not None for r in readies):
            for r in readies:
                self.save(r.hard_state, r.entries, r.snapshot)
            return
        log, records = self._log.copy(), []
        for r in readies:
            more = batch(log, r.hard_state, r.entries, None)
            for record in more:
                log.apply(record)
            records += more
        if records:
            self._append(self._writable(), records)

    def load(self) -> PersistentState:
        """Replay the file from disk: the state the next ``RaftNode(restore=...)`` takes."""
        file = self.path / LOG_NAME
        data = file.read_bytes()
        scan = _scan(file, data)
        if scan.good_end != len(data):
            raise UsageError(f"{file}: damaged while open (bad record at {scan.good_end})")
        return _replay(scan.records).state()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> WriteAheadLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _writable(self) -> BinaryIO:
        if self._file is None:
            raise UsageError(f"WriteAheadLog({self.path}): closed")
        if self._failed:
            raise UsageError(f"WriteAheadLog({self.path}): an earlier write failed; reopen it")
        return self._file

    def _append(self, writer: BinaryIO, records: list[Record]) -> None:
        data = _encode_batch(records)  # may refuse (UsageError) before anything is written
        self._failed = True  # until the batch is durable; an OSError leaves it set
        writer.write(data)
        writer.flush()
        if must_sync(self._log, records):
            os.fsync(writer.fileno())
        for record in records:
            self._log.apply(record)
        self._failed = False

    def _rotate(self, writer: BinaryIO, records: list[Record]) -> None:
        """Compaction: the resulting state as a fresh file, atomically replacing the old one."""
        after = self._log.copy()
        for record in records:
            after.apply(record)
        head: list[Record] = [after.snapshot] if after.snapshot is not None else []
        data = _encode_batch([*head, after.hard_state, *after.entries])
        self._failed = True
        _write_atomically(self.path, data)
        writer.close()
        self._file = open(self.path / LOG_NAME, "ab")
        self._log, self._failed = after, False


# ---- files -------------------------------------------------------------------------------


def _write_atomically(directory: Path, batches: bytes) -> None:
    """Write temp, fsync, rename over the log, fsync the directory."""
    temp = directory / TEMP_NAME
    with open(temp, "wb") as out:
        out.write(MAGIC + batches)
        out.flush()
        os.fsync(out.fileno())
    os.replace(temp, directory / LOG_NAME)
    _fsync_dir(directory)


def _fsync_dir(directory: Path) -> None:
    """Make a rename or unlink in ``directory`` durable (POSIX)."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _recover(file: Path) -> tuple[StoredLog, Recovery]:
    """Replay ``file``; cut (truncate and fsync) anything after its last whole batch."""
    data = file.read_bytes()
    scan = _scan(file, data)
    if scan.good_end < len(data):
        with open(file, "r+b") as out:
            out.truncate(scan.good_end)
            out.flush()
            os.fsync(out.fileno())
    return _replay(scan.records), Recovery(len(scan.records), len(data) - scan.good_end)


def _replay(records: list[Record]) -> StoredLog:
    log = StoredLog()
    for record in records:
        log.apply(record)
    return log


# ---- record format -------------------------------------------------------------------------


def _encode_batch(records: list[Record]) -> bytes:
    frames = [_frame(*_encode_record(r)) for r in records]
    return b"".join(frames) + _frame(COMMIT, COUNT.pack(len(records)))


def _frame(kind: int, payload: bytes) -> bytes:
    crc = zlib.crc32(bytes([kind]) + payload)
    return HEADER.pack(len(payload), crc, kind) + payload


def _encode_record(record: Record) -> tuple[int, bytes]:
    if isinstance(record, HardState):
        vote = b"" if record.vote is None else record.vote.encode()
        return HARD_STATE, HARD.pack(record.term, record.commit, record.vote is not None) + vote
    return (ENTRY if isinstance(record, Entry) else SNAPSHOT), wire.encode(record)


def _scan(file: Path, data: bytes) -> Scan:
    """Read records up to the first torn or corrupt one; keep only whole batches."""
    if data[: len(MAGIC)] != MAGIC:
        raise UsageError(f"{file}: not a swarm write-ahead log (bad magic header)")
    kept: list[Record] = []
    batch_records: list[Record] = []
    good_end = position = len(MAGIC)
    while (read := _read_frame(data, position)) is not None:
        kind, payload, position = read
        if kind != COMMIT:
            batch_records.append(_decode_record(file, kind, payload))
            continue
        if COUNT.unpack(payload) != (len(batch_records),):
            raise UsageError(f"{file}: batch ending at {position} has the wrong record count")
        kept += batch_records
        batch_records, good_end = [], position
    return Scan(kept, good_end)


def _read_frame(data: bytes, position: int) -> tuple[int, bytes, int] | None:
    """(type, payload, next position), or None at the end, a short record or a bad CRC."""
    if position + HEADER.size > len(data):
        return None
    length, crc, kind = HEADER.unpack_from(data, position)
    start = position + HEADER.size
    payload = data[start : start + length]
    if len(payload) != length or zlib.crc32(bytes([kind]) + payload) != crc:
        return None
    return kind, payload, start + length


def _decode_record(file: Path, kind: int, payload: bytes) -> Record:
    """A CRC-valid record; contents that do not parse are a bug, not a torn write."""
    try:
        if kind == HARD_STATE:
            term, commit, has_vote = HARD.unpack_from(payload)
            vote = payload[HARD.size :].decode() if has_vote else None
            return HardState(term=term, vote=vote, commit=commit)
        message = wire.decode(payload)
    except (struct.error, UnicodeDecodeError, MalformedMessage) as exc:
        raise UsageError(f"{file}: unreadable record of type {kind}: {exc}") from None
    if (kind, type(message)) not in ((ENTRY, Entry), (SNAPSHOT, Snapshot)):
        raise UsageError(f"{file}: record of type {kind} holds {type(message).__name__}")
    record: Entry | Snapshot = message
    return record
