"""One robot's whole protocol stack: CBBA decides who should, the ledger who may.

Theory of operation
-------------------
A ``RobotNode`` composes three pure cores and adds the rules that join them:

* ``AsyncBidder`` (asynchronous CBBA) keeps this robot's bundle and path;
* ``RaftNode`` replicates the ledger's log among the voters (learners follow);
* ``Ledger`` applies committed commands identically on every replica.

Commands reach the log through the leader: a robot that is not the leader
sends ``Forward(command)`` to the one it knows, and retries every
``retry_s`` until it sees the effect applied.  The joins (DESIGN §3):

1. Every robot ``Join``s with its capabilities, then ``Renew``s its lease every
   ``renew_s``, stamping ``sent_at`` with its own clock.
2. The robot claims the tasks of its path that the ledger shows open, in
   path order and up to its capacity (the bundle limit).  Its *rivals* for a
   task (``_rivals``) are the live robots able to do it whose highest possible
   bid (``scoring.ceiling_bids``: the bid with an empty path -- a bid only
   falls as a path grows) beats its own: nobody else can ever take the task
   from it in CBBA, whatever they learn or lose.  With no rival it claims at
   once (``uncontested``); else once it is *acknowledged* (``_acknowledged``):
   since it won the task, it has news of every rival, none of which beat it,
   and every rival it hears has sent a table naming it the winner -- or,
   failing that, once it has held the task for ``claim_stable_s``.  It
   proposes ``Claim(task, robot, bid)``, one in flight per task.  (Waiting for
   every capable robot instead, the 20-robot batch of ``bench live`` claimed at
   p50 66-179 ms in the simulator over seeds 1-4, committed score 0.97-1.00 of
   sequential greedy's; skipping the robots that cannot win, 0-145 ms and
   0.99-1.00 -- both measured when the simulator still sent held-off changes at
   ticks; now that it polls as the agents do, 0-100 ms and 0.99-1.00.)  Wins are
   checked after every table as well as on every tick, so a claim leaves as
   soon as the last acknowledgement arrives -- but not at the arrival itself:
   claiming an uncontested win there, a table earlier, took those tasks out of
   the auction while the rest of the batch was still being bid for, and the
   simulated batch claimed later (seeds 1-4: p50 38-83 ms rather than 31-83 ms
   with 3 ms hops, 112-154 ms rather than 74-143 ms with 8 ms hops; later in 7
   of the 8 runs).  The acknowledgement is the rival's
   next CBBA change, held off like any other: sent to the claimer the moment a
   rival names it the winner instead, the simulated batch with 8 ms hops
   claimed at p50 69-83 ms rather than 74-143 ms over seeds 1-4, but committed
   0.96-0.99 of sequential greedy's score rather than 0.97-0.99 (0.90-0.95
   rather than 0.99-1.00 with instant links: a rival that has not yet heard
   the rest of the round acknowledges too soon), and live, in 8 alternated
   pairs of ``bench live --robots 20``, its p50 was 295-392 ms against
   164-216 ms.
3. A committed claim takes the task out of the auction for everyone (CBBA no
   longer bids on it; a robot that had it in its bundle drops it as if
   outbid).  A task reopened by ``Release`` or ``Expire`` re-enters it.
4. The holder executes its claims one at a time in path order, each while
   ``Ledger.may_execute`` holds by its own clock:
   it holds the token and ``now < sent_at + lease_s`` of its latest applied
   renewal.  It fences itself (``fenced``) the moment that fails.  After
   ``duration`` seconds of work it proposes ``Complete(token)``; once that is
   applied the task leaves its bundle alone (``Bidder.retire``), the claims
   after it stay.
5. The leader proposes ``AddTask`` for every task of the scenario's catalogue
   once elected, arrived or not (``_add_catalogue``), and ``Expire(robot)``
   when ``Ledger.expirable`` says so on its clock (lease x (1 + max_drift)
   + margin after it last saw that robot renew); the expired robot's claims
   return to the auction.  ``max_drift`` is a *relative* rate bound
   (``consensus.ledger.relative_drift``).  A claim needs its task's ``AddTask``
   applied; proposed at arrival, as before, that commit sat in front of every
   claim of a batch (``bench live``, 20 robots, batch 10 s after the start:
   time-to-claim p50 332-357 ms over four runs; 231-301 ms with the catalogue
   already in the ledger).  The ledger still says which tasks exist -- nothing
   is taken from shared configuration -- and CBBA still learns of a task only
   at its arrival, so nobody bids on or claims it before.

Tasks submitted to a running swarm (``submit``) travel as ``AddTask`` through
the log too, when submitted; a committed one that is not yet in the catalogue
fills the next reserved slot (``Fleet.install``) on every replica, in log
order, and only then enters the auction.  ``travel`` gives its distances
(straight lines when None; the live agent passes the floor's roadmap).

Time windows at execution: service starts inside the task's window
``[earliest, latest]`` (by the robot's own clock) or not at all.  A robot claims
no task whose window has closed; without a floor it starts a claim's service
only once the window is open (holding the claim meanwhile); on a floor it drives
there at once and, arriving early, waits at the task until ``earliest``.  A
claim whose window closes before its service could start -- still queued, still
driving, or arriving late -- is *missed*: a ``task_released`` event (``why``:
``window``), a ``Release`` through the log, and the task leaves this robot's
bundle.  A task reopened after
its window closed stays out of the auction everywhere (``_reopen``), so nobody
bids on, claims or misses it again.  The bids themselves still price start times
from the fleet's ``available_at``, not from the current time, so a robot may win
a task it can no longer reach within its window; the miss is where that shows.

Battery (``battery``): below ``BATTERY_FLOOR`` the robot stops bidding -- its
capability row goes false, so its bundle drains as if outbid -- and is
``charging`` until it is back at ``RESUME_PERCENT``.  Work it already holds a
committed claim for is finished first; the driver sends it to a dock once it
has no work.

Every handler returns an ``Output``: the CBBA broadcast, unicast ``sends``
(Raft messages and forwards), the Raft ``Ready``s to persist *before* any
send, and trace ``events`` (DESIGN §5).  ``applied`` lists every committed
entry in order, for the simulator's Raft checker.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from consensus.async_cbba import AsyncBidder, AsyncConfig, Output, destination
from consensus.cbba import NONE, beats
from consensus.errors import PeerError, UsageError
from consensus.fleet import BATTERY_FLOOR, SLOT_PREFIX, Fleet, FleetVersion, FloatArray, Task
from consensus.ledger import Applied, Ledger, LedgerBugs, relative_drift
from consensus.ledger_commands import (
    COMMANDS,
    MAX_RENEWALS,
    AddTask,
    Claim,
    Complete,
    Expire,
    Join,
    Release,
    Renew,
    Renewals,
    RobotSpec,
    TaskSpec,
)
from consensus.messages import BidTable, message
from consensus.raft import (
    Entry,
    MembershipChange,
    NotLeader,
    PersistentState,
    RaftConfig,
    RaftNode,
    Ready,
)
from consensus.raft_types import BecameLeader
from consensus.scoring import ceiling_bids

Encode = Callable[[Any], bytes]
Decode = Callable[[bytes], Any]
Travel = Callable[[Task], tuple[FloatArray, FloatArray]]
"""A new task's distances: from every robot, and to every catalogue entry."""
Heard = list[tuple[int, tuple[int, ...], float]]
"""Recently heard peer tables: (peer, the winners it named, our receipt time)."""

IN_FLIGHT_PRUNE = 1024
"""``in_flight`` grows to this, then keeps the uncommitted entries and the last half
as many committed ones (retries come every ``retry_s``; older commits are applied
everywhere that is not far behind)."""

RESUME_PERCENT = 80.0
"""A charging robot bids again once its battery is back to this."""


@message("ledger.forward")
class Forward:
    """A ledger command on its way to the leader (encoded with the wire codec)."""

    command: bytes


@message("swarm.estop")
class EStop:
    """Emergency stop: flooded robot to robot, obeyed at once, no quorum needed."""

    origin: str


@dataclass(frozen=True)
class NodeConfig:
    lease_s: float = 3.0
    renew_s: float = 0.75
    clock_drift: float = 0.01
    """Each robot's clock is within +-1 % of true rate (clock_skew faults must stay under)."""
    margin_s: float = 0.5
    claim_stable_s: float = 1.0
    """Claim a task held this long even if not every peer has acknowledged it."""
    retry_s: float = 1.0
    renewal_batch_s: float = 0.25
    """The leader proposes the Renews it received as one ``Renewals`` entry at most this
    often (and always before an Expire).  Every entry goes to every replica, which
    persists and acknowledges it: per tick, that was the bulk of an idle fleet's
    traffic.  A renewal waits up to this much (plus a tick) longer to apply; the
    lease is four renewal periods."""
    drive: bool = False
    """Work starts by driving to the task (a world process moves the robot): the
    task's duration counts from ``arrived``.  False: the work is the duration alone."""
    raft: RaftConfig = field(
        default_factory=lambda: RaftConfig(
            election_ticks=10, learner_heartbeat_every=5, resend_every=3, max_inflight=4
        )
    )
    bugs: LedgerBugs = field(default_factory=LedgerBugs)

    def __post_init__(self) -> None:
        if not 0 < self.renew_s < self.lease_s:
            raise UsageError("need 0 < renew_s < lease_s")
        if not 0 <= self.renewal_batch_s < self.renew_s:
            raise UsageError("need 0 <= renewal_batch_s < renew_s")


@dataclass
class Work:
    task: str
    token: int
    until: float
    duration: float = 0.0


class RobotNode:
    """CBBA + Raft + ledger for one robot, stepped by messages, tasks and ticks."""

    def __init__(
        self,
        fleet: Fleet,
        robot: int,
        bundle_limit: int,
        now: float,
        *,
        voters: tuple[str, ...],
        learners: tuple[str, ...],
        rng: np.random.Generator,
        encode: Encode,
        decode: Decode,
        config: NodeConfig = NodeConfig(),
        cbba: AsyncConfig | None = None,
        known: np.ndarray | None = None,
        restore: PersistentState | None = None,
        travel: Travel | None = None,
    ) -> None:
        self.fleet, self.index, self.limit = fleet, robot, bundle_limit
        self.travel, self.charging = travel, False
        self.id = fleet.robots[robot].id
        self.encode, self.decode, self.config = encode, decode, config
        self.cbba = AsyncBidder(
            fleet, robot, bundle_limit, now, config=cbba or AsyncConfig(), known=known
        )
        self.raft = RaftNode(self.id, voters, learners, rng, config.raft, restore)
        self.ledger = Ledger(bugs=config.bugs)
        self.applied: list[Entry] = []
        self.counts: Counter[str] = Counter()
        """Applied verdicts by kind and outcome, and reassignments (this replica)."""
        self.claimed_by: dict[str, str] = {}
        self.max_drift = relative_drift(config.clock_drift)
        self.renew_seen: dict[str, float] = {}
        self.won_since: dict[int, float] = {}
        self.rival_memo = _RivalMemo()
        self.claimants: list[str] = []
        """Leader: robots whose claims this Ready committed, to be told at once."""
        self.peer_tables: dict[int, tuple[tuple[int, ...], float, float]] = {}
        """Per peer: winners of its newest table, its own stamp, and our local receipt time."""
        self.work: Work | None = None
        self.pending: dict[str, tuple[bytes, float, float]] = {}
        """purpose -> (command, last sent, first sent), until its effect is applied."""
        self.latencies: list[tuple[str, float]] = []
        """(purpose kind, local seconds from first submission to applied), own commands."""
        self.in_flight: dict[bytes, tuple[int, int]] = {}
        """Leader only: command -> (term, log index) of its proposal (``_propose``)."""
        self.renewal_batch: dict[str, Renew] = {}
        """Leader only: the Renews received since the last batch, by robot."""
        self.renewals_flushed_at = -np.inf
        self.catalogue_added = False
        """Leader: the ledger holds every scenario task (``_add_catalogue``)."""
        self.last_renew = -np.inf
        self.stopped = False
        self.proposals: list[bytes] = []
        """Leader only: commands queued by this handler, proposed at its end."""
        self._out = _Collector()

    # -- inputs -------------------------------------------------------------------
    def on_start(self, now: float) -> Output:
        self._relay(self.cbba.on_start(now))
        self._submit(
            "join", Join(robot=RobotSpec.from_robot(self.fleet.robots[self.index], self.limit)), now
        )
        return self._flush(now)

    def on_task(self, task: int, now: float) -> Output:
        return self.on_tasks((task,), now)

    def on_tasks(self, tasks: Sequence[int], now: float) -> Output:
        """Tasks that arrived together (the task source's batch): one CBBA rebuild and
        broadcast (``AsyncBidder.on_tasks``).  Their ``AddTask``s were proposed when the
        leader was elected (``_add_catalogue``), so a claim on them waits for one
        commit, its own."""
        status = self.ledger.task_status
        fresh = [j for j in tasks if status(self.fleet.tasks[j].id) in (None, "open")]
        if fresh:
            self._relay(self.cbba.on_tasks(fresh, now))
        return self._flush(now)

    def submit(self, spec: TaskSpec, now: float) -> Output:
        """A task submitted to the swarm: commit it through the log (see module doc)."""
        if spec.id not in self.fleet.task_index and self.ledger.task_status(spec.id) is None:
            self._submit(f"add:{spec.id}", AddTask(task=spec), now)
        return self._flush(now)

    def battery(self, percent: float, now: float) -> Output:
        """The robot's battery reading: start or end charging (module doc)."""
        was = self.charging
        if percent < BATTERY_FLOOR:
            self.charging = True
        elif percent >= RESUME_PERCENT:
            self.charging = False
        if self.fleet.set_battery(self.index, percent, self.charging) and self.charging:
            self._withdraw()
        if self.charging != was:
            self._event("charging" if self.charging else "charged", battery=round(percent, 1))
        return self._flush(now)

    def emergency_stop(self, origin: str, now: float) -> Output:
        """Stop at once (DESIGN §3): end any work, never claim again, flood it on."""
        if not self.stopped:
            self.stopped = True
            self._event("estop", origin=origin, task=self.work.task if self.work else None)
            self.work = None
            stop = EStop(origin=origin)
            self._out.sends.extend((r.id, stop) for r in self.fleet.robots if r.id != self.id)
        return self._flush(now)

    def on_message(self, msg: Any, now: float, sender: str = "") -> Output:
        if isinstance(msg, EStop):
            return self.emergency_stop(msg.origin, now)
        if isinstance(msg, BidTable):
            return self.on_tables((msg,), now)
        if isinstance(msg, Forward):
            self._propose_encoded(msg.command, now)
        elif sender:
            self._ready(self.raft.step(sender, msg), now)
        return self._flush(now)

    def on_tables(self, tables: Sequence[BidTable], now: float) -> Output:
        """CBBA tables read together (a driver's socket batch): Table 1 with each in
        order, then one rebuild, one claim check and at most one broadcast
        (``AsyncBidder.on_messages``) -- the same result as one table at a time when
        the batch is one table."""
        self._relay(self.cbba.on_messages(tables, now))
        for table in tables:
            self._heard_table(table, now)
        if not self.stopped:
            self._claim_duties(now)
        return self._flush(now)

    def on_tick(self, now: float) -> Output:
        self._ready(self.raft.tick(), now)
        if self.stopped:
            return self._flush(now)  # keeps replicating the log, but neither claims nor works
        self._relay(self.cbba.on_tick(now))
        self._claim_duties(now)
        self._lease_duties(now)
        self._work(now)
        if self.raft.role == "leader":
            self._leader_duties(now)
        self._retry(now)
        return self._flush(now)

    def poll(self, now: float) -> Output:
        """Between ticks (a driver may call it after every batch of messages): a CBBA
        change held off by ``holdoff_s`` goes out as soon as the holdoff has passed,
        rather than at the next tick.  Raft's clock is untouched.  Before that time it
        does nothing: claims are checked after every table anyway, and a driver under
        load polls after every batch (11 % of the agents' CPU in one 20-robot burst, 6 %
        after this check)."""
        due = self.poll_due()
        if due is not None and now >= due:
            self._relay(self.cbba.on_tick(now))
            self._claim_duties(now)
        return self._flush(now)

    def poll_due(self) -> float | None:
        """Local time at which ``poll`` has something to do (None: nothing held off)."""
        if not self.cbba.pending or self.stopped:
            return None
        last, holdoff = self.cbba.last_broadcast, self.cbba.config.holdoff_s
        due = last + holdoff
        while due - last < holdoff:  # rounding: at ``due`` the holdoff must have passed as
            due = math.nextafter(due, math.inf)  # the tick measures it (now - last)
        return due

    def arrived(self, now: float) -> None:
        """The world reports the robot at its task: the service time starts now, or at
        the window's opening if it is early; past the window's end it is missed."""
        if self.work is not None and self.work.until == np.inf:
            w, spec = self.work, self._task(self.work.task)
            if now > spec.latest:
                self.work = None
                self._miss(w.task, w.token, now)
                return
            w.until = max(now, spec.earliest) + w.duration
            self._event("task_arrived", task=w.task, token=w.token)

    def on_resume(self, now: float) -> Output:
        """After a pause: re-announce work still allowed, or fence at once."""
        if self.work is not None:
            w = self.work
            if self.ledger.may_execute(self.id, w.task, w.token, now):
                self._event("task_started", task=w.task, token=w.token)
            else:
                self._fence(now)
        return self.on_tick(now)

    # -- the ledger through Raft --------------------------------------------------
    def _submit(self, purpose: str, command: Any, now: float) -> None:
        data = self.encode(command)
        self.pending[purpose] = (data, now, now)
        self._send_to_leader(data, now)

    def _settled(self, purpose: str, now: float) -> None:
        """The effect of a pending command was applied: stop retrying, note its latency."""
        entry = self.pending.pop(purpose, None)
        if entry is not None:
            self.latencies.append((purpose.split(":")[0], now - entry[2]))

    def _send_to_leader(self, data: bytes, now: float) -> None:
        leader = self.raft.leader
        if leader == self.id:
            self._propose_encoded(data, now)
        elif leader is not None:
            self._out.sends.append((leader, Forward(command=data)))

    def _propose_encoded(self, data: bytes, now: float) -> None:
        """Propose a forwarded (or own) command, if this robot leads.  Junk and
        non-ledger messages are refused and counted (``forwards_refused``): the
        bytes would otherwise reach every replica's log.  A Renew waits for the
        next ``Renewals`` batch (``_flush_renewals``), unless it is the robot's first
        lease (``_first_lease``: it joined, or comes back after an Expire): a robot
        without a lease may not start the work it claims, so that Renew goes at once.
        Any other command is proposed once per term: a retry of a command this
        leader already appended -- committed or not -- is dropped, so slow commits
        under load do not fill the log with copies.  Its sender retries because it
        has not *applied* the command yet, which the log already brings it (at 100
        robots the log held 708 claims for 200 tasks).  The retry still matters
        after a leader change: a new term has a new ``in_flight``."""
        if self.raft.role != "leader":
            return  # the sender retries; it will learn the new leader from heartbeats
        try:
            command = self.decode(data)
        except PeerError:
            command = None
        if type(command) not in COMMANDS:
            self.counts["forwards_refused"] += 1
            return
        self._saw_renewal(command, now)
        if isinstance(command, Expire) and command.robot not in self._expirable(now):
            self.counts["expires_refused"] += 1  # see _retry: only this leader's own view
            return
        if isinstance(command, Renew) and not self._first_lease(command.robot):
            self.renewal_batch[command.robot] = command
            return
        term, index = self.in_flight.get(data, (-1, -1))
        if term == self.raft.term:
            self.counts["retries_deduplicated"] += 1
            return
        self._propose(data)

    def _first_lease(self, robot: str) -> bool:
        """A robot the ledger knows (it joined) that holds no live lease: its Renew goes
        at once.  An unknown id's Renews still wait for the batch, so made-up ids
        cannot turn into one log entry each."""
        return (
            self.ledger.robot_spec(robot) is not None and self.ledger.lease_deadline(robot) is None
        )

    def _propose(self, data: bytes) -> None:
        """Queue a proposal; the handler's end proposes the queue as one batch
        (``_propose_queued``).  ``in_flight`` notes it now, at the index it will get,
        so a copy in the same batch of frames is deduplicated too."""
        if len(self.in_flight) > IN_FLIGHT_PRUNE:
            oldest = self.raft.commit_index - IN_FLIGHT_PRUNE // 2
            self.in_flight = {d: ti for d, ti in self.in_flight.items() if ti[1] > oldest}
        self.in_flight[data] = (self.raft.term, self.raft.last_index + len(self.proposals) + 1)
        self.proposals.append(data)

    def _propose_queued(self, now: float) -> None:
        """Propose what this handler queued, in order, as one Raft batch: each peer has
        one append in flight, so 40 AddTasks proposed one by one went as one entry and,
        a round trip later, the other 39.  Applying what commits at once (a single
        voter) may queue more; those go as the next batch.  Not the leader any more:
        dropped, as any proposal to a non-leader is (the senders retry)."""
        while self.proposals:
            batch, self.proposals = self.proposals, []
            try:
                ready = self.raft.propose_batch(batch)
            except NotLeader:
                return
            self._ready(ready, now)

    def _flush_renewals(self, now: float) -> None:
        """Propose the Renews received since the last batch as one ``Renewals`` entry
        (sorted by robot, at most ``MAX_RENEWALS`` each).  Every replica applies
        every entry, so one renewal entry per robot per ``renew_s`` was the bulk of
        a large fleet's log.  Called every ``renewal_batch_s`` and before any Expire
        decision of the same tick (``_leader_duties``)."""
        batch, self.renewal_batch = self.renewal_batch, {}
        self.renewals_flushed_at = now
        if self.raft.role != "leader":
            return  # dropped with the leadership; each robot retries its Renew
        renewals = [batch[r] for r in sorted(batch)]
        for at in range(0, len(renewals), MAX_RENEWALS):
            chunk = tuple(renewals[at : at + MAX_RENEWALS])
            self._propose(self.encode(Renewals(renewals=chunk)))

    def _saw_renewal(self, command: Any, now: float) -> None:
        """The leader's ``renew_seen`` is its clock at *receipt* of a Renew or Join,
        never at apply: a renewal received before an Expire decision is then always
        in the log before that Expire (the tick's batch is proposed before the
        tick's Expires), as the lease proof needs."""
        if isinstance(command, Renew):
            self.renew_seen[command.robot] = now
        elif isinstance(command, Join):
            self.renew_seen[command.robot.id] = now

    def _retry(self, now: float) -> None:
        """Resend every pending command not yet applied, but an Expire only while this
        robot leads and still finds the robot expirable.

        An Expire is its leader's decision, on its own clock and its own ``renew_seen``,
        good in its term only.  Retried to a new leader, a deposed leader's Expire had
        that leader expire a robot it had seen renew -- whose renewals, received after
        the decision, were in the log before the Expire -- while the robot executed by
        them (a double execution the 1,000-seed campaign found, seed 721).  The leader
        also refuses a forwarded Expire its own view does not support
        (``_propose_encoded``; ``expires_refused``), which a lying robot could send."""
        expirable: tuple[str, ...] | None = None
        for purpose, (data, sent, first) in sorted(self.pending.items()):
            if now - sent < self.config.retry_s:
                continue
            if purpose.startswith("expire:"):
                if expirable is None:
                    expirable = self._expirable(now) if self.raft.role == "leader" else ()
                if purpose.removeprefix("expire:") not in expirable:
                    del self.pending[purpose]
                    continue
            self.pending[purpose] = (data, now, first)
            self._send_to_leader(data, now)

    def _ready(self, ready: Ready, now: float) -> None:
        if _empty(ready):
            return
        self._out.persist.append(ready)
        self._out.sends.extend((s.to, s.msg) for s in ready.messages)
        for effect in ready.effects:
            if isinstance(effect, BecameLeader):
                self._event("leader_elected", term=effect.term)
                self.renew_seen = {r: now for r in self.ledger.robots() if self.ledger.is_live(r)}
        for entry in ready.committed:
            self.applied.append(entry)
            if entry.kind == "command":
                self._apply(entry, now)
        waiting, self.claimants = self.claimants, []
        for robot in waiting:
            self._ready(self.raft.notify_commit(robot), now)

    # -- applying committed commands ----------------------------------------------
    def _apply(self, entry: Entry, now: float) -> None:
        try:
            command = self.decode(entry.command)
        except PeerError:  # rejected as malformed, identically on every replica
            command = None
        if command is None:
            verdict = self.ledger.apply_encoded(entry.index, entry.command, self.decode)
        else:
            verdict = self.ledger.apply(entry.index, command)
        outcome = "accepted" if verdict.accepted else "rejected"
        self.counts[f"{verdict.kind.removeprefix('ledger.')}_{outcome}"] += 1
        handler = getattr(self, f"_applied_{verdict.kind.removeprefix('ledger.')}", None)
        if handler is not None and command is not None:
            handler(command, verdict, now)
        for task in verdict.reopened:
            self._reopen(task, getattr(command, "robot", None), now)

    def _applied_join(self, command: Join, verdict: Applied, now: float) -> None:
        if command.robot.id == self.id:
            self._settled("join", now)

    def _applied_renew(self, command: Renew, verdict: Applied, now: float) -> None:
        if command.robot == self.id:
            self._settled("renew", now)

    def _applied_renewals(self, command: Renewals, verdict: Applied, now: float) -> None:
        if any(r.robot == self.id for r in command.renewals):
            self._settled("renew", now)

    def _applied_add_task(self, command: AddTask, verdict: Applied, now: float) -> None:
        self._settled(f"add:{command.task.id}", now)
        if not verdict.accepted or command.task.id in self.fleet.task_index:
            return  # a duplicate, or a scenario task this catalogue already has
        if self.fleet.free_slot() is None:
            self._event("task_dropped", task=command.task.id, reason="no free slot")
            return
        task = command.task.to_task()
        j = self.fleet.install(task, *(self.travel(task) if self.travel else (None, None)))
        self._event("task_added", task=task.id, slot=j)
        if not self.stopped:
            self._relay(self.cbba.on_task(j, now))

    def _applied_claim(self, command: Claim, verdict: Applied, now: float) -> None:
        if command.robot == self.id:
            self._settled(f"claim:{command.task}", now)
        elif self.raft.role == "leader":
            self.claimants.append(command.robot)
        if verdict.accepted:
            if command.robot == self.id:
                self._event("claim_committed", task=command.task, token=verdict.token)
            if self.claimed_by.get(command.task, command.robot) != command.robot:
                self.counts["reassignments"] += 1
            self.claimed_by[command.task] = command.robot
            self._leave_auction(command.task, command.robot)

    def _applied_complete(self, command: Complete, verdict: Applied, now: float) -> None:
        if command.robot == self.id:
            self._settled(f"complete:{command.task}", now)
        if verdict.accepted:
            self._event("completion_committed", task=command.task, token=verdict.token)
            self._leave_auction(command.task, None, finished_by=command.robot)

    def _applied_release(self, command: Release, verdict: Applied, now: float) -> None:
        if command.robot == self.id:
            self._settled(f"release:{command.task}", now)

    def _applied_expire(self, command: Expire, verdict: Applied, now: float) -> None:
        self._settled(f"expire:{command.robot}", now)
        if verdict.accepted and command.robot == self.id:
            if self.work is not None:
                self._event("lease_expired", task=self.work.task, token=self.work.token)
                self.work = None

    def _leave_auction(self, task_id: str, holder: str | None, finished_by: str = "") -> None:
        """A claimed or finished task: nobody bids on it; a bundle holding it drops it
        -- as outbid, unless this robot finished it (then only it leaves the bundle)."""
        j = self.fleet.task_index[task_id]
        self.cbba.bidder.known[j] = False
        self.cbba.closed[j] = True
        if finished_by == self.id:
            self.cbba.own_news = True  # our bundle changes under us: news only we have
            self.cbba.bidder.retire(j)
        elif j in self.cbba.bidder.bundle and holder != self.id:
            self.cbba.own_news = True
            self.cbba.state.winners[j] = NONE if holder is None else self.fleet.robot_index[holder]
            self.cbba.state.winning_bids[j] = 0.0
            self.cbba.bidder.release_outbid()

    def _withdraw(self) -> None:
        """Give up the whole bundle (not committed claims): every task in it goes
        back to no winner, which the next rebroadcast tells the others (Table 1:
        the sender says none of a task the receiver thought it won -> update)."""
        for j in self.cbba.bidder.bundle:
            self.cbba.state.winners[j], self.cbba.state.winning_bids[j] = NONE, 0.0
        self.cbba.own_news = True
        self.cbba.bidder.release_outbid()

    def _reopen(self, task_id: str, expired: str | None, now: float) -> None:
        j = self.fleet.task_index[task_id]
        if now > self._task(task_id).latest:  # too late for anyone: out of the auction
            self.cbba.bidder.retire(j)
            return
        self.cbba.bidder.known[j] = True
        self.cbba.closed[j] = False
        if self.cbba.state.winners[j] != self.index:
            self.cbba.state.winners[j], self.cbba.state.winning_bids[j] = NONE, 0.0

    # -- duties on every tick -----------------------------------------------------
    def _heard_table(self, msg: BidTable, now: float) -> None:
        """Remember a peer's newest table (by its own stamp: a late, reordered copy of
        an older one does not count)."""
        k = msg.sender
        if k == self.index or not 0 <= k < self.fleet.n_robots:
            return
        stamp = msg.timestamps[k]
        if k not in self.peer_tables or stamp >= self.peer_tables[k][1]:
            self.peer_tables[k] = (msg.winners, stamp, now)

    def _claim_duties(self, now: float) -> None:
        """Claim the open, acknowledged (or long held) tasks of the path (module doc, 2)."""
        mine = self.cbba.bidder.bundle
        self.won_since = {j: self.won_since.get(j, now) for j in mine}
        spec = self.ledger.robot_spec(self.id)
        if spec is None or self.stopped:
            return
        pending = sum(p.startswith("claim:") for p in self.pending)
        room = spec.capacity - len(self.ledger.claims_of(self.id)) - pending
        recent: Heard | None = None
        for j in self.cbba.bidder.path:
            if room <= 0:
                return
            task = self.fleet.tasks[j].id
            if self.ledger.task_status(task) != "open" or f"claim:{task}" in self.pending:
                continue
            if now > self.fleet.tasks[j].latest:
                continue  # its window closed: service could not start in it
            held = now - self.won_since[j]
            rivals = self._rivals(j)
            if not rivals.members:
                why = "uncontested"
            else:
                recent = self._recent_tables(now) if recent is None else recent
                why = "acknowledged" if self._acknowledged(j, rivals, recent) else "held"
            if why != "held" or held >= self.config.claim_stable_s:
                bid = float(self.cbba.state.winning_bids[j])
                claim = Claim(task=task, robot=self.id, bid=bid, at=now)
                self._submit(f"claim:{task}", claim, now)
                self._event("claim_proposed", task=task, why=why, won_for=round(held, 6))
                room -= 1

    def _rivals(self, j: int) -> Rivals:
        """The robots that could ever take ``j`` from us: able to do it, not suspected,
        and with a highest possible bid on it (``scoring.ceiling_bids``: its bid with
        an empty path) that beats ours.  A robot whose best bid cannot beat ours never
        will, whatever it learns or loses.

        Remembered per task (``_RivalMemo``) while its inputs hold: our bid, the
        suspects and the fleet -- claim duties ask after every table."""
        bid, suspected = self.cbba.state.winning_bids[j], self.cbba.suspected
        known = self.rival_memo.get(self.fleet, j, bid, suspected)
        if known is not None:
            return known
        n = self.fleet.n_robots
        ceiling = ceiling_bids(self.fleet, j)
        can = self.fleet.capability[:, j] & ~suspected
        can[self.index] = False
        ours, me = np.full(n, bid), np.full(n, self.index)
        rivals = can & beats(ceiling, np.arange(n), ours, me)
        return self.rival_memo.put(j, bid, suspected, rivals)

    def _recent_tables(self, now: float) -> Heard:
        """(peer, winners, receipt time) of the tables heard within the failure timeout."""
        horizon = now - self.cbba.config.failure_timeout_s
        return [(k, w, at) for k, (w, _, at) in self.peer_tables.items() if at >= horizon]

    def _acknowledged(
        self,
        j: int,
        rivals: Rivals,
        recent: Heard,
    ) -> bool:
        """Since this robot won ``j``: its own table holds news of every rival
        (``_rivals``; ``s_i[m]`` stamped after the win, so each rival's later bids
        were weighed and none beat it -- reached through any number of hops), and
        every recently heard rival (``recent``) named it the winner in a table
        received after the win (they have seen the bid).  Nobody heard at all: not
        acknowledged."""
        since = self.won_since[j]
        if (rivals.mask & (self.cbba.state.timestamps < since)).any():
            return False
        me, members = self.index, rivals.members
        return bool(recent) and all(
            w[j] == me and at >= since for k, w, at in recent if k in members
        )

    def _lease_duties(self, now: float) -> None:
        if self.ledger.robot_spec(self.id) is None or now - self.last_renew < self.config.renew_s:
            return
        self.last_renew = now
        self._submit("renew", Renew(robot=self.id, sent_at=now, lease_s=self.config.lease_s), now)

    def _work(self, now: float) -> None:
        if self.work is None:
            self._maybe_start(now)
            return
        w = self.work
        if not self.ledger.may_execute(self.id, w.task, w.token, now):
            self._fence(now)
        elif w.until == np.inf and now > self._task(w.task).latest:
            self.work = None  # still driving when the window closed
            self._miss(w.task, w.token, now)
        elif now >= w.until:
            self._event("task_completed", task=w.task, token=w.token)
            complete = Complete(task=w.task, robot=self.id, token=w.token, at=now)
            self._submit(f"complete:{w.task}", complete, now)
            self.work = None

    def _maybe_start(self, now: float) -> None:
        """Start the first claim of the path (then any other claim held)."""
        order = {self.fleet.tasks[j].id: n for n, j in enumerate(self.cbba.bidder.path)}
        claims = sorted(self.ledger.claims_of(self.id), key=lambda c: order.get(c[0], len(order)))
        for task, token in claims:
            if (
                not self.ledger.may_execute(self.id, task, token, now)
                or f"complete:{task}" in self.pending
                or f"release:{task}" in self.pending
            ):
                continue
            spec = self._task(task)
            if now > spec.latest:
                self._miss(task, token, now)
                continue
            if self.config.drive or now >= spec.earliest:  # on a floor it waits there
                duration = max(float(spec.duration), 0.5)
                until = np.inf if self.config.drive else now + duration
                self.work = Work(task, token, until, duration)
                self._event("task_started", task=task, token=token)
                return

    def _task(self, task: str) -> Task:
        return self.fleet.tasks[self.fleet.task_index[task]]

    def _miss(self, task: str, token: int, now: float) -> None:
        """``task``'s window closed before its service could start: give the claim
        back (``Release``) and the task up (module doc, "Time windows").  The trace's
        ``task_released`` ends the execution, if it began (``why``: the window)."""
        latest = float(self._task(task).latest)
        self._event("task_released", task=task, token=token, why="window", latest=latest)
        self._submit(f"release:{task}", Release(task=task, robot=self.id, token=token, at=now), now)
        self.cbba.own_news = True
        self.cbba.bidder.retire(self.fleet.task_index[task])

    def _fence(self, now: float) -> None:
        assert self.work is not None
        self._event("fenced", task=self.work.task, token=self.work.token)
        self.work = None

    def _leader_duties(self, now: float) -> None:
        """Renewals every ``renewal_batch_s`` -- and before any Expire, which the lease
        proof needs (``expirable`` reads ``renew_seen``, set at receipt, so it does not
        depend on the flush) -- then new tasks, voter replacement, expiries."""
        expirable = self._expirable(now)
        if expirable or now - self.renewals_flushed_at >= self.config.renewal_batch_s:
            self._flush_renewals(now)
        self._add_catalogue(now)
        self._replace_voters(now)
        for robot in expirable:
            if f"expire:{robot}" not in self.pending:
                self._submit(f"expire:{robot}", Expire(robot=robot, at=now), now)

    def _add_catalogue(self, now: float) -> None:
        """Leader: an ``AddTask`` for every scenario task the ledger has not seen yet,
        arrived or not (module doc item 5); reserved slots are not tasks.  Once the
        ledger holds them all it stays so (tasks never leave it), and the scan stops."""
        if self.catalogue_added:
            return
        missing = [
            task
            for task in self.fleet.tasks
            if not task.id.startswith(SLOT_PREFIX) and self.ledger.task_status(task.id) is None
        ]
        self.catalogue_added = not missing
        for task in missing:
            if f"add:{task.id}" not in self.pending:
                self._submit(f"add:{task.id}", AddTask(task=TaskSpec.from_task(task)), now)

    def _expirable(self, now: float) -> tuple[str, ...]:
        """The robots this leader may expire now, by its clock and ``renew_seen``."""
        cfg = self.config
        return self.ledger.expirable(
            now, cfg.lease_s, self.max_drift, cfg.margin_s, self.renew_seen
        )

    def _replace_voters(self, now: float) -> None:
        """DESIGN §3: an expired voter gives its vote to a live learner (one at a time)."""
        known = set(self.ledger.robots())
        dead = [v for v in self.raft.voters if v in known and not self.ledger.is_live(v)]
        spare = [n for n in self.raft.learners if self.ledger.is_live(n)]
        if not dead or not spare:
            return
        change = MembershipChange(op="replace_voter", node=spare[0], replaces=dead[0])
        try:
            ready = self.raft.propose_membership(change)
        except UsageError:
            return  # a change is already in flight, or this term has no commit yet
        self._event("voter_replaced", voter=dead[0], by=spare[0])
        self._ready(ready, now)

    # -- output -------------------------------------------------------------------
    def _relay(self, out: Output) -> None:
        if out.broadcast is not None:
            self._out.broadcast = out.broadcast
            self._out.relayed.append(out)

    def _event(self, event: str, **fields: Any) -> None:
        self._out.events.append({"event": event, **fields})

    def _flush(self, now: float) -> Output:
        self._propose_queued(now)
        out, self._out = self._out, _Collector()
        repair, named = destination(out.relayed)
        return Output(
            out.broadcast, tuple(out.sends), tuple(out.persist), tuple(out.events), repair, named
        )

    @property
    def changed(self) -> bool:
        return self.cbba.changed

    @property
    def bidder(self) -> Any:
        return self.cbba.bidder

    @property
    def state(self) -> Any:
        return self.cbba.state


@dataclass
class _Collector:
    broadcast: BidTable | None = None
    relayed: list[Output] = field(default_factory=list)
    """CBBA's broadcasts this handler relayed: where the one sent goes (``destination``)."""
    sends: list[tuple[str, Any]] = field(default_factory=list)
    persist: list[Ready] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)


@dataclass(frozen=True)
class Rivals:
    """``RobotNode._rivals`` of one task: as a mask over the robots (read-only) and as
    the set of their indices -- claim duties test both after every table."""

    mask: npt.NDArray[np.bool_]
    members: frozenset[int]


class _RivalMemo:
    """``RobotNode._rivals`` per task, kept while its inputs are those it was computed
    from: our winning bid on the task, the suspects (bit for bit) and the fleet's
    version (``Fleet.version``).  The masks handed out are read-only."""

    def __init__(self) -> None:
        self.version: FleetVersion | None = None
        self.rivals: dict[int, tuple[float, bytes, Rivals]] = {}

    def get(
        self, fleet: Fleet, j: int, bid: float, suspected: npt.NDArray[np.bool_]
    ) -> Rivals | None:
        version = fleet.version
        if version != self.version:
            self.version, self.rivals = version, {}
            return None
        hit = self.rivals.get(j)
        if hit is None or hit[0] != bid or hit[1] != suspected.tobytes():
            return None
        return hit[2]

    def put(
        self, j: int, bid: float, suspected: npt.NDArray[np.bool_], mask: npt.NDArray[np.bool_]
    ) -> Rivals:
        mask.flags.writeable = False
        rivals = Rivals(mask, frozenset(mask.nonzero()[0].tolist()))
        self.rivals[j] = (bid, suspected.tobytes(), rivals)
        return rivals


def _empty(ready: Ready) -> bool:
    return not (
        ready.hard_state
        or ready.entries
        or ready.messages
        or ready.committed
        or ready.snapshot
        or ready.effects
    )
