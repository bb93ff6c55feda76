"""The centralised baseline, live: one allocator process, one executor process per robot.

Theory of operation
-------------------
``CentralLaunch`` is ``swarm.launch.Launch`` (the same run directory, the
same ownership of every child: SIGTERM, then SIGKILL by PID, on success, error
or Ctrl-C) with other processes: ``python3 -m swarm.central_agent --id ID
--run DIR`` once per robot and once more with ``--id central``
(``experiments.central.CENTRAL_ID``).  ``config.json`` gains ``central``:
``{"algorithm": "sga" | "hungarian" | "cnp" | "greedy"}``.

Both kinds of process run the pure cores of ``experiments.central``
unchanged, over the swarm's transport (``swarm.transport``: a ROUTER socket,
the scenario's live link model) and wire codec (``swarm.wire``), so the
baseline pays the same network as the swarm:

* the allocator (``CentralAllocator``) hears of each task at its
  ``arrival_s`` after the shared epoch (as every swarm robot does), hears
  ``Status`` reports, and on every tick (``TICK_S``) re-runs its algorithm when
  the live robots or the known tasks changed, sending ``Assign`` (a whole
  path) to each robot whose path changed;
* an executor (``CentralClient``) reports every 0.5 s and follows the newest
  assignment it holds, executing like a swarm robot without a floor
  (``consensus.robot.NodeConfig(drive=False)``): it serves the first task of
  its path it has not served yet, the work lasting the task's duration (at
  least ``MIN_WORK_S``); a task that leaves its path mid-work is released.
  Nobody tells it what others completed, so a reassigned task may be served
  twice (one after the other; overlapping is a violation the checker reports).

Topology: a star -- the allocator knows every robot's endpoint, a robot only
the allocator's.  Trace (``DIR/trace/ID.jsonl``, ``t`` = seconds since the
epoch): ``task_started`` / ``task_completed`` / ``task_released`` (``token`` =
the assignment version), ``central_path`` (an executor's path whenever it
changes), ``central_plan`` (the allocator's plan when it changes), and at exit
an empty ``applied_log`` with the transport counters, so ``swarm check`` and
``Launch.summary`` read these runs as they read the swarm's.  Status files
(``DIR/status/ID.json``) every second, as the agents write them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from consensus.errors import PeerError, UsageError
from experiments.central import (
    ALLOCATORS,
    CENTRAL_ID,
    CentralAllocator,
    CentralClient,
    CentralConfig,
    with_central,
)
from swarm import wire
from swarm.arrivals import Arrivals
from swarm.launch import Launch
from swarm.lifecycle import run_until_stopped
from swarm.scenario import Scenario, loads
from swarm.transport import Transport

TICK_S = 0.1
PEER_WAIT_S = 20.0
MIN_WORK_S = 0.5
"""As ``consensus.robot``: a task's work lasts at least this long."""


class CentralLaunch(Launch):
    """A live run of the central baseline: executors plus the allocator, all owned."""

    def __init__(
        self,
        scenario: Scenario,
        text: str,
        duration_s: float,
        seed: int,
        algorithm: str,
        start_delay_s: float,
    ) -> None:
        if algorithm not in ALLOCATORS:
            raise UsageError(
                f"algorithm: expected one of {', '.join(ALLOCATORS)}, got {algorithm!r}"
            )
        super().__init__(scenario, text, duration_s, seed, world=False, start_delay_s=start_delay_s)
        config = json.loads((self.run / "config.json").read_text())
        config["central"] = {"algorithm": algorithm}
        (self.run / "config.json").write_text(json.dumps(config))

    def start(self) -> None:
        for name in (*(r.id for r in self.scenario.robots), CENTRAL_ID):
            self.respawn(name)

    def respawn(self, name: str) -> None:
        """Start (or start again) one process of the run; the launch owns it."""
        self.procs[name] = self._spawn(name, "swarm.central_agent", "--id", name)


def _endpoint(run: Path, node_id: str) -> str:
    """A free loopback port, or after a restart the endpoint published before
    (the peers are connected to it)."""
    published = run / "endpoints" / node_id
    return published.read_text() if published.exists() else "tcp://127.0.0.1:0"


class Process:
    """What allocator and executor share: socket, peers, loop, trace, status."""

    def __init__(self, node_id: str, run: Path) -> None:
        self.run, self.id = run, node_id
        self.config = json.loads((run / "config.json").read_text())
        self.scenario = loads(self.config["scenario"], "config.json")
        self.fleet = with_central(self.scenario.fleet(), self.scenario.world.size)
        if node_id not in self.fleet.robot_index:
            raise UsageError(f"--id: {node_id!r} is neither a robot of the scenario nor central")
        self.index = self.fleet.robot_index[node_id]
        self.hub = self.fleet.robot_index[CENTRAL_ID]
        self.epoch, self.stop = float(self.config["epoch"]), False
        self.transport = Transport(
            node_id, _endpoint(run, node_id), {}, self.scenario.network.link, self.config["seed"]
        )
        self.trace = open(run / "trace" / f"{node_id}.jsonl", "a", encoding="utf-8")  # noqa: SIM115
        self.core: Any = None

    # -- start-up -----------------------------------------------------------------
    def connect(self, peers: list[str]) -> None:
        """Publish this endpoint (atomically), then wait, bounded, for the peers'."""
        folder = self.run / "endpoints"
        (folder / f".{self.id}").write_text(self.transport.endpoint)
        (folder / f".{self.id}").replace(folder / self.id)
        deadline = time.monotonic() + PEER_WAIT_S
        while not all((folder / p).exists() for p in peers):
            if time.monotonic() > deadline:
                raise SystemExit(f"{self.id}: peers did not publish endpoints in {PEER_WAIT_S} s")
            time.sleep(0.05)
        for peer in sorted(peers):
            self.transport.add_peer(peer, (folder / peer).read_text())

    # -- the loop -----------------------------------------------------------------
    def loop(self) -> None:
        while time.time() < self.epoch:
            time.sleep(0.01)
        self.perform(self.core.on_start(time.monotonic()))
        next_tick, next_status = time.monotonic(), 0.0
        end = self.epoch + float(self.config["duration_s"])
        while not self.stop and time.time() < end:
            due = min(next_tick, self.transport.next_due() or next_tick)
            for sender, frame in self.transport.receive(due - time.monotonic()):
                self.deliver(sender, frame)
            self.transport.flush()
            now = time.monotonic()
            if now >= next_tick:
                self.tick(now)
                next_tick = now + TICK_S
            if time.time() >= next_status:
                self.status()
                next_status = time.time() + 1.0

    def deliver(self, sender: str, frame: bytes) -> None:
        if sender not in self.fleet.robot_index:
            self.transport.counts["dropped:unknown_sender"] += 1
            return
        try:
            msg = wire.decode(frame)
        except PeerError:
            self.transport.counts["dropped:malformed"] += 1
            return
        now = time.monotonic()
        self.perform(self.core.on_message(msg, now, sender))
        self.changed(now)

    def tick(self, now: float) -> None:
        self.perform(self.core.on_tick(now))
        self.changed(now)

    def changed(self, now: float) -> None:
        """After the core stepped: record or act on what changed (subclasses)."""

    def perform(self, out: Any) -> None:
        self.transport.send_all((to, wire.encode(msg)) for to, msg in out.sends)

    def record(self, event: str, **fields: Any) -> None:
        line = {"t": round(time.time() - self.epoch, 6), "robot": self.id, "event": event, **fields}
        self.trace.write(json.dumps(line, sort_keys=True) + "\n")
        self.trace.flush()

    def ids(self, path: Any) -> list[str]:
        return [self.fleet.tasks[j].id for j in path]

    def status(self) -> None:
        status = {"health": "operational", "robot": self.id, **self.describe()}
        status["counts"] = dict(self.transport.counts)
        tmp = self.run / "status" / f".{self.id}.json"
        tmp.write_text(json.dumps(status))
        tmp.replace(self.run / "status" / f"{self.id}.json")

    def describe(self) -> dict[str, Any]:
        return {}

    def close(self) -> None:
        self.record("applied_log", entries=[], counts=dict(self.transport.counts))
        self.status()
        self.trace.close()
        self.transport.close()


class Allocator(Process):
    """The central node: task arrivals in, plans out."""

    def __init__(self, run: Path) -> None:
        super().__init__(CENTRAL_ID, run)
        known = np.zeros(self.fleet.n_tasks, dtype=bool)
        self.core = CentralAllocator(
            self.fleet,
            self.hub,
            self.config["central"]["algorithm"],
            self.scenario.bundle_limit,
            time.monotonic(),
            known,
            CentralConfig(),
        )
        self.arrivals = Arrivals(self.fleet.tasks)

    def tick(self, now: float) -> None:
        due = self.arrivals.due(time.time() - self.epoch)
        if due:
            self.perform(self.core.on_tasks(due, now))
            self.changed(now)
        super().tick(now)

    def changed(self, now: float) -> None:
        if self.core.changed:
            plan = {self.fleet.robots[r].id: self.ids(p) for r, p in sorted(self.core.plan.items())}
            self.record("central_plan", version=self.core.version, plan=plan)

    def describe(self) -> dict[str, Any]:
        return {"role": "allocator", "allocations": self.core.allocations, "task": None}


class Executor(Process):
    """A robot under the allocator: report, follow the newest path, do the work."""

    def __init__(self, robot: str, run: Path) -> None:
        super().__init__(robot, run)
        self.core = CentralClient(
            self.fleet, self.index, self.hub, time.monotonic(), CentralConfig()
        )
        self.done: set[int] = set()
        self.serving: tuple[int, int, float] | None = None
        """(task, assignment version, when the work ends)."""

    def changed(self, now: float) -> None:
        if self.core.changed:
            self.record("central_path", path=self.ids(self.core.bidder.path))
        self.execute(now)

    def execute(self, now: float) -> None:
        path = self.core.bidder.path
        if self.serving is not None:
            task, token, until = self.serving
            if task not in path:
                self._end("task_released")
            elif now >= until:
                self.done.add(task)
                self._end("task_completed")
            else:
                return
        todo = [j for j in path if j not in self.done]
        if todo:
            work = max(float(self.fleet.duration[todo[0]]), MIN_WORK_S)
            self.serving = (todo[0], self.core.held[1], now + work)
            self.record("task_started", task=self.fleet.tasks[todo[0]].id, token=self.core.held[1])

    def _end(self, event: str) -> None:
        assert self.serving is not None
        task, token, _ = self.serving
        self.record(event, task=self.fleet.tasks[task].id, token=token)
        self.serving = None

    def describe(self) -> dict[str, Any]:
        task = self.fleet.tasks[self.serving[0]].id if self.serving else None
        return {"role": "executor", "task": task, "path": self.ids(self.core.bidder.path)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="swarm central-agent")
    parser.add_argument("--id", required=True, help=f"a robot id, or {CENTRAL_ID!r}")
    parser.add_argument("--run", required=True, type=Path)
    args = parser.parse_args(argv)
    node: Process = Allocator(args.run) if args.id == CENTRAL_ID else Executor(args.id, args.run)

    robots = [r.id for r in node.scenario.robots]

    def body() -> None:
        node.connect(robots if args.id == CENTRAL_ID else [CENTRAL_ID])
        node.loop()

    return run_until_stopped(node, body)


if __name__ == "__main__":
    sys.exit(main())
