"""The words of ``docs/results.md``: statistics over CSV rows and the sentences they choose.

Theory of operation
-------------------
Every comparison word on the page ("higher", "lower", "about the same",
"swarm wins") is chosen here by comparing numbers read from the studies'
CSV rows (``experiments.plots.read_rows``); nothing is written by hand.
``mean`` / ``per_robot`` aggregate rows matching a filter (empty cells are
"not defined" and skipped), ``best_central`` picks the best centralised
algorithm for a metric, ``verdict`` and ``compare`` turn two numbers into
words, and the ``*_commentary`` functions give each study its sentences.
``experiments.results`` assembles the page.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from experiments.central import ALLOCATORS
from experiments.plots import Row


def mean(rows: Sequence[Row], key: str, **where: Any) -> float | None:
    values = [value_of(r, key) for r in rows if all(r.get(k) == v for k, v in where.items())]
    numbers = [v for v in values if v is not None and math.isfinite(v)]
    return sum(numbers) / len(numbers) if numbers else None


def value_of(row: Row, key: str) -> float | None:
    value = row.get(key)
    if isinstance(value, (int, float)):
        return float(value)
    try:
        return float(value) if value not in (None, "") else None
    except (TypeError, ValueError):
        return None


def per_robot(rows: Sequence[Row], **where: Any) -> float | None:
    kept = [r for r in rows if all(r.get(k) == v for k, v in where.items())]
    values = [r["messages"] / r["robots"] for r in kept if r["messages"] is not None]
    return sum(values) / len(values) if values else None


def compare(a: float | None, b: float | None, words: tuple[str, str] = ("higher", "lower")) -> str:
    """``a`` against ``b`` in words: higher/lower (or ``words``), within 1 %: about the same."""
    if a is None or b is None:
        return "not comparable (missing values)"
    if abs(a - b) <= 0.01 * max(abs(a), abs(b), 1e-12):
        return "about the same as"
    return f"{words[0] if a > b else words[1]} than"


def fmt(value: float | None, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}g}"


def ratio_of(a: float | None, b: float | None) -> str:
    return "–" if a is None or b is None or b == 0 else f"{a / b:.2g}×"


def values(rows: Sequence[Row], key: str) -> list[Any]:
    return sorted({r[key] for r in rows if r.get(key) is not None}, key=lambda v: (str(type(v)), v))


def algorithms(rows: Sequence[Row]) -> list[str]:
    return sorted({r["algorithm"] for r in rows}, key=lambda a: (a in ALLOCATORS, a))


def best_central(
    rows: Sequence[Row], key: str = "score_ratio", better: str = "higher", **where: Any
) -> tuple[str, float]:
    """The central algorithm with the best (highest, or lowest) mean ``key`` under ``where``."""
    scored = [(mean(rows, key, algorithm=a, **where), a) for a in ALLOCATORS]
    present = [(v, a) for v, a in scored if v is not None]
    if not present:
        return ("none", math.nan)
    value, name = max(present) if better == "higher" else min(present)
    return name, value


def verdict(mine: float, theirs: float, better: str) -> str:
    if compare(mine, theirs) == "about the same as":
        return "tie"
    return "swarm wins" if (mine > theirs) == (better == "higher") else "swarm loses"


# -- tables and commentary ---------------------------------------------------------------------
TABLE = (
    ("score_ratio", "score / best central", 3),
    ("messages", "messages", 4),
    ("converged_s", "converged (s)", 3),
    ("assign_p50_s", "assign p50 (s)", 3),
    ("tasks_completed", "tasks done", 3),
    ("availability", "availability", 3),
    ("violations", "violations", 2),
)


def table(rows: Sequence[Row], by: str) -> list[str]:
    """Means per (``by`` value, algorithm), as a Markdown table (fault schedules in file order)."""
    head = [by, "algorithm", "runs", *(label for _, label, _ in TABLE)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    order = list(dict.fromkeys(r[by] for r in rows)) if by == "faults" else values(rows, by)
    for value in order:
        for algorithm in algorithms(rows):
            kept = [r for r in rows if r[by] == value and r["algorithm"] == algorithm]
            if kept:
                cells = [fmt(mean(kept, key), digits) for key, _, digits in TABLE]
                head = f"| {as_text(value)} | {algorithm} | {len(kept)} | "
                lines.append(head + " | ".join(cells) + " |")
    return lines


def as_text(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def scaling_commentary(rows: Sequence[Row]) -> list[str]:
    sizes = values(rows, "robots")
    lines = []
    for swarm in ("cbba", "cbba-ledger"):
        if not any(r["algorithm"] == swarm for r in rows):
            continue
        for n in (sizes[0], sizes[-1]):
            mine = mean(rows, "score_ratio", algorithm=swarm, robots=n)
            name, theirs = best_central(rows, robots=n)
            lines.append(
                f"- At {n:g} robots {swarm} reaches {fmt(mine)} of the best offline centralised "
                f"score; the best central allocator on the same network ({name}) reaches "
                f"{fmt(theirs)}: the swarm's ratio is {compare(mine, theirs)} {name}'s."
            )
        name, _ = best_central(rows, robots=sizes[-1])
        mine, theirs = (
            per_robot(rows, algorithm=swarm, robots=sizes[-1]),
            per_robot(rows, algorithm=name, robots=sizes[-1]),
        )
        lines.append(
            f"- Messages per robot at {sizes[-1]:g} robots: {swarm} {fmt(mine)}, {name} "
            f"{fmt(theirs)} ({ratio_of(mine, theirs)}): the swarm sends "
            f"{compare(mine, theirs, ('more', 'fewer'))} the central allocator."
        )
        small, large = (
            mean(rows, "converged_s", algorithm=swarm, robots=n) for n in (sizes[0], sizes[-1])
        )
        if large is None:
            lines.append(
                f"- {swarm} converges in {fmt(small)} s at {sizes[0]:g} robots and did not "
                f"converge within the horizon at {sizes[-1]:g}."
            )
        else:
            lines.append(
                f"- {swarm} convergence time goes from {fmt(small)} s at {sizes[0]:g} robots to "
                f"{fmt(large)} s at {sizes[-1]:g} ({compare(large, small, ('longer', 'shorter'))} "
                f"at {sizes[0]:g} robots)."
            )
    return lines


def network_commentary(rows: Sequence[Row]) -> list[str]:
    losses, latencies = values(rows, "loss"), values(rows, "latency_ms")
    lines = []
    where = {"topology": "full", "latency_ms": latencies[0]}
    for algorithm in algorithms(rows):
        clean = mean(rows, "score_ratio", algorithm=algorithm, loss=losses[0], **where)
        lossy = mean(rows, "score_ratio", algorithm=algorithm, loss=losses[-1], **where)
        lines.append(
            f"- {algorithm}: score ratio {fmt(clean)} at loss {losses[0]:g} and {fmt(lossy)} at "
            f"loss {losses[-1]:g} (full mesh, {latencies[0]:g} ms): "
            f"{compare(lossy, clean)} without loss."
        )
    for algorithm in ("cbba",):
        fast = mean(rows, "converged_s", algorithm=algorithm, loss=losses[0], **where)
        slow = mean(rows, "converged_s", algorithm=algorithm, loss=losses[-1], **where)
        slowest = mean(
            rows, "converged_s", algorithm=algorithm, loss=losses[0], latency_ms=latencies[-1]
        )
        lines.append(
            f"- {algorithm} converges in {fmt(fast)} s without loss, {fmt(slow)} s at loss "
            f"{losses[-1]:g} ({compare(slow, fast, ('slower', 'faster'))} without loss) and "
            f"{fmt(slowest)} s at {latencies[-1]:g} ms latency."
        )
    clean = {"algorithm": "cbba", "loss": losses[0], "latency_ms": latencies[0]}
    ring = mean(rows, "score_ratio", topology="ring", **clean)
    full = mean(rows, "score_ratio", topology="full", **clean)
    if ring is not None:
        lines.append(
            f"- On a ring CBBA's score ratio is {fmt(ring)}, {compare(ring, full)} the full "
            f"mesh's {fmt(full)} (no loss, {latencies[0]:g} ms)."
        )
    return lines


def crash_commentary(rows: Sequence[Row]) -> list[str]:
    lines = []
    present = {r["faults"] for r in rows}
    schedules = [f for f in ("crash_robot", "crash_allocator", "allocator_back") if f in present]
    for algorithm in algorithms(rows):
        base_done = mean(rows, "tasks_completed", algorithm=algorithm, faults="none")
        base_avail = mean(rows, "availability", algorithm=algorithm, faults="none")
        for faults in schedules:
            done = mean(rows, "tasks_completed", algorithm=algorithm, faults=faults)
            avail = mean(rows, "availability", algorithm=algorithm, faults=faults)
            if done is None:
                continue
            target = _crash_target(algorithm, faults)
            lines.append(
                f"- {algorithm}, {target}: {fmt(done)} tasks completed "
                f"({compare(done, base_done, ('more', 'fewer'))} the {fmt(base_done)} without "
                f"faults), availability {fmt(avail)} "
                f"({compare(avail, base_avail)} the fault-free {fmt(base_avail)})."
            )
    count = {
        a: sum(int(r["violations"] or 0) for r in rows if r["algorithm"] == a)
        for a in algorithms(rows)
    }
    each = ", ".join(f"{a} {n}" for a, n in count.items())
    lines.append(
        f"- Violations (double executions) over all {len(rows)} runs: "
        f"{sum(count.values())} ({each})."
    )
    return lines


def _crash_target(algorithm: str, faults: str) -> str:
    if faults == "crash_robot":
        return "one robot crashed"
    if algorithm in ALLOCATORS:
        what = "the central allocator"
    elif algorithm == "cbba-ledger":
        what = "the ledger's Raft leader"
    else:
        return f"{faults} (plain CBBA has no allocator to crash: a fault-free run)"
    return f"{what} crashed" + (" and restarted" if faults == "allocator_back" else "")


COMMENTARY: dict[str, tuple[str, Callable[[Sequence[Row]], list[str]]]] = {
    "scaling": ("robots", scaling_commentary),
    "network": ("loss", network_commentary),
    "crash": ("faults", crash_commentary),
    "scaling-live": ("robots", scaling_commentary),
    "crash-live": ("faults", crash_commentary),
}


# -- the document ---------------------------------------------------------------------------
