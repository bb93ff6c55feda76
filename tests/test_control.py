"""``swarm status``'s fleet view, from status files alone (live issue, req. 5)."""

from __future__ import annotations

from swarm.control import fleet_health


def status(health: str, applied: int, leader: str | None, term: int, **more) -> dict:
    return {"health": health, "applied": applied, "leader": leader, "term": term, **more}


def test_fleet_health_names_leader_term_counts_and_orphans():
    robots = {
        "r0": status(
            "operational",
            40,
            "r1",
            3,
            tasks={"open": 2, "claimed": 2, "done": 1},
            claims=[["a", "r2"], ["b", "r0"]],
        ),
        "r1": status(
            "charging",
            41,
            "r1",
            3,
            tasks={"open": 2, "claimed": 2, "done": 2},
            claims=[["a", "r2"], ["c", "r3"]],
        ),
        "r2": status("failed", 30, "r0", 2, tasks={}, claims=[]),
        "r3": status("stopped", 41, None, 3),
        "r4": status("operational", 12, "r0", 2),
    }
    view = fleet_health(robots)
    assert view["health"] == {"operational": 2, "charging": 1, "failed": 1, "stopped": 1}
    assert view["leader"] == "r1", "the leader most live robots follow"
    assert view["term"] == 3
    assert view["tasks"] == {"open": 2, "claimed": 2, "done": 2}, "the longest live log"
    assert view["orphaned"] == ["a", "c"], "claimed by a failed or stopped robot"


def test_fleet_health_with_every_robot_down():
    view = fleet_health({"r0": status("failed", 5, "r0", 1)})
    assert (view["leader"], view["term"], view["tasks"], view["orphaned"]) == (None, None, {}, [])
