"""Tasks submitted to a running swarm, and batteries that run low (live issue, req. 3-4).

The cores' side: ``Fleet.install`` fills reserved slots, ``RobotNode.submit``
commits a task through the log and every replica installs it in the same slot,
and ``RobotNode.battery`` takes a robot out of the auction below the floor.
The robots here are ``RobotNode``s joined by a lossless in-test network that
delivers every message at once, so what is asserted is the protocol, not luck.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from consensus.async_cbba import Output
from consensus.errors import UsageError
from consensus.fleet import BATTERY_FLOOR, SLOT_PREFIX, Fleet, Robot, Task, with_slots
from consensus.ledger_commands import AddTask, Claim, Expire, Renew, Renewals, TaskSpec
from consensus.raft_messages import AppendEntries
from consensus.robot import RESUME_PERCENT, Forward, NodeConfig, RobotNode
from swarm import wire

TICK = 0.1


def robot(rid: str, x: float, skills: tuple[str, ...] = ("pick",), battery: float = 100.0):
    return Robot(id=rid, position=(x, 0.0), speed=1.0, skills=frozenset(skills), battery=battery)


def task(tid: str, x: float, skill: str = "pick") -> Task:
    return Task(
        id=tid,
        position=(x, 0.0),
        skill=skill,
        value=50.0,
        discount=0.01,
        earliest=0.0,
        latest=math.inf,
        duration=1.0,
    )


def test_reserved_slots_are_unbiddable_and_filled_in_order():
    fleet = with_slots(Fleet((robot("r0", 0.0), robot("r1", 5.0)), (task("t0", 1.0),)), 2)
    assert fleet.n_tasks == 3 and not fleet.capability[:, 1:].any()
    assert [t.id for t in fleet.tasks[1:]] == [f"{SLOT_PREFIX}0", f"{SLOT_PREFIX}1"]
    j = fleet.install(task("new", 4.0))
    assert j == 1 and fleet.task_index["new"] == 1 and f"{SLOT_PREFIX}0" not in fleet.task_index
    assert fleet.capability[:, 1].all()
    assert fleet.robot_task_distance[:, 1].tolist() == [4.0, 1.0]
    assert fleet.task_task_distance[0, 1] == fleet.task_task_distance[1, 0] == 3.0
    assert fleet.task_task_distance[1, 1] == 0.0
    assert fleet.value[1] == 50.0 and fleet.duration[1] == 1.0
    with pytest.raises(UsageError, match="already has this id"):
        fleet.install(task("new", 2.0))
    assert fleet.install(task("other", 2.0), np.array([7.0, 8.0]), np.array([1.0, 2.0, 9.0])) == 2
    assert fleet.robot_task_distance[:, 2].tolist() == [7.0, 8.0]
    assert fleet.task_task_distance[1, 2] == 2.0 and fleet.task_task_distance[2, 2] == 0.0
    with pytest.raises(UsageError, match="no free slot"):
        fleet.install(task("third", 2.0))


def test_a_low_battery_clears_the_capability_row_until_charged():
    fleet = Fleet((robot("r0", 0.0),), (task("t0", 1.0), task("t1", 2.0)))
    assert not fleet.set_battery(0, BATTERY_FLOOR + 1)
    assert fleet.set_battery(0, BATTERY_FLOOR - 1) and not fleet.capability[0].any()
    assert fleet.set_battery(0, 60.0) and fleet.capability[0].all()
    assert fleet.set_battery(0, 60.0, charging=True) and not fleet.capability[0].any()


class Swarm:
    """RobotNodes over a lossless network: every send is delivered at once."""

    def __init__(self, fleet_of, n: int, learners: int = 0, config: NodeConfig | None = None):
        self.fleets = [fleet_of() for _ in range(n)]
        ids = tuple(r.id for r in self.fleets[0].robots)
        voters, followers = ids[: len(ids) - learners], ids[len(ids) - learners :]
        self.nodes = [
            RobotNode(
                self.fleets[i],
                i,
                2,
                0.0,
                voters=voters,
                learners=followers,
                rng=np.random.default_rng(i),
                encode=wire.encode,
                decode=wire.decode,
                config=config or NodeConfig(),
            )
            for i in range(n)
        ]
        self.now, self.events = 0.0, []
        self.unreachable: set[str] = set()
        """Robots whose incoming messages are dropped (a cut network)."""
        self.asleep: set[str] = set()
        """Robots that are not ticked (silent, yet not known to be dead)."""
        for node in self.nodes:
            self.perform(node, node.on_start(0.0))

    def perform(self, node: RobotNode, out) -> None:
        queue = [(node, out)]
        while queue:
            sender, out = queue.pop()
            self.events.extend({**e, "robot": sender.id, "t": self.now} for e in out.events)
            for to, msg in out.sends:
                if to in self.unreachable:
                    continue
                target = self.nodes[sender.fleet.robot_index[to]]
                queue.append(
                    (target, target.on_message(wire.decode(wire.encode(msg)), self.now, sender.id))
                )
            if out.broadcast is not None:
                data = wire.encode(out.broadcast)
                for other in self.nodes:
                    if other is not sender and other.id not in self.unreachable:
                        queue.append((other, other.on_message(wire.decode(data), self.now)))

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / TICK)):
            self.now += TICK
            for node in self.nodes:
                if node.id not in self.asleep:
                    self.perform(node, node.on_tick(self.now))

    def named(self, event: str) -> list[dict]:
        return [e for e in self.events if e["event"] == event]


def spec(tid: str, x: float) -> TaskSpec:
    return TaskSpec.from_task(task(tid, x))


def three_robots() -> Fleet:
    robots = (robot("r0", 0.0), robot("r1", 10.0), robot("r2", 20.0))
    return with_slots(Fleet(robots, ()), 3)


def test_submitted_tasks_fill_the_same_slots_everywhere_and_get_done():
    swarm = Swarm(three_robots, 3)
    swarm.run(3.0)
    # Two submissions reach different robots at once; one is also sent twice.
    for node, s in ((swarm.nodes[0], spec("a", 19.0)), (swarm.nodes[2], spec("b", 1.0))):
        swarm.perform(node, node.submit(s, swarm.now))
    swarm.perform(swarm.nodes[1], swarm.nodes[1].submit(spec("a", 19.0), swarm.now))
    swarm.run(15.0)
    slots = [(f.task_index["a"], f.task_index["b"]) for f in swarm.fleets]
    assert len(set(slots)) == 1 and set(slots[0]) == {0, 1}
    added = swarm.named("task_added")
    assert sorted((e["robot"], e["task"]) for e in added) == sorted(
        (r, t) for r in ("r0", "r1", "r2") for t in ("a", "b")
    )
    done = {e["task"]: e for e in swarm.named("completion_committed")}
    assert set(done) == {"a", "b"}
    claims = {e["task"]: e["robot"] for e in swarm.named("claim_committed")}
    assert claims == {"a": "r2", "b": "r0"}, "the nearest robot wins each task"
    assert all(f.free_slot() == 2 for f in swarm.fleets)
    # A task the swarm already has is not submitted again.
    again = swarm.nodes[0].submit(spec("a", 19.0), swarm.now)
    assert not again.sends and "add:a" not in swarm.nodes[0].pending


def test_a_robot_below_the_battery_floor_drops_its_bundle_and_bids_again_when_charged():
    def fleet() -> Fleet:
        robots = (robot("r0", 0.0), robot("r1", 30.0))
        return with_slots(Fleet(robots, ()), 2)

    swarm = Swarm(fleet, 2)
    swarm.run(3.0)
    r0 = swarm.nodes[0]
    swarm.perform(r0, r0.battery(BATTERY_FLOOR - 5, swarm.now))
    assert r0.charging and not r0.cbba.bidder.bundle
    swarm.perform(r0, r0.submit(spec("near-r0", 1.0), swarm.now))
    swarm.run(8.0)
    claims = {e["task"]: e["robot"] for e in swarm.named("claim_committed")}
    assert claims == {"near-r0": "r1"}, "a charging robot does not bid, however near"
    swarm.perform(r0, r0.battery(RESUME_PERCENT - 1, swarm.now))
    assert r0.charging, "charging goes on until RESUME_PERCENT"
    swarm.perform(r0, r0.battery(RESUME_PERCENT, swarm.now))
    assert not r0.charging
    swarm.perform(r0, r0.submit(spec("second", 2.0), swarm.now))
    swarm.run(8.0)
    claims = {e["task"]: e["robot"] for e in swarm.named("claim_committed")}
    assert claims["second"] == "r0"
    assert [e["event"] for e in swarm.events if e["event"] in ("charging", "charged")] == [
        "charging",
        "charged",
    ]


def test_a_leader_appends_a_retried_command_once_per_term_committed_or_not():
    swarm = Swarm(three_robots, 3)
    swarm.run(3.0)
    leader = next(n for n in swarm.nodes if n.raft.role == "leader")
    swarm.unreachable = {n.id for n in swarm.nodes if n is not leader}  # no commit for now
    forward = Forward(command=wire.encode(AddTask(task=spec("late", 5.0))))
    before = leader.raft.last_index
    for _ in range(3):  # the robot that sent it retries while the commit is slow
        swarm.perform(leader, leader.on_message(forward, swarm.now, "r1"))
    assert leader.raft.last_index == before + 1
    assert leader.counts["retries_deduplicated"] == 2
    swarm.unreachable = set()
    swarm.run(3.0)
    assert [e["task"] for e in swarm.named("task_added") if e["robot"] == leader.id] == ["late"]
    swarm.perform(leader, leader.on_message(forward, swarm.now, "r1"))  # after the commit
    assert leader.counts["retries_deduplicated"] == 3, "a committed command is not re-proposed"
    swarm.run(3.0)
    assert leader.counts["add_task_accepted"] == 1 and leader.counts["add_task_rejected"] == 0


def test_the_catalogue_commits_before_its_tasks_arrive_and_a_batch_is_one_table():
    """The leader proposes every scenario task's AddTask once elected, as one batch in
    one append per peer, long before any arrives: a claim on an arrived task then
    waits for one commit, its own.  ``on_tasks`` is one CBBA rebuild and broadcast
    bidding on the whole batch, and proposes nothing."""

    def fleet() -> Fleet:
        robots = (robot("r0", 0.0), robot("r1", 10.0), robot("r2", 20.0))
        return Fleet(robots, tuple(task(f"t{k}", 1.0 + k, skill="pick") for k in range(3)))

    swarm = Swarm(fleet, 3)
    sent: list[tuple[str, object]] = []
    perform = swarm.perform

    def recording(node: RobotNode, out: Output) -> None:
        sent.extend((to, m) for to, m in out.sends if node.raft.role == "leader")
        perform(node, out)

    swarm.perform = recording  # type: ignore[method-assign]
    swarm.run(3.0)
    assert all(n.ledger.task_status(f"t{k}") == "open" for n in swarm.nodes for k in range(3))
    assert not any(n.cbba.bidder.known.any() for n in swarm.nodes), "none has arrived"
    leader = next(n for n in swarm.nodes if n.raft.role == "leader")
    carrying = [
        (to, [wire.decode(e.command).task.id for e in m.entries])
        for to, m in sent
        if type(m).__name__ == "AppendEntries"
        and any(type(wire.decode(e.command)).__name__ == "AddTask" for e in m.entries)
    ]
    first = {to: ids for to, ids in reversed(carrying)}  # each peer's first such append
    assert sorted(first) == sorted(n.id for n in swarm.nodes if n is not leader)
    assert all(ids == ["t0", "t1", "t2"] for ids in first.values()), first
    before = leader.raft.last_index
    out = leader.on_tasks([0, 1, 2], swarm.now)
    assert leader.raft.last_index == before, "arrival proposes nothing"
    assert out.broadcast is not None
    assert len(leader.cbba.bidder.bundle) == 2, "bids on the batch up to its bundle limit"
    swarm.perform(leader, out)
    for node in swarm.nodes:
        if node is not leader:
            follower_out = node.on_tasks([0, 1, 2], swarm.now)
            assert not any(isinstance(m, Forward) for _, m in follower_out.sends)
            swarm.perform(node, follower_out)
    swarm.run(1.0)
    assert all(n.ledger.task_status(f"t{k}") is not None for n in swarm.nodes for k in range(3))


def test_a_new_bid_of_its_own_goes_out_at_once_whatever_the_holdoff():
    def fleet() -> Fleet:
        return Fleet((robot("r0", 0.0), robot("r1", 10.0)), (task("t0", 1.0), task("t1", 2.0)))

    swarm = Swarm(fleet, 2)
    swarm.run(1.0)
    node = swarm.nodes[0]
    now = node.cbba.last_broadcast + 0.3
    assert node.on_tasks([0], now).broadcast is not None
    sent = node.on_tasks([1], now + 0.01).broadcast
    assert sent is not None, "t1 entered the bundle: not held off"
    assert {0, 1} <= {j for j, w in enumerate(sent.winners) if w == 0}
    assert node.poll_due() is None


def test_poll_sends_a_held_off_change_once_the_holdoff_has_passed_and_not_before():
    """The held-off change is relayed news (r1 outbids r0 on t1), not a new bid of
    r0's own, which would go out at once (``AsyncBidder._bids_anew``)."""

    def fleet() -> Fleet:
        return Fleet((robot("r0", 0.0), robot("r1", 10.0)), (task("t0", 1.0), task("t1", 9.0)))

    swarm = Swarm(fleet, 2)
    swarm.run(1.0)
    node, rival = swarm.nodes
    now = node.cbba.last_broadcast + 0.3  # past the holdoff, before the next repair
    assert node.on_tasks([0, 1], now).broadcast is not None
    assert set(node.cbba.bidder.bundle) == {0, 1}
    table = rival.on_tasks([0, 1], now).broadcast
    assert node.on_tables([table], now + 0.01).broadcast is None, "held off"
    due, holdoff = node.poll_due(), node.cbba.config.holdoff_s
    assert due is not None and due - now >= holdoff > math.nextafter(due, -math.inf) - now, (
        "the first clock reading at which the holdoff has passed as the tick measures it"
    )
    assert node.poll(due - 0.01).broadcast is None and node.poll_due() == due
    sent = node.poll(due).broadcast  # exactly then: a driver that wakes at due finds it done
    assert sent is not None and sent.winners == (0, 1)
    assert node.poll_due() is None


def test_a_leader_refuses_junk_forwards_and_batches_renewals():
    """A forwarded command that is not a ledger command never reaches the log (every
    replica would apply it); Renews received within ``renewal_batch_s`` become one
    entry, proposed at the first tick that long after the last batch."""
    swarm = Swarm(three_robots, 3)
    swarm.run(3.0)
    leader = next(n for n in swarm.nodes if n.raft.role == "leader")
    before = leader.raft.last_index
    junk = [b"\x00junk", wire.encode(spec("not-a-command", 1.0))]
    for data in junk:
        swarm.perform(leader, leader.on_message(Forward(command=data), swarm.now, "r1"))
    assert leader.raft.last_index == before and leader.counts["forwards_refused"] == 2
    for sender in ("r1", "r2", "r1"):  # r1's retry replaces its first Renew
        renew = Renew(robot=sender, sent_at=swarm.now, lease_s=3.0)
        swarm.perform(leader, leader.on_message(Forward(command=wire.encode(renew)), 0, sender))
    assert leader.raft.last_index == before, "renewals wait for the tick"
    due = leader.renewals_flushed_at + leader.config.renewal_batch_s
    swarm.perform(leader, leader.on_tick(due - 0.01))
    assert leader.raft.last_index == before, "renewals wait for the batch period"
    swarm.perform(leader, leader.on_tick(due))
    new = [wire.decode(e.command) for e in leader.raft.log if e.index > before and e.command]
    batches = [c for c in new if isinstance(c, Renewals)]
    assert len(batches) == 1 and {"r1", "r2"} <= {r.robot for r in batches[0].renewals}
    assert not any(isinstance(c, Renew) for c in new)
    swarm.run(2.0)
    assert all(n.ledger.is_live(r) for n in swarm.nodes for r in ("r0", "r1", "r2"))


def test_a_first_lease_is_proposed_at_once_not_with_the_renewal_batch():
    """A robot without a lease may not start the work it claims, so the leader
    proposes its first Renew at once; later ones wait for the batch (above).  Batched,
    the first leases were applied three ticks after the Joins."""
    swarm = Swarm(three_robots, 3)
    ids = [n.id for n in swarm.nodes]
    for _ in range(100):
        swarm.run(TICK)
        leader = next((n for n in swarm.nodes if n.raft.role == "leader"), None)
        if leader is not None and all(leader.ledger.robot_spec(r) for r in ids):
            break
    assert leader is not None, "no leader with every robot joined in 10 s"
    assert all(leader.ledger.lease_deadline(r) is None for r in ids)
    swarm.run(TICK)  # each robot sees its Join applied and asks for a lease
    assert all(n.ledger.lease_deadline(r) is not None for n in swarm.nodes for r in ids)
    before = leader.raft.last_index
    ghost = Renew(robot="ghost", sent_at=swarm.now, lease_s=3.0)  # never joined
    swarm.perform(leader, leader.on_message(Forward(command=wire.encode(ghost)), 0, "r1"))
    assert leader.raft.last_index == before, "an unknown id waits for the batch"


def test_a_leader_refuses_a_forwarded_expire_its_own_view_does_not_support():
    """An Expire is its leader's decision on its own clock and renewals seen.  Forwarded
    -- a deposed leader's retry, or a lying robot -- for a robot this leader has seen
    renew, it would reopen claims the robot still executes: refused and counted.  A
    robot that stops renewing is still expired, by the leader's own decision."""
    swarm = Swarm(three_robots, 3)
    swarm.run(3.0)
    leader = next(n for n in swarm.nodes if n.raft.role == "leader")
    victim = next(n.id for n in swarm.nodes if n is not leader)
    before = leader.raft.last_index
    forged = Forward(command=wire.encode(Expire(robot=victim, at=swarm.now)))
    swarm.perform(leader, leader.on_message(forged, swarm.now, victim))
    assert leader.counts["expires_refused"] == 1
    assert leader.raft.last_index == before
    swarm.run(2.0)
    assert all(n.ledger.is_live(victim) for n in swarm.nodes)
    swarm.asleep = swarm.unreachable = {victim}  # it stops renewing: the lease runs out
    swarm.run(6.0)
    assert not leader.ledger.is_live(victim) and leader.counts["expires_refused"] == 1


@pytest.mark.parametrize(
    ("rival_skill", "rival_x", "expected"),
    [("weld", 1.5, "uncontested"), ("pick", 60.0, "uncontested"), ("pick", 1.5, "held")],
)
def test_a_claim_waits_for_news_of_every_rival_that_could_outbid_it(
    rival_skill: str, rival_x: float, expected: str
) -> None:
    """r0 wins a task 1 m away at once, while r2 is silent but not yet suspected.  It
    claims at once if r2 cannot do the task, or could but never outbid r0 (from 60 m
    its best bid is lower; r1, 29 m away, never could either); a capable r2 half a
    metre from the task could be outbidding it, and r0 has no news of it since the
    win, so r0 claims only after holding the task ``claim_stable_s``."""

    def fleet() -> Fleet:
        robots = (robot("r0", 0.0), robot("r1", 30.0), robot("r2", rival_x, (rival_skill,)))
        return with_slots(Fleet(robots, ()), 2)

    swarm = Swarm(fleet, 3)
    swarm.run(3.0)
    swarm.asleep, swarm.unreachable = {"r2"}, {"r2"}
    r0 = swarm.nodes[0]
    swarm.perform(r0, r0.submit(spec("near-r0", 1.0), swarm.now))
    swarm.run(3.0)
    [proposed] = [e for e in swarm.named("claim_proposed") if e["task"] == "near-r0"]
    assert proposed["robot"] == "r0"
    assert proposed["why"] == expected
    if expected == "held":
        assert proposed["won_for"] >= r0.config.claim_stable_s


def test_remembered_rivals_follow_the_bid_the_suspects_and_the_fleet():
    """``RobotNode._rivals`` is remembered per task; each of its inputs moving gives the
    answer a fresh computation would.  r1 sits on the task (its best bid is about the
    task's value, 50); r0's own bid decides whether r1 could outbid it."""
    fleet = Fleet((robot("r0", 0.0), robot("r1", 10.0)), (task("t0", 10.0),))
    node = RobotNode(
        fleet,
        0,
        2,
        0.0,
        voters=("r0", "r1"),
        learners=(),
        rng=np.random.default_rng(0),
        encode=wire.encode,
        decode=wire.decode,
    )
    bids, suspected = node.cbba.state.winning_bids, node.cbba.suspected

    def rivals() -> list[bool]:
        found = node._rivals(0)
        assert found.members == set(found.mask.nonzero()[0].tolist())
        return found.mask.tolist()

    bids[0] = 1000.0
    assert rivals() == [False, False]
    bids[0] = 1.0
    assert rivals() == [False, True]
    assert not node._rivals(0).mask.flags.writeable  # handed out, so nobody may edit it
    suspected[1] = True
    assert rivals() == [False, False]
    suspected[1] = False
    assert rivals() == [False, True]
    fleet.set_battery(1, BATTERY_FLOOR - 1)  # r1 can no longer do the task
    assert rivals() == [False, False]
    fleet.set_battery(1, 90.0)
    assert rivals() == [False, True]


def test_a_fleet_version_changes_exactly_when_an_array_may_have():
    """``Fleet.version``, which every memo of the fleet's arrays is keyed by, stays
    equal between reads and moves with each write (``set_battery``, ``install``)."""
    fleet = with_slots(Fleet((robot("r0", 0.0),), (task("t0", 1.0),)), 1)
    first = fleet.version
    assert fleet.version == first and hash(fleet.version) == hash(first)
    fleet.set_battery(0, 90.0)
    after_battery = fleet.version
    assert after_battery != first
    fleet.install(task("t1", 2.0))
    assert fleet.version != after_battery and fleet.version == fleet.version


def test_the_leader_tells_a_claimer_its_claim_committed_at_once():
    """A learner's claim commits while the learner still has an append in flight (here:
    one it never got): the leader tells it the commit at once, in an empty append from
    the append in flight (``RaftNode.notify_commit``), rather than with the answer to
    that append -- a hop or more later in a busy burst."""

    def fleet() -> Fleet:
        robots = tuple(robot(f"r{k}", 10.0 * k) for k in range(4))
        return Fleet(robots, (task("t0", 30.0),))  # in the catalogue, not yet arrived

    swarm = Swarm(fleet, 4, learners=1)
    swarm.run(3.0)
    leader = next(n for n in swarm.nodes if n.raft.role == "leader")
    assert leader.ledger.task_status("t0") == "open" and swarm.nodes[3].raft.role != "leader"
    swarm.unreachable = {"r3"}  # r3's appends stay in flight from now on
    told: list[AppendEntries] = []
    step = leader.on_message

    def recording(msg: object, now: float, sender: str = "") -> Output:
        out = step(msg, now, sender)
        told.extend(m for to, m in out.sends if to == "r3" and isinstance(m, AppendEntries))
        return out

    leader.on_message = recording  # type: ignore[method-assign]
    claim = Claim(task="t0", robot="r3", bid=1.0, at=swarm.now)
    swarm.perform(leader, leader.on_message(Forward(command=wire.encode(claim)), swarm.now, "r3"))
    assert leader.ledger.claims_of("r3") and leader.raft.commit_index > 0
    notices = [m for m in told if not m.entries]
    assert [m.leader_commit for m in notices] == [leader.raft.commit_index]
    assert notices[0].prev_log_index == max(e.index for m in told for e in m.entries)
