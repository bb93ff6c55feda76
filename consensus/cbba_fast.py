"""Exact fast paths of asynchronous CBBA (``consensus.async_cbba``).

Theory of operation
-------------------
The simulator steps hundreds of these cores per virtual second, so each
handler does the least work that gives *exactly* the result of the plain
algorithm (``Bidder.receive`` then ``release_outbid`` and ``build_bundle``):

* Table 1 only on tasks where the sender's table differs (``differing``):
  where ``z_kj == z_ij`` and ``y_kj == y_ij`` (bit for bit) every cell is a
  no-op -- *update* copies equal values, *leave* does nothing and no *reset*
  row has ``z_kj == z_ij``.  A table equal to ours (the periodic rebroadcasts
  of a converged swarm) only merges timestamps.  On the few differing tasks
  Table 1 runs in scalar form (``table1_action``), the same compiled table
  and the same comparisons as ``consensus.cbba.resolve``; from
  ``VECTOR_CELLS`` differing tasks on, in numpy over them (cells are
  independent, so all at once is one by one).  ``tests/test_sim.py`` checks
  all three against each other.
* A message's arrays are built once per message object (``table_arrays``):
  a broadcast reaches every neighbour as one decoded object.
* ``release_outbid`` + ``build_bundle`` are skipped when none of their inputs
  (winners, bids, known tasks, bundle, path, the fleet) changed since they
  last ran: their result is a fixed point, so running them again is a no-op.
* When Table 1 changed only winners and bids, a bundle that is not full is
  rebuilt only if one of the changed tasks can now be won: at the last
  rebuild no task could, and no other task's inputs moved
  (``_nothing_to_add``).
* Bids for a path are computed once per (path, fleet) (``_MemoBidder``):
  they depend on nothing else.
* The table a robot broadcasts is validated on its arrays
  (``BidTable.of_arrays``), not item by item: the same rules, at numpy speed.

"The fleet" is compared by its version (``Fleet.version``: the identity of
its ``tasks`` and ``robots`` tuples, which ``Fleet.install`` and
``Fleet.set_battery`` replace whenever they rewrite an array).  A table with
an int bid (legal on the wire) that its float does not equal is compared as
sent, as ``Bidder.receive`` would see it.  ``tests/test_sim.py`` steps this
core and a plain one (no fast paths) side by side, and runs whole simulations
both ways, with and without the ledger: same state after every step, same
trace.
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import itemgetter
from typing import Any

import numpy as np
import numpy.typing as npt

from consensus.cbba import (
    BID_EPS,
    CONDITIONS,
    NONE,
    RECEIVER_CATEGORIES,
    RESET,
    SENDER_CATEGORIES,
    UPDATE,
    Bidder,
    BidState,
    decide,
)
from consensus.fleet import Fleet, FloatArray
from consensus.messages import BidTable
from consensus.scoring import Bids

IntArray = npt.NDArray[np.int64]


# -- Table 1 in scalar form -------------------------------------------------------
def _lookup() -> list[list[int]]:
    """[sender category * 5 + receiver category][condition bits] -> action (Table 1)."""
    rows = []
    for sender in SENDER_CATEGORIES:
        for receiver in RECEIVER_CATEGORIES:
            row = []
            for bits in range(1 << len(CONDITIONS)):
                holds = frozenset(c for n, c in enumerate(CONDITIONS) if bits >> n & 1)
                row.append(decide(sender, receiver, holds))
            rows.append(row)
    return rows


def _none_is_never_read(table: list[list[int]]) -> bool:
    """No action depends on a condition about a winner that is none: bits 1 and 3
    (s_km) when the sender names nobody, bit 2 (s_kn) when the receiver does."""
    none_sender, none_receiver = SENDER_CATEGORIES.index("none"), RECEIVER_CATEGORIES.index("none")
    width = len(RECEIVER_CATEGORIES)
    return all(
        table[none_sender * width + r][bits] == table[none_sender * width + r][bits & ~0b1010]
        and table[s * width + none_receiver][bits]
        == table[s * width + none_receiver][bits & ~0b100]
        for s in range(len(SENDER_CATEGORIES))
        for r in range(width)
        for bits in range(16)
    )


_TABLE1 = _lookup()
_TABLE1_ARRAY = np.array(_TABLE1, dtype=np.int8)
assert _none_is_never_read(_TABLE1), "_table1_cells reads stamps at index -1 for none"
assert len(RECEIVER_CATEGORIES) == 5, "consensus() indexes _TABLE1 by s_cat * 5 + r_cat"
_NOBODY = 1 << 62
"""Rank of "no winner" in tie-breaks: every robot outranks it."""


def table1_action(
    receiver: int,
    sender: int,
    sender_winner: int,
    receiver_winner: int,
    sender_bid: float,
    receiver_bid: float,
    sender_stamps: list[float],
    receiver_stamps: list[float],
) -> int:
    """The action of Table 1 for one task: ``consensus.cbba.resolve`` for one cell.

    ``*_stamps`` are s_k and s_i (the receiver's before this message merges).
    """
    z_k, z_i = sender_winner, receiver_winner
    if z_k == sender:
        s_cat = 0
    elif z_k == receiver:
        s_cat = 1
    elif z_k == NONE:
        s_cat = 3
    else:
        s_cat = 2
    if z_i == receiver:
        r_cat = 0
    elif z_i == sender:
        r_cat = 1
    elif z_i == NONE:
        r_cat = 4
    elif z_i == z_k or s_cat != 2:
        r_cat = 2  # the sender's m, or "same_other" when the sender names no third robot
    else:
        r_cat = 3
    m, n = (z_k if z_k > 0 else 0), (z_i if z_i > 0 else 0)  # "none" reads robot 0, unused
    s_im, s_km = receiver_stamps[m], sender_stamps[m]
    outbids = sender_bid > receiver_bid + BID_EPS or (
        abs(sender_bid - receiver_bid) <= BID_EPS
        and (z_k if z_k >= 0 else _NOBODY) < (z_i if z_i >= 0 else _NOBODY)
    )
    bits = (
        outbids
        | (s_km > s_im) << 1
        | (sender_stamps[n] > receiver_stamps[n]) << 2
        | (s_im >= s_km) << 3
    )
    return _TABLE1[s_cat * len(RECEIVER_CATEGORIES) + r_cat][bits]


@dataclass(frozen=True, slots=True)
class TableArrays:
    """A ``BidTable``'s fields as arrays (and its stamps as a list of floats), built once."""

    winners: IntArray
    winning_bids: FloatArray
    timestamps: FloatArray
    stamps: list[float]
    named: npt.NDArray[np.bool_]
    """Tasks the table names a winner for."""
    winners_bytes: bytes
    bids_bytes: bytes
    winners_list: tuple[int, ...]
    bids_list: list[float]
    """The winners and the bids (as floats), for the scalar loop to index."""
    exact: bool
    """Every bid is its float (a float, or an int the conversion keeps), so comparing
    the float array is comparing the message (an int bid -- legal on the wire -- may
    not survive the conversion exactly)."""


_ARRAYS: dict[int, tuple[BidTable, TableArrays]] = {}
_ARRAYS_KEPT = 512


def table_arrays(msg: BidTable) -> TableArrays:
    """``msg`` as arrays; memoised by object identity (the entry keeps ``msg`` alive,
    so its id cannot be reused while cached).  Pure: only the cost depends on it."""
    entry = _ARRAYS.get(id(msg))
    if entry is not None and entry[0] is msg:
        return entry[1]
    n_tasks = len(msg.winners)
    bids = np.fromiter(msg.winning_bids, dtype=float, count=n_tasks)
    stamps = np.fromiter(msg.timestamps, dtype=float, count=len(msg.timestamps))
    winners = np.fromiter(msg.winners, dtype=np.int64, count=n_tasks)
    bids_list = bids.tolist()
    arrays = TableArrays(
        winners,
        bids,
        stamps,
        stamps.tolist(),
        winners != NONE,
        winners.tobytes(),
        bids.tobytes(),
        msg.winners,
        bids_list,
        bids_list == list(msg.winning_bids),
    )
    if len(_ARRAYS) >= _ARRAYS_KEPT:
        del _ARRAYS[next(iter(_ARRAYS))]  # oldest first
    _ARRAYS[id(msg)] = (msg, arrays)
    return arrays


def consensus(
    receiver: int,
    state: BidState,
    msg: BidTable,
    table: TableArrays,
    *,
    unless_equal: bool = False,
) -> bool | None:
    """Table 1 and eq. (5) in place: exactly ``resolve`` + ``apply_actions`` for one
    receiver, evaluated only where the tables differ (see the module docstring).

    Few differing tasks: a scalar loop (``_table1_cells``); from ``VECTOR_CELLS``
    on, numpy over the differing tasks (``_table1_vector``); ``tests/test_sim.py``
    holds both to ``resolve``.  Returns whether any cell was updated or reset
    (winners or bids may have changed); with ``unless_equal``, None -- and nothing
    done -- if the tables are equal in value though not in bytes (-0.0 against
    0.0: the caller's same-table case)."""
    differing = _differing(table, state)
    if not differing.size:
        acted: bool | None = None if unless_equal else False
    elif differing.size >= VECTOR_CELLS:
        acted = _table1_vector(receiver, msg.sender, state, table, differing, unless_equal)
    else:
        acted = _table1_cells(receiver, msg.sender, state, table, differing, unless_equal)
    if acted is not None:
        np.maximum(state.timestamps, table.timestamps, out=state.timestamps)
    return acted


VECTOR_CELLS = 48
"""Differing tasks from which numpy (a fixed ~35 calls) beats the scalar loop."""


def _table1_cells(
    i: int, k: int, state: BidState, table: TableArrays, differing: IntArray, unless_equal: bool
) -> bool | None:
    """Table 1 on the differing tasks, one by one: ``table1_action`` written out (one
    call per task costs as much as the rule itself)."""
    winners, bids = state.winners, state.winning_bids
    tasks = differing.tolist()
    receiver_winners, receiver_bids = winners[differing].tolist(), bids[differing].tolist()
    pick = itemgetter(*tasks) if len(tasks) > 1 else lambda row: (row[tasks[0]],)
    sender_winners, sender_bids = pick(table.winners_list), pick(table.bids_list)
    if (
        unless_equal
        and list(sender_winners) == receiver_winners
        and list(sender_bids) == receiver_bids
    ):
        return None
    s_i, s_k, acted = state.timestamps.tolist(), table.stamps, False
    none, eps, nobody, lookup, update, reset = NONE, BID_EPS, _NOBODY, _TABLE1, UPDATE, RESET
    cells = zip(tasks, sender_winners, receiver_winners, sender_bids, receiver_bids)
    for j, z_k, z_i, y_k, y_i in cells:
        s_cat = 0 if z_k == k else 1 if z_k == i else 3 if z_k == none else 2
        if z_i == i:
            r_cat = 0
        elif z_i == k:
            r_cat = 1
        elif z_i == none:
            r_cat = 4
        elif z_i == z_k or s_cat != 2:
            r_cat = 2
        else:
            r_cat = 3
        # "None" (-1) reads the last robot's stamps: Table 1 never reads a condition
        # about a winner that is none, so the action does not depend on them.
        s_im, s_km = s_i[z_k], s_k[z_k]
        outbids = y_k > y_i + eps or (
            abs(y_k - y_i) <= eps and (z_k if z_k >= 0 else nobody) < (z_i if z_i >= 0 else nobody)
        )
        bits = outbids | (s_km > s_im) << 1 | (s_k[z_i] > s_i[z_i]) << 2 | (s_im >= s_km) << 3
        action = lookup[s_cat * 5 + r_cat][bits]
        if action == update:
            bids[j], winners[j], acted = y_k, z_k, True
        elif action == reset:
            bids[j], winners[j], acted = 0.0, none, True
    return acted


def _table1_vector(
    i: int, k: int, state: BidState, table: TableArrays, differing: IntArray, unless_equal: bool
) -> bool | None:
    """``_table1_cells`` in numpy: the same categories, conditions and lookup, for all
    differing tasks at once (cells are independent: each reads the stamps as they
    were before the message).  "Nobody" ranks last in ties: -1 viewed as uint64 is
    the largest rank."""
    winners, bids, s_i, s_k = state.winners, state.winning_bids, state.timestamps, table.timestamps
    z_k, z_i = table.winners[differing], winners[differing]
    y_k, y_i = table.winning_bids[differing], bids[differing]
    if unless_equal and (z_k == z_i).all() and (y_k == y_i).all():
        return None
    s_cat = np.where(z_k == k, 0, np.where(z_k == i, 1, np.where(z_k == NONE, 3, 2)))
    other = np.where((z_i == z_k) | (s_cat != 2), 2, 3)
    r_cat = np.where(z_i == i, 0, np.where(z_i == k, 1, np.where(z_i == NONE, 4, other)))
    m, n = np.maximum(z_k, 0), np.maximum(z_i, 0)
    s_im, s_km = s_i[m], s_k[m]
    outbids = (y_k > y_i + BID_EPS) | (
        (np.abs(y_k - y_i) <= BID_EPS) & (z_k.view(np.uint64) < z_i.view(np.uint64))
    )
    bits = outbids + 2 * (s_km > s_im) + 4 * (s_k[n] > s_i[n]) + 8 * (s_im >= s_km)
    action = _TABLE1_ARRAY[s_cat * 5 + r_cat, bits]
    update, reset = action == UPDATE, action == RESET
    tasks = differing[update]
    bids[tasks], winners[tasks] = y_k[update], z_k[update]
    tasks = differing[reset]
    bids[tasks], winners[tasks] = 0.0, NONE
    return bool(update.any() or reset.any())


def _differing(table: TableArrays, state: BidState) -> IntArray:
    """Tasks whose winner or bid differs, bit for bit (an *update* copying -0.0 over
    0.0 changes the bytes of the table, and so what counts as a change)."""
    bids = state.winning_bids.view(np.int64)
    differ = (table.winners != state.winners) | (table.winning_bids.view(np.int64) != bids)
    tasks: IntArray = differ.nonzero()[0]
    return tasks


class MemoBidder(Bidder):
    """``Bidder`` whose bids for a path are computed once: they are a function of the
    path (its start times follow from it), the last bundle bid (bid warping) and the
    fleet (by its version, ``Fleet.version``)."""

    _MEMO_KEPT = 64

    def __init__(self, fleet: Fleet, robot: int, bundle_limit: int, gain: str) -> None:
        super().__init__(fleet, robot, bundle_limit, gain)
        self._memo: dict[tuple[Any, ...], Bids] = {}
        self._memo_version = fleet.version

    def message(self, now: float) -> BidTable:
        """``Bidder.message``, validated on the arrays (``BidTable.of_arrays``)."""
        state = self.state
        state.timestamps[self.robot] = now
        return BidTable.of_arrays(self.robot, state.winning_bids, state.winners, state.timestamps)

    def bids(self) -> Bids:
        """The bids ``build_bundle`` would place next (memoised)."""
        return self._bids()

    def _bids(self) -> Bids:
        version = self.fleet.version
        if version != self._memo_version:
            self._memo.clear()
            self._memo_version = version
        last = self.bundle_bids[-1] if self.gain == "retimed" and self.bundle_bids else None
        key = (tuple(self.path), last)
        bids = self._memo.get(key)
        if bids is None:
            if len(self._memo) >= self._MEMO_KEPT:
                self._memo.clear()
            bids = self._memo[key] = super()._bids()
        return bids
