"""swarm check: the trace checker flags what it must, names the events, and passes clean traces."""

from __future__ import annotations

import json

import pytest

from consensus.errors import UsageError
from swarm import trace as traces
from swarm.cli import main


def write(tmp_path, events):
    path = tmp_path / "t.jsonl"
    path.write_text("".join(json.dumps(e) + "\n" for e in events))
    return path


def start(t, robot, token, task="t0"):
    return {"t": t, "robot": robot, "event": "task_started", "task": task, "token": token}


CASES = {
    "overlap": ([start(1, "a", 3), start(2, "b", 9)], "double execution"),
    "twice": (
        [
            {"t": 1, "robot": "a", "event": "completion_committed", "task": "t0", "token": 3},
            {"t": 2, "robot": "b", "event": "completion_committed", "task": "t0", "token": 9},
        ],
        "double completion",
    ),
    "diverge": (
        [
            {
                "t": 9,
                "robot": "a",
                "event": "applied_log",
                "entries": [[1, 1], [2, 1]],
                "counts": {},
            },
            {
                "t": 9,
                "robot": "b",
                "event": "applied_log",
                "entries": [[1, 1], [2, 2]],
                "counts": {},
            },
        ],
        "applied logs diverge",
    ),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_violations_are_flagged_and_named(tmp_path, capsys, name):
    events, words = CASES[name]
    assert main(["check", str(write(tmp_path, events))]) == 1
    out = capsys.readouterr().out
    assert words in out and "VIOLATION" in out


def test_a_clean_handover_passes(tmp_path, capsys):
    events = [
        start(1, "a", 3),
        {"t": 2, "robot": "a", "event": "fenced", "task": "t0", "token": 3},
        start(3, "b", 9),
        {"t": 4, "robot": "b", "event": "task_completed", "task": "t0", "token": 9},
        {"t": 5, "robot": "b", "event": "completion_committed", "task": "t0", "token": 9},
        {"t": 9, "robot": "a", "event": "applied_log", "entries": [[1, 1]], "counts": {}},
        {"t": 9, "robot": "b", "event": "applied_log", "entries": [[1, 1], [2, 1]], "counts": {}},
    ]
    assert main(["check", str(write(tmp_path, events))]) == 0
    assert "0 violations" in capsys.readouterr().out


def test_a_line_that_is_not_an_event_names_the_line(tmp_path):
    path = tmp_path / "bad.jsonl"
    path.write_text('{"t": 1, "event": "x"}\nnot json\n')
    with pytest.raises(UsageError, match=r"bad.jsonl:2"):
        traces.read(path)


@pytest.mark.parametrize("content", [None, b"\xff\xfe binary\n"])
def test_swarm_check_of_a_missing_or_binary_file_exits_2_naming_it(tmp_path, capsys, content):
    path = tmp_path / "trace.jsonl"
    if content is not None:
        path.write_bytes(content)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"swarm: {path}: ") and "Traceback" not in err
