"""The quorum ledger in the simulator (Raft issue, requirements 5, 7 and 8).

CBBA decides who should do a task; the ledger who may.  These runs drive
``RobotNode`` (CBBA + Raft + ledger) through ``netsim.sim`` with every safety
checker on after every event (``SimConfig(check=True)``): Raft's Figure 3
and "no two robots execute one task at overlapping times, at most one
completion per task".  A violation raises ``netsim.invariants.Violation``.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from consensus.async_cbba import AsyncConfig
from consensus.robot import NodeConfig
from consensus.scoring import path_score, schedule
from experiments.baselines import sga
from experiments.bench_live import LiveSetup, batch_scenario
from experiments.live_floor import batch_simulator
from netsim.invariants import ExecutionChecker, Violation
from netsim.sim import SimConfig, Simulator
from swarm import wire
from swarm.agent import REPAIR_FANOUT
from swarm.campaign import build, campaign, run_seed
from swarm.cli import main
from swarm.scenario import load
from swarm.simulate import simulator
from tests.fleets import TWO_ROBOTS

LOSSY = "experiments/scenarios/lossy-partition.toml"
RAFT_BUG_BUDGET = {"commit_without_quorum": 12, "skip_vote_term_check": 38}
"""Each planted Raft bug is caught by the campaign within this many seeds (0, 1, ...).
Measured over seeds 0-59: commit_without_quorum in 16 (first: seed 2), as state
machine safety.  skip_vote_term_check, as election safety, in 21 of seeds 0-239
(8.8 %; first: seed 0, then 8).  Which seeds catch a bug moves with any change to the
message pattern, because the link models draw per message: before a robot's own
new bids went out at once (``AsyncBidder._bids_anew``) it was 6 of seeds 0-59,
first seed 1.
The ledger's planted bugs are shown caught in tests/test_ledger_properties.py:
robots only claim tasks their replica shows open, so in whole-system runs the
ledger's own open check is rarely the last line of defence."""


def checked(until: float) -> SimConfig:
    """CBBA + Raft + ledger, every safety checker after every event."""
    return SimConfig(until=until, ledger=NodeConfig(), check=True)


def ledger_run(path: str, until: float, seed: int = 1):
    scenario = load(path)
    sim = simulator(
        scenario,
        seed=seed,
        faults=scenario.faults,
        config=SimConfig(until=until, ledger=NodeConfig(), check=True),
    )
    return sim, sim.run()


def test_partition_crash_and_heal_every_task_done_once():
    sim, result = ledger_run("experiments/scenarios/lossy-partition.toml", 60.0)
    events = [e["event"] for e in result.trace]
    assert "partition" in events and "heal" in events and "robot_crashed" in events
    done = {e["task"] for e in result.trace if e["event"] == "completion_committed"}
    assert done == {t.id for t in sim.fleet.tasks}
    replica = max((c for c in sim.robots if c), key=lambda c: len(c.applied))
    assert replica.counts["complete_accepted"] == len(sim.fleet.tasks)
    assert all(replica.ledger.task_status(t.id) == "done" for t in sim.fleet.tasks)


def test_replicas_apply_prefixes_of_one_log():
    sim, _ = ledger_run("experiments/scenarios/lossy-partition.toml", 40.0, seed=2)
    logs = [[(e.index, e.term) for e in c.applied] for c in sim.robots if c is not None]
    longest = max(logs, key=len)
    assert all(log == longest[: len(log)] for log in logs)
    assert len(longest) > 20


def test_claims_on_a_minority_never_commit():
    """Two robots cut off from three: nothing they propose commits until the heal."""
    scenario = load("experiments/scenarios/lossy-partition.toml")
    from netsim.faults import FaultSchedule

    faults = FaultSchedule.from_config(
        [{"at": 0.0, "kind": "partition", "groups": [["r0", "r1"], ["r2", "r3", "r4"]]}],
        [r.id for r in scenario.robots],
    )
    sim = simulator(
        scenario,
        seed=4,
        faults=faults,
        config=SimConfig(until=25.0, ledger=NodeConfig(), check=True),
    )
    result = sim.run()
    minority = {"r0", "r1"}
    claims = [e for e in result.trace if e["event"] == "claim_committed"]
    assert claims, "the majority must keep working"
    assert all(e["robot"] not in minority for e in claims)
    assert all(e["robot"] not in minority for e in result.trace if e["event"] == "task_started")


def test_the_execution_checker_can_fail():
    checker = ExecutionChecker()
    checker.feed([{"t": 1.0, "robot": "a", "event": "task_started", "task": "t", "token": 3}])
    with pytest.raises(Violation, match="double execution"):
        checker.feed([{"t": 2.0, "robot": "b", "event": "task_started", "task": "t", "token": 9}])
    checker = ExecutionChecker()
    checker.feed(
        [
            {"t": 1.0, "robot": "a", "event": "task_started", "task": "t", "token": 3},
            {"t": 2.0, "robot": "a", "event": "fenced", "task": "t", "token": 3},
            {"t": 3.0, "robot": "b", "event": "task_started", "task": "t", "token": 9},
            {"t": 4.0, "robot": "b", "event": "completion_committed", "task": "t", "token": 9},
        ]
    )
    with pytest.raises(Violation, match="double completion"):
        checker.feed(
            [{"t": 5.0, "robot": "a", "event": "completion_committed", "task": "t", "token": 3}]
        )


@pytest.mark.parametrize("bug", sorted(RAFT_BUG_BUDGET))
def test_planted_raft_bugs_are_caught_by_the_campaign(bug):
    caught = next((s for s in range(RAFT_BUG_BUDGET[bug]) if run_seed(s, bug).violation), None)
    assert caught is not None, f"{bug} not caught within {RAFT_BUG_BUDGET[bug]} seeds"
    clean = [run_seed(s).violation for s in range(caught + 1)]
    assert clean == [None] * (caught + 1), "the correct code must pass the same seeds"


def test_same_seed_same_campaign_outcome():
    assert run_seed(3) == run_seed(3)


@pytest.mark.slow
def test_a_thousand_random_fault_schedules_without_a_violation():
    """CI's campaign: 1,000 seeds, every checker after every event (~2 min on 2 cores)."""
    done = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "faults", "--sim", "--seeds", "1000", "--json"],
        capture_output=True,
        text=True,
        timeout=1500,
        check=False,
    )
    report = json.loads(done.stdout)
    assert report["seeds"] == 1000
    assert report["violations"] == 0, report["failures"][:5]
    assert report["tasks_completed"] > 1000
    assert done.returncode == 0


@pytest.mark.slow
def test_random_schedules_with_lying_robots_without_a_violation():
    """``swarm faults --sim --lies``: schedules may also make a robot lie in CBBA
    (``netsim.lies``).  300 seeds, 0 violations (1,000 took 116 s with 0), and lies
    were in the schedules; the default schedules have none."""
    argv = [sys.executable, "-m", "swarm.cli", "faults", "--sim", "--seeds", "300", "--lies"]
    done = subprocess.run(
        [*argv, "--json"], capture_output=True, text=True, timeout=900, check=False
    )
    report = json.loads(done.stdout)
    assert (report["seeds"], report["lies"], done.returncode) == (300, True, 0)
    assert report["violations"] == 0, report["failures"][:5]
    lying = [
        s for s in range(300) if any(f.kind == "lie" for f in build(s, lies=True).schedule.faults)
    ]
    assert len(lying) > 50
    assert not any(f.kind == "lie" for s in range(50) for f in build(s).schedule.faults)


def test_a_lying_seeds_replay_names_the_lies(capsys):
    """Seed 54 with lies and the ledger's open check planted away runs a task twice
    (of seeds 0-199: 54 and 107; without lies 107 alone): its replay command carries
    ``--lies`` and reruns it."""
    bug = "claim_without_open_check"
    report = campaign(range(54, 55), bug, workers=1, lies=True)
    (failure,) = report["failures"]
    assert failure["replay"].endswith("--lies")
    assert main([*failure["replay"].split()[1:], "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["failures"][0]["detail"] == failure["detail"]
    assert run_seed(54, bug).violation is None, "the same seed without lies"


def test_a_failing_seeds_replay_command_reruns_that_seed_alone(capsys):
    """The campaign's ``replay`` for a failure is a command line that reruns exactly
    that seed (one seed, the same violation), and the failing seed still counts the
    tasks it completed before the violation stopped it."""
    bug = "commit_without_quorum"
    report = campaign(range(RAFT_BUG_BUDGET[bug]), bug, workers=1)
    assert report["seeds"] == RAFT_BUG_BUDGET[bug] and report["plant"] == bug
    failure = report["failures"][0]
    argv = failure["replay"].split()
    assert argv[:2] == ["swarm", "faults"] and "--trace" not in argv
    assert main([*argv[1:], "--json"]) == 1
    replayed = json.loads(capsys.readouterr().out)
    assert (replayed["seeds"], replayed["first_seed"]) == (1, failure["seed"])
    assert replayed["failures"][0]["property"] == failure["property"]
    assert replayed["failures"][0]["detail"] == failure["detail"]
    outcome = run_seed(failure["seed"], bug)
    sim = build(failure["seed"], bug)
    with pytest.raises(Violation):
        sim.run()
    completed = sum(e["event"] == "task_completed" for e in sim.trace)
    assert outcome.done == completed and replayed["tasks_completed"] == completed


def test_a_failing_seeds_trace_fails_swarm_check_and_a_clean_ones_passes(tmp_path, capsys):
    """``swarm faults --trace`` ends the trace with every running replica's applied
    log, as a live run's agents do, so ``swarm check`` sees what the campaign saw: a
    commit without a quorum leaves replicas whose applied logs diverge."""
    bug = "commit_without_quorum"
    seed = next(s for s in range(RAFT_BUG_BUDGET[bug]) if run_seed(s, bug).violation)
    traces = {}
    for name, plant in (("buggy", ["--plant", bug]), ("clean", [])):
        traces[name] = tmp_path / f"{name}.jsonl"
        argv = ["faults", "--sim", "--seed", str(seed), *plant, "--trace", str(traces[name])]
        assert main(argv) == (1 if plant else 0)
        events = [json.loads(line) for line in traces[name].read_text().splitlines()]
        assert sum(e["event"] == "applied_log" for e in events) >= 3  # a quorum's at least
    capsys.readouterr()
    assert main(["check", str(traces["buggy"])]) == 1
    assert "applied logs diverge" in capsys.readouterr().out
    assert main(["check", str(traces["clean"])]) == 0


def test_a_ledger_sim_trace_passes_swarm_check_with_every_running_replicas_log(tmp_path):
    trace = tmp_path / "t.jsonl"
    assert main(["sim", str(LOSSY), "--ledger", "--until", "20", "--trace", str(trace)]) == 0
    events = [json.loads(line) for line in trace.read_text().splitlines()]
    logs = [e for e in events if e["event"] == "applied_log"]
    assert sorted(e["robot"] for e in logs) == sorted(r.id for r in load(LOSSY).robots)
    assert all(e["entries"] for e in logs) and events[-1]["event"] == "sim_ended"
    assert main(["check", str(trace)]) == 0


def test_a_seed_given_alone_is_one_seed(capsys):
    assert main(["faults", "--sim", "--seed", "5", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert (report["seeds"], report["first_seed"]) == (1, 5)


def test_a_robot_paused_past_its_lease_is_fenced_and_its_task_reassigned():
    """SIGSTOP while executing: the leader expires it, another robot takes the task,
    and on resume the paused robot fences instead of carrying on."""
    from netsim.faults import FaultSchedule

    scenario = load("experiments/scenarios/lossy-partition.toml")
    probe, _ = ledger_run("experiments/scenarios/lossy-partition.toml", 2.8, seed=5)
    started = [e for e in probe.trace if e["event"] == "task_started"]
    assert started, "fixture: some robot starts a task within 2.8 s"
    victim, task = started[0]["robot"], started[0]["task"]
    faults = FaultSchedule.from_config(
        [
            {"at": 3.0, "kind": "pause", "robot": victim},
            {"at": 20.0, "kind": "resume", "robot": victim},
        ],
        [r.id for r in scenario.robots],
    )
    sim = simulator(
        scenario,
        seed=5,
        faults=faults,
        config=SimConfig(until=40.0, ledger=NodeConfig(), check=True),
    )
    trace = sim.run().trace
    claims = [e for e in trace if e["event"] == "claim_committed" and e["task"] == task]
    assert [e["robot"] for e in claims][0] == victim and len(claims) >= 2
    assert any(e["robot"] != victim for e in claims), "the task must move to another robot"
    resumed = next(e["t"] for e in trace if e["event"] == "robot_resumed")
    after = [
        e for e in trace if e["robot"] == victim and e["t"] >= resumed and e.get("task") == task
    ]
    assert after and after[0]["event"] == "fenced", after[:3]
    assert not any(e["event"] == "task_started" for e in after)


def test_expired_voters_are_replaced_so_the_swarm_keeps_a_quorum():
    """8 robots: 5 voters, 3 learners.  Three voters die one after another; without
    replacement 2 of 5 voters could never commit again."""
    import networkx as nx

    from experiments.fleets import generated_fleet
    from netsim.faults import FaultSchedule
    from netsim.links import LinkModel

    fleet = generated_fleet(3, 8, 16, "loose")
    faults = FaultSchedule.from_config(
        [
            {"at": 4.0, "kind": "crash", "robot": "r0"},
            {"at": 4.0, "kind": "crash", "robot": "r1"},
            {"at": 20.0, "kind": "crash", "robot": "r2"},
        ],
        [r.id for r in fleet.robots],
    )
    applied_at_30: list[int] = []

    def observe(sim: Simulator) -> None:
        if not applied_at_30 and sim.now >= 30.0:
            applied_at_30.append(max(len(c.applied) for c in sim.robots if c))

    sim = Simulator(
        fleet,
        nx.complete_graph(8),
        2,
        wire.encode,
        wire.decode,
        seed=1,
        link=LinkModel.from_config({"latency_ms": 10, "loss": 0.05}),
        faults=faults,
        config=SimConfig(until=45.0, ledger=NodeConfig(), check=True),
        observer=observe,
    )
    trace = sim.run().trace
    replaced = [(e["voter"], e["by"]) for e in trace if e["event"] == "voter_replaced"]
    assert {v for v, _ in replaced} == {"r0", "r1", "r2"}
    survivor = max((c for c in sim.robots if c), key=lambda c: len(c.applied))
    assert set(survivor.raft.voters) == {"r3", "r4", "r5", "r6", "r7"}
    assert len(survivor.applied) > applied_at_30[0], "commits go on after the third crash"


def test_swarm_sim_ledger_reports_claims_commits_rejections_reassignments(capsys):
    from swarm.cli import main

    code = main(
        ["sim", "experiments/scenarios/lossy-partition.toml", "--ledger", "--until", "40", "--json"]
    )
    report = json.loads(capsys.readouterr().out)
    assert code == 0
    ledger = report["ledger"]
    for key in ("claims_accepted", "claims_rejected", "completions", "expiries", "reassignments"):
        assert isinstance(ledger[key], int), key
    assert ledger["claims_accepted"] >= ledger["completions"] > 0
    assert ledger["checked"] is True and ledger["tasks_done"] == ledger["completions"]
    done = [t for t, o in ledger["tasks"].items() if o["status"] == "done"]
    assert len(done) == ledger["tasks_done"] and all(ledger["tasks"][t]["robot"] for t in done)


def test_swarm_sim_ledger_prints_the_ledgers_outcome_not_the_emptied_auction(capsys):
    """With the ledger, claimed and finished tasks leave CBBA's auction, so the final
    table named every task unassigned beside 'tasks_done 4' (the bug hunt's
    contradiction).  The text output now shows each task's ledger status and robot."""
    from swarm.cli import main

    assert main(["sim", "experiments/scenarios/demo.toml", "--ledger"]) == 0
    out = capsys.readouterr().out
    assert "tasks by the ledger" in out and "unassigned" not in out
    rows = [line.split("│")[1:4] for line in out.splitlines() if line.startswith("│ t")]
    statuses = {cells[0].strip(): (cells[1].strip(), cells[2].strip()) for cells in rows}
    assert set(statuses) == {"t0", "t1", "t2", "t3"}
    assert all(robot != "-" for status, robot in statuses.values() if status == "done")
    assert sum(status == "done" for status, _ in statuses.values()) >= 1


def test_swarm_sim_ledger_with_every_robot_down_reports_no_replica(tmp_path, capsys):
    """Every robot crashed: no replica is alive to read the ledger from, so the summary
    says so (None: unknown) instead of failing on an empty ``max``."""
    from swarm.cli import main

    crashes = "".join(
        f'[[faults]]\nat = 1.0\nkind = "crash"\nrobot = "{robot}"\n' for robot in ("r0", "r1")
    )
    path = tmp_path / "all-down.toml"
    path.write_text(TWO_ROBOTS + crashes)
    code = main(["sim", str(path), "--ledger", "--until", "5", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["live"] == []
    ledger = report["ledger"]
    assert ledger["replica"] is None and ledger["checked"] is True
    assert all(value is None for key, value in ledger.items() if key != "checked"), ledger
    alive = main(["sim", str(path), "--ledger", "--until", "0.5", "--json"])
    assert alive == 0
    assert json.loads(capsys.readouterr().out)["ledger"]["replica"] in ("r0", "r1")


@pytest.mark.parametrize("seed", [1, 2])
def test_batch_claims_skip_only_rivals_that_cannot_win_and_keep_the_score(seed: int):
    """The 20-robot batch of ``bench live``, simulated with the ledger: a robot claims
    at once the tasks no capable robot could ever outbid it on (``uncontested``) and
    waits for its rivals' acknowledgement on the rest.  Both kinds occur; no
    uncontested claim is lost to another robot (its claimer's commits it); and the
    committed allocation scores at least 0.95 of sequential greedy's (0.99-1.00 over
    seeds 1-4; waiting for every capable robot, 0.97-1.00; acknowledging at once
    rather than after the holdoff, 0.92-0.96)."""
    scenario, _ = batch_scenario(20, LiveSetup(seed=seed))
    fleet = scenario.fleet()
    cbba = AsyncConfig(repair_fanout=REPAIR_FANOUT, narrow_relays=True)
    config = SimConfig(until=6.0, ledger=NodeConfig(), cbba=cbba, check=True)
    trace = simulator(scenario, seed=seed, config=config, floor=False).run().trace
    proposed = [e for e in trace if e["event"] == "claim_proposed"]
    committed = {}
    for e in trace:
        if e["event"] == "claim_committed":
            committed.setdefault(e["task"], e["robot"])
    assert len(committed) == fleet.n_tasks, f"seed={seed}"
    whys = {e["why"] for e in proposed}
    assert {"uncontested", "acknowledged"} <= whys, f"seed={seed}: {whys}"
    for e in proposed:
        if e["why"] == "uncontested":
            assert committed[e["task"]] == e["robot"], f"seed={seed} {e}"
    paths: dict[int, list[int]] = {}
    for task, robot in committed.items():  # in commit order
        paths.setdefault(fleet.robot_index[robot], []).append(fleet.task_index[task])
    score = sum(path_score(fleet, p, schedule(fleet, r, p) or []) for r, p in paths.items())
    greedy = sga(fleet, scenario.bundle_limit)
    best = sum(path_score(fleet, p, schedule(fleet, r, p) or []) for r, p in enumerate(greedy))
    assert score >= 0.95 * best, f"seed={seed}: {score:.1f} vs greedy {best:.1f}"


def test_a_held_off_change_leaves_when_its_holdoff_passes_not_at_the_next_tick():
    """The live agent wakes when a ledger robot's held-off CBBA change falls due
    (``RobotNode.poll_due``); the simulator schedules a ``poll`` event for it, so no
    robot is ever found past its due time with the change unsent, whatever event
    runs -- without the poll events, the 20-robot batch finds them waiting for ticks."""
    overdue: list[tuple[float, int]] = []
    polled = []

    def observe(sim: Simulator) -> None:
        for r, core in enumerate(sim.robots):
            due = None if core is None or sim.paused[r] is not None else core.poll_due()
            if due is not None and sim.local(r) > due:
                overdue.append((sim.now, r))
        polled.append(sim.heap and any(kind == "poll" for _, _, kind, _ in sim.heap))

    sim = batch_simulator(20, LiveSetup(seed=1), horizon_s=1.0)
    sim.observer = observe
    sim.run()
    assert not overdue, f"seed=1: held-off changes past due at {overdue[:5]}"
    assert any(polled), "the batch holds changes off, so polls were scheduled"
