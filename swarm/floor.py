"""The world process: the pymunk floor in real time, poses out, goals in.

Theory of operation
-------------------
``python3 -m swarm.floor --run DIR`` builds ``swarm.world.Floor`` from the
run's scenario, binds a PUB socket (poses) and a PULL socket (commands) on
free loopback ports and publishes them as ``DIR/endpoints/world-pub`` and
``world-cmd``.  It steps the floor at the fixed ``world.DT`` against the
wall clock (catching up by whole steps if it falls behind) and every
``POSE_S`` publishes, per robot, topic ``r3/pose`` with a ``Pose`` message
(position, heading, battery, distance driven, arrived).  Robots send topic
``r3/cmd_vel`` with a ``CmdVel`` (the velocity they want; ``swarm.drive``
plans and follows the route in the robot's own process); the floor's ORCA
layer turns it into a collision-free one.  A frame whose topic and robot
disagree, or junk, is dropped and counted.  A robot whose commands stop (its
process paused or dead) is halted after ``WATCHDOG_S``: a stale command never
keeps a robot driving.  At the end it writes its own trace
line ``world_final`` with each robot's distance driven and battery.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import zmq

from consensus.errors import PeerError, UsageError
from swarm import wire
from swarm.drive import CmdVel, Pose
from swarm.lifecycle import run_until_stopped
from swarm.scenario import loads
from swarm.world import DT, Floor

POSE_S = 0.1
WATCHDOG_S = 1.5


class FloorProcess:
    def __init__(self, run: Path) -> None:
        self.run = run
        config = json.loads((run / "config.json").read_text())
        self.scenario = loads(config["scenario"], "config.json")
        self.epoch, self.end = float(config["epoch"]), float(config["epoch"]) + config["duration_s"]
        self.floor = Floor.for_scenario(self.scenario)
        context = zmq.Context.instance()
        self.pub, self.pull = context.socket(zmq.PUB), context.socket(zmq.PULL)
        for name, sock in (("world-pub", self.pub), ("world-cmd", self.pull)):
            sock.setsockopt(zmq.LINGER, 0)
            port = sock.bind_to_random_port("tcp://127.0.0.1")
            tmp = run / "endpoints" / f".{name}"
            tmp.write_text(f"tcp://127.0.0.1:{port}")
            tmp.replace(run / "endpoints" / name)
        self.driving: set[str] = set()
        self.heard: dict[str, float] = {}
        self.stop, self.dropped = False, 0

    def loop(self) -> None:
        began, steps, next_pose = time.monotonic(), 0, 0.0
        while not self.stop and time.time() < self.end:
            self.commands()
            due = int((time.monotonic() - began) / DT)
            while steps < due:
                self.floor.step()
                steps += 1
            self.watchdog()
            if time.monotonic() >= next_pose:
                self.publish()
                next_pose = time.monotonic() + POSE_S
            time.sleep(max(0.0, began + (steps + 1) * DT - time.monotonic()))

    def commands(self) -> None:
        while True:
            try:
                parts = self.pull.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return
            try:
                self.command(parts)
            except (PeerError, UsageError):
                self.dropped += 1  # junk or an impossible command: counted, never fatal

    def command(self, parts: list[bytes]) -> None:
        msg = wire.decode(parts[-1])
        if (
            len(parts) != 2
            or not isinstance(msg, CmdVel)
            or msg.robot not in self.floor.robot_ids
            or parts[0] != f"{msg.robot}/cmd_vel".encode()
        ):
            raise PeerError(f"not a cmd_vel frame: {parts[0][:40]!r}")
        self.heard[msg.robot] = time.monotonic()
        if msg.vx == 0.0 and msg.vy == 0.0:
            self.floor.stop(msg.robot)
            self.driving.discard(msg.robot)
        else:
            self.floor.command_velocity(msg.robot, (msg.vx, msg.vy))
            self.driving.add(msg.robot)

    def watchdog(self) -> None:
        now = time.monotonic()
        for robot in sorted(self.driving):
            if now - self.heard.get(robot, now) > WATCHDOG_S:
                self.floor.stop(robot)
                self.driving.discard(robot)

    def publish(self) -> None:
        for robot in self.floor.robot_ids:
            x, y, heading = self.floor.pose(robot)
            pose = Pose(
                robot=robot,
                x=float(x),
                y=float(y),
                heading=float(heading),
                battery=float(self.floor.battery(robot)),
                distance=float(self.floor.distance_driven(robot)),
                arrived=bool(self.floor.arrived(robot, 0.5)),
            )
            self.pub.send_multipart([f"{robot}/pose".encode(), wire.encode(pose)])

    def close(self) -> None:
        final = {
            r: {"distance_m": self.floor.distance_driven(r), "battery": self.floor.battery(r)}
            for r in self.floor.robot_ids
        }
        line = {
            "t": round(time.time() - self.epoch, 6),
            "robot": None,
            "event": "world_final",
            "robots": final,
            "dropped": self.dropped,
        }
        with open(self.run / "trace" / "world.jsonl", "a", encoding="utf-8") as out:
            out.write(json.dumps(line, sort_keys=True) + "\n")
        self.pub.close(linger=0)
        self.pull.close(linger=0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="swarm floor")
    parser.add_argument("--run", required=True, type=Path)
    args = parser.parse_args(argv)
    world = FloorProcess(args.run)
    return run_until_stopped(world, world.loop)


if __name__ == "__main__":
    sys.exit(main())
