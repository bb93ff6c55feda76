"""The compiled bundle-building kernels (``consensus.bundle``) against the numpy code.

``MemoBidder`` prices tasks with ``insertion_bids_compiled`` and picks them with
``bundle.best_task``; the plain ``Bidder`` uses ``scoring.insertion_bids`` and its
own ``_best_task``.  These tests hold the two to the same bits at every step of
building random bundles, against random tables, near-ties included.  A failing
case prints its hypothesis seed; the fleet is rebuilt from the drawn seed alone.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from consensus.cbba import BID_EPS, Bidder
from consensus.cbba_fast import MemoBidder
from consensus.compiled import bundle
from consensus.fleet import Fleet
from consensus.scoring import insertion_bids, insertion_bids_compiled
from tests.fleets import random_fleet


def same_bids(fleet: Fleet, bidder: Bidder) -> None:
    plain = insertion_bids(fleet, bidder.robot, bidder.path, bidder.starts)
    fast = insertion_bids_compiled(fleet, bidder.robot, bidder.path, bidder.starts)
    for name in ("bids", "slots", "starts"):
        assert getattr(plain, name).tobytes() == getattr(fast, name).tobytes(), name


def rival_table(fleet: Fleet, robot: int, seed: int) -> Bidder:
    """A bidder whose table holds rivals' bids near this robot's own (within a few
    ``BID_EPS`` either way, and exact ties), so ``beats`` and the tie rules decide."""
    rng = np.random.default_rng(seed)
    bidder = Bidder(fleet, robot, bundle_limit=4)
    own = insertion_bids(fleet, robot, [], []).bids
    rivals = rng.integers(-1, fleet.n_robots, fleet.n_tasks)
    nudge = rng.choice([-3 * BID_EPS, -BID_EPS / 2, 0.0, BID_EPS / 2, 3 * BID_EPS], fleet.n_tasks)
    near = np.where(np.isfinite(own), own + nudge, rng.uniform(0, 50, fleet.n_tasks))
    take = rng.random(fleet.n_tasks) < 0.5
    bidder.state.winners[take] = rivals[take]
    bidder.state.winning_bids[take] = np.where(rivals[take] >= 0, near[take], 0.0)
    bidder.known = rng.random(fleet.n_tasks) < 0.8
    return bidder


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_robots=st.integers(1, 5),
    n_tasks=st.integers(1, 25),
    tight=st.booleans(),
)
def test_compiled_bids_and_choice_equal_the_numpy_ones_at_every_step(
    seed, n_robots, n_tasks, tight
):
    fleet = random_fleet(seed, n_robots, n_tasks, tight=tight)
    robot = seed % n_robots
    plain = rival_table(fleet, robot, seed)
    while len(plain.bundle) < plain.bundle_limit:
        same_bids(fleet, plain)
        task = plain._best_task()
        chosen = bundle.best_task(
            plain._last_bids.bids,
            plain.known.view(np.int8),
            plain.state.winning_bids,
            plain.state.winners,
            fleet.earliest,
            robot,
            BID_EPS,
        )
        assert chosen == (-1 if task is None else task), f"seed {seed}"
        if task is None:
            break
        plain._add(task)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_tasks=st.integers(1, 30))
def test_a_memo_bidder_builds_the_plain_bidders_bundle(seed, n_tasks):
    """Whole bundles: the compiled path gives the same bundle, path, bids and table."""
    fleet = random_fleet(seed, 3, n_tasks)
    plain, fast = rival_table(fleet, 1, seed), MemoBidder(fleet, 1, 4, "standard")
    fast.state.winners[:], fast.state.winning_bids[:] = (
        plain.state.winners,
        plain.state.winning_bids,
    )
    fast.known = plain.known.copy()
    plain.build_bundle()
    fast.build_bundle()
    assert (fast.bundle, fast.path, fast.bundle_bids) == (
        plain.bundle,
        plain.path,
        plain.bundle_bids,
    )
    assert fast.state.winning_bids.tobytes() == plain.state.winning_bids.tobytes()


def test_ties_go_to_the_earliest_window_then_the_lowest_index():
    """Bids within ``BID_EPS`` of the best tie; the earliest window start wins them,
    then the lower index -- not merely the highest bid."""
    bids = np.array([5.0, 5.0 + BID_EPS / 2, 4.0, 5.0])
    earliest = np.array([3.0, 2.0, 0.0, 2.0])
    table = np.zeros(4), np.full(4, -1, dtype=np.int64)
    known = np.ones(4, dtype=np.int8)
    assert bundle.best_task(bids, known, *table, earliest, 0, BID_EPS) == 1
    known[1] = 0
    assert bundle.best_task(bids, known, *table, earliest, 0, BID_EPS) == 3
    none = np.zeros(4, dtype=np.int8)
    assert bundle.best_task(bids, none, *table, earliest, 0, BID_EPS) == -1


def test_the_kernels_refuse_arrays_that_disagree():
    fleet = random_fleet(0, 2, 3)
    with pytest.raises(ValueError, match="path task outside"):
        insertion_bids_compiled(fleet, 0, [7], [1.0])
    with pytest.raises(ValueError, match="disagree"):
        bundle.best_task(
            np.zeros(3),
            np.ones(2, dtype=np.int8),
            np.zeros(3),
            np.zeros(3, dtype=np.int64),
            np.zeros(3),
            0,
            BID_EPS,
        )
