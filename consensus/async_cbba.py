"""Asynchronous CBBA: one robot's core for a network that delays, loses and reorders.

Theory of operation
-------------------
The bundle building and Table 1 of ``consensus.cbba`` are used unchanged; what
changes is *when* they run and what a timestamp means.

* Timestamps are the sender's own clock at send time (``s_kk``), merged by
  max: ``s_im`` is the newest moment of robot m's state that robot i has
  heard of, directly or relayed.  Comparisons are only ever between stamps
  that came from the same robot's clock, so drift between clocks cannot
  confuse them (ACBBA's "timestamps from bid time" in per-robot form).
* A message older than what we already hold from its sender
  (``msg.s_kk < s_ik``) arrived late -- reordered or duplicated -- and is
  dropped: it can only carry news we have superseded.
* Broadcast on change: after any message, task arrival or failure that
  changes this robot's winners, bids or bundle, it broadcasts -- at once if
  its last broadcast is at least ``holdoff_s`` old, else at the first tick
  after that (changes arriving in a burst are coalesced into one message;
  without it one task arrival sets off a storm of near-identical tables).
  A change that adds a task to this robot's own bundle goes out at once
  whatever the holdoff (``_bids_anew``): a new bid is news only this robot
  has, and its rivals must hear it to contest it or, by naming it the winner,
  acknowledge it (``consensus.robot``); what the holdoff coalesces is relayed
  news.  Held off, a robot that won a task in the second round waited two
  holdoffs for its acknowledgement.  A bundle only gains a task when a
  rebuild finds one, so this adds no storm: in the simulator a 20-robot
  batch sends fewer tables with it, because it settles sooner.
  Periodic rebroadcast every ``rebroadcast_s`` repairs losses.  It carries no
  change (``Output.repair``), so with ``repair_fanout`` the driver sends it to
  only that many neighbours, in turn (``netsim.topology.RepairRotation``):
  news is relayed -- every table carries all the stamps and winners its sender
  holds -- so a loss is still repaired by whoever hears the news first, while a
  quiet fleet sends N x fanout frames a period rather than N x degree (at 100
  robots on a full mesh, 9,900 a period).  Changes go to every neighbour (but see
  the next item).
* Narrow relays (``AsyncConfig.narrow_relays``, for a full mesh only): a change
  that is news relayed from others alone -- no bid, bundle or release of this
  robot's own changed since its last broadcast (``own_news``) -- goes to the
  robots it newly names as winners (``Output.named``: their acknowledgement,
  ``consensus.robot``) and to the repair rotation's pick, not to every
  neighbour: on a full mesh everyone else heard the news from its source.  A
  loss is repaired by the rotation, as a periodic rebroadcast's is.  At 100
  live agents it took the frames sent by 40 % (``bench live``).  On a sparse
  graph relays are how news crosses it, so there every change goes to all.
* Failure detector: if ``s_im`` has not advanced for ``failure_timeout_s`` on
  this robot's clock, robot m is suspected: every task it is believed to win
  is reset here and re-auctioned.  Table 1 cannot bring the dead claim back,
  because nobody has fresher news of m; news of m revives it.
* Dynamic tasks: a robot bids only on tasks it has been told of (``on_task``).
  As in CBBA, a robot whose bundle is full does not bid on a task that
  arrives later, even a better one: online arrivals carry no 50 % guarantee.

Convergence (asynchronous), as measured by the simulator: the run has
converged at time T if, from T to the end, no live robot's winners, bids or
bundle changed, and all live robots that can reach each other hold one
winners table.  It is reported in virtual seconds.

Every handler returns an ``Output``: the message to broadcast, if any.
``on_messages`` takes a batch of tables (what a robot's socket buffer held
when it read it): Table 1 and release per table, in order, as
``Bidder.receive`` does, then one rebuild and at most one broadcast;
``on_message`` is a batch of one.

Cost: the handlers take exact fast paths -- the same result as the plain
algorithm, for less work.  ``consensus.cbba_fast`` describes them all and
holds Table 1 on differing cells (compiled, ``consensus.table1``) and the memoised bids;
the skipped rebuilds (``_after_change``, ``_nothing_to_add``) are here, and so
is the quiet tick: with ``sole_writer`` (nothing but these handlers writes the
tables -- the simulator's plain CBBA robots, not ``RobotNode``'s) a tick that
suspects nobody only checks whether a broadcast is due.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from consensus.cbba import NONE, Bidder, BidState, beats
from consensus.cbba_fast import MemoBidder, new_board, sent_of
from consensus.errors import UsageError
from consensus.fleet import Fleet
from consensus.messages import BidTable

IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class AsyncConfig:
    """Timing of the asynchronous core, in seconds of the robot's own clock."""

    rebroadcast_s: float = 0.5
    failure_timeout_s: float = 8.0
    """Sixteen rebroadcast periods: at 50 % loss on a lone link a live robot is
    falsely suspected with probability 0.5**16 per period (property tests run
    up to 50 % loss); a dead robot's tasks are re-auctioned after 8 s."""
    holdoff_s: float = 0.1
    repair_fanout: int | None = None
    """Neighbours a periodic rebroadcast goes to, in turn (None: all).  Each link then
    carries a table every ceil(degree / fanout) periods: where news has no other path,
    scale ``failure_timeout_s`` by that (``netsim.topology.RepairRotation``)."""

    narrow_relays: bool = False
    """On a full mesh only: a change that is relayed news alone goes to the robots it
    newly names as winners and the repair rotation, not to every neighbour (see
    "Narrow relays").  On a sparse graph relays carry news between robots out of each
    other's range, so it must stay False there."""

    def __post_init__(self) -> None:
        if not (0 <= self.holdoff_s < self.rebroadcast_s < self.failure_timeout_s):
            raise UsageError("need 0 <= holdoff_s < rebroadcast_s < failure_timeout_s")
        fanout = self.repair_fanout
        if fanout is not None and (type(fanout) is not int or fanout < 1):
            raise UsageError(f"repair_fanout: expected a positive int or None, got {fanout!r}")


@dataclass(frozen=True, slots=True)
class Output:
    """What a robot core asks its driver to do, in order: persist, then send.

    ``persist``: Raft ``Ready``s to make durable first; ``sends``: unicast
    ``(robot id, message)``; ``broadcast``: a CBBA table for every neighbour;
    ``events``: trace events (DESIGN §5) without ``t`` and ``robot``;
    ``repair``: the broadcast is a periodic rebroadcast, no change in it (see
    ``AsyncConfig.repair_fanout``).
    """

    broadcast: BidTable | None = None
    sends: tuple[tuple[str, Any], ...] = ()
    persist: tuple[Any, ...] = ()
    events: tuple[dict[str, Any], ...] = ()
    repair: bool = False
    named: tuple[int, ...] | None = None
    """A change that is relayed news alone (``AsyncConfig.narrow_relays``): the robots
    it newly names as winners, who are to get it with the repair rotation's pick.
    None: every neighbour gets the change (or the rotation, for a repair)."""


_NOTHING = Output()


def destination(broadcasts: Sequence[Output]) -> tuple[bool, tuple[int, ...] | None]:
    """Where the one table a driver sends after several outputs goes (the last: a
    table is its sender's whole state): ``(repair, named)`` -- a repair only if every
    broadcast was one; a change narrowed to ``named`` only if no change among them
    goes to every neighbour (``Output.named``); ``named`` None: to every neighbour
    (or, for a repair, the rotation)."""
    changes = [out for out in broadcasts if not out.repair]
    if not changes:
        return bool(broadcasts), None
    if any(out.named is None for out in changes):
        return False, None
    return False, tuple(sorted({k for out in changes for k in out.named or ()}))


Fingerprint = tuple[bytes, bytes, tuple[int, ...]]


class AsyncBidder:
    """CBBA for one robot, stepped by messages, task arrivals and clock ticks."""

    def __init__(
        self,
        fleet: Fleet,
        robot: int,
        bundle_limit: int,
        now: float,
        *,
        gain: str = "standard",
        config: AsyncConfig = AsyncConfig(),
        known: np.ndarray | None = None,
        sole_writer: bool = False,
    ) -> None:
        self.bidder: Bidder = MemoBidder(fleet, robot, bundle_limit, gain)
        self.sole_writer = sole_writer
        """Only this object's handlers write its tables, bundle and known tasks, and the
        fleet does not change (the simulator's plain CBBA robots; not ``RobotNode``'s,
        which edits them for the ledger)."""
        self.bidder.known = np.zeros(fleet.n_tasks, dtype=bool) if known is None else known.copy()
        self.config = config
        self.heard_at = np.full(fleet.n_robots, now)
        """Local time at which s_im last advanced, per robot m."""
        self.suspected = np.zeros(fleet.n_robots, dtype=bool)
        self.last_broadcast = -np.inf
        self.changed = False
        """Did the last handler change winners, bids or bundle?"""
        self.pending = False
        """A change not yet broadcast (held off)."""
        self.own_news = False
        """Since the last broadcast our own bids, bundle or releases changed."""
        self.named: set[int] = set()
        """Robots newly named as winners in our table since the last broadcast."""
        self.closed = np.zeros(fleet.n_tasks, dtype=bool)
        """Tasks out of the auction for good (claimed or done, by the ledger): a peer's
        table naming a winner must not make them known again."""
        self.bidder.state.timestamps[robot] = now
        self._board = new_board()
        """This robot's arrays as the compiled Table 1 reads them (``cbba_fast``)."""
        self._settled: tuple[Any, ...] | None = None
        """The inputs of release_outbid + build_bundle when they last ran (a fixed point)."""

    @property
    def robot(self) -> int:
        return self.bidder.robot

    @property
    def state(self) -> BidState:
        return self.bidder.state

    def on_start(self, now: float) -> Output:
        """Build a first bundle from the tasks known at start, and announce it."""
        self.bidder.build_bundle()
        self.own_news = True
        return self._broadcast(now)

    def on_task(self, task: int, now: float) -> Output:
        """A task arrived (from the task source)."""
        return self.on_tasks((task,), now)

    def on_tasks(self, tasks: Sequence[int], now: float) -> Output:
        """Tasks that arrived together: one rebuild and at most one broadcast.  One at
        a time, the first would go out at once bidding on it alone and the rest wait
        a holdoff."""
        new = [j for j in tasks if not self.bidder.known[j]]
        if not new:
            self.changed = False
            return _NOTHING
        self.bidder.known[new] = True
        return self._after_change(now, self._fingerprint())

    def know(self, task: int) -> None:
        """A task is known without a step (its notice waits in a paused robot's buffer):
        the next tick releases and rebuilds with it, as after any outside write."""
        self.bidder.known[task] = True
        self._settled = None

    def on_message(self, msg: BidTable, now: float, sender: str = "") -> Output:
        """Consensus with one neighbour's table; stale or foreign tables are dropped."""
        return self.on_messages((msg,), now)

    def on_messages(self, msgs: Sequence[BidTable], now: float) -> Output:
        """Consensus with a batch of tables, in order -- Table 1 and release per table,
        as ``Bidder.receive`` -- then one rebuild, and at most one broadcast: what a
        robot does with all its socket buffer held when it read it.

        Each table goes through the compiled ``table1.Board.step``: it skips stale,
        foreign and our own tables, and marks heard (``heard_at``, ``suspected``) every
        robot whose stamp it advanced; the board keeps the winners and bids the batch
        began with, for the change test (``before``)."""
        bidder = self.bidder
        state = bidder.state
        self.changed = False
        board = self._board
        board.take(
            state.winners,
            state.winning_bids,
            state.timestamps,
            bidder.known,
            self.closed,
            self.heard_at,
            self.suspected,
        )
        bundle = tuple(bidder.bundle)
        board.begin()
        rebuild: bool | None = None
        robot = self.robot
        for msg in msgs:
            acted = board.step(robot, sent_of(msg), now)
            if acted == 1:
                bidder.release_outbid()  # as Bidder.receive: the next table meets it so
                rebuild = True
            elif acted == 0 and rebuild is None:
                rebuild = False
        if rebuild is None:
            return _NOTHING
        bids, winners = board.before()
        before = (bids, winners, bundle)
        if self.config.narrow_relays:
            moved = state.winners != np.frombuffer(before[1], dtype=np.int64)
            self.named.update(state.winners[moved].tolist())
        return self._after_change(now, before, rebuild=rebuild)

    def on_tick(self, now: float) -> Output:
        """Failure detection and periodic rebroadcast.

        With ``sole_writer``, a tick that suspects nobody skips ``_after_change``: every
        handler ends settled (its inputs are ``_settled``), nothing else writes the
        tables, so it would change nothing."""
        silent = now - self.heard_at > self.config.failure_timeout_s
        quiet = not np.count_nonzero(silent)
        if quiet and self.sole_writer and self._settled is not None:
            self.changed = False
            return self._due(now)
        before = self._fingerprint()
        if not quiet:
            silent &= ~self.suspected
            silent[self.robot] = False
            for m in silent.nonzero()[0].tolist():
                self._suspect(m)
        changed = self._after_change(now, before)
        if changed.broadcast is not None:
            return changed
        return self._due(now)

    def _due(self, now: float) -> Output:
        """The held-off change, or the periodic rebroadcast, if its time has come."""
        if self.pending:
            due, repair = self.config.holdoff_s, False
        else:
            due, repair = self.config.rebroadcast_s, True
        return self._broadcast(now, repair) if now - self.last_broadcast >= due else _NOTHING

    def _suspect(self, robot: int) -> None:
        """Forget every claim of a robot we have not heard of for too long."""
        self.suspected[robot] = True
        lost = self.state.winners == robot
        self.state.winning_bids[lost] = 0.0
        self.state.winners[lost] = NONE

    def _after_change(self, now: float, before: Fingerprint, rebuild: bool = False) -> Output:
        """Release + rebuild (skipped when their inputs are those they last settled;
        ``rebuild``: the caller changed the tables, do not bother checking)."""
        inputs = None if rebuild else self._inputs()
        if inputs is None or inputs != self._settled:
            if self.bidder.release_outbid():
                inputs = None  # the bundle and path moved
            settled = self._nothing_to_add(inputs or self._inputs())
            if settled is None:
                self.bidder.build_bundle()
                settled = self._inputs()
            inputs = self._settled = settled
        self.changed = inputs[:3] != before
        if not self.changed:
            return _NOTHING
        if self.config.narrow_relays and not self.own_news:
            self.own_news = self._own_news(before)
        if now - self.last_broadcast >= self.config.holdoff_s or self._bids_anew(before):
            return self._broadcast(now)
        self.pending = True
        return _NOTHING

    def _bids_anew(self, before: Fingerprint) -> bool:
        """This change put a task in our bundle that was not in it before: a new bid of
        our own, which goes out at once (module doc, "Broadcast on change")."""
        return not set(self.bidder.bundle) <= set(before[2])

    def _nothing_to_add(self, inputs: tuple[Any, ...]) -> tuple[Any, ...] | None:
        """``inputs`` (the current ``_inputs()``) if ``build_bundle`` would add nothing,
        else None.  It adds nothing when the bundle is full, or when only winners and
        bids changed since it last settled and none of the changed tasks is one this
        robot could now win: it found no task last time, and every other task's bid,
        winner and known flag is what it was then."""
        bidder, settled = self.bidder, self._settled
        if len(bidder.bundle) >= bidder.bundle_limit:
            return inputs
        if settled is None or not isinstance(bidder, MemoBidder):
            return None
        if inputs[2:] != settled[2:]:  # bundle, known, path or fleet moved
            return None
        state = self.state
        changed = (
            (state.winners != np.frombuffer(settled[1], dtype=np.int64))
            | (state.winning_bids.view(np.int64) != np.frombuffer(settled[0], dtype=np.int64))
        ).nonzero()[0]
        if not changed.size:
            return inputs
        bids = bidder.bids().bids[changed]
        me = np.full(changed.size, bidder.robot, dtype=np.int64)
        rivals = state.winning_bids[changed], state.winners[changed]
        can_win = bidder.known[changed] & (bids > 0) & beats(bids, me, *rivals)
        return None if np.count_nonzero(can_win) else inputs  # as Bidder._best_task decides

    def _own_news(self, before: Fingerprint) -> bool:
        """Did this change touch a task we win (before or after it) or our bundle?  Our
        bids and releases are news only we have; the rest was relayed to us."""
        if tuple(self.bidder.bundle) != before[2]:
            return True
        state, me = self.state, self.robot
        was = np.frombuffer(before[1], dtype=np.int64)
        ours = (was == me) | (state.winners == me)
        moved = (state.winners != was) | (
            state.winning_bids.view(np.int64) != np.frombuffer(before[0], dtype=np.int64)
        )
        return bool(np.any(ours & moved))

    def _broadcast(self, now: float, repair: bool = False) -> Output:
        named = None
        if self.config.narrow_relays and not repair and not self.own_news:
            named = tuple(sorted(self.named - {self.robot, NONE}))
        self.last_broadcast, self.pending, self.own_news = now, False, False
        self.named = set()
        self.heard_at[self.robot] = now
        return Output(self.bidder.message(now), repair=repair, named=named)

    def _fingerprint(self) -> Fingerprint:
        return (
            self.state.winning_bids.tobytes(),
            self.state.winners.tobytes(),
            tuple(self.bidder.bundle),
        )

    def _inputs(self) -> tuple[Any, ...]:
        """Everything release_outbid + build_bundle read (the fleet by its version)."""
        bidder = self.bidder
        return (
            *self._fingerprint(),
            bidder.known.tobytes(),
            tuple(bidder.path),
            tuple(bidder.bundle_bids),
            bidder.fleet.version,
        )
