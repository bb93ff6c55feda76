"""The scenario's task arrivals, as a live driver announces them.

Theory of operation
-------------------
Every task has an ``arrival_s`` (seconds after the shared epoch); the driver
(a robot agent, the central allocator) announces each once, when its time has
come, and all that are due at one reading together -- the cores take them as
one batch (``on_tasks``: one rebuild, one broadcast; the leader committed
their ``AddTask``s when it was elected), as the simulator does for the tasks
of one instant.  Arrival times are read once, from the catalogue the driver started with: a reserved
slot never arrives (its ``arrival_s`` is infinite), and a task submitted into
one later reaches the cores through the ledger, not through here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from consensus.fleet import Task


class Arrivals:
    """Which tasks have arrived by a given time, each reported once."""

    def __init__(self, tasks: Sequence[Task]) -> None:
        self.at = np.array([t.arrival for t in tasks], dtype=float)
        self.announced = np.zeros(len(tasks), dtype=bool)

    def due(self, elapsed: float) -> list[int]:
        """The tasks not announced yet whose arrival is at or before ``elapsed``
        (seconds after the epoch), in catalogue order; they count as announced."""
        fresh = np.flatnonzero(~self.announced & (self.at <= elapsed))
        self.announced[fresh] = True
        return [int(j) for j in fresh]

    @property
    def next_at(self) -> float:
        """Seconds after the epoch of the next unannounced arrival (inf: none left)."""
        left = self.at[~self.announced]
        return float(left.min()) if left.size else float("inf")
