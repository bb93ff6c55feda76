"""One run of an experiment against the live runtime: real processes, the same CSV row.

Theory of operation
-------------------
``run_live_trial(trial, traces)`` builds the same fleet as the simulated run
(``experiments.trial.scaled_fleet``: same robots, tasks, positions, arrivals)
and writes it as a scenario (TOML text) whose ``[network]`` carries the
trial's link model, then runs it live on loopback for ``until_s`` seconds of
wall clock after the shared epoch:

* ``cbba`` and ``cbba-ledger``: the live swarm (``swarm.launch.Launch``, one
  ``swarm.agent`` per robot: asynchronous CBBA + Raft + the claim ledger; the
  live swarm always has the ledger -- the two differ only in what
  ``@allocator`` means, as in the simulator: nothing under ``cbba``, the Raft
  leader at the moment of the fault under ``cbba-ledger``);
* ``sga``, ``hungarian``, ``cnp``, ``greedy``: the live central baseline
  (``swarm.central_agent.CentralLaunch``), ``@allocator`` = its allocator.

A run starts only with every process up: if one has not published its
endpoint by the epoch (a loaded machine), the attempt is stopped there, before
any task arrives, and the run starts again with twice the start delay
(``START_ATTEMPTS``).  Both execute without the floor (no pymunk world process): a robot's work is
its task's duration, as ``consensus.robot`` does with ``drive=False``, so both
pay the same execution model.  Faults: the crash of ``@allocator`` -- the
only fault it may name live -- is found when it fires (the central process,
or the ledger's Raft leader at that moment), delivered by SIGKILL to its PID at
``at`` seconds after the epoch and recorded as ``robot_crashed`` in
``trace/faults.jsonl`` (a crashed process's executions end there, for the
checker).  Every other fault of the grid's
schedule (crash, restart, pause and resume of a robot, partitions, flaps, loss
bursts, clock skew) is written into the run's scenario, ``@robot`` resolved,
and played by the launcher as ``swarm run`` plays it (``swarm.live_faults``);
a restarted process rebinds its published endpoint.  Topology: the trial's
(the swarm's agents gossip CBBA tables to their graph neighbours only, as in
the simulator; the central baseline is a star either way).

A run counts if every process it did not crash wrote its final trace line
(``applied_log``); one SIGTERMed later, while its interpreter was still
exiting on a loaded machine, lost nothing.  Metrics, from the merged trace
(``metrics``); the launcher's process hygiene stops every child however the
run ends:

* ``score``: the assignment at the horizon, scored by the shared model --
  swarm: every task's latest committed claim, each robot's claims in token
  order; central: each surviving executor's last path.  Crashed robots are
  left out; tasks that break a window in that order are dropped
  (``feasible_paths``).  ``score_ratio``/``optimal_ratio`` as in the simulator.
* ``assign_p50_s``/``p95``: arrival to the first time a robot holds the task
  (committed claim; received assignment); ``claim_*`` the same for the swarm.
  ``converged``: every task the offline reference serves that arrived got
  held; ``converged_s`` when the last of them first did.
* ``tasks_completed``: distinct tasks with a committed completion (swarm) or a
  finished service (central); ``violations``: ``swarm.trace.check``;
  ``messages``/``delivered``/``dropped``: the processes' transport counters
  (the last status file of a killed process); ``bytes`` is not counted live.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import tomli_w

from consensus.allocation import Allocation
from consensus.errors import UsageError
from consensus.fleet import Fleet
from consensus.scoring import schedule, task_score
from experiments.central import ALLOCATORS, CENTRAL_ID
from experiments.execution import AVAILABILITY_WINDOW_S, percentile
from experiments.trial import (
    References,
    Trial,
    base_scenario,
    link_model,
    references,
    robot_index,
    scaled_fleet,
    score_columns,
)
from swarm import trace as traces
from swarm.central_agent import MIN_WORK_S, CentralLaunch
from swarm.launch import Launch
from swarm.scenario import Scenario, loads, robot_table, task_table

ALLOCATOR = "@allocator"
START_S_PER_PROCESS = 1.2
"""Seconds of one core one process needs to start (imports, with margin): the first
start delay.  ``start_delay_s`` in the row is the one the run used."""
START_ATTEMPTS = 4
"""A run whose processes are not all up by the epoch is stopped there (before any task
arrived) and started again with twice the delay, at most this many times."""
EXIT_S = 5.0
"""How long after the horizon the processes get to write their last lines and exit."""


# -- checking and building ----------------------------------------------------------------
def check_live(trial: Trial) -> None:
    """Refuse, with one sentence, what the live runtime cannot run."""
    for n, entry in enumerate(trial.schedule):
        if entry.get("robot") == ALLOCATOR and entry.get("kind") != "crash":
            raise UsageError(
                f"faults.{trial.faults}[{n}].kind: live, {ALLOCATOR} can only be crashed (it is "
                f"found when the fault fires), got {entry.get('kind')!r}"
            )


def scheduled_faults(trial: Trial, ids: Sequence[str]) -> list[dict[str, Any]]:
    """The trial's faults the launcher plays from the scenario (``swarm.live_faults``):
    every one but the crash of ``@allocator``, with ``@robot[:k]`` resolved to an id."""
    out = []
    for n, entry in enumerate(trial.schedule):
        target = entry.get("robot")
        if target == ALLOCATOR:
            continue  # Crashes finds the allocator (the leader, or central) when it fires
        if isinstance(target, str) and target.startswith("@robot"):
            entry = {**entry, "robot": ids[robot_index(target, len(ids), n)]}
        out.append(dict(entry))
    return out


def _range(base: Scenario, trial: Trial) -> float | None:
    return trial.range_m if trial.range_m is not None else base.network.range_m


def scenario_text(base: Scenario, fleet: Fleet, trial: Trial) -> str:
    """The trial's fleet and network as a scenario file (``swarm.scenario``'s contract)."""
    range_m = _range(base, trial)
    network = {
        "topology": trial.topology,
        **({} if range_m is None else {"range_m": range_m}),
        **link_model(base, trial).to_config(),
    }
    faults = scheduled_faults(trial, [r.id for r in fleet.robots])
    document = {
        "scenario": {
            "name": f"{base.name}-{trial.robots}r-{trial.tasks}t-seed{trial.seed}",
            "seed": trial.seed,
            "duration_s": trial.until_s,
        },
        "allocation": {"bundle_limit": trial.bundle_limit},
        "world": {"size": list(base.world.size), "robot_radius": base.world.robot_radius},
        "network": network,
        "robots": [robot_table(r) for r in fleet.robots],
        "tasks": [task_table(t) for t in fleet.tasks],
        **({"faults": faults} if faults else {}),
    }
    return tomli_w.dumps(document)


def start_delay(processes: int) -> float:
    return 1.5 + START_S_PER_PROCESS * processes / max(1, os.cpu_count() or 1)


# -- faults -------------------------------------------------------------------------------
class Crashes:
    """The trial's crash schedule, fired against the live processes as time passes."""

    def __init__(self, trial: Trial, run: Launch, ids: Sequence[str]) -> None:
        self.trial, self.run, self.ids = trial, run, list(ids)
        allocator = [e for e in trial.schedule if e.get("robot") == ALLOCATOR]
        self.pending = sorted(allocator, key=lambda e: float(e["at"]))
        self.crashed: list[str] = []
        self.ready = False
        self.log = run.run / "trace" / "faults.jsonl"

    def up(self) -> bool:
        """Every process of the run has published its endpoint."""
        if not self.ready:
            endpoints = self.run.run / "endpoints"
            self.ready = all((endpoints / name).exists() for name in self.run.procs)
        return self.ready

    def fire(self, elapsed: float) -> None:
        while self.up() and self.pending and float(self.pending[0]["at"]) <= elapsed:
            entry = self.pending.pop(0)
            target = self.target(str(entry["robot"]))
            if target is None or self.run.procs[target].poll() is not None:
                continue  # nothing to crash (cbba's @allocator, no leader) or already dead
            self.run.kill(target)
            self.run.procs[target].wait()  # reap it now; stop() finds it gone
            self.crashed.append(target)
            event = {"t": round(time.time() - self.run.epoch, 6), "robot": target}
            with open(self.log, "a", encoding="utf-8") as out:
                out.write(json.dumps({**event, "event": "robot_crashed"}, sort_keys=True) + "\n")

    def target(self, name: str) -> str | None:
        if name == "@allocator":
            if self.trial.algorithm in ALLOCATORS:
                return CENTRAL_ID
            return self.leader() if self.trial.algorithm == "cbba-ledger" else None
        if name.startswith("@robot"):
            _, _, k = name.partition(":")
            index = int(k) if k.isdigit() else 0 if not k else -1
            if not 0 <= index < len(self.ids):
                raise UsageError(f"faults.{self.trial.faults}: {name!r} names no robot")
            return self.ids[index]
        if name not in self.run.procs:
            raise UsageError(f"faults.{self.trial.faults}: {name!r} is not a robot of the run")
        return name

    def leader(self) -> str | None:
        leaders = [
            (s.get("term", 0), r)
            for r, s in self.run.statuses().items()
            if s.get("role") == "leader"
        ]
        return max(leaders)[1] if leaders else None


# -- one run ------------------------------------------------------------------------------
def run_live_trial(trial: Trial, traces_dir: Path | None = None) -> dict[str, Any]:
    """Run one grid point live; return the same metrics as ``run_trial``."""
    check_live(trial)
    began = time.perf_counter()
    base = base_scenario(trial.scenario)
    fleet = scaled_fleet(base, trial.robots, trial.tasks, trial.seed)
    refs = references(trial.scenario, trial.robots, trial.tasks, trial.seed, trial.bundle_limit)
    text = scenario_text(base, fleet, trial)
    delay = start_delay(trial.robots + (trial.algorithm in ALLOCATORS))
    for _ in range(START_ATTEMPTS):
        run, crashes = _launch(trial, text, delay, [r.id for r in fleet.robots])
        if crashes is not None:
            break
        shutil.rmtree(run.run)  # not every process was up by the epoch: start again, slower
        delay *= 2
    else:
        raise RuntimeError(
            f"live processes were not all up within a start delay of {delay / 2:.0f} s "
            f"({START_ATTEMPTS} attempts): the machine is too loaded for {trial.robots} robots"
        )
    events = traces.merge((run.run / "trace").glob("*.jsonl"))
    down = [*crashes.crashed, *sorted(run.control.faults.cuts.down)]  # at the end
    row = metrics(events, fleet, refs, trial, down, run.statuses())
    row["start_delay_s"], row["wall_s"] = round(delay, 2), round(time.perf_counter() - began, 4)
    finished = {e["robot"] for e in events if e["event"] == "applied_log"}
    unfinished = sorted(set(run.procs) - finished - set(down))
    if unfinished:  # a process that never wrote its last line: its trace is incomplete
        codes = {n: run.procs[n].returncode for n in unfinished}
        raise RuntimeError(
            f"live processes ended without their final trace line {codes}; logs in {run.run}"
        )
    if traces_dir is not None:
        traces_dir.mkdir(parents=True, exist_ok=True)
        name = f"{trial.algorithm}-{trial.robots}r-{trial.faults}-seed{trial.seed}.jsonl"
        traces.write(events, traces_dir / name)
    shutil.rmtree(run.run)
    return row


def _launch(
    trial: Trial, text: str, delay: float, ids: Sequence[str]
) -> tuple[Launch, Crashes | None]:
    """One attempt: the run and its crashes, or no crashes if a process missed the epoch
    (then the attempt was stopped at the epoch, before any task arrived)."""
    scenario = loads(text, "<live trial>")
    run: Launch = (
        CentralLaunch(scenario, text, trial.until_s, trial.seed, trial.algorithm, delay)
        if trial.algorithm in ALLOCATORS
        else Launch(scenario, text, trial.until_s, trial.seed, world=False, start_delay_s=delay)
    )
    crashes = Crashes(trial, run, ids)
    try:
        run.start()
        while time.time() < run.epoch and not crashes.up():
            run.control.serve(0.1)
        if not crashes.up():
            return run, None
        end = run.epoch + trial.until_s + EXIT_S  # processes end themselves at the horizon
        while time.time() < end and any(p.poll() is None for p in run.procs.values()):
            crashes.fire(time.time() - run.epoch)
            run.control.serve(0.1)
    finally:
        run.stop()
    return run, crashes


# -- metrics ------------------------------------------------------------------------------
def metrics(
    events: Sequence[Mapping[str, Any]],
    fleet: Fleet,
    refs: References,
    trial: Trial,
    crashed: Sequence[str],
    statuses: Mapping[str, Mapping[str, Any]],
) -> dict[str, Any]:
    central = trial.algorithm in ALLOCATORS
    held = _first(events, "central_path" if central else "claim_committed", fleet)
    done = _first(events, "task_completed" if central else "completion_committed", fleet)
    score = feasible_score(fleet, _final_paths(events, fleet, central, set(crashed)))
    arrival = {t.id: t.arrival for t in fleet.tasks}
    waits = [held[t] - arrival[t] for t in held]
    served = {
        fleet.tasks[j].id for j in refs.allocatable if arrival[fleet.tasks[j].id] < trial.until_s
    }
    converged = served <= set(held)
    counts: dict[str, int] = {}
    for status in statuses.values():
        for key, n in status.get("counts", {}).items():
            counts[key] = counts.get(key, 0) + n
    return {
        **score_columns(score, refs),
        "converged": converged,
        "converged_s": max((held[t] for t in served), default=0.0) if converged else None,
        "settle_s": _settle(held, served, arrival) if converged else None,
        "rounds": _plans(events) if central else None,
        "messages": counts.get("sent", 0),
        "delivered": counts.get("received", 0),
        "dropped": sum(n for k, n in counts.items() if k.startswith("dropped:")),
        "bytes": None,
        "live": trial.robots - len([c for c in crashed if c != CENTRAL_ID]),
        "tasks_completed": len(done),
        "realised_score": _realised(fleet, done),
        "makespan_s": max(done.values(), default=None),
        "deadline_misses": sum(
            1
            for t in fleet.tasks
            if t.arrival <= trial.until_s and t.id not in done and t.latest < trial.until_s
        ),
        "violations": len(traces.check(events)),
        "assign_p50_s": percentile(waits, 50),
        "assign_p95_s": percentile(waits, 95),
        "claim_p50_s": None if central else percentile(waits, 50),
        "claim_p95_s": None if central else percentile(waits, 95),
        "availability": _availability(held, served, arrival, trial.until_s),
        "completion_times": ";".join(f"{t:.2f}" for t in sorted(done.values())),
        "events": len(events),
    }


def _first(events: Sequence[Mapping[str, Any]], kind: str, fleet: Fleet) -> dict[str, float]:
    """Task id -> the first time an event of ``kind`` names it (paths name many)."""
    first: dict[str, float] = {}
    for e in events:
        if e["event"] == kind:
            for task in e.get("path", [e.get("task")]):
                if task in fleet.task_index:
                    first.setdefault(task, float(e["t"]))
    return first


def _final_paths(
    events: Sequence[Mapping[str, Any]], fleet: Fleet, central: bool, crashed: set[str]
) -> list[list[int]]:
    paths: dict[str, list[str]] = {}
    if central:
        for e in events:
            if e["event"] == "central_path":
                paths[e["robot"]] = list(e["path"])
    else:
        owner: dict[str, tuple[str, int]] = {}
        for e in events:
            if e["event"] == "claim_committed":
                owner[e["task"]] = (e["robot"], int(e["token"]))
        for task, (robot, _) in sorted(owner.items(), key=lambda kv: kv[1][1]):
            paths.setdefault(robot, []).append(task)
    return [
        [] if r.id in crashed else [fleet.task_index[t] for t in paths.get(r.id, [])]
        for r in fleet.robots
    ]


def feasible_paths(fleet: Fleet, paths: Sequence[Sequence[int]]) -> list[list[int]]:
    """Each path with the tasks dropped that its robot cannot do or that break a window."""
    kept: list[list[int]] = []
    for robot, path in enumerate(paths):
        mine: list[int] = []
        for task in path:
            ok = fleet.capability[robot, task] and task not in mine
            if ok and schedule(fleet, robot, [*mine, task]) is not None:
                mine.append(task)
        kept.append(mine)
    return kept


def feasible_score(fleet: Fleet, paths: Sequence[Sequence[int]]) -> float:
    return Allocation.from_paths(fleet, feasible_paths(fleet, paths), strict=False).score


def _realised(fleet: Fleet, done: Mapping[str, float]) -> float:
    """Scores earned, taking each service to start one work duration before it ended."""
    total = 0.0
    for task, at in done.items():
        j = fleet.task_index[task]
        total += task_score(fleet, j, at - max(float(fleet.duration[j]), MIN_WORK_S))
    return total


def _plans(events: Sequence[Mapping[str, Any]]) -> int:
    return sum(1 for e in events if e["event"] == "central_plan")


def _settle(held: Mapping[str, float], served: set[str], arrival: Mapping[str, float]) -> float:
    last = max((arrival[t] for t in served), default=0.0)
    return max(0.0, max((held[t] for t in served), default=0.0) - last)


def _availability(
    held: Mapping[str, float], served: set[str], arrival: Mapping[str, float], until: float
) -> float | None:
    window = AVAILABILITY_WINDOW_S
    judged = [t for t in served if arrival[t] <= until - window]
    if not judged:
        return None
    return sum(1 for t in judged if held.get(t, math.inf) - arrival[t] <= window) / len(judged)
