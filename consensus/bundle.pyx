# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
"""Bundle building's two inner loops, compiled: where a task would go, and which task.

Theory of operation
-------------------
``consensus.scoring.insertion_bids`` (the standard bid rule) tries every slot of
the path for every task at once in numpy, about ten array operations per slot;
``consensus.cbba.Bidder._best_task`` picks the task with a dozen more.  On a
400-task fleet those calls, not the arithmetic, are most of a rebuild.  These
kernels do the same arithmetic in one C loop per slot and one pass over the
tasks, operation for operation in the same order, in IEEE double precision, so
every result is the same bit for bit (``tests/test_sim.py`` holds them to the
numpy code):

* ``insertion_starts`` fills ``starts`` and ``slots``: per task, the earliest start
  over the slots that delay nothing already in the path, and the first slot that
  gives it (``starts`` stays ``inf`` where no slot is feasible).  The bid -- the
  task's score at that start, an ``exp`` -- is left to numpy (``scoring._priced``),
  whose ``exp`` is the one every other score is computed with.
* ``best_task`` is ``_best_task``'s choice: among the known tasks whose positive bid
  beats the table's (``consensus.cbba.beats``: higher by more than ``eps``, or a
  near-tie this robot's lower index wins), the highest bid; among bids within
  ``eps`` of it, the earliest window start, then the lowest index.  -1: none.
"""

from libc.math cimport fabs, INFINITY


def insertion_starts(
    const double[::1] available,
    const double[:, :] robot_task,
    const double[:, :] task_task,
    const double[::1] earliest,
    const double[::1] latest,
    const double[::1] duration,
    long long robot,
    double speed,
    const long long[::1] path,
    const double[::1] path_starts,
    double time_eps,
    double[::1] starts,
    long long[::1] slots,
):
    cdef Py_ssize_t n = earliest.shape[0], length = path.shape[0], slot, j
    cdef double ready, x, begin, arrive_next, limit
    cdef long long prev, nxt
    if not (
        latest.shape[0] == duration.shape[0] == starts.shape[0] == slots.shape[0] == n
        and robot_task.shape[1] == n and task_task.shape[0] == n and task_task.shape[1] == n
        and 0 <= robot < robot_task.shape[0] and robot < available.shape[0]
        and path_starts.shape[0] == length
    ):
        raise ValueError("bundle.insertion_starts: the fleet's arrays and the path disagree")
    for slot in range(length):
        if not 0 <= path[slot] < n:
            raise ValueError("bundle.insertion_starts: a path task outside the fleet")
    for j in range(n):
        starts[j], slots[j] = INFINITY, 0
    for slot in range(length + 1):
        if slot == 0:
            ready = available[robot]
        else:
            prev = path[slot - 1]
            ready = path_starts[slot - 1] + duration[prev]
        nxt = path[slot] if slot < length else -1
        limit = path_starts[slot] + time_eps if slot < length else 0.0
        for j in range(n):
            x = ready + (robot_task[robot, j] if slot == 0 else task_task[prev, j]) / speed
            begin = earliest[j] if (earliest[j] >= x or earliest[j] != earliest[j]) else x
            if not begin <= latest[j] + time_eps:
                continue
            if nxt >= 0:
                arrive_next = begin + duration[j] + task_task[j, nxt] / speed
                if not arrive_next <= limit:
                    continue
            if begin < starts[j] - time_eps:
                starts[j], slots[j] = begin, slot


def best_task(
    const double[::1] bids,
    const char[::1] known,
    const double[::1] winning_bids,
    const long long[::1] winners,
    const double[::1] earliest,
    long long robot,
    double eps,
):
    cdef Py_ssize_t n = bids.shape[0], j, chosen = -1
    cdef double best = -INFINITY, bid, other
    cdef long long other_rank
    cdef bint found = False
    if not (known.shape[0] == winning_bids.shape[0] == winners.shape[0] == earliest.shape[0] == n):
        raise ValueError("bundle.best_task: the bids and the table disagree")
    for j in range(n):  # the highest bid that can win
        if _can_win(bids[j], known[j], winning_bids[j], winners[j], robot, eps):
            if not found or bids[j] > best:
                best, found = bids[j], True
    if not found:
        return -1
    for j in range(n):  # within eps of it: the earliest window start, then the lowest index
        if bids[j] >= best - eps and _can_win(
            bids[j], known[j], winning_bids[j], winners[j], robot, eps
        ):
            if chosen < 0 or earliest[j] < earliest[chosen]:
                chosen = j
    return chosen


cdef inline bint _can_win(
    double bid, char known, double other, long long winner, long long robot, double eps
) noexcept nogil:
    """Known, a positive bid, and it beats (other, winner) -- ``cbba.beats``."""
    cdef long long rank = robot if robot >= 0 else 0x7FFFFFFFFFFFFFFF
    cdef long long other_rank = winner if winner >= 0 else 0x7FFFFFFFFFFFFFFF
    if not known or not bid > 0:
        return False
    return bid > other + eps or (fabs(bid - other) <= eps and rank < other_rank)
