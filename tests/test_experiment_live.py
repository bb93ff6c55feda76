"""Experiments against the live runtime (issue 6, requirements 1, 2 and 6): slow, bounded.

* ``swarm experiment --mode live`` runs a one-robot-count grid end to end: the
  live swarm (``swarm.agent`` processes) and the live central baseline
  (``swarm.central_agent``: three executors and the allocator) each write one
  row with the promised columns; tasks get assigned and completed, with no
  violation, in both; the merged traces pass ``swarm check``; a rerun skips both
  rows without starting a process.
* The live central allocator SIGKILLed after the first tasks: the task that
  arrives later is never assigned to anyone.

Every process a test starts is recorded (a spy on ``Launch._spawn``) and
checked gone by PID afterwards.  All on 127.0.0.1; each run is bounded by its
horizon (8 s).  No timing thresholds: only counts and trace contents.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import pytest

from experiments.grid import load_experiment
from experiments.runner import CONTRACT, run_experiment
from swarm import trace as traces
from swarm.launch import Launch

pytestmark = pytest.mark.slow

BASE = (
    """
[scenario]
name = "live-tiny"
seed = 7
duration_s = 8.0
[allocation]
bundle_limit = 2
[world]
size = [20.0, 10.0]
[network]
topology = "full"
latency_ms = 5
"""
    + "".join(
        f"""
[[robots]]
id = "r{i}"
position = [{2 + 6 * i}.0, 2.0]
speed = 1.5
skills = ["transport"]
"""
        for i in range(3)
    )
    + "".join(
        f"""
[[tasks]]
id = "{name}"
position = [{x}.0, 7.0]
skill = "transport"
value = 50.0
duration = 1.5
arrival_s = {arrival}
"""
        for name, x, arrival in (("a", 3, 0.5), ("b", 9, 1.0), ("c", 15, 1.5), ("late", 10, 6.5))
    )
)

CONFIG = """
[experiment]
name = "{name}"
scenario = "{scenario}"
seeds = [1]
until_s = 8.0
[grid]
robots = [3]
tasks = [4]
topology = ["full"]
loss = [0.0]
latency_ms = [5]
faults = ["{faults}"]
algorithm = {algorithms}
[[faults.crash_allocator]]
at = 4.0
kind = "crash"
robot = "@allocator"
"""


@pytest.fixture
def spawned(monkeypatch):
    """Every process the launchers start, for the by-PID check afterwards."""
    procs = []
    original = Launch._spawn

    def spy(self, *args, **kwargs):
        proc = original(self, *args, **kwargs)
        procs.append(proc)
        return proc

    monkeypatch.setattr(Launch, "_spawn", spy)
    yield procs
    for proc in procs:
        assert proc.returncode is not None, f"pid {proc.pid} never reaped"
        with pytest.raises(ProcessLookupError):
            os.kill(proc.pid, 0)


def experiment(tmp_path: Path, name: str, faults: str, algorithms: str):
    base = tmp_path / "base.toml"
    base.write_text(BASE, encoding="utf-8")
    config = tmp_path / f"{name}.toml"
    text = CONFIG.format(name=name, scenario=base, faults=faults, algorithms=algorithms)
    config.write_text(text, encoding="utf-8")
    return load_experiment(config)


def rows(path: str) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_live_grid_runs_swarm_and_central_baseline(tmp_path, spawned):
    exp = experiment(tmp_path, "tiny-live", "none", '["cbba", "sga"]')
    summary = run_experiment(exp, tmp_path / "out", progress=False, mode="live")
    assert (summary["written"], summary["failed"]) == (2, [])
    modules = {proc.args[2] for proc in spawned}
    assert modules == {"swarm.agent", "swarm.central_agent"}, "both runtimes ran"
    started = len(spawned)  # 3 agents, 3 executors + the allocator; again if a start was slow
    table = {r["algorithm"]: r for r in rows(summary["csv"])}
    assert set(CONTRACT) <= set(table["sga"])
    for row in table.values():
        assert row["mode"] == "live" and row["violations"] == "0", row
        assert int(row["tasks_completed"]) >= 1, row
        assert row["assign_p50_s"] != "" and float(row["score"]) > 0, row
        assert int(row["messages"]) > 0, row
    assert int(table["sga"]["rounds"]) >= 1, "the allocator planned"
    assert table["cbba"]["claim_p50_s"] != "", "swarm rows time claims"
    for trace in sorted((tmp_path / "out" / "tiny-live-traces").glob("*.jsonl")):
        assert traces.check(traces.read(trace)) == [], trace
    central = traces.read(tmp_path / "out" / "tiny-live-traces" / "sga-3r-none-seed1.jsonl")
    assert {e["robot"] for e in central if e["event"] == "task_completed"} <= {"r0", "r1", "r2"}
    again = run_experiment(exp, tmp_path / "out", progress=False, mode="live")
    assert (again["written"], again["skipped"]) == (0, 2)
    assert len(spawned) == started, "a rerun starts nothing"


def test_killed_central_allocator_assigns_no_later_task(tmp_path, spawned):
    exp = experiment(tmp_path, "crash-live", "crash_allocator", '["sga"]')
    summary = run_experiment(exp, tmp_path / "out", progress=False, mode="live")
    assert (summary["written"], summary["failed"]) == (1, [])
    (row,) = rows(summary["csv"])
    assert row["violations"] == "0" and int(row["tasks_completed"]) >= 1, row
    events = traces.read(
        tmp_path / "out" / "crash-live-traces" / "sga-3r-crash_allocator-seed1.jsonl"
    )
    crashed = [e for e in events if e["event"] == "robot_crashed"]
    assert [e["robot"] for e in crashed] == ["central"]
    held = {t for e in events if e["event"] == "central_path" for t in e["path"]}
    assert {"a", "b", "c"} & held, "early tasks were assigned before the crash"
    assert "late" not in held, "nobody allocates after the allocator died"
    assert row["converged"] == "False"
