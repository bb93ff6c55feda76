"""Tasks added to a running swarm: validated by the launcher, committed by the robots.

Theory of operation
-------------------
``swarm submit TASKS.json`` sends a JSON list of tasks -- ``{id, position,
skill, priority, value, window, duration, payload}``, the structured form an
LLM planner emits when it decomposes a goal (``discount`` and ``deadline`` too)
-- to the launcher's control socket.  The launcher's ``TaskSource`` checks each
entry on its own and answers, per task, accepted or refused with a one-line
reason; an invalid entry never blocks the valid ones beside it.  A task is
refused when it breaks the scenario's task contract (``swarm.scenario``), when
its id is taken, when no robot has its skill and payload capacity, when its
position is off the floor or inside an obstacle (the floor's ``Roadmap``), or
when the swarm has no reserved slot left (``consensus.fleet.with_slots``:
CBBA's tables have a fixed width, so a live swarm reserves ``slots`` at start).
Once the swarm is emergency-stopped (``swarm estop``: no robot will ever do
work again) every task is refused with that reason (``TaskSource.closed``).

Times in a submission are relative to the moment it is accepted: ``window =
[0, 60]`` means "start within the next minute".  The launcher turns them into
run time (seconds since the shared epoch, the scenario's time base).

Accepted tasks go to the robots through ``RUN/inbox/NNNNNN.json`` (written
whole, then renamed: an agent never reads half a batch), which every agent
reads on its next tick -- the same path ``net.json`` takes.  Each agent hands
them to ``RobotNode.submit``; the ledger commits each once (a second
``AddTask`` of an id is rejected), and every replica fills the same slot in
log order.  So a task exists for the swarm once its ``AddTask`` commits, and a
minority partition cannot add tasks.

``swarm run --tasks FILE`` is the task source "from a file": the same list,
each entry with an optional ``arrival_s`` (seconds after the start, default
0), submitted through the same path when it is due.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from consensus.errors import UsageError
from consensus.fleet import SLOT_PREFIX, Task
from consensus.ledger_commands import TaskSpec
from swarm import schema as s
from swarm.scenario import Scenario, parse_task

DEFAULT_SLOTS = 32
SUBMIT_KEYS = {
    "id",
    "position",
    "skill",
    "priority",
    "value",
    "window",
    "duration",
    "payload",
    "discount",
    "deadline",
}


def read_tasks(path: str | Path, *, timed: bool = False) -> list[Any]:
    """The JSON list in ``path``; ``timed`` allows ``arrival_s`` (``swarm run --tasks``)."""
    try:
        raw = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(raw, list):
        raise UsageError(f"{path}: expected a JSON list of tasks, got {type(raw).__name__}")
    if timed:
        for n, entry in enumerate(raw):
            if isinstance(entry, dict) and "arrival_s" in entry:
                s.number(entry, "arrival_s", f"{path}: tasks[{n}]", minimum=0.0)
    return raw


class TaskSource:
    """The launcher's side: validate, number and hand out submitted tasks."""

    def __init__(self, run: Path, scenario: Scenario, slots: int) -> None:
        from swarm.world import Roadmap  # pymunk: only where a floor is checked

        self.inbox, self.scenario, self.slots = run / "inbox", scenario, slots
        self.inbox.mkdir(exist_ok=True)
        self.roadmap = Roadmap(scenario.world)
        self.taken = {t.id for t in scenario.tasks}
        self.accepted: list[Task] = []
        self.closed: str | None = None
        """Why no task is accepted any more (an emergency stop); None: open."""

    def submit(self, entries: Any, now_s: float) -> dict[str, Any]:
        """Check every entry; write the accepted ones to the inbox; say why for the rest."""
        if not isinstance(entries, list):
            raise UsageError("submit: expected a list of tasks")
        batch, refused = [], []
        for n, entry in enumerate(entries):
            try:
                if self.closed:
                    raise UsageError(f"tasks[{n}]: {self.closed}")
                batch.append(self.take(entry, f"tasks[{n}]", now_s))
            except UsageError as exc:
                tid = entry.get("id") if isinstance(entry, dict) else None
                refused.append({"index": n, "id": tid, "reason": str(exc)})
        if batch:
            self._write(batch)
        return {"ok": True, "accepted": [t.id for t in batch], "refused": refused}

    def take(self, entry: Any, where: str, now_s: float) -> Task:
        """``entry`` as a task of this swarm, or UsageError naming ``where`` and why: its
        fields, a free id, a capable robot, a point of the floor, a free slot.  Taken,
        the id and a slot are used (a later entry with the id is refused)."""
        task = self._check(entry, where, now_s)
        self.taken.add(task.id)
        self.accepted.append(task)
        return task

    def _check(self, entry: Any, where: str, now_s: float) -> Task:
        if not isinstance(entry, dict):
            raise UsageError(f"{where}: expected an object, got {s.shown(entry)}")
        s.closed(entry, SUBMIT_KEYS, where)
        task = parse_task(_in_run_time(entry, where, now_s), where)
        if task.id in self.taken or task.id.startswith(SLOT_PREFIX):
            raise UsageError(f"{where}.id: {task.id!r} is already a task of this swarm")
        if not any(
            task.skill in r.skills and task.payload <= r.max_payload for r in self.scenario.robots
        ):
            raise UsageError(
                f"{where}: no robot has skill {task.skill!r} with payload >= {task.payload:g} kg"
            )
        self.roadmap.check(list(task.position), f"{where}.position")
        if len(self.accepted) >= self.slots:
            raise UsageError(
                f"{where}: no free task slot (this swarm reserved {self.slots} at start)"
            )
        return task

    def _write(self, batch: Sequence[Task]) -> None:
        specs = [_spec_fields(TaskSpec.from_task(t)) for t in batch]
        name = f"{len(list(self.inbox.glob('*.json'))):06d}.json"
        tmp = self.inbox / f".{name}"
        tmp.write_text(json.dumps(specs))
        tmp.replace(self.inbox / name)


def _in_run_time(entry: Mapping[str, Any], where: str, now_s: float) -> dict[str, Any]:
    """The entry with its times moved from "from now" to run time."""
    t = {**entry, "arrival_s": now_s}
    if "window" in entry:
        lo, hi = s.interval(entry, "window", where)
        if lo < 0:
            raise s.fail(where, "window", "[earliest, latest] from now, earliest >= 0", lo)
        t["window"] = [now_s + lo, now_s + hi]
    if "deadline" in entry:
        deadline = s.number(entry, "deadline", where, minimum=0.0, allow_inf=True)
        duration = s.number(entry, "duration", where, 0.0, minimum=0.0)
        if deadline < duration:  # judged as written, from now -- not in run time
            least = f"a number >= the duration ({duration:g} s from now)"
            raise s.fail(where, "deadline", least, entry["deadline"])
        t["deadline"] = now_s + deadline
    return t


def _spec_fields(spec: TaskSpec) -> dict[str, Any]:
    return {name: getattr(spec, name) for name in spec.__dataclass_fields__}


def read_inbox(inbox: Path, seen: set[str]) -> list[TaskSpec]:
    """The agent's side: specs in inbox files not read before (``seen`` is updated)."""
    specs = []
    try:
        names = os.listdir(inbox)  # every tick of every agent: a listing, not a glob
    except FileNotFoundError:
        return specs
    for name in sorted(n for n in names if "0" <= n[:1] <= "9" and n.endswith(".json")):
        if name in seen:
            continue
        seen.add(name)
        for fields in json.loads((inbox / name).read_text(encoding="utf-8")):
            fields["position"] = tuple(fields["position"])
            specs.append(TaskSpec(**fields))
    return specs
