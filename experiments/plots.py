"""``swarm plot RESULTS.csv``: PNG figures from an experiment's CSV (matplotlib, Agg).

Figures, each skipped with a printed note when the CSV lacks what it needs
(fewer than two values on its x axis, or no numbers for its y):

* ``score_ratio_vs_robots.png``, ``convergence_vs_robots.png``,
  ``messages_per_robot_vs_robots.png`` -- scaling;
* ``score_ratio_vs_loss.png``, ``convergence_vs_loss.png`` and the same
  against ``latency_ms`` -- the network sweep;
* ``completions_over_time.png`` -- tasks completed over virtual time, one
  panel per fault schedule, one curve per algorithm: the crash of the central
  allocator against the crash of a swarm robot (``cbba-ledger`` dashed: its
  robots execute without travel, see ``experiments.trial``);
* ``availability_by_faults.png`` -- allocation availability per schedule.

One line per algorithm (and per task count when tasks vary independently of
the x axis; and per topology for CBBA when topologies vary -- the central
allocators' star does not depend on it, so they are shown once, at the
reference topology).  Every other grid dimension is held at a reference value,
named in the title: the smallest robots, loss and latency, the first topology
in the file (``full`` if present), the fault schedule ``none`` if present.
Live rows (``mode`` = live) measure time in wall-clock seconds since the
run's epoch; the labels say so.  Seeds are aggregated: the mean, with a 95 %
confidence interval from Student's t (no bar for a single seed).  Convergence plots use
converged runs only, and the legend says how many runs did not converge (a line
none of whose runs converged is in the legend, with no points).
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from consensus.errors import UsageError

Row = dict[str, Any]
NUMERIC = (
    "robots tasks loss latency_ms seed score score_ratio converged_s rounds messages bytes "
    "tasks_completed violations wall_s until_s availability"
).split()
UNITS = {
    "robots": "robots (count)",
    "loss": "message loss per link (probability)",
    "latency_ms": "link latency (ms)",
}


@dataclass(frozen=True)
class Figure:
    name: str
    x: str
    y: Callable[[Row], float | None]
    ylabel: str
    converged_only: bool = False


FIGURES = (
    Figure(
        "score_ratio_vs_robots.png",
        "robots",
        lambda r: r["score_ratio"],
        "score / best centralised score (ratio)",
    ),
    Figure(
        "convergence_vs_robots.png",
        "robots",
        lambda r: r["converged_s"],
        "convergence time (virtual s)",
        converged_only=True,
    ),
    Figure(
        "messages_per_robot_vs_robots.png",
        "robots",
        lambda r: None if r["messages"] is None else r["messages"] / r["robots"],
        "messages sent per robot (count)",
    ),
    Figure(
        "score_ratio_vs_loss.png",
        "loss",
        lambda r: r["score_ratio"],
        "score / best centralised score (ratio)",
    ),
    Figure(
        "convergence_vs_loss.png",
        "loss",
        lambda r: r["converged_s"],
        "convergence time (virtual s)",
        converged_only=True,
    ),
    Figure(
        "score_ratio_vs_latency.png",
        "latency_ms",
        lambda r: r["score_ratio"],
        "score / best centralised score (ratio)",
    ),
    Figure(
        "convergence_vs_latency.png",
        "latency_ms",
        lambda r: r["converged_s"],
        "convergence time (virtual s)",
        converged_only=True,
    ),
)


AXES = ("robots", "tasks", "loss", "latency_ms")
"""Numeric grid columns every row needs: the reference values are taken over them."""


def read_rows(path: Path) -> list[Row]:
    """The CSV's rows, numbers parsed; a UsageError naming the file and the line for
    a file that is unreadable, not UTF-8, or has a row the figures cannot use."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            if "algorithm" not in (reader.fieldnames or ()):
                raise UsageError(f"{path}: expected a CSV written by swarm experiment")
            rows = [_row(row, f"{path}: line {reader.line_num}") for row in reader]
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except csv.Error as exc:
        raise UsageError(f"{path}: not a CSV file: {exc}") from None
    if not rows:
        raise UsageError(f"{path}: expected a CSV written by swarm experiment, with rows")
    return rows


def _row(row: dict[str, Any], where: str) -> Row:
    """One CSV record: every numeric cell a number or empty, the grid axes, the
    algorithm and the topology present (the reference values and lines need them)."""
    for key in NUMERIC:
        row[key] = _number(row.get(key), f"{where}: {key}")
    for key in ("algorithm", "topology", *AXES):
        if row.get(key) in (None, ""):
            raise UsageError(f"{where}: {key}: missing")
    row["converged"] = row.get("converged") == "True"
    row.setdefault("faults", "none")
    return row


def _number(text: str | None, where: str) -> float | None:
    if text is None or text == "":
        return None
    try:
        return float(text)
    except ValueError:
        raise UsageError(f"{where}: expected a number, got {text!r}") from None


def plot_results(path: Path, out: Path | None = None) -> list[Path]:
    """Write every figure the CSV has data for; return the files written."""
    import matplotlib

    matplotlib.use("Agg")
    rows = read_rows(path)
    out = out or path.parent
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for figure in FIGURES:
        written.append(_line_figure(figure, rows, out))
    written.append(_completions(rows, out))
    written.append(_availability(rows, out))
    return [p for p in written if p is not None]


# -- reference values and aggregation ------------------------------------------------------
def references(rows: Sequence[Row]) -> dict[str, Any]:
    topologies = list(dict.fromkeys(r["topology"] for r in rows))
    faults = list(dict.fromkeys(r["faults"] for r in rows))
    smallest = min(r["robots"] for r in rows)
    return {
        "robots": smallest,
        "tasks": min(r["tasks"] for r in rows if r["robots"] == smallest),
        "loss": min(r["loss"] for r in rows),
        "latency_ms": min(r["latency_ms"] for r in rows),
        "topology": "full" if "full" in topologies else topologies[0],
        "faults": "none" if "none" in faults else faults[0],
    }


def held(rows: Sequence[Row], free: Iterable[str]) -> tuple[list[Row], str]:
    """Rows at the reference value of every dimension not in ``free``; and a caption."""
    ref = {k: v for k, v in references(rows).items() if k not in set(free)}
    kept = [r for r in rows if all(r[k] == v for k, v in ref.items())]
    caption = ", ".join(f"{k} {_show(v)}" for k, v in ref.items())
    return kept, caption


def _show(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def mean_ci(values: Sequence[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % confidence interval (0 for one value)."""
    from scipy import stats

    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, 0.0
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return mean, float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)


def _lines(rows: Sequence[Row], x: str) -> dict[str, list[Row]]:
    """Rows per line: algorithm, plus the task count when it varies independently of
    ``x``, plus the topology for CBBA when it varies (central allocators use a star
    whatever the topology, so their rows are kept at the reference topology only)."""
    per_x = defaultdict(set)
    for r in rows:
        per_x[r[x]].add(r["tasks"])
    by_tasks = x != "tasks" and any(len(t) > 1 for t in per_x.values())
    topologies = list(dict.fromkeys(r["topology"] for r in rows))
    reference = "full" if "full" in topologies else topologies[0]
    lines: dict[str, list[Row]] = defaultdict(list)
    for r in rows:
        swarm = r["algorithm"].startswith("cbba")
        if not swarm and r["topology"] != reference:
            continue
        label = r["algorithm"] + (f", {r['tasks']:g} tasks" if by_tasks else "")
        label += f", {r['topology']}" if swarm and len(topologies) > 1 else ""
        lines[label].append(r)
    return dict(sorted(lines.items()))


# -- figures ------------------------------------------------------------------------------
def _line_figure(figure: Figure, rows: Sequence[Row], out: Path) -> Path | None:
    free = {figure.x, "seed", "topology"} | ({"tasks"} if figure.x == "robots" else set())
    kept, caption = held(rows, free)
    if len({r[figure.x] for r in kept}) < 2:
        return _skip(figure.name, f"fewer than two {figure.x} values at {caption}")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    drawn = False
    for label, line in _lines(kept, figure.x).items():
        failed = sum(1 for r in line if not r["converged"]) if figure.converged_only else 0
        use = [r for r in line if r["converged"]] if figure.converged_only else line
        points = _aggregate(use, figure.x, figure.y)
        note = f" ({failed} of {len(line)} runs not converged)" if failed else ""
        if not points:
            if failed:  # nothing to plot, but the legend still says why
                ax.errorbar([], [], yerr=[], marker="o", capsize=3, label=label + note)
            continue
        xs, means, cis = zip(*points)
        ax.errorbar(xs, means, yerr=cis, marker="o", capsize=3, label=label + note)
        drawn = True
    if not drawn:
        plt.close(fig)
        return _skip(figure.name, f"no values of {figure.ylabel} at {caption}")
    xs_all = [r[figure.x] for r in kept]
    if figure.x == "robots" and min(xs_all) > 0 and max(xs_all) / min(xs_all) >= 10:
        ax.set_xscale("log")  # 5 to 200 robots: even spacing per doubling
    ax.set_xlabel(
        UNITS.get(figure.x, figure.x) + (", log scale" if ax.get_xscale() == "log" else "")
    )
    ax.set_ylabel(clock(rows, figure.ylabel))
    ax.set_title(f"{caption}; mean of seeds, 95 % CI", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out / figure.name)


def _aggregate(
    rows: Sequence[Row], x: str, y: Callable[[Row], float | None]
) -> list[tuple[float, float, float]]:
    groups: dict[float, list[float]] = defaultdict(list)
    for r in rows:
        value = y(r)
        if value is not None:
            groups[r[x]].append(value)
    return [(k, *mean_ci(v)) for k, v in sorted(groups.items())]


def _completions(rows: Sequence[Row], out: Path) -> Path | None:
    """One panel per fault schedule; one curve per algorithm, the same colour in every panel."""
    name = "completions_over_time.png"
    kept, caption = held(rows, {"faults", "seed"})
    schedules = list(dict.fromkeys(r["faults"] for r in kept))
    if set(schedules) <= {"none"}:
        return _skip(name, "the CSV has no fault schedule besides none")
    if not any(r.get("completion_times") for r in kept):
        return _skip(name, "no run of the rows kept completed a task (completion_times empty)")
    import matplotlib.pyplot as plt

    horizon = max(r["until_s"] or 0.0 for r in kept) or 1.0
    grid = [horizon * k / 200 for k in range(201)]
    groups: dict[tuple[str, str], list[list[float]]] = defaultdict(list)
    for r in kept:
        times = [float(t) for t in (r.get("completion_times") or "").split(";") if t]
        groups[(r["faults"], r["algorithm"])].append(times)
    algorithms = sorted({r["algorithm"] for r in kept})
    colours = {a: f"C{n}" for n, a in enumerate(algorithms)}
    fig, axes = plt.subplots(
        1, len(schedules), figsize=(3.6 * len(schedules) + 1, 4.2), sharey=True, squeeze=False
    )
    for ax, faults in zip(axes[0], schedules):
        for algorithm in algorithms:
            runs = groups.get((faults, algorithm))
            if runs:
                _completion_curve(ax, grid, runs, algorithm, colours[algorithm])
        ax.set_title(f"faults: {faults}", fontsize=9)
        ax.set_xlabel(clock(rows, "virtual time (s)"))
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("tasks completed (count)")
    axes[0][-1].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{caption}; mean of seeds, 95 % CI band", fontsize=9)
    return _save(fig, out / name)


def _completion_curve(
    ax: Any, grid: Sequence[float], runs: Sequence[Sequence[float]], label: str, colour: str
) -> None:
    curves = [[sum(1 for t in times if t <= g) for g in grid] for times in runs]
    stats = [mean_ci([c[k] for c in curves]) for k in range(len(grid))]
    style = "--" if label == "cbba-ledger" else "-"  # the ledger's no-travel execution model
    ax.plot(grid, [m for m, _ in stats], style, color=colour, label=label)
    if len(curves) > 1:  # a count is never negative, whatever few seeds' t-interval says
        low, high = [max(0.0, m - c) for m, c in stats], [m + c for m, c in stats]
        ax.fill_between(grid, low, high, color=colour, alpha=0.12)


def _availability(rows: Sequence[Row], out: Path) -> Path | None:
    name = "availability_by_faults.png"
    kept, caption = held(rows, {"faults", "seed"})
    schedules = list(dict.fromkeys(r["faults"] for r in kept))
    if len(schedules) < 2 or all(r["availability"] is None for r in kept):
        return _skip(name, "fewer than two fault schedules with availability values")
    import matplotlib.pyplot as plt

    algorithms = sorted({r["algorithm"] for r in kept})
    width = 0.8 / len(algorithms)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for n, algorithm in enumerate(algorithms):
        bars = []
        for faults in schedules:
            values = [
                r["availability"]
                for r in kept
                if r["algorithm"] == algorithm
                and r["faults"] == faults
                and r["availability"] is not None
            ]
            bars.append(mean_ci(values) if values else (math.nan, 0.0))
        xs = [k + (n - (len(algorithms) - 1) / 2) * width for k in range(len(schedules))]
        ax.bar(
            xs, [b[0] for b in bars], width, yerr=[b[1] for b in bars], capsize=3, label=algorithm
        )
    ax.set_xticks(range(len(schedules)), schedules)
    ax.set_xlabel("fault schedule")
    ax.set_ylabel("allocation availability (share of new tasks)")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"{caption}; mean of seeds, 95 % CI", fontsize=9)
    ax.legend(fontsize=8)
    return _save(fig, out / name)


def clock(rows: Sequence[Row], label: str) -> str:
    """Live rows measure wall-clock seconds since the run's epoch, not virtual ones."""
    live = {r.get("mode") == "live" for r in rows}
    if live == {True}:
        return label.replace("virtual", "wall-clock")
    return label.replace("virtual", "virtual (sim) / wall-clock (live)") if True in live else label


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _skip(name: str, why: str) -> Path | None:
    print(f"skipped {name}: {why}")
    return None
