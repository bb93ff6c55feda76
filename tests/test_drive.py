"""The robot's side of the floor (``swarm.drive``) and the floor's cmd_vel intake (live, req. 3)."""

from __future__ import annotations

import json
import math
import time
from types import SimpleNamespace

import pytest

from consensus.errors import PeerError
from swarm import wire
from swarm.drive import TICK_S, CmdVel, Driver, pursuit
from swarm.floor import FloorProcess
from swarm.world import BRAKE_MS2, DT

SCENARIO = """
[scenario]
name = "drive"
duration_s = 5.0
[world]
size = [20.0, 10.0]
[[robots]]
id = "r0"
position = [2.0, 2.0]
speed = 1.5
skills = ["pick"]
[[robots]]
id = "r1"
position = [15.0, 8.0]
speed = 1.5
skills = ["pick"]
"""


def test_pursuit_heads_for_the_next_waypoint_at_full_speed():
    vx, vy = pursuit((0.0, 0.0), [(3.0, 4.0), (10.0, 4.0)], 1.5)
    assert math.hypot(vx, vy) == pytest.approx(1.5)
    assert (vx, vy) == pytest.approx((0.9, 1.2))


def test_pursuit_brakes_onto_the_goal_and_never_overshoots_in_a_tick():
    far = pursuit((0.0, 0.0), [(10.0, 0.0)], 1.5)
    assert far == pytest.approx((1.5, 0.0))
    near = pursuit((0.0, 0.0), [(0.5, 0.0)], 1.5)
    assert near[0] == pytest.approx(math.sqrt(2 * BRAKE_MS2 * 0.5))
    close = pursuit((0.0, 0.0), [(0.01, 0.0)], 1.5)
    assert close[0] * TICK_S <= 0.01 + 1e-12
    assert pursuit((1.0, 1.0), [(1.0, 1.0)], 1.5) == (0.0, 0.0)


@pytest.fixture
def floor(tmp_path):
    (tmp_path / "endpoints").mkdir()
    (tmp_path / "trace").mkdir()
    config = {"scenario": SCENARIO, "epoch": time.time(), "duration_s": 5.0}
    (tmp_path / "config.json").write_text(json.dumps(config))
    process = FloorProcess(tmp_path)
    yield process
    process.close()


def frame(robot: str, vx: float, vy: float, topic: str | None = None) -> list[bytes]:
    msg = wire.encode(CmdVel(robot=robot, vx=vx, vy=vy, heartbeat=0.0))
    return [(topic or f"{robot}/cmd_vel").encode(), msg]


def test_the_floor_drives_a_robot_by_its_cmd_vel_and_halts_it_on_zero(floor):
    floor.command(frame("r0", 1.0, 0.0))
    assert "r0" in floor.driving
    for _ in range(round(1.0 / DT)):
        floor.floor.step()
    x, y, _ = floor.floor.pose("r0")
    assert 2.5 < x < 3.1 and y == pytest.approx(2.0, abs=0.05)
    floor.command(frame("r0", 0.0, 0.0))
    assert "r0" not in floor.driving


def test_the_floor_refuses_frames_whose_topic_robot_or_kind_is_wrong(floor):
    for parts in (
        frame("r0", 1.0, 0.0, topic="r9/cmd_vel"),
        frame("r9", 1.0, 0.0),
        [b"r0/cmd_vel", b"\x00junk"],
        [frame("r0", 1.0, 0.0)[1]],
    ):
        with pytest.raises(PeerError):
            floor.command(parts)
    assert not floor.driving


def test_a_robot_whose_commands_stop_is_halted_by_the_watchdog(floor, monkeypatch):
    floor.command(frame("r0", 1.0, 0.0))
    later = time.monotonic() + 10.0
    monkeypatch.setattr(time, "monotonic", lambda: later)
    floor.watchdog()
    assert not floor.driving


def fake_agent(robot: str, index: int) -> SimpleNamespace:
    """What a ``Driver`` reads of its agent."""
    return SimpleNamespace(
        id=robot,
        index=index,
        fleet=SimpleNamespace(robots=[SimpleNamespace(battery=100.0)] * 2, speed=[1.5, 1.5]),
        scenario=SimpleNamespace(world=SimpleNamespace(docks=[])),
    )


def read_poses(driver: Driver, floor: FloorProcess, want: set[str]) -> None:
    """Publish until the driver has read a position of every robot in ``want`` (a SUB
    socket drops what is published before its subscription is up): bounded."""
    deadline = time.monotonic() + 5.0
    while set(driver.positions) < want and time.monotonic() < deadline:
        floor.publish()
        time.sleep(0.02)
        driver._poses()


def test_a_driver_follows_its_peers_poses_only_when_asked(floor, tmp_path):
    """For a radio range that moves with the robots the agent needs every robot's
    position: a driver given ``peers`` reads theirs too, and still takes only its own
    pose as its own; without peers it reads its own alone."""
    endpoints = tuple((tmp_path / "endpoints" / n).read_text() for n in ("world-pub", "world-cmd"))
    roadmap = floor.floor.roadmap
    following = Driver(fake_agent("r0", 0), endpoints, roadmap, peers=["r1"])
    alone = Driver(fake_agent("r0", 0), endpoints, roadmap)
    try:
        read_poses(following, floor, {"r0", "r1"})
        read_poses(alone, floor, {"r0"})
        for _ in range(10):  # more poses of both robots reach the socket
            floor.publish()
        time.sleep(0.05)
        alone._poses()
        assert following.positions == {"r0": (2.0, 2.0), "r1": (15.0, 8.0)}
        assert following.pose is not None and (following.pose.x, following.pose.y) == (2.0, 2.0)
        assert alone.positions == {"r0": (2.0, 2.0)}
    finally:
        following.close()
        alone.close()
