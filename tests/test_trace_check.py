"""swarm check reads on past a violation, names each once, and refuses what it cannot read.

``ExecutionChecker`` keeps its state whole through a ``Violation``, so ``check`` lists
every violation of a trace; ``swarm check`` refuses (exit 2, one line naming the file,
line, event and field) an event whose checked field is missing or of the wrong type,
and a file holding no events.
"""

from __future__ import annotations

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from consensus.errors import UsageError
from netsim.invariants import ExecutionChecker, Violation
from swarm import trace as traces
from swarm.campaign import build
from swarm.cli import main
from swarm.simulate import write_trace


def lines(tmp_path, *events, name="t.jsonl"):
    path = tmp_path / name
    path.write_text("".join((e if isinstance(e, str) else json.dumps(e)) + "\n" for e in events))
    return path


def ev(kind, t, robot, **fields):
    return {"event": kind, "robot": robot, "t": t, **fields}


def started(t, robot, task, token):
    return ev("task_started", t, robot, task=task, token=token)


def committed(t, robot, task, token):
    return ev("completion_committed", t, robot, task=task, token=token)


AN_OVERLAP_BETWEEN_TWO_COMPLETIONS = [
    committed(1.0, "r0", "t0", 1),
    started(2.0, "r0", "t1", 2),
    started(3.0, "r1", "t1", 3),
    committed(4.0, "r1", "t0", 5),
]


def test_a_violation_between_two_completions_hides_neither(tmp_path, capsys):
    assert main(["check", str(lines(tmp_path, *AN_OVERLAP_BETWEEN_TWO_COMPLETIONS))]) == 1
    out = capsys.readouterr().out
    assert "double execution: r1 started t1 (token 3)" in out
    assert "double completion: t0 completed with tokens 1 and 5" in out
    assert out.count("VIOLATION") == 2 and "2 violations" in out


def test_a_third_robot_on_a_doubly_executed_task_is_reported_naming_both():
    events = [*AN_OVERLAP_BETWEEN_TWO_COMPLETIONS, started(4.0, "r2", "t1", 4)]
    problems = traces.check(events)
    assert len(problems) == 3
    assert problems[-1] == (
        "double execution: r2 started t1 (token 4) at 4 while r0 (token 2, since 2), "
        "r1 (token 3, since 3) execute it"
    )


def test_each_violation_is_reported_once():
    """Every replica commits the second completion, and a robot already executing
    re-announces its task: neither is a new violation."""
    events = [
        committed(1.0, "r0", "t0", 1),
        *(committed(2.0 + k, r, "t0", 5) for k, r in enumerate(["r0", "r1", "r2"])),
        committed(6.0, "r1", "t0", 7),  # yet another token: another violation
        started(7.0, "r0", "t1", 2),
        started(8.0, "r1", "t1", 3),
        started(9.0, "r0", "t1", 2),
        started(9.5, "r1", "t1", 3),
    ]
    assert traces.check(events) == [
        "double completion: t0 completed with tokens 1 and 5",
        "double completion: t0 completed with tokens 1 and 7",
        "double execution: r1 started t1 (token 3) at 8 while r0 (token 2, since 7) executes it",
    ]


def test_the_checker_fed_on_past_a_violation_still_knows_what_came_before():
    """The simulator's use: ``feed`` raises at the first violation; the checker is not
    left without the completion and executions it saw."""
    checker = ExecutionChecker()
    checker.feed(AN_OVERLAP_BETWEEN_TWO_COMPLETIONS[:2])
    with pytest.raises(Violation, match="double execution"):
        checker.feed(AN_OVERLAP_BETWEEN_TWO_COMPLETIONS[2:3])
    with pytest.raises(Violation, match="tokens 1 and 5"):
        checker.feed(AN_OVERLAP_BETWEEN_TWO_COMPLETIONS[3:])
    with pytest.raises(Violation, match="while r0 .*, r1 .* execute it"):
        checker.feed([started(5.0, "r2", "t1", 4)])


def test_a_handover_after_an_overlap_is_clean():
    """Stops and ends still close executions once the checker has reported one."""
    events = [
        started(1.0, "r0", "t1", 2),
        started(2.0, "r1", "t1", 3),
        ev("fenced", 3.0, "r0", task="t1", token=2),
        ev("task_released", 4.0, "r1", task="t1", token=3),
        started(5.0, "r2", "t1", 4),
    ]
    assert [p.split(":")[0] for p in traces.check(events)] == ["double execution"]


START = '{"event": "task_started", "robot": "r0", "t": 1.0, "task": "t0", "token": 1}'
MALFORMED = {
    "task missing": (
        '{"event": "task_started", "robot": "r0", "t": 1.0}',
        "task_started.task: missing",
    ),
    "t not a number": (
        '{"event": "task_started", "robot": "r1", "t": "late", "task": "t0", "token": 2}',
        'task_started.t: expected a finite number of seconds, got "late"',
    ),
    "t not finite": (
        '{"event": "task_completed", "robot": "r1", "t": NaN, "task": "t0", "token": 2}',
        "task_completed.t: expected a finite number of seconds, got NaN",
    ),
    "t past any float": (
        '{"event": "heal", "robot": null, "t": 1' + "0" * 400 + "}",
        "heal.t: expected a finite number of seconds, got 1000",
    ),
    "entries missing": (
        '{"event": "applied_log", "robot": "r0", "t": 1.0}',
        "applied_log.entries: missing",
    ),
    "entries not pairs": (
        '{"event": "applied_log", "robot": "r0", "t": 1.0, "entries": [1, 2]}',
        "applied_log.entries: entry 0: expected an [index, term] pair of whole numbers, got 1",
    ),
    "entries not a list": (
        '{"event": "applied_log", "robot": "r0", "t": 1.0, "entries": {"1": 1}}',
        'applied_log.entries: expected a list of [index, term] pairs, got {"1": 1}',
    ),
    "task a list": (
        '{"event": "task_started", "robot": "r0", "t": 1.0, "task": ["x"], "token": 1}',
        'task_started.task: expected a string, got ["x"]',
    ),
    "token not whole": (
        '{"event": "completion_committed", "robot": "r0", "t": 1.0, "task": "t0", "token": 1.5}',
        "completion_committed.token: expected a whole number, got 1.5",
    ),
    "token a boolean": (
        '{"event": "completion_committed", "robot": "r0", "t": 1.0, "task": "t0", "token": true}',
        "completion_committed.token: expected a whole number, got true",
    ),
    "robot not a string": (
        '{"event": "fenced", "robot": 7, "t": 1.0, "task": "t0", "token": 1}',
        "fenced.robot: expected a string, got 7",
    ),
    "applied_log of nobody": (
        '{"event": "applied_log", "robot": null, "t": 1.0, "entries": []}',
        "applied_log.robot: expected a string, got null",
    ),
    "event not a string": (
        '{"event": ["x"], "robot": "r0", "t": 1.0}',
        'event: expected a string, got ["x"]',
    ),
}


@pytest.mark.parametrize("name", sorted(MALFORMED))
def test_a_malformed_event_is_refused_naming_file_line_and_field(tmp_path, capsys, name):
    line, words = MALFORMED[name]
    path = lines(tmp_path, START, "", line)  # a blank line still counts: the event is line 3
    assert main(["check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert err.startswith(f"swarm: {path}:3: {words}") and err.count("\n") == 1, err
    assert out == ""


def test_unknown_events_extra_fields_and_nobodys_stops_are_read_unchecked(tmp_path, capsys):
    path = lines(
        tmp_path,
        ev("task_started", 1.0, "r0", task="t0", token=1, note={"any": ["thing"]}),
        ev("estop", 2.0, None),  # the launcher's: nobody's
        {"event": "robot_crashed", "t": 2.5},
        ev("partition", 3.0, None, groups="whatever"),
        ev("something_new", 4, ["not", "read"], task=None),
        ev("applied_log", 9, "r0", entries=[], counts={}),
    )
    assert main(["check", str(path)]) == 0
    assert "0 violations" in capsys.readouterr().out


@pytest.mark.parametrize("text", ["", "\n", "  \n\n\t\n"])
def test_a_file_holding_no_events_is_refused(tmp_path, capsys, text):
    path = tmp_path / "empty.jsonl"
    path.write_text(text)
    assert main(["check", str(path)]) == 2
    assert capsys.readouterr().err == f"swarm: {path}: holds no events\n"


def test_a_run_that_traced_nothing_still_checks_clean():
    """``swarm run`` checks its merged trace with ``check``: no events, no violations."""
    assert traces.check([]) == []


def test_a_simulated_trace_passes_the_reading(tmp_path):
    sim = build(3)
    sim.run()
    path = tmp_path / "sim.jsonl"
    write_trace(sim.trace, path)
    assert traces.check_file(path) == []


JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=3),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=2), inner),
    max_leaves=6,
)
KINDS = st.sampled_from(
    ["task_started", "task_completed", "task_released", "fenced", "estop", "robot_paused"]
    + ["completion_committed", "applied_log", "heal"]
)
FIELD = st.sampled_from(["t", "robot", "task", "token", "entries"])
VALUES = st.one_of(
    JSON,
    st.sampled_from(["r0", "r1", "t0"]),
    st.integers(0, 3),
    st.lists(st.lists(st.integers(0, 3), min_size=2, max_size=2), max_size=3),
)


@given(
    st.lists(
        st.tuples(KINDS | JSON, st.dictionaries(FIELD, VALUES), st.sets(FIELD, max_size=2)),
        min_size=1,
        max_size=8,
    )
)
def test_any_event_is_either_refused_or_checked(drafts):
    """A fuzzer (h11's): whatever the fields hold, reading refuses the event with a
    UsageError, or the checks read it without raising anything else."""
    base = {"t": 1.0, "robot": "r0", "task": "t0", "token": 1, "entries": [[1, 1]]}
    events = []
    for kind, fields, dropped in drafts:
        event = {**base, **fields, "event": kind}
        events.append({k: v for k, v in event.items() if k not in dropped})
    try:
        for number, event in enumerate(events, 1):
            traces.valid(event, f"t.jsonl:{number}")
    except UsageError as exc:
        assert str(exc).startswith("t.jsonl:")
        return
    assert all(isinstance(p, str) for p in traces.check(events))


def test_per_host_traces_concatenated_in_any_order_check_as_one_merged_trace(tmp_path, capsys):
    """Agents started by hand on two hosts write a trace each; ``cat`` of the two in
    either order is what ``swarm check`` gets.  Read in file order, the overlap of
    r1's execution inside r0's went unreported one way round, and the other way a
    start at 5 was called an overlap of a start at 1 that came after it in the file."""
    host_a = [started(1.0, "r0", "t0", 1), ev("task_completed", 10.0, "r0", task="t0", token=1)]
    host_b = [started(5.0, "r1", "t0", 2), ev("task_completed", 6.0, "r1", task="t0", token=2)]
    for order in ((host_a, host_b), (host_b, host_a)):
        path = lines(tmp_path, *order[0], *order[1], name="cat.jsonl")
        assert main(["check", str(path)]) == 1
        out = capsys.readouterr().out
        assert "double execution: r1 started t0 (token 2) at 5 while r0" in out
    apart = [started(5.0, "r0", "t1", 3), ev("task_completed", 6.0, "r0", task="t1", token=3)]
    before = [started(1.0, "r1", "t1", 4), ev("task_completed", 2.0, "r1", task="t1", token=4)]
    assert main(["check", str(lines(tmp_path, *apart, *before, name="apart.jsonl"))]) == 0
