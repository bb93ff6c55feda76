"""One robot process: poll, decode, step the cores, perform their output.

Theory of operation
-------------------
``python3 -m swarm.agent --id r3 --run DIR`` reads ``DIR/config.json`` (written
by ``swarm.launch``: the scenario, seed, start epoch, duration), binds its
ROUTER socket on a free loopback port, publishes the endpoint as
``DIR/endpoints/r3`` and waits (bounded) for every peer's, then runs the same
``consensus.robot.RobotNode`` the simulator runs.  Its write-ahead log lives in
``DIR/wal/r3`` (``swarm.wal``): every Raft ``Ready`` is fsynced before its
messages are sent, and a restarted agent replays it.

The loop: wait for a frame or the next tick (``TICK_S``), whichever is first;
``wire.decode`` each frame -- a malformed, oversized, unknown-kind or
unknown-sender frame is dropped and counted, never fatal; step the node;
persist, trace, send.  Task arrivals follow the scenario's ``arrival_s``
measured from the shared epoch, those due together announced as one batch
(``swarm.arrivals``).  Trace events go to ``DIR/trace/r3.jsonl``
with ``t`` = seconds since the epoch (one machine: one time base); every
second the agent writes ``DIR/status/r3.json`` for the dashboard.  SIGTERM
ends the loop cleanly -- also while the agent waits for its peers or for the
epoch; the final trace line is the applied log, for ``swarm check``.

With a floor (``config.json`` ``world``), the agent's ``swarm.drive.Driver``
reads the robot's pose and battery from the floor process, plans its route
and sends velocity commands: work starts on arrival and takes the task's
duration; bids use the floor's
roadmap distances (the travel model the robots drive); the battery goes to
``RobotNode.battery``, and a charging robot with no work drives to the
nearest dock.  With ``topology = "range"`` on a floor, the radio range moves
with the robots: the driver follows every robot's pose, and each tick the CBBA
neighbours become the robots within ``range_m`` of this one by the latest poses
(``netsim.topology.in_range``; ``follow_range``, an ``in_range`` trace event
when they change).  As in the simulator, the range is CBBA's gossip graph:
Raft and other unicasts reach any robot.  Without a floor the robots stand
where the scenario puts them (so does the range graph) and the work is the
duration alone.  A scheduled ``lie`` (``net.json`` ``lies``) rewrites every
table the robot sends (``netsim.lies``; a ``lying`` trace event when it starts
or stops).  Tasks
submitted to the running swarm arrive through ``RUN/inbox`` (``swarm.submit``)
and fill the reserved slots (``config.json`` ``submit_slots``).

``SWARM_PROFILE=DIR`` in the environment runs the agent under ``cProfile`` and
writes ``DIR/ROBOT.prof`` (the main thread's CPU seconds) when it ends;
``python3 -m pstats`` reads it.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from consensus.async_cbba import AsyncConfig, Output, destination
from consensus.errors import PeerError
from consensus.fleet import Fleet, Task, with_slots
from consensus.messages import KIND_OF, BidTable
from consensus.robot import NodeConfig, RobotNode
from netsim.lies import LIES, tell
from netsim.sim import default_voters
from netsim.topology import RepairRotation, holdoff_for, in_range, is_full_mesh
from swarm import wire
from swarm.arrivals import Arrivals
from swarm.drive import TICK_S, Driver
from swarm.lifecycle import follow_launcher, run_until_stopped
from swarm.scenario import Scenario, loads
from swarm.submit import read_inbox
from swarm.transport import Transport
from swarm.wal import WriteAheadLog
from swarm.world import Roadmap, roadmap_fleet

PEER_WAIT_S = 20.0

CONTROL_REREAD_S = 1.0
"""``net.json`` is re-read at least this often even when its ``stat`` looks unchanged."""

TABLE_KIND = KIND_OF[BidTable]

REPAIR_FANOUT = 4
"""Neighbours each periodic CBBA rebroadcast reaches (``AsyncConfig.repair_fanout``).
A full mesh of 100 agents otherwise sends 9,900 frames per 0.5 s period while
nothing changes -- more than two cores decode; with 4, a quiet robot sends 4 frames
a period whatever the fleet's size.  They are taken in turn: on a graph of degree 4 or
less (the default fleet of 5, a grid) every neighbour gets every one; on a denser one
each gets one of ours every ceil(degree / 4) periods, and news of us relayed by the
others in between (every table carries every stamp its sender holds).  At 100 agents
on the full mesh, 4 rather than 8 took the idle CPU per agent from 2.0 % to 1.4 %
(``bench live``'s ``idle_cpu_pct``)."""


def cbba_config(scenario: Scenario, graph: nx.Graph) -> AsyncConfig:
    """The agents' CBBA: repairs to ``REPAIR_FANOUT`` neighbours; the holdoff sized for
    the scenario's ``graph`` (``netsim.topology.holdoff_for``: longer beyond 20 robots on a
    full mesh); the failure detector as the scenario sets it, else one hop's timeout
    -- a live fleet talks over a full graph by default, where news of every robot
    comes from every peer (``swarm sim`` sizes it for sparse graphs too)."""
    config = AsyncConfig(repair_fanout=REPAIR_FANOUT, narrow_relays=is_full_mesh(graph))
    config = replace(config, holdoff_s=holdoff_for(graph, config.holdoff_s))
    if scenario.failure_timeout_s is None:
        return config
    return replace(config, failure_timeout_s=scenario.failure_timeout_s)


class Agent:
    def __init__(self, robot_id: str, run: Path) -> None:
        self.run, self.id = run, robot_id
        self.config = json.loads((run / "config.json").read_text())
        self.scenario: Scenario = loads(self.config["scenario"], "config.json")
        if self.config.get("stream"):
            duration = float(self.config["duration_s"])
            self.scenario = self.scenario.streamed(duration)  # the launcher's draw exactly
        self.roadmap = Roadmap(self.scenario.world) if self.config.get("world") else None
        self.fleet = with_slots(self._fleet(), int(self.config.get("submit_slots", 0)))
        self.inbox_seen: set[str] = set()
        self.index = self.fleet.robot_index[robot_id]
        graph, ids = self.scenario.graph(), [r.id for r in self.scenario.robots]
        self.neighbours = [ids[n] for n in sorted(graph[self.index])]
        """CBBA tables go to the scenario topology's neighbours only, as in the
        simulator; Raft and other unicasts reach any robot directly."""
        self.cbba = cbba_config(self.scenario, graph)
        self.repairs = RepairRotation(
            self.cbba.repair_fanout, np.random.default_rng([self.config["seed"], self.index, 1])
        )
        """Which neighbours a periodic rebroadcast reaches (``REPAIR_FANOUT`` in turn)."""
        self.epoch, self.stop = float(self.config["epoch"]), False
        self.clock = Clock(self.epoch)
        self.net_version: Any = None
        self.net_seen: tuple[int, int, int] | None = None
        self.net_path, self.inbox_path = run / "net.json", run / "inbox"
        self.status_paths = (
            run / "status" / f".{robot_id}.json",
            run / "status" / f"{robot_id}.json",
        )
        self.net_reread_at = 0.0
        self.lie: str | None = None
        """The lie this robot tells in CBBA (a scheduled ``lie`` fault), or None."""
        self.transport = Transport(
            robot_id,
            self._endpoint(),
            {},
            self.scenario.network.link,
            self.config["seed"],
        )
        self.arrivals = Arrivals(self.fleet.tasks)
        self.next_arrival = self.arrivals.next_at
        """Seconds from the epoch of the next unannounced arrival (inf: none left)."""
        self.trace = open(run / "trace" / f"{robot_id}.jsonl", "a", encoding="utf-8")  # noqa: SIM115
        self.wal = WriteAheadLog.open(run / "wal" / robot_id)
        self.node = self._node()
        network = self.scenario.network
        self.range_m = network.range_m if network.topology == "range" else None
        """The radio range the CBBA neighbours follow, for a ``range`` topology."""
        self.world = self._driver() if self.roadmap is not None else None

    def _driver(self) -> Driver:
        """The link to the floor process, once it has published its endpoints."""
        assert self.roadmap is not None
        deadline = self.peer_deadline()
        names = [self.run / "endpoints" / n for n in ("world-pub", "world-cmd")]
        while not all(p.exists() for p in names) and time.monotonic() < deadline:
            time.sleep(0.05)
        pub, cmd = (p.read_text() for p in names)
        peers = [r.id for r in self.scenario.robots if r.id != self.id] if self.range_m else []
        return Driver(self, (pub, cmd), self.roadmap, peers)

    def _endpoint(self) -> str:
        """Where to bind: the config's fixed endpoint (``swarm.standalone``, any host);
        after a restart the one this robot published before (its peers know it);
        else a free loopback port."""
        published = self.run / "endpoints" / self.id
        if "bind" in self.config:
            return str(self.config["bind"])
        return published.read_text() if published.exists() else "tcp://127.0.0.1:0"

    def _fleet(self) -> Fleet:
        """The scenario's fleet; on a floor, with roadmap distances (bids use the
        travel model the robots drive)."""
        if self.roadmap is None:
            return self.scenario.fleet()
        return roadmap_fleet(self.scenario, self.roadmap)

    def travel(self, task: Task) -> tuple[Any, Any]:
        """A submitted task's distances from every robot and to every catalogue entry."""
        assert self.roadmap is not None
        here = [task.position]
        starts = [r.position for r in self.fleet.robots]
        return (
            self.roadmap.distances(starts, here)[:, 0],
            self.roadmap.distances(here, [t.position for t in self.fleet.tasks])[0],
        )

    def _node(self) -> RobotNode:
        ids = [r.id for r in self.fleet.robots]
        voters = default_voters(ids)
        learners = tuple(r for r in ids if r not in voters)
        rng = np.random.default_rng([self.config["seed"], self.index, int(time.time())])
        return RobotNode(
            self.fleet,
            self.index,
            self.scenario.bundle_limit,
            self.clock.now(),
            voters=voters,
            learners=learners,
            rng=rng,
            encode=wire.encode,
            decode=wire.decode,
            config=NodeConfig(drive=bool(self.config.get("world"))),
            cbba=self.cbba,
            restore=self.wal.load(),
            travel=self.travel if self.roadmap is not None else None,
        )

    # -- start-up -----------------------------------------------------------------
    def connect(self) -> None:
        mine = self.run / "endpoints" / self.id
        (self.run / "endpoints" / f".{self.id}").write_text(self.transport.endpoint)
        (self.run / "endpoints" / f".{self.id}").replace(mine)  # peers never read half
        peers = [r.id for r in self.fleet.robots if r.id != self.id]
        deadline = self.peer_deadline()
        while not self.stop and time.monotonic() < deadline:
            if set(peers) <= set(os.listdir(self.run / "endpoints")):
                for peer in sorted(peers):
                    self.transport.add_peer(peer, (self.run / "endpoints" / peer).read_text())
                return
            time.sleep(0.1)
        if self.stop:
            return  # stopped while waiting: the loop returns at once too
        raise SystemExit(f"agent {self.id}: peers did not publish endpoints by the deadline")

    def peer_deadline(self) -> float:
        """When to stop waiting for peers (monotonic): ``peer_wait_s`` of config.json
        (default ``PEER_WAIT_S``) past the shared epoch, so a fleet given a later epoch
        to start in (many processes) also waits longer for its last peer."""
        wait = float(self.config.get("peer_wait_s", PEER_WAIT_S))
        return time.monotonic() + max(0.0, self.epoch - time.time()) + wait

    # -- the loop -----------------------------------------------------------------
    def loop(self) -> None:
        while not self.stop and (wait := self.epoch - time.time()) > 0:
            time.sleep(min(wait, 0.25))  # 100 agents waking every 10 ms slow each other's start
        if self.stop:
            return  # SIGTERM before the start: nothing ran, close() records the empty log
        self.perform(self.node.on_start(self.clock.now()))
        next_tick, next_status = time.monotonic(), 0.0
        end = self.epoch + float(self.config["duration_s"])
        while not self.stop and time.time() < end:
            frames = self.transport.receive(self.due(next_tick) - time.monotonic())
            self.deliver_all(frames)
            self.perform(self.node.poll(self.clock.now()))
            self.announce(self.clock.now())
            self.transport.flush()
            if time.monotonic() >= next_tick:
                next_tick = time.monotonic() + TICK_S
                now = self.clock.now()  # the robot's own clock (clock_skew faults)
                self.control(now)
                self.submitted(now)
                self.perform(self.node.on_tick(now))
                if self.world is not None:
                    self.world.tick(now)
                    self.follow_range()
            if time.time() >= next_status:
                self.status()
                next_status = time.time() + 1.0

    def follow_range(self) -> None:
        """The CBBA neighbours: the robots within ``range_m`` by the latest poses the
        driver read (a robot not yet heard of stands where the scenario puts it)."""
        if self.range_m is None or self.world is None:
            return
        robots, seen = self.scenario.robots, self.world.positions
        positions = [seen.get(r.id, r.position) for r in robots]
        near = [robots[n].id for n in in_range(positions, self.index, self.range_m)]
        if near != self.neighbours:
            self.neighbours = near
            self.record("in_range", robots=near)

    def due(self, next_tick: float) -> float:
        """Monotonic time to wake by: the next tick, a delayed frame's release, the
        node's held-off CBBA change, or the next task arrival -- whichever is first."""
        due = [next_tick, self.transport.next_due() or next_tick]
        local = self.node.poll_due()
        if local is not None:
            due.append(time.monotonic() + (local - self.clock.now()) / self.clock.rate)
        if self.next_arrival < np.inf:
            due.append(time.monotonic() + self.epoch + self.next_arrival - time.time())
        return min(due)

    def control(self, now: float) -> None:
        """Apply the launcher's live network settings when ``net.json`` changes.

        Every tick costs one ``stat``: the file is read when its identity (inode,
        size, change time) moved -- the launcher replaces it whole -- and at least
        every ``CONTROL_REREAD_S`` whatever the stat says, since two replacements
        within one tick of the file system's coarse clock may look alike."""
        path = self.net_path
        try:
            stat = os.stat(path)
        except OSError:
            return  # absent or being replaced: next tick
        seen = (stat.st_ino, stat.st_size, stat.st_ctime_ns)
        if seen == self.net_seen and time.monotonic() < self.net_reread_at:
            return
        try:
            net = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            return  # absent or being replaced: next tick
        self.net_seen, self.net_reread_at = seen, time.monotonic() + CONTROL_REREAD_S
        if net.get("version") == self.net_version:
            return
        self.net_version = net.get("version")
        self.transport.blocked = {b for a, b in net.get("blocked", []) if a == self.id}
        loss = net.get("loss")
        model = self.scenario.network.link
        extra = {b: float(p) for a, b, p in net.get("extra_loss", []) if a == self.id}
        self.transport.set_model(model if loss is None else replace(model, loss=float(loss)), extra)
        self.clock.set_rate(1.0 + float(net.get("clock_skew", {}).get(self.id, 0.0)))
        lie = net.get("lies", {}).get(self.id)
        lie = lie if lie in LIES else None  # the launcher writes only valid ones
        if lie != self.lie:
            self.lie = lie
            self.record("lying", lie=lie)
        if net.get("estop"):
            self.perform(self.node.emergency_stop("launcher", now))

    def deliver_all(self, frames: list[tuple[str, bytes]]) -> None:
        """Step the node with one batch of frames and perform what it asks: the control
        plane first (Raft, forwarded commands, emergency stops, in arrival order), its
        output persisted and sent at once; then CBBA with only each sender's newest
        table of the batch -- a robot's table is its whole state, so an older one
        carries nothing the newer does not (``coalesced``) -- merged together with
        one rebuild (``RobotNode.on_tables``).
        Under load a batch holds many tables.  Sending the Raft replies before a table
        is even decoded keeps a claim's round trip (forward, append, acknowledgement,
        commit: one hop each through a busy process) from waiting for the merges."""
        control, tables = split_frames(frames)
        self.transport.counts["coalesced"] += len(frames) - len(control) - len(tables)
        messages = [(sender, self.decoded(sender, frame)) for sender, frame in control]
        now = self.clock.now()
        self.perform_all(
            [self.node.on_message(msg, now, sender) for sender, msg in messages if msg is not None]
        )
        read = [self.decoded(sender, frame) for sender, frame in tables]
        bids = [msg for msg in read if isinstance(msg, BidTable)]  # a stale one the core drops
        if bids:
            self.perform(self.node.on_tables(bids, self.clock.now()))

    def decoded(self, sender: str, frame: bytes) -> Any:
        """One frame's message; None (counted) for junk or a stranger."""
        if sender not in self.fleet.robot_index:
            self.transport.counts["dropped:unknown_sender"] += 1
            return None
        try:
            return wire.decode(frame)
        except PeerError:
            self.transport.counts["dropped:malformed"] += 1
            return None

    def announce(self, now: float) -> None:
        """Announce the tasks whose ``arrival_s`` (from the epoch) has come, together."""
        elapsed = time.time() - self.epoch
        if elapsed < self.next_arrival:
            return
        self.perform(self.node.on_tasks(self.arrivals.due(elapsed), now))
        self.next_arrival = self.arrivals.next_at

    def submitted(self, now: float) -> None:
        """Tasks the launcher accepted (``swarm.submit``): commit them through the log."""
        for spec in read_inbox(self.inbox_path, self.inbox_seen):
            self.perform(self.node.submit(spec, now))

    def perform(self, out: Output) -> None:
        self.perform_all([out])

    def perform_all(self, outs: list[Output | None]) -> None:
        """The outputs of one batch of frames, in order: every Raft Ready made durable
        with one fsync before any message leaves (etcd's batching of Readys); then
        events, unicasts, and the last CBBA table only -- a robot's table is its
        whole state, so a later one carries everything an earlier one did.  A table
        that is only a periodic rebroadcast goes to ``REPAIR_FANOUT`` neighbours, and one
        that is relayed news alone to them and the robots it newly names
        (``AsyncConfig.narrow_relays``)."""
        done = [out for out in outs if out is not None]
        readies = [ready for out in done for ready in out.persist]
        if readies:
            self.wal.save_all(readies)
        for out in done:
            for event in out.events:
                self.record(event.pop("event"), **event)
            self.transport.send_all((to, wire.encode(msg)) for to, msg in out.sends)
        broadcasts = [out for out in done if out.broadcast is not None]
        if not broadcasts:
            return
        targets = self.neighbours
        repair, named = destination(broadcasts)
        if repair:
            targets = self.repairs.targets(targets)
        elif named is not None:
            targets = self.repairs.narrowed(targets, [self.fleet.robots[k].id for k in named])
        table = broadcasts[-1].broadcast
        if self.lie is not None:  # a lie fault: the core is honest, what it sends is not
            table = tell(self.lie, table, self.fleet.n_robots)
        self.transport.broadcast(targets, wire.encode(table))

    def record(self, event: str, **fields: Any) -> None:
        line = {"t": round(time.time() - self.epoch, 6), "robot": self.id, "event": event, **fields}
        self.trace.write(json.dumps(line, sort_keys=True) + "\n")
        self.trace.flush()

    def status(self) -> None:
        node = self.node
        work = node.work.task if node.work else None
        status = {
            "health": "stopped"
            if node.stopped
            else ("charging" if node.charging else "operational"),
            "robot": self.id,
            "role": node.raft.role,
            "term": node.raft.term,
            "leader": node.raft.leader,
            "task": work,
            "path": [self.fleet.tasks[j].id for j in node.cbba.bidder.path],
            "battery": self.world.battery if self.world else self.fleet.robots[self.index].battery,
            "counts": dict(self.transport.counts),
            "applied": len(node.applied),
            "tasks": self.task_counts(),
            "claims": [[t, h[0]] for t in node.ledger.tasks() if (h := node.ledger.holder(t))],
        }
        tmp, final = self.status_paths
        tmp.write_text(json.dumps(status))
        os.replace(tmp, final)

    def task_counts(self) -> dict[str, int]:
        """The ledger's tasks by status, an open one only once it has arrived: the
        leader commits the whole catalogue when elected (``consensus.robot``, module doc
        item 5), and a task nobody may bid on yet is not open work."""
        elapsed, ledger, fleet = time.time() - self.epoch, self.node.ledger, self.fleet
        counts: Counter[str] = Counter()
        for t in ledger.tasks():
            status = ledger.task_status(t)
            j = fleet.task_index.get(t)  # None: a submission no slot was left for
            if status != "open" or j is None or fleet.tasks[j].arrival <= elapsed:
                counts[str(status)] += 1
        return dict(counts)

    def close(self) -> None:
        if self.world is not None:
            self.world.close()
        applied = [[e.index, e.term] for e in self.node.applied]
        self.record("applied_log", entries=applied, counts=dict(self.transport.counts))
        self.status()
        self.trace.close()
        self.wal.close()
        self.transport.close()


def split_frames(
    frames: list[tuple[str, bytes]],
) -> tuple[list[tuple[str, bytes]], list[tuple[str, bytes]]]:
    """``(sender, frame)``s split by the header alone (``wire.kind_of``): every frame
    that is not a CBBA table -- Raft, forwards, junk (decoded later, counted) -- in
    order, and the tables in order without those a later table of the same sender
    supersedes.  A robot behind on its reading finds hundreds of tables queued;
    decoding and merging only the last of each keeps it -- and the Raft messages
    queued behind them -- from falling further behind.  Tables come in the order the
    peer sent them unless a reorder fault delays one; the core then drops the stale one."""
    is_table = [wire.kind_of(frame) == TABLE_KIND for _, frame in frames]
    last = {frames[n][0]: n for n, table in enumerate(is_table) if table}
    control = [f for n, f in enumerate(frames) if not is_table[n]]
    tables = [f for n, f in enumerate(frames) if is_table[n] and last[f[0]] == n]
    return control, tables


class Clock:
    """The robot's local clock: seconds since the shared ``epoch`` when made, then
    advancing with monotonic time at ``rate`` seconds per real second (1 unless a
    ``clock_skew`` fault is in force; rate changes are continuous).  On the epoch's
    time base because the core compares it with task windows, which are seconds
    from the scenario's start, as the simulator's robots' clocks are."""

    def __init__(self, epoch: float = 0.0) -> None:
        self.real, self.local = time.monotonic(), time.time() - epoch
        self.rate = 1.0

    def now(self) -> float:
        return self.local + (time.monotonic() - self.real) * self.rate

    def set_rate(self, rate: float) -> None:
        self.local, self.real, self.rate = self.now(), time.monotonic(), rate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="swarm agent")
    parser.add_argument("--id", required=True)
    parser.add_argument("--run", required=True, type=Path)
    args = parser.parse_args(argv)
    follow_launcher()  # from the start: building the agent waits for the floor's endpoints
    agent = Agent(args.id, args.run)

    def body() -> None:
        agent.connect()
        agent.loop()

    profile_dir = os.environ.get("SWARM_PROFILE")
    if not profile_dir:
        return run_until_stopped(agent, body)
    # The main thread's CPU seconds: fair under contention, and zmq's I/O threads'
    # CPU is not charged to whatever Python function happened to be running.
    profiler = cProfile.Profile(time.thread_time)
    try:
        return run_until_stopped(agent, lambda: profiler.runcall(body))
    finally:
        profiler.dump_stats(Path(profile_dir) / f"{args.id}.prof")


if __name__ == "__main__":
    sys.exit(main())
