"""``swarm experiment CONFIG.toml``: a grid of runs (simulated or live), one CSV row per run.

Theory of operation
-------------------
A config names a base scenario, seeds and a grid; every combination of grid
values, times every seed, is one ``experiments.trial.Trial``.  Trials run in
worker processes (``concurrent.futures``), and each finished trial's row is
appended to ``OUT/NAME.csv`` and flushed at once, so the file only ever holds
whole rows of finished runs.  A rerun reads the CSV first and skips every trial
whose ``(algorithm, seed, scenario_hash)`` is already there (the hash covers
the generated fleet, topology, link model, fault schedule, horizon and bundle
limit, so changing the config re-runs what it changes); a torn last line left
by a kill is cut off.  Ctrl-C stops the workers and keeps every finished row.

The config is read by ``experiments.grid``; one run is ``experiments.trial``.
Columns: ``COLUMNS``, the contract's first, then more metrics (defined in
``experiments.trial`` and ``experiments.execution``).  An empty cell means "not
defined for this run": ``rounds`` for CBBA (asynchronous: no rounds; for a
central allocator it counts allocator runs), ``claim_*`` outside ledger runs,
``optimal_ratio`` above 10 tasks.

``--mode live`` runs each trial against the live runtime instead
(``experiments.live_trial``: real processes on loopback, the same columns from
the live traces), one at a time -- a live run needs the machine's cores to
itself, so ``--workers`` is ignored -- each bounded by the horizon.  Its merged
traces go to ``OUT/NAME-traces/`` (``swarm check`` reads them).  The ``mode``
column says which runtime wrote a row; it is part of the scenario hash, so
live and simulated rows never stand in for each other when resuming.  Live
rows leave ``bytes`` and ``distance_m`` empty (not measured live) and fill
``start_delay_s`` (how long their processes were given to start).
"""

from __future__ import annotations

import argparse
import csv
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Generator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from functools import partial
from pathlib import Path
from typing import Any, TextIO

from consensus.errors import UsageError
from experiments.grid import REPO, Experiment, load_experiment, trials
from experiments.live_trial import check_live, run_live_trial
from experiments.trial import Trial, run_trial, scenario_hash

CONTRACT = (
    "algorithm robots tasks topology loss latency_ms seed score score_ratio converged "
    "converged_s rounds messages bytes tasks_completed violations wall_s commit"
).split()
EXTRA = (
    "mode experiment faults scenario_hash until_s bundle_limit optimal_ratio best_central "
    "settle_s "
    "best_central_algorithm delivered dropped conflicts live realised_score makespan_s "
    "distance_m deadline_misses availability assign_p50_s assign_p95_s claim_p50_s "
    "claim_p95_s events violation completion_times start_delay_s"
).split()
COLUMNS = tuple(CONTRACT + EXTRA)
KEY = ("algorithm", "seed", "scenario_hash")
MODES = ("sim", "live")


# -- the CSV ------------------------------------------------------------------------------
class Results:
    """The results file: whole rows only, flushed one by one, read back for resuming."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.done: set[tuple[str, ...]] = set()
        path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not path.exists() or path.stat().st_size == 0
        if not fresh:
            self._read()
        self.file: TextIO = open(path, "a", newline="", encoding="utf-8")
        self.writer = csv.DictWriter(self.file, COLUMNS)
        if fresh:
            self.writer.writeheader()
            self.file.flush()

    def _read(self) -> None:
        data = self.path.read_bytes()
        if not data.endswith(b"\n"):  # a torn last row (killed mid-write): cut it off
            with open(self.path, "r+b") as f:
                f.truncate(data.rfind(b"\n") + 1)
        with open(self.path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            if tuple(reader.fieldnames or ()) != COLUMNS:
                raise UsageError(
                    f"{self.path}: its columns are not this version's; write to another --out"
                )
            self.done = {tuple(row[k] for k in KEY) for row in reader}

    def write(self, row: Mapping[str, Any]) -> None:
        self.writer.writerow({k: _cell(row.get(k)) for k in COLUMNS})
        self.file.flush()
        self.done.add(tuple(_cell(row[k]) for k in KEY))

    def close(self) -> None:
        self.file.close()


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(round(value, 6))
    return str(value)


def commit(ignore: Sequence[Path] = ()) -> str:
    """``git rev-parse HEAD`` of this checkout (``-dirty`` if it has changes), or unknown.

    Changes under ``ignore`` -- where results are being written -- do not count:
    ``experiments.results`` writes each study's CSV into the tracked ``docs/data``,
    so every study after the first read ``-dirty`` though no code had changed."""
    excluded = [f":(exclude){p.resolve().relative_to(REPO)}" for p in ignore if _inside(p)]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", *excluded],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty.strip() else "") if head else "unknown"


def _inside(path: Path) -> bool:
    """Below the checkout (never the checkout itself: that would ignore every change)."""
    return path.resolve().is_relative_to(REPO) and path.resolve() != REPO


# -- running ------------------------------------------------------------------------------
def row_of(
    trial: Trial,
    metrics: Mapping[str, Any],
    experiment: str,
    sha: str,
    digest: str,
    mode: str = "sim",
) -> dict[str, Any]:
    return {
        "mode": mode,
        "experiment": experiment,
        "algorithm": trial.algorithm,
        "robots": trial.robots,
        "tasks": trial.tasks,
        "topology": trial.topology,
        "loss": trial.loss,
        "latency_ms": trial.latency_ms,
        "faults": trial.faults,
        "seed": trial.seed,
        "until_s": trial.until_s,
        "bundle_limit": trial.bundle_limit,
        "scenario_hash": digest,
        "commit": sha,
        **metrics,
    }


def _quiet_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle


def run_experiment(
    exp: Experiment,
    out: Path,
    *,
    workers: int | None = None,
    progress: bool = True,
    on_row: Callable[[Mapping[str, Any]], None] | None = None,
    mode: str = "sim",
    written: Sequence[Path] = (),
) -> dict[str, Any]:
    """Run every trial not yet in ``OUT/NAME.csv``; return a summary.  The rows name
    the commit they were measured on; changes under ``out`` and ``written`` (what the
    caller itself writes meanwhile, such as figures) do not make it read dirty."""
    if mode not in MODES:
        raise UsageError(f"--mode: expected one of {', '.join(MODES)}, got {mode!r}")
    if mode == "live":
        for trial in trials(exp):
            check_live(trial)  # refuse the whole grid before starting anything
    results = Results(out / f"{exp.name}.csv")
    sha = commit(ignore=[out, *written])
    grid = [(trial, scenario_hash(trial, mode)) for trial in trials(exp)]
    todo = [(t, d) for t, d in grid if (t.algorithm, str(t.seed), d) not in results.done]
    summary: dict[str, Any] = {
        "csv": str(results.path),
        "planned": len(todo),
        "skipped": len(grid) - len(todo),
        "written": 0,
        "failed": [],
        "interrupted": False,
    }
    if mode == "live":
        attempt: Callable[[Trial], Any] = partial(_attempt, live=out / f"{exp.name}-traces")
        workers = 1
    else:
        attempt, workers = _attempt, max(1, workers or os.cpu_count() or 1)
    runs = _execute(todo, workers, attempt)
    try:
        with _progress(progress, exp.name, len(todo)) as advance:
            for trial, digest, metrics, error in runs:
                if error is not None:
                    summary["failed"].append(f"{_describe(trial)}: {error}")
                else:
                    row = row_of(trial, metrics, exp.name, sha, digest, mode)
                    results.write(row)
                    summary["written"] += 1
                    if on_row is not None:
                        on_row(row)
                advance()
    except KeyboardInterrupt:
        summary["interrupted"] = True
    finally:
        runs.close()  # stops the workers if we are leaving early
        results.close()
    return summary


def _execute(
    todo: Sequence[tuple[Trial, str]], workers: int, attempt: Callable[[Trial], Any] | None = None
) -> Generator[tuple[Trial, str, Any, str | None], None, None]:
    """Yield each trial's metrics (or error) as it finishes."""
    if workers == 1 or len(todo) <= 1:
        for trial, digest in todo:
            yield (trial, digest, *(attempt or _attempt)(trial))
        return
    pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), initializer=_quiet_worker)
    pending: dict[Future[Any], tuple[Trial, str]] = {
        pool.submit(_attempt, trial): (trial, digest) for trial, digest in todo
    }
    try:
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in sorted(finished, key=lambda f: _order(pending[f][0])):
                trial, digest = pending.pop(future)
                yield (trial, digest, *future.result())
    finally:
        if pending:  # interrupted: drop queued trials, stop the running ones
            workers_started = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for process in workers_started:
                process.terminate()
        pool.shutdown(wait=True)


def _order(trial: Trial) -> tuple[Any, ...]:
    return (trial.algorithm, trial.robots, trial.seed)


def _attempt(trial: Trial, live: Path | None = None) -> tuple[dict[str, Any] | None, str | None]:
    """One trial's metrics (simulated; live when given its traces directory) or its error."""
    try:
        return (run_trial(trial) if live is None else run_live_trial(trial, live)), None
    except UsageError as exc:
        return None, str(exc)
    except Exception as exc:  # noqa: BLE001 -- a bug in one run must not lose the others
        return None, f"{type(exc).__name__}: {exc}"


def _describe(trial: Trial) -> str:
    return (
        f"{trial.algorithm} robots={trial.robots} tasks={trial.tasks} {trial.topology} "
        f"loss={trial.loss:g} latency={trial.latency_ms:g}ms faults={trial.faults} "
        f"seed={trial.seed}"
    )


class _progress:
    """A rich progress bar with ETA (or nothing, with ``show=False``)."""

    def __init__(self, show: bool, name: str, total: int) -> None:
        self.show, self.name, self.total = show, name, total

    def __enter__(self) -> Callable[[], None]:
        if not self.show:
            return lambda: None
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
        )
        self.bar.__enter__()
        task = self.bar.add_task(self.name, total=self.total)
        return lambda: self.bar.advance(task)

    def __exit__(self, *exc: Any) -> None:
        if self.show:
            self.bar.__exit__(*exc)


# -- the command line -----------------------------------------------------------------------
def register(subparsers: Any) -> None:
    """Add ``experiment`` and ``plot`` to the ``swarm`` command's subparsers."""
    exp = subparsers.add_parser("experiment", help="run a grid of runs (sim or live) into a CSV")
    exp.add_argument("config", help="experiment TOML ([experiment], [grid], [faults.NAME])")
    exp.add_argument("--mode", choices=MODES, default="sim", help="live: real processes")
    exp.add_argument(
        "--workers", type=int, default=None, help="default: the machine's cores (live: 1)"
    )
    exp.add_argument("--out", default="results", help="directory of NAME.csv (default: results)")
    exp.add_argument("--quiet", action="store_true", help="no progress bar")
    exp.set_defaults(handler=experiment_command)
    plot = subparsers.add_parser("plot", help="PNG figures from an experiment CSV")
    plot.add_argument("results", help="a CSV written by swarm experiment")
    plot.add_argument("--out", default=None, help="directory (default: next to the CSV)")
    plot.set_defaults(handler=plot_command)


def experiment_command(args: argparse.Namespace) -> int:
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers: expected a positive count, got {args.workers}")
    from swarm.cli import output_dir

    exp = load_experiment(args.config)
    out = output_dir(args.out)
    if (out / f"{exp.name}.csv").is_dir():
        raise UsageError(f"--out: {args.out}: {out / exp.name}.csv: a directory, not a CSV")
    if args.mode == "live" and (args.workers or 1) > 1:
        print(f"--mode live: runs one trial at a time; --workers {args.workers} ignored")
    began = time.perf_counter()
    summary = run_experiment(
        exp, out, workers=args.workers, progress=not args.quiet, mode=args.mode
    )
    print(
        f"{exp.name}: {summary['written']} rows written, {summary['skipped']} already in "
        f"{summary['csv']}, {len(summary['failed'])} failed, {time.perf_counter() - began:.1f} s"
    )
    for failure in summary["failed"][:20]:
        print(f"  failed: {failure}", file=sys.stderr)
    if summary["interrupted"]:
        print(
            "interrupted: finished rows are kept; run the same command again to resume",
            file=sys.stderr,
        )
        return 130
    return 1 if summary["failed"] else 0


def plot_command(args: argparse.Namespace) -> int:
    from experiments.plots import plot_results
    from swarm.cli import output_dir

    out = output_dir(args.out) if args.out else None  # refused before the CSV is read
    written = plot_results(Path(args.results), out)
    for path in written:
        print(f"wrote {path}")
    return 0
