"""CBBA: the Consensus-Based Bundle Algorithm (Choi, Brunet & How, IEEE T-RO 2009).

Theory of operation
-------------------
Every robot ``i`` keeps, per task ``j``, the winning bid ``winning_bids[j]``
(the paper's y_ij), the winner ``winners[j]`` (z_ij, a robot index, -1 for
none), and per robot ``m`` the time ``timestamps[m]`` (s_im) of its latest
information from ``m``.  It alternates two phases:

1. Bundle building (paper §III-A, ``Bidder.build_bundle``): while the bundle
   holds fewer than ``bundle_limit`` tasks, bid on every task (see
   ``consensus.scoring``), keep the bids that beat the current winner, add the
   best one to the end of the bundle and insert it into the path at its slot.
2. Consensus (paper §III-B, ``resolve`` and ``Bidder.receive``): for each
   neighbour message, apply Table 1 task by task -- *update* (take the
   sender's bid and winner), *reset* (forget the winner) or *leave* -- then
   merge timestamps by eq. (5).  A robot that lost a task in its bundle drops
   it and every task added after it (eq. 6-7): their bids assumed it.

Table 1 is kept as data (``DECISION_TABLE``): for each pair (who the sender
thinks wins, who the receiver thinks wins) an ordered list of (conditions,
action); the first rule whose conditions all hold decides, else *leave*.  It is
compiled once into a lookup array indexed by (cell, condition bits) so that
one message is resolved for all tasks -- and, in the synchronous driver, for
all receivers of one broadcast -- in a handful of numpy operations.

Ties (foundation issue): the higher bid wins; bids within ``BID_EPS`` go to the
robot earlier in the roster; among a robot's equal best tasks it takes the
earlier window start, then the task earlier in the catalogue.

Bid warping (paper Lemma 4): with ``gain="retimed"`` the true marginal gain is
not DMG, so a robot bids ``min(gain, bid of the task it added last)``; bids
along a bundle are then non-increasing, which is what the convergence proof
uses.  The path itself is scored with real re-timed start times.

Invariants kept: ``len(bundle) <= bundle_limit``; every task in the bundle
has ``winners[j] == robot`` after ``release_outbid``; the path holds exactly
the bundle's tasks and is feasible; only capable robots bid.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np
import numpy.typing as npt

from consensus.errors import UsageError
from consensus.fleet import Fleet, FloatArray
from consensus.messages import BidTable
from consensus.scoring import Bids, insertion_bids, retimed_bids, schedule

IntArray = npt.NDArray[np.int64]
NONE = -1
BID_EPS = 1e-5
GAINS = ("standard", "retimed")

LEAVE, UPDATE, RESET = 0, 1, 2
ACTION_NAMES = ("leave", "update", "reset")

SENDER_CATEGORIES = ("sender", "receiver", "other", "none")
"""Who the sender k thinks wins j: itself (k), the receiver (i), some m, nobody."""
RECEIVER_CATEGORIES = ("receiver", "sender", "same_other", "different_other", "none")
"""Who the receiver i thinks wins j: itself, the sender, the sender's m, another n, nobody."""

CONDITIONS = (
    "outbids",
    "sender_winner_fresher",
    "receiver_winner_fresher",
    "sender_winner_not_fresher",
)
"""Atoms of Table 1's conditions, for sender k, receiver i, z_kj = m, z_ij = n:
outbids: y_kj beats y_ij (ties by roster order); sender_winner_fresher: s_km > s_im;
receiver_winner_fresher: s_kn > s_in; sender_winner_not_fresher: s_im >= s_km."""

Rule = tuple[tuple[str, ...], int]
DECISION_TABLE: dict[tuple[str, str], tuple[Rule, ...]] = {
    # z_kj = k: the sender says it wins j itself.
    ("sender", "receiver"): ((("outbids",), UPDATE),),
    ("sender", "sender"): (((), UPDATE),),
    ("sender", "same_other"): ((("receiver_winner_fresher",), UPDATE), (("outbids",), UPDATE)),
    ("sender", "none"): (((), UPDATE),),
    # z_kj = i: the sender says the receiver wins j.
    ("receiver", "receiver"): (),
    ("receiver", "sender"): (((), RESET),),
    ("receiver", "same_other"): ((("receiver_winner_fresher",), RESET),),
    ("receiver", "none"): (),
    # z_kj = m, neither of the two.
    ("other", "receiver"): ((("sender_winner_fresher", "outbids"), UPDATE),),
    ("other", "sender"): ((("sender_winner_fresher",), UPDATE), ((), RESET)),
    ("other", "same_other"): ((("sender_winner_fresher",), UPDATE),),
    ("other", "different_other"): (
        (("sender_winner_fresher", "receiver_winner_fresher"), UPDATE),
        (("sender_winner_fresher", "outbids"), UPDATE),
        (("receiver_winner_fresher", "sender_winner_not_fresher"), RESET),
    ),
    ("other", "none"): ((("sender_winner_fresher",), UPDATE),),
    # z_kj = none: the sender knows no winner.
    ("none", "receiver"): (),
    ("none", "sender"): (((), UPDATE),),
    ("none", "same_other"): ((("receiver_winner_fresher",), UPDATE),),
    ("none", "none"): (),
}
"""Table 1 of Choi, Brunet & How (2009). "same_other" stands for the paper's m
when the sender names no third robot (any robot but i and k). One deliberate
reading and one deliberate change:

* for z_kj = m, z_ij = k the paper compares s_km with s_ik; we compare the
  information about m itself (s_km > s_im), as the MIT reference code does;
* for z_kj = m, z_ij = n the paper resets only if s_kn > s_in and s_im > s_km
  (strictly).  With round-numbered timestamps s_im == s_km is common, and then
  a receiver whose only neighbour fresher about n is not fresher about m keeps
  a dead winner n forever (found by the property tests: seed 56, 12 robots,
  28 tasks, "edges" graph).  We reset when s_kn > s_in and s_im >= s_km: the
  sender has newer news of n, so the receiver's belief in n is out of date."""


def decide(sender_category: str, receiver_category: str, holds: frozenset[str]) -> int:
    """The action Table 1 prescribes for one task, given which conditions hold."""
    for conditions, action in DECISION_TABLE.get((sender_category, receiver_category), ()):
        if all(c in holds for c in conditions):
            return action
    return LEAVE


def _compile() -> npt.NDArray[np.int8]:
    """Lookup array: [sender cat * 5 + receiver cat, condition bits] -> action."""
    table = np.zeros((len(SENDER_CATEGORIES) * len(RECEIVER_CATEGORIES), 16), dtype=np.int8)
    for (s, sc), (r, rc) in product(enumerate(SENDER_CATEGORIES), enumerate(RECEIVER_CATEGORIES)):
        for bits in range(16):
            holds = frozenset(c for n, c in enumerate(CONDITIONS) if bits >> n & 1)
            table[s * len(RECEIVER_CATEGORIES) + r, bits] = decide(sc, rc, holds)
    return table


_LOOKUP = _compile()


_NOBODY_RANK = np.iinfo(np.int64).max
"""Rank of "no winner": every robot outranks it."""


def beats(
    bid: FloatArray, winner: IntArray, other_bid: FloatArray, other: IntArray
) -> npt.NDArray[np.bool_]:
    """Does (bid, winner) beat (other_bid, other)? Higher bid; near-ties to the lower index."""
    rank = np.where(winner < 0, _NOBODY_RANK, winner)
    other_rank = np.where(other < 0, _NOBODY_RANK, other)
    higher = bid > other_bid + BID_EPS
    tie = np.abs(bid - other_bid) <= BID_EPS
    return np.asarray(higher | (tie & (rank < other_rank)))


def resolve(
    receivers: IntArray,
    tables: BidState,
    sender: int,
    message: BidState,
) -> npt.NDArray[np.int8]:
    """Table 1 for every (receiver row, task): the action each receiver takes.

    ``tables`` holds one row per receiver (2-D arrays), ``message`` the
    sender's 1-D view. Returns an int8 array shaped like ``tables.winners``.
    """
    i = receivers[:, None]
    z_i, z_k = tables.winners, message.winners[None, :]
    s_i, s_k = tables.timestamps, message.timestamps
    sender_cat = np.where(z_k == sender, 0, np.where(z_k == i, 1, np.where(z_k == NONE, 3, 2)))
    third = np.where(z_i == z_k, 2, np.where(sender_cat == 2, 3, 2))  # same m, or another n
    receiver_cat = np.where(
        z_i == i, 0, np.where(z_i == sender, 1, np.where(z_i == NONE, 4, third))
    )
    m, n = np.maximum(z_k, 0), np.maximum(z_i, 0)  # "none" reads robot 0; never used then
    rows = np.arange(len(receivers))[:, None]
    s_im, s_in = s_i[rows, m], s_i[rows, n]
    bits = (
        beats(message.winning_bids[None, :], z_k, tables.winning_bids, z_i).astype(np.int8)
        | ((s_k[m] > s_im) << 1)
        | ((s_k[n] > s_in) << 2)
        | ((s_im >= s_k[m]) << 3)
    )
    actions: npt.NDArray[np.int8] = _LOOKUP[
        sender_cat * len(RECEIVER_CATEGORIES) + receiver_cat, bits
    ]
    return actions


@dataclass(slots=True)
class BidState:
    """y, z and s arrays: 1-D for one robot, or 2-D (one row per robot) for a fleet."""

    winning_bids: FloatArray
    winners: IntArray
    timestamps: FloatArray

    @classmethod
    def empty(cls, n_robots: int, n_tasks: int, rows: int | None = None) -> BidState:
        shape = (n_tasks,) if rows is None else (rows, n_tasks)
        stamps = (n_robots,) if rows is None else (rows, n_robots)
        return cls(np.zeros(shape), np.full(shape, NONE, dtype=np.int64), np.zeros(stamps))

    def row(self, index: int) -> BidState:
        """A view of one robot's row; writes go through to the fleet arrays."""
        return BidState(self.winning_bids[index], self.winners[index], self.timestamps[index])

    @classmethod
    def of(cls, msg: BidTable) -> BidState:
        return cls(
            np.asarray(msg.winning_bids, dtype=float),
            np.asarray(msg.winners, dtype=np.int64),
            np.asarray(msg.timestamps, dtype=float),
        )


def apply_actions(tables: BidState, actions: npt.NDArray[np.int8], message: BidState) -> None:
    """Perform update/reset in place, then merge timestamps by eq. (5).

    Eq. (5) sets s_ik to the time of receipt.  We take the sender's own stamp
    s_kk instead (the sender writes it when it sends): every timestamp about
    robot m then comes from m's own clock, so comparisons stay meaningful when
    messages are delayed or reordered and clocks drift (asynchronous mode).
    In synchronous rounds both are the round number.
    """
    update, reset = actions == UPDATE, actions == RESET
    tables.winning_bids[...] = np.where(update, message.winning_bids, tables.winning_bids)
    tables.winners[...] = np.where(update, message.winners, tables.winners)
    tables.winning_bids[reset] = 0.0
    tables.winners[reset] = NONE
    np.maximum(tables.timestamps, message.timestamps, out=tables.timestamps)


class Bidder:
    """One robot's CBBA state: bundle, path and its row of the bid tables."""

    def __init__(
        self,
        fleet: Fleet,
        robot: int,
        bundle_limit: int,
        gain: str = "standard",
        state: BidState | None = None,
    ) -> None:
        if bundle_limit < 1:
            raise UsageError(f"bundle_limit must be at least 1, got {bundle_limit}")
        if gain not in GAINS:
            raise UsageError(f"gain: expected one of {', '.join(GAINS)}, got {gain!r}")
        self.fleet, self.robot, self.bundle_limit, self.gain = fleet, robot, bundle_limit, gain
        self.state = state or BidState.empty(fleet.n_robots, fleet.n_tasks)
        self.known = np.ones(fleet.n_tasks, dtype=bool)
        """Tasks this robot has heard of; it bids on nothing else (dynamic tasks)."""
        self.bundle: list[int] = []
        self.bundle_bids: list[float] = []
        self.path: list[int] = []
        self.starts: list[float] = []

    # -- phase 1 ----------------------------------------------------------------
    def build_bundle(self) -> bool:
        """Greedily extend the bundle (paper §III-A). Returns True if it grew."""
        grew = False
        while len(self.bundle) < self.bundle_limit:
            task = self._best_task()
            if task is None:
                break
            self._add(task)
            grew = True
        return grew

    def _bids(self) -> Bids:
        price = insertion_bids if self.gain == "standard" else retimed_bids
        bids = price(self.fleet, self.robot, self.path, self.starts)
        if self.gain == "retimed" and self.bundle_bids:
            np.minimum(bids.bids, self.bundle_bids[-1], out=bids.bids)  # Lemma 4 warping
        return bids

    def _best_task(self) -> int | None:
        bids = self._bids()
        self._last_bids = bids
        me = np.full(self.fleet.n_tasks, self.robot, dtype=np.int64)
        can_win = (
            self.known
            & (bids.bids > 0)
            & beats(bids.bids, me, self.state.winning_bids, self.state.winners)
        )
        if not can_win.any():
            return None
        best = bids.bids[can_win].max()
        ties = np.flatnonzero(can_win & (bids.bids >= best - BID_EPS))
        order = np.lexsort((ties, self.fleet.earliest[ties]))
        return int(ties[order[0]])

    def _add(self, task: int) -> None:
        bids = self._last_bids
        self.bundle.append(task)
        self.bundle_bids.append(float(bids.bids[task]))
        self.path.insert(int(bids.slots[task]), task)
        starts = schedule(self.fleet, self.robot, self.path)
        assert starts is not None, "a bid was placed on an infeasible insertion"
        self.starts = starts
        self.state.winning_bids[task] = bids.bids[task]
        self.state.winners[task] = self.robot

    # -- phase 2 ----------------------------------------------------------------
    def message(self, now: float) -> BidTable:
        """This robot's (y, z, s) to broadcast, stamped ``now`` for itself."""
        self.state.timestamps[self.robot] = now
        return BidTable(
            sender=self.robot,
            winning_bids=tuple(self.state.winning_bids.tolist()),
            winners=tuple(self.state.winners.tolist()),
            timestamps=tuple(self.state.timestamps.tolist()),
        )

    def receive(self, msg: BidTable) -> None:
        """Consensus with one neighbour's message (Table 1, eq. 5); then release."""
        if len(msg.winners) != self.fleet.n_tasks or len(msg.timestamps) != self.fleet.n_robots:
            return  # a table for another catalogue: stale, not an error
        incoming = BidState.of(msg)
        rows = BidState(
            self.state.winning_bids[None, :],
            self.state.winners[None, :],
            self.state.timestamps[None, :],
        )
        actions = resolve(np.array([self.robot]), rows, msg.sender, incoming)
        apply_actions(rows, actions, incoming)
        self.release_outbid()

    def retire(self, task: int) -> None:
        """Take a task this robot has *finished* out of its bundle and path, and its
        row (no winner).  Unlike being outbid (eq. 6-7) nothing added after it is
        dropped: those bids were placed with the task ahead of them in the path, and
        doing it first only made them earlier."""
        if task not in self.bundle:
            return
        n = self.bundle.index(task)
        del self.bundle[n], self.bundle_bids[n]
        self.path.remove(task)
        starts = schedule(self.fleet, self.robot, self.path)
        assert starts is not None, "removing tasks cannot break a window"
        self.starts = starts
        self.state.winning_bids[task] = 0.0
        self.state.winners[task] = NONE

    def release_outbid(self) -> bool:
        """Drop the first outbid task and all added after it (eq. 6-7)."""
        winners, robot, lost = self.state.winners, self.robot, 0
        for j in self.bundle:  # a plain loop: the bundle is short, a generator costs more
            if winners[j] != robot:
                break
            lost += 1
        else:
            return False
        for j in self.bundle[lost + 1 :]:
            self.state.winning_bids[j] = 0.0
            self.state.winners[j] = NONE
        dropped = set(self.bundle[lost:])
        del self.bundle[lost:], self.bundle_bids[lost:]
        self.path = [j for j in self.path if j not in dropped]
        starts = schedule(self.fleet, self.robot, self.path)
        assert starts is not None, "removing tasks cannot break a window"
        self.starts = starts
        return True
