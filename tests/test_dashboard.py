"""The dashboard's pure parts: per-robot rows, fleet task counts, messages/s, drops.

Fed fake status dicts and trace events (no processes, no clocks: every time
is given explicitly).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from consensus.errors import UsageError
from swarm.dashboard import (
    ROBOT_COLUMNS,
    SendRate,
    fleet_summary,
    read_events,
    robot_row,
    table,
    task_counts,
)


def status(
    sent: int, applied: int = 0, counts: dict[str, int] | None = None, **extra: object
) -> dict[str, object]:
    return {"counts": {"sent": sent, **(counts or {})}, "applied": applied, **extra}


def event(t: float, kind: str, task: str, robot: str = "r0") -> dict[str, object]:
    return {"t": t, "event": kind, "task": task, "robot": robot}


def test_a_robot_row_shows_health_battery_and_drops_by_reason():
    s = status(
        7,
        3,
        health="operational",
        battery=87.6,
        role="leader",
        term=2,
        leader="r0",
        task="t1",
        path=["t1", "t4"],
        counts={"dropped:loss": 2, "dropped:partition": 1, "received": 5},
    )
    row = dict(zip(ROBOT_COLUMNS, robot_row("r0", s)))
    assert row["health"] == "operational" and row["battery"] == "88%"
    assert row["executing"] == "t1" and row["path"] == "t1 t4"
    assert row["applied"] == "3" and row["sent"] == "7"
    assert row["drops"] == "loss 2, partition 1"
    assert table({"r0": s}, 10.0).row_count == 1


def test_a_robot_without_status_fields_shows_dashes():
    row = dict(zip(ROBOT_COLUMNS, robot_row("r9", {})))
    assert row["health"] == row["battery"] == row["executing"] == row["drops"] == "-"
    assert row["role"] == row["term"] == row["leader"] == "-", "not the word None"


def test_task_counts_come_from_the_most_applied_replicas_ledger_field():
    statuses = {
        "r0": status(0, applied=9, tasks={"open": 1, "claimed": 2, "done": 3}),
        "r1": status(0, applied=4, tasks={"open": 5, "claimed": 0, "done": 0}),
        "r2": status(0, applied=20),  # no ledger field: ignored for the counts
    }
    assert task_counts(statuses, [], arrived=99) == {"open": 1, "claimed": 2, "done": 3}


def test_task_counts_without_the_field_are_derived_from_committed_events():
    events = [
        event(1.0, "claim_committed", "t0"),
        event(1.5, "claim_committed", "t1"),
        event(2.0, "completion_committed", "t0"),
        event(2.5, "claim_committed", "t2"),
        event(3.0, "lease_expired", "t2"),  # t2 back to the auction
        event(3.5, "claim_committed", "t0", robot="r1"),  # after done: ignored
        {"t": 4.0, "event": "leader_elected", "robot": "r0", "term": 2},
    ]
    counts = task_counts({"r0": status(0)}, events, arrived=5)
    assert counts == {"open": 3, "claimed": 1, "done": 1}  # t2, t3, t4 open; t1; t0


def test_fleet_summary_counts_health_sent_and_drops_over_all_robots():
    statuses = {
        "r0": status(10, health="operational", counts={"dropped:loss": 2}),
        "r1": status(5, health="operational", counts={"dropped:loss": 1, "dropped:malformed": 4}),
        "r2": status(1, health="stopped"),
    }
    events = [event(1.0, "claim_committed", "t0")]
    summary = fleet_summary(statuses, events, arrived=2, messages_per_s=12.5)
    assert summary.health == {"operational": 2, "stopped": 1}
    assert summary.sent == 16
    assert summary.drops == {"loss": 3, "malformed": 4}
    assert summary.tasks == {"open": 1, "claimed": 1, "done": 0}
    line = summary.line()
    assert "2 operational, 1 stopped" in line
    assert "tasks 1 open / 1 claimed / 0 done" in line
    assert "16 sent, 12 msg/s" in line  # 12.5 -> :.0f rounds half to even
    assert "drops: loss 3, malformed 4" in line


def test_send_rate_is_the_sent_delta_over_the_window_between_snapshots():
    rate = SendRate(window_s=3.0)
    assert rate.update(0.0, {"r0": status(0)}) is None  # one snapshot: no rate yet
    assert rate.update(1.0, {"r0": status(30), "r1": status(20)}) == pytest.approx(50.0)
    assert rate.update(2.0, {"r0": status(40), "r1": status(20)}) == pytest.approx(30.0)
    # at t=5 the snapshots at 0 and 1 are older than needed: rate over 2 -> 5
    assert rate.update(5.0, {"r0": status(90), "r1": status(20)}) == pytest.approx(50 / 3)
    assert [t for t, _ in rate.snapshots] == [2.0, 5.0]


def test_no_robots_yet_is_a_summary_too():
    summary = fleet_summary({}, [], arrived=0, messages_per_s=None)
    assert summary.sent == 0 and summary.tasks == {"open": 0, "claimed": 0, "done": 0}
    assert "no robots yet" in summary.line() and "- msg/s" in summary.line()


def test_read_events_leaves_a_half_written_line_and_orders_by_time(tmp_path: Path):
    (tmp_path / "r0.jsonl").write_text(
        json.dumps(event(2.0, "claim_committed", "t0")) + "\n" + '{"t": 3.0, "ev'
    )
    (tmp_path / "r1.jsonl").write_text(json.dumps(event(1.0, "claim_committed", "t1")) + "\n")
    assert [e["task"] for e in read_events(tmp_path)] == ["t1", "t0"]


def test_read_events_refuses_a_complete_line_that_is_not_an_event(tmp_path: Path):
    (tmp_path / "r0.jsonl").write_text('{"t": 1.0}\nnot json\n')
    with pytest.raises(UsageError, match=r"r0.jsonl:1: an event needs t and event"):
        read_events(tmp_path)


def test_the_status_line_of_a_fleet_with_no_live_robot_says_no_term():
    """After ``swarm estop`` the line read "leader none, term None"."""
    from rich.console import Console

    from swarm.control import fleet_health
    from swarm.dashboard import status_view

    robots = {"r0": {"health": "stopped", "applied": 3, "term": 2, "tasks": {"done": 1}}}
    console = Console(width=200, record=True)
    console.print(status_view({"ok": True, **fleet_health(robots), "run": "RUN"}))
    assert (
        "leader none, term - | 1 stopped | tasks 0 open / 0 claimed / 1 done"
        in console.export_text()
    )


@pytest.mark.parametrize("width", [80, 120])
def test_at_80_columns_every_robot_id_health_and_role_is_whole(width):
    """The default fleet at a terminal's usual width: rich's default layout cut the
    ids to "amr…" (three robots alike) and the health to "ope…".  Every row's first
    line still holds the id, health, role, leader and task whole; nothing is wider
    than the terminal; the path and drops wrap or are cut, and given room they show."""
    from rich.console import Console

    ids = ["amr-1", "amr-2", "amr-3", "arm-1", "drone-1~12"]
    fields = dict(health="operational", battery=76, role="follower", term=1, leader="arm-1")
    robots = {
        rid: status(774, 104, {"dropped:unroutable": 1}, task="t10", path=["t10", "t05"], **fields)
        for rid in ids
    }
    console = Console(width=width, record=True)
    console.print(table(robots, "live"))
    lines = console.export_text().splitlines()
    assert max(map(len, lines)) <= width
    for rid in ids:
        (row,) = [line for line in lines if line.split()[:1] == [rid]]
        assert row.split()[1:5] == ["operational", "76%", "follower", "1"], row
        assert "arm-1 t10 t10" in " ".join(row.split())
    if width == 120:
        assert "t10 t05" in lines[-2] and "unroutable 1" in lines[-2]
