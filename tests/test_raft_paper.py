"""Raft rules, one paper section at a time, as tables (after etcd's raft_paper_test.go).

Sections cite Ongaro & Ousterhout, "In Search of an Understandable Consensus
Algorithm" (USENIX ATC 2014) as §N, and Ongaro's PhD thesis "Consensus:
Bridging Theory and Practice" (2014) as "thesis §N".  Each test drives one
``RaftNode`` by hand (or a small ``Cluster``) and asserts what the rule says.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from consensus.errors import UsageError
from consensus.raft import (
    BecameLeader,
    Entry,
    HardState,
    LostLeadership,
    Membership,
    MembershipChange,
    NotLeader,
    PersistentState,
    RaftConfig,
    RaftNode,
    Ready,
)
from consensus.raft_messages import (
    AppendEntries,
    AppendResponse,
    InstallSnapshot,
    RaftMessage,
    RequestVote,
    Snapshot,
    VoteResponse,
    encode_membership,
)
from tests.raft_harness import Cluster

THREE = ("1", "2", "3")


def entries(*terms: int, start: int = 1) -> tuple[Entry, ...]:
    return tuple(
        Entry(term=t, index=start + k, command=f"{t}.{start + k}".encode())
        for k, t in enumerate(terms)
    )


def node(
    node_id: str = "1",
    voters: Sequence[str] = THREE,
    learners: Sequence[str] = (),
    term: int = 0,
    vote: str | None = None,
    log: tuple[Entry, ...] = (),
    commit: int = 0,
    seed: int = 0,
    **config: object,
) -> RaftNode:
    restore = PersistentState(HardState(term=term, vote=vote, commit=commit), log)
    rng = np.random.default_rng(seed)
    return RaftNode(node_id, voters, learners, rng, RaftConfig(**config), restore)  # type: ignore[arg-type]


def win(n: RaftNode) -> RaftNode:
    """Grant every (pre-)vote ``n`` asks for until it leads."""
    n.campaign()
    for peer in [v for v in n.voters if v != n.id]:
        if n.role == "pre_candidate":
            n.step(peer, VoteResponse(term=n.term + 1, granted=True, pre_vote=True))
        if n.role == "candidate":
            n.step(peer, VoteResponse(term=n.term, granted=True, pre_vote=False))
    assert n.role == "leader"
    return n


def sent(ready: Ready, kind: type[RaftMessage]) -> list[tuple[str, RaftMessage]]:
    return [(s.to, s.msg) for s in ready.messages if isinstance(s.msg, kind)]


def ack(n: RaftNode, peer: str, match: int) -> Ready:
    return n.step(peer, AppendResponse(term=n.term, success=True, match_index=match))


def app(
    term: int, prev: tuple[int, int], new: tuple[Entry, ...] = (), commit: int = 0
) -> AppendEntries:
    return AppendEntries(
        term=term, prev_log_index=prev[1], prev_log_term=prev[0], entries=new, leader_commit=commit
    )


# ---- §5.1: terms ------------------------------------------------------------------------


def to_role(n: RaftNode, role: str) -> RaftNode:
    if role == "leader":
        return win(n)
    if role in ("candidate", "pre_candidate"):
        n.campaign()
    assert n.role == role
    return n


@pytest.mark.parametrize("role", ["follower", "pre_candidate", "candidate", "leader"])
@pytest.mark.parametrize(
    "msg, leader, vote",
    [
        (app(5, (0, 0)), "2", None),
        (RequestVote(term=5, last_log_index=9, last_log_term=4, pre_vote=False), None, "2"),
        (AppendResponse(term=5, success=False, match_index=0), None, None),
        (VoteResponse(term=5, granted=False, pre_vote=False), None, None),
    ],
)
def test_higher_term_makes_any_role_a_follower_of_that_term(
    role: str, msg: RaftMessage, leader: str | None, vote: str | None
) -> None:
    """§5.1: "If RPC request or response contains term T > currentTerm: set currentTerm = T,
    convert to follower" (the vote of the old term is forgotten)."""
    n = to_role(node(term=1, pre_vote=role == "pre_candidate", check_quorum=False), role)
    n.step("2", msg)
    assert (n.role, n.term, n.leader, n.vote) == ("follower", 5, leader, vote)


@pytest.mark.parametrize(
    "msg, reply",
    [
        (app(1, (0, 0)), AppendResponse(term=2, success=False, match_index=0)),
        (
            RequestVote(term=1, last_log_index=9, last_log_term=1, pre_vote=False),
            VoteResponse(term=2, granted=False, pre_vote=False),
        ),
        (
            RequestVote(term=1, last_log_index=9, last_log_term=1, pre_vote=True),
            VoteResponse(term=2, granted=False, pre_vote=True),
        ),
        (VoteResponse(term=1, granted=True, pre_vote=False), None),
        (AppendResponse(term=1, success=True, match_index=0), None),
    ],
)
def test_stale_term_is_rejected_with_our_term_or_ignored(
    msg: RaftMessage, reply: RaftMessage | None
) -> None:
    """§5.1: a request with a stale term is rejected; a stale leader (etcd's rule with
    CheckQuorum/PreVote) or (pre-)candidate is told our term so that it can catch up."""
    n = node(term=2)
    ready = n.step("2", msg)
    assert [s.msg for s in ready.messages] == ([reply] if reply else [])
    assert (n.term, n.role, n.vote, n.last_index, ready.hard_state) == (
        2,
        "follower",
        None,
        0,
        None,
    )


def test_non_messages_and_messages_from_ourselves_are_ignored() -> None:
    n = node(term=1)
    for sender, msg in [("2", "not a message"), ("2", None), ("1", app(3, (0, 0)))]:
        assert n.step(sender, msg) == Ready()
    assert (n.term, n.leader, n.vote) == (1, None, None)


def test_a_non_member_cannot_count() -> None:
    """Votes count only from the candidate's voters; acks only from the leader's peers."""
    n = node(pre_vote=False)
    n.campaign()
    n.step("9", VoteResponse(term=1, granted=True, pre_vote=False))
    assert n.role == "candidate"
    win(n)
    ack(n, "9", 1)
    assert n.commit_index == 0 and "9" not in n.progress


def test_a_leader_not_yet_in_our_configuration_is_followed() -> None:
    """Thesis §4.1: servers process RPCs without consulting their configuration, so a
    lagging follower can learn the entries that made its new leader a member."""
    n = node(term=1)
    n.step("4", app(2, (0, 0), entries(2)))
    assert (n.term, n.leader, n.last_index) == (2, "4", 1)


# ---- §5.2: leader election -------------------------------------------------------------


def test_node_starts_as_follower_without_leader() -> None:
    n = node()
    assert (n.role, n.term, n.leader, n.commit_index, n.last_index) == ("follower", 0, None, 0, 0)


@pytest.mark.parametrize("pre_vote", [False, True])
def test_follower_starts_an_election_on_timeout(pre_vote: bool) -> None:
    """§5.2 (and thesis §9.6 for PreVote: ask at term+1 without changing our term)."""
    n = node(term=1, pre_vote=pre_vote, election_ticks=10)
    ready = Ready()
    for _ in range(20):
        ready = n.tick()
        if ready.messages:
            break
    requests = sent(ready, RequestVote)
    assert [to for to, _ in requests] == ["2", "3"]
    expected = RequestVote(term=2, last_log_index=0, last_log_term=0, pre_vote=pre_vote)
    assert all(msg == expected for _, msg in requests)
    if pre_vote:
        assert (n.role, n.term, n.vote) == ("pre_candidate", 1, None)
    else:
        assert (n.role, n.term, n.vote) == ("candidate", 2, "1")
        assert ready.hard_state == HardState(term=2, vote="1", commit=0)  # persisted first


def test_candidate_starts_a_new_election_on_timeout() -> None:
    """§5.2: "If election timeout elapses: start new election" (split vote)."""
    n = node(pre_vote=False)
    n.campaign()
    for _ in range(20):
        n.tick()
    assert n.role == "candidate" and n.term >= 2 and n.vote == "1"


@pytest.mark.parametrize("seed", range(30))
def test_election_timeout_is_random_in_one_to_two_timeouts(seed: int) -> None:
    """§5.2: randomized election timeouts in [T, 2T), drawn from the injected generator."""
    n = node(seed=seed, election_ticks=10, pre_vote=False)
    ticks = next(t for t in range(1, 40) if n.tick().messages)
    assert 10 <= ticks < 20


def test_election_timeouts_differ_between_seeds() -> None:
    def first_timeout(seed: int) -> int:
        n = node(seed=seed, election_ticks=10)
        return next(t for t in range(1, 40) if n.tick().messages)

    assert len({first_timeout(seed) for seed in range(30)}) >= 5


@pytest.mark.parametrize(
    "size, votes, role",
    [
        (1, {}, "leader"),
        (3, {"2": True, "3": True}, "leader"),
        (3, {"2": True}, "leader"),
        (3, {}, "candidate"),
        (5, {"2": True, "3": True, "4": True, "5": True}, "leader"),
        (5, {"2": True, "3": True}, "leader"),
        (5, {"2": True}, "candidate"),
        (5, {"2": False, "3": False}, "candidate"),
        (5, {"2": False, "3": False, "4": False}, "follower"),
        (5, {"2": True, "3": False, "4": False, "5": False}, "follower"),
    ],
)
def test_election_in_one_round(size: int, votes: dict[str, bool], role: str) -> None:
    """§5.2: a candidate wins with votes from a majority; a majority of rejections ends it."""
    n = node(voters=[str(k) for k in range(1, size + 1)], pre_vote=False)
    n.campaign()
    for peer, granted in votes.items():
        n.step(peer, VoteResponse(term=1, granted=granted, pre_vote=False))
    assert (n.role, n.term) == (role, 1)


@pytest.mark.parametrize(
    "vote, candidate, granted",
    [(None, "2", True), (None, "3", True), ("2", "2", True), ("3", "3", True),
     ("2", "3", False), ("3", "2", False)],
)  # fmt: skip
def test_one_vote_per_term_first_come_first_served(
    vote: str | None, candidate: str, granted: bool
) -> None:
    """§5.2: "each server will vote for at most one candidate in a given term"."""
    n = node(term=1, vote=vote)
    ready = n.step(
        candidate, RequestVote(term=1, last_log_index=0, last_log_term=0, pre_vote=False)
    )
    assert sent(ready, VoteResponse) == [
        (candidate, VoteResponse(term=1, granted=granted, pre_vote=False))
    ]
    assert n.vote == (candidate if granted else vote)


@pytest.mark.parametrize("term", [1, 2])
def test_candidate_falls_back_to_follower_of_a_leader(term: int) -> None:
    """§5.2: a candidate that hears AppendEntries from a leader of term >= its own follows it."""
    n = node(pre_vote=False)
    n.campaign()
    n.step("2", app(term, (0, 0)))
    assert (n.role, n.term, n.leader) == ("follower", term, "2")


def test_leader_sends_heartbeats_every_heartbeat_timeout() -> None:
    """§5.2: leaders send periodic heartbeats (empty AppendEntries) to keep authority."""
    n = win(node(heartbeat_ticks=2))
    for peer in ("2", "3"):
        ack(n, peer, 1)
    assert sent(n.tick(), AppendEntries) == []
    beats = sent(n.tick(), AppendEntries)
    assert [to for to, _ in beats] == ["2", "3"]
    assert all(m == app(1, (1, 1), (), commit=1) for _, m in beats)


# ---- §5.3: log replication -------------------------------------------------------------


def test_leader_appends_a_noop_then_replicates_proposals() -> None:
    """§5.3 (and §8: a new leader commits a blank entry of its own term)."""
    n = node()
    n.campaign()
    n.step("2", VoteResponse(term=1, granted=True, pre_vote=True))
    ready = n.step("2", VoteResponse(term=1, granted=True, pre_vote=False))
    assert BecameLeader(term=1) in ready.effects
    assert [e.kind for e in ready.entries] == ["noop"]
    ack(n, "2", 1)
    ack(n, "3", 1)
    ready = n.propose(b"x")
    new = Entry(term=1, index=2, command=b"x")
    assert ready.entries == (new,)
    assert sent(ready, AppendEntries) == [(p, app(1, (1, 1), (new,), 1)) for p in ("2", "3")]


def test_a_batch_of_proposals_shares_one_append_per_peer() -> None:
    """etcd's MsgProp with several entries: proposed one by one, the second waits for
    the first's acknowledgement (one append in flight per peer); as a batch, both go."""
    one_by_one = win(node())
    ack(one_by_one, "2", 1)
    ack(one_by_one, "3", 1)
    one_by_one.propose(b"x")
    assert sent(one_by_one.propose(b"y"), AppendEntries) == []
    n = win(node())
    ack(n, "2", 1)
    ack(n, "3", 1)
    ready = n.propose_batch((b"x", b"y"))
    new = (Entry(term=1, index=2, command=b"x"), Entry(term=1, index=3, command=b"y"))
    assert ready.entries == new
    assert sent(ready, AppendEntries) == [(p, app(1, (1, 1), new, 1)) for p in ("2", "3")]
    assert [e.index for e in ack(n, "2", 3).committed] == [2, 3]


def test_a_batch_with_a_non_bytes_command_appends_nothing() -> None:
    n = win(node())
    with pytest.raises(UsageError, match="expected bytes"):
        n.propose_batch((b"x", "y"))  # type: ignore[arg-type]
    assert n.last_index == 1
    assert n.propose_batch(()).entries == ()


@pytest.mark.parametrize(
    "size, acks, committed",
    [(1, 0, True), (3, 0, False), (3, 1, True), (3, 2, True), (4, 1, False), (4, 2, True),
     (5, 1, False), (5, 2, True), (5, 4, True)],
)  # fmt: skip
def test_leader_commits_once_a_majority_stores_the_entry(
    size: int, acks: int, committed: bool
) -> None:
    """§5.3: an entry is committed once the leader has replicated it on a majority."""
    n = win(node(voters=[str(k) for k in range(1, size + 1)]))
    for peer in [str(k) for k in range(2, 2 + acks)]:
        ack(n, peer, 1)
    assert n.commit_index == (1 if committed else 0)


def test_committing_an_entry_commits_all_preceding_entries() -> None:
    """§5.3: "This also commits all preceding entries in the leader's log"."""
    n = win(node(term=1, log=entries(1, 1)))
    ready = ack(n, "2", 3)
    assert [e.index for e in ready.committed] == [1, 2, 3] and n.commit_index == 3


@pytest.mark.parametrize("leader_commit, commit", [(0, 0), (1, 1), (2, 2), (9, 2)])
def test_follower_commits_up_to_the_leader_commit(leader_commit: int, commit: int) -> None:
    """§5.3 / Figure 2: commitIndex = min(leaderCommit, index of last new entry)."""
    n = node(term=1)
    ready = n.step("2", app(1, (0, 0), entries(1, 1), leader_commit))
    assert n.commit_index == commit
    assert [e.index for e in ready.committed] == list(range(1, commit + 1))


@pytest.mark.parametrize(
    "prev, reply",
    [
        ((0, 0), AppendResponse(term=3, success=True, match_index=1)),  # below commit
        ((1, 1), AppendResponse(term=3, success=True, match_index=1)),
        ((2, 2), AppendResponse(term=3, success=True, match_index=2)),
        ((1, 2), AppendResponse(term=3, success=False, match_index=2, hint_index=1, hint_term=1)),
        ((3, 3), AppendResponse(term=3, success=False, match_index=3, hint_index=2, hint_term=2)),
    ],
)
def test_follower_consistency_check(prev: tuple[int, int], reply: AppendResponse) -> None:
    """§5.3: reject unless the log holds prev_log_index with prev_log_term; the rejection
    hints where the terms agree so the leader can skip a conflicting term at once."""
    n = node(term=3, log=entries(1, 2), commit=1)
    assert [s.msg for s in n.step("2", app(3, prev)).messages] == [reply]


@pytest.mark.parametrize(
    "prev, new, log",
    [
        ((2, 2), entries(3, start=3), (1, 2, 3)),
        ((1, 1), entries(3, 4, start=2), (1, 3, 4)),
        ((0, 0), entries(1), (1, 2)),
        ((0, 0), entries(3), (3,)),
    ],
)
def test_follower_appends_and_overwrites_conflicts(
    prev: tuple[int, int], new: tuple[Entry, ...], log: tuple[int, ...]
) -> None:
    """§5.3 Figure 2 rules 3-4: delete a conflicting entry and all that follow; append new
    entries not already in the log.  Ready.entries is exactly what storage must rewrite."""
    n = node(term=2, log=entries(1, 2))
    ready = n.step("2", app(4, prev, new))
    assert tuple(e.term for e in n.log) == log
    written = [e for e in n.log if e not in entries(1, 2)]
    assert list(ready.entries) == written


FIGURE_7_LEADER = (1, 1, 1, 4, 4, 5, 5, 6, 6, 6)
FIGURE_7_FOLLOWERS = {
    "a": (1, 1, 1, 4, 4, 5, 5, 6, 6),
    "b": (1, 1, 1, 4),
    "c": (1, 1, 1, 4, 4, 5, 5, 6, 6, 6, 6),
    "d": (1, 1, 1, 4, 4, 5, 5, 6, 6, 6, 7, 7),
    "e": (1, 1, 1, 4, 4, 4, 4),
    "f": (1, 1, 1, 2, 2, 2, 3, 3, 3, 3, 3),
}


@pytest.mark.parametrize("case", sorted(FIGURE_7_FOLLOWERS))
def test_leader_brings_figure_7_followers_in_line(case: str) -> None:
    """§5.3 Figure 7: whatever the follower's log, the leader's log wins, and the conflict
    hint repairs it in at most two rejected round trips."""
    cluster = Cluster(THREE)
    logs = {"1": FIGURE_7_LEADER, "2": FIGURE_7_FOLLOWERS[case], "3": FIGURE_7_LEADER}
    for node_id, terms in logs.items():
        cluster.storage[node_id].hard_state = HardState(term=7, vote=None, commit=0)
        cluster.storage[node_id].entries = list(entries(*terms))
        cluster.start(node_id)
    cluster.campaign("1")
    delivered = cluster.stabilize()
    assert cluster.nodes["1"].role == "leader" and cluster.nodes["1"].term == 8
    assert cluster.nodes["2"].log == cluster.nodes["1"].log
    assert [e.term for e in cluster.nodes["2"].log] == [*FIGURE_7_LEADER, 8]
    rejections = [m for s, _, m in delivered if s == "2" and isinstance(m, AppendResponse)]
    assert sum(not m.success for m in rejections) <= 2


# ---- §5.4: safety ----------------------------------------------------------------------


def test_vote_request_carries_the_last_log_entry() -> None:
    """§5.4.1: RequestVote includes the candidate's last log index and term."""
    n = node(term=2, log=entries(1, 2), pre_vote=False)
    requests = sent(n.campaign(), RequestVote)
    assert {m for _, m in requests} == {
        RequestVote(term=3, last_log_index=2, last_log_term=2, pre_vote=False)
    }


@pytest.mark.parametrize(
    "log, last, granted",
    [
        ((1,), (1, 1), True), ((1,), (1, 2), True), ((1, 1), (1, 1), False),
        ((1,), (2, 1), True), ((1,), (2, 2), True), ((1, 1), (2, 1), True),
        ((2,), (1, 1), False), ((2,), (1, 2), False), ((1, 2), (1, 1), False),
        ((1, 2), (1, 3), False), ((1, 2), (2, 2), True), ((1, 2), (2, 1), False),
    ],
)  # fmt: skip
def test_vote_only_for_an_up_to_date_log(
    log: tuple[int, ...], last: tuple[int, int], granted: bool
) -> None:
    """§5.4.1: deny the vote if our log is more up-to-date than the candidate's (compare the
    last terms; with equal terms, the longer log wins)."""
    n = node(term=2, log=entries(*log))
    msg = RequestVote(term=3, last_log_index=last[1], last_log_term=last[0], pre_vote=False)
    reply = sent(n.step("2", msg), VoteResponse)
    assert reply == [("2", VoteResponse(term=3, granted=granted, pre_vote=False))]


@pytest.mark.parametrize("acked, commit", [(1, 0), (2, 0), (3, 3)])
def test_leader_commits_only_entries_of_its_term_by_counting(acked: int, commit: int) -> None:
    """§5.4.2 (Figure 8): entries of earlier terms are never committed by counting replicas;
    they commit only when an entry of the current term does."""
    n = win(node(term=2, log=entries(1, 2)))
    assert n.term == 3
    ack(n, "2", acked)
    assert n.commit_index == commit


# ---- §7: log compaction and InstallSnapshot -------------------------------------------


def test_compaction_replaces_the_applied_prefix_by_a_snapshot() -> None:
    n = win(node(voters=["1"]))
    for k in range(3):
        n.propose(f"c{k}".encode())
    n.compact(3, b"state@3")
    snapshot = n.snapshot
    assert snapshot is not None and (snapshot.index, snapshot.term, snapshot.data) == (
        3,
        1,
        b"state@3",
    )
    assert [e.index for e in n.log] == [4] and n.last_index == 4


def test_compaction_beyond_the_applied_index_is_a_usage_error() -> None:
    n = win(node(voters=["1"]))
    with pytest.raises(UsageError, match="through_index"):
        n.compact(5, b"")


def test_follower_behind_the_compacted_log_receives_the_snapshot() -> None:
    """§7: the leader sends InstallSnapshot to a follower that needs compacted entries."""
    cluster = Cluster(THREE, config=RaftConfig(snapshot_threshold=3))
    cluster.elect("1")
    cluster.crash("3")
    for k in range(7):
        cluster.propose("1", f"c{k}".encode())
        cluster.stabilize()
    leader_snapshot = cluster.nodes["1"].snapshot
    assert leader_snapshot is not None and leader_snapshot.index >= 3
    cluster.start("3")
    delivered = []
    for _ in range(12):  # a snapshot goes out at most once per CheckQuorum round
        cluster.tick("1")
        delivered += cluster.stabilize()
    assert any(isinstance(m, InstallSnapshot) and to == "3" for _, to, m in delivered)
    assert cluster.applied["3"] == cluster.applied["1"]
    assert cluster.nodes["3"].snapshot is not None and cluster.storage["3"].snapshot is not None


def test_snapshot_at_or_below_commit_is_ignored() -> None:
    n = node(term=1, log=entries(1, 1), commit=2)
    snapshot = Snapshot(index=1, term=1, membership=Membership(voters=THREE, learners=()), data=b"")
    ready = n.step("2", InstallSnapshot(term=1, snapshot=snapshot))
    assert ready.snapshot is None and len(n.log) == 2
    assert sent(ready, AppendResponse) == [
        ("2", AppendResponse(term=1, success=True, match_index=2))
    ]


def test_snapshot_replaces_a_conflicting_log() -> None:
    n = node(term=1, log=entries(1, 1, 1))
    members = Membership(voters=THREE, learners=())
    snapshot = Snapshot(index=5, term=2, membership=members, data=b"s")
    ready = n.step("2", InstallSnapshot(term=2, snapshot=snapshot))
    assert ready.snapshot == snapshot and n.log == () and n.commit_index == 5
    assert n.last_index == 5 and ready.committed == ()


# ---- thesis §9.6 PreVote; thesis §4.2.3 and §6.2 leases and CheckQuorum ---------------


def test_isolated_prevote_node_never_raises_its_term() -> None:
    n = node(term=3)
    for _ in range(200):
        n.tick()
    assert n.term == 3 and n.role == "pre_candidate"


def test_prevote_is_denied_to_a_stale_log_without_changing_terms() -> None:
    n = node(term=2, log=entries(1, 2))
    msg = RequestVote(term=3, last_log_index=1, last_log_term=1, pre_vote=True)
    assert [s.msg for s in n.step("2", msg).messages] == [
        VoteResponse(term=2, granted=False, pre_vote=True)
    ]
    assert (n.term, n.vote) == (2, None)


def test_follower_in_lease_ignores_a_disruptive_vote_request() -> None:
    """Thesis §4.2.3: a server that heard from a leader within the minimum election timeout
    does not update its term or grant its vote."""
    n = node(term=1)
    n.step("2", app(1, (0, 0)))
    ready = n.step("3", RequestVote(term=9, last_log_index=5, last_log_term=5, pre_vote=False))
    assert ready.messages == () and (n.term, n.leader) == (1, "2")
    for _ in range(10):  # the lease lapses after election_ticks without the leader
        n.tick()
    n.step("3", RequestVote(term=9, last_log_index=5, last_log_term=5, pre_vote=False))
    assert (n.term, n.vote) == (9, "3")


@pytest.mark.parametrize("check_quorum, role", [(True, "follower"), (False, "leader")])
def test_leader_without_a_quorum_steps_down(check_quorum: bool, role: str) -> None:
    """Thesis §6.2 CheckQuorum: a leader that did not hear from a majority within an election
    timeout steps down (so a partitioned leader stops serving)."""
    n = win(node(check_quorum=check_quorum, election_ticks=10))
    for _ in range(20):
        n.tick()
    assert n.role == role


def test_leader_with_an_active_quorum_stays() -> None:
    n = win(node(election_ticks=10))
    for _ in range(40):
        n.tick()
        ack(n, "2", 1)
    assert n.role == "leader"


# ---- thesis §4: learners and membership changes ----------------------------------------


def test_learner_never_campaigns() -> None:
    n = node("4", learners=["4"])
    for _ in range(100):
        assert n.tick().messages == ()
    assert n.role == "learner" and n.campaign().messages == ()


def test_a_learners_vote_is_never_counted() -> None:
    """A candidate counts only its voters.  (A learner does answer: the candidate asked it
    because it was promoted by an entry the learner has not received -- etcd's rule.)"""
    n = node(learners=["4"], pre_vote=False)
    n.campaign()
    assert [s.to for s in n.campaign().messages] == ["2", "3"]
    n.step("4", VoteResponse(term=n.term, granted=True, pre_vote=False))
    assert n.role == "candidate"


def test_learners_get_every_nth_heartbeat_and_every_new_entry_at_once() -> None:
    """``learner_heartbeat_every``: voters hear every heartbeat, learners every n-th;
    a proposal still reaches a learner with nothing in flight immediately."""
    n = win(node(learners=["4", "5"], learner_heartbeat_every=3))
    for peer in ("2", "3", "4", "5"):
        ack(n, peer, n.last_index)
    beats = [sorted(s.to for s in n.tick().messages) for _ in range(6)]
    assert beats == [["2", "3"], ["2", "3"], ["2", "3", "4", "5"]] * 2
    for peer in ("2", "3", "4", "5"):
        ack(n, peer, n.last_index)
    assert {s.to for s in n.propose(b"x").messages} == {"2", "3", "4", "5"}


def test_a_probing_append_is_resent_on_every_nth_heartbeat_only() -> None:
    """``resend_every``: while "2" has not answered its first append (it is probing),
    heartbeats to it are skipped but every n-th, which resends the entries; "3",
    replicating, hears every heartbeat."""
    n = win(node(resend_every=3))
    ack(n, "3", n.last_index)
    n.propose(b"x")
    ack(n, "3", n.last_index)
    to_2 = [sent(n.tick(), AppendEntries) for _ in range(6)]
    resent = [[m for to, m in beat if to == "2"] for beat in to_2]
    assert [len(r) for r in resent] == [0, 0, 1, 0, 0, 1]
    assert all(m.entries and m.entries[-1].command == b"x" for r in resent for m in r)
    assert all(m.prev_log_index == 0 for r in resent for m in r)  # the probe's guess stays
    assert all(any(to == "3" for to, _ in beat) for beat in to_2)


def replicating(**config: object) -> RaftNode:
    """A leader of 1, 2, 3 whose peers have acknowledged its no-op: both replicate."""
    n = win(node(**config))
    ack(n, "2", 1)
    ack(n, "3", 1)
    return n


def appends(ready: Ready, peer: str) -> list[tuple[int, list[int], int]]:
    """The appends ``ready`` sends ``peer``: (prev_log_index, entry indices, commit)."""
    return [
        (m.prev_log_index, [e.index for e in m.entries], m.leader_commit)
        for to, m in sent(ready, AppendEntries)
        if to == peer and isinstance(m, AppendEntries)
    ]


def test_a_replicating_peer_gets_appends_pipelined_up_to_max_inflight() -> None:
    """etcd's StateReplicate: each append advances ``next`` past what it carries, so the
    next proposal goes at once, from there, until ``max_inflight`` are unacknowledged;
    an acknowledgement frees the window up to its index and the waiting entry leaves."""
    n = replicating(max_inflight=2)
    to_2 = [appends(n.propose(c), "2") for c in (b"x", b"y", b"z")]
    assert to_2 == [[(1, [2], 1)], [(2, [3], 1)], []]
    assert appends(ack(n, "2", 2), "2") == [(3, [4], 2)]


def test_a_new_commit_reaches_a_peer_with_an_append_in_flight_at_once() -> None:
    """A commit advanced by "2" goes to "3" as an empty append from its optimistic
    ``next`` without waiting for "3" to answer, so "3" can commit everything it holds."""
    n = replicating(max_inflight=1)
    n.propose(b"x")
    ready = ack(n, "2", 2)
    assert n.commit_index == 2
    assert sent(ready, AppendEntries) == [(p, app(1, (1, 2), (), commit=2)) for p in ("2", "3")]
    follower = node("3", term=1, log=(Entry(term=1, index=1, command=b""),))
    follower.step("1", app(1, (1, 1), (Entry(term=1, index=2, command=b"x"),), commit=1))
    follower.step("1", app(1, (1, 2), (), commit=2))
    assert follower.commit_index == 2


def test_a_rejection_while_replicating_probes_from_match_and_an_older_one_is_ignored() -> None:
    """A loss shows as a rejection above ``match``: back to probing from ``match + 1``,
    resending what was lost, one append at a time.  A rejection at or below ``match``
    answers an append older than the acknowledgement and changes nothing."""
    n = replicating(max_inflight=4)
    n.propose(b"x")
    n.propose(b"y")
    assert sent(nack(n, "2", rejected=1), AppendEntries) == []  # stale: 1 <= match
    assert appends(n.propose(b"z"), "2") == [(3, [4], 1)]  # still pipelined
    ready = nack(n, "2", rejected=2)  # the append of x was lost: y's was refused
    assert [to for to, _ in sent(ready, AppendEntries)] == ["2"]
    assert appends(ready, "2") == [(1, [2, 3, 4], 1)]
    assert appends(n.propose(b"w"), "2") == []  # probing: one at a time
    assert appends(ack(n, "2", 4), "2") == [(4, [5], 4)]  # replicating again: w leaves
    assert appends(n.propose(b"v"), "2") == [(5, [6], 4)]


def test_a_learner_keeps_one_append_in_flight_and_hears_a_commit_with_its_answer() -> None:
    """Learners always probe: a proposal made while a learner's append is unanswered waits
    for the answer, and so does the commit; voters "2" and "3" are pipelined meanwhile."""
    n = win(node(learners=["4"], max_inflight=4))
    for peer in ("2", "3", "4"):
        ack(n, peer, 1)
    assert [to for to, _ in sent(n.propose(b"x"), AppendEntries)] == ["2", "3", "4"]
    assert [to for to, _ in sent(n.propose(b"y"), AppendEntries)] == ["2", "3"]
    assert [to for to, _ in sent(ack(n, "2", 3), AppendEntries)] == ["2", "3"]  # the commit
    assert n.commit_index == 3
    assert appends(ack(n, "4", 2), "4") == [(2, [3], 3)]


def test_a_commit_notice_reaches_a_learner_with_an_append_in_flight_and_holds_nothing() -> None:
    """``notify_commit``: the learner "4" acknowledged entry 2 and has entry 3 in flight
    when 2 commits; the notice carries the commit from the append in flight at once,
    with no entries (nothing more in flight), and is sent once per commit index."""
    n = win(node(learners=["4"], max_inflight=4))
    for peer in ("2", "3", "4"):
        ack(n, peer, 1)
    n.propose(b"x")  # 2 goes to everyone
    ack(n, "4", 2)
    n.propose(b"y")  # 3 goes to everyone: "4" has it in flight
    ack(n, "2", 2)
    assert n.commit_index == 2
    assert appends(n.notify_commit("4"), "4") == [(3, [], 2)]
    assert appends(n.notify_commit("4"), "4") == []  # told already
    assert appends(n.propose(b"z"), "4") == []  # 3 is still in flight: 4 waits
    assert appends(ack(n, "4", 3), "4") == [(3, [4], 2)]
    assert sent(n.notify_commit("9"), AppendEntries) == []  # not a peer
    follower = node()
    assert sent(follower.notify_commit("2"), AppendEntries) == []  # not the leader


def nack(n: RaftNode, peer: str, rejected: int) -> Ready:
    """``peer`` refuses the append whose prev_log_index was ``rejected``: it holds the
    leader's log up to index 1 only."""
    reply = AppendResponse(
        term=n.term, success=False, match_index=rejected, hint_index=1, hint_term=1
    )
    return n.step(peer, reply)


def test_learner_replicates_but_does_not_count_toward_a_quorum() -> None:
    n = win(node(learners=["4"]))
    assert n.progress.keys() == {"2", "3", "4"}
    ack(n, "4", 1)
    assert n.commit_index == 0
    ack(n, "2", 1)
    assert n.commit_index == 1


@pytest.mark.parametrize(
    "op, who, replaces, voters, learners",
    [
        ("add_voter", "4", None, ("1", "2", "3", "4"), ("5",)),
        ("remove_voter", "3", None, ("1", "2"), ("5",)),
        ("add_learner", "4", None, THREE, ("4", "5")),
        ("promote_learner", "5", None, ("1", "2", "3", "5"), ()),
        ("remove_learner", "5", None, THREE, ()),
        ("replace_voter", "5", "3", ("1", "2", "3", "5"), ()),  # then remove "3"
        ("add_voter", "5", None, None, None),
        ("add_voter", "2", None, None, None),
        ("remove_voter", "5", None, None, None),
        ("promote_learner", "4", None, None, None),
        ("replace_voter", "2", "3", None, None),
    ],
)
def test_single_server_change_rules(
    op: str, who: str, replaces: str | None, voters: tuple[str, ...] | None, learners: object
) -> None:
    """Thesis §4.1: one server at a time; illegal changes are a UsageError naming the op."""
    current = Membership(voters=THREE, learners=("5",))
    change = MembershipChange(op=op, node=who, replaces=replaces)
    if voters is None:
        with pytest.raises(UsageError, match=op):
            change.apply_to(current)
    else:
        after = change.apply_to(current)
        assert (after.voters, after.learners) == (voters, learners)


def test_configuration_applies_when_appended_and_one_change_at_a_time() -> None:
    """Thesis §4.1: a server uses the latest configuration in its log, committed or not."""
    n = win(node())
    ack(n, "2", 1)
    n.propose_membership(MembershipChange(op="add_learner", node="4"))
    assert n.learners == ("4",) and "4" in n.progress and n.commit_index == 1
    with pytest.raises(UsageError, match="one change at a time"):
        n.propose_membership(MembershipChange(op="promote_learner", node="4"))
    ack(n, "2", 2)
    n.propose_membership(MembershipChange(op="promote_learner", node="4"))
    assert n.voters == ("1", "2", "3", "4")
    ack(n, "2", 3)
    assert n.commit_index == 2  # now 3 of 4 voters are needed
    ack(n, "4", 3)
    assert n.commit_index == 3


def test_no_membership_change_until_the_leader_commits_in_its_term() -> None:
    """Thesis §4.1 (and Ongaro's 2015 raft-dev erratum): a new leader may not change the
    configuration before an entry of its own term commits."""
    n = win(node())
    change = MembershipChange(op="add_learner", node="4")
    with pytest.raises(UsageError, match="one change at a time"):
        n.propose_membership(change)
    ack(n, "2", 1)
    n.propose_membership(change)
    assert n.learners == ("4",)


def test_follower_reverts_the_configuration_when_the_entry_is_overwritten() -> None:
    members = Membership(voters=("1", "2", "3", "4"), learners=())
    config = Entry(term=1, index=2, command=encode_membership(members), kind="config")
    n = node("3", term=1)
    n.step("1", app(1, (0, 0), (*entries(1), config)))
    assert n.membership == members
    n.step("2", app(2, (1, 1), entries(2, start=2)))
    assert n.membership == Membership(voters=THREE, learners=())


def test_removed_leader_steps_down_once_the_removal_commits() -> None:
    """Thesis §4.2.2: the leader manages the cluster until the entry removing it commits."""
    n = win(node())
    ack(n, "2", 1)
    n.propose_membership(MembershipChange(op="remove_voter", node="1"))
    assert n.role == "leader" and n.voters == ("2", "3")
    ack(n, "2", 2)
    assert n.role == "leader" and n.commit_index == 1  # the new majority is {2, 3}
    ready = ack(n, "3", 2)
    assert n.role == "learner" and n.commit_index == 2
    assert LostLeadership(term=1) in ready.effects


def test_replace_voter_adds_then_removes_in_two_committed_steps() -> None:
    cluster = Cluster(THREE, learners=["4"])
    cluster.elect("1")
    cluster.handle("1", cluster.nodes["1"].propose_membership(
        MembershipChange(op="replace_voter", node="4", replaces="3")
    ))  # fmt: skip
    cluster.stabilize()
    for node_id in ("1", "2", "4"):
        assert cluster.nodes[node_id].membership == Membership(voters=("1", "2", "4"), learners=())
    # The leader stops replicating to a removed server, so "3" may only know step one.
    assert cluster.nodes["3"].membership.retiring == "3"
    assert [e.kind for e in cluster.applied["1"]].count("config") == 2


# ---- the caller contract: Ready, NotLeader, restart -----------------------------------


def test_ready_reports_state_entries_and_commits_exactly_once() -> None:
    n = win(node(voters=["1"]))
    ready = n.propose(b"x")
    assert [e.command for e in ready.entries] == [b"x"] and [e.index for e in ready.committed] == [
        2
    ]
    again = n.tick()
    assert again.entries == () and again.committed == () and again.hard_state is None


def test_propose_on_a_follower_raises_not_leader_with_the_hint() -> None:
    n = node(term=1)
    n.step("2", app(1, (0, 0)))
    with pytest.raises(NotLeader) as caught:
        n.propose(b"x")
    assert caught.value.leader == "2" and isinstance(caught.value, UsageError)


def test_restart_restores_term_vote_and_log_and_redelivers_committed_entries() -> None:
    n = node(term=4, vote="2", log=entries(1, 4, 4), commit=2)
    assert (n.term, n.vote, n.last_index, n.commit_index) == (4, "2", 3, 2)
    assert [e.index for e in n.tick().committed] == [1, 2]
    ready = n.step("3", RequestVote(term=4, last_log_index=9, last_log_term=9, pre_vote=False))
    assert sent(ready, VoteResponse) == [("3", VoteResponse(term=4, granted=False, pre_vote=False))]
