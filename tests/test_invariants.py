"""The Raft checker checks incrementally; its verdicts are those of checking all.

``RaftChecker`` skips what it checked of a node at its last check while that
still holds.  ``FullChecker`` below is the oracle: Figure 3's properties checked
over every node's whole log at every check, as the checker did before it was
incremental.  Random histories of hand-driven nodes -- appends, suffix rewrites
(some of them corrupting the log), compactions, commits that may go back,
elections that may repeat a term -- must get the same verdict from both, at the
same step.  A few hand-made histories pin the shortcuts that could hide a
violation: an entry rewritten in the middle of a log, an old entry of a leader
changed, an entry committed after a leader's first check that it lacks.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from consensus.raft import Entry
from consensus.raft_messages import Snapshot
from consensus.raft_types import Membership
from netsim.invariants import RaftChecker, Violation

MEMBERS = Membership(voters=("a", "b", "c"), learners=())


@dataclass
class FakeNode:
    """The parts of a Raft node the checker reads; its log has no gaps, as ``RaftLog``'s."""

    id: str
    role: str = "follower"
    term: int = 1
    commit_index: int = 0
    log: tuple[Entry, ...] = ()
    snapshot: Snapshot | None = None

    @property
    def last_index(self) -> int:
        return (self.snapshot.index if self.snapshot else 0) + len(self.log)


@dataclass
class FullChecker:
    """The oracle: every property over the whole of every log, at every check."""

    leaders: dict[int, str] = field(default_factory=dict)
    leader_logs: dict[tuple[str, int], dict[int, Entry]] = field(default_factory=dict)
    chain: dict[tuple[int, int], int] = field(default_factory=dict)
    committed: dict[int, tuple[Entry, int]] = field(default_factory=dict)
    commits: dict[str, int] = field(default_factory=dict)

    def check_node(self, node: FakeNode, applied: Sequence[Entry] = ()) -> None:
        if node.role == "leader" and self.leaders.setdefault(node.term, node.id) != node.id:
            raise Violation("election safety", node.id)
        self._log_matching(node)
        self._commits(node)
        if node.role == "leader":
            self._append_only(node)
            self._completeness(node)

    def forget(self, node_id: str) -> None:
        self.commits.pop(node_id, None)

    def _log_matching(self, node: FakeNode) -> None:
        snap = node.snapshot
        start = (snap.index, snap.term) if snap is not None else (0, 0)
        digest = self.chain.get(start, hash("empty log") if start == (0, 0) else None)
        if digest is None:
            return
        for e in node.log:
            digest = hash((digest, e.term, e.index, e.kind, e.command))
            if self.chain.setdefault((e.index, e.term), digest) != digest:
                raise Violation("log matching", node.id)

    def _commits(self, node: FakeNode) -> None:
        before = self.commits.get(node.id, 0)
        if node.commit_index < before:
            raise Violation("state machine safety", node.id)
        self.commits[node.id] = node.commit_index
        for e in node.log:
            if before < e.index <= node.commit_index:
                known, _ = self.committed.setdefault(e.index, (e, node.term))
                if known != e:
                    raise Violation("state machine safety", node.id)

    def _append_only(self, node: FakeNode) -> None:
        now = {e.index: e for e in node.log}
        before = self.leader_logs.get((node.id, node.term), {})
        first = node.log[0].index if node.log else node.last_index + 1
        for index, entry in before.items():
            if index >= first and now.get(index) != entry:
                raise Violation("leader append-only", node.id)
        if before and max(before) > node.last_index:
            raise Violation("leader append-only", node.id)
        self.leader_logs[(node.id, node.term)] = now

    def _completeness(self, node: FakeNode) -> None:
        have = {e.index: e for e in node.log}
        first = node.log[0].index if node.log else node.last_index + 1
        for index, (entry, term) in self.committed.items():
            if term < node.term and index >= first and have.get(index) != entry:
                raise Violation("leader completeness", node.id)


def verdict(checker: RaftChecker | FullChecker, node: FakeNode) -> str | None:
    try:
        checker.check_node(node, ())
    except Violation as exc:
        return exc.prop
    return None


# ---- random histories ----------------------------------------------------------------

NODES = ("a", "b", "c")
commands = st.sampled_from([b"x", b"y"])
terms = st.integers(1, 3)
steps = st.one_of(
    st.tuples(st.just("append"), st.sampled_from(NODES), terms, commands, st.integers(1, 3)),
    st.tuples(st.just("rewrite"), st.sampled_from(NODES), terms, commands, st.integers(0, 6)),
    st.tuples(st.just("compact"), st.sampled_from(NODES), st.integers(0, 6)),
    st.tuples(st.just("commit"), st.sampled_from(NODES), st.integers(0, 8)),
    st.tuples(st.just("lead"), st.sampled_from(NODES), terms),
    st.tuples(st.just("follow"), st.sampled_from(NODES), terms),
    st.tuples(st.just("copy"), st.sampled_from(NODES), st.sampled_from(NODES)),
    st.tuples(st.just("crash"), st.sampled_from(NODES)),
    st.tuples(st.just("check"), st.sampled_from(NODES)),
)


def entries_from(first: int, term: int, command: bytes, count: int) -> tuple[Entry, ...]:
    return tuple(Entry(term=term, index=first + k, command=command) for k in range(count))


def step(nodes: dict[str, FakeNode], op: tuple[object, ...]) -> str:
    """Apply one step to the fake cluster; the node it touched."""
    kind, name = op[0], str(op[1])
    node = nodes[name]
    offset = node.snapshot.index if node.snapshot else 0
    if kind == "append":
        _, _, term, command, count = op
        node.log += entries_from(node.last_index + 1, int(term), bytes(command), int(count))  # type: ignore[call-overload]
    elif kind == "rewrite":  # keep a prefix, then new entries (fresh objects, maybe equal)
        _, _, term, command, keep = op
        keep = min(int(keep), len(node.log))  # type: ignore[call-overload]
        fresh = entries_from(offset + keep + 1, int(term), bytes(command), len(node.log) - keep + 1)  # type: ignore[call-overload]
        node.log = node.log[:keep] + fresh
    elif kind == "compact" and node.log:
        upto = min(int(op[2]), len(node.log))  # type: ignore[call-overload]
        if upto:
            last = node.log[upto - 1]
            node.snapshot = Snapshot(index=last.index, term=last.term, membership=MEMBERS, data=b"")
            node.log = node.log[upto:]
    elif kind == "commit":
        node.commit_index = min(int(op[2]), node.last_index)  # type: ignore[call-overload]
    elif kind in ("lead", "follow"):
        node.role = "leader" if kind == "lead" else "follower"
        node.term = max(node.term, int(op[2]))  # type: ignore[call-overload]
    elif kind == "copy":  # a follower takes another node's whole log (replication)
        source = nodes[str(op[2])]
        node.log, node.snapshot = source.log, source.snapshot
    elif kind == "crash":
        nodes[name] = FakeNode(name, log=node.log, snapshot=node.snapshot, term=node.term)
    return name


@settings(max_examples=300, deadline=None)
@given(st.lists(steps, min_size=1, max_size=40))
def test_incremental_checker_agrees_with_checking_everything(ops: list[tuple[object, ...]]) -> None:
    nodes = {name: FakeNode(name) for name in NODES}
    fast, full = RaftChecker(), FullChecker()
    for n, op in enumerate(ops):
        name = step(nodes, op)
        if op[0] == "crash":
            fast.forget(name)
            full.forget(name)
        node = replace(nodes[name])  # what one check sees: a fixed copy
        got, want = verdict(fast, node), verdict(full, node)
        assert got == want, f"step {n} {op}: incremental {got!r}, full {want!r}"
        if want is not None:
            return


def test_random_histories_reach_every_verdict() -> None:
    """The history generator is not vacuous: it reaches each property's violation."""
    seen: set[str | None] = set()
    rng = random.Random(7)
    for _ in range(400):
        ops = _draw(rng)
        nodes = {name: FakeNode(name) for name in NODES}
        full = FullChecker()
        for op in ops:
            name = step(nodes, op)
            if op[0] == "crash":
                full.forget(name)
            result = verdict(full, replace(nodes[name]))
            if result is not None:
                seen.add(result)
                break
        else:
            seen.add(None)
    assert seen == {
        None,
        "election safety",
        "log matching",
        "state machine safety",
        "leader append-only",
        "leader completeness",
    }


KINDS = ("append", "rewrite", "compact", "commit", "lead", "follow", "copy", "crash")


def _draw(rng: random.Random) -> list[tuple[object, ...]]:
    """A random history of the kinds ``steps`` draws (plain ``random``: a fixed seed,
    no shrinking needed to show the generator's reach)."""
    ops: list[tuple[object, ...]] = []
    for _ in range(rng.randint(1, 40)):
        name = rng.choice(NODES)
        kind = rng.choice(KINDS)
        term, command = rng.randint(1, 3), rng.choice([b"x", b"y"])
        ops.append(
            {
                "append": (kind, name, term, command, rng.randint(1, 3)),
                "rewrite": (kind, name, term, command, rng.randint(0, 6)),
                "compact": (kind, name, rng.randint(0, 6)),
                "commit": (kind, name, rng.randint(0, 8)),
                "lead": (kind, name, term),
                "follow": (kind, name, term),
                "copy": (kind, name, rng.choice(NODES)),
                "crash": (kind, name),
            }[kind]
        )
    return ops


# ---- the shortcuts that could hide a violation -------------------------------------------


def test_an_entry_rewritten_in_the_middle_of_a_checked_log_breaks_log_matching() -> None:
    checker = RaftChecker()
    a = FakeNode("a", log=entries_from(1, 1, b"x", 3))
    checker.check_node(a, ())
    middle = Entry(term=1, index=2, command=b"y")  # same index and term, other command
    a.log = (a.log[0], middle, a.log[2])
    with pytest.raises(Violation, match="log matching"):
        checker.check_node(a, ())


def test_a_leader_that_changes_an_old_entry_breaks_append_only() -> None:
    checker = RaftChecker()
    leader = FakeNode("a", role="leader", term=2, log=entries_from(1, 2, b"x", 3))
    checker.check_node(leader, ())
    checker.check_node(leader, ())  # checked twice unchanged: its memo is in place
    leader.log = (*leader.log[:2], Entry(term=3, index=3, command=b"x"))  # (3, 3) is new
    with pytest.raises(Violation, match="leader append-only"):
        checker.check_node(leader, ())


def test_an_entry_committed_after_a_leaders_first_check_must_be_in_its_log() -> None:
    checker = RaftChecker()
    leader = FakeNode("b", role="leader", term=3, log=entries_from(1, 1, b"x", 1))
    old = FakeNode("a", term=2, commit_index=1, log=leader.log)
    checker.check_node(old, ())  # entry 1 commits, reported at term 2
    checker.check_node(leader, ())  # the leader holds it: complete so far
    old.log += entries_from(2, 2, b"y", 1)
    old.commit_index = 2  # then a's term-2 entry 2 commits, which the leader lacks
    checker.check_node(old, ())
    with pytest.raises(Violation, match="leader completeness"):
        checker.check_node(leader, ())
