"""The live terminal dashboard of ``swarm run`` (rich), fed by the agents' status files.

Theory of operation
-------------------
Every second each agent replaces ``RUN/status/ROBOT.json`` (``swarm.agent``);
twice a second the dashboard reads them all, with each robot's health as the
launcher knows it (``Control.health``: failed, paused, unresponsive), and the
complete lines of the agents' traces (``read_events``), and draws:

* one row per robot: health, battery, Raft role and term, the leader it
  follows, the task it is executing, its CBBA path, applied log length,
  frames sent and dropped by reason;
* a fleet line: robots by health; open / claimed / done tasks; messages/s;
  drops by reason over the fleet.

Task counts (``task_counts``): from the ledger if a status carries them (a
``tasks`` field ``{"open": n, "claimed": n, "done": n}``; the replica with
the longest applied log is the most up to date, so its counts are shown);
otherwise derived from the committed events of the traces -- a task is done
after ``completion_committed``, claimed after ``claim_committed`` until a
``lease_expired`` returns it, and open once arrived (``arrival_s`` from the
epoch) and neither.  Messages/s (``SendRate``): the fleet's total ``sent``
now minus the total ``RATE_WINDOW_S`` ago (the oldest snapshot kept), over
the seconds between; None until two snapshots exist.  The pure functions
(``fleet_summary``, ``SendRate``, ``task_counts``) are what the tests check;
``watch`` only draws them.
"""

from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich import box
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from swarm import trace as traces

RATE_WINDOW_S = 3.0
ROBOT_COLUMNS = (
    "robot",
    "health",
    "battery",
    "role",
    "term",
    "leader",
    "executing",
    "path",
    "applied",
    "sent",
    "drops",
)
HEADERS = {"battery": "batt", "executing": "task", "applied": "log"}
"""Shown in place of the longer column names, to fit 80 columns."""
WRAPPED = ("path", "drops")
Status = Mapping[str, Any]


# -- reading a live run ------------------------------------------------------------------
def read_events(trace_dir: Path) -> list[dict[str, Any]]:
    """Every complete trace line of a running swarm, ordered by ``t``.

    A last line without its newline is being written right now and is left for
    the next read; a complete line that is not a JSON event is a UsageError.
    """
    paths = sorted(trace_dir.glob("*.jsonl"))
    events = [e for path in paths for e in traces.read(path, complete_lines_only=True)]
    return sorted(events, key=lambda e: float(e["t"]))


# -- the pure summaries ------------------------------------------------------------------
def drops(counts: Mapping[str, int]) -> dict[str, int]:
    """``{"dropped:loss": 3, "sent": 9}`` -> ``{"loss": 3}``."""
    return {k.split(":", 1)[1]: n for k, n in sorted(counts.items()) if k.startswith("dropped:")}


def total_sent(statuses: Mapping[str, Status]) -> int:
    return sum(int(s.get("counts", {}).get("sent", 0)) for s in statuses.values())


@dataclass
class SendRate:
    """Fleet messages/s over the last ``window_s``, from successive status snapshots."""

    window_s: float = RATE_WINDOW_S
    snapshots: deque[tuple[float, int]] = field(default_factory=deque)

    def update(self, now: float, statuses: Mapping[str, Status]) -> float | None:
        self.snapshots.append((now, total_sent(statuses)))
        while len(self.snapshots) > 2 and now - self.snapshots[1][0] >= self.window_s:
            self.snapshots.popleft()  # keep one snapshot at least window_s old
        (then, before), (_, sent) = self.snapshots[0], self.snapshots[-1]
        return (sent - before) / (now - then) if now > then else None


def task_counts(
    statuses: Mapping[str, Status], events: Sequence[Mapping[str, Any]], arrived: int
) -> dict[str, int]:
    """Open / claimed / done tasks (module docstring: ledger field, else the trace)."""
    with_tasks = [s for s in statuses.values() if isinstance(s.get("tasks"), Mapping)]
    if with_tasks:
        newest = max(with_tasks, key=lambda s: int(s.get("applied") or 0))
        return {k: int(newest["tasks"].get(k, 0)) for k in ("open", "claimed", "done")}
    state: dict[str, str] = {}
    for e in events:
        task, kind = e.get("task"), e["event"]
        if task is None or state.get(task) == "done":
            continue
        if kind == "completion_committed":
            state[task] = "done"
        elif kind == "claim_committed":
            state[task] = "claimed"
        elif kind == "lease_expired":
            state[task] = "open"
    held = Counter(v for v in state.values() if v != "open")
    return {
        "open": max(0, arrived - held["claimed"] - held["done"]),
        "claimed": held["claimed"],
        "done": held["done"],
    }


@dataclass(frozen=True)
class FleetSummary:
    health: dict[str, int]
    tasks: dict[str, int]
    sent: int
    messages_per_s: float | None
    drops: dict[str, int]

    def line(self) -> str:
        rate = "-" if self.messages_per_s is None else f"{self.messages_per_s:.0f}"
        dropped = ", ".join(f"{k} {n}" for k, n in self.drops.items()) or "none"
        return (
            f"fleet: {health_text(self.health) or 'no robots yet'} | "
            f"tasks {tasks_text(self.tasks)} | {self.sent} sent, {rate} msg/s | drops: {dropped}"
        )


def health_text(health: Mapping[str, int]) -> str:
    """``{"operational": 4, "failed": 1}`` -> ``"1 failed, 4 operational"``."""
    return ", ".join(f"{n} {state}" for state, n in sorted(health.items()))


def tasks_text(tasks: Mapping[str, int]) -> str:
    """``"2 open / 1 claimed / 4 done"`` (a count the mapping lacks is 0)."""
    return " / ".join(f"{int(tasks.get(k, 0))} {k}" for k in ("open", "claimed", "done"))


def fleet_summary(
    statuses: Mapping[str, Status],
    events: Sequence[Mapping[str, Any]],
    arrived: int,
    messages_per_s: float | None,
) -> FleetSummary:
    fleet_drops: Counter[str] = Counter()
    for s in statuses.values():
        fleet_drops.update(drops(s.get("counts", {})))
    return FleetSummary(
        health=dict(Counter(str(s.get("health", "unknown")) for s in statuses.values())),
        tasks=task_counts(statuses, events, arrived),
        sent=total_sent(statuses),
        messages_per_s=messages_per_s,
        drops=dict(sorted(fleet_drops.items())),
    )


# -- drawing -----------------------------------------------------------------------------
def table(statuses: Mapping[str, Status], title: str) -> Table:
    """The robot table, laid out for a terminal as narrow as 80 columns: no vertical
    rules, short headers (``HEADERS``), and only the two free-text columns, the path
    and the drops, wrapped or cut (the fleet line below gives the drops in full) --
    every other cell is whole, so a robot's id, health and role are never cut to an
    ellipsis (at 80 columns ``amr-1`` and ``amr-2`` both read "amr…" in rich's
    default layout)."""
    view = Table(title=title, box=box.SIMPLE_HEAD, padding=(0, 1, 0, 0), pad_edge=False)
    widest = max(map(len, statuses), default=0)  # an id is never cut, however crowded
    for column in ROBOT_COLUMNS:
        wrapped = column in WRAPPED
        least = widest if column == "robot" else 4 if wrapped else None
        view.add_column(HEADERS.get(column, column), no_wrap=not wrapped, min_width=least)
    for robot, s in sorted(statuses.items()):
        view.add_row(*robot_row(robot, s))
    return view


def robot_row(robot: str, s: Status) -> list[str]:
    counts = s.get("counts", {})
    battery = s.get("battery")
    return [
        robot,
        str(s.get("health", "-")),
        "-" if battery is None else f"{float(battery):.0f}%",
        _cell(s.get("role")),
        _cell(s.get("term")),
        _cell(s.get("leader")),
        str(s.get("task") or "-"),
        " ".join(s.get("path", [])) or "-",
        str(s.get("applied")),
        str(counts.get("sent", 0)),
        ", ".join(f"{k} {n}" for k, n in drops(counts).items()) or "-",
    ]


def _cell(value: Any) -> str:
    return "-" if value is None else str(value)


def watch(run: Any, end: float) -> None:
    console, rate = Console(), SendRate()
    with Live(table({}, _left(end)), console=console, refresh_per_second=4) as live:
        while run.running(end):
            statuses = run.control.health()  # the launcher knows who is failed or paused
            summary = _summary(run, statuses, rate)
            live.update(Group(table(statuses, _left(end)), Text(summary.line())))
            run.control.serve(0.5)


def _left(end: float) -> str:
    return f"swarm — live ({max(0.0, end - time.time()):.0f} s left)"


def _summary(run: Any, statuses: Mapping[str, Status], rate: SendRate) -> FleetSummary:
    now = time.time()
    arrived = sum(1 for t in run.scenario.tasks if t.arrival <= now - run.epoch)
    events = read_events(run.run / "trace")
    return fleet_summary(statuses, events, arrived, rate.update(now, statuses))


def status_view(reply: Mapping[str, Any]) -> Group:
    """``swarm status``: the dashboard's robot table and the fleet's health line
    (``swarm.control.fleet_health``): leader and term ("-" with no live robot), robots
    by health, the ledger's task counts and the orphaned tasks."""
    line = (
        f"leader {reply['leader'] or 'none'}, term {_cell(reply['term'])} | "
        f"{health_text(reply['health']) or 'no robots'} | tasks {tasks_text(reply['tasks'])} | "
        f"orphaned: {', '.join(reply['orphaned']) or 'none'}"
    )
    return Group(table(reply["robots"], f"swarm at {reply['run']}"), Text(line))
