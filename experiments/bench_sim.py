"""The ``sim`` benchmark: asynchronous CBBA in the discrete-event simulator.

``python3 -m experiments.bench sim [--sizes 20x60,100x300,200x400] [--until S]
[--seed N] [--latency-ms MS] [--loss P] [--repeat N] [--bundle-limit L]``

Per size (robots x tasks): the fleet of ``experiments.bench.size_fleet``; a
range graph whose radio range ``range_m`` is ``RANGE_MARGIN`` times the
smallest radius that connects the robots (the longest edge of their Euclidean
minimum spanning tree), so the graph is connected by construction; every
directed link with a constant ``--latency-ms`` and Bernoulli ``--loss``; the
simulator run to the virtual horizon ``--until`` with seed ``--seed``, and
otherwise its defaults (``netsim.sim.SimConfig``: 100 ms ticks, robots that
read their socket buffers in batches every ``receive_s`` = 20 ms).

Reported (first table): ``converged`` and ``converged_at_s`` (virtual; the
simulator's rule: live robots agree and nothing changed for the last
``failure_timeout_s + 2 * rebroadcast_s``, so the horizon must exceed
``converged_at_s`` by that much), events handled, messages sent / delivered /
dropped / in flight at the horizon, ``wall_s`` (the whole run to the
horizon), ``converge_wall_s`` (wall clock when the event of the last change
had been handled, read by the simulator's observer hook; conservative to
within the events of one virtual instant), ``deliveries_per_s``
(delivered / ``wall_s``) and, because the machine may be shared,
``cpu_s`` (this process's CPU time for the same run) and
``deliveries_per_cpu_s``.

Baseline (second table), measured in the same run on the same fleet and
graph: the synchronous driver ``netsim.synchronous.run_synchronous`` -- its
wall time and rounds, ``wall_s / sync_wall_s``, ``converge_wall_s /
sync_wall_s`` and the score ratio sim / sync.  Wall times are the best of
``--repeat`` runs (both sides are deterministic, so only the clock varies).
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import networkx as nx

from consensus.fleet import Fleet
from experiments.bench import best_of, positions, print_rows, size_fleet, timed_synchronous
from experiments.flags import milliseconds, probability, seconds, whole
from netsim.links import LinkModel
from netsim.sim import SimConfig, SimResult, Simulator
from netsim.topology import build_graph
from swarm import wire

SIZES = ((20, 60), (100, 300), (200, 400))
RANGE_MARGIN = 1.2
"""Radio range as a multiple of the smallest connecting radius."""
DEFAULT_UNTIL_S = 40.0
"""Virtual horizon: 200x400 converged at ~14 s on this bench, plus the 9 s quiet window."""


@dataclass(frozen=True)
class SimSetup:
    until: float = DEFAULT_UNTIL_S
    seed: int = 0
    latency_ms: float = 20.0
    loss: float = 0.1
    bundle_limit: int = 3

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SimSetup:
        return cls(args.until, args.seed, args.latency_ms, args.loss, args.bundle_limit)

    def link(self) -> LinkModel:
        return LinkModel.from_config({"latency_ms": self.latency_ms, "loss": self.loss})

    def describe(self) -> str:
        return (
            f"seed {self.seed}, latency {self.latency_ms:g} ms, loss {self.loss:g}, "
            f"horizon {self.until:g} s, bundle limit {self.bundle_limit}"
        )


def add_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--until", type=seconds, default=DEFAULT_UNTIL_S, help="virtual s")
    parser.add_argument("--seed", type=whole(0), default=0, help="simulator seed (links, ticks)")
    parser.add_argument("--latency-ms", type=milliseconds, default=20.0)
    parser.add_argument("--loss", type=probability, default=0.1)


def connecting_radius(points: Sequence[tuple[float, float]]) -> float:
    """The smallest radio range whose range graph is connected (0 for one robot).

    It is the longest edge of the Euclidean minimum spanning tree: no tree
    spans the robots with shorter links, and this one is inside the range.
    """
    complete = nx.Graph()
    complete.add_nodes_from(range(len(points)))
    complete.add_weighted_edges_from(
        (a, b, math.dist(points[a], points[b]))
        for a in range(len(points))
        for b in range(a + 1, len(points))
    )
    tree = nx.minimum_spanning_tree(complete)
    return max((w for _, _, w in tree.edges(data="weight")), default=0.0)


class ConvergenceClock:
    """Simulator observer: wall seconds, since it was made, at the latest change."""

    def __init__(self) -> None:
        self.began = time.perf_counter()
        self.wall = 0.0

    def __call__(self, sim: Simulator) -> None:
        if sim.last_change == sim.now:  # this event (or one at the same instant) changed
            self.wall = time.perf_counter() - self.began


def simulate(fleet: Fleet, graph: nx.Graph, setup: SimSetup) -> tuple[SimResult, float, float]:
    """One simulator run; its result, the wall time to its last change and its CPU time."""
    cpu = time.process_time()
    clock = ConvergenceClock()
    sim = Simulator(
        fleet,
        graph,
        setup.bundle_limit,
        wire.encode,
        wire.decode,
        seed=setup.seed,
        link=setup.link(),
        config=SimConfig(until=setup.until),
        observer=clock,
    )
    result = sim.run()
    return result, clock.wall, time.process_time() - cpu


def sim_row(n_robots: int, n_tasks: int, setup: SimSetup, repeat: int) -> dict[str, Any]:
    fleet = size_fleet(n_robots, n_tasks)
    range_m = RANGE_MARGIN * connecting_radius(positions(fleet)) or 1.0
    graph = build_graph("range", positions(fleet), range_m=range_m)
    assert nx.is_connected(graph), f"range {range_m} m leaves {n_robots}x{n_tasks} disconnected"
    sync_wall, sync = timed_synchronous(fleet, graph, setup.bundle_limit, repeat)
    wall, (result, converge_wall, cpu) = best_of(repeat, lambda: simulate(fleet, graph, setup))
    traffic, converged = result.traffic, result.converged
    sim_score, sync_score = result.allocation.score, sync.allocation.score
    return {
        "case": f"{n_robots}x{n_tasks}",
        "range_m": range_m,
        "degree": 2 * graph.number_of_edges() / n_robots,
        "until_s": setup.until,
        "converged": converged,
        "converged_at_s": result.converged_at_s,
        "events": result.events,
        "sent": traffic.sent,
        "delivered": traffic.delivered,
        "dropped": sum(traffic.dropped.values()),
        "in_flight": traffic.in_flight,
        "wall_s": wall,
        "converge_wall_s": converge_wall if converged else None,
        "deliveries_per_s": traffic.delivered / wall if wall > 0 else float("nan"),
        "cpu_s": cpu,
        "deliveries_per_cpu_s": traffic.delivered / cpu if cpu > 0 else float("nan"),
        "sync_wall_s": sync_wall,
        "sync_rounds": sync.rounds,
        "sync_converged": sync.converged,
        "wall_vs_sync": wall / sync_wall,
        "converge_vs_sync": converge_wall / sync_wall if converged else None,
        "conflicts": len(result.allocation.conflicts),
        "sim_score": sim_score,
        "sync_score": sync_score,
        "score_vs_sync": sim_score / sync_score if sync_score else float("nan"),
    }


SIM_COLUMNS = (
    "case range_m degree until_s converged converged_at_s events sent delivered dropped "
    "in_flight wall_s converge_wall_s deliveries_per_s cpu_s deliveries_per_cpu_s".split()
)
BASELINE_COLUMNS = (
    "case sync_wall_s sync_rounds sync_converged wall_vs_sync converge_vs_sync conflicts "
    "sim_score sync_score score_vs_sync".split()
)


def report(setup: SimSetup, sizes: Sequence[tuple[int, int]], repeat: int) -> None:
    rows = [sim_row(n_robots, n_tasks, setup, repeat) for n_robots, n_tasks in sizes]
    print_rows(
        [{key: row[key] for key in SIM_COLUMNS} for row in rows],
        f"Asynchronous CBBA in netsim, range graph ({setup.describe()}, best of {repeat})",
        width=200,
    )
    print_rows(
        [{key: row[key] for key in BASELINE_COLUMNS} for row in rows],
        "Baseline in the same run: synchronous CBBA rounds, same fleet and graph",
    )
