# cython: language_level=3, boundscheck=False, wraparound=False
"""A received CBBA table's fields checked in one compiled pass (``BidTable.of_fields``).

Theory of operation
-------------------
``consensus.messages`` checks every field of every message against its
annotation, then ``BidTable._check`` checks the roster: for a table that is
four generic passes over three tuples and a dozen small calls, most of what
decoding one costs.  ``valid_fields`` answers the same question for the
tables our own codec sends -- bids and stamps Python floats, winners Python
ints -- in one loop per tuple: True exactly when ``sender`` is an int in the
roster, bids and winners have one length, every bid and stamp is a finite
float, and every winner an int in ``[-1, n_robots)`` (n_robots: the number of
stamps).  False is not a verdict: the caller then builds the table through the
field checks, which accept what is legal but rarer (int bids, say) and name
what is wrong.
"""

from cpython.float cimport PyFloat_FromDouble
from cpython.long cimport PyLong_AsLongLongAndOverflow, PyLong_FromLongLong
from cpython.ref cimport Py_INCREF
from cpython.tuple cimport PyTuple_New, PyTuple_SET_ITEM
from libc.math cimport isfinite


def valid_fields(object sender, object bids, object winners, object stamps):
    if type(sender) is not int or type(bids) is not tuple:
        return False
    if type(winners) is not tuple or type(stamps) is not tuple:
        return False
    cdef tuple b = bids, w = winners, s = stamps
    cdef Py_ssize_t n_robots = len(s), j
    cdef int overflow = 0
    cdef long long value
    if len(b) != len(w):
        return False
    value = PyLong_AsLongLongAndOverflow(sender, &overflow)
    if overflow or value < 0 or value >= n_robots:
        return False
    for j in range(len(b)):
        if type(b[j]) is not float or not isfinite(<double>b[j]):
            return False
    for j in range(n_robots):
        if type(s[j]) is not float or not isfinite(<double>s[j]):
            return False
    for j in range(len(w)):
        if type(w[j]) is not int:
            return False
        value = PyLong_AsLongLongAndOverflow(w[j], &overflow)
        if overflow or value < -1 or value >= n_robots:
            return False
    return True


def tuples_of(object sender, const double[:] bids, const long long[:] winners,
              const double[:] stamps):
    """The fields ``BidTable.of_arrays`` builds -- each array as a tuple of Python
    floats or ints -- in one pass that also checks them by the rules ``valid_fields``
    checks: None when any fails (``of_arrays`` then names what is wrong)."""
    cdef Py_ssize_t n_tasks = bids.shape[0], n_robots = stamps.shape[0], j
    cdef long long value
    cdef tuple b, w, s
    cdef int overflow = 0
    if type(sender) is not int or winners.shape[0] != n_tasks:
        return None
    value = PyLong_AsLongLongAndOverflow(sender, &overflow)
    if overflow or not 0 <= value < n_robots:
        return None
    for j in range(n_tasks):
        if not isfinite(bids[j]) or not -1 <= winners[j] < n_robots:
            return None
    for j in range(n_robots):
        if not isfinite(stamps[j]):
            return None
    b, w, s = PyTuple_New(n_tasks), PyTuple_New(n_tasks), PyTuple_New(n_robots)
    for j in range(n_tasks):
        _put(b, j, PyFloat_FromDouble(bids[j]))
        _put(w, j, PyLong_FromLongLong(winners[j]))
    for j in range(n_robots):
        _put(s, j, PyFloat_FromDouble(stamps[j]))
    return b, w, s


cdef inline void _put(tuple t, Py_ssize_t j, object item):
    """PyTuple_SET_ITEM, which steals a reference: give it one."""
    Py_INCREF(item)
    PyTuple_SET_ITEM(t, j, item)
