"""Experiments (issue 6): the central allocator, the grid runner, the plots.

* The central allocator in the simulator: with a perfect network it ends
  holding exactly the offline ``sga`` plan; crashed, it assigns nothing more
  (tasks that arrive later stay unassigned, no robot's path changes again);
  a crashed robot's tasks go to live robots once the allocator stops hearing it.
* The execution model: exact arrival and service times, a second robot at a
  task being served is a violation, one arriving after it is done drives for
  nothing.
* ``swarm experiment``: a tiny grid runs end to end in worker processes and
  writes the promised columns; a rerun adds nothing; an interrupted run keeps
  its finished rows, a torn last line is cut off, and a rerun completes the grid.
* ``swarm plot`` writes valid PNG files and says which figures it skipped.
* The live half without processes: ``--mode live`` refuses, before running
  anything, what the live runtime cannot run; the scenario it writes is the
  simulated fleet; the live metrics read assignments, completions, counters
  and overlapping executions from a trace; its score drops what breaks a window.
  (The live processes themselves: ``tests/test_experiment_live.py``, slow.)

No timing thresholds: only virtual time and counts are asserted.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from consensus.errors import UsageError
from consensus.fleet import Fleet, Robot, Task
from experiments import baselines, plots
from experiments.central import central_agrees, central_cores, star_graph, with_central
from experiments.commentary import scaling_commentary, verdict
from experiments.execution import Watcher
from experiments.grid import load_experiment
from experiments.live_trial import feasible_paths, feasible_score, metrics, scenario_text
from experiments.plots import plot_results
from experiments.runner import CONTRACT, experiment_command, run_experiment
from experiments.trial import (
    Trial,
    base_scenario,
    link_model,
    references,
    resolve_faults,
    robot_graph,
    run_trial,
    scaled_fleet,
)
from netsim.faults import FaultSchedule
from netsim.links import LinkModel
from netsim.sim import SimConfig, Simulator
from swarm import wire
from swarm.scenario import loads

REPO = Path(__file__).resolve().parents[1]
WAREHOUSE = str(REPO / "experiments" / "scenarios" / "warehouse.toml")
PNG = b"\x89PNG\r\n\x1a\n"

TINY = f"""
[experiment]
name = "tiny"
scenario = "{WAREHOUSE}"
seeds = [1]
until_s = 35.0

[grid]
robots = [3, 5]
tasks_per_robot = [2]
topology = ["full"]
loss = [0.0, 0.2]
latency_ms = [10]
faults = ["none", "crash_robot"]
algorithm = ["cbba", "sga"]

[[faults.crash_robot]]
at = 5.0
kind = "crash"
robot = "@robot"
"""
TINY_RUNS = 2 * 2 * 2 * 2


# -- the central allocator in the simulator ------------------------------------------------
def central_sim(fleet: Fleet, faults: FaultSchedule, observer=None, until: float = 40.0):
    sim_fleet = with_central(fleet, (40.0, 25.0))
    return Simulator(
        sim_fleet,
        star_graph(sim_fleet),
        3,
        wire.encode,
        wire.decode,
        seed=3,
        link=LinkModel.from_config({"latency_ms": 10}),
        faults=faults,
        config=SimConfig(until=until),
        observer=observer,
        core_factory=central_cores("sga", 3),
    )


@pytest.fixture(scope="module")
def fleet() -> Fleet:
    return scaled_fleet(base_scenario(WAREHOUSE), 5, 15, seed=1)


def crash(robot: str, at: float, ids) -> FaultSchedule:
    return FaultSchedule.from_config([{"at": at, "kind": "crash", "robot": robot}], ids)


def test_central_allocator_ends_with_the_offline_plan(fleet):
    sim = central_sim(fleet, FaultSchedule())
    result = sim.run()
    offline = baselines.sga(fleet, 3)
    held = [sim.robots[r].bidder.path for r in range(fleet.n_robots)]
    assert held == offline
    assert result.converged and central_agrees(sim)
    assert result.allocation.assignment == {
        t.id: r for t, r in zip(fleet.tasks, _owners(fleet, offline))
    }


def _owners(fleet, paths):
    owner = {j: fleet.robots[r].id for r, path in enumerate(paths) for j in path}
    return [owner.get(j) for j in range(fleet.n_tasks)]


def test_crashed_central_allocator_assigns_nothing_more(fleet):
    at = 8.0
    late = [j for j, t in enumerate(fleet.tasks) if t.arrival > at + 0.5]
    assert late, "the fleet must have tasks arriving after the crash"
    changes: list[float] = []
    before: dict[int, list[int]] = {}

    def watch(sim):
        for r in range(fleet.n_robots):
            if sim.robots[r] is None:
                continue  # not started yet
            path = list(sim.robots[r].bidder.path)
            if before.get(r) != path:
                changes.append(sim.now)
                before[r] = path

    ids = [r.id for r in fleet.robots] + ["central"]
    sim = central_sim(fleet, crash("central", at, ids), watch)
    sim.run()
    assert sim.robots[-1] is None
    assert max(changes) < at + 0.1  # the last Assign was on the wire when it crashed
    held = {j for r in range(fleet.n_robots) for j in sim.robots[r].bidder.path}
    assert not held & set(late)
    assert not central_agrees(sim)  # a dead allocator has not converged


def test_central_allocator_reassigns_a_crashed_robots_tasks(fleet):
    ids = [r.id for r in fleet.robots] + ["central"]
    first = central_sim(fleet, FaultSchedule())
    first.run()
    victim = max(range(fleet.n_robots), key=lambda r: len(first.robots[r].bidder.path))
    lost = set(first.robots[victim].bidder.path)
    sim = central_sim(fleet, crash(fleet.robots[victim].id, 20.0, ids), until=45.0)
    result = sim.run()
    allocator = sim.robots[-1]
    assert victim not in allocator.live(sim.local(len(ids) - 1))
    survivors = {j for r, core in enumerate(sim.robots[:-1]) if core for j in core.bidder.path}
    assert lost & survivors, "some of the dead robot's tasks went to live robots"
    assert result.converged and central_agrees(sim)


# -- the execution model -------------------------------------------------------------------
def one_task_world(robot_positions, duration):
    robots = tuple(
        Robot(id=f"r{i}", position=p, speed=1.0, skills=frozenset({"s"}))
        for i, p in enumerate(robot_positions)
    )
    task = Task(
        id="t0",
        position=(0.0, 0.0),
        skill="s",
        value=10.0,
        discount=0.0,
        earliest=0.0,
        latest=100.0,
        duration=duration,
    )
    fleet = Fleet(robots, (task,))
    cores = [SimpleNamespace(bidder=SimpleNamespace(path=[0])) for _ in robots]
    return fleet, SimpleNamespace(robots=cores, paused=[None] * len(robots), now=0.0)


def drive(fleet, sim, until):
    watcher = Watcher(fleet, fleet.n_robots)
    for k in range(int(until * 10) + 1):
        sim.now = k / 10
        watcher(sim)
    return watcher.finish(sim, until, {0})


def test_execution_model_times_one_service_exactly():
    fleet, sim = one_task_world([(3.0, 4.0)], duration=2.0)
    outcome = drive(fleet, sim, 10.0)
    assert outcome.completion_times == pytest.approx((7.0,))
    assert outcome.distance_m == pytest.approx(5.0)
    assert (outcome.tasks_completed, outcome.violations, outcome.availability) == (1, 0, 1.0)


@pytest.mark.parametrize(
    "second, duration, violations, distance",
    [
        ((6.0, 0.0), 10.0, 1, 11.0),  # arrives at 6 while the first serves [5, 15]
        ((20.0, 0.0), 2.0, 0, 25.0),  # arrives at 20, long after: drives for nothing
    ],
)
def test_execution_model_catches_double_service(second, duration, violations, distance):
    fleet, sim = one_task_world([(5.0, 0.0), second], duration)
    outcome = drive(fleet, sim, 30.0)
    assert outcome.tasks_completed == 1
    assert outcome.violations == violations
    assert outcome.distance_m == pytest.approx(distance)


# -- symbolic fault targets ----------------------------------------------------------------
@pytest.mark.parametrize(
    "algorithm, expected",
    [("sga", "central"), ("cbba-ledger", "r2"), ("cbba", None)],
)
def test_allocator_fault_target(algorithm, expected):
    schedule = ({"at": 4.0, "kind": "crash", "robot": "@allocator"},)
    trial = Trial(WAREHOUSE, algorithm, 3, 6, "full", 0.0, 10.0, "x", schedule, 1, 20.0, 3)
    ids = ["r0", "r1", "r2", "central"]
    faults = resolve_faults(trial, ids, lambda at, earlier: "r2")
    assert [f.robot for f in faults.faults] == ([expected] if expected else [])


# -- swarm experiment ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    config = root / "tiny.toml"
    config.write_text(TINY, encoding="utf-8")
    exp = load_experiment(config)
    summary = run_experiment(exp, root / "out", workers=2, progress=False)
    return exp, root, summary


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_tiny_grid_runs_end_to_end(tiny):
    exp, root, summary = tiny
    assert (summary["written"], summary["failed"], summary["interrupted"]) == (TINY_RUNS, [], False)
    table = rows(Path(summary["csv"]))
    assert len(table) == TINY_RUNS
    assert set(CONTRACT) <= set(table[0])
    assert {r["algorithm"] for r in table} == {"cbba", "sga"}
    assert {(r["robots"], r["tasks"]) for r in table} == {("3", "6"), ("5", "10")}
    for r in table:
        assert r["violations"] == "0", r
        assert r["commit"] and float(r["score"]) > 0 and int(r["messages"]) > 0
        assert float(r["score_ratio"]) <= 1.0 + 1e-9 or r["algorithm"] == "cbba"


def test_rerun_adds_nothing(tiny):
    exp, root, summary = tiny
    before = Path(summary["csv"]).read_bytes()
    again = run_experiment(exp, root / "out", workers=2, progress=False)
    assert (again["written"], again["skipped"]) == (0, TINY_RUNS)
    assert Path(summary["csv"]).read_bytes() == before


@pytest.mark.parametrize("workers", [1, 2])
def test_interrupted_run_keeps_finished_rows_and_resumes(tmp_path, workers):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY, encoding="utf-8")
    exp = load_experiment(config)
    seen = []

    def stop_after_three(row):
        seen.append(row)
        if len(seen) == 3:
            raise KeyboardInterrupt

    first = run_experiment(exp, tmp_path, workers=workers, progress=False, on_row=stop_after_three)
    assert first["interrupted"] and first["written"] == 3
    path = Path(first["csv"])
    assert len(rows(path)) == 3
    with open(path, "a", encoding="utf-8") as f:
        f.write("cbba,5,10,full,0.0,10.0,1,61")  # a row torn by a kill mid-write
    second = run_experiment(exp, tmp_path, workers=workers, progress=False)
    assert (second["skipped"], second["written"]) == (3, TINY_RUNS - 3)
    table = rows(path)
    keys = [(r["algorithm"], r["seed"], r["scenario_hash"]) for r in table]
    assert len(table) == TINY_RUNS == len(set(keys))


@pytest.mark.parametrize(
    "change, field",
    [
        (
            ('kind = "crash"\nrobot = "@robot"', 'kind = "pause"\nrobot = "@allocator"'),
            "faults.crash_robot[0].kind: live, @allocator can only be crashed",
        ),
    ],
)
def test_live_mode_refuses_what_the_runtime_cannot_run(tmp_path, change, field):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY.replace(*change), encoding="utf-8")
    args = argparse.Namespace(
        config=str(config), mode="live", workers=None, out=str(tmp_path), quiet=True
    )
    with pytest.raises(UsageError, match=re.escape(field)):
        experiment_command(args)
    assert not (tmp_path / "tiny.csv").exists(), "refused before anything ran"


@pytest.mark.parametrize(
    "grid, field",
    [
        ('robots = [3]\ncolour = ["red"]', "grid.colour"),
        ("robots = [0]", "grid.robots[0]"),
        ("robots = [3, 100000]", "grid.robots[1]"),  # accepted, it never finished
        ("tasks = [6000]", "grid.tasks[0]"),
        ('algorithm = ["cbba", "magic"]', "grid.algorithm[1]"),
        ('faults = ["nope"]', "grid.faults[0]"),
        ("loss = [1.5]", "grid.loss[0]"),
        # refused at load, not by every trial (before: a 'star' row and exit 0 with
        # greedy, every cbba trial failed; a bad schedule failed per trial) ...
        ('topology = ["star"]\nalgorithm = ["greedy"]', "grid.topology[0]"),
        ('topology = ["full", "edges"]\nalgorithm = ["cbba"]', "grid.topology[1]"),
        ('faults = ["boom"]\n[[faults.boom]]\nat = 1.0\nkind = "explode"', "faults.boom[0].kind"),
        (
            'faults = ["boom"]\n[[faults.boom]]\nat = 1.0\nkind = "crash"\nrobot = "nobody"',
            "faults.boom[0].robot",
        ),
        (
            'robots = [3]\nfaults = ["boom"]\n[[faults.boom]]\nat = 1.0\nkind = "pause"\n'
            'robot = "@allocator"\nuntil = 0.5',
            "faults.boom[0].until",
        ),
        # ... and a value listed twice (it wrote the same rows twice)
        ("robots = [3, 5, 3]", "grid.robots[2]"),
        ("loss = [0, 0.0]", "grid.loss[1]"),
        ('algorithm = ["sga", "sga"]', "grid.algorithm[1]"),
    ],
)
def test_bad_config_names_the_field(tmp_path, grid, field):
    config = tmp_path / "bad.toml"
    config.write_text(f'[experiment]\nscenario = "{WAREHOUSE}"\n[grid]\n{grid}\n')
    with pytest.raises(UsageError, match=re.escape(f"bad.toml: {field}: ")):
        load_experiment(config)


def test_an_out_whose_csv_is_a_directory_is_refused_before_anything_runs(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY, encoding="utf-8")
    (tmp_path / "tiny.csv").mkdir()
    args = argparse.Namespace(
        config=str(config), mode="sim", workers=None, out=str(tmp_path), quiet=True
    )
    with pytest.raises(UsageError, match=re.escape("tiny.csv: a directory, not a CSV")):
        experiment_command(args)


def test_a_seed_listed_twice_is_refused(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text(f'[experiment]\nscenario = "{WAREHOUSE}"\nseeds = [1, 1]\n')
    with pytest.raises(
        UsageError, match=re.escape("bad.toml: experiment.seeds[1]: 1 is listed twice")
    ):
        load_experiment(config)


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("../evil", 'no "/" or NUL'),
        ("/tmp/absolute", 'no "/" or NUL'),
        (".hidden", 'not starting with "."'),
    ],
)
def test_an_experiment_name_that_would_write_outside_out_is_refused(tmp_path, name, expected):
    """The CSV is OUT/NAME.csv: ``name = "../evil"`` wrote beside --out, and an
    absolute name wherever it pointed (the bug hunt)."""
    config = tmp_path / "bad.toml"
    config.write_text(f'[experiment]\nname = "{name}"\nscenario = "{WAREHOUSE}"\nseeds = [1]\n')
    with pytest.raises(UsageError, match=re.escape("experiment.name: expected a name usable")):
        load_experiment(config)
    with pytest.raises(UsageError, match=re.escape(expected)):
        load_experiment(config)


# -- swarm plot ----------------------------------------------------------------------------
def test_plot_writes_png_files(tiny, tmp_path, capsys):
    _, _, summary = tiny
    written = plot_results(Path(summary["csv"]), tmp_path)
    names = {p.name for p in written}
    assert {
        "score_ratio_vs_robots.png",
        "convergence_vs_robots.png",
        "messages_per_robot_vs_robots.png",
        "score_ratio_vs_loss.png",
        "completions_over_time.png",
        "availability_by_faults.png",
    } <= names
    for path in written:
        assert path.read_bytes()[:8] == PNG and path.stat().st_size > 1000
    assert "skipped score_ratio_vs_latency.png" in capsys.readouterr().out


def write_rows(table: list[dict[str, str]], path: Path) -> Path:
    """Results rows, edited by a test, written back as a CSV ``swarm plot`` reads."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    return path


def test_plot_says_why_it_skips_the_completions_figure(tiny, tmp_path, capsys):
    """Rows with fault schedules but no completion: the skip named the schedules
    ('no fault schedule besides none') where the cause was the completions."""
    _, _, summary = tiny
    table = rows(Path(summary["csv"]))
    assert {r["faults"] for r in table} - {"none"}, "the tiny grid has a schedule"
    for r in table:
        r["completion_times"] = ""
    plot_results(write_rows(table, tmp_path / "nothing-done.csv"), tmp_path)
    out = capsys.readouterr().out
    assert "skipped completions_over_time.png: no run of the rows kept completed a task" in out
    assert "besides none" not in out.split("completions_over_time.png")[1].splitlines()[0]


def test_plot_legend_keeps_an_algorithm_none_of_whose_runs_converged(tiny, tmp_path, monkeypatch):
    """Every sga run unconverged: sga had no points in convergence_vs_loss.png and was
    dropped from its legend, with no word of its runs that did not converge."""
    _, _, summary = tiny
    table = rows(Path(summary["csv"]))
    for r in table:
        if r["algorithm"] == "sga":
            r["converged"] = "False"
    path = write_rows(table, tmp_path / "unconverged.csv")
    legends = {}
    save = plots._save

    def keep_legend(fig, out):
        legend = fig.axes[-1].get_legend()
        legends[out.name] = [t.get_text() for t in legend.get_texts()] if legend else []
        return save(fig, out)

    monkeypatch.setattr(plots, "_save", keep_legend)
    plot_results(path, tmp_path)
    entries = legends["convergence_vs_loss.png"]
    assert "sga (2 of 2 runs not converged)" in entries, entries
    assert any(e.startswith("cbba") for e in entries), entries
    assert "sga" in legends["score_ratio_vs_loss.png"], "unconverged runs still have scores"


def test_plot_refuses_a_file_that_is_not_results(tmp_path):
    junk = tmp_path / "junk.csv"
    junk.write_text("a,b\n1,2\n")
    with pytest.raises(UsageError, match="swarm experiment"):
        plot_results(junk, tmp_path)


GOOD_CSV = Path(__file__).parent.parent / "docs" / "data" / "scaling.csv"


@pytest.mark.parametrize(
    "tail, error",
    [
        ("greedy,xx,yy\n", "line 74: robots: expected a number, got 'xx'"),
        ("greedy,5,10,full,0.0,20.0,1,lots\n", "line 74: score: expected a number, got 'lots'"),
        ("greedy,5,10\n", "line 74: topology: missing"),
    ],
)
def test_plot_refuses_a_bad_row_naming_the_file_and_the_line(tmp_path, tail, error):
    """A valid experiment CSV plus the row ``greedy,xx,yy`` crashed with
    ``TypeError: '<' not supported between 'NoneType' and 'float'``."""
    bad = tmp_path / "bad.csv"
    bad.write_text(GOOD_CSV.read_text(encoding="utf-8") + tail, encoding="utf-8")
    with pytest.raises(UsageError, match=re.escape(f"{bad}: {error}")):
        plot_results(bad, tmp_path)
    assert not list(tmp_path.glob("*.png")), "refused before any figure"


def test_plot_refuses_a_file_that_is_not_utf8(tmp_path):
    """Bytes 00 ff fe: a UnicodeDecodeError traceback before."""
    bad = tmp_path / "bin.csv"
    bad.write_bytes(b"\x00\xff\xfe")
    with pytest.raises(UsageError, match=re.escape(f"{bad}: not UTF-8 text (byte 1)")):
        plot_results(bad, tmp_path)


def test_scaled_fleet_keeps_kinds_and_varies_with_the_seed():
    base = base_scenario(WAREHOUSE)
    one, two = scaled_fleet(base, 12, 40, 1), scaled_fleet(base, 12, 40, 2)
    assert [r.id for r in one.robots][:5] == [r.id for r in base.robots]
    assert one.robots[7].skills == base.robots[2].skills and one.robots[7].id.endswith("~1")
    assert [t.skill for t in one.tasks] == [
        base.tasks[j % len(base.tasks)].skill for j in range(40)
    ]
    assert not np.allclose(one.robot_task_distance, two.robot_task_distance)


@pytest.mark.parametrize("algorithm", ["cbba", "greedy"])
def test_a_trial_is_a_function_of_its_inputs(algorithm):
    schedule = ({"at": 5.0, "kind": "crash", "robot": "@robot"},)
    trial = Trial(WAREHOUSE, algorithm, 4, 8, "ring", 0.1, 20.0, "c", schedule, 7, 30.0, 2)
    first, second = run_trial(trial), run_trial(trial)
    first.pop("wall_s"), second.pop("wall_s")
    assert first == second


# -- the live half, without processes: the scenario it writes, the metrics it reads ----------
def live_trial(algorithm: str = "sga", robots: int = 3, tasks: int = 4) -> Trial:
    return Trial(WAREHOUSE, algorithm, robots, tasks, "full", 0.1, 20.0, "none", (), 5, 30.0, 2)


def test_live_scenario_text_is_the_simulated_fleet():
    trial = live_trial(robots=7, tasks=20)
    base = base_scenario(WAREHOUSE)
    scenario = loads(scenario_text(base, scaled_fleet(base, 7, 20, 5), trial))
    fleet = scaled_fleet(base, 7, 20, 5)
    assert (scenario.robots, scenario.tasks) == (fleet.robots, fleet.tasks)
    assert scenario.network.link == link_model(base, trial)
    assert (scenario.duration_s, scenario.bundle_limit) == (30.0, 2)


@pytest.mark.parametrize("topology", ["ring", "line", "grid", "range", "full"])
def test_live_scenario_text_keeps_the_trials_topology(topology):
    base = base_scenario(WAREHOUSE)
    fleet = scaled_fleet(base, 7, 20, 5)
    trial = dataclasses.replace(live_trial(robots=7, tasks=20), topology=topology, range_m=15.0)
    scenario = loads(scenario_text(base, fleet, trial))
    assert sorted(scenario.graph().edges) == sorted(robot_graph(fleet, trial, base).edges)


def at(t: float, robot: str, event: str, **fields) -> dict:
    return {"t": t, "robot": robot, "event": event, **fields}


def test_live_metrics_read_assignments_completions_and_overlaps():
    trial = live_trial()
    base = base_scenario(WAREHOUSE)
    fleet = scaled_fleet(base, 3, 4, 5)
    refs = references(WAREHOUSE, 3, 4, 5, 2)
    first, r0, r1 = fleet.tasks[0], fleet.robots[0].id, fleet.robots[1].id
    capable = [r.id for r in fleet.robots if first.skill in r.skills]
    assert len(capable) >= 2, "the warehouse's first task has two capable robots"
    events = [
        at(first.arrival + 0.25, capable[0], "central_path", path=[first.id]),
        at(first.arrival + 0.3, capable[0], "task_started", task=first.id, token=1),
        at(first.arrival + 9.0, capable[0], "task_completed", task=first.id, token=1),
    ]
    statuses = {r0: {"counts": {"sent": 5, "dropped:loss": 1}}, r1: {"counts": {"sent": 2}}}
    row = metrics(events, fleet, refs, trial, [], statuses)
    assert row["tasks_completed"] == 1 and row["violations"] == 0
    assert row["assign_p50_s"] == pytest.approx(0.25)
    assert (row["messages"], row["dropped"]) == (7, 1)
    assert row["score"] > 0 and row["rounds"] == 0
    assert row["converged"] is (refs.allocatable <= {0})
    overlap = [*events, at(first.arrival + 1.0, capable[1], "task_started", task=first.id, token=2)]
    assert (
        metrics(sorted(overlap, key=lambda e: e["t"]), fleet, refs, trial, [], statuses)[
            "violations"
        ]
        == 1
    )


def test_live_score_drops_what_breaks_a_window():
    def task(name: str, x: float) -> Task:
        window = {"earliest": 0.0, "latest": 5.0, "duration": 0.0, "discount": 0.0}
        return Task(id=name, position=(x, 0.0), skill="s", value=10.0, **window)

    robot = Robot(id="r", position=(0.0, 0.0), speed=1.0, skills=frozenset({"s"}))
    fleet = Fleet((robot,), (task("near", 1.0), task("far", 100.0)))
    assert feasible_paths(fleet, [[1, 0]]) == [[0]]
    assert feasible_score(fleet, [[1, 0]]) == pytest.approx(10.0)


# -- docs/results.md: the words follow the numbers ------------------------------------------
def scaling_rows(cbba_ratio: dict[int, float], cbba_messages: float) -> list[dict]:
    def row(algorithm: str, robots: int, ratio: float, messages: float) -> dict:
        return {
            "algorithm": algorithm,
            "robots": robots,
            "score_ratio": ratio,
            "messages": messages * robots,
            "converged_s": 10.0 + robots,
        }

    return [
        *(row("cbba", n, r, cbba_messages) for n, r in cbba_ratio.items()),
        *(row("sga", n, 1.0, 10.0) for n in cbba_ratio),
    ]


@pytest.mark.parametrize(
    "ratios, messages, words",
    [
        ({5: 0.9, 10: 1.1}, 100.0, ["is lower than sga's", "is higher than sga's", "more than"]),
        ({5: 1.2, 10: 0.8}, 1.0, ["is higher than sga's", "is lower than sga's", "fewer than"]),
        ({5: 1.0, 10: 1.0}, 10.0, ["about the same as sga's", "about the same as sga's", "about"]),
    ],
)
def test_results_commentary_follows_the_numbers(ratios, messages, words):
    lines = scaling_commentary(scaling_rows(ratios, messages))
    assert words[0] in lines[0] and words[1] in lines[1], lines
    assert words[2] in lines[2] and "longer than at 5 robots" in lines[3], lines


@pytest.mark.parametrize(
    "mine, theirs, better, expected",
    [
        (2.0, 1.0, "higher", "swarm wins"),
        (2.0, 1.0, "lower", "swarm loses"),
        (1.0, 2.0, "lower", "swarm wins"),
        (1.0, 1.001, "higher", "tie"),
    ],
)
def test_verdicts_pick_the_winner_from_the_values(mine, theirs, better, expected):
    assert verdict(mine, theirs, better) == expected


def test_live_scenario_text_carries_the_grids_faults_but_the_allocators_crash():
    base = base_scenario(WAREHOUSE)
    fleet = scaled_fleet(base, 4, 8, 5)
    ids = [r.id for r in fleet.robots]
    schedule = (
        {"at": 2.0, "kind": "partition", "groups": [[ids[0]], ids[1:]]},
        {"at": 3.0, "kind": "crash", "robot": "@robot:1"},
        {"at": 4.0, "kind": "crash", "robot": "@allocator"},
        {"at": 6.0, "kind": "restart", "robot": "@robot:1"},
    )
    trial = dataclasses.replace(live_trial(robots=4, tasks=8), faults="mixed", schedule=schedule)
    faults = loads(scenario_text(base, fleet, trial)).faults.faults
    assert [(f.kind, f.robot) for f in faults] == [
        ("partition", None),
        ("crash", ids[1]),
        ("restart", ids[1]),
    ], "the allocator's crash is fired by the trial when it comes (the leader then)"


def test_the_completions_band_never_dips_below_zero_tasks():
    """Three seeds, one finishing two tasks early and two none: the mean's t-interval
    reaches below 0 there, a count's band does not."""
    from experiments.plots import _completion_curve

    class Axes:
        def plot(self, *args, **kwargs) -> None:
            self.mean = args[1]

        def fill_between(self, grid, low, high, **kwargs) -> None:
            self.low, self.high = low, high

    ax = Axes()
    _completion_curve(ax, [0.0, 5.0, 10.0], [[1.0, 2.0], [], []], "cbba", "C0")
    assert ax.mean[1] == pytest.approx(2 / 3) and min(ax.low) == 0.0
    assert all(lo <= m <= hi for lo, m, hi in zip(ax.low, ax.mean, ax.high, strict=True))
    assert ax.high[1] > 2.0  # the upper side is the interval's own


def test_rows_written_into_the_checkout_do_not_make_the_commit_read_dirty(tmp_path, monkeypatch):
    """``experiments.results`` writes each study's CSV into the tracked docs/data: a
    change there does not count, a change anywhere else still does."""
    import subprocess

    from experiments import runner

    def git(*args: str) -> None:
        subprocess.run(
            ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
            cwd=tmp_path,
            check=True,
            capture_output=True,
        )

    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "study.csv").write_text("a\n")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-q", "-m", "start")
    monkeypatch.setattr(runner, "REPO", tmp_path.resolve())
    clean = runner.commit()
    assert re.fullmatch(r"[0-9a-f]{40}", clean)
    (tmp_path / "data" / "study.csv").write_text("a\n1\n")
    assert runner.commit() == clean + "-dirty"
    assert runner.commit(ignore=[tmp_path / "data"]) == clean
    assert runner.commit(ignore=[tmp_path]) == clean + "-dirty", "never ignore the whole tree"
    (tmp_path / "code.py").write_text("x = 2\n")
    assert runner.commit(ignore=[tmp_path / "data"]) == clean + "-dirty"


def test_a_study_names_the_commits_its_rows_were_measured_on():
    from experiments.results import measured_on

    rows = [{"commit": "b"}, {"commit": "a"}, {"commit": "b"}, {"commit": ""}]
    assert measured_on(rows) == "`b` (2 rows), `a` (1 row), `unknown` (1 row)"
    assert measured_on([{"commit": "a"}] * 3) == "`a`"


def test_a_studys_rows_ignore_the_figures_and_page_the_results_command_writes(
    monkeypatch, tmp_path
):
    """``experiments.results`` draws each study's figures into docs/ before running the
    next study: the next study's rows must not read "-dirty" for that reason, so it
    hands ``run_experiment`` the docs directory as written, with the CSV directory."""
    from experiments import results

    seen = {}

    def fake_run(exp, out, **kwargs):
        seen.update(kwargs, out=out)
        raise KeyboardInterrupt  # stop before reading rows: only the call matters here

    monkeypatch.setattr(results, "run_experiment", fake_run)
    with pytest.raises(KeyboardInterrupt):
        results.run_study(
            "crash", "sim", tmp_path / "data", tmp_path / "docs" / "figures", fast=True, reuse=False
        )
    assert seen["out"] == tmp_path / "data" and seen["written"] == [tmp_path / "docs"]
