"""Raft core: election with PreVote and CheckQuorum, log replication, commit, snapshots.

Theory of operation
-------------------
``RaftNode`` is a pure state machine in the style of etcd-raft.  Inputs are
``tick()`` (time, in ticks), ``step(sender, msg)`` (a message a peer sent) and
the application's ``propose`` (or ``propose_batch``: several entries, one
append) / ``propose_membership`` / ``compact``.  Every input returns a
``Ready``: persist, then send, then apply (the exact storage contract is on
``consensus.raft_types.Ready``).  No sockets, clocks or global
randomness: time is ticks, and the election timeout jitter comes from the
injected ``numpy.random.Generator``.

Roles: ``follower``, ``pre_candidate`` (thesis §9.6), ``candidate``,
``leader`` and ``learner`` (a non-voter: replicates, never votes or campaigns,
never counts in a quorum).  A follower's election timer doubles as the leader
lease: while it has heard from a leader within ``election_ticks`` it ignores
(pre-)vote requests (thesis §4.2.3), and a leader that has not heard from a
quorum within ``election_ticks`` steps down (CheckQuorum, thesis §6.2), so a
partitioned node that comes back cannot depose a healthy leader.  Membership
changes are single-server (thesis §4.1), take effect when the config entry is
appended, and one may be pending at a time; ``replace_voter`` is two steps.

The module is split by concern: ``raft_messages`` (wire messages, entries),
``raft_log`` (the log), ``raft_progress`` (the leader's per-peer view),
``raft_types`` (config, Ready, effects, membership rules), ``raft_state``
(state and observers); this module holds the transitions, one handler per
message type, named after the paper.  Import the public API from here.

Invariants kept (paper Figure 3, checked by tests/test_raft_properties.py):
election safety (one vote per term, persisted before it is sent); leader
append-only (a leader never truncates its log); log matching (the
AppendEntries consistency check, §5.3); leader completeness (votes only for
up-to-date logs, §5.4.1, and only current-term entries commit by counting,
§5.4.2); state machine safety (the commit index never decreases and each
committed entry is delivered once, in order).  Dicts and sets are iterated in
sorted order, so the same inputs and seed give the same outputs.
"""

from __future__ import annotations

from collections.abc import Sequence

from consensus.errors import UsageError
from consensus.raft_messages import (
    ENTRY_COMMAND,
    ENTRY_CONFIG,
    ENTRY_NOOP,
    AppendEntries,
    AppendResponse,
    Entry,
    InstallSnapshot,
    Membership,
    RaftMessage,
    RequestVote,
    Snapshot,
    VoteResponse,
    decode_membership,
    encode_membership,
)
from consensus.raft_state import (
    CANDIDATE,
    FOLLOWER,
    LEADER,
    LEARNER,
    PRE_CANDIDATE,
    NodeState,
    RoleState,
)
from consensus.raft_types import (
    BecameFollower,
    BecameLeader,
    CompactionDue,
    Effect,
    HardState,
    LostLeadership,
    MembershipChange,
    MembershipChanged,
    PersistentState,
    PlantedBugs,
    RaftConfig,
    Ready,
    Send,
)

__all__ = [
    "BecameFollower",
    "BecameLeader",
    "CompactionDue",
    "Effect",
    "Entry",
    "HardState",
    "LostLeadership",
    "Membership",
    "MembershipChange",
    "MembershipChanged",
    "NotLeader",
    "PersistentState",
    "PlantedBugs",
    "RaftConfig",
    "RaftNode",
    "Ready",
    "Send",
    "Snapshot",
]


class NotLeader(UsageError):
    """``propose`` on a node that is not the leader; ``leader`` is the hint (may be None)."""

    def __init__(self, node_id: str, leader: str | None) -> None:
        super().__init__(f"propose: {node_id} is not the leader (leader hint: {leader})")
        self.leader = leader


class RaftNode(NodeState):
    """One Raft replica as a pure state machine (see the module docstring)."""

    # ---- public inputs ---------------------------------------------------------------

    def tick(self) -> Ready:
        """Advance logical time by one tick."""
        if self._role == LEADER:
            self._tick_heartbeat()
        else:
            self._tick_election()
        return self._ready()

    def step(self, sender: str, msg: object) -> Ready:
        """Handle one message from ``sender``; never raises on peer input.

        Anything that is not a Raft message, or claims to come from ourselves, yields an
        empty Ready.  A stale term changes nothing (at most a reply telling our term).
        Senders are *not* filtered by membership: thesis §4.1 has servers process RPCs
        without consulting their configuration, since a lagging follower must answer a
        candidate or leader it has not heard of yet (filtering deadlocks elections after
        reconfiguration).  A non-member still cannot count: votes count only from the
        candidate's voters, acknowledgements only from the leader's peers, and PreVote
        plus the lease keep removed servers from disrupting (thesis §4.2.3).
        """
        raft_msg = _as_raft_message(msg)
        from_peer = type(sender) is str and sender != self._id
        if raft_msg is not None and from_peer and self._observe_term(sender, raft_msg):
            self._dispatch(sender, raft_msg)
        return self._ready()

    def campaign(self) -> Ready:
        """Start an election now, as if the election timeout fired (no-op if not promotable)."""
        if self._role != LEADER and self._promotable():
            self._start_election()
        return self._ready()

    def notify_commit(self, peer: str) -> Ready:
        """Leader: tell ``peer`` the commit index at once, even with an append in flight
        (``Tracker.commit_notice``) -- for a peer waiting on an entry just committed."""
        if self._role == LEADER:
            msg = self._state.progress.commit_notice(peer, self._log, self._term, self._commit)
            if msg is not None:
                self._send(peer, msg)
        return self._ready()

    def propose(self, command: bytes) -> Ready:
        """Append an application command; raises NotLeader (with the leader hint) elsewhere."""
        return self.propose_batch((command,))

    def propose_batch(self, commands: Sequence[bytes]) -> Ready:
        """Append application commands as consecutive entries, in order, and replicate
        them together (etcd's MsgProp with several entries).  Each peer has at most one
        append in flight, so commands proposed one at a time in one handler would go as
        one entry now and the rest a round trip later; as a batch they share the append.
        All or nothing: a non-bytes command raises before anything is appended."""
        self._require_leader()
        for command in commands:
            if type(command) is not bytes:
                raise UsageError(f"propose.command: expected bytes, got {type(command).__name__}")
        for command in commands:
            self._append_entry(command, ENTRY_COMMAND)
        if commands:
            self._replicate()
        return self._ready()

    def propose_membership(self, change: MembershipChange) -> Ready:
        """Append one single-server configuration change (thesis §4.1)."""
        self._require_leader()
        if self._pending_config_index > self._commit:
            raise UsageError(
                f"propose_membership: the change at index {self._pending_config_index} is not "
                "committed yet; one change at a time (thesis §4.1)"
            )
        self._append_as_leader(encode_membership(change.apply_to(self._membership)), ENTRY_CONFIG)
        return self._ready()

    def compact(self, through_index: int, state_machine_snapshot: bytes) -> None:
        """Replace the log through ``through_index`` (applied) by a snapshot (§7)."""
        if through_index > self._applied:
            raise UsageError(
                f"compact.through_index: {through_index} is beyond the applied index "
                f"{self._applied}"
            )
        term = self._log.term_at(through_index)
        if through_index <= self._log.offset or term is None:
            return
        self._log.compact(
            Snapshot(
                index=through_index,
                term=term,
                membership=self._membership_at(through_index),
                data=state_machine_snapshot,
            )
        )

    # ---- term rules (§5.1) -----------------------------------------------------------

    def _observe_term(self, sender: str, msg: RaftMessage) -> bool:
        """§5.1: a higher term makes us follow it; a lower one is stale.  True: dispatch."""
        if msg.term > self._term:
            return self._observe_higher_term(sender, msg)
        if msg.term < self._term:
            self._reply_to_stale(sender, msg)
            return False
        return True

    def _observe_higher_term(self, sender: str, msg: RaftMessage) -> bool:
        if isinstance(msg, RequestVote):
            if self._in_lease():
                return False  # thesis §4.2.3: we heard from a live leader; do not be disrupted
            if msg.pre_vote:
                return True  # thesis §9.6: a pre-vote never changes our term
        if isinstance(msg, VoteResponse) and msg.pre_vote and msg.granted:
            return True  # granted pre-votes carry our future term
        from_leader = isinstance(msg, AppendEntries | InstallSnapshot)
        self._become_follower(msg.term, sender if from_leader else None)
        return True

    def _reply_to_stale(self, sender: str, msg: RaftMessage) -> None:
        """Tell a stale leader (etcd's rule with CheckQuorum or PreVote) or any stale
        (pre-)candidate our term, so it can catch up (§5.1: the reply carries the term).
        etcd ignores a stale vote request; that can strand a candidate whose log is the
        newest below the term of one whose stale configuration lets it never win, both
        campaigning at one term per timeout (found by the Raft property sweep)."""
        tells_term = self._config.check_quorum or self._config.pre_vote
        if isinstance(msg, AppendEntries | InstallSnapshot) and tells_term:
            self._send(sender, AppendResponse(term=self._term, success=False, match_index=0))
        elif isinstance(msg, RequestVote):
            self._send(sender, VoteResponse(term=self._term, granted=False, pre_vote=msg.pre_vote))

    def _in_lease(self) -> bool:
        """Heard from a leader within the election timeout (CheckQuorum's lease)."""
        recent = self._election_elapsed < self._config.election_ticks
        return self._config.check_quorum and self._leader is not None and recent

    def _dispatch(self, sender: str, msg: RaftMessage) -> None:
        if isinstance(msg, RequestVote):
            self._handle_request_vote(sender, msg)
        elif isinstance(msg, VoteResponse):
            self._handle_vote_response(sender, msg)
        elif isinstance(msg, AppendEntries):
            self._handle_append_entries(sender, msg)
        elif isinstance(msg, AppendResponse):
            self._handle_append_response(sender, msg)
        else:
            self._handle_install_snapshot(sender, msg)

    # ---- election (§5.2, §5.4.1, thesis §9.6) ----------------------------------------

    def _tick_election(self) -> None:
        self._election_elapsed += 1
        if self._promotable() and self._election_elapsed >= self._randomized_timeout:
            self._start_election()

    def _start_election(self) -> None:
        if self._config.pre_vote:
            self._become_pre_candidate()
        else:
            self._become_candidate()

    def _become_pre_candidate(self) -> None:
        """Thesis §9.6: ask whether we could win at term+1, without changing our term."""
        self._set_role(PRE_CANDIDATE, None)
        self._request_votes(pre_vote=True)

    def _become_candidate(self) -> None:
        """§5.2: increment the term, vote for ourselves, ask every other voter."""
        self._term, self._vote = self._term + 1, self._id
        self._set_role(CANDIDATE, None)
        self._request_votes(pre_vote=False)

    def _request_votes(self, pre_vote: bool) -> None:
        self._reset_election_timer()
        self._state = RoleState(votes={self._id: True})
        request = RequestVote(
            term=self._campaign_term(),
            last_log_index=self._log.last_index,
            last_log_term=self._log.last_term,
            pre_vote=pre_vote,
        )
        for peer in self._peers(with_learners=False):
            self._send(peer, request)
        self._tally()

    def _campaign_term(self) -> int:
        return self._term + 1 if self._role == PRE_CANDIDATE else self._term

    def _handle_request_vote(self, sender: str, msg: RequestVote) -> None:
        up_to_date = self._log.is_up_to_date(msg.last_log_index, msg.last_log_term)
        grant = self._can_vote_for(sender, msg) and up_to_date
        if grant and not msg.pre_vote:
            self._vote = sender
            self._election_elapsed = 0  # §5.2: granting a vote resets the election timer
        term = msg.term if grant else self._term
        self._send(sender, VoteResponse(term=term, granted=grant, pre_vote=msg.pre_vote))

    def _can_vote_for(self, sender: str, msg: RequestVote) -> bool:
        """§5.2: at most one vote per term, first come first served.

        A learner answers too: a candidate asks only those it believes vote, so the
        learner was promoted by an entry it has not received yet (etcd's reasoning;
        refusing deadlocks elections).  A learner's vote is never counted by a node that
        knows it is a learner (``_handle_vote_response``)."""
        if self._config.planted_bugs.skip_vote_term_check:
            return True
        if msg.pre_vote and msg.term > self._term:
            return True
        return self._vote == sender or (self._vote is None and self._leader is None)

    def _handle_vote_response(self, sender: str, msg: VoteResponse) -> None:
        wanted = PRE_CANDIDATE if msg.pre_vote else CANDIDATE
        if self._role != wanted or sender not in self._membership.voters:
            return
        if msg.granted and msg.term != self._campaign_term():
            return  # a grant for an earlier campaign
        self._state.votes[sender] = msg.granted
        self._tally()

    def _tally(self) -> None:
        votes = [self._state.votes.get(v) for v in self._membership.voters]
        if votes.count(True) >= self._quorum() and self._role == PRE_CANDIDATE:
            self._become_candidate()
        elif votes.count(True) >= self._quorum():
            self._become_leader()
        elif votes.count(False) >= self._quorum():
            self._become_follower(self._term, None)

    def _become_leader(self) -> None:
        """§5.2 won; §8: append a no-op so that earlier-term entries can commit (§5.4.2)."""
        self._set_role(LEADER, self._id)
        self._heartbeat_elapsed = self._election_elapsed = 0
        self._sync_progress()
        self._effects.append(BecameLeader(term=self._term))
        # No membership change until an entry of this term commits (thesis §4.1 erratum).
        self._pending_config_index = self._log.last_index + 1
        self._append_as_leader(b"", ENTRY_NOOP)

    def _become_follower(self, term: int, leader: str | None) -> None:
        if self._role == LEADER:
            self._effects.append(LostLeadership(term=self._term))
        if term > self._term:
            self._term, self._vote = term, None
        before = (self._role, self._leader)
        self._set_role(self._follower_role(), leader)
        if before != (self._role, leader):
            self._effects.append(BecameFollower(term=self._term, leader=leader))
        self._election_elapsed = 0

    def _set_role(self, role: str, leader: str | None) -> None:
        if (role, leader) != (self._role, self._leader):
            self._state = RoleState()
            self._reset_election_timer()
        self._role, self._leader = role, leader

    # ---- leader: heartbeats, CheckQuorum, replication (§5.3) -------------------------

    def _tick_heartbeat(self) -> None:
        self._heartbeat_elapsed += 1
        self._election_elapsed += 1
        if self._election_elapsed >= self._config.election_ticks:
            self._election_elapsed = 0
            if not self._check_quorum():
                return
        if self._heartbeat_elapsed >= self._config.heartbeat_ticks:
            self._heartbeat_elapsed = 0
            self._heartbeats += 1
            to_learners = self._heartbeats % self._config.learner_heartbeat_every == 0
            skip = frozenset() if to_learners else frozenset(self._membership.learners)
            self._broadcast_append("heartbeat", skip)

    def _check_quorum(self) -> bool:
        """Thesis §6.2: step down unless a quorum was heard from in the last timeout."""
        heard = self._state.progress.close_round(self._membership.voters, self._id)
        if self._config.check_quorum and not heard:
            self._become_follower(self._term, None)
            return False
        return True

    def _append_as_leader(self, command: bytes, kind: str) -> None:
        self._append_entry(command, kind)
        self._replicate()

    def _append_entry(self, command: bytes, kind: str) -> None:
        entry = Entry(term=self._term, index=self._log.last_index + 1, command=command, kind=kind)
        self._log.append_from(entry.index, (entry,))
        self._unstable_from = min(self._unstable_from, entry.index)
        if kind == ENTRY_CONFIG:
            self._pending_config_index = entry.index
            self._apply_membership(decode_membership(command))

    def _replicate(self) -> None:
        """After appending: commit what a quorum holds (a single voter at once), send
        the new entries to every peer without an append in flight."""
        self._maybe_commit()
        self._broadcast_append()

    def _broadcast_append(self, urgency: str = "data", skip: frozenset[str] = frozenset()) -> None:
        for peer in sorted(self._state.progress.peers):
            if peer not in skip:
                self._send_append(peer, urgency)

    def _send_append(self, peer: str, urgency: str = "data") -> None:
        """Send what ``peer`` lacks from next_index on (see Tracker.next_message)."""
        config = self._config
        msg = self._state.progress.next_message(
            peer,
            self._log,
            self._term,
            self._commit,
            config.max_entries_per_msg,
            urgency,
            config.resend_every,
            config.max_inflight,
        )
        if msg is not None:
            self._send(peer, msg)

    def _handle_append_response(self, sender: str, msg: AppendResponse) -> None:
        pr = self._state.progress.peers.get(sender)
        if self._role != LEADER or pr is None:
            return
        pr.active = True
        if msg.success:
            match = min(msg.match_index, self._log.last_index)
            urgency = self._state.progress.acknowledged(sender, match, self._commit)
            if not self._maybe_commit():
                self._send_append(sender, urgency)
            return
        conflict, _ = self._log.find_conflict_by_term(msg.hint_index, msg.hint_term)
        if self._state.progress.rejected(sender, msg.match_index, conflict):
            self._send_append(sender)

    def _maybe_commit(self) -> bool:
        """§5.3, §5.4.2: commit the highest index stored by a quorum, if from this term."""
        index = self._quorum_match()
        if index <= self._commit or self._log.term_at(index) != self._term:
            return False
        self._commit = index
        self._broadcast_append("commit")
        self._after_commit()
        return True

    def _quorum_match(self) -> int:
        if self._config.planted_bugs.commit_without_quorum:
            return self._log.last_index
        voters = self._membership.voters
        return self._state.progress.quorum_match(voters, self._id, self._log.last_index)

    def _after_commit(self) -> None:
        """Finish a committed configuration change (thesis §4.2.2 and replace_voter)."""
        if self._pending_config_index > self._commit:
            return
        if self._id not in self._membership.voters:
            self._become_follower(self._term, None)  # removed leader steps down once committed
        elif self._membership.retiring is not None:
            retire = MembershipChange(op="remove_voter", node=self._membership.retiring)
            self._append_as_leader(
                encode_membership(retire.apply_to(self._membership)), ENTRY_CONFIG
            )

    # ---- follower: AppendEntries and InstallSnapshot ---------------------------------

    def _handle_append_entries(self, sender: str, msg: AppendEntries) -> None:
        self._become_follower(msg.term, sender)  # §5.2: a candidate recognises the leader
        if msg.prev_log_index < self._commit:
            self._accept_append(sender, self._commit)
        elif self._log.term_at(msg.prev_log_index) != msg.prev_log_term:
            self._reject_append(sender, msg)
        else:
            last_new = msg.prev_log_index + len(msg.entries)
            self._store_entries(msg.entries)
            self._commit = max(self._commit, min(msg.leader_commit, last_new))  # §5.3 rule 5
            self._accept_append(sender, last_new)

    def _accept_append(self, sender: str, match_index: int) -> None:
        self._send(sender, AppendResponse(term=self._term, success=True, match_index=match_index))

    def _reject_append(self, sender: str, msg: AppendEntries) -> None:
        """§5.3: the consistency check failed; hint where our log last agrees in term."""
        probe = min(msg.prev_log_index, self._log.last_index)
        hint_index, hint_term = self._log.find_conflict_by_term(probe, msg.prev_log_term)
        reply = AppendResponse(
            term=self._term,
            success=False,
            match_index=msg.prev_log_index,
            hint_index=hint_index,
            hint_term=hint_term,
        )
        self._send(sender, reply)

    def _store_entries(self, entries: Sequence[Entry]) -> None:
        """§5.3 rules 3-4: drop a conflicting suffix, append what is new."""
        conflict = self._log.find_conflict(entries)
        if conflict is None:
            return
        dropped = self._log.append_from(conflict, entries)
        self._unstable_from = min(self._unstable_from, conflict)
        if any(e.kind == ENTRY_CONFIG for e in (*dropped, *entries)):
            self._apply_membership(self._membership_at(self._log.last_index))

    def _handle_install_snapshot(self, sender: str, msg: InstallSnapshot) -> None:
        self._become_follower(msg.term, sender)
        snapshot = msg.snapshot
        if snapshot.index > self._commit:
            if self._log.term_at(snapshot.index) == snapshot.term:
                self._commit = snapshot.index  # our log already holds it: just commit
            else:
                self._restore(snapshot)
        self._accept_append(sender, self._commit)

    def _restore(self, snapshot: Snapshot) -> None:
        self._log.restore(snapshot)
        self._commit = self._applied = self._compaction_asked = snapshot.index
        self._unstable_from = snapshot.index + 1
        self._installed = snapshot
        self._apply_membership(snapshot.membership)

    # ---- membership (thesis §4) ------------------------------------------------------

    def _apply_membership(self, membership: Membership) -> None:
        """Thesis §4.1: a server uses the latest configuration in its log, committed or not."""
        if membership == self._membership:
            return
        self._membership = membership
        self._effects.append(MembershipChanged(membership.voters, membership.learners))
        if self._role == LEADER:
            self._sync_progress()
        elif self._role in (FOLLOWER, LEARNER) or not self._promotable():
            self._set_role(self._follower_role(), self._leader)

    def _sync_progress(self) -> None:
        self._state.progress.sync(self._peers(), self._log.last_index, self._membership.voters)

    # ---- helpers ---------------------------------------------------------------------

    def _require_leader(self) -> None:
        if self._role != LEADER:
            raise NotLeader(self._id, self._leader)


def _as_raft_message(msg: object) -> RaftMessage | None:
    kinds = (RequestVote, VoteResponse, AppendEntries, AppendResponse, InstallSnapshot)
    return msg if isinstance(msg, kinds) else None
