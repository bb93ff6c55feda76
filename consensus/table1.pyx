# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
"""CBBA's Table 1 for one received table, compiled: the receiver's side of consensus.

Theory of operation
-------------------
``Board.merge`` is ``consensus.cbba_fast.consensus`` -- exactly
``consensus.cbba.resolve`` then ``apply_actions`` for one receiver, and eq. (5)'s
timestamp merge -- on C arrays, in place: one pass finds the tasks whose winner or
bid differs bit for bit (elsewhere every cell of Table 1 is a no-op, see
``consensus.cbba_fast``), the differing cells get the table's action, then the
stamps are merged and the tasks the table names become known unless closed.

Both sides are read as C arrays, each taken once and reused:

* ``Sent``: a received table's fields as C arrays, converted from the tuples the
  wire codec built, once per table -- a broadcast reaches every neighbour as one
  decoded table, so its receivers share one ``Sent`` (``cbba_fast.sent_of``).
  Bids and stamps are read as floats; ``exact`` records whether every bid *is* the
  float it reads as (ints are legal on the wire; ``2**53 + 1`` is not), because a
  table is compared with ours as sent.
* ``Board``: the receiver's arrays (winners, bids, stamps, known, closed) as C
  views, taken again only when one of the arrays is replaced (``take``; a ledger
  robot's ``Fleet.install`` resizes them), and Table 1's action table.

Every cell reads the stamps as they were before the message (they are merged
after the last cell), so cells are independent and their order does not matter.
A winner that is none (-1) reads robot 0's stamps: Table 1 never reads a
condition about a winner that is none (``cbba_fast`` asserts it of the table),
so the action does not depend on them.  The action table comes from Python
(``cbba_fast``: 0 leave, 1 update, 2 reset, per category pair and condition bits),
so the rules live in one place, ``consensus.cbba``.

``merge`` returns -1 when the table is exact and equal to ours in value (bit for
bit, or -0.0 against 0.0): no cell ran, only the stamps merged, nothing became
known.  Else 1 if a cell updated or reset, 0 if every cell left (or none
differed).  Sizes that disagree (arrays, table, roster) or a winner outside the
roster raise ValueError before anything is read out of bounds: the codec and
``AsyncBidder._merge`` refuse such tables first, so this guards the kernel, not
the protocol.
"""

import numpy as np

from cpython.float cimport PyFloat_AS_DOUBLE
from cpython.mem cimport PyMem_Free, PyMem_Malloc
from libc.math cimport fabs
from libc.string cimport memcpy


cdef inline unsigned long long bits_of(double x) noexcept nogil:
    cdef unsigned long long b
    memcpy(&b, &x, sizeof(double))
    return b


cdef inline long long rank(long long winner) noexcept nogil:
    """Tie-break rank: a lower robot index wins; nobody (-1) ranks last."""
    return winner if winner >= 0 else (<long long>1) << 62


cdef inline int category(long long z, long long own, long long other, int none) noexcept nogil:
    """Table 1's row (sender's view) or column (receiver's): 0 ``own`` (the one whose
    view it is) wins, 1 the ``other`` party, ``none`` nobody, 2 a third robot."""
    if z == own:
        return 0
    if z == other:
        return 1
    if z == -1:
        return none
    return 2


cdef class Sent:
    """A received table (sender, winners, bids, stamps) as C arrays."""

    cdef readonly long long sender
    cdef readonly bint exact
    """Every bid is exactly the float it is read as."""
    cdef readonly Py_ssize_t n_tasks, n_robots
    cdef long long* winners
    cdef double* bids
    cdef double* stamps

    def __cinit__(self, long long sender, tuple winners, tuple bids, tuple stamps):
        cdef Py_ssize_t n_tasks = len(winners), n_robots = len(stamps), j
        cdef double value
        if len(bids) != n_tasks:
            raise ValueError("table1.Sent: winners and bids disagree in length")
        self.sender, self.n_tasks, self.n_robots, self.exact = sender, n_tasks, n_robots, True
        self.winners = <long long*>PyMem_Malloc(max(n_tasks, 1) * sizeof(long long))
        self.bids = <double*>PyMem_Malloc(max(n_tasks, 1) * sizeof(double))
        self.stamps = <double*>PyMem_Malloc(max(n_robots, 1) * sizeof(double))
        if self.winners == NULL or self.bids == NULL or self.stamps == NULL:
            raise MemoryError()
        for j in range(n_tasks):
            self.winners[j] = winners[j]
            bid = bids[j]
            if type(bid) is float:
                self.bids[j] = PyFloat_AS_DOUBLE(bid)
            else:  # an int (legal on the wire): compared as sent if no float equals it
                value = bid
                self.bids[j] = value
                if value != bid:
                    self.exact = False
        for j in range(n_robots):
            stamp = stamps[j]
            self.stamps[j] = PyFloat_AS_DOUBLE(stamp) if type(stamp) is float else <double>stamp

    def __dealloc__(self):
        PyMem_Free(self.winners)
        PyMem_Free(self.bids)
        PyMem_Free(self.stamps)


cdef class Board:
    """One receiver's arrays as C views, and Table 1's action table."""

    cdef object _winners, _bids, _stamps, _known, _closed, _heard_at, _suspected
    """The arrays the views are of (``take`` compares identities)."""
    cdef long long[::1] winners
    cdef double[::1] bids
    cdef double[::1] stamps
    cdef char[::1] known
    cdef const char[::1] closed
    cdef double[::1] heard_at
    cdef char[::1] suspected
    cdef const signed char[:, ::1] effect
    cdef double eps
    cdef object _before_winners, _before_bids
    """Winners and bids as they were before the batch's first change (``begin``)."""
    cdef bint _changed
    """A cell changed since ``begin``: the ``_before_*`` arrays hold the batch's start."""

    def __init__(self, const signed char[:, ::1] effect, double eps):
        if effect.shape[0] != 20 or effect.shape[1] != 16:
            raise ValueError("table1.Board: Table 1 has 20 category pairs x 16 condition bits")
        self.effect, self.eps = effect, eps

    cpdef take(self, winners, bids, stamps, known, closed, heard_at=None, suspected=None):
        """Read these arrays from now on (winners int64; bids, stamps, heard_at float64;
        known, closed, suspected bool), unless they are the ones already read.
        ``heard_at`` and ``suspected`` (per robot) are for ``step``."""
        if (
            winners is self._winners
            and bids is self._bids
            and stamps is self._stamps
            and known is self._known
            and closed is self._closed
            and heard_at is self._heard_at
            and suspected is self._suspected
        ):
            return
        self.winners, self.bids, self.stamps = winners, bids, stamps
        self.known, self.closed = known.view(np.int8), closed.view(np.int8)
        n_tasks, n_robots = self.winners.shape[0], self.stamps.shape[0]
        if not (self.bids.shape[0] == self.known.shape[0] == self.closed.shape[0] == n_tasks):
            raise ValueError("table1.Board: the receiver's arrays disagree")
        if heard_at is not None:
            self.heard_at, self.suspected = heard_at, suspected.view(np.int8)
            if not (self.heard_at.shape[0] == self.suspected.shape[0] == n_robots):
                raise ValueError("table1.Board: the receiver's arrays disagree")
        self._winners, self._bids, self._stamps = winners, bids, stamps
        self._known, self._closed = known, closed
        self._heard_at, self._suspected = heard_at, suspected
        self._before_winners, self._before_bids = np.empty_like(winners), np.empty_like(bids)
        self._changed = False

    cpdef int merge(self, long long receiver, Sent sent) except -3:
        """Table 1 with ``sent``, in place (see the module doc for the result)."""
        if not (sent.n_tasks == self.winners.shape[0] and sent.n_robots == self.stamps.shape[0]):
            raise ValueError("table1.merge: the arrays, the table and the roster disagree")
        return self._merge(receiver, sent, False, 0.0)

    def begin(self):
        """A batch of tables begins (``step``): its start is what ``before`` returns."""
        self._changed = False

    cpdef int step(self, long long receiver, Sent sent, double now) except -3:
        """One table of a batch, as ``AsyncBidder._merge`` takes it: -4 (nothing read)
        for a table of another catalogue or roster, our own, or one older than what we
        hold from its sender; else ``merge``'s result, and every robot whose stamp it
        advanced is heard at ``now`` (``heard_at``) and no longer suspected."""
        cdef long long k = sent.sender
        if self._heard_at is None:
            raise ValueError("table1.Board.step: take() was given no heard_at and suspected")
        if (
            sent.n_tasks != self.winners.shape[0]
            or sent.n_robots != self.stamps.shape[0]
            or k == receiver
            or not 0 <= k < self.stamps.shape[0]
            or sent.stamps[k] < self.stamps[k]
        ):
            return -4
        return self._merge(receiver, sent, True, now)

    def before(self):
        """(bids, winners) as bytes, as they were when the batch began."""
        if self._changed:
            return self._before_bids.tobytes(), self._before_winners.tobytes()
        return self._bids.tobytes(), self._winners.tobytes()

    cdef void _keep_before(self):
        """Save the batch's start before its first change."""
        if not self._changed:
            self._changed = True
            self._before_winners[...] = self._winners
            self._before_bids[...] = self._bids

    cdef int _merge(self, long long receiver, Sent sent, bint hear, double now) except -3:
        cdef Py_ssize_t n_tasks = self.winners.shape[0], n_robots = self.stamps.shape[0], j, m, n
        cdef long long sender = sent.sender
        cdef long long[::1] winners = self.winners
        cdef double[::1] bids = self.bids, stamps = self.stamps
        cdef long long* msg_winners = sent.winners
        cdef double* msg_bids = sent.bids
        cdef double* msg_stamps = sent.stamps
        cdef bint acted = False
        cdef long long z_k, z_i
        cdef double y_k, y_i, s_im, s_km
        cdef int s_cat, r_cat, cell_bits, action
        if not (0 <= sender < n_robots and 0 <= receiver < n_robots):
            raise ValueError("table1.merge: the arrays, the table and the roster disagree")
        if sent.exact:
            for j in range(n_tasks):
                if msg_winners[j] != winners[j] or msg_bids[j] != bids[j]:
                    break
            else:  # equal in value, if not bit for bit: no cell runs
                self._merge_stamps(msg_stamps, hear, now)
                return -1
        for j in range(n_tasks):
            z_k, y_k = msg_winners[j], msg_bids[j]
            z_i, y_i = winners[j], bids[j]
            if z_k == z_i and bits_of(y_k) == bits_of(y_i):
                continue  # every Table 1 cell is a no-op here
            if not (-1 <= z_k < n_robots and -1 <= z_i < n_robots):
                raise ValueError("table1.merge: a winner outside the roster")
            s_cat = category(z_k, sender, receiver, 3)
            r_cat = category(z_i, receiver, sender, 4)
            if r_cat == 2 and s_cat == 2 and z_i != z_k:
                r_cat = 3  # "different_other" (else the sender's m, or "same_other")
            m = z_k if z_k >= 0 else 0
            n = z_i if z_i >= 0 else 0
            s_im, s_km = stamps[m], msg_stamps[m]
            cell_bits = (
                (y_k > y_i + self.eps or (fabs(y_k - y_i) <= self.eps and rank(z_k) < rank(z_i)))
                | (s_km > s_im) << 1
                | (msg_stamps[n] > stamps[n]) << 2
                | (s_im >= s_km) << 3
            )
            action = self.effect[s_cat * 5 + r_cat, cell_bits]
            if action != 0 and not acted:
                self._keep_before()
            if action == 1:
                bids[j], winners[j], acted = y_k, z_k, True
            elif action == 2:
                bids[j], winners[j], acted = 0.0, -1, True
        self._merge_stamps(msg_stamps, hear, now)
        for j in range(n_tasks):
            if not self.closed[j] and msg_winners[j] != -1:
                self.known[j] = 1
        return 1 if acted else 0

    cdef inline void _merge_stamps(self, const double* msg_stamps, bint hear, double now) noexcept:
        """eq. (5): s_im = max(s_im, s_km); a tie keeps ours (as numpy's maximum).
        ``hear``: robot m, whose stamp advanced, is heard at ``now``."""
        cdef Py_ssize_t m
        cdef double[::1] stamps = self.stamps
        for m in range(stamps.shape[0]):
            if msg_stamps[m] > stamps[m]:
                stamps[m] = msg_stamps[m]
                if hear:
                    self.heard_at[m] = now
                    self.suspected[m] = 0
