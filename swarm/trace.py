"""Traces: JSONL events (DESIGN §5), merged across processes and checked.

``merge`` reads every ``*.jsonl`` of a run and orders events by ``t`` (one
machine, one time base), keeping each file's order for equal times.
``check`` replays them through ``netsim.invariants.ExecutionChecker`` (no two
robots execute one task at overlapping times; one committed completion per
task) and compares the ``applied_log`` each process wrote at exit: every
replica's applied (index, term) sequence must be a prefix of the longest.
``swarm check TRACE`` prints each violation with the events it names and
exits 1 if there is any.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from consensus.errors import UsageError
from netsim.invariants import ExecutionChecker, Violation


def read(path: str | Path, *, complete_lines_only: bool = False) -> list[dict[str, Any]]:
    """Events of one JSONL file; a line that is not an event is a UsageError naming it.

    ``complete_lines_only``: a last line without its newline is being written
    right now (a running swarm) and is left for the next read.  An unreadable file is
    a UsageError naming it.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise UsageError(f"{path}: not a UTF-8 text file of JSON lines") from None
    lines = text.split("\n")[:-1] if complete_lines_only else text.splitlines()
    return [event(line, path, n) for n, line in enumerate(lines, 1) if line.strip()]


def event(line: str, path: str | Path, number: int) -> dict[str, Any]:
    """One trace line as an event, or a UsageError naming the file and line."""
    try:
        parsed = json.loads(line)
    except json.JSONDecodeError:
        raise UsageError(f"{path}:{number}: not a JSON object") from None
    if not isinstance(parsed, dict) or "t" not in parsed or "event" not in parsed:
        raise UsageError(f"{path}:{number}: an event needs t and event")
    return parsed


def merge(paths: Iterable[str | Path]) -> list[dict[str, Any]]:
    events = [e for p in sorted(map(str, paths)) for e in read(p)]
    return sorted(events, key=lambda e: float(e["t"]))


def write(events: Iterable[Mapping[str, Any]], path: str | Path) -> None:
    with open(path, "w", encoding="utf-8") as out:
        for event in events:
            out.write(json.dumps(event, sort_keys=True) + "\n")


def check(events: Sequence[Mapping[str, Any]]) -> list[str]:
    """Every violation of DESIGN §4.5 and of the applied-prefix rule, as sentences."""
    problems = []
    checker = ExecutionChecker()
    for event in events:
        try:
            checker.feed([event])
        except Violation as exc:
            problems.append(f"{exc.prop}: {exc.detail}")
            checker = ExecutionChecker()  # report each overlap once, then go on
    logs = {
        e["robot"]: [tuple(x) for x in e["entries"]] for e in events if e["event"] == "applied_log"
    }
    if logs:
        longest = max(logs.values(), key=len)
        for robot, log in sorted(logs.items()):
            if log != longest[: len(log)]:
                at = next(i for i, (a, b) in enumerate(zip(log, longest)) if a != b)  # noqa: B905
                problems.append(
                    f"applied logs diverge: {robot} applied {log[at]} at position {at}, "
                    f"another replica {longest[at]}"
                )
    return problems
