"""Exact fast paths of asynchronous CBBA (``consensus.async_cbba``).

Theory of operation
-------------------
The simulator steps hundreds of these cores per virtual second, so each
handler does the least work that gives *exactly* the result of the plain
algorithm (``Bidder.receive`` then ``release_outbid`` and ``build_bundle``):

* Table 1 only on tasks where the sender's table differs: where
  ``z_kj == z_ij`` and ``y_kj == y_ij`` (bit for bit) every cell is a no-op --
  *update* copies equal values, *leave* does nothing and no *reset* row has
  ``z_kj == z_ij``.  A table equal to ours (the periodic rebroadcasts of a
  converged swarm) only merges timestamps.  The merge is compiled
  (``consensus.table1``, Cython) and reads both sides as C arrays: the received
  table converted once (``sent_of``: a broadcast reaches every neighbour as one
  decoded table) and the receiver's arrays through its ``table1.Board``, with
  the action table built here from ``consensus.cbba.decide`` -- the same table
  and comparisons as ``consensus.cbba.resolve``, which ``tests/test_sim.py``
  holds it to.  (In numpy it was about a third of ``bench sim``; compiled on the
  message's tuples, ``bench sim`` 100x300 went from 18.7k to 25.1k deliveries
  per second; on C arrays a merge of a 400-task table takes 0.9 us, not 2.8.)
  A batch (``AsyncBidder.on_messages``) goes table by table through
  ``Board.step``, which also skips stale tables, marks the robots heard of and
  keeps the batch's starting winners and bids for the change test.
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

from typing import Any

import numpy as np
import numpy.typing as npt

from consensus.cbba import (
    BID_EPS,
    CONDITIONS,
    RECEIVER_CATEGORIES,
    RESET,
    SENDER_CATEGORIES,
    UPDATE,
    Bidder,
    BidState,
    decide,
)
from consensus.compiled import bundle, table1
from consensus.fleet import Fleet
from consensus.memo import IdentityMemo
from consensus.messages import BidTable
from consensus.scoring import Bids, insertion_bids_compiled


# -- Table 1, compiled -------------------------------------------------------------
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
assert _none_is_never_read(_TABLE1), "table1.merge reads robot 0's stamps for none"
assert len(RECEIVER_CATEGORIES) == 5, "table1.merge indexes Table 1 by s_cat * 5 + r_cat"
_EFFECT = np.array(
    [[1 if action == UPDATE else 2 if action == RESET else 0 for action in row] for row in _TABLE1],
    dtype=np.int8,
)
"""Table 1 as ``consensus.table1.merge`` reads it: 0 leave, 1 update, 2 reset."""


def consensus(
    receiver: int,
    state: BidState,
    msg: BidTable,
    known: npt.NDArray[np.bool_],
    closed: npt.NDArray[np.bool_],
    board: table1.Board | None = None,
) -> bool | None:
    """Table 1 and eq. (5) in place, compiled (``consensus.table1``): exactly
    ``resolve`` + ``apply_actions`` for one receiver, evaluated only where the tables
    differ; then the tasks the table names become ``known`` unless ``closed``.

    None -- only the stamps merged, nothing known -- when the tables are equal in
    value (bit for bit, or -0.0 against 0.0: the periodic rebroadcasts of a converged
    swarm); else whether any cell was updated or reset.  A table with an int bid or
    stamp (legal on the wire) is merged as its floats, and compared as sent: one with
    an int bid its float does not equal differs from ours (ours are floats), so
    every cell runs.  ``board``: the receiver's own (``new_board``), which keeps its
    views of these arrays from call to call; None: a new one."""
    board = board or new_board()
    board.take(state.winners, state.winning_bids, state.timestamps, known, closed)
    acted = board.merge(receiver, sent_of(msg))
    return None if acted < 0 else bool(acted)


def new_board() -> table1.Board:
    """A receiver's ``table1.Board``: its arrays' C views, and Table 1 (``_EFFECT``)."""
    return table1.Board(_EFFECT, BID_EPS)


_SENT: IdentityMemo[table1.Sent] = IdentityMemo(512)
"""Tables' C arrays: a frame is read within ~40 ms of virtual time of its sending."""


def sent_of(msg: BidTable) -> table1.Sent:
    """``msg`` as C arrays (``table1.Sent``), converted once per table: a broadcast
    reaches each neighbour as the same decoded table (``consensus.memo``)."""
    sent = _SENT.get(msg)
    if sent is None:
        sent = _SENT.put(
            msg, table1.Sent(msg.sender, msg.winners, msg.winning_bids, msg.timestamps)
        )
    return sent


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
            bids = self._memo[key] = self._price()
        return bids

    def _price(self) -> Bids:
        """``Bidder._bids``; the standard rule's slot loop compiled, the same bits."""
        if self.gain == "standard":
            return insertion_bids_compiled(self.fleet, self.robot, self.path, self.starts)
        return super()._bids()

    def _best_task(self) -> int | None:
        """``Bidder._best_task`` in one compiled pass (``consensus.bundle.best_task``)."""
        bids = self._last_bids = self._bids()
        state = self.state
        task = bundle.best_task(
            bids.bids,
            self.known.view(np.int8),
            state.winning_bids,
            state.winners,
            self.fleet.earliest,
            self.robot,
            BID_EPS,
        )
        return None if task < 0 else task
