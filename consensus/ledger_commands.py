"""The claim ledger's commands: what a Raft ``command`` entry carries (DESIGN §3).

Theory of operation
-------------------
Every command is a ``@message("ledger.*")`` (see ``consensus.messages``):
frozen, slotted, keyword-only and validated on construction.  The driver
encodes one with ``swarm.wire.encode`` into the opaque ``command: bytes`` of a
Raft entry and decodes it again when the entry is applied, so every replica
feeds ``Ledger.apply`` the same value.  Nothing here reads a clock: every time
is a field, read by whoever proposed the command on *its* clock, so replicas
never disagree about what a time means.

=================  ===========================================================
command            proposed by / meaning
=================  ===========================================================
``AddTask``        any robot a task source reached; ``TaskSpec`` mirrors
                   ``consensus.fleet.Task`` (``latest=None``: no deadline,
                   because the codec carries finite floats only)
``Claim``          a CBBA winner asks for the right to execute ``task``
``Complete``       the holder, with its fencing token, after finishing
``Release``        the holder, with its fencing token, giving the task back
``Renew``          a robot extends its lease; ``sent_at`` is the robot's own
                   clock when it sent the renewal (its lease runs from there)
``Renewals``       the leader's batch of the Renews it received since its last
                   tick, applied one by one in order: one entry instead of one
                   per robot, as every replica applies every entry
``Expire``         the leader, once ``consensus.ledger.expiry_due`` holds
``Join``           a robot announces (or re-announces) its capabilities
``SetVoters``      the membership policy's choice of voters and learners
=================  ===========================================================

Invariants (``_check``): ids are non-empty, tokens >= 1, leases > 0, a task's
window is ordered and its value positive, a robot's battery is a percentage,
skills and the voter/learner lists hold no duplicates (voters and learners
sorted and disjoint, as ``raft.membership`` requires).
"""

from __future__ import annotations

import math

from consensus.errors import UsageError
from consensus.fleet import Robot, Task
from consensus.messages import message


def _need_ids(kind: str, **ids: str) -> None:
    for name, value in ids.items():
        if not value:
            raise UsageError(f"{kind}.{name}: must be a non-empty id")


def _need_positive(kind: str, **values: float) -> None:
    for name, value in values.items():
        if not value > 0:
            raise UsageError(f"{kind}.{name}: must be > 0, got {value}")


@message("ledger.task_spec")
class TaskSpec:
    """A task as the log carries it; the fields of ``consensus.fleet.Task``."""

    id: str
    position: tuple[float, float]
    skill: str
    value: float
    discount: float
    earliest: float
    latest: float | None
    duration: float
    payload: float = 0.0
    priority: int = 3
    arrival: float = 0.0

    def _check(self) -> None:
        _need_ids("ledger.task_spec", id=self.id, skill=self.skill)
        _need_positive("ledger.task_spec", value=self.value)
        if self.latest is not None and self.latest < self.earliest:
            raise UsageError("ledger.task_spec.latest: window ends before it starts")
        if min(self.discount, self.duration, self.payload) < 0:
            raise UsageError("ledger.task_spec: discount, duration and payload must be >= 0")

    @classmethod
    def from_task(cls, task: Task) -> TaskSpec:
        """The spec of a fleet task (an infinite ``latest`` becomes ``None``)."""
        return cls(
            id=task.id,
            position=task.position,
            skill=task.skill,
            value=task.value,
            discount=task.discount,
            earliest=task.earliest,
            latest=task.latest if math.isfinite(task.latest) else None,
            duration=task.duration,
            payload=task.payload,
            priority=task.priority,
            arrival=task.arrival,
        )

    def to_task(self) -> Task:
        """The fleet task this spec describes."""
        return Task(
            id=self.id,
            position=self.position,
            skill=self.skill,
            value=self.value,
            discount=self.discount,
            earliest=self.earliest,
            latest=math.inf if self.latest is None else self.latest,
            duration=self.duration,
            payload=self.payload,
            priority=self.priority,
            arrival=self.arrival,
        )


@message("ledger.robot_spec")
class RobotSpec:
    """What the ledger needs of a robot: capabilities and its bundle limit ``capacity``.

    ``max_payload=None`` means unlimited (``Robot.max_payload = inf``).
    """

    id: str
    skills: tuple[str, ...]
    max_payload: float | None
    battery: float
    capacity: int

    def _check(self) -> None:
        _need_ids("ledger.robot_spec", id=self.id)
        if len(set(self.skills)) != len(self.skills) or not all(self.skills):
            raise UsageError("ledger.robot_spec.skills: non-empty names, each listed once")
        if self.max_payload is not None and self.max_payload < 0:
            raise UsageError(f"ledger.robot_spec.max_payload: must be >= 0, got {self.max_payload}")
        if not 0 <= self.battery <= 100:
            raise UsageError(f"ledger.robot_spec.battery: percent in [0, 100], got {self.battery}")
        if self.capacity < 0:
            raise UsageError(f"ledger.robot_spec.capacity: must be >= 0, got {self.capacity}")

    @classmethod
    def from_robot(cls, robot: Robot, capacity: int) -> RobotSpec:
        """The spec of a fleet robot with bundle limit ``capacity``."""
        return cls(
            id=robot.id,
            skills=tuple(sorted(robot.skills)),
            max_payload=robot.max_payload if math.isfinite(robot.max_payload) else None,
            battery=robot.battery,
            capacity=capacity,
        )

    def to_robot(self) -> Robot:
        """A fleet robot with these capabilities, for ``consensus.fleet.capable``.

        The ledger does not know where a robot is or how fast it drives, so
        position and speed are placeholders that ``capable`` never reads.
        """
        return Robot(
            id=self.id,
            position=(0.0, 0.0),
            speed=1.0,
            skills=frozenset(self.skills),
            max_payload=math.inf if self.max_payload is None else self.max_payload,
            battery=self.battery,
        )


@message("ledger.add_task")
class AddTask:
    """Put ``task`` on the ledger, open."""

    task: TaskSpec


@message("ledger.claim")
class Claim:
    """``robot`` asks for ``task``, having bid ``bid``; ``at`` is the proposer's clock."""

    task: str
    robot: str
    bid: float
    at: float

    def _check(self) -> None:
        _need_ids("ledger.claim", task=self.task, robot=self.robot)


@message("ledger.complete")
class Complete:
    """``robot`` finished ``task`` under fencing ``token``; ``at`` is its clock."""

    task: str
    robot: str
    token: int
    at: float

    def _check(self) -> None:
        _need_ids("ledger.complete", task=self.task, robot=self.robot)
        _need_positive("ledger.complete", token=self.token)


@message("ledger.release")
class Release:
    """``robot`` gives ``task`` back under fencing ``token``; ``at`` is its clock."""

    task: str
    robot: str
    token: int
    at: float

    def _check(self) -> None:
        _need_ids("ledger.release", task=self.task, robot=self.robot)
        _need_positive("ledger.release", token=self.token)


@message("ledger.renew")
class Renew:
    """``robot`` renews its lease for ``lease_s`` from ``sent_at`` (the robot's own clock)."""

    robot: str
    sent_at: float
    lease_s: float

    def _check(self) -> None:
        _need_ids("ledger.renew", robot=self.robot)
        _need_positive("ledger.renew", lease_s=self.lease_s)


MAX_RENEWALS = 1024
"""Most renewals one ``Renewals`` entry carries."""


@message("ledger.renewals")
class Renewals:
    """Several ``Renew`` commands as one log entry, each for a different robot."""

    renewals: tuple[Renew, ...]

    def _check(self) -> None:
        robots = [r.robot for r in self.renewals]
        if not 1 <= len(robots) <= MAX_RENEWALS:
            raise UsageError(f"ledger.renewals: 1 to {MAX_RENEWALS} renewals, got {len(robots)}")
        if len(set(robots)) != len(robots):
            raise UsageError("ledger.renewals: one renewal per robot")


@message("ledger.expire")
class Expire:
    """The leader declares ``robot``'s lease over at ``at`` (the leader's clock)."""

    robot: str
    at: float

    def _check(self) -> None:
        _need_ids("ledger.expire", robot=self.robot)


@message("ledger.join")
class Join:
    """``robot`` joins, or re-announces its capabilities (battery, skills, capacity)."""

    robot: RobotSpec


@message("ledger.set_voters")
class SetVoters:
    """The voter set (default 5) and the learners, sorted and disjoint."""

    voters: tuple[str, ...]
    learners: tuple[str, ...]

    def _check(self) -> None:
        ids = self.voters + self.learners
        if not self.voters:
            raise UsageError("ledger.set_voters.voters: at least one voter is required")
        if not all(ids) or len(set(ids)) != len(ids):
            raise UsageError("ledger.set_voters: non-empty ids, each listed once")
        if list(self.voters) != sorted(self.voters) or list(self.learners) != sorted(self.learners):
            raise UsageError("ledger.set_voters: voters and learners must be sorted")


LedgerCommand = AddTask | Claim | Complete | Release | Renew | Renewals | Expire | Join | SetVoters
"""Anything ``Ledger.apply`` acts on."""

COMMANDS: tuple[type[LedgerCommand], ...] = (
    AddTask,
    Claim,
    Complete,
    Release,
    Renew,
    Renewals,
    Expire,
    Join,
    SetVoters,
)
