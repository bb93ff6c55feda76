"""Scores of paths and bids for new tasks: the standard CBBA model with windows.

Theory of operation
-------------------
A robot serves its path in order, starting from its position at
``available_at``.  Service of the k-th task starts at

    tau_1 = max(earliest_1, available_at + d(robot, 1) / speed)
    tau_k = max(earliest_k, tau_{k-1} + duration_{k-1} + d(k-1, k) / speed)

and the path is feasible only if every ``tau_k <= latest_k``.  A task served at
``tau`` scores ``value * exp(-discount * (tau - earliest))``; a path scores the
sum.  ``schedule`` and ``path_score`` compute this by forward simulation.

Two bid rules price a task ``j`` not yet in the path:

* ``standard`` (default; keeps diminishing marginal gain, DMG): insert ``j`` at
  the slot where it can start earliest *without delaying any task already in
  the path*; the bid is ``j``'s own score at that start; the first such best
  slot wins.  Adding tasks to a path only shrinks the idle gaps, so a bid can
  only fall as the bundle grows: DMG, which CBBA's convergence and its 50 %
  guarantee need.  The path's score is the sum of its bids at build time.
* ``retimed``: the true marginal gain -- insert anywhere, re-time the whole
  path, gain = new path score - old path score (``-inf`` if any window
  breaks).  It is not DMG; ``consensus.cbba`` makes it convergent by bid
  warping (CBBA paper, Lemma 4).

Both are vectorised over every task at once (numpy), looping only over the
``len(path) + 1`` slots.  ``insertion_bids_compiled`` is the standard rule with
its slot loop in C (``consensus.bundle``), the same bits; the simulator's and
agents' bidders (``cbba_fast.MemoBidder``) use it, the plain ``Bidder`` this code.
Travel uses the fleet's distance matrices, so a roadmap distance handed to
``Fleet`` changes bids and schedules alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from consensus.compiled import bundle
from consensus.fleet import Fleet, FloatArray

IntArray = npt.NDArray[np.int64]
TIME_EPS = 1e-9
"""Slack on time comparisons, so float rounding never breaks a window."""


@dataclass(frozen=True, slots=True)
class Bids:
    """Per task: the bid (``-inf`` where impossible), its path slot and its start time."""

    bids: FloatArray
    slots: IntArray
    starts: FloatArray


def ceiling_bids(fleet: Fleet, task: int) -> FloatArray:
    """Every robot's highest possible bid on ``task`` (``-inf``: its window is out of
    reach), whatever it already holds: its bid with an empty path, where the task
    starts earliest.  Under either rule a bid is at most the task's own score at its
    start (the retimed gain subtracts what the insertion delays, and bid warping only
    lowers it), no start is earlier than the empty path's -- travel is a metric
    (straight lines, or shortest paths on one roadmap), so no detour through other
    tasks arrives sooner than going straight there -- and a score never rises with a
    later start (``discount >= 0``).  Capability is not applied: mask with
    ``fleet.capability``, which changes with batteries."""
    start = np.maximum(
        fleet.earliest[task],
        fleet.available_at + fleet.robot_task_distance[:, task] / fleet.speed,
    )
    score = fleet.value[task] * np.exp(-fleet.discount[task] * (start - fleet.earliest[task]))
    return np.where(start <= fleet.latest[task] + TIME_EPS, score, -np.inf)


def task_score(fleet: Fleet, task: int, start: float) -> float:
    """Score of serving ``task`` starting at ``start``."""
    delay = start - fleet.earliest[task]
    return float(fleet.value[task] * np.exp(-fleet.discount[task] * delay))


def schedule(fleet: Fleet, robot: int, path: Sequence[int]) -> list[float] | None:
    """Service start times along ``path``, or None if a window is missed."""
    starts: list[float] = []
    clock = float(fleet.available_at[robot])
    speed = float(fleet.speed[robot])
    previous = -1
    for task in path:
        leg = (
            fleet.robot_task_distance[robot, task]
            if previous < 0
            else fleet.task_task_distance[previous, task]
        )
        start = max(float(fleet.earliest[task]), clock + float(leg) / speed)
        if start > fleet.latest[task] + TIME_EPS:
            return None
        starts.append(start)
        clock = start + float(fleet.duration[task])
        previous = task
    return starts


def path_score(fleet: Fleet, path: Sequence[int], starts: Sequence[float]) -> float:
    """Sum of task scores for a scheduled path."""
    return sum(task_score(fleet, task, start) for task, start in zip(path, starts))


def insertion_bids(fleet: Fleet, robot: int, path: Sequence[int], starts: Sequence[float]) -> Bids:
    """Standard rule: earliest start that delays nothing already in the path."""
    best = _empty(fleet.n_tasks)
    speed = float(fleet.speed[robot])
    for slot in range(len(path) + 1):
        begin = _slot_start(fleet, robot, path, starts, slot)
        ok = begin <= fleet.latest + TIME_EPS
        if slot < len(path):
            nxt = path[slot]
            arrive_next = begin + fleet.duration + fleet.task_task_distance[:, nxt] / speed
            ok &= arrive_next <= starts[slot] + TIME_EPS
        better = ok & (begin < best.starts - TIME_EPS)
        best.starts[better] = begin[better]
        best.slots[better] = slot
    return _priced(fleet, robot, path, best, best.starts)


def insertion_bids_compiled(
    fleet: Fleet, robot: int, path: Sequence[int], starts: Sequence[float]
) -> Bids:
    """``insertion_bids``, its slot loop compiled (``consensus.bundle.insertion_starts``):
    the same bids, slots and starts, bit for bit."""
    best = _empty(fleet.n_tasks)
    bundle.insertion_starts(
        fleet.available_at,
        fleet.robot_task_distance,
        fleet.task_task_distance,
        fleet.earliest,
        fleet.latest,
        fleet.duration,
        robot,
        float(fleet.speed[robot]),
        np.array(path, dtype=np.int64),
        np.array(starts, dtype=np.float64),
        TIME_EPS,
        best.starts,
        best.slots,
    )
    return _priced(fleet, robot, path, best, best.starts)


def retimed_bids(fleet: Fleet, robot: int, path: Sequence[int], starts: Sequence[float]) -> Bids:
    """True marginal gain: insert anywhere and re-time the rest of the path."""
    best = _empty(fleet.n_tasks)
    gains = np.full(fleet.n_tasks, -np.inf)
    old = [task_score(fleet, t, s) for t, s in zip(path, starts)]
    for slot in range(len(path) + 1):
        begin = _slot_start(fleet, robot, path, starts, slot)
        ok = begin <= fleet.latest + TIME_EPS
        score_j = fleet.value * np.exp(-fleet.discount * (begin - fleet.earliest))
        suffix, ok = _retime_suffix(fleet, robot, path[slot:], begin, ok)
        gain = np.where(ok, score_j + suffix - sum(old[slot:]), -np.inf)
        better = gain > gains + 1e-12
        gains[better] = gain[better]
        best.starts[better] = begin[better]
        best.slots[better] = slot
    return _priced(fleet, robot, path, best, None, gains)


def _slot_start(
    fleet: Fleet, robot: int, path: Sequence[int], starts: Sequence[float], slot: int
) -> FloatArray:
    """Earliest start of every task if inserted before ``path[slot]``."""
    speed = float(fleet.speed[robot])
    if slot == 0:
        ready = float(fleet.available_at[robot])
        legs = fleet.robot_task_distance[robot]
    else:
        prev = path[slot - 1]
        ready = float(starts[slot - 1] + fleet.duration[prev])
        legs = fleet.task_task_distance[prev]
    return np.asarray(np.maximum(fleet.earliest, ready + legs / speed), dtype=float)


def _retime_suffix(
    fleet: Fleet, robot: int, suffix: Sequence[int], begin: FloatArray, ok: npt.NDArray[np.bool_]
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Score of ``suffix`` after each candidate task, and whether its windows hold."""
    speed = float(fleet.speed[robot])
    clock = begin + fleet.duration
    score = np.zeros(fleet.n_tasks)
    legs = fleet.task_task_distance
    for n, task in enumerate(suffix):
        leg = legs[:, task] if n == 0 else legs[suffix[n - 1], task]
        start = np.maximum(fleet.earliest[task], clock + leg / speed)
        ok = ok & (start <= fleet.latest[task] + TIME_EPS)
        score += fleet.value[task] * np.exp(-fleet.discount[task] * (start - fleet.earliest[task]))
        clock = start + fleet.duration[task]
    return np.asarray(score, dtype=float), ok


def _empty(n_tasks: int) -> Bids:
    return Bids(
        np.full(n_tasks, -np.inf), np.zeros(n_tasks, dtype=np.int64), np.full(n_tasks, np.inf)
    )


def _priced(
    fleet: Fleet,
    robot: int,
    path: Sequence[int],
    best: Bids,
    start: FloatArray | None,
    gains: FloatArray | None = None,
) -> Bids:
    """Fill in bids, and mask tasks the robot cannot or already does take."""
    allowed = fleet.capability[robot].copy()
    allowed[list(path)] = False
    if gains is None:
        assert start is not None
        with np.errstate(invalid="ignore"):
            gains = fleet.value * np.exp(-fleet.discount * (start - fleet.earliest))
        gains[~np.isfinite(start)] = -np.inf
    bids = np.where(allowed & np.isfinite(best.starts), gains, -np.inf)
    return Bids(bids, best.slots, best.starts)
