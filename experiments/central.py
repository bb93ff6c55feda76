"""A central allocator on the simulator's network: the baseline pays for its messages too.

Theory of operation
-------------------
The fleet gets one extra node, ``central`` (``CENTRAL_ID``), appended to the
roster *after* every robot.  It has no skills, so it can win nothing, its path
is always empty and it adds nothing to any score; being last, it changes no
tie-break between real robots.  It runs ``CentralAllocator``; every robot runs
a ``CentralClient``.  Both are simulator cores (``Simulator(core_factory=
central_cores(...))``), so their messages cross the same emulated links --
latency, loss, duplication, partitions, crashes -- and go through the same wire
codec as CBBA's tables.

* Each client reports ``Status`` every ``report_s`` (CBBA's rebroadcast
  period, 0.5 s): its index, its clock, and which assignment it holds.
* The allocator hears of tasks from the task source (as every CBBA robot
  does), considers a robot live until it has been silent for
  ``failure_timeout_s`` (CBBA's failure detector, 8 s), and re-runs its
  algorithm (``sga``, ``hungarian``, ``cnp`` or ``greedy`` from
  ``experiments.baselines``) on the live robots and the tasks it knows
  whenever either changes.  Running it on every tick would give the same
  paths: the inputs are all it depends on.
* A robot whose path changed gets an ``Assign`` with its whole path.  A status
  that shows a robot holding an older assignment (its ``Assign`` was lost, or
  it restarted empty) is answered with the current one: the status report is
  the acknowledgement.
* Assignments are ordered by ``(epoch, version)``: the allocator's clock at
  its start, and a counter.  A client keeps the newest it has received and
  drops older ones (reordered or duplicated), so a restarted allocator
  supersedes its previous life.
* Robots follow the latest assignment they hold: a client's path *is* its
  plan, read by the simulator exactly as CBBA's.

Crash the ``central`` node and nothing allocates any more: robots keep the
paths they hold; a task that arrives later is never assigned.  That is the
failure the comparison with the swarm is about.

Network shape (a modelling choice, stated): the allocator reaches every robot
over one link of the run's link model (a star overlay -- the infrastructure
network a fleet manager needs); the robots' topology (line, ring, ...) is not
used, because central clients never talk to each other.  Multi-hop relay to
the allocator is not modelled, which favours the central allocator on sparse
topologies.  Computation takes no virtual time, on either side: an allocator
that needs seconds of CPU for 200 robots answers instantly here (``wall_s``
shows the cost).

Agreement: the simulator's convergence test compares CBBA winners tables,
which clients do not hold; every central core exposes the same one-cell
dummy table, so the simulator's verdict reduces to "nothing changed for the
quiet window", and ``central_agrees`` adds the real test: the allocator is
alive and every live robot holds the path of its latest plan.  A dead
allocator has not converged: the tasks that arrived after it died were never
allocated.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

from consensus.async_cbba import AsyncConfig, Output
from consensus.errors import UsageError
from consensus.fleet import Fleet, Robot
from consensus.messages import message
from experiments import baselines

CENTRAL_ID = "central"
ALLOCATORS = ("sga", "hungarian", "cnp", "greedy")
_DUMMY_TABLE = np.zeros(1, dtype=np.int64)


@message("central.status")
class Status:
    """A robot's periodic report to the allocator: alive, and what it holds."""

    robot: int
    sent_at: float
    epoch: float
    version: int

    def _check(self) -> None:
        if self.robot < 0:
            raise UsageError(f"central.status.robot: expected an index >= 0, got {self.robot}")


@message("central.assign")
class Assign:
    """The allocator's order to one robot: serve ``path`` (task indices, in order)."""

    epoch: float
    version: int
    path: tuple[int, ...]

    def _check(self) -> None:
        if self.path and min(self.path) < 0:
            raise UsageError("central.assign.path: task indices must be >= 0")


@dataclass(frozen=True)
class CentralConfig:
    """Timing, in seconds of the node's own clock; defaults match CBBA's (``AsyncConfig``)."""

    report_s: float = AsyncConfig().rebroadcast_s
    failure_timeout_s: float = AsyncConfig().failure_timeout_s

    def __post_init__(self) -> None:
        if not 0 < self.report_s < self.failure_timeout_s:
            raise UsageError("central: need 0 < report_s < failure_timeout_s")


@dataclass
class _View:
    """What the simulator reads of a core as if it were CBBA's bidder."""

    known: np.ndarray
    path: list[int] = field(default_factory=list)


@dataclass
class _Table:
    winners: np.ndarray = field(default_factory=lambda: _DUMMY_TABLE)


HELD_NOTHING = (-1.0, -1)


class CentralClient:
    """A robot under a central allocator: report, and follow the newest assignment."""

    def __init__(self, fleet: Fleet, robot: int, central: int, now: float, config: CentralConfig):
        self.fleet, self.robot, self.config = fleet, robot, config
        self.central_id = fleet.robots[central].id
        self.bidder = _View(np.zeros(fleet.n_tasks, dtype=bool))
        self.state = _Table()
        self.held = HELD_NOTHING
        self.changed = False
        self.last_report = -np.inf

    def on_start(self, now: float) -> Output:
        return self._report(now)

    def on_tasks(self, tasks: Sequence[int], now: float) -> Output:
        self.changed = False
        return Output()  # the allocator decides; a client only follows

    def on_tick(self, now: float) -> Output:
        self.changed = False
        return self._report(now) if now - self.last_report >= self.config.report_s else Output()

    def on_message(self, msg: Any, now: float, sender: str = "") -> Output:
        self.changed = False
        if not isinstance(msg, Assign) or sender != self.central_id:
            return Output()  # not from the allocator: ignore, as a robot ignores strangers
        stamp = (msg.epoch, msg.version)
        if stamp <= self.held or (msg.path and max(msg.path) >= self.fleet.n_tasks):
            return Output()  # stale (reordered, duplicated) or for another catalogue
        self.held = stamp
        path = list(msg.path)
        self.changed = path != self.bidder.path
        self.bidder.path = path
        return Output()

    def _report(self, now: float) -> Output:
        self.last_report = now
        epoch, version = self.held
        status = Status(robot=self.robot, sent_at=now, epoch=epoch, version=version)
        return Output(sends=((self.central_id, status),))


class CentralAllocator:
    """The allocator node: hear statuses and tasks, plan, send each robot its path."""

    def __init__(
        self,
        fleet: Fleet,
        me: int,
        algorithm: str,
        bundle_limit: int,
        now: float,
        known: np.ndarray,
        config: CentralConfig,
    ) -> None:
        if algorithm not in ALLOCATORS:
            raise UsageError(
                f"algorithm: expected one of {', '.join(ALLOCATORS)}, got {algorithm!r}"
            )
        self.fleet, self.me, self.algorithm = fleet, me, algorithm
        self.limit, self.config = bundle_limit, config
        self.robots = [r for r in range(fleet.n_robots) if r != me]
        self.heard_at = {r: now for r in self.robots}
        """Local time of the last status from each robot (all assumed live at start)."""
        self.holds: dict[int, tuple[float, int]] = {}
        self.bidder = _View(known.copy())
        self.state = _Table()
        self.epoch, self.version = now, 0
        self.plan: dict[int, tuple[int, ...]] = {}
        self.stamp: dict[int, int] = {}
        """Version at which each robot's path last changed."""
        self.planned_on: tuple[tuple[int, ...], bytes] | None = None
        self.allocations = 0
        self.changed = False

    # -- inputs -------------------------------------------------------------------
    def on_start(self, now: float) -> Output:
        return self._replan(now)

    def on_tasks(self, tasks: Sequence[int], now: float) -> Output:
        """Tasks that arrived together: one replan for the lot."""
        self.bidder.known[list(tasks)] = True
        return self._replan(now)

    def on_tick(self, now: float) -> Output:
        return self._replan(now)

    def on_message(self, msg: Any, now: float, sender: str = "") -> Output:
        self.changed = False
        if not isinstance(msg, Status) or msg.robot not in self.heard_at:
            return Output()
        if self.fleet.robots[msg.robot].id != sender:
            return Output()  # a status naming another robot: not believed
        self.heard_at[msg.robot] = now
        self.holds[msg.robot] = (msg.epoch, msg.version)
        if msg.robot not in self.plan:
            return self._replan(now)  # back from the dead: plan it in
        if self.holds[msg.robot] != self._current(msg.robot):
            return Output(sends=(self._assign(msg.robot),))
        return Output()

    # -- planning -------------------------------------------------------------------
    def live(self, now: float) -> tuple[int, ...]:
        timeout = self.config.failure_timeout_s
        return tuple(r for r in self.robots if now - self.heard_at[r] <= timeout)

    def _replan(self, now: float) -> Output:
        self.changed = False
        inputs = (self.live(now), self.bidder.known.tobytes())
        if inputs == self.planned_on:
            return Output()
        self.planned_on = inputs
        plan = self._allocate(inputs[0])
        self.allocations += 1
        moved = [r for r in inputs[0] if plan.get(r, ()) != self.plan.get(r)]
        self.plan = plan
        if not moved:
            return Output()
        self.version += 1
        for r in moved:
            self.stamp[r] = self.version
        self.changed = True
        return Output(sends=tuple(self._assign(r) for r in moved))

    def _allocate(self, live: Sequence[int]) -> dict[int, tuple[int, ...]]:
        """Run the algorithm on the live robots and the known tasks; full-fleet indices."""
        tasks = [int(j) for j in np.flatnonzero(self.bidder.known)]
        if not live:
            return {}
        if not tasks:
            return {r: () for r in live}
        sub = Fleet(
            tuple(self.fleet.robots[r] for r in live),
            tuple(self.fleet.tasks[j] for j in tasks),
        )
        paths = run_allocator(self.algorithm, sub, self.limit)
        return {r: tuple(tasks[j] for j in path) for r, path in zip(live, paths)}

    def _current(self, robot: int) -> tuple[float, int]:
        return (self.epoch, self.stamp.get(robot, 0))

    def _assign(self, robot: int) -> tuple[str, Assign]:
        epoch, version = self._current(robot)
        msg = Assign(epoch=epoch, version=version, path=self.plan.get(robot, ()))
        return (self.fleet.robots[robot].id, msg)


def run_allocator(algorithm: str, fleet: Fleet, bundle_limit: int) -> list[list[int]]:
    """Index paths of one centralised algorithm (no network)."""
    if algorithm == "sga":
        return baselines.sga(fleet, bundle_limit)
    if algorithm == "hungarian":
        return baselines.hungarian(fleet, bundle_limit)
    if algorithm == "cnp":
        return baselines.cnp(fleet, bundle_limit)
    if algorithm == "greedy":
        return baselines.greedy(fleet, bundle_limit)
    raise UsageError(f"algorithm: expected one of {', '.join(ALLOCATORS)}, got {algorithm!r}")


# -- building a run ---------------------------------------------------------------------
def with_central(fleet: Fleet, world_size: tuple[float, float]) -> Fleet:
    """The fleet plus the allocator node, last, capable of nothing."""
    if CENTRAL_ID in fleet.robot_index:
        raise UsageError(f"robot id {CENTRAL_ID!r} is reserved for the central allocator")
    node = Robot(
        id=CENTRAL_ID,
        position=(world_size[0] / 2, world_size[1] / 2),
        speed=1.0,
        skills=frozenset(),
    )
    return Fleet((*fleet.robots, node), fleet.tasks)


def star_graph(fleet: Fleet) -> nx.Graph:
    """The allocator (last node) linked to every robot; robots not to each other."""
    graph = nx.Graph()
    hub = fleet.n_robots - 1
    graph.add_nodes_from(range(fleet.n_robots))
    graph.add_edges_from((hub, r) for r in range(hub))
    return graph


def central_cores(
    algorithm: str, bundle_limit: int, config: CentralConfig = CentralConfig()
) -> Callable[[Any, int], Any]:
    """A ``core_factory`` for ``netsim.sim.Simulator``: the last node allocates."""

    def make(sim: Any, robot: int) -> Any:
        fleet, now = sim.fleet, sim.local(robot)
        hub = fleet.n_robots - 1
        if robot == hub:
            return CentralAllocator(fleet, hub, algorithm, bundle_limit, now, sim.arrived, config)
        return CentralClient(fleet, robot, hub, now, config)

    return make


def central_agrees(sim: Any) -> bool:
    """The allocator is alive and every live robot holds the path of its latest plan."""
    hub = sim.fleet.n_robots - 1
    allocator = sim.robots[hub]
    if allocator is None:
        return False
    return all(
        list(allocator.plan.get(r, ())) == sim.robots[r].bidder.path
        for r in range(hub)
        if sim.robots[r] is not None
    )
