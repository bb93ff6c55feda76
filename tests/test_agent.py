"""One agent's batch of frames, without sockets or processes (``swarm.agent``)."""

from __future__ import annotations

import time
from collections import Counter
from types import SimpleNamespace
from typing import Any

import numpy as np

from consensus.async_cbba import Output
from consensus.fleet import Task
from consensus.ledger import Ledger
from consensus.ledger_commands import AddTask, TaskSpec
from consensus.messages import BidTable
from consensus.robot import EStop
from netsim.lies import HUGE_BID
from netsim.topology import RepairRotation
from swarm import wire
from swarm.agent import Agent, Clock


class Transport:
    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []
        self.counts: Counter[str] = Counter()

    def send_all(self, frames: Any) -> None:
        self.sent.extend(frames)

    def broadcast(self, targets: Any, frame: bytes) -> None:
        self.sent.extend((to, frame) for to in targets)


class Node:
    """Answers every control message with one unicast; notes what was sent by the
    time it is handed the tables."""

    def __init__(self, transport: Transport) -> None:
        self.transport, self.calls = transport, list[tuple[Any, ...]]()

    def on_message(self, msg: Any, now: float, sender: str) -> Output:
        self.calls.append(("message", sender, type(msg).__name__))
        return Output(sends=((sender, EStop(origin="r2")),))

    def on_tables(self, tables: Any, now: float) -> Output:
        sent = [wire.decode(frame) for _, frame in self.transport.sent]
        self.calls.append(("tables", [t.timestamps for t in tables], sent))
        return Output()


def table(sender: int, t: float) -> bytes:
    return wire.encode(
        BidTable(sender=sender, winning_bids=(1.0,), winners=(sender,), timestamps=(t, t, t))
    )


def test_raft_replies_leave_before_the_batchs_tables_are_read() -> None:
    """A claim's commit is four hops through busy processes (forward, append,
    acknowledgement, commit); at each, the reply must not wait for the merges of
    the tables that arrived in the same batch."""
    agent = object.__new__(Agent)  # the batch handling alone: no run directory, no socket
    agent.transport = transport = Transport()
    agent.node = node = Node(transport)
    agent.clock, agent.fleet = Clock(), SimpleNamespace(robot_index={"r0": 0, "r1": 1, "r2": 2})
    frames = [
        ("r1", table(1, 1.0)),
        ("r0", wire.encode(EStop(origin="r0"))),
        ("r1", table(1, 2.0)),
        ("r9", wire.encode(EStop(origin="r9"))),  # a stranger: counted, never handled
    ]
    agent.deliver_all(frames)
    assert node.calls == [
        ("message", "r0", "EStop"),
        ("tables", [(2.0, 2.0, 2.0)], [EStop(origin="r2")]),  # the reply was already out
    ]
    assert transport.counts == Counter({"coalesced": 1, "dropped:unknown_sender": 1})


def sending_agent(n_peers: int, fanout: int) -> tuple[Agent, Transport, list[str]]:
    """An agent reduced to what ``perform_all`` reads: r0 with ``n_peers`` neighbours."""
    ids = [f"r{k}" for k in range(n_peers + 1)]
    agent = object.__new__(Agent)
    agent.transport = transport = Transport()
    agent.neighbours = ids[1:]
    agent.repairs = RepairRotation(fanout, np.random.default_rng(0))
    agent.fleet = SimpleNamespace(robots=[SimpleNamespace(id=i) for i in ids], n_robots=len(ids))
    agent.lie = None
    return agent, transport, ids


def test_a_narrowed_change_goes_to_the_robots_it_names_and_the_rotation():
    """``AsyncConfig.narrow_relays`` in the driver: named robots plus the repair
    rotation's pick; any full change in the same batch goes to every neighbour."""
    table = BidTable(sender=0, winning_bids=(1.0,), winners=(0,), timestamps=(1.0,) * 8)
    agent, transport, ids = sending_agent(7, 2)
    agent.perform_all([Output(broadcast=table, named=(6,))])
    narrowed = {to for to, _ in transport.sent}
    assert "r6" in narrowed and len(narrowed) in (2, 3), "r6 and the rotation's two"
    transport.sent.clear()
    agent.perform_all([Output(broadcast=table, named=(6,)), Output(broadcast=table)])
    assert [to for to, _ in transport.sent] == ids[1:], "a full change: everyone"
    transport.sent.clear()
    agent.perform_all([Output(broadcast=table, repair=True)])
    assert len(transport.sent) == 2, "a repair: the rotation's two"


def job(tid: str, arrival: float) -> Task:
    return Task(
        id=tid, position=(0.0, 0.0), skill="pick", value=1.0, discount=0.0,
        earliest=0.0, latest=float("inf"), duration=1.0, arrival=arrival,
    )  # fmt: skip


def test_status_counts_an_open_task_only_once_it_has_arrived():
    """The leader commits the whole catalogue once elected, so the ledger holds tasks
    that have not arrived yet: the dashboard's open work is the arrived ones (and a
    submission the catalogue had no slot for, which arrived when it was submitted)."""
    ledger = Ledger()
    tasks = [job(t, a) for t, a in (("t0", 0.0), ("t1", 5.0), ("t2", 100.0))]
    for index, task in enumerate([*tasks, job("late", 0.0)], 1):
        ledger.apply(index, AddTask(task=TaskSpec.from_task(task)))
    agent = object.__new__(Agent)
    agent.node = SimpleNamespace(ledger=ledger)
    agent.fleet = SimpleNamespace(tasks=tasks, task_index={t.id: j for j, t in enumerate(tasks)})
    agent.epoch = time.time() - 10.0
    assert agent.task_counts() == {"open": 3}, "t0, t1 and the slotless submission"
    agent.epoch = time.time() - 200.0
    assert agent.task_counts() == {"open": 4}


def test_a_stop_ends_the_wait_for_a_far_start(monkeypatch):
    """SIGTERM (``lifecycle.run_until_stopped`` sets ``stop``) before the epoch: the
    loop returns at once instead of sleeping until the start, and nothing runs."""

    def sleep(seconds: float) -> None:
        raise AssertionError(f"slept {seconds} s with stop set")

    monkeypatch.setattr(time, "sleep", sleep)
    agent = object.__new__(Agent)
    agent.epoch, agent.stop = time.time() + 3600.0, True
    agent.node = SimpleNamespace()  # no on_start: calling it would fail the test
    agent.loop()


def test_a_copy_delayed_beyond_any_run_is_dropped_not_kept() -> None:
    """A heavy-tailed delay (lognormal, mu = 1000) draws an infinite arrival: the
    transport counts it ``dropped:never`` and keeps nothing, where its heap used to
    hold one frame per send until the robot stopped."""
    from netsim.links import LinkModel
    from swarm.transport import Transport as Real

    model = LinkModel.from_config({"latency_ms": {"dist": "lognormal", "mu": 1000.0, "sigma": 0.5}})
    transport = Real("r0", "tcp://127.0.0.1:0", {"r1": "tcp://127.0.0.1:1"}, model, seed=1)
    try:
        transport.send_all([("r1", b"frame")] * 3)
        assert transport.counts["dropped:never"] == 3
        assert transport.delayed == [] and transport.next_due() is None
    finally:
        transport.close()


def test_on_a_range_topology_the_neighbours_follow_the_poses():
    """r0 starts with r1 in range and r2 out of it; as the poses move, CBBA's
    neighbours are recomputed every tick, an ``in_range`` event marks each change,
    and a robot not yet seen stands where the scenario puts it.  Off a range
    topology (``range_m`` None) nothing moves."""
    agent = object.__new__(Agent)
    agent.id, agent.index, agent.range_m = "r0", 0, 5.0
    spots = {"r0": (0.0, 0.0), "r1": (3.0, 0.0), "r2": (20.0, 0.0)}
    robots = [SimpleNamespace(id=r, position=p) for r, p in spots.items()]
    agent.scenario = SimpleNamespace(robots=robots)
    agent.world = SimpleNamespace(positions={})
    agent.neighbours = ["r1"]
    events: list[tuple[str, dict[str, Any]]] = []
    agent.record = lambda event, **fields: events.append((event, fields))
    agent.follow_range()
    assert agent.neighbours == ["r1"] and events == [], "the scenario's graph, unchanged"
    agent.world.positions.update(r0=(10.0, 0.0), r2=(14.0, 0.0))  # r0 drove towards r2
    agent.follow_range()
    assert agent.neighbours == ["r2"] and events == [("in_range", {"robots": ["r2"]})]
    agent.world.positions["r1"] = (7.0, 0.0)
    agent.follow_range()
    assert agent.neighbours == ["r1", "r2"] and len(events) == 2
    agent.range_m = None
    agent.world.positions["r0"] = (100.0, 100.0)
    agent.follow_range()
    assert agent.neighbours == ["r1", "r2"] and len(events) == 2


def test_a_lying_agent_sends_its_table_rewritten_and_its_core_keeps_the_truth():
    """A scheduled ``lie`` (``net.json`` ``lies``) rewrites the one table a batch
    sends, as the simulator does (``netsim.lies.tell``); the core's table is not
    touched, and without the lie the truth goes out."""
    truth = BidTable(sender=0, winning_bids=(1.0,), winners=(0,), timestamps=(1.0,) * 3)
    agent, transport, ids = sending_agent(2, 4)
    agent.lie = "frame"
    agent.perform_all([Output(broadcast=truth)])
    sent = {to: wire.decode(frame) for to, frame in transport.sent}
    assert set(sent) == {"r1", "r2"}
    assert all(t.winners == (2,) and t.winning_bids == (HUGE_BID,) for t in sent.values())
    assert truth.winners == (0,)
    transport.sent.clear()
    agent.lie = None
    agent.perform_all([Output(broadcast=truth)])
    assert {wire.decode(frame) for _, frame in transport.sent} == {truth}
