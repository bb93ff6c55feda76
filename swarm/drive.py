"""The robot's side of the floor: its pose in (``r3/pose``), velocity commands out (``r3/cmd_vel``).

Theory of operation
-------------------
The world process (``swarm.floor``) is the physics: it publishes every
robot's ``Pose`` (position, heading, battery, distance driven) and takes each
robot's ``CmdVel``.  Everything a robot decides is here, in its own process:

* where to go -- the task it holds a committed claim for, else the nearest
  dock while ``RobotNode.charging``, else nowhere (a zero command);
* the route -- ``swarm.world.Roadmap.path`` on the same roadmap the bids were
  priced on, planned from the current pose, and planned again when the goal
  changes or the next waypoint is out of sight (avoidance pushed the robot
  round a corner);
* the command, once per agent tick (``TICK_S`` = 0.1 s: 10 Hz) -- ``pursuit``
  heads for the next waypoint at the robot's speed and brakes onto the goal
  (``BRAKE_MS2``, never overshooting within a tick).

The floor keeps robots from driving into each other with ORCA at 20 Hz on the
commanded velocities (the reactive layer) and halts a robot whose commands
stop for ``WATCHDOG_S`` (a paused or dead process).  Each command carries the
sender's clock as a keep-alive.  Arrival (within ``ARRIVE_M`` of the task) is
reported to the node, which starts the service time then.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import zmq

from consensus.errors import PeerError, UsageError
from consensus.messages import message
from swarm import wire
from swarm.world import BRAKE_MS2, WAYPOINT_TOLERANCE_M, Roadmap

Point = tuple[float, float]

TICK_S = 0.1
ARRIVE_M = 0.6
"""A robot this close to its task's position has arrived (the floor's planning margin
keeps robot centres a little off obstacle-adjacent points)."""


@message("world.pose")
class Pose:
    robot: str
    x: float
    y: float
    heading: float
    battery: float
    distance: float
    arrived: bool


@message("world.cmd_vel")
class CmdVel:
    robot: str
    vx: float
    vy: float
    heartbeat: float
    """Sender's clock; a robot sends a command every tick, which is its keep-alive."""


def pursuit(here: Point, route: list[Point], speed: float) -> Point:
    """The velocity towards ``route[0]``; braking onto the last point of ``route``."""
    (x, y), (tx, ty) = here, route[0]
    gap = math.hypot(tx - x, ty - y)
    if gap < 1e-3:
        return (0.0, 0.0)
    if len(route) == 1:
        speed = min(speed, math.sqrt(2 * BRAKE_MS2 * gap), gap / TICK_S)
    return (speed * (tx - x) / gap, speed * (ty - y) / gap)


class Driver:
    """One robot's link to the floor process: pose in, route and velocity out."""

    def __init__(
        self, agent: Any, endpoints: tuple[str, str], roadmap: Roadmap, peers: Sequence[str] = ()
    ) -> None:
        """``peers``: other robots whose poses to follow too (``positions``), for a
        radio range that moves with the robots (``swarm.agent``)."""
        self.agent, self.roadmap, self.id = agent, roadmap, agent.id
        context = zmq.Context.instance()
        self.sub, self.push = context.socket(zmq.SUB), context.socket(zmq.PUSH)
        for sock in (self.sub, self.push):
            sock.setsockopt(zmq.LINGER, 0)
        for robot in (self.id, *peers):
            self.sub.setsockopt(zmq.SUBSCRIBE, f"{robot}/pose".encode())
        self.positions: dict[str, Point] = {}
        """The latest position read of this robot and each of ``peers``."""
        self.sub.connect(endpoints[0])
        self.push.setsockopt(zmq.SNDHWM, 100)
        self.push.connect(endpoints[1])
        self.pose: Pose | None = None
        self.battery = agent.fleet.robots[agent.index].battery
        self.speed = float(agent.fleet.speed[agent.index])
        self.docks: list[Point] = list(agent.scenario.world.docks)
        self.goal: Point | None = None
        self.route: list[Point] = []

    def tick(self, now: float) -> None:
        """Read poses, tell the node the battery, drive towards the current goal."""
        node = self.agent.node
        if self._poses():
            self.agent.perform(node.battery(self.battery, now))
        goal = self._goal()
        self._command(self._velocity(goal), now)
        if node.work is not None and goal is not None and self._near(goal, ARRIVE_M):
            node.arrived(now)

    def _goal(self) -> Point | None:
        node, fleet = self.agent.node, self.agent.fleet
        if node.work is not None:
            x, y = fleet.tasks[fleet.task_index[node.work.task]].position
            return (float(x), float(y))
        if node.charging and self.pose is not None and self.docks:
            here = (self.pose.x, self.pose.y)
            return min(self.docks, key=lambda d: math.dist(d, here))
        return None

    def _velocity(self, goal: Point | None) -> Point:
        if goal is None or self.pose is None:
            self.goal, self.route = None, []
            return (0.0, 0.0)
        here = (self.pose.x, self.pose.y)
        while len(self.route) > 1 and math.dist(here, self.route[0]) <= WAYPOINT_TOLERANCE_M:
            self.route.pop(0)
        if goal != self.goal or not self.route or not self.roadmap.visible(here, self.route[0]):
            self.goal, self.route = goal, self._plan(here, goal)
        return pursuit(here, self.route, self.speed) if self.route else (0.0, 0.0)

    def _plan(self, here: Point, goal: Point) -> list[Point]:
        try:
            return self.roadmap.path(here, goal)
        except UsageError:  # pushed into the margin band or no way through: counted
            self.agent.transport.counts["world:unplanned"] += 1
            return []

    def _near(self, point: Point, metres: float) -> bool:
        return self.pose is not None and math.dist((self.pose.x, self.pose.y), point) < metres

    def _command(self, velocity: Point, now: float) -> None:
        msg = CmdVel(robot=self.id, vx=velocity[0], vy=velocity[1], heartbeat=now)
        try:
            self.push.send_multipart([f"{self.id}/cmd_vel".encode(), wire.encode(msg)], zmq.NOBLOCK)
        except zmq.Again:
            self.agent.transport.counts["dropped:world_hwm"] += 1

    def _poses(self) -> bool:
        """Take every pose waiting; True if there was one of this robot's own."""
        fresh = False
        while True:
            try:
                _, frame = self.sub.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return fresh
            try:
                pose = wire.decode(frame)
            except PeerError:
                self.agent.transport.counts["dropped:world_malformed"] += 1
                continue
            if not isinstance(pose, Pose):
                continue
            self.positions[pose.robot] = (pose.x, pose.y)
            if pose.robot == self.id:
                self.pose, self.battery, fresh = pose, pose.battery, True

    def close(self) -> None:
        self.sub.close(linger=0)
        self.push.close(linger=0)
