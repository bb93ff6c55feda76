"""The leader's bookkeeping of its peers: nextIndex/matchIndex, CheckQuorum, what to send.

Theory of operation
-------------------
A leader keeps one ``Progress`` per peer (voters and learners): ``match``, the
highest index known replicated there, and ``next``, the first index to send
(paper Figure 2, "volatile state on leaders").  ``Tracker`` turns that into
decisions: which AppendEntries or InstallSnapshot to send a peer (§5.3, §7),
the highest index a quorum of voters stores (commit candidate, §5.3), and
whether a quorum was heard from during the last election timeout (CheckQuorum,
thesis §6.2).  Flow control is deliberately simple: a peer has at most one
unacknowledged append outside heartbeats (``inflight``); a heartbeat resends
from ``next``, which also repairs losses -- while an append is unacknowledged,
only every ``resend_every``-th heartbeat does (the others are skipped), since
an append of up to ``max_entries_per_msg`` entries resent on every heartbeat
to a slow peer is most of a large fleet's replication traffic.  A snapshot is
resent at most once per CheckQuorum round.

Invariants: ``match < next``; ``match`` never decreases while one leader term
lasts; only voters count toward a quorum (learners never do).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from consensus.raft_log import RaftLog
from consensus.raft_messages import AppendEntries, InstallSnapshot, RaftMessage


@dataclass
class Progress:
    """The leader's view of one peer (Figure 2 nextIndex/matchIndex)."""

    next: int
    match: int = 0
    active: bool = True  # heard from in the current CheckQuorum round
    inflight: bool = False  # an append/snapshot is unacknowledged: only heartbeats resend
    sent_commit: int = 0  # the leader_commit of the last append sent
    skipped: int = 0  # heartbeats skipped while the current append is unacknowledged


class Tracker:
    """All peers' ``Progress``, kept in sync with the membership."""

    def __init__(self) -> None:
        self.peers: dict[str, Progress] = {}

    def sync(self, peers: Sequence[str], last_index: int) -> None:
        """Keep known peers' progress; new peers start probing at ``last_index + 1``."""
        old = self.peers
        self.peers = {p: old.get(p) or Progress(next=last_index + 1) for p in sorted(peers)}

    def quorum_match(self, voters: Sequence[str], leader: str, leader_last: int) -> int:
        """The highest index stored by a majority of ``voters`` (the leader counts its log)."""
        matches = [leader_last if v == leader else self._match(v) for v in voters]
        return sorted(matches, reverse=True)[len(voters) // 2]

    def close_round(self, voters: Sequence[str], leader: str) -> bool:
        """End a CheckQuorum round: was a majority of voters heard from?  Start a new one."""
        heard = [v == leader or (v in self.peers and self.peers[v].active) for v in voters]
        for pr in self.peers.values():
            pr.active = pr.inflight = False
        return heard.count(True) > len(voters) // 2

    def acknowledged(self, peer: str, match_index: int, commit: int) -> str:
        """Record a success; return the urgency of what to send next (see next_message)."""
        pr = self.peers[peer]
        pr.match = max(pr.match, match_index)
        pr.next = max(pr.next, pr.match + 1)
        return "commit" if pr.sent_commit < commit else "data"

    def rejected(self, peer: str, rejected_index: int, conflict_index: int) -> bool:
        """§5.3 log repair: back ``next`` off, past a whole conflicting term at once.

        False when the rejection answers an older probe and must be ignored.
        """
        pr = self.peers[peer]
        if rejected_index != pr.next - 1:
            return False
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
    ) -> RaftMessage | None:
        """What to send ``peer`` now, if anything; marks it in flight.

        ``urgency``: "data" sends only new entries; "commit" may send an empty
        append to carry a new commit index; "heartbeat" always sends, even when
        an append is in flight (retransmission).
        """
        pr = self.peers[peer]
        prev_term = log.term_at(pr.next - 1)
        if prev_term is None:  # §7: the entries it needs are compacted away
            if pr.inflight or log.snapshot is None:
                return None
            pr.inflight = True
            return InstallSnapshot(term=term, snapshot=log.snapshot)
        if pr.inflight and urgency != "heartbeat":
            return None
        if pr.inflight:  # a heartbeat while unacknowledged: a retransmission, now and then
            pr.skipped += 1
            if pr.skipped < resend_every:
                return None
        pr.skipped = 0
        entries = log.slice(pr.next, min(log.last_index, pr.next - 1 + limit))
        if not entries and urgency == "data":
            return None
        pr.inflight = pr.inflight or bool(entries)
        pr.sent_commit = commit
        return AppendEntries(
            term=term,
            prev_log_index=pr.next - 1,
            prev_log_term=prev_term,
            entries=entries,
            leader_commit=commit,
        )

    def _match(self, peer: str) -> int:
        pr = self.peers.get(peer)
        return pr.match if pr is not None else 0
