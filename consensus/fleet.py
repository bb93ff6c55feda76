"""The fleet and its work: robots, tasks, and the arrays scoring runs on.

Theory of operation
-------------------
``Robot`` and ``Task`` are frozen value objects in the units of the scenario
file (metres, seconds, kilograms, percent).  ``Fleet`` freezes one ordered
roster of robots and one ordered catalogue of tasks and precomputes, once, the
numpy arrays every scorer needs: task windows, durations, values, discounts,
the capability matrix, and travel distances (straight line, or the roadmap
distances a caller hands in).  Order matters: robot index ``i`` and task index
``j`` follow the scenario file, and ties everywhere go to the earlier entry.

Capability (DESIGN §2): robot ``i`` may take task ``j`` only if it has the
task's skill, ``payload_j <= max_payload_i``, and its battery is at least
``BATTERY_FLOOR`` percent (the fleet course's 20 %: below it a robot stops
bidding and goes to charge).

Priority and deadlines (documented mapping): a task's ``value`` is used as
given.  A task written without ``value`` gets ``PRIORITY_VALUE * priority``
(priority 1..5, default 3), so a critical task is worth five times a low one.
A task written with ``deadline`` (finish-by, seconds) instead of ``window``
gets ``window = [arrival, deadline - duration]``: service must start early
enough to finish by the deadline.  Both mappings live in the scenario loader.

Reserved slots (tasks submitted to a running swarm): every array here has one
column per catalogue entry, and every robot's CBBA tables are sized by it, so
the catalogue cannot grow.  A live fleet is built with ``with_slots``: the
scenario's tasks followed by ``reserved_slot`` placeholders, whose skill no
robot has (so nobody can bid on them) and whose arrival never comes.  A task
submitted later *fills* the first free slot in place (``install``): its row
and column of every array are written before any bidder is told the task is
known, so no bid ever reads a half-written slot.  Robots fill slots in the
order the ledger commits the submissions, so slot ``j`` is the same task on
every replica.

Versions: ``install`` and ``set_battery`` are the only writers of the arrays
after construction, and each replaces the ``tasks`` or ``robots`` tuple.  So
``Fleet.version`` -- the two tuples, compared by identity -- changes whenever
an array may have, and every memo of something computed from the arrays (the
bidder's bids, the claim rivals, the settled CBBA inputs) is keyed by it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from consensus.errors import UsageError

BATTERY_FLOOR = 20.0
"""Percent: a robot below this does not bid (fleet course, ``../shared/seeds``)."""

PRIORITY_VALUE = 20.0
"""Value per priority level for tasks given without an explicit value."""

SLOT_PREFIX = "~slot"
"""Ids of reserved slots; ``SLOT_SKILL`` is a skill no scenario can give a robot."""
SLOT_SKILL = "~"

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True, kw_only=True)
class Robot:
    """One robot as the allocator sees it."""

    id: str
    position: tuple[float, float]
    speed: float
    skills: frozenset[str]
    available_at: float = 0.0
    max_payload: float = float("inf")
    battery: float = 100.0

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise UsageError(f"robot {self.id}: speed must be positive, got {self.speed}")


@dataclass(frozen=True, slots=True, kw_only=True)
class Task:
    """One task: serve at ``position`` for ``duration`` s, starting within the window."""

    id: str
    position: tuple[float, float]
    skill: str
    value: float
    discount: float
    earliest: float
    latest: float
    duration: float
    payload: float = 0.0
    priority: int = 3
    arrival: float = 0.0

    def __post_init__(self) -> None:
        if self.latest < self.earliest:
            raise UsageError(f"task {self.id}: window ends before it starts")
        if self.value <= 0 or self.discount < 0 or self.duration < 0:
            raise UsageError(f"task {self.id}: value > 0, discount >= 0, duration >= 0")


def capable(robot: Robot, task: Task) -> bool:
    """May ``robot`` take ``task`` at all (skill, payload, battery floor)?"""
    return (
        task.skill in robot.skills
        and task.payload <= robot.max_payload
        and robot.battery >= BATTERY_FLOOR
    )


@dataclass(frozen=True, eq=False)
class Fleet:
    """An ordered roster and task catalogue with the arrays scoring needs."""

    robots: tuple[Robot, ...]
    tasks: tuple[Task, ...]
    roadmap_robot_task: FloatArray | None = None
    """Travel distances robot -> task (metres); straight lines when None."""
    roadmap_task_task: FloatArray | None = None
    """Travel distances task -> task (metres); straight lines when None."""

    def __post_init__(self) -> None:
        _unique("robot", [r.id for r in self.robots])
        _unique("task", [t.id for t in self.tasks])
        robot_xy = np.array([r.position for r in self.robots], dtype=float).reshape(-1, 2)
        task_xy = np.array([t.position for t in self.tasks], dtype=float).reshape(-1, 2)
        rt, tt = self.roadmap_robot_task, self.roadmap_task_task
        object.__setattr__(
            self, "robot_task_distance", _pairwise(robot_xy, task_xy) if rt is None else rt
        )
        object.__setattr__(
            self, "task_task_distance", _pairwise(task_xy, task_xy) if tt is None else tt
        )
        self._freeze_arrays()

    def _freeze_arrays(self) -> None:
        arrays = {
            "earliest": [t.earliest for t in self.tasks],
            "latest": [t.latest for t in self.tasks],
            "duration": [t.duration for t in self.tasks],
            "value": [t.value for t in self.tasks],
            "discount": [t.discount for t in self.tasks],
            "speed": [r.speed for r in self.robots],
            "available_at": [r.available_at for r in self.robots],
        }
        for name, values in arrays.items():
            object.__setattr__(self, name, np.array(values, dtype=float))
        can = np.array(
            [[capable(r, t) for t in self.tasks] for r in self.robots], dtype=bool
        ).reshape(len(self.robots), len(self.tasks))
        object.__setattr__(self, "capability", can)
        object.__setattr__(self, "robot_index", {r.id: i for i, r in enumerate(self.robots)})
        object.__setattr__(self, "task_index", {t.id: j for j, t in enumerate(self.tasks)})

    # Derived in __post_init__.
    robot_task_distance: FloatArray = field(init=False, repr=False)
    task_task_distance: FloatArray = field(init=False, repr=False)
    earliest: FloatArray = field(init=False, repr=False)
    latest: FloatArray = field(init=False, repr=False)
    duration: FloatArray = field(init=False, repr=False)
    value: FloatArray = field(init=False, repr=False)
    discount: FloatArray = field(init=False, repr=False)
    speed: FloatArray = field(init=False, repr=False)
    available_at: FloatArray = field(init=False, repr=False)
    capability: BoolArray = field(init=False, repr=False)
    robot_index: dict[str, int] = field(init=False, repr=False)
    task_index: dict[str, int] = field(init=False, repr=False)

    @property
    def version(self) -> FleetVersion:
        """Equal to an earlier version only if no array was rewritten since (module doc)."""
        return FleetVersion(self.tasks, self.robots)

    @property
    def n_robots(self) -> int:
        return len(self.robots)

    def free_slot(self) -> int | None:
        """The first reserved slot not yet filled, or None when all are taken."""
        return next((j for j, t in enumerate(self.tasks) if t.id.startswith(SLOT_PREFIX)), None)

    def install(
        self,
        task: Task,
        robot_task: FloatArray | None = None,
        task_task: FloatArray | None = None,
    ) -> int:
        """Fill the first free slot with ``task`` in place; returns its index.

        ``robot_task`` (one distance per robot) and ``task_task`` (one per
        catalogue entry, symmetric) are the new task's travel distances;
        straight lines when None.  Refuses a duplicate id or a full catalogue.
        """
        if task.id in self.task_index or task.id.startswith(SLOT_PREFIX):
            raise UsageError(f"task {task.id!r}: the catalogue already has this id")
        j = self.free_slot()
        if j is None:
            raise UsageError(f"task {task.id!r}: no free slot (all {self.n_tasks} are taken)")
        here = np.array(task.position, dtype=float)
        robots = np.array([r.position for r in self.robots], dtype=float)
        others = np.array([t.position for t in self.tasks], dtype=float)
        self.robot_task_distance[:, j] = (
            np.hypot(*(robots - here).T) if robot_task is None else robot_task
        )
        legs = np.hypot(*(others - here).T) if task_task is None else np.array(task_task)
        legs[j] = 0.0
        self.task_task_distance[j, :] = legs
        self.task_task_distance[:, j] = legs
        for name in ("earliest", "latest", "duration", "value", "discount"):
            getattr(self, name)[j] = getattr(task, name)
        self.capability[:, j] = [capable(r, task) for r in self.robots]
        del self.task_index[self.tasks[j].id]
        self.task_index[task.id] = j
        object.__setattr__(self, "tasks", (*self.tasks[:j], task, *self.tasks[j + 1 :]))
        return j

    def set_battery(self, robot: int, percent: float, charging: bool = False) -> bool:
        """A robot's battery changed: recompute its capability row (all false while
        ``charging``); True if the row changed."""
        updated = replace(self.robots[robot], battery=percent)
        row = np.array([capable(updated, t) and not charging for t in self.tasks], dtype=bool)
        changed = bool((row != self.capability[robot]).any())
        object.__setattr__(
            self, "robots", (*self.robots[:robot], updated, *self.robots[robot + 1 :])
        )
        self.capability[robot] = row
        return changed

    @property
    def n_tasks(self) -> int:
        return len(self.tasks)


class FleetVersion:
    """A fleet's ``tasks`` and ``robots`` tuples, compared by identity.  Holding them
    keeps them alive, so their ids cannot be reused while a memo keeps the version."""

    __slots__ = ("tasks", "robots")

    def __init__(self, tasks: tuple[Task, ...], robots: tuple[Robot, ...]) -> None:
        self.tasks, self.robots = tasks, robots

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, FleetVersion)
            and other.tasks is self.tasks
            and other.robots is self.robots
        )

    def __hash__(self) -> int:
        return hash((id(self.tasks), id(self.robots)))


def reserved_slot(k: int, position: tuple[float, float]) -> Task:
    """Placeholder ``k``: nobody can take it (``SLOT_SKILL``) and it never arrives."""
    return Task(
        id=f"{SLOT_PREFIX}{k}",
        position=position,
        skill=SLOT_SKILL,
        value=1.0,
        discount=0.0,
        earliest=0.0,
        latest=np.inf,
        duration=0.0,
        arrival=np.inf,
    )


def with_slots(fleet: Fleet, slots: int) -> Fleet:
    """The same fleet with ``slots`` reserved placeholders after its tasks."""
    if slots < 0:
        raise UsageError(f"slots: expected a count >= 0, got {slots}")
    at = fleet.robots[0].position if fleet.robots else (0.0, 0.0)
    n = fleet.n_tasks
    robot_task = np.zeros((fleet.n_robots, n + slots))
    robot_task[:, :n] = fleet.robot_task_distance
    task_task = np.zeros((n + slots, n + slots))
    task_task[:n, :n] = fleet.task_task_distance
    return Fleet(
        fleet.robots,
        (*fleet.tasks, *(reserved_slot(k, at) for k in range(slots))),
        roadmap_robot_task=robot_task,
        roadmap_task_task=task_task,
    )


def _pairwise(a: FloatArray, b: FloatArray) -> FloatArray:
    diff = a[:, None, :] - b[None, :, :]
    return np.asarray(np.sqrt((diff**2).sum(axis=2)), dtype=float)


def _unique(what: str, ids: Sequence[str]) -> None:
    seen: set[str] = set()
    for i in ids:
        if i in seen:
            raise UsageError(f"duplicate {what} id {i!r}")
        seen.add(i)
