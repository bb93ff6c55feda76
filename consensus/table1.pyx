# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
"""CBBA's Table 1 for one received table, compiled: the receiver's side of consensus.

Theory of operation
-------------------
``merge`` is ``consensus.cbba_fast.consensus`` -- exactly ``consensus.cbba.resolve``
then ``apply_actions`` for one receiver, and eq. (5)'s timestamp merge -- on the
message's own tuples (as the wire codec built them) and the receiver's arrays, in
place, with no intermediate array: one pass finds the tasks whose winner or bid
differs bit for bit (elsewhere every cell of Table 1 is a no-op, see
``consensus.cbba_fast``), the differing cells get the table's action, then the
stamps are merged and the tasks the table names become known unless closed.

Every cell reads the stamps as they were before the message (they are merged
after the last cell), so cells are independent and their order does not matter.
A winner that is none (-1) reads robot 0's stamps: Table 1 never reads a
condition about a winner that is none (``cbba_fast`` asserts it of the table),
so the action does not depend on them.  The action table comes from Python
(``cbba_fast``: 0 leave, 1 update, 2 reset, per category pair and condition bits),
so the rules live in one place, ``consensus.cbba``.

With ``unless_equal``, returns -1 when the tables are equal in value (bit for
bit, or -0.0 against 0.0): no cell ran, only the stamps merged, nothing became
known.  Else 1 if a cell updated or reset, 0 if every cell left (or none differed).
Returns -2, having changed nothing, when a bid or a stamp is not a Python float
and ``floats_only`` is set: an int (legal on the wire) may not survive conversion
exactly, and the caller compares such a table as sent first.  Sizes that
disagree (arrays, table, roster) or a winner outside the roster raise
ValueError before anything is read out of bounds: the codec and ``_merge``
refuse such tables first, so this guards the kernel, not the protocol.
"""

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


def merge(
    long long receiver,
    long long sender,
    long long[::1] winners,
    double[::1] bids,
    double[::1] stamps,
    char[::1] known,
    const char[::1] closed,
    tuple msg_winners,
    tuple msg_bids,
    tuple msg_stamps,
    const signed char[:, ::1] effect,
    double eps,
    bint unless_equal,
    bint floats_only,
):
    cdef Py_ssize_t n_tasks = len(msg_winners), n_robots = len(msg_stamps), j, m, n
    cdef bint acted = False
    cdef long long z_k, z_i
    cdef double y_k, y_i, s_im, s_km
    cdef int s_cat, r_cat, cell_bits, action
    if not (
        winners.shape[0] == bids.shape[0] == known.shape[0] == closed.shape[0] == n_tasks
        and len(msg_bids) == n_tasks
        and stamps.shape[0] == n_robots
        and effect.shape[0] == 20
        and effect.shape[1] == 16
        and 0 <= sender < n_robots
        and 0 <= receiver < n_robots
    ):  # the loops below read without bounds checks
        raise ValueError("table1.merge: the arrays, the table and the roster disagree")
    if floats_only:
        for j in range(n_tasks):
            if type(msg_bids[j]) is not float:
                return -2
        for m in range(n_robots):
            if type(msg_stamps[m]) is not float:
                return -2
    if unless_equal:
        for j in range(n_tasks):
            z_k, y_k = msg_winners[j], msg_bids[j]
            if z_k != winners[j] or y_k != bids[j]:
                break
        else:  # equal in value, if not bit for bit: no cell runs
            _merge_stamps(stamps, msg_stamps, n_robots)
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
            (y_k > y_i + eps or (fabs(y_k - y_i) <= eps and rank(z_k) < rank(z_i)))
            | (s_km > s_im) << 1
            | (<double>msg_stamps[n] > stamps[n]) << 2
            | (s_im >= s_km) << 3
        )
        action = effect[s_cat * 5 + r_cat, cell_bits]
        if action == 1:
            bids[j], winners[j], acted = y_k, z_k, True
        elif action == 2:
            bids[j], winners[j], acted = 0.0, -1, True
    _merge_stamps(stamps, msg_stamps, n_robots)
    for j in range(n_tasks):
        if not closed[j] and <long long>msg_winners[j] != -1:
            known[j] = 1
    return 1 if acted else 0


cdef inline void _merge_stamps(double[::1] stamps, tuple msg_stamps, Py_ssize_t n):
    """eq. (5): s_im = max(s_im, s_km); a tie keeps ours (as numpy's maximum)."""
    cdef Py_ssize_t m
    cdef double s
    for m in range(n):
        s = msg_stamps[m]
        if s > stamps[m]:
            stamps[m] = s
