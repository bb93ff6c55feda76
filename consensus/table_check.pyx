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

from cpython.long cimport PyLong_AsLongLongAndOverflow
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
