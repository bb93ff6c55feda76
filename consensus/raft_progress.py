"""The leader's bookkeeping of its peers: nextIndex/matchIndex, CheckQuorum, what to send.

Theory of operation
-------------------
A leader keeps one ``Progress`` per peer (voters and learners): ``match``, the
highest index known replicated there, and ``next``, the first index to send
(paper Figure 2, "volatile state on leaders").  ``Tracker`` turns that into
decisions: which AppendEntries or InstallSnapshot to send a peer (§5.3, §7),
the highest index a quorum of voters stores (commit candidate, §5.3), and
whether a quorum was heard from during the last election timeout (CheckQuorum,
thesis §6.2).

Flow control is etcd's two states.  A peer starts in *probe*: at most one
unacknowledged append (``inflight``), sent from ``next``, which stays put until
the answer -- the search for where the logs agree (§5.3) sends one guess at a
time.  A voter's first success moves it to *replicate*: the logs agree up to
``match``, so each append advances ``next`` past what it carries at once
(optimistically) and up to ``max_inflight`` appends may be unacknowledged,
each remembered by its last index and freed by an acknowledgement that reaches
it.  A commit that advances is sent to a replicating voter at once, as an
empty append from ``next``, whatever is in flight.  A loss shows up as a
rejection (the next append or heartbeat names an index the follower lacks),
which sends the peer back to probe from ``match + 1``; a rejection at or below
``match`` answers an older append and is ignored.

Learners always probe: one append at a time, so entries proposed while one is
unacknowledged wait and leave together with the answer, and a new commit
reaches a learner with its acknowledgement's reply -- unless the leader asks
for a ``commit_notice``, an empty append from the one in flight that tells the
commit at once and holds nothing (``RaftNode.notify_commit``: the ledger asks
for one for each robot whose claim just committed, the one robot waiting on
it).  The split is where the time goes: a commit waits for a quorum of voters,
so a voter's round trip spent waiting on an earlier append delays every claim
behind it, while learners never count and, being most of a large fleet, would
multiply the leader's sends (measured: pipelining every peer doubled a 20-robot batch's
appends, and on two shared cores made its claims slower, not faster).

In probe, a heartbeat resends the unacknowledged append, though only every
``resend_every``-th one (the others are skipped), since an append of up to
``max_entries_per_msg`` entries resent on every heartbeat to a slow peer is
most of a large fleet's replication traffic; in replicate a heartbeat carries
what the window allows and the commit.  A snapshot is resent at most once per
CheckQuorum round, whose end frees every window (a lost append must not stall
a peer for good).

Invariants: ``match < next``; ``match`` never decreases while one leader term
lasts; only voters count toward a quorum (learners never do).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from consensus.raft_log import RaftLog
from consensus.raft_messages import AppendEntries, InstallSnapshot, RaftMessage


@dataclass
class Progress:
    """The leader's view of one peer (Figure 2 nextIndex/matchIndex)."""

    next: int
    match: int = 0
    active: bool = True  # heard from in the current CheckQuorum round
    voter: bool = True  # may replicate (pipelined); a learner always probes
    replicating: bool = False  # etcd's StateReplicate (else StateProbe): see module doc
    inflight: list[int] = field(default_factory=list)  # last index of each unacked append
    sent_commit: int = 0  # the leader_commit of the last append sent
    skipped: int = 0  # probe: heartbeats skipped while the append is unacknowledged


class Tracker:
    """All peers' ``Progress``, kept in sync with the membership."""

    def __init__(self) -> None:
        self.peers: dict[str, Progress] = {}

    def sync(self, peers: Sequence[str], last_index: int, voters: Sequence[str]) -> None:
        """Keep known peers' progress; new peers start probing at ``last_index + 1``.
        A peer that is no longer a voter goes back to probing from where it is."""
        old = self.peers
        self.peers = {p: old.get(p) or Progress(next=last_index + 1) for p in sorted(peers)}
        for peer, pr in self.peers.items():
            pr.voter = peer in voters
            if pr.replicating and not pr.voter:
                pr.replicating, pr.inflight = False, []

    def quorum_match(self, voters: Sequence[str], leader: str, leader_last: int) -> int:
        """The highest index stored by a majority of ``voters`` (the leader counts its log)."""
        matches = [leader_last if v == leader else self._match(v) for v in voters]
        return sorted(matches, reverse=True)[len(voters) // 2]

    def close_round(self, voters: Sequence[str], leader: str) -> bool:
        """End a CheckQuorum round: was a majority of voters heard from?  Start a new one."""
        heard = [v == leader or (v in self.peers and self.peers[v].active) for v in voters]
        for pr in self.peers.values():
            pr.active, pr.inflight = False, []
        return heard.count(True) > len(voters) // 2

    def acknowledged(self, peer: str, match_index: int, commit: int) -> str:
        """Record a success; return the urgency of what to send next (see next_message).
        It frees the appends it reaches; the first one in probe starts a voter replicating."""
        pr = self.peers[peer]
        pr.match = max(pr.match, match_index)
        pr.next = max(pr.next, pr.match + 1)
        if pr.replicating:
            pr.inflight = [last for last in pr.inflight if last > pr.match]
        else:
            pr.replicating, pr.inflight = pr.voter, []
        return "commit" if pr.sent_commit < commit else "data"

    def rejected(self, peer: str, rejected_index: int, conflict_index: int) -> bool:
        """§5.3 log repair: back ``next`` off, past a whole conflicting term at once,
        and probe from there.  False when the rejection answers an older append and
        must be ignored: in replicate, one at or below ``match``; in probe, one that is
        not about the current guess (whose answer is still awaited, or was lost)."""
        pr = self.peers[peer]
        stale = rejected_index <= pr.match if pr.replicating else rejected_index != pr.next - 1
        if not pr.replicating:
            pr.inflight = []  # probe: any answer ends the wait, as a heartbeat's would
        if stale:
            return False
        pr.replicating, pr.inflight = False, []
        pr.next = max(min(rejected_index, conflict_index + 1), pr.match + 1)
        return True

    def next_message(
        self,
        peer: str,
        log: RaftLog,
        term: int,
        commit: int,
        limit: int,
        urgency: str,
        resend_every: int = 1,
        max_inflight: int = 1,
    ) -> RaftMessage | None:
        """What to send ``peer`` now, if anything; records what it puts in flight.

        ``urgency``: "data" sends only new entries; "commit" may send an empty
        append to carry a new commit index; "heartbeat" always sends, in probe
        resending the unacknowledged append (every ``resend_every``-th time).
        """
        pr = self.peers[peer]
        prev_term = log.term_at(pr.next - 1)
        if prev_term is None:  # §7: the entries it needs are compacted away
            if pr.inflight or log.snapshot is None:
                return None
            pr.replicating, pr.inflight = False, [log.snapshot.index]
            return InstallSnapshot(term=term, snapshot=log.snapshot)
        if pr.replicating:
            room = len(pr.inflight) < max_inflight
            if not room and urgency == "data":
                return None
        else:
            room = True
            if pr.inflight and urgency != "heartbeat":
                return None
            if pr.inflight:  # a heartbeat while unacknowledged: a retransmission, now and then
                pr.skipped += 1
                if pr.skipped < resend_every:
                    return None
            pr.skipped = 0
        entries = log.slice(pr.next, min(log.last_index, pr.next - 1 + limit)) if room else ()
        if not entries and urgency == "data":
            return None
        msg = AppendEntries(
            term=term,
            prev_log_index=pr.next - 1,
            prev_log_term=prev_term,
            entries=entries,
            leader_commit=commit,
        )
        pr.sent_commit = commit
        if entries:
            last = entries[-1].index
            pr.inflight = [*pr.inflight, last] if pr.replicating else [last]
            if pr.replicating:
                pr.next = last + 1
        return msg

    def commit_notice(
        self, peer: str, log: RaftLog, term: int, commit: int
    ) -> AppendEntries | None:
        """An empty append that tells ``peer`` the commit index now, if it has not been
        told: from the last append in flight (the peer has most likely stored it; if
        not, it refuses and the refusal is stale), else from ``next``.  It carries no
        entries, so it puts nothing in flight."""
        pr = self.peers.get(peer)
        if pr is None or pr.sent_commit >= commit:
            return None
        prev = pr.inflight[-1] if pr.inflight else pr.next - 1
        prev_term = log.term_at(prev)
        if prev_term is None:
            return None
        pr.sent_commit = commit
        return AppendEntries(
            term=term,
            prev_log_index=prev,
            prev_log_term=prev_term,
            entries=(),
            leader_commit=commit,
        )

    def _match(self, peer: str) -> int:
        pr = self.peers.get(peer)
        return pr.match if pr is not None else 0
