"""Deterministic discrete-event simulator: the whole swarm in one process.

Theory of operation
-------------------
A virtual clock and one event heap ordered by ``(time, sequence)``, so ties
resolve in the order events were scheduled and a run is a pure function of
its inputs and seed.  Randomness comes from ``numpy.random.SeedSequence(seed)``
spawned once per concern: link behaviour (``netsim.links.Network``), tick
phases, Raft's election timeouts, and the neighbours a periodic rebroadcast
reaches when ``AsyncConfig.repair_fanout`` limits them.  Events:

* ``start``/``tasks``: a robot boots, or the tasks of one arrival instant
  arrive (every live robot is told them together, ``on_tasks``, as the live
  drivers do; a robot that restarts later is told every task that has arrived);
* ``tick``: a robot's periodic step (failure detector, rebroadcast), each robot
  on its own phase -- cores are stepped asynchronously, never in lock-step;
* ``receive``: a CBBA robot reads its socket buffer (see "Batched receive"):
  every copy that arrived since its last read is decoded by the real wire codec
  the caller hands in (``decode`` must raise ``PeerError`` on junk);
* ``deliver``: a frame reaches a robot whose core reads one message at a time
  (the ledger's ``RobotNode``, a ``core_factory`` core without ``on_messages``,
  or any robot with ``receive_s=None``), and is decoded and handled at once;
* ``poll``: a ledger robot's held-off CBBA change falls due (``RobotNode.poll_due``).
  The live agent wakes for it rather than for its next tick, and so does the
  simulated robot: its table leaves when the holdoff has passed, up to a tick
  (``tick_s``) sooner than at the tick -- and every claim waiting for it as an
  acknowledgement with it.  Scheduled after each step of the robot from its
  ``poll_due`` on its own clock; a poll that finds nothing due (the clock's rate
  changed, the change went out at a tick) does nothing and is rescheduled.
* ``fault``: the schedule's next fault is applied (``netsim.faults``); while a
  ``lie`` is in force, the lying robot's every CBBA table is rewritten
  (``netsim.lies.tell``) just before it is encoded -- its core stays honest.

Robots see only their local clock: virtual time scaled by their clock rate
(``clock_skew``).  A crashed robot loses all its state and receives nothing; a
restarted one starts empty.  A paused robot neither ticks nor processes; what
reaches it waits and is processed when it resumes, as a stopped process's
socket buffer would be.

Batched receive
---------------
A robot process does not wake for each frame: the live agent
(``swarm.agent``) polls its socket, takes every frame waiting, steps its core
with each, and broadcasts once.  The simulator models that for cores with
``on_messages`` (``AsyncBidder``): robot r reads its buffer at its receive
instants ``phase_r + n * receive_s`` (``SimConfig.receive_s``, default 20 ms
of virtual time; ``phase_r`` is its tick phase).  A copy that arrives at t is
put in the buffer read at the first instant not before t -- one heap event per
(robot, instant), not per copy -- and at that instant the copies are read in
arrival order, decoded, counted ``delivered`` and handed over as one batch:
Table 1 and release per table, as ``Bidder.receive`` does, then one rebuild
and at most one broadcast (``AsyncBidder.on_messages``).  So a message waits
up to ``receive_s`` after its link delivered it, as in a process that is busy
or polling; the link's own delay is what ``measure_latency`` records.  A copy
that arrived before the robot's current incarnation started (it was down, or
the buffer died with it in a crash) is dropped "down" when the buffer is read;
a paused robot's buffer keeps filling and is read as one batch on resume.
Timing changes traces against per-frame delivery (``receive_s=None`` restores
it); a run is still a pure function of its inputs and seed.

Accounting: every frame offered to a link is ``sent``; it is then dropped (by
reason: partition, loss, burst, loss_burst, down, malformed) or ``delivered``
(when its robot reads it; copies on the wire, in a buffer not yet read, or at
a paused robot when the run ends are ``in_flight``);
a copy whose arrival lies beyond the horizon ``until`` -- or is not finite, as a
heavy-tailed delay's may be -- can never be delivered within the run: it is
counted in flight when it is sent and never scheduled, so no event or buffer
waits on a time the run never reaches (skipping it changes no event's order);
``duplicated`` counts extra copies, ``corrupted`` damaged copies (rejected by
the codec's checksum and counted as dropped "malformed").  The trace is a
list of JSON-able events (DESIGN §5) and ``trace_digest`` a SHA-256 over their
canonical JSON lines: same inputs and seed, same digest.  The run's trace ends
with each running ledger replica's ``applied_log`` (``applied_logs``: what
``swarm check`` compares, as for a live run) and one ``sim_ended`` event holding
the outcome -- ``converged``, ``converged_at_s``, ``assignment``, ``messages``,
``bytes`` -- so a run whose other events are few (CBBA alone on a lossless
network records little more than its tasks) still has a trace, and a digest,
that tells it from a run that went otherwise.

Cost: the loop dispatches through a dict of bound handlers; every frame is
encoded once per send and decoded once per distinct byte string (a broadcast
reaches all neighbours as one frame; a corrupted copy is decoded afresh, and
rejected); each sender keeps its ``Link`` objects (the network's own, so
model swaps reach them) and offers a broadcast to all its links in one loop
(``_transmit``); the partition/loss-burst checks are skipped while the fault
state has no partition, flap or loss burst at all (``_links_quiet``,
recomputed after every fault), since then no link can be cut or lossier; and
the cyclic garbage collector runs at a higher threshold for the run
(``fewer_collections``).  None of this changes an event, a draw or its order.
"""

from __future__ import annotations

import gc
import hashlib
import heapq
import json
import math
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

from consensus.allocation import Allocation
from consensus.async_cbba import AsyncBidder, AsyncConfig, Output
from consensus.errors import PeerError, UsageError
from consensus.fleet import Fleet
from consensus.messages import BidTable
from consensus.robot import NodeConfig, RobotNode
from netsim.faults import Fault, FaultSchedule, FaultState
from netsim.invariants import ExecutionChecker, RaftChecker
from netsim.lies import tell
from netsim.links import LinkModel, Network
from netsim.storage import MemoryStorage
from netsim.topology import RepairRotation

YOUNG_THRESHOLD = 20_000
"""The collector's first threshold while a simulator runs (``fewer_collections``)."""

Encode = Callable[[Any], bytes]
Decode = Callable[[bytes], Any]
Arrival = tuple[float, int, int, bytes, float]
"""A copy waiting in a robot's socket buffer: (arrival, order, sender, frame, sent at)."""


@dataclass(frozen=True)
class SimConfig:
    until: float = 60.0
    tick_s: float = 0.1
    cbba: AsyncConfig = AsyncConfig()
    gain: str = "standard"
    measure_latency: bool = False
    """Record every delivered copy's one-way delay (for fidelity tests)."""
    ledger: NodeConfig | None = None
    """Run the quorum ledger too (Raft + claims + leases), with this configuration."""
    check: bool = False
    """Check Raft's safety and the no-double-execution rule after every event."""
    receive_s: float | None = 0.02
    """Batched receive: a CBBA robot reads its socket buffer every ``receive_s`` virtual
    seconds (on its own phase) and handles all it holds as one batch; None: each frame
    is handled alone, the moment it arrives (see "Batched receive")."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.until) and self.until >= 0):
            raise UsageError(f"until: expected a finite number of seconds >= 0, got {self.until}")
        if self.receive_s is not None and not (
            math.isfinite(self.receive_s) and self.receive_s > 0
        ):
            raise UsageError(f"receive_s: expected a positive number or None, got {self.receive_s}")


@dataclass
class Traffic:
    sent: int = 0
    delivered: int = 0
    duplicated: int = 0
    corrupted: int = 0
    bytes: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    in_flight: int = 0
    """Copies still on the wire, or waiting at a paused robot, when the run ended."""
    latencies: list[float] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped": dict(sorted(self.dropped.items())),
            "duplicated": self.duplicated,
            "corrupted": self.corrupted,
            "in_flight": self.in_flight,
        }


@dataclass(frozen=True)
class SimResult:
    allocation: Allocation
    converged: bool
    converged_at_s: float | None
    live: tuple[str, ...]
    traffic: Traffic
    trace: tuple[dict[str, Any], ...]
    trace_digest: str
    events: int


class Simulator:
    """Runs asynchronous CBBA over emulated links under a fault schedule."""

    def __init__(
        self,
        fleet: Fleet,
        graph: nx.Graph,
        bundle_limit: int,
        encode: Encode,
        decode: Decode,
        *,
        seed: int,
        link: LinkModel | None = None,
        overrides: dict[tuple[str, str], LinkModel] | None = None,
        faults: FaultSchedule | None = None,
        config: SimConfig = SimConfig(),
        observer: Callable[[Simulator], None] | None = None,
        core_factory: Callable[[Simulator, int], Any] | None = None,
    ) -> None:
        self.core_factory = core_factory
        """Builds robot ``i``'s core instead of CBBA/RobotNode (e.g. a central allocator's
        client); it must answer on_start/on_tasks/on_tick/on_message with an Output."""
        self.fleet, self.graph, self.limit = fleet, graph, bundle_limit
        self.encode, self.decode, self.config, self.observer = encode, decode, config, observer
        ids = self.ids = [r.id for r in fleet.robots]
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise UsageError(f"seed: expected a whole number >= 0, got {seed!r}")
        net_seed, phase_seed, raft_seed, gossip_seed = np.random.SeedSequence(seed).spawn(4)
        fanout = config.cbba.repair_fanout
        self.rotations = [
            RepairRotation(fanout, np.random.default_rng(s))
            for s in gossip_seed.spawn(fleet.n_robots)
        ]
        """Which neighbours each robot's periodic rebroadcast reaches (``repair_fanout``)."""
        self.raft_rngs = [np.random.default_rng(s) for s in raft_seed.spawn(fleet.n_robots)]
        self.voters = default_voters(ids)
        self.storage = [MemoryStorage() for _ in ids]
        self.raft_checker, self.execution = RaftChecker(), ExecutionChecker()
        self.network = Network(
            ids, link or LinkModel(), overrides or {}, np.random.default_rng(net_seed)
        )
        self.phases = np.random.default_rng(phase_seed).uniform(0, config.tick_s, len(ids))
        self.faults, self.schedule = FaultState(), faults or FaultSchedule()
        self.robots: list[Any] = [None] * fleet.n_robots  # AsyncBidder or RobotNode
        self.paused: list[list[tuple[int, bytes]] | None] = [None] * fleet.n_robots
        self.clocks = [(0.0, 0.0, 1.0)] * fleet.n_robots  # (true base, local base, rate)
        self.arrived = np.zeros(fleet.n_tasks, dtype=bool)
        self.neighbours = [sorted(graph[r]) for r in range(fleet.n_robots)]
        self.traffic, self.trace = Traffic(), list[dict[str, Any]]()
        self.heap: list[tuple[float, int, str, Any]] = []
        self.seq, self.now, self.last_change = 0, 0.0, 0.0
        self.handled = 0
        self._decode_cache: dict[bytes, Any] = {}
        self._links: list[dict[int, Any]] = [{} for _ in ids]
        """Per sender: receiver -> its ``netsim.links.Link`` (the network's own object)."""
        self._links_quiet = True
        """No partition, flap or loss burst in the fault state: no link is cut or lossier."""
        self._lies = False
        """A ``lie`` fault is (or was, until its ``until``) in the fault state."""
        self._every_message = config.ledger is not None or core_factory is not None
        self.started_at = [0.0] * fleet.n_robots
        """Virtual time each robot's current incarnation started."""
        self.batching = [False] * fleet.n_robots
        """Is each robot's core read in batches (``SimConfig.receive_s``, ``on_messages``)?"""
        self.inbox: dict[tuple[int, int], list[Arrival]] = {}
        """(robot, receive instant number) -> the copies that robot reads then."""
        self._receive_phases: list[float] = self.phases.tolist()
        self.poll_at: list[float | None] = [None] * fleet.n_robots
        """Virtual time of each robot's scheduled ``poll`` event (None: none scheduled)."""
        self.past_horizon = 0
        """Copies sent that arrive, or are read, only after ``until`` (in flight at the end)."""

    # -- the event loop ---------------------------------------------------------
    def run(self) -> SimResult:
        """Run to the horizon (see the module doc), collecting cyclic garbage less often
        meanwhile (``fewer_collections``)."""
        with fewer_collections():
            return self._run()

    def _run(self) -> SimResult:
        instants: dict[float, list[int]] = {}
        for j, task in enumerate(self.fleet.tasks):
            instants.setdefault(task.arrival, []).append(j)
        for at, tasks in sorted(instants.items()):  # before the starts: tasks of t=0 are
            self._push(at, "tasks", tasks)  # known to every robot when it boots
        for r in range(self.fleet.n_robots):
            self._push(0.0, "start", r)
        for fault in self.schedule.faults:
            self._push(fault.at, "fault", fault)
        handlers: dict[str, Callable[[Any], None]] = {
            "deliver": self._on_deliver,
            "receive": self._on_receive,
            "tick": self._on_tick,
            "tasks": self._on_tasks,
            "start": self._on_start,
            "fault": self._on_fault,
            "poll": self._on_poll,
        }
        heap, pop, until, trace = self.heap, heapq.heappop, self.config.until, self.trace
        check, observer = self.config.check, self.observer
        while heap and heap[0][0] <= until:
            self.now, _, kind, data = pop(heap)
            traced = len(trace)
            handlers[kind](data)
            self.handled += 1
            if check:
                self._check(traced, _robot_of(kind, data))
            if observer is not None:
                observer(self)
        self.now = self.config.until
        self.traffic.in_flight = (
            sum(1 for e in self.heap if e[2] == "deliver")
            + sum(len(waiting) for waiting in self.paused if waiting)
            + sum(len(waiting) for waiting in self.inbox.values())
            + self.past_horizon
        )
        return self._result()

    def _push(self, at: float, kind: str, data: Any) -> None:
        heapq.heappush(self.heap, (float(at), self.seq, kind, data))
        self.seq += 1

    def local(self, robot: int) -> float:
        base_true, base_local, rate = self.clocks[robot]
        return base_local + (self.now - base_true) * rate

    # -- handlers ---------------------------------------------------------------
    def _make_core(self, robot: int) -> Any:
        if self.core_factory is not None:
            return self.core_factory(self, robot)
        now, cfg = self.local(robot), self.config
        if cfg.ledger is None:
            return AsyncBidder(
                self.fleet,
                robot,
                self.limit,
                now,
                gain=cfg.gain,
                config=cfg.cbba,
                known=self.arrived,
                sole_writer=True,
            )
        voters = self.voters
        learners = tuple(r.id for r in self.fleet.robots if r.id not in voters)
        return RobotNode(
            self.fleet,
            robot,
            self.limit,
            now,
            voters=voters,
            learners=learners,
            rng=self.raft_rngs[robot],
            encode=self.encode,
            decode=self.decode,
            config=cfg.ledger,
            cbba=cfg.cbba,
            known=self.arrived,
            restore=self.storage[robot].load(),
        )

    def _on_start(self, robot: int) -> None:
        core = self._make_core(robot)
        self.robots[robot], self.started_at[robot] = core, self.now
        self.batching[robot] = self.config.receive_s is not None and hasattr(core, "on_messages")
        self._perform(robot, core.on_start(self.local(robot)), changed=True)
        self._push(self.now + self.phases[robot], "tick", robot)

    def _on_tick(self, robot: int) -> None:
        core = self.robots[robot]
        if core is None:
            return  # crashed: its tick chain ends; a restart starts a new one
        if self.paused[robot] is None:
            self._perform(robot, core.on_tick(self.local(robot)))
        self._push(self.now + self.config.tick_s, "tick", robot)

    def _on_poll(self, robot: int) -> None:
        if self.poll_at[robot] != self.now:
            return  # superseded by an earlier poll, or the robot crashed since
        self.poll_at[robot] = None
        core = self.robots[robot]
        if core is not None and self.paused[robot] is None:
            self._perform(robot, core.poll(self.local(robot)))
        if self.poll_at[robot] == self.now:  # it found nothing to do, and is due still:
            raise AssertionError(f"robot {robot}: poll at {self.now} does not clear its due")

    def _schedule_poll(self, robot: int, core: Any) -> None:
        """A ``poll`` event when ``core``'s held-off change falls due (see "Events")."""
        due = core.poll_due()
        if due is None:
            return
        base_true, base_local, rate = self.clocks[robot]
        at = max(self.now, base_true + (due - base_local) / rate)
        while base_local + (at - base_true) * rate < due:  # rounding: the local clock
            at = math.nextafter(at, math.inf)  # must read ``due`` then, or poll does nothing
        scheduled = self.poll_at[robot]
        if scheduled is None or at < scheduled:
            self.poll_at[robot] = at
            self._push(at, "poll", robot)

    def _on_tasks(self, tasks: list[int]) -> None:
        """The tasks of one arrival instant, announced together (``on_tasks``), as the
        live drivers do (``swarm.arrivals``)."""
        self.arrived[tasks] = True
        for j in tasks:
            self._record(None, "task_added", task=self.fleet.tasks[j].id)
        for robot, core in enumerate(self.robots):
            if core is not None and self.paused[robot] is None:
                self._perform(robot, core.on_tasks(tasks, self.local(robot)))
            elif isinstance(core, AsyncBidder):
                for j in tasks:
                    core.know(j)  # the task source's message waits in its buffer
            elif core is not None:
                core.bidder.known[tasks] = True

    def _on_deliver(self, data: tuple[int, int, bytes, float]) -> None:
        dst, src, frame, sent_at = data
        if self.config.measure_latency:
            self.traffic.latencies.append(self.now - sent_at)
        if self.robots[dst] is None:
            self._drop(src, dst, "down")
            return
        buffered = self.paused[dst]
        if buffered is not None:
            buffered.append((src, frame))
            return
        self._receive(dst, src, frame)

    def _read(self, dst: int, src: int, frame: bytes) -> Any:
        """One frame as the robot reads it: its message (counted delivered), or None
        when the codec rejects it (dropped "malformed")."""
        msg = self._decode_cache.get(frame)
        if msg is None:
            try:
                msg = self._decoded(frame)
            except PeerError:
                self._drop(src, dst, "malformed")
                return None
        self.traffic.delivered += 1
        return msg

    def _receive(self, dst: int, src: int, frame: bytes) -> None:
        msg = self._read(dst, src, frame)
        if msg is None:
            return
        core = self.robots[dst]
        assert core is not None
        if self._every_message or isinstance(msg, BidTable):
            self._perform(dst, core.on_message(msg, self.local(dst), self.ids[src]))

    def _on_receive(self, key: tuple[int, int]) -> None:
        """A robot reads its socket buffer: the copies that arrived since its last read,
        in arrival order.  Copies that arrived before its current incarnation started
        died with the old process (or reached no process): dropped "down"."""
        dst, arrivals = key[0], self.inbox.pop(key)
        arrivals.sort()
        if self.config.measure_latency:
            self.traffic.latencies.extend(at - sent_at for at, _, _, _, sent_at in arrivals)
        core, born = self.robots[dst], self.started_at[dst]
        frames = []
        for at, _, src, frame, _ in arrivals:
            if core is None or at < born:
                self._drop(src, dst, "down")
            else:
                frames.append((src, frame))
        buffered = self.paused[dst]
        if buffered is not None:
            buffered.extend(frames)
        elif frames:
            self._receive_batch(dst, frames)

    def _receive_batch(self, dst: int, frames: Sequence[tuple[int, bytes]]) -> None:
        """Decode every frame, then step the core once with all the tables
        (``on_messages``), or once per message if it reads one at a time."""
        messages = self._read_all(dst, frames)
        core = self.robots[dst]
        if self.batching[dst]:
            tables = [msg for _, msg in messages if isinstance(msg, BidTable)]
            if tables:
                self._perform(dst, core.on_messages(tables, self.local(dst)))
            return
        for src, msg in messages:
            if self.robots[dst] is not None and (self._every_message or isinstance(msg, BidTable)):
                self._perform(dst, core.on_message(msg, self.local(dst), self.ids[src]))

    def _read_all(self, dst: int, frames: Sequence[tuple[int, bytes]]) -> list[tuple[int, Any]]:
        """``_read`` of every frame, in order: (sender, message) of those the codec took;
        a frame already decoded (a broadcast's copy) is looked up in place."""
        cache, traffic, read = self._decode_cache, self.traffic, self._read
        messages = []
        for src, frame in frames:
            msg = cache.get(frame)
            if msg is None:
                msg = read(dst, src, frame)
                if msg is None:
                    continue
            else:
                traffic.delivered += 1
            messages.append((src, msg))
        return messages

    def _decoded(self, frame: bytes) -> Any:
        """``decode(frame)``, once per distinct frame: a broadcast reaches every
        neighbour as the same bytes, and decoding equal bytes gives equal
        (immutable) messages; a corrupted copy differs and is decoded afresh."""
        msg = self._decode_cache.get(frame)
        if msg is None:
            if len(self._decode_cache) > 512:
                self._decode_cache.clear()
            msg = self._decode_cache[frame] = self.decode(frame)
        return msg

    def _on_fault(self, fault: Fault) -> None:
        self.faults.apply(fault)
        cuts = self.faults.at(self.now)
        self._links_quiet = not (cuts.partition_cuts or cuts.flaps or cuts.loss_bursts)
        self._lies = bool(cuts.lies)
        name = fault.kind
        ids = {"robot": self.fleet.robot_index.get(fault.robot or "", -1)}
        robot = ids["robot"]
        if name == "crash" and self.robots[robot] is not None:
            for src, _ in self.paused[robot] or []:
                self._drop(src, robot, "down")  # a stopped process's buffer dies with it
            self.robots[robot], self.paused[robot], self.poll_at[robot] = None, None, None
            self.batching[robot] = False
            self.storage[robot].crash()
            self.raft_checker.forget(self.fleet.robots[robot].id)
            self.last_change = self.now
            self._record(fault.robot, "robot_crashed")
        elif name == "restart" and self.robots[robot] is None:
            self._record(fault.robot, "robot_restarted")
            self._on_start(robot)
        elif name == "pause" and self.robots[robot] is not None:
            self.paused[robot] = self.paused[robot] or []
            self._record(fault.robot, "robot_paused")
        elif name == "resume" and self.paused[robot] is not None:
            self._resume(robot)
        elif name == "clock_skew":
            self.clocks[robot] = (self.now, self.local(robot), 1.0 + (fault.rate or 0.0))
        else:
            self._record(fault.robot, name, **_fault_fields(fault))

    def _resume(self, robot: int) -> None:
        waiting, self.paused[robot] = self.paused[robot] or [], None
        self._record(self.fleet.robots[robot].id, "robot_resumed")
        core = self.robots[robot]
        if core is not None and hasattr(core, "on_resume"):
            self._perform(robot, core.on_resume(self.local(robot)))
        if self.batching[robot]:
            self._receive_batch(robot, waiting)
            return
        for src, frame in waiting:
            if self.robots[robot] is not None:
                self._receive(robot, src, frame)

    # -- sending ----------------------------------------------------------------
    def _perform(self, robot: int, out: Output, changed: bool = False) -> None:
        core = self.robots[robot]
        if changed or (core is not None and core.changed):
            self.last_change = self.now
        if core is not None and hasattr(core, "poll_due"):
            self._schedule_poll(robot, core)
        src = self.ids[robot]
        storage = self.storage[robot]
        if storage.send_before_sync:
            storage.sync()  # planted bug: the last Ready's sends went out before this fsync
        if out.persist:
            for ready in out.persist:  # durable before anything is sent (Ready contract)
                storage.save(ready.hard_state, ready.entries, ready.snapshot)
            if not storage.send_before_sync:
                storage.sync()
        for event in out.events:
            self._record(src, event.pop("event"), **event)
        if not out.sends and out.broadcast is None:
            return
        cuts = None if self._links_quiet else self.faults.at(self.now)
        for to, msg in out.sends:
            self._transmit(robot, (self.fleet.robot_index[to],), self.encode(msg), cuts)
        if out.broadcast is None:
            return
        table = out.broadcast
        lie = self.faults.lie_of(src, self.now) if self._lies else None
        if lie is not None:  # the robot's core is honest; what it sends is not
            table = tell(lie, table, self.fleet.n_robots)
        frame = self.encode(table)
        targets = self.neighbours[robot]
        if out.repair:
            targets = self.rotations[robot].targets(targets)
        elif out.named is not None:  # relayed news alone: the rotation and those it names
            targets = self.rotations[robot].narrowed(targets, out.named)
        self._transmit(robot, targets, frame, cuts)

    def _transmit(self, robot: int, targets: Sequence[int], frame: bytes, cuts: Any) -> None:
        """Offer ``frame`` to the links ``robot -> dst`` for each of ``targets``, in order;
        ``cuts`` None: no fault touches any link now (no partition, flap or loss burst),
        so none is checked."""
        traffic, links, now, until = self.traffic, self._links[robot], self.now, self.config.until
        traffic.sent += len(targets)
        traffic.bytes += len(frame) * len(targets)
        for dst in targets:
            extra_loss = 0.0
            if cuts is not None:
                src, dst_id = self.ids[robot], self.ids[dst]
                if cuts.blocked(src, dst_id):
                    self._drop(robot, dst, "partition")
                    continue
                extra_loss = cuts.extra_loss(src, dst_id)
            link = links.get(dst)
            if link is None:
                link = links[dst] = self.network.link(self.ids[robot], self.ids[dst])
            copies, reason = link.send(frame, now, extra_loss)
            if reason is not None:
                self._drop(robot, dst, reason)
                continue
            for at, payload, duplicate, corrupted in copies:
                traffic.duplicated += duplicate
                traffic.corrupted += corrupted
                if not at <= until:  # beyond the horizon, or not finite: never delivered
                    self.past_horizon += 1
                elif self.batching[dst]:
                    self._buffer(dst, robot, at, payload)
                else:
                    heapq.heappush(self.heap, (at, self.seq, "deliver", (dst, robot, payload, now)))
                    self.seq += 1

    def _buffer(self, dst: int, src: int, at: float, frame: bytes) -> None:
        """Put a copy arriving at ``at`` in ``dst``'s socket buffer, to be read at the first
        of its receive instants ``phase + n * receive_s`` not before ``at``."""
        receive_s, phase = self.config.receive_s or 0.0, self._receive_phases[dst]
        n = first_instant(phase, receive_s, at)
        if n is None:
            self.past_horizon += 1
            return
        key = (dst, n)
        waiting = self.inbox.get(key)
        if waiting is None:
            waiting = self.inbox[key] = []
            self._push(phase + n * receive_s, "receive", key)
        waiting.append((at, len(waiting), src, frame, self.now))

    def _drop(self, src: int, dst: int, reason: str) -> None:
        self.traffic.dropped[reason] += 1
        self._record(
            self.fleet.robots[dst].id,
            "message_dropped",
            reason=reason,
            sender=self.fleet.robots[src].id,
        )

    def _record(self, robot: str | None, event: str, **fields: Any) -> None:
        self.trace.append({"t": round(self.now, 9), "robot": robot, "event": event, **fields})

    def _check(self, traced: int, robot: int | None) -> None:
        """Executions over the new trace events; Raft's Figure 3 over the node the
        event stepped (no other node changed), or over all after a fault."""
        self.execution.feed(self.trace[traced:])
        if self.config.ledger is None:
            return
        stepped = self.robots if robot is None else [self.robots[robot]]
        for core in stepped:
            if core is not None:
                self.raft_checker.check_node(core.raft, core.applied)

    # -- the end ----------------------------------------------------------------
    def live(self) -> list[int]:
        return [r for r, core in enumerate(self.robots) if core is not None]

    def _result(self) -> SimResult:
        live = self.live()
        paths: list[Sequence[int]] = [
            core.bidder.path if core is not None else [] for core in self.robots
        ]
        allocation = Allocation.from_paths(self.fleet, paths, strict=False)
        quiet_for = self.config.cbba.failure_timeout_s + 2 * self.config.cbba.rebroadcast_s
        settled = self.config.until - self.last_change >= quiet_for
        converged = settled and self._live_agree(live)
        self.trace.extend(self.applied_logs())
        self._record(
            None,
            "sim_ended",
            converged=converged,
            converged_at_s=self.last_change if converged else None,
            assignment=allocation.assignment,
            messages=self.traffic.as_dict(),
            bytes=self.traffic.bytes,
        )
        lines = [json.dumps(e, sort_keys=True) for e in self.trace]
        digest = hashlib.sha256("\n".join(lines).encode()).hexdigest()
        return SimResult(
            allocation,
            converged,
            self.last_change if converged else None,
            tuple(self.fleet.robots[r].id for r in live),
            self.traffic,
            tuple(self.trace),
            digest,
            self.handled,
        )

    def events(self) -> list[dict[str, Any]]:
        """The trace without the run's closing events (``CLOSING_EVENTS``): what happened
        up to the horizon, which a run to a later horizon extends."""
        return [e for e in self.trace if e["event"] not in CLOSING_EVENTS]

    def applied_logs(self) -> list[dict[str, Any]]:
        """Each running ledger replica's applied log, ``[[index, term], ...]``, as the
        ``applied_log`` event a live agent writes when it stops: what ``swarm check``
        compares for the applied-prefix rule.  A replica that crashed took its log
        with it (a killed agent writes none); a restarted one lists what it applied
        since."""
        return [
            {
                "t": round(self.now, 9),
                "robot": self.fleet.robots[r].id,
                "event": "applied_log",
                "entries": [[e.index, e.term] for e in core.applied],
            }
            for r, core in enumerate(self.robots)
            if isinstance(core, RobotNode)
        ]

    def _live_agree(self, live: Sequence[int]) -> bool:
        """Do live robots that can reach each other (now) hold one winners table?"""
        cuts = self.faults.at(self.now)
        ids = [r.id for r in self.fleet.robots]
        reach = nx.Graph()
        reach.add_nodes_from(live)
        reach.add_edges_from(
            (a, b)
            for a, b in self.graph.edges
            if a in live
            and b in live
            and not cuts.blocked(ids[a], ids[b])
            and not cuts.blocked(ids[b], ids[a])
        )
        for component in nx.connected_components(reach):
            rows = [core.state.winners for r in sorted(component) if (core := self.robots[r])]
            if any(not np.array_equal(rows[0], row) for row in rows[1:]):
                return False
        return True


@contextmanager
def fewer_collections(young: int = YOUNG_THRESHOLD) -> Iterator[None]:
    """Raise the cyclic collector's first threshold to at least ``young`` for the block,
    then restore it.  A run allocates millions of short-lived containers (tables,
    heap entries, trace events); at Python's default of 700 the collector ran ~430
    times in ``bench sim`` 200x400 and took 1.07 s of its ~9; at 20,000 it took 0.1-0.2 s.
    Nothing in a run depends on when garbage is collected, so no event changes."""
    thresholds = gc.get_threshold()
    gc.set_threshold(max(thresholds[0], young), *thresholds[1:])
    try:
        yield
    finally:
        gc.set_threshold(*thresholds)


def first_instant(phase: float, period: float, at: float) -> int | None:
    """The number ``n`` of the first instant ``phase + n * period`` not before ``at``, for
    any finite ``at``; None if a float cannot name one (the quotient overflows).

    Rounding in the quotient may leave that instant just short of ``at``, so it steps on.
    One instant at a time, unless ``period`` is below the float spacing at ``at``: then
    one more instant rounds back to the same time and the loop would never end, so each
    step is at least that spacing's worth of instants (a time that far out is past any
    horizon anyway; ordinary times step by one, exactly as before)."""
    quotient = (at - phase) / period
    if not math.isfinite(quotient):
        return None
    n = math.ceil(quotient)
    if phase + n * period >= at:
        return n  # the usual case, once per buffered copy: no step to work out
    step = max(1, math.ceil(math.ulp(at) / period))
    while phase + n * period < at:
        n += step
    return n


def _fault_fields(fault: Fault) -> dict[str, Any]:
    fields: dict[str, Any] = {}
    if fault.groups:
        fields["groups"] = [list(g) for g in fault.groups]
    if fault.one_way:
        fields["one_way"] = True
    if fault.lie is not None:
        fields.update(lie=fault.lie, until=fault.until)
    return fields


CLOSING_EVENTS = ("applied_log", "sim_ended")
"""Events a run's trace ends with (module doc): the replicas' logs and the outcome."""


def default_voters(robots: Sequence[str]) -> tuple[str, ...]:
    """DESIGN §3: all robots vote when fewer than 7; otherwise the first 5."""
    return tuple(robots) if len(robots) < 7 else tuple(robots[:5])


def _robot_of(kind: str, data: Any) -> int | None:
    """The robot an event steps (None: a fault or task arrival, which may step many)."""
    if kind in ("start", "tick", "poll"):
        return int(data)
    if kind in ("deliver", "receive"):
        return int(data[0])
    return None
