"""A bounded memo keyed by object identity, for values derived from frozen objects.

Theory of operation
-------------------
Some values are costly to derive from an immutable object and asked for many
times over a short span: a broadcast table's C arrays (``cbba_fast.sent_of``:
every neighbour reads the same decoded table) and a nested message's packed
bytes (``swarm.wire``: a leader sends the same log entries to every follower).
``IdentityMemo`` keeps the last ``kept`` of them, keyed by ``id(obj)``.  Each
entry holds ``obj`` itself, so its id cannot be reused by another object while
the entry lives, and a hit is checked to be that very object.  The oldest entry
goes first (``OrderedDict.popitem``: O(1), where ``del d[next(iter(d))]`` scans
the deleted slots at the front of a plain dict).
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Generic, TypeVar

V = TypeVar("V")


class IdentityMemo(Generic[V]):
    """Up to ``kept`` values, each of one object, looked up by that object."""

    def __init__(self, kept: int) -> None:
        if kept < 1:
            raise ValueError(f"IdentityMemo keeps at least one entry, got {kept}")
        self.kept = kept
        self._entries: OrderedDict[int, tuple[object, V]] = OrderedDict()

    def get(self, obj: object) -> V | None:
        """The value kept for ``obj`` itself, or None."""
        hit = self._entries.get(id(obj))
        return hit[1] if hit is not None and hit[0] is obj else None

    def put(self, obj: object, value: V) -> V:
        """Keep ``value`` for ``obj`` (dropping the oldest entry if full); return it."""
        if len(self._entries) >= self.kept:
            self._entries.popitem(last=False)
        self._entries[id(obj)] = (obj, value)
        return value

    def __len__(self) -> int:
        return len(self._entries)
