"""``python3 -m experiments.results``: run the shipped studies, write ``docs/results.md``.

Theory of operation
-------------------
``STUDIES`` are the shipped configs (``experiments/studies/``) and the
runtime each runs on: ``scaling``, ``network`` and ``crash`` in the simulator,
``scaling-live`` and ``crash-live`` as real processes.  For each, the command
runs ``experiments.runner.run_experiment`` into ``OUT/NAME.csv`` (resuming:
rows already there are kept), or with ``--reuse`` only reads the CSV (refusing
a missing one).  ``--quick`` runs reduced grids (``quick``: at most two seeds
in the simulator and one live, at most 100 simulated and 20 live robots), under
the name ``NAME-quick`` so full and quick rows never mix (a study the limits
do not reduce keeps its name and CSV); ``--quick-live``
reduces the live studies only.  The document says which grids were used.

Then it draws each study's figures with ``experiments.plots`` into
``docs/figures/NAME-FIGURE.png`` and writes ``docs/results.md``: the machine
(cores, memory, load average, Python, platform), the git commit, each study's
configuration, tables of means per algorithm, and commentary computed from
those numbers (``commentary``): every comparison word -- higher, lower, more,
fewer -- is chosen by comparing the values it reports, never written in
advance.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import shutil
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from consensus.errors import UsageError
from experiments.commentary import (
    COMMENTARY,
    as_text,
    best_central,
    fmt,
    mean,
    table,
    value_of,
    verdict,
)
from experiments.grid import REPO, Experiment, load_experiment
from experiments.plots import Row, plot_results, read_rows
from experiments.runner import commit, run_experiment

STUDIES = (
    ("scaling", "sim"),
    ("network", "sim"),
    ("crash", "sim"),
    ("scaling-live", "live"),
    ("crash-live", "live"),
)
QUICK = {"sim": (2, 100), "live": (1, 20)}
"""Per mode: most seeds, most robots, of a ``--quick`` run."""


@dataclass
class Study:
    name: str
    mode: str
    config: Path
    experiment: Experiment
    rows: list[Row]
    wall_s: float | None
    figures: list[Path]


def quick(exp: Experiment, mode: str) -> Experiment:
    """The reduced grid, named ``NAME-quick``; the study itself if nothing is reduced."""
    seeds, robots = QUICK[mode]
    grid = dict(exp.grid)
    grid["robots"] = tuple(r for r in grid["robots"] if r <= robots) or grid["robots"][:1]
    if grid == exp.grid and len(exp.seeds) <= seeds:
        return exp
    return replace(exp, name=f"{exp.name}-quick", seeds=exp.seeds[:seeds], grid=grid)


def run_study(name: str, mode: str, out: Path, figures: Path, *, fast: bool, reuse: bool) -> Study:
    config = REPO / "experiments" / "studies" / f"{name}.toml"
    exp = load_experiment(config)
    exp = quick(exp, mode) if fast else exp
    csv = out / f"{exp.name}.csv"
    wall = None
    if reuse:
        if not csv.exists():
            raise UsageError(f"--reuse: {csv} does not exist; run without --reuse first")
    else:
        began = time.perf_counter()
        summary = run_experiment(
            exp, out, progress=sys.stderr.isatty(), mode=mode, written=[figures.parent]
        )
        wall = time.perf_counter() - began
        for failure in summary["failed"]:
            print(f"  failed: {failure}", file=sys.stderr)
        if summary["interrupted"]:
            raise KeyboardInterrupt
    rows = read_rows(csv)
    return Study(name, mode, config, exp, rows, wall, draw(csv, figures, name))


def draw(csv: Path, figures: Path, prefix: str) -> list[Path]:
    """The study's figures as ``figures/PREFIX-NAME.png``."""
    figures.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        drawn = []
        for path in plot_results(csv, Path(tmp)):
            target = figures / f"{prefix}-{path.name}"
            shutil.move(str(path), target)
            drawn.append(target)
    return drawn


# -- numbers ------------------------------------------------------------------------------
def machine(written: Sequence[Path]) -> list[str]:
    memory = "unknown"
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                memory = f"{int(line.split()[1]) / 2**20:.1f} GiB"
    except OSError as exc:
        memory = f"unknown (/proc/meminfo: {exc.strerror})"
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return [
        f"- cores: {os.cpu_count()}, memory: {memory}",
        f"- load average (1, 5, 15 min) when this page was written: {load} -- the machine "
        "is shared, so live timings depend on what else ran; each live row's start delay "
        "below shows how hard it was to start its processes",
        f"- Python {platform.python_version()} on {platform.platform()}",
        f"- commit this page was written on: `{commit(ignore=written)}` (each study below "
        "names the commits its rows were measured on)",
        f"- generated: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}",
    ]


def document(studies: Sequence[Study], docs: Path, data: Path, command: str) -> str:
    out = ["# Results: the swarm against centralised allocators", ""]
    out += [
        f"Generated by `{command}`; every number and every comparison word below is "
        "computed from the CSVs (`experiments/results.py`), nothing is written by hand."
        + (
            " With `--reuse` it ran nothing: it read the rows the same command wrote "
            "without `--reuse`; the CSVs and the live runs' merged traces (`*-traces/`, "
            "`swarm check` reads them) are next to it."
            if "--reuse" in command
            else ""
        ),
        "",
        "Grids: " + _grids_text(studies) + ".",
        "",
        "## Machine",
        "",
        *machine([docs, data]),
        "",
        "## How to read this",
        "",
        "- `score / best central`: the score of the allocation held at the horizon divided by "
        "the best of the four centralised algorithms run offline with every task known "
        "(no network). Central allocators on the network can fall below 1 (tasks arrive "
        "over time, messages are lost) and CBBA can exceed 1 (it is not bound by the "
        "offline greedy's choices).",
        "- Simulated studies measure time in virtual seconds; live studies in wall-clock seconds "
        "on this machine, where every robot is a process and all share its cores.",
        "- Live rows execute without the floor (a task's work is its duration, for the swarm "
        "and the central baseline alike); the swarm always runs with the Raft ledger live.",
        "- In the simulated studies `cbba` is the allocator alone: each robot executes what its "
        "own CBBA path says, with no ledger, so while tables still disagree two robots can "
        "execute one task -- its `violations` count exactly that, the gap the claim ledger "
        "closes. `cbba-ledger` is CBBA with the ledger, which is what the live swarm runs.",
        "- Simulated `cbba-ledger` rows execute in the ledger's own model: work starts when "
        "the claim has committed and the task's window is open, and lasts the task's "
        "duration, with no travel (a claim whose window closes first is given back). "
        "Their tasks completed, completion curves and makespan are therefore more lenient "
        "than the travel model of the other rows and not comparable one to one; their "
        "availability, claim times and violations are.",
        "",
    ]
    out += ["## Where the swarm wins and loses", "", *verdicts(studies), ""]
    for study in studies:
        out += study_section(study, docs)
    return "\n".join(out) + "\n"


def verdicts(studies: Sequence[Study]) -> list[str]:
    """One line per comparison: the swarm's mean against the best central one, and who wins."""
    lines = []
    for study in studies:
        rows = study.rows
        swarm = "cbba" if any(r["algorithm"] == "cbba" for r in rows) else "cbba-ledger"
        where = {"faults": "none"} if study.name.startswith("crash") else {}
        for key, label, better in VERDICTS:
            mine = mean(rows, key, algorithm=swarm, **where)
            name, theirs = best_central(rows, key, better, **where)
            if mine is None or math.isnan(theirs):
                continue
            lines.append(
                f"- {study.name} ({study.mode}), {label}: {swarm} {fmt(mine)} vs {name} "
                f"{fmt(theirs)} -- **{verdict(mine, theirs, better)}**."
            )
        if study.name.startswith("crash"):
            lines += _crash_verdict(study)
    return lines


VERDICTS = (
    ("score_ratio", "score / best central (mean over the grid)", "higher"),
    ("messages", "messages per run", "lower"),
    ("assign_p50_s", "time from arrival to assignment, median", "lower"),
    ("tasks_completed", "tasks completed", "higher"),
    ("violations", "violations (double executions) per run", "lower"),
)


def _crash_verdict(study: Study) -> list[str]:
    """Availability when the allocator dies: the ledger's leader against the central node."""
    rows = study.rows
    mine = mean(rows, "availability", algorithm="cbba-ledger", faults="crash_allocator")
    name, theirs = best_central(rows, "availability", faults="crash_allocator")
    if mine is None or math.isnan(theirs):
        return []
    return [
        f"- {study.name} ({study.mode}), allocation availability after the allocator's crash "
        f"(the swarm's Raft leader vs the central node): cbba-ledger {fmt(mine)} vs {name} "
        f"{fmt(theirs)} -- **{verdict(mine, theirs, 'higher')}**."
    ]


def _grids_text(studies: Sequence[Study]) -> str:
    reduced = sorted({s.mode for s in studies if s.experiment.name.endswith("-quick")})
    if not reduced:
        return "full, as shipped"
    return (
        "**reduced** (`NAME-quick`) for "
        + "; ".join(
            f"{mode} studies: at most {QUICK[mode][0]} seed(s) and {QUICK[mode][1]} robots"
            for mode in reduced
        )
        + "; every other study full, as shipped"
    )


def study_section(study: Study, docs: Path) -> list[str]:
    by, commentary = COMMENTARY[study.name]
    rows = study.rows
    total = sum(r["wall_s"] or 0.0 for r in rows)
    took = f"their own wall-clock time adds up to {total:.0f} s"
    if study.wall_s is not None:
        took += f"; this command spent {study.wall_s:.0f} s on the rows it had to run"
    out = [
        f"## {study.name} ({study.mode})",
        "",
        f"{len(rows)} runs ({took}); config `{study.config.relative_to(REPO)}`"
        + (f", as `{study.experiment.name}`" if study.experiment.name != study.name else "")
        + f": seeds {list(study.experiment.seeds)}, horizon {study.experiment.until_s:g} s, grid "
        + ", ".join(f"{k} [{', '.join(map(as_text, v))}]" for k, v in study.experiment.grid.items())
        + ".",
        "",
        f"Rows measured on {measured_on(rows)}.",
        "",
        *commentary(rows),
        "",
        *table(rows, by),
        "",
    ]
    delay = mean(rows, "start_delay_s")
    if study.mode == "live" and delay is not None:
        most = max(value_of(r, "start_delay_s") or 0.0 for r in rows)
        out += [
            f"Every live run started with all its processes up; the start delay that took "
            f"was {delay:.1f} s on average (at most {most:.1f} s), not counted in any time above.",
            "",
        ]
    for figure in study.figures:
        out += [f"![{figure.stem}]({figure.relative_to(docs).as_posix()})", ""]
    return out


def measured_on(rows: Sequence[Row]) -> str:
    """The commits a study's rows were measured on, with how many rows each (most first)."""
    ranked = Counter(str(row.get("commit") or "unknown") for row in rows).most_common()
    return ", ".join(
        f"`{sha}` ({n} row{'s' if n != 1 else ''})" if len(ranked) > 1 else f"`{sha}`"
        for sha, n in ranked
    )


def selected(only: Sequence[str] | None) -> list[tuple[str, str]]:
    names = [n for n, _ in STUDIES]
    for name in only or []:
        if name not in names:
            raise UsageError(f"--only: expected one of {', '.join(names)}, got {name!r}")
    return [(n, m) for n, m in STUDIES if not only or n in only]


# -- the command ------------------------------------------------------------------------------
def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python3 -m experiments.results", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--out", default="results", help="directory of the studies' CSVs")
    parser.add_argument("--docs", default=str(REPO / "docs"), help="where results.md goes")
    parser.add_argument("--quick", action="store_true", help="reduced grids (the doc says so)")
    parser.add_argument("--quick-live", action="store_true", help="reduced live grids only")
    parser.add_argument("--reuse", action="store_true", help="only read existing CSVs")
    parser.add_argument("--only", action="append", default=None, help="a study name (repeatable)")
    args = parser.parse_args(argv)
    docs, out = Path(args.docs), Path(args.out)
    studies = []
    try:
        for name, mode in selected(args.only):
            print(f"{name} ({mode}) ...", flush=True)
            fast = args.quick or (args.quick_live and mode == "live")
            study = run_study(name, mode, out, docs / "figures", fast=fast, reuse=args.reuse)
            studies.append(study)
    except UsageError as exc:
        print(f"results: {exc}", file=sys.stderr)
        return 2
    docs.mkdir(parents=True, exist_ok=True)
    command = " ".join(["python3 -m experiments.results", *(argv or sys.argv[1:])])
    (docs / "results.md").write_text(document(studies, docs, out, command), encoding="utf-8")
    print(f"wrote {docs / 'results.md'} and {sum(len(s.figures) for s in studies)} figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
