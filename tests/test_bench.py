"""Smoke tests of ``python3 -m experiments.bench``: each kind on one tiny size.

They run ``experiments.bench.main([...])`` in-process and read the printed
tables: the promised columns are there and the numbers are sane (counts
positive, runs converged, accounting adds up).  Never timing thresholds --
the benchmark's numbers are measurements, not pass marks.
"""

from __future__ import annotations

import math

import networkx as nx
import pytest

from consensus.messages import BidTable
from experiments.bench import main, parse_sizes, positions, size_fleet
from experiments.bench_sim import BASELINE_COLUMNS, SIM_COLUMNS, connecting_radius
from netsim.topology import build_graph
from swarm.wire import decode as wire_decode

ALLOCATE_COLUMNS = [
    "case",
    "graph",
    "wall_ms",
    "sga_ms",
    "rounds",
    "messages",
    "bytes",
    "converged",
    "conflicts",
    "score_vs_sga",
]


def tables(out: str) -> list[list[dict[str, str]]]:
    """The rich tables in ``out``, each as a list of {column: cell} rows."""
    found: list[list[dict[str, str]]] = []
    header: list[str] = []
    for line in out.splitlines():
        if line.startswith("┏"):
            header = []
            found.append([])
        elif line.startswith("┃"):  # a header line; wrapped headers continue per column
            cells = [c.strip() for c in line.strip("┃").split("┃")]
            header = cells if not header else [h + c for h, c in zip(header, cells)]
        elif line.startswith("│"):
            cells = [c.strip() for c in line.strip("│").split("│")]
            found[-1].append(dict(zip(header, cells)))
    return found


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    assert main(list(argv)) == 0
    return capsys.readouterr().out


def test_allocate_prints_its_columns_and_the_bid_rule_ratios(capsys):
    out = run(capsys, "allocate", "--sizes", "4x6", "--repeat", "1", "--seeds", "1")
    (rows,) = tables(out)
    assert list(rows[0]) == ALLOCATE_COLUMNS
    assert [row["graph"] for row in rows] == ["full", "ring", "range"]
    for row in rows:
        assert row["case"] == "4x6" and row["converged"] == "True"
        assert int(row["messages"]) > 0 and int(row["bytes"]) > 0
        assert float(row["wall_ms"]) > 0 and 0 < float(row["score_vs_sga"]) < 2
    assert "bid rules on tight time windows (means over fleets):" in out
    assert "  fleets: 1" in out
    for key in ("cbba_standard_vs_sga_standard", "cbba_retimed_vs_sga_retimed"):
        assert math.isfinite(float(out.split(f"  {key}: ")[1].split()[0]))


def test_sim_prints_throughput_convergence_and_the_synchronous_baseline(capsys):
    out = run(capsys, "sim", "--sizes", "4x6", "--repeat", "1", "--until", "15", "--seed", "3")
    assert "seed 3, latency 20 ms, loss 0.1, horizon 15 s" in out
    sim, baseline = tables(out)
    assert list(sim[0]) == SIM_COLUMNS and list(baseline[0]) == BASELINE_COLUMNS
    (row,), (base,) = sim, baseline
    assert row["case"] == base["case"] == "4x6"
    assert row["converged"] == "True" and base["sync_converged"] == "True"
    sent, delivered, dropped = (int(row[k]) for k in ("sent", "delivered", "dropped"))
    assert delivered > 0 and dropped > 0  # 10 % loss by default
    assert sent == delivered + dropped + int(row["in_flight"])  # no duplicates configured
    assert int(row["events"]) >= delivered
    assert 0 <= float(row["converged_at_s"]) <= 15 - 9  # the 9 s quiet window fits
    assert 0 < float(row["converge_wall_s"]) <= float(row["wall_s"])
    assert float(row["deliveries_per_s"]) > 0 and float(base["sync_wall_s"]) > 0
    assert float(base["wall_vs_sync"]) > 0 and float(base["converge_vs_sync"]) > 0
    assert base["conflicts"] == "0" and 0.5 < float(base["score_vs_sync"]) < 1.5


def test_sim_range_graph_is_connected_at_the_reported_range(capsys):
    out = run(capsys, "sim", "--sizes", "6x4", "--until", "12")
    (row,), _ = tables(out)
    fleet = size_fleet(6, 4)
    graph = build_graph("range", positions(fleet), range_m=float(row["range_m"]))
    assert nx.is_connected(graph)


@pytest.mark.parametrize("n_robots", [2, 5, 20])
def test_connecting_radius_is_the_smallest_that_connects(n_robots):
    points = positions(size_fleet(n_robots, 1))
    radius = connecting_radius(points)
    assert nx.is_connected(build_graph("range", points, range_m=radius))
    assert not nx.is_connected(build_graph("range", points, range_m=radius * (1 - 1e-9)))


def test_connecting_radius_of_one_robot_is_zero():
    assert connecting_radius([(1.0, 2.0)]) == 0.0


def test_sizes_parse_and_bad_sizes_are_usage_errors(capsys):
    assert parse_sizes("20x60,100x300") == [(20, 60), (100, 300)]
    for bad in ("20by60", "0x5", "x5", "20x"):
        with pytest.raises(SystemExit) as exit_info:
            main(["sim", "--sizes", bad])
        assert exit_info.value.code == 2
        assert "ROBOTSxTASKS" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["sim", "--until", "0"])
    assert "positive number of seconds" in capsys.readouterr().err


def test_ledger_prints_commits_latencies_and_the_five_voter_baseline(capsys):
    from experiments.bench_ledger import KINDS, LATENCY_COLUMNS, LEDGER_COLUMNS, RUN_COLUMNS

    out = run(capsys, "ledger", "--robots", "6", "--loss", "0", "--until", "5")
    assert "check=False" in out and "load average" in out
    runs, ledger, latency = tables(out)
    assert list(runs[0]) == RUN_COLUMNS and list(ledger[0]) == LEDGER_COLUMNS
    assert [row["case"] for row in runs] == ["baseline 5x100", "6x100"]
    assert [row["voters"] for row in runs] == ["5", "6"]  # all vote below 7 robots
    for row, counted in zip(runs, ledger):
        assert int(row["events"]) > 0 and 0 < int(row["delivered"]) <= int(row["sent"])
        assert int(counted["commits"]) > 0 and float(counted["commits_per_wall_s"]) > 0
        assert int(counted["commands"]) <= int(counted["commits"])
        assert int(counted["claims_accepted"]) > 0
    assert list(latency[0]) == LATENCY_COLUMNS
    assert [(row["case"], row["kind"]) for row in latency] == [
        (case, kind) for case in ("baseline 5x100", "6x100") for kind in KINDS
    ]
    for row in latency:
        if row["kind"] in ("claim", "renew"):
            assert int(row["n"]) > 0 and float(row["p95_ms"]) >= float(row["p50_ms"]) > 0
            assert float(row["p50_vs_base"]) > 0
    assert {row["p50_vs_base"] for row in latency[:2]} == {"1.000"}


# -- live ------------------------------------------------------------------------
def test_live_batch_scenario_has_2n_servable_tasks_arriving_at_once():
    from consensus.fleet import capable
    from experiments.bench_live import LiveSetup, batch_scenario

    setup = LiveSetup(robots=(3,), batch_at=4.0, task_duration=0.5)
    for n_robots in (3, 7):
        scenario, _ = batch_scenario(n_robots, setup)
        assert len(scenario.robots) == n_robots and len(scenario.tasks) == 2 * n_robots
        assert {(t.arrival, t.earliest, t.duration) for t in scenario.tasks} == {(4.0, 4.0, 0.5)}
        for task in scenario.tasks:
            assert any(capable(robot, task) for robot in scenario.robots), task.id


def test_live_bad_robot_lists_are_usage_errors(capsys):
    from consensus.errors import UsageError
    from experiments.bench_live import parse_robots

    assert parse_robots("5, 20,100") == [5, 20, 100]
    for bad in ("abc", "5,,20", "0", "-3", ""):
        with pytest.raises(UsageError, match="--robots: expected N"):
            parse_robots(bad)
        with pytest.raises(SystemExit) as exit_info:
            main(["live", "--robots", bad])
        assert exit_info.value.code == 2
        assert "--robots: expected N[,N...]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["live", "--limit", "soon"])
    assert "positive number of seconds, got 'soon'" in capsys.readouterr().err


@pytest.mark.slow
def test_live_three_robots_commit_every_claim_and_leave_no_process(capsys, monkeypatch):
    import os

    from experiments import bench_live

    launched: list[bench_live.Launch] = []

    class Recorded(bench_live.Launch):
        def start(self) -> None:
            launched.append(self)
            super().start()

    monkeypatch.setattr(bench_live, "Launch", Recorded)
    out = run(capsys, "live", "--robots", "3", "--limit", "30")
    claims, resources, split, ratios = tables(out)
    assert list(claims[0]) == bench_live.CLAIM_COLUMNS
    assert list(resources[0]) == bench_live.RESOURCE_COLUMNS
    assert list(split[0]) == bench_live.SPLIT_COLUMNS and split[0]["claims"] == "6"
    parts = [float(split[0][f"{p}_p50_ms"]) for p in ("win", "ack", "commit")]
    assert all(p >= 0 for p in parts) and parts[2] > 0
    row = {**claims[0], **resources[0]}
    assert row["committed"] == "6/6" and row["all_committed"] == "True"
    assert row["violations"] == "0"
    assert 0 < float(row["p50_ms"]) <= float(row["p95_ms"])
    assert float(row["idle_cpu_pct"]) > 0  # ticking agents use some CPU before the batch
    # the last claim bounds p95; the table prints all_claims_s to 3 decimals (0.5 ms)
    assert float(row["all_claims_s"]) * 1e3 + 0.5 >= float(row["p95_ms"])
    assert float(row["msgs_per_s"]) > 0 and float(row["rss_mb_max"]) > 0
    assert float(row["cpu_s_mean"]) > 0 and float(row["cpu_s_reaped"]) > 0
    assert float(row["burst_cpu_util"]) > 0  # the agents worked on the batch
    assert float(row["burst_window_s"]) >= float(row["all_claims_s"]) - 0.0005  # it holds it
    assert ratios[0]["all_claims_s_vs_base"] == "1.000"
    (launch,) = launched
    assert len(launch.procs) == 3 and not launch.run.exists()  # run directory removed
    for robot, proc in launch.procs.items():
        assert proc.returncode is not None, f"{robot} still running"
        with pytest.raises(ProcessLookupError):
            os.kill(proc.pid, 0)


def test_claim_split_takes_the_first_committed_claim_and_its_last_proposal():
    from experiments.bench_live import claim_split

    def ev(t: float, event: str, robot: str, task: str, **fields: float) -> dict:
        return {"t": t, "event": event, "robot": robot, "task": task, **fields}

    events = [
        ev(3.30, "claim_proposed", "r1", "a", won_for=0.05),  # r1 re-proposes later
        ev(3.25, "claim_proposed", "r0", "a", won_for=0.10),  # out of order in the file
        ev(3.40, "claim_proposed", "r1", "a", won_for=0.20),
        ev(3.45, "claim_committed", "r1", "a"),
        ev(3.50, "claim_committed", "r0", "a"),  # a second commit of a: not counted
        ev(3.10, "claim_proposed", "r2", "b", won_for=0.00),  # never committed
    ]
    split = claim_split(events, 3.0)
    assert split.keys() == {"win", "ack", "commit"}
    assert [round(v, 9) for v in split["win"]] == [0.2]
    assert split["ack"] == [0.2] and [round(v, 9) for v in split["commit"]] == [0.05]


def test_idle_cpu_is_the_slope_between_the_window_samples():
    from experiments import bench_live

    sampler = bench_live.Sampler(history=[(0.0, 0.0), (1.0, 0.5), (2.0, 1.0), (3.0, 4.0)])
    assert sampler.cpu_pct(0.5, 2.0, processes=2) == pytest.approx(25.0)  # 0.5 s of CPU in 1 s
    assert sampler.cpu_pct(0.0, 3.0, processes=1) == pytest.approx(400 / 3)
    assert math.isnan(sampler.cpu_pct(1.5, 2.5, processes=2))  # one sample inside


def test_the_burst_window_is_the_shortest_sampled_one_holding_it():
    """``burst_cpu_util``'s window: from the last sample at or before the batch to the
    first at or after the last claim."""
    from experiments import bench_live

    sampler = bench_live.Sampler(history=[(0.0, 0.0), (1.0, 0.5), (2.0, 1.0), (3.0, 4.0)])
    assert sampler.enclosing(1.5, 2.5) == (3.5, 2.0)  # samples at 1.0 and 3.0
    assert sampler.enclosing(1.0, 2.0) == (0.5, 1.0)  # samples exactly at the ends
    assert all(math.isnan(v) for v in sampler.enclosing(1.5, 3.5))  # nothing after 3.5


def test_live_repeats_are_summarised_by_median_min_max_and_ratios_use_medians(capsys):
    from experiments import bench_live

    def row(n: int, run: int, p50: float, last: float, committed: bool = True) -> dict:
        parts = {f"{k}_p50_ms": p50 / 3 for k in ("win", "ack", "commit")}
        rest = {k: 1.0 for k in bench_live.RATIO_COLUMNS} | parts
        return rest | {
            "robots": n,
            "run": run,
            "p50_ms": p50,
            "all_claims_s": last,
            "all_committed": committed,
        }

    rows = [
        row(5, 1, 30.0, 0.1),
        row(5, 2, 50.0, 0.3),
        row(5, 3, 40.0, 0.2),
        row(20, 1, 300.0, 0.5),
        row(20, 2, 200.0, 9.0, committed=False),
    ]
    five, twenty = bench_live.spread(rows)
    assert (five["runs"], five["p50_ms_median"], five["p50_ms_min"], five["p50_ms_max"]) == (
        3,
        40.0,
        30.0,
        50.0,
    )
    assert five["all_claims_s_median"] == pytest.approx(0.2)
    assert twenty["p50_ms_median"] == 250.0
    assert math.isnan(twenty["all_claims_s_median"])  # a run that did not commit them all
    ratio = bench_live.ratios(bench_live.medians(rows))
    assert ratio[1]["p50_ms_vs_base"] == pytest.approx(250.0 / 40.0)
    assert math.isnan(ratio[1]["all_claims_s_vs_base"])
    for bad in ("0", "-1", "two", ""):
        with pytest.raises(SystemExit):
            main(["live", "--repeat", bad])
        assert "expected an integer >= 1" in capsys.readouterr().err


def test_the_protocol_floor_simulates_the_live_batch_and_counts_as_the_live_bench():
    """The floor runs the 5-robot batch of ``bench live`` through the simulator: every
    claim commits, the percentiles and the split come from its trace by the live
    bench's own functions, it is deterministic, and the difference to a live p50 is
    the live number minus the floor's."""
    from experiments import bench_live, live_floor

    setup = bench_live.LiveSetup(seed=1)
    floor = live_floor.protocol_floor(5, setup)
    assert floor["committed"] == "10/10"
    assert 0.0 <= floor["p50_ms"] <= floor["p95_ms"] < live_floor.FLOOR_HORIZON_S * 1e3
    for part in ("win", "ack", "commit"):
        assert 0.0 <= floor[f"{part}_p50_ms"] <= floor["p95_ms"], part
    assert live_floor.protocol_floor(5, setup) == floor
    row = live_floor.against_live(floor, floor["p50_ms"] + 100.0)
    assert row["live_minus_floor_ms"] == pytest.approx(100.0)
    assert list(bench_live._only(row, live_floor.FLOOR_COLUMNS)) == live_floor.FLOOR_COLUMNS


def test_a_floor_with_slow_hops_delays_every_frame_and_says_so():
    """``--floor-hop-ms``: the floor's links delay each frame by a lognormal hop, so
    the ledger's round trips cost time there (the instant floor commits at once), the
    run stays deterministic, and the table's title names the hops."""
    from experiments import bench_live, live_floor

    instant = live_floor.protocol_floor(5, bench_live.LiveSetup(seed=1))
    slow = bench_live.LiveSetup(seed=1, floor_hop_ms=8.0)
    floor = live_floor.protocol_floor(5, slow)
    assert floor["committed"] == "10/10" and instant["commit_p50_ms"] == 0.0
    assert floor["commit_p50_ms"] > 2 * 8.0  # forward, append and answer, commit: >= 3 hops
    assert live_floor.protocol_floor(5, slow) == floor
    assert "median 8 ms" in live_floor.links_of(slow)
    assert live_floor.links_of(bench_live.LiveSetup()) == "loopback links"


def test_floor_hops_must_be_a_time_of_zero_or_more(capsys):
    from experiments import bench_live

    assert bench_live.hop_ms("0") == 0.0
    assert bench_live.hop_ms("7.5") == 7.5
    for bad in ("-1", "nan", "inf", "slow"):
        with pytest.raises(SystemExit):
            main(["live", "--floor-hop-ms", bad])
        assert "hop of 0 ms or more" in capsys.readouterr().err


def test_live_floor_flag_prints_the_floor_beside_the_live_median(capsys, monkeypatch):
    """``--floor``: one floor row per size, against the median live p50 of its runs."""
    from experiments import bench_live, live_floor

    def fake_case(n_robots: int, setup: bench_live.LiveSetup) -> dict:
        row = {k: 1.0 for k in (*bench_live.CLAIM_COLUMNS, *bench_live.RESOURCE_COLUMNS)}
        parts = {f"{k}_p50_ms": 1.0 for k in ("win", "ack", "commit")}
        p50 = 250.0 + 20.0 * fake_case.runs  # type: ignore[attr-defined]
        fake_case.runs += 1  # type: ignore[attr-defined]
        return row | parts | {"robots": n_robots, "claims": 1, "p50_ms": p50}

    fake_case.runs = 0  # type: ignore[attr-defined]
    floors = []

    def fake_floor(n_robots: int, setup: bench_live.LiveSetup) -> dict:
        floors.append(n_robots)
        parts = {f"{k}_p50_ms": 0.0 for k in ("win", "ack", "commit")}
        return {"robots": n_robots, "committed": "10/10", "p50_ms": 40.0, "p95_ms": 99.0} | parts

    monkeypatch.setattr(bench_live, "run_case", fake_case)
    monkeypatch.setattr(live_floor, "protocol_floor", fake_floor)
    assert main(["live", "--robots", "5", "--repeat", "3", "--floor"]) in (0, None)
    out = capsys.readouterr().out
    floor_table = out[out.index("the protocol's floor") :]
    assert floors == [5]  # once per size, not per run
    assert "270.000" in floor_table and "230.000" in floor_table  # median 270, minus 40
    assert main(["live", "--robots", "5"]) in (0, None)
    assert "the protocol's floor" not in capsys.readouterr().out and floors == [5]


def test_tables_prices_every_stage_of_a_received_table_against_msgpack(capsys):
    """``bench tables``: the recorded frames are the batch's real CBBA tables (each one
    the codec accepts), every stage is timed over all of them against msgpack alone
    (ratio 1 for the baseline itself), and the merge is timed on every table the
    simulated robots were handed."""
    from experiments import bench_tables

    seen = bench_tables.record(5, seed=1)
    assert seen.frames and all(isinstance(wire_decode(f), BidTable) for f in seen.frames)
    assert seen.merged > 0 and seen.merge_s > 0
    assert main(["tables", "--robots", "5", "--repeat", "1"]) == 0
    out = capsys.readouterr().out
    for stage in ("msgpack (baseline)", "kind_of", "decode", "merge (in place)"):
        assert stage in out, stage
    rows = bench_tables.rows(5, seed=1, repeat=1)
    assert [r["stage"] for r in rows][0] == "msgpack (baseline)" and rows[0]["vs_msgpack"] == 1.0
    assert {r["tables"] for r in rows[:3]} == {len(seen.frames)}
    assert rows[3]["tables"] == seen.merged
    assert all(r["us_per_table"] > 0 for r in rows)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["allocate", "--seeds", "0"], "argument --seeds: expected an integer >= 1, got '0'"),
        (["sim", "--repeat", "0"], "argument --repeat: expected an integer >= 1, got '0'"),
        (["sim", "--seed", "-1"], "argument --seed: expected an integer >= 0, got '-1'"),
        (["sim", "--loss", "2"], "argument --loss: expected a probability from 0 to 1, got '2'"),
        (["sim", "--latency-ms", "-5"], "expected a number of milliseconds >= 0, got '-5'"),
        (["ledger", "--repeat", "0"], "argument --repeat: expected an integer >= 1, got '0'"),
        (["ledger", "--bundle-limit", "0"], "expected an integer >= 1, got '0'"),
        (["tables", "--seed", "-1"], "argument --seed: expected an integer >= 0, got '-1'"),
        (["tables", "--robots", "0"], "argument --robots: expected an integer >= 1, got '0'"),
        (["live", "--seed", "-1"], "argument --seed: expected an integer >= 0, got '-1'"),
    ],
)
def test_every_benchmark_refuses_a_bad_flag_in_one_line_before_it_runs(capsys, argv, message):
    """Found by trying them: each of these ran the benchmark (``--repeat 0`` as 1) or
    died in a traceback from numpy or statistics."""
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
