"""Traces: JSONL events (DESIGN §5), merged across processes and checked.

``merge`` reads every ``*.jsonl`` of a run and orders events by ``t`` (one
machine, one time base), keeping each file's order for equal times.
``check`` replays them through ``netsim.invariants.ExecutionChecker`` (no two
robots execute one task at overlapping times; one committed completion per
task) and compares the ``applied_log`` each process wrote at exit: every
replica's applied (index, term) sequence must be a prefix of the longest.
``swarm check TRACE`` (``check_file``) orders the file's events by ``t`` first, as
``merge`` does (stable: equal times keep the file's order), so per-robot traces
simply concatenated -- agents started by hand on several hosts -- check as one
merged trace; it prints each violation with the events it names and exits 1 if
there is any; it refuses (exits 2) a file holding no events,
or an event whose field the checks read is missing or of the wrong type (``FIELDS``:
the file, line, event and field named) -- the checks read no other field, so other
events and fields pass unread.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from consensus.errors import UsageError
from netsim.invariants import ENDS, STOPS, ExecutionChecker
from swarm.schema import shown


def read(path: str | Path, *, complete_lines_only: bool = False) -> list[dict[str, Any]]:
    """Events of one JSONL file; a line that is not an event is a UsageError naming it.

    ``complete_lines_only``: a last line without its newline is being written
    right now (a running swarm) and is left for the next read.  An unreadable file is
    a UsageError naming it.
    """
    return [e for _, e in numbered(path, complete_lines_only=complete_lines_only)]


def numbered(
    path: str | Path, *, complete_lines_only: bool = False
) -> list[tuple[int, dict[str, Any]]]:
    """``read``, each event with its line number."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise UsageError(f"{path}: not a UTF-8 text file of JSON lines") from None
    lines = text.split("\n")[:-1] if complete_lines_only else text.splitlines()
    return [(n, event(line, path, n)) for n, line in enumerate(lines, 1) if line.strip()]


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
    return by_time(e for p in sorted(map(str, paths)) for e in read(p))


def by_time(events: Iterable[Mapping[str, Any]]) -> list[Any]:
    """``events`` ordered by ``t``, stably: equal times keep the order they came in."""
    return sorted(events, key=lambda e: float(e["t"]))


def write(events: Iterable[Mapping[str, Any]], path: str | Path) -> None:
    with open(path, "w", encoding="utf-8") as out:
        for event in events:
            out.write(json.dumps(event, sort_keys=True) + "\n")


def check(events: Sequence[Mapping[str, Any]]) -> list[str]:
    """Every violation of DESIGN §4.5 and of the applied-prefix rule, as sentences.

    The events are taken as written (``valid`` says what the checks read of them)."""
    problems = [f"{v.prop}: {v.detail}" for v in ExecutionChecker().violations(events)]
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


def check_file(path: str | Path) -> list[str]:
    """``check`` of one trace file (``swarm check``).  A file holding no events, or an
    event the checks cannot read (``valid``), is a UsageError naming it: a check of
    nothing, or of what it cannot read, would pass what it never saw."""
    events = numbered(path)
    if not events:
        raise UsageError(f"{path}: holds no events")
    for number, e in events:
        valid(e, f"{path}:{number}")
    return check(by_time(e for _, e in events))


# -- what the checks read of an event -----------------------------------------------
_MISSING = object()


def _shown(value: Any) -> str:
    """``schema.shown``, cut to 60 characters: a trace line may hold a long value."""
    text = shown(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _text(value: Any) -> str | None:
    if value is _MISSING:
        return "missing"
    return None if isinstance(value, str) else f"expected a string, got {_shown(value)}"


def _text_or_null(value: Any) -> str | None:
    """A robot's stop names it; the launcher's own events (an estop) name nobody."""
    return None if value is _MISSING or value is None else _text(value)


def _whole(value: Any) -> str | None:
    if value is _MISSING:
        return "missing"
    if isinstance(value, int) and not isinstance(value, bool):
        return None
    return f"expected a whole number, got {_shown(value)}"


def _seconds(value: Any) -> str | None:
    if value is _MISSING:
        return "missing"
    if isinstance(value, int | float) and not isinstance(value, bool):
        try:
            if math.isfinite(value):
                return None
        except OverflowError:  # an int past any float
            pass
    return f"expected a finite number of seconds, got {_shown(value)}"


def _entries(value: Any) -> str | None:
    """An applied log: its (index, term) pairs in order, as ``[[index, term], ...]``."""
    if value is _MISSING:
        return "missing"
    if not isinstance(value, list):
        return f"expected a list of [index, term] pairs, got {_shown(value)}"
    for k, pair in enumerate(value):
        if not (isinstance(pair, list) and len(pair) == 2 and all(_whole(x) is None for x in pair)):
            return f"entry {k}: expected an [index, term] pair of whole numbers, got {_shown(pair)}"
    return None


Rule = Callable[[Any], str | None]
FIELDS: dict[str, tuple[tuple[str, Rule], ...]] = {
    "task_started": (("robot", _text), ("task", _text), ("token", _whole)),
    **dict.fromkeys(ENDS, (("robot", _text), ("task", _text))),
    **dict.fromkeys(STOPS, (("robot", _text_or_null),)),
    "completion_committed": (("task", _text), ("token", _whole)),
    "applied_log": (("robot", _text), ("entries", _entries)),
}
"""Per event kind, the fields ``ExecutionChecker`` and the applied-prefix rule read,
each with its rule.  ``t`` is read of every event: DESIGN §5 gives each one, ``read``
requires it, ``merge`` orders by it and the checker's sentences print it."""


def valid(e: Mapping[str, Any], where: str) -> None:
    """A UsageError ``where: event.field: what is wrong`` unless the checks can read ``e``."""
    kind = e["event"]
    if not isinstance(kind, str):
        raise UsageError(f"{where}: event: expected a string, got {_shown(kind)}")
    for name, rule in (("t", _seconds), *FIELDS.get(kind, ())):
        problem = rule(e.get(name, _MISSING))
        if problem is not None:
            raise UsageError(f"{where}: {kind}.{name}: {problem}")
