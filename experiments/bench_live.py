"""The ``live`` benchmark: real robot processes over ZeroMQ, a batch of 2N tasks.

``python3 -m experiments.bench live [--robots 5,20,50,100] [--limit S]
[--batch-at S] [--task-duration S] [--start-per-robot S] [--seed N] [--repeat K]
[--keep] [--floor] [--floor-hop-ms MS]``

Theory of operation
-------------------
For each fleet size N the benchmark builds a scenario of N robots and 2N
tasks of the embedded default warehouse's kinds (``experiments.trial.
scaled_fleet``: robot ``i`` copies default robot ``i mod 5``, task ``j``
copies default task ``j mod 15`` -- below 5 robots, of the kinds those robots
can serve -- positions jittered from ``--seed``).  Every
task arrives at one instant, ``--batch-at`` seconds after the shared epoch
(so Raft has elected a leader and the robots have joined; the leader's
election time is reported beside it); no window (it may start any time after
the batch) and every duration is ``--task-duration``, so the numbers measure
allocation and commit rather than the work.  The scenario is written as TOML
and read back with ``swarm.scenario.loads``: the agents parse the same text.

It runs live with ``swarm.launch.Launch(world=False)``: one ``swarm.agent``
process per robot on loopback, executing by duration.  The start delay (the
shared epoch) scales with N, ``max(START_DELAY_S, --start-per-robot * N)``,
because 100 Python processes importing numpy and zmq on 2 cores take tens of
seconds to start; the agents wait for their peers' endpoints until
``peer_wait_s`` (``swarm.agent``) past the epoch.  While the case runs, the
benchmark samples every agent's ``/proc/PID/stat`` (utime + stime) and
``/proc/PID/status`` (``VmHWM``: peak resident set) every ``SAMPLE_S`` and
reads the agents' traces; it stops when all 2N claims have committed or ``--limit`` seconds
after the batch, whichever is first, and ``Launch.stop`` stops and reaps
every process by PID.  Run directories, with the agents' fsynced write-ahead
logs, go where ``tempfile`` puts them (``TMPDIR``; the title says where):
WAL fsyncs are a large part of the cost on a disk, so ``TMPDIR=/dev/shm``
measures the same run without them.  ``resource.getrusage(RUSAGE_CHILDREN)``
before and after gives the exact CPU of the reaped agents, as a cross-check
of the sampled total.

Reported per case, first table (claims): ``exited``, agents that ended
before the stop (a peer-wait timeout, a crash: their ``RUN/ROBOT.log`` says
why; ``--keep`` keeps it); ``startup_s`` (wall from spawning the first agent
to every endpoint published) against the ``epoch_s`` delay used;
``leader_s`` (first ``leader_elected``, seconds after the epoch);
``committed`` claims of 2N (first ``claim_committed`` per task in the merged
trace) and ``all_committed``; ``all_claims_s`` (batch to the last first
claim; the time limit when not all committed); time-to-claim p50 / p95 in ms
(batch to a task's first committed claim, ``numpy.percentile``);
``violations`` from ``swarm.trace.check``.  Second table (resources):
``msgs_per_s`` (frames sent by all agents, from their final counts, per
second from the epoch to the stop); per process CPU seconds (mean, max) and
peak RSS in MB (mean, max); ``cpu_util`` (agents' CPU seconds / (wall x
cores)); ``idle_cpu_pct``, the mean CPU % per agent over the second half of the
wait before the batch (from /proc samples every ``SAMPLE_S``): the fleet's cost
of standing still -- renewals, heartbeats, repairs, ticks -- which every robot
pays whatever it does.  With the default ``--batch-at 3`` that half may hold the
election; ``--batch-at 20`` measures a settled fleet.  ``burst_cpu_util``: the
agents' CPU seconds / (window x cores) over ``burst_window_s``, the shortest
sampled window holding the batch and the last first claim (samples are
``SAMPLE_S`` apart, so at 20 robots the window is longer than the burst and the
figure a lower bound): 1.0 is every core busy with the agents while the claims
are being made.  Third table: the
time-to-claim split into its parts (``claim_split``, p50 of each over the
``claims`` that committed): ``win_p50_ms`` (batch to the claimer's CBBA win --
the announcement and the CBBA rounds), ``ack_p50_ms`` (won to proposed) and
``commit_p50_ms`` (proposed to committed).  Fourth table: each case's ratios to
the baseline, the smallest N in ``--robots`` (5 in the default list), measured
in the same run.  ``--repeat K`` runs each size K times (same scenario and
seed: only the timing varies), prints a row per run, a fifth table with the
median, min and max of the time-to-claim p50, the batch-to-last-claim time and
the split's parts over the K runs, and takes the ratios between the sizes'
medians: on two shared cores one run's p50 moves by a third from run to run.
``--floor`` adds a last table: each size's batch in the deterministic simulator,
where computing costs nothing (``experiments.live_floor``) -- the protocol's
own time-to-claim and split -- beside the live p50 (median over the runs) and
the difference, the machine's share.
Numbers are measurements on this machine, never thresholds.

What time-to-claim is made of: the task's announcement, CBBA rounds until
the robot wins it, the acknowledgement (every rival's next table names it --
the capable peers whose best bid could beat the winner's; none for an
uncontested task; ``consensus.robot``, module doc item 2), and one ledger commit (forward to
the leader, fsync, a voter quorum's fsync, the commit reaching the claimer).
No robot claims a task before the leader's ``AddTask`` for it is applied; the
leader proposes the whole catalogue's once elected, seconds before the batch,
so the claim's own commit is the only one on its way.  A robot claims its
whole path at once, so a robot's second task does not wait for its first to be
done.  The split table comes
from each agent's ``claim_proposed`` (with ``why`` and ``won_for``) and
``claim_committed`` events; ``--keep`` keeps the traces.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from consensus.errors import UsageError
from consensus.fleet import Task, capable
from experiments.bench import print_rows
from experiments.flags import from_usage, number, seconds, whole
from experiments.trial import scaled_fleet
from swarm import trace as traces
from swarm.dashboard import read_events
from swarm.launch import START_DELAY_S, Launch
from swarm.scenario import Scenario, loads, robot_table, task_table

DEFAULT_ROBOTS = (5, 20, 50, 100)
TASKS_PER_ROBOT = 2
STARTUP_S_PER_ROBOT = 1.0
"""Default start delay per robot: 0.5 s of wall per agent measured up to 20 robots on 2
shared cores, ~1 s at 100 (more processes polling for their peers, WAL creation)."""
SAMPLE_S = 0.5
CLOCK_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
CLAIM_COLUMNS = (
    "robots run tasks exited epoch_s startup_s leader_s committed all_committed all_claims_s"
    " p50_ms p95_ms violations"
).split()
RESOURCE_COLUMNS = (
    "robots run msgs_per_s idle_cpu_pct cpu_s_mean cpu_s_max cpu_s_reaped cpu_util burst_cpu_util"
    " burst_window_s rss_mb_mean rss_mb_max"
).split()
SPLIT_COLUMNS = "robots run claims win_p50_ms ack_p50_ms commit_p50_ms".split()
SPREAD_COLUMNS = ("p50_ms", "all_claims_s", "win_p50_ms", "ack_p50_ms", "commit_p50_ms")
"""Reported over ``--repeat`` runs of one fleet size as median, min and max."""
RATIO_COLUMNS = (
    "all_claims_s",
    "p50_ms",
    "p95_ms",
    "msgs_per_s",
    "idle_cpu_pct",
    "cpu_s_mean",
    "rss_mb_mean",
)


@dataclass(frozen=True)
class LiveSetup:
    robots: tuple[int, ...] = DEFAULT_ROBOTS
    limit: float = 120.0
    batch_at: float = 3.0
    task_duration: float = 1.0
    seed: int = 1
    keep: bool = False
    start_per_robot: float = STARTUP_S_PER_ROBOT
    topology: str = "full"
    """The CBBA gossip graph (Raft messages go direct whatever it is)."""
    repeat: int = 1
    """Runs of each fleet size: the same scenario and seed, so only the timing varies."""
    floor: bool = False
    """Also simulate each size's batch: the protocol's floor (``experiments.live_floor``)."""
    floor_hop_ms: float = 0.0
    """The floor's links: lognormal hops of this median (``live_floor.HOP_SIGMA``); 0: instant."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> LiveSetup:
        values = {f.name: getattr(args, f.name) for f in fields(cls)}  # one flag per field
        return cls(**{**values, "robots": tuple(args.robots)})

    def describe(self) -> str:
        return (
            f"{TASKS_PER_ROBOT}N tasks at t={self.batch_at:g} s, duration {self.task_duration:g}"
            f" s, {self.topology} topology, seed {self.seed}, limit {self.limit:g} s after the"
            f" batch, {self.repeat} run(s) each, {os.cpu_count()} cores,"
            f" run directories (WALs) in {tempfile.gettempdir()}"
        )


# -- command line ----------------------------------------------------------------------
def parse_robots(text: str) -> list[int]:
    """``"5,20,100"`` -> ``[5, 20, 100]``; anything else is a UsageError naming --robots."""
    items = [item.strip() for item in text.split(",")]
    if not all(item.isdigit() and int(item) >= 1 for item in items):
        raise UsageError(f"--robots: expected N[,N...] with every N >= 1, got {text!r}")
    return [int(item) for item in items]


hop_ms = number("a hop of 0 ms or more", lambda value: value >= 0)
"""``--floor-hop-ms`` (argparse type)."""


def add_flags(parser: argparse.ArgumentParser) -> None:
    default = ",".join(map(str, DEFAULT_ROBOTS))
    parser.add_argument("--robots", type=from_usage(parse_robots), default=default)
    parser.add_argument("--limit", type=seconds, default=120.0, help="s after the batch, per N")
    parser.add_argument("--batch-at", type=seconds, default=3.0, help="s after the epoch")
    parser.add_argument("--task-duration", type=seconds, default=1.0)
    parser.add_argument("--seed", type=whole(0), default=1, help="position jitter of the fleet")
    parser.add_argument("--start-per-robot", type=seconds, default=STARTUP_S_PER_ROBOT)
    parser.add_argument("--keep", action="store_true", help="keep each case's run directory")
    parser.add_argument("--repeat", type=whole(1), default=1, help="runs per N")
    parser.add_argument(
        "--floor", action="store_true", help="also the same batch in the simulator (no CPU cost)"
    )
    parser.add_argument(
        "--floor-hop-ms",
        type=hop_ms,
        default=0.0,
        help="the floor's median hop (lognormal); 0: instant loopback",
    )
    parser.add_argument(
        "--topology", default="full", choices=("full", "ring", "line", "grid"), help="CBBA gossip"
    )


# -- the scenario ----------------------------------------------------------------------
def batch_scenario(n_robots: int, setup: LiveSetup) -> tuple[Scenario, str]:
    """N robots and 2N tasks of the default's kinds, all arriving at ``batch_at``."""
    text = resources.files("swarm").joinpath("default.toml").read_text(encoding="utf-8")
    base = servable(loads(text, "<embedded default>"), n_robots)
    fleet = scaled_fleet(base, n_robots, TASKS_PER_ROBOT * n_robots, setup.seed)
    world = base.world
    document = {
        "scenario": {
            "name": f"live-bench-{n_robots}",
            "seed": setup.seed,
            "duration_s": setup.batch_at + setup.limit + 10.0,  # agents outlive the case
            "task_rate_per_s": 0.0,
        },
        "world": {
            "size": list(world.size),
            "obstacles": [[list(p) for p in poly] for poly in world.obstacles],
            "docks": [list(d) for d in world.docks],
            "robot_radius": world.robot_radius,
        },
        "allocation": {"bundle_limit": base.bundle_limit},
        "network": {"topology": setup.topology},
        "robots": [robot_table(r) for r in fleet.robots],
        "tasks": [_task_table(t, setup) for t in fleet.tasks],
    }
    toml = tomli_w.dumps(document)
    return loads(toml, f"<live bench {n_robots} robots>"), toml


def servable(base: Scenario, n_robots: int) -> Scenario:
    """The base with only the task kinds its first N robot kinds can serve (for N < 5)."""
    kinds = base.robots[:n_robots]
    return replace(base, tasks=tuple(t for t in base.tasks if any(capable(r, t) for r in kinds)))


def _task_table(task: Task, setup: LiveSetup) -> dict[str, Any]:
    """No window: the task may start any time after the batch."""
    table = task_table(task)
    del table["window"]
    return table | {"duration": setup.task_duration, "arrival_s": setup.batch_at}


# -- one live case ---------------------------------------------------------------------
@dataclass
class Sampler:
    """Per-PID CPU seconds and peak RSS from /proc, kept from the last readable sample."""

    cpu_s: dict[int, float] = field(default_factory=dict)
    peak_kb: dict[int, int] = field(default_factory=dict)
    history: list[tuple[float, float]] = field(default_factory=list)
    """(wall clock, CPU seconds of all sampled PIDs so far) at every sample."""

    def sample(self, pids: Sequence[int]) -> None:
        for pid in pids:
            try:
                stat = Path(f"/proc/{pid}/stat").read_text()
                status = Path(f"/proc/{pid}/status").read_text()
            except (FileNotFoundError, ProcessLookupError):
                continue  # exited since the last sample: that sample is its final one
            ticks = stat.rsplit(")", 1)[1].split()  # comm may hold spaces; fields follow ")"
            self.cpu_s[pid] = (int(ticks[11]) + int(ticks[12])) * CLOCK_TICK_S  # utime, stime
            for line in status.splitlines():
                if line.startswith("VmHWM:"):
                    self.peak_kb[pid] = max(self.peak_kb.get(pid, 0), int(line.split()[1]))
        self.history.append((time.time(), sum(self.cpu_s.values())))

    def cpu_pct(self, start: float, end: float, processes: int) -> float:
        """Mean CPU % per process between the first sample at or after ``start`` and the
        last at or before ``end`` (nan without two such samples)."""
        inside = [(t, cpu) for t, cpu in self.history if start <= t <= end]
        if len(inside) < 2 or inside[-1][0] <= inside[0][0]:
            return math.nan
        (t0, cpu0), (t1, cpu1) = inside[0], inside[-1]
        return 100.0 * (cpu1 - cpu0) / (t1 - t0) / max(processes, 1)

    def enclosing(self, start: float, end: float) -> tuple[float, float]:
        """CPU seconds of all sampled PIDs and wall seconds between the last sample at
        or before ``start`` and the first at or after ``end``: the shortest sampled
        window holding all of ``[start, end]`` (nan, nan without one)."""
        before = [(t, cpu) for t, cpu in self.history if t <= start]
        after = [(t, cpu) for t, cpu in self.history if t >= end]
        if not before or not after:
            return math.nan, math.nan
        (t0, cpu0), (t1, cpu1) = before[-1], after[0]
        return cpu1 - cpu0, t1 - t0


@dataclass
class Observed:
    """What the benchmark saw of one case while it ran (wall clock, ``time.time``)."""

    started: float
    epoch_s: float
    """The start delay given to Launch."""
    sampler: Sampler = field(default_factory=Sampler)
    published_at: float | None = None
    stopped: float = math.nan
    reaped_cpu_s: float = math.nan
    exited: int = 0
    """Agents that had ended before the benchmark stopped them (see their logs)."""


def run_case(n_robots: int, setup: LiveSetup) -> dict[str, Any]:
    """One live run of N robots; always stops every process it started."""
    scenario, text = batch_scenario(n_robots, setup)
    delay = max(START_DELAY_S, setup.start_per_robot * n_robots)
    before = _children_cpu_s()
    run = Launch(scenario, text, scenario.duration_s, setup.seed, world=False, start_delay_s=delay)
    seen = Observed(started=time.time(), epoch_s=delay)
    try:
        run.start()
        _watch(run, seen, setup)
        seen.sampler.sample([p.pid for p in run.procs.values()])  # after the last claim read
        ended = [robot for robot, p in run.procs.items() if p.poll() is not None]
        seen.exited = len(ended)
        _say_why(run, ended)
    finally:
        run.stop()
    seen.stopped, seen.reaped_cpu_s = time.time(), _children_cpu_s() - before
    events = traces.merge((run.run / "trace").glob("*.jsonl"))
    row = _row(run, setup, seen, events)
    if setup.keep:
        traces.write(events, run.run / "merged.jsonl")
        print(f"{n_robots} robots: run directory kept at {run.run}")
    else:
        shutil.rmtree(run.run)
    return row


def _children_cpu_s() -> float:
    """CPU seconds of every reaped child so far (this process's RUSAGE_CHILDREN)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _watch(run: Launch, seen: Observed, setup: LiveSetup) -> None:
    """Sample /proc and the traces until every task is claimed or the limit passes."""
    deadline = run.epoch + setup.batch_at + setup.limit
    n_tasks = len(run.scenario.tasks)
    while time.time() < deadline and any(p.poll() is None for p in run.procs.values()):
        seen.sampler.sample([p.pid for p in run.procs.values()])
        if seen.published_at is None and _published(run) == len(run.procs):
            seen.published_at = time.time()
        if len(first_claims(read_events(run.run / "trace"))) == n_tasks:
            return
        run.control.serve(SAMPLE_S)  # the sampling interval; `swarm status` works meanwhile


def _say_why(run: Launch, ended: Sequence[str]) -> None:
    """Print the last log line of agents that ended early, once per distinct line."""
    reasons: dict[str, list[str]] = {}
    for robot in ended:
        lines = (run.run / f"{robot}.log").read_text(errors="replace").strip().splitlines()
        reasons.setdefault(lines[-1] if lines else "(empty log)", []).append(robot)
    for line, robots in reasons.items():
        print(f"{len(robots)} agent(s) ended early ({robots[0]}, ...): {line}", file=sys.stderr)


def _published(run: Launch) -> int:
    return sum(1 for p in (run.run / "endpoints").iterdir() if not p.name.startswith("."))


def first_claims(events: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Task -> time (s after the epoch) of its first committed claim."""
    first: dict[str, float] = {}
    for e in events:
        if e["event"] == "claim_committed":
            first[e["task"]] = min(float(e["t"]), first.get(e["task"], math.inf))
    return first


def claim_split(events: Sequence[dict[str, Any]], batch_at: float) -> dict[str, list[float]]:
    """Each task's time-to-claim in three parts (s), for the claim that committed first:
    ``win`` (batch to the claimer's CBBA winning it), ``ack`` (won to proposed: the
    acknowledgement, ``won_for``) and ``commit`` (proposed to committed: one ledger
    commit).  From the claimer's last ``claim_proposed`` before its commit."""
    proposed: dict[tuple[str, str], tuple[float, float]] = {}
    split: dict[str, list[float]] = {"win": [], "ack": [], "commit": []}
    done: set[str] = set()
    for e in sorted(events, key=lambda e: float(e["t"])):
        key = (str(e.get("robot")), str(e.get("task")))
        if e["event"] == "claim_proposed":
            proposed[key] = (float(e["t"]), float(e["won_for"]))
        elif e["event"] == "claim_committed" and key in proposed and key[1] not in done:
            done.add(key[1])
            at, won_for = proposed[key]
            split["win"].append(at - won_for - batch_at)
            split["ack"].append(won_for)
            split["commit"].append(float(e["t"]) - at)
    return split


def final_sent(events: Sequence[dict[str, Any]]) -> int:
    """Frames sent by all agents: the counts each wrote with its applied log at exit."""
    return sum(int(e["counts"].get("sent", 0)) for e in events if e["event"] == "applied_log")


def _row(
    run: Launch, setup: LiveSetup, seen: Observed, events: list[dict[str, Any]]
) -> dict[str, Any]:
    n_tasks = len(run.scenario.tasks)
    waits = [t - setup.batch_at for t in first_claims(events).values()]
    complete = len(waits) == n_tasks
    cpu = list(seen.sampler.cpu_s.values()) or [math.nan]
    all_claims = max(waits) if complete else setup.limit
    batch = run.epoch + setup.batch_at
    burst_cpu, burst_s = seen.sampler.enclosing(batch, batch + all_claims)
    peak = [kb / 1024 for kb in seen.sampler.peak_kb.values()] or [math.nan]
    leaders = [float(e["t"]) for e in events if e["event"] == "leader_elected"]
    split = claim_split(events, setup.batch_at)
    return {
        "robots": len(run.scenario.robots),
        "tasks": n_tasks,
        "exited": seen.exited,
        "epoch_s": seen.epoch_s,
        "startup_s": _since(seen.published_at, seen.started),
        "leader_s": min(leaders) if leaders else math.nan,
        "committed": f"{len(waits)}/{n_tasks}",
        "all_committed": complete,
        "all_claims_s": all_claims,
        "p50_ms": _percentile(waits, 50) * 1e3,
        "p95_ms": _percentile(waits, 95) * 1e3,
        "msgs_per_s": final_sent(events) / max(seen.stopped - run.epoch, 1e-9),
        "idle_cpu_pct": seen.sampler.cpu_pct(
            run.epoch + setup.batch_at / 2, run.epoch + setup.batch_at, len(run.procs)
        ),
        "cpu_s_mean": float(np.mean(cpu)),
        "cpu_s_max": max(cpu),
        "cpu_s_reaped": seen.reaped_cpu_s,
        "cpu_util": seen.reaped_cpu_s / ((seen.stopped - seen.started) * (os.cpu_count() or 1)),
        "burst_cpu_util": burst_cpu / (burst_s * (os.cpu_count() or 1)),
        "burst_window_s": burst_s,
        "rss_mb_mean": float(np.mean(peak)),
        "rss_mb_max": max(peak),
        "violations": len(traces.check(events)),
        "claims": len(split["win"]),
        **{f"{part}_p50_ms": _percentile(split[part], 50) * 1e3 for part in split},
    }


def _since(at: float | None, start: float) -> float:
    return math.nan if at is None else at - start


def _percentile(values: Sequence[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def ratios(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each case (a ``medians`` row) against the first, the baseline: the RATIO_COLUMNS
    as ratios; nan where either side has no number (``_measured``)."""
    base = rows[0]
    return [
        {"robots": row["robots"], "vs": base["robots"]}
        | {f"{k}_vs_base": _ratio(row, base, k) for k in RATIO_COLUMNS}
        for row in rows
    ]


def _ratio(row: dict[str, Any], base: dict[str, Any], key: str) -> float:
    return float(row[key] / base[key]) if base[key] else math.nan


def _only(row: dict[str, Any], columns: Sequence[str]) -> dict[str, Any]:
    return {k: row[k] for k in columns}


# -- the report ------------------------------------------------------------------------
def measure(setup: LiveSetup) -> list[dict[str, Any]]:
    """One row per run, ``repeat`` per fleet size, smallest (the baseline) first."""
    return [
        {**run_case(n, setup), "run": k + 1}
        for n in sorted(set(setup.robots))
        for k in range(setup.repeat)
    ]


def spread(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per fleet size, the SPREAD_COLUMNS over its runs: median, min and max (nan where a
    run has none: ``all_claims_s`` only where all claims committed).  One run is
    noisy on shared cores -- at 20 robots its p50 moved by a third between runs."""
    out = []
    for n, runs in _by_size(rows):
        entry: dict[str, Any] = {"robots": n, "runs": len(runs)}
        for key in SPREAD_COLUMNS:
            values = [_measured(row, key) for row in runs]
            for name, stat in (("median", np.median), ("min", np.min), ("max", np.max)):
                entry[f"{key}_{name}"] = float(stat(values))
        out.append(entry)
    return out


def medians(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per fleet size for ``ratios``: the median of each RATIO_COLUMN over its
    runs (nan if any run lacks it)."""
    return [
        {"robots": n}
        | {k: float(np.median([_measured(r, k) for r in runs])) for k in RATIO_COLUMNS}
        for n, runs in _by_size(rows)
    ]


def _by_size(rows: Sequence[dict[str, Any]]) -> list[tuple[int, list[dict[str, Any]]]]:
    """The runs of each fleet size, smallest first."""
    sizes = sorted({row["robots"] for row in rows})
    return [(n, [row for row in rows if row["robots"] == n]) for n in sizes]


def _measured(row: dict[str, Any], key: str) -> float:
    """A run's number; ``all_claims_s`` counts only when all its claims committed (else
    it is the time limit, not a measurement): nan then."""
    if key == "all_claims_s" and not row["all_committed"]:
        return math.nan
    return float(row[key])


def print_floor(setup: LiveSetup, live: Sequence[dict[str, Any]]) -> None:
    """The protocol's floor per size, beside the live p50 (the median of its runs)."""
    from experiments import live_floor  # imported here: live_floor imports this module

    rows = [
        live_floor.against_live(live_floor.protocol_floor(row["robots"], setup), row["p50_ms"])
        for row in live
    ]
    print_rows(
        [_only(row, live_floor.FLOOR_COLUMNS) for row in rows],
        "the protocol's floor: the same batch in the simulator (no CPU cost, "
        + live_floor.links_of(setup)
        + ")",
    )


def report(setup: LiveSetup) -> list[dict[str, Any]]:
    rows = measure(setup)
    print(f"live swarm, one process per robot on loopback: {setup.describe()}")
    print_rows([_only(row, CLAIM_COLUMNS) for row in rows], "claims of a batch of 2N tasks")
    print_rows([_only(row, RESOURCE_COLUMNS) for row in rows], "messages, CPU, memory per process")
    print_rows([_only(row, SPLIT_COLUMNS) for row in rows], "time-to-claim split, p50 of each part")
    if setup.repeat > 1:
        print_rows(spread(rows), f"over {setup.repeat} runs of each size: median, min, max")
    base = rows[0]["robots"]
    title = f"against the baseline, {base} robots, same run" + (
        f"s (medians of {setup.repeat})" if setup.repeat > 1 else ""
    )
    print_rows(ratios(medians(rows)), title)
    if setup.floor:
        print_floor(setup, medians(rows))
    for row in rows:
        if not row["all_committed"]:
            print(
                f"{row['robots']} robots, run {row['run']}: only {row['committed']} claims"
                " committed in the limit"
            )
    return rows
