"""Raft safety under random schedules, checked after every step (DESIGN §4.6, paper Fig. 3).

A schedule is drawn from one seed: ticks of random nodes, delivery of a random
queued message (so messages are reordered), loss, duplication, proposals,
partitions, heals, crashes and restarts among 3-5 nodes, optionally random
single-server membership changes and log compaction.  After EVERY step
``Checker`` verifies the five properties of the paper's Figure 3:

* election safety: at most one leader per term, ever;
* leader append-only: a leader never overwrites or deletes its entries;
* log matching: two logs with an entry of the same index and term agree on
  the whole prefix up to it (checked with a digest chain per (index, term));
* leader completeness: an entry committed in term T is in every leader of a
  term > T;
* state machine safety: nodes apply the same entry at each index, and every
  node applies a gap-free prefix.

After the chaos, a calm phase heals everything and requires convergence (one
leader, every member applied the whole log) -- except with reconfiguration and
both PreVote and CheckQuorum off, where removed servers may disrupt forever
(thesis §4.2.3); that case is checked for safety only.

The checkers can fail: each planted bug of ``PlantedBugs`` is caught within
the stated number of seeds (``PLANTED_BUG_BUDGET``), while the correct code
passes the same seeds and the hypothesis-drawn ones.  A failure prints the
schedule parameters, seed included, and the failing step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from consensus.errors import UsageError
from consensus.raft import Entry, MembershipChange, NotLeader, PlantedBugs, RaftConfig, RaftNode
from consensus.raft_messages import (
    AppendEntries,
    AppendResponse,
    InstallSnapshot,
    Membership,
    RequestVote,
    Snapshot,
    VoteResponse,
)
from netsim.invariants import RaftChecker, Violation
from tests.raft_harness import Cluster, Storage

PLANTED_BUG_BUDGET = {"commit_without_quorum": 40, "skip_vote_term_check": 40}
"""Each planted bug must be caught within this many seeds (0, 1, ...).  Measured over
seeds 0-99: commit_without_quorum is caught in 74 (first: seed 0), always as a state
machine safety violation; skip_vote_term_check in 19 (first: seed 8), as election safety."""

MAX_ENTRIES = 4
"""Entries per append: small, so that replication takes many batched appends."""

CALM_ROUNDS = 200
"""Rounds a healed cluster gets to elect a leader and converge, besides catching up
(``calm_rounds``)."""

EXPECTED_VIOLATION = {
    "commit_without_quorum": {"leader completeness", "state machine safety"},
    "skip_vote_term_check": {"election safety"},
}


@dataclass(frozen=True)
class Schedule:
    seed: int
    nodes: int = 3
    steps: int = 1500
    loss: float = 0.1
    duplicate: float = 0.05
    faults: bool = True
    snapshot_threshold: int | None = None
    pre_vote: bool = True
    check_quorum: bool = True
    reconfigure: bool = False  # random single-server membership changes (thesis §4.1)
    bugs: PlantedBugs = PlantedBugs()

    @property
    def live(self) -> bool:
        """Must the cluster converge after healing?  Not when removed servers can disrupt
        forever: without PreVote and CheckQuorum's lease (thesis §4.2.3; seen in sweeps)."""
        return self.pre_vote or self.check_quorum or not self.reconfigure


def make_cluster(schedule: Schedule) -> Cluster:
    config = RaftConfig(
        election_ticks=4,
        pre_vote=schedule.pre_vote,
        check_quorum=schedule.check_quorum,
        max_entries_per_msg=MAX_ENTRIES,
        snapshot_threshold=schedule.snapshot_threshold,
        planted_bugs=schedule.bugs,
    )
    ids = [f"r{k}" for k in range(schedule.nodes)]
    if not schedule.reconfigure:
        return Cluster(ids, config=config, seed=schedule.seed)
    # r0..r(n-2) vote, r(n-1) learns, and "spare" is not a member until added.
    cluster = Cluster(ids[:-1], ids[-1:], config=config, seed=schedule.seed)
    cluster.ids.append("spare")
    cluster.storage["spare"] = Storage()
    cluster.start("spare")
    return cluster


def run(schedule: Schedule) -> Cluster:
    """Run the chaos phase, then a calm phase; check after every step.  Raises Violation."""
    cluster, checker = make_cluster(schedule), RaftChecker()
    rng = np.random.default_rng(schedule.seed)
    for step in range(schedule.steps):
        try:
            chaos_step(cluster, rng, schedule, step)
            checker.check(cluster.nodes, cluster.applied)
        except Violation as exc:
            raise Violation(exc.prop, f"{exc.detail} at step {step} of {schedule}") from None
    try:
        calm(cluster, checker, required=schedule.live)
    except Violation as exc:
        raise Violation(exc.prop, f"{exc.detail} after healing, in {schedule}") from None
    except AssertionError as exc:
        raise AssertionError(f"{exc} in {schedule}") from None
    return cluster


def chaos_step(cluster: Cluster, rng: np.random.Generator, schedule: Schedule, step: int) -> None:
    roll, ids = rng.random(), cluster.ids
    if roll < 0.15:
        cluster.tick(ids[rng.integers(len(ids))])  # clocks drift...
    elif roll < 0.2:
        cluster.tick_all()  # ...but all advance
    elif roll < 0.85 and cluster.queue:
        position = int(rng.integers(len(cluster.queue)))  # any queued message: reordering
        if rng.random() < schedule.duplicate:
            cluster.duplicate(position)
        if rng.random() < schedule.loss:
            cluster.drop(position)
        else:
            cluster.deliver(position)
    elif roll < 0.92:
        propose(cluster, f"c{step}".encode())
    elif roll < 0.94 and schedule.reconfigure:
        reconfigure(cluster, rng)
    elif schedule.faults:
        fault(cluster, rng)


def propose(cluster: Cluster, command: bytes) -> None:
    leader = cluster.leader()
    if leader is not None:
        cluster.propose(leader, command)


def reconfigure(cluster: Cluster, rng: np.random.Generator) -> None:
    """Ask the leader for one random single-server change; refusals are fine."""
    leader = cluster.leader()
    if leader is None:
        return
    m = cluster.nodes[leader].membership
    outsiders = [n for n in cluster.ids if n not in m.voters + m.learners]
    options = [MembershipChange(op="add_learner", node=n) for n in outsiders]
    for learner in m.learners:
        options += [
            MembershipChange(op=op, node=learner) for op in ("promote_learner", "remove_learner")
        ]
        options += [
            MembershipChange(op="replace_voter", node=learner, replaces=v) for v in m.voters
        ]
    if len(m.voters) > 2:
        options += [MembershipChange(op="remove_voter", node=v) for v in m.voters]
    if options:
        change = options[int(rng.integers(len(options)))]
        try:
            cluster.handle(leader, cluster.nodes[leader].propose_membership(change))
        except UsageError:
            pass  # one change at a time: the previous one is not committed yet


def members(cluster: Cluster, leader: str) -> list[str]:
    m = cluster.nodes[leader].membership
    return sorted(m.voters + m.learners)


def fault(cluster: Cluster, rng: np.random.Generator) -> None:
    roll, ids = rng.random(), cluster.ids
    down = [n for n in ids if not cluster.up(n)]
    if roll < 0.3:
        shuffled = [ids[k] for k in rng.permutation(len(ids))]
        cut = int(rng.integers(1, len(ids)))
        cluster.partition(shuffled[:cut], shuffled[cut:])
    elif roll < 0.6:
        cluster.heal()
    elif roll < 0.8 and len(down) < len(ids) // 2:
        up = [n for n in ids if cluster.up(n)]
        cluster.crash(up[int(rng.integers(len(up)))])
    elif down:
        cluster.start(down[int(rng.integers(len(down)))])


def calm(cluster: Cluster, checker: RaftChecker, required: bool = True) -> None:
    """After the last fault heals, the cluster must elect a leader and converge (liveness)
    within ``calm_rounds``."""
    cluster.heal()
    for node_id in cluster.ids:
        if not cluster.up(node_id):
            cluster.start(node_id)
    rounds = calm_rounds(cluster)
    for _ in range(rounds):
        cluster.tick_all()
        cluster.deliver_round()
        checker.check(cluster.nodes, cluster.applied)
        if converged(cluster):
            return
    if required:
        raise AssertionError(f"no convergence {rounds} rounds after healing: {status(cluster)}")


def calm_rounds(cluster: Cluster) -> int:
    """``CALM_ROUNDS``, plus two rounds (one round trip) for every ``MAX_ENTRIES`` entries
    of the longest log: a learner is sent one append at a time (``consensus.raft_progress``),
    so one that is far behind catches up ``MAX_ENTRIES`` entries per round trip.  (Seed
    3857 -- 3 nodes, loss 0.3, duplicates 0.1, reconfiguring -- healed with a learner 421
    entries behind, which took 213 rounds.)"""
    longest = max(node.last_index for node in cluster.nodes.values())
    return CALM_ROUNDS + 2 * -(-longest // MAX_ENTRIES)


def converged(cluster: Cluster) -> bool:
    leader = cluster.leader()
    if leader is None:
        return False
    commit = cluster.nodes[leader].commit_index
    logs = [cluster.applied[n] for n in members(cluster, leader)]
    return commit == cluster.nodes[leader].last_index and all(
        bool(log) and log[-1].index == commit for log in logs
    )


def status(cluster: Cluster) -> str:
    return ", ".join(
        f"{i}:{n.role}/t{n.term}/c{n.commit_index}/l{n.last_index}"
        for i, n in sorted(cluster.nodes.items())
    )


# ---- the correct code passes --------------------------------------------------------


@settings(
    max_examples=100,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    seed=st.integers(0, 2**32 - 1),
    nodes=st.integers(3, 5),
    loss=st.sampled_from([0.0, 0.1, 0.3]),
    duplicate=st.sampled_from([0.0, 0.1]),
    snapshot_threshold=st.sampled_from([None, 3]),
    pre_vote=st.booleans(),
    check_quorum=st.booleans(),
    reconfigure=st.booleans(),
)
@example(  # a learner healed 421 entries behind (``calm_rounds``)
    seed=3857,
    nodes=3,
    loss=0.3,
    duplicate=0.1,
    snapshot_threshold=None,
    pre_vote=True,
    check_quorum=False,
    reconfigure=True,
)
def test_safety_and_convergence_under_random_schedules(
    seed: int,
    nodes: int,
    loss: float,
    duplicate: float,
    snapshot_threshold: int | None,
    pre_vote: bool,
    check_quorum: bool,
    reconfigure: bool,
) -> None:
    schedule = Schedule(
        seed=seed,
        nodes=nodes,
        loss=loss,
        duplicate=duplicate,
        snapshot_threshold=snapshot_threshold,
        pre_vote=pre_vote,
        check_quorum=check_quorum,
        reconfigure=reconfigure,
    )
    cluster = run(schedule)
    leader = cluster.leader()
    if schedule.live:
        assert leader is not None
        assert all(cluster.applied[n] == cluster.applied[leader] for n in members(cluster, leader))


def test_schedules_actually_exercise_the_protocol() -> None:
    """Guard against a vacuous checker: the random runs elect, commit, compact and snapshot."""
    schedule = Schedule(seed=7, nodes=5, snapshot_threshold=3)
    cluster = run(schedule)
    trace = "\n".join(cluster.trace)
    assert "BecameLeader(term=" in trace and "CompactionDue" in trace
    assert max(len(log) for log in cluster.applied.values()) >= 10
    terms = {n.term for n in cluster.nodes.values()}
    assert max(terms) >= 2, "no fault ever caused a second election"


def test_same_seed_same_run_and_different_seed_different_run() -> None:
    first, again = run(Schedule(seed=3)), run(Schedule(seed=3))
    other = run(Schedule(seed=4))
    assert first.trace == again.trace and first.applied == again.applied
    assert first.trace != other.trace


def test_a_candidate_below_a_stranded_candidates_term_learns_it_and_the_cluster_converges():
    """Found by the sweep (PreVote off, reconfiguration on): a candidate holding the newest
    log campaigned below the term of one whose stale configuration let it never win, and
    its vote requests, stale there, were ignored -- both rose one term per timeout for
    ever.  Refused with our term (§5.1), it catches up and wins."""
    schedule = Schedule(
        seed=3,
        loss=0.0,
        duplicate=0.1,
        snapshot_threshold=3,
        pre_vote=False,
        check_quorum=True,
        reconfigure=True,
    )
    assert schedule.live
    cluster = run(schedule)  # an AssertionError if it does not converge after healing
    assert cluster.leader() is not None


# ---- the checkers can fail: planted bugs --------------------------------------------


@pytest.mark.parametrize("bug", sorted(PLANTED_BUG_BUDGET))
def test_planted_bug_is_caught_within_budget(bug: str) -> None:
    bugs = PlantedBugs(**{bug: True})
    for seed in range(PLANTED_BUG_BUDGET[bug]):
        try:
            run(Schedule(seed=seed, nodes=3 + seed % 3, bugs=bugs))
        except Violation as exc:
            assert exc.prop in EXPECTED_VIOLATION[bug], str(exc)
            return
    pytest.fail(f"planted bug {bug} survived {PLANTED_BUG_BUDGET[bug]} seeds")


def test_correct_code_passes_the_seeds_that_catch_planted_bugs() -> None:
    for seed in range(max(PLANTED_BUG_BUDGET.values())):
        run(Schedule(seed=seed, nodes=3 + seed % 3))


def test_checker_flags_a_hand_made_divergence() -> None:
    cluster, checker = make_cluster(Schedule(seed=0)), RaftChecker()
    cluster.elect("r0")
    cluster.propose("r0", b"a")
    cluster.stabilize()
    checker.check(cluster.nodes, cluster.applied)
    fake = Entry(term=9, index=cluster.nodes["r1"].commit_index + 1, command=b"z")
    cluster.applied["r1"].append(fake)  # r1 "applies" an entry nobody committed
    checker.check(cluster.nodes, cluster.applied)
    cluster.propose("r0", b"b")
    cluster.stabilize()
    with pytest.raises(Violation, match="state machine safety"):
        checker.check(cluster.nodes, cluster.applied)


def test_checker_flags_two_leaders_in_one_term() -> None:
    cluster, checker = make_cluster(Schedule(seed=0)), RaftChecker()
    cluster.elect("r0")
    checker.check(cluster.nodes, cluster.applied)
    cluster.crash("r0")
    cluster.start("r0")  # restarted at the same term, as a follower
    checker.leaders[cluster.nodes["r0"].term + 1] = "r0"
    cluster.elect("r1")
    with pytest.raises(Violation, match="election safety"):
        checker.check(cluster.nodes, cluster.applied)


# ---- bad input never crashes a node (DESIGN §4.8) -----------------------------------

terms, indices = st.integers(0, 6), st.integers(0, 8)
MEMBERS = Membership(voters=("a", "b", "c"), learners=())
entries = st.builds(
    lambda t, n: tuple(Entry(term=t, index=k, command=b"x") for k in range(1, n + 1)),
    st.integers(1, 6),
    st.integers(0, 3),
)
messages = st.one_of(
    st.builds(
        RequestVote,
        term=terms,
        last_log_index=indices,
        last_log_term=terms,
        pre_vote=st.booleans(),
    ),
    st.builds(VoteResponse, term=terms, granted=st.booleans(), pre_vote=st.booleans()),
    st.builds(
        lambda t, e, c: AppendEntries(
            term=max(t, e[-1].term if e else 0),
            prev_log_index=0,
            prev_log_term=0,
            entries=e,
            leader_commit=c,
        ),
        terms,
        entries,
        indices,
    ),
    st.builds(
        AppendResponse,
        term=terms,
        success=st.booleans(),
        match_index=indices,
        hint_index=indices,
        hint_term=terms,
    ),
    st.builds(
        lambda t, i: InstallSnapshot(
            term=t,
            snapshot=Snapshot(
                index=i,
                term=t,
                membership=Membership(voters=("a", "b", "c"), learners=()),
                data=b"",
            ),
        ),
        terms,
        indices,
    ),
    st.integers(),
    st.none(),
)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(inputs=st.lists(st.tuples(st.sampled_from(["a", "b", "c", "zz"]), messages), max_size=30))
def test_any_message_sequence_is_handled_without_error(inputs: list[tuple[str, object]]) -> None:
    node = RaftNode("a", ["a", "b", "c"], [], np.random.default_rng(0))
    for sender, msg in inputs:
        ready = node.step(sender, msg)
        node.tick()
        assert node.commit_index <= node.last_index
        if not hasattr(msg, "term"):
            assert ready.messages == () and ready.entries == ()
        if node.role != "leader":
            with pytest.raises(NotLeader) as caught:
                node.propose(b"p")
            assert caught.value.leader == node.leader
