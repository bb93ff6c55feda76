"""Benchmarks: ``python3 -m experiments.bench allocate``, ``sim``, ``ledger``, ``live``, ``tables``.

``allocate`` times CBBA on random fleets of 10x30, 20x60, 50x150 and 100x300
(robots x tasks) over full, ring and range graphs, and reports, per case,
wall time (best of ``--repeat``), rounds, messages, encoded bytes and the
score as a ratio to centralised sequential greedy (``sga``) measured in the
same run.  A second table compares the bid rules on time-window scenarios:
CBBA with ``--gain retimed`` against the standard rule and against SGA with
re-timed gains, averaged over ``--seeds`` fleets.

``sim`` (``experiments.bench_sim``) runs asynchronous CBBA in the
discrete-event simulator over lossy links and reports deliveries per wall
second and wall time to convergence, against the synchronous driver on the
same fleet and graph, measured in the same run.

``ledger`` (``experiments.bench_ledger``) runs the quorum ledger (CBBA + Raft
+ claims, 5 voters and the rest learners) over lossy links and reports
ledger commits per wall second and commit latency (virtual p50 / p95 by
kind) against 5 robots, all voters, at 0 % loss, measured in the same run.

``live`` (``experiments.bench_live``) launches one real process per robot
(``swarm.launch``, loopback, no world) and reports, for a batch of 2N tasks,
the time to all claims committed, time-to-claim p50 / p95, messages/s, CPU
and peak memory per process, against the smallest fleet, in the same run.

``tables`` (``experiments.bench_tables``) prices each stage of a received CBBA
table's way through an agent (header peek, decode, arrays, merge) on the
tables of the ``live`` batch, simulated, against msgpack alone.

Shared by both kinds: the fleet of a size (``generated_fleet(seed=robots)``,
so a size means the same fleet in every kind), best-of-``repeat`` timing, the
synchronous driver with the real wire codec, and the table printer.  Numbers
are measurements on this machine, never thresholds.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import networkx as nx

from consensus.allocation import Allocation
from consensus.errors import UsageError
from consensus.fleet import Fleet
from experiments import baselines
from experiments.flags import whole
from experiments.fleets import generated_fleet
from netsim.synchronous import RoundsResult, run_synchronous
from netsim.topology import build_graph
from swarm import wire

SIZES = ((10, 30), (20, 60), (50, 150), (100, 300))
GRAPHS = ("full", "ring", "range")

Result = TypeVar("Result")


# -- shared by every kind --------------------------------------------------------
def best_of(repeat: int, run: Callable[[], Result]) -> tuple[float, Result]:
    """Smallest wall time of ``repeat`` runs (at least one), and that run's result."""
    best: tuple[float, Result] | None = None
    for _ in range(max(1, repeat)):
        began = time.perf_counter()
        result = run()
        wall = time.perf_counter() - began
        if best is None or wall < best[0]:
            best = (wall, result)
    assert best is not None
    return best


def size_fleet(n_robots: int, n_tasks: int) -> Fleet:
    """The benchmark fleet of one size (seeded by its robot count)."""
    return generated_fleet(seed=n_robots, n_robots=n_robots, n_tasks=n_tasks)


def positions(fleet: Fleet) -> list[tuple[float, float]]:
    return [robot.position for robot in fleet.robots]


def timed_synchronous(
    fleet: Fleet, graph: nx.Graph, limit: int, repeat: int
) -> tuple[float, RoundsResult]:
    """Synchronous CBBA rounds, every message through the wire codec: best wall, result."""
    return best_of(repeat, lambda: run_synchronous(fleet, graph, limit, wire.encode, wire.decode))


def parse_sizes(text: str) -> list[tuple[int, int]]:
    """``"20x60,100x300"`` -> ``[(20, 60), (100, 300)]`` (argparse type)."""
    sizes = []
    for item in text.split(","):
        robots, sep, tasks = item.strip().partition("x")
        if not (sep and robots.isdigit() and tasks.isdigit() and int(robots) > 0):
            raise argparse.ArgumentTypeError(
                f"expected ROBOTSxTASKS[,ROBOTSxTASKS...] with ROBOTS >= 1, got {item!r}"
            )
        sizes.append((int(robots), int(tasks)))
    return sizes


def print_rows(rows: Sequence[dict[str, Any]], title: str, width: int = 160) -> None:
    """One rich table: a column per key of the first row; floats to three decimals."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for key in rows[0]:
        table.add_column(key, justify="right")
    for row in rows:
        table.add_row(*(f"{v:.3f}" if isinstance(v, float) else str(v) for v in row.values()))
    Console(width=width).print(table)


# -- allocate --------------------------------------------------------------------
def allocate_table(
    sizes: Sequence[tuple[int, int]], repeat: int, limit: int
) -> list[dict[str, Any]]:
    rows = []
    for n_robots, n_tasks in sizes:
        fleet = size_fleet(n_robots, n_tasks)
        sga_time, sga_paths = best_of(repeat, functools.partial(baselines.sga, fleet, limit))
        sga_score = Allocation.from_paths(fleet, sga_paths).score
        for kind in GRAPHS:
            rows.append(_cbba_row(fleet, kind, limit, repeat, sga_score, sga_time))
    return rows


def _cbba_row(
    fleet: Fleet, kind: str, limit: int, repeat: int, sga_score: float, sga_time: float
) -> dict[str, Any]:
    graph = build_graph(kind, positions(fleet), range_m=_range(fleet))
    wall, result = timed_synchronous(fleet, graph, limit, repeat)
    return {
        "case": f"{fleet.n_robots}x{fleet.n_tasks}",
        "graph": kind,
        "wall_ms": wall * 1e3,
        "sga_ms": sga_time * 1e3,
        "rounds": result.rounds,
        "messages": result.messages,
        "bytes": result.bytes,
        "converged": result.converged,
        "conflicts": len(result.allocation.conflicts),
        "score_vs_sga": result.allocation.score / sga_score if sga_score else float("nan"),
    }


def _range(fleet: Fleet) -> float:  # noqa: ARG001
    """Radio range: a quarter of the floor's diagonal (graphs may be disconnected)."""
    return 0.25 * 2**0.5 * 100.0


def gains_table(seeds: int, limit: int) -> dict[str, Any]:
    """CBBA standard vs retimed vs SGA retimed on tight time-window fleets."""
    ratios_std, ratios_ret, ratios_sga = [], [], []
    for seed in range(seeds):
        fleet = generated_fleet(seed=1000 + seed, n_robots=8, n_tasks=30, windows="tight")
        graph = build_graph("full", positions(fleet))
        std = run_synchronous(fleet, graph, limit, wire.encode, wire.decode).allocation.score
        ret = run_synchronous(
            fleet, graph, limit, wire.encode, wire.decode, gain="retimed"
        ).allocation.score
        sga_ret = Allocation.from_paths(fleet, baselines.sga(fleet, limit, "retimed")).score
        sga_std = Allocation.from_paths(fleet, baselines.sga(fleet, limit)).score
        ratios_std.append(std / sga_std)
        ratios_ret.append(ret / std)
        ratios_sga.append(ret / sga_ret)
    return {
        "fleets": seeds,
        "cbba_standard_vs_sga_standard": statistics.mean(ratios_std),
        "cbba_retimed_vs_cbba_standard": statistics.mean(ratios_ret),
        "cbba_retimed_vs_sga_retimed": statistics.mean(ratios_sga),
    }


def run_allocate(args: argparse.Namespace) -> None:
    rows = allocate_table(args.sizes, args.repeat, args.bundle_limit)
    print_rows(rows, "CBBA allocation (synchronous rounds, msgpack codec on every message)")
    gains = gains_table(args.seeds, args.bundle_limit)
    print("bid rules on tight time windows (means over fleets):")
    for key, value in gains.items():
        print(f"  {key}: {value:.4f}" if isinstance(value, float) else f"  {key}: {value}")


def run_sim(args: argparse.Namespace) -> None:
    from experiments import bench_sim  # imported here: bench_sim imports this module

    bench_sim.report(bench_sim.SimSetup.from_args(args), args.sizes, args.repeat)


def run_ledger(args: argparse.Namespace) -> None:
    from experiments import bench_ledger  # imported here: bench_ledger imports this module

    bench_ledger.report(bench_ledger.LedgerSetup.from_args(args))


def run_tables(args: argparse.Namespace) -> None:
    from experiments import bench_tables  # imported here: bench_tables imports this module

    bench_tables.report(args)


def run_live(args: argparse.Namespace) -> None:
    from experiments import bench_live  # imported here: bench_live imports this module

    bench_live.report(bench_live.LiveSetup.from_args(args))


# -- command line ----------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    from experiments import bench_ledger, bench_live, bench_sim, bench_tables

    parser = argparse.ArgumentParser(prog="python3 -m experiments.bench")
    kinds = parser.add_subparsers(
        dest="kind", required=True, metavar="{allocate,sim,ledger,live,tables}"
    )
    allocate = kinds.add_parser("allocate", help="synchronous CBBA vs SGA on full/ring/range")
    _shared_flags(allocate, SIZES, repeat=3)
    allocate.add_argument("--seeds", type=whole(1), default=20)
    allocate.set_defaults(run=run_allocate)
    sim = kinds.add_parser("sim", help="asynchronous CBBA in netsim vs the synchronous driver")
    _shared_flags(sim, bench_sim.SIZES, repeat=1)
    bench_sim.add_flags(sim)
    sim.set_defaults(run=run_sim)
    ledger = kinds.add_parser("ledger", help="CBBA + Raft + claim ledger in netsim, lossy links")
    bench_ledger.add_flags(ledger)
    ledger.set_defaults(run=run_ledger)
    live = kinds.add_parser("live", help="one process per robot over ZeroMQ, a batch of 2N tasks")
    bench_live.add_flags(live)
    live.set_defaults(run=run_live)
    tables = kinds.add_parser("tables", help="what one received CBBA table costs, by stage")
    bench_tables.add_flags(tables)
    tables.set_defaults(run=run_tables)
    return parser


def _shared_flags(
    parser: argparse.ArgumentParser, sizes: Sequence[tuple[int, int]], repeat: int
) -> None:
    parser.add_argument("--repeat", type=whole(1), default=repeat, help="best wall time of N runs")
    parser.add_argument("--bundle-limit", type=whole(1), default=3)
    parser.add_argument("--sizes", type=parse_sizes, default=",".join(f"{r}x{t}" for r, t in sizes))


def main(argv: Sequence[str] | None = None) -> int:
    """Run one benchmark; bad flags, and settings a run refuses, exit 2 with one line."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        args.run(args)
    except UsageError as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
