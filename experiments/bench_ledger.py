"""The ``ledger`` benchmark: the quorum ledger (CBBA + Raft + claims) in netsim.

``python3 -m experiments.bench ledger [--robots N] [--loss P,P,...] [--until S]
[--seed N] [--latency-ms MS] [--tasks T] [--repeat N] [--bundle-limit L]``

The fleet is ``experiments.bench.size_fleet(robots, tasks)`` (default 50 x
100) on a full graph; every directed link has a constant ``--latency-ms``
(default 10) and Bernoulli loss.  ``netsim.sim.default_voters`` makes the
first 5 robots voters and the rest learners (all vote below 7 robots).  Each
``--loss`` level is one simulator run to the virtual horizon ``--until``
with seed ``--seed`` and ``SimConfig(ledger=NodeConfig(), check=False)``:
the per-event safety checkers are off, because they cost wall time and this
measures the protocol, not the checkers (tests/test_ledger_sim.py runs them).

Baseline, measured in the same run: the same fleet cut to its first 5 robots
(all voters, no learners; the same 5 that vote in the big runs, the same
tasks) at 0 % loss.

Reported, first table (one row per run): voters / learners, wall seconds of
the run (best of ``--repeat``; runs are deterministic, only the clock
varies), events handled, messages sent / delivered.  Second table: the replica counted
(the leader at the horizon with the highest term; if there is none, the
longest replica, marked ``*``), its applied entries (``commits``: every
committed entry, no-ops and configuration entries included; ``commands`` of
those are ledger commands), ``commits_per_wall_s`` = commits / wall seconds,
and from that replica's verdict counts: claims accepted / rejected,
completions (accepted ``Complete``) and expiries (accepted ``Expire``).

Third table (one row per run and kind claim / renew / complete): commit
latency over all robots' ``RobotNode.latencies`` -- local seconds from a
command's first submission to its effect applied on the submitter's
replica; no clock skew is configured, so local seconds are virtual seconds
-- as the count, p50 and p95 in ms (``numpy.percentile``, linear interpolation),
and p50 / p95 as ratios to the baseline's.  Numbers are measurements on this
machine, never thresholds.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from consensus.fleet import Fleet
from consensus.robot import NodeConfig, RobotNode
from experiments.bench import best_of, positions, print_rows, size_fleet
from experiments.flags import milliseconds, seconds, whole
from netsim.links import LinkModel
from netsim.sim import SimConfig, SimResult, Simulator, default_voters
from netsim.topology import build_graph
from swarm import wire

DEFAULT_ROBOTS = 50
DEFAULT_TASKS = 100
DEFAULT_LOSSES = (0.0, 0.05, 0.2)
DEFAULT_UNTIL_S = 20.0
BASELINE_ROBOTS = 5
KINDS = ("claim", "renew", "complete")
LATENCY_COLUMNS = "case loss kind n p50_ms p95_ms p50_vs_base p95_vs_base".split()


@dataclass(frozen=True)
class LedgerSetup:
    robots: int = DEFAULT_ROBOTS
    tasks: int = DEFAULT_TASKS
    losses: tuple[float, ...] = DEFAULT_LOSSES
    until: float = DEFAULT_UNTIL_S
    seed: int = 1
    latency_ms: float = 10.0
    bundle_limit: int = 3
    repeat: int = 1

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> LedgerSetup:
        return cls(
            args.robots,
            args.tasks,
            tuple(args.loss),
            args.until,
            args.seed,
            args.latency_ms,
            args.bundle_limit,
            args.repeat,
        )

    def describe(self) -> str:
        return (
            f"full graph, seed {self.seed}, latency {self.latency_ms:g} ms, "
            f"horizon {self.until:g} s, bundle limit {self.bundle_limit}, "
            f"best of {self.repeat}, check=False"
        )


def add_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", type=whole(BASELINE_ROBOTS), default=DEFAULT_ROBOTS)
    parser.add_argument("--tasks", type=whole(1), default=DEFAULT_TASKS)
    parser.add_argument(
        "--loss", type=parse_losses, default=",".join(f"{p:g}" for p in DEFAULT_LOSSES)
    )
    parser.add_argument("--until", type=seconds, default=DEFAULT_UNTIL_S, help="virtual s")
    parser.add_argument(
        "--seed", type=whole(0), default=1, help="simulator seed (links, ticks, Raft)"
    )
    parser.add_argument("--latency-ms", type=milliseconds, default=10.0)
    parser.add_argument("--bundle-limit", type=whole(1), default=3)
    parser.add_argument("--repeat", type=whole(1), default=1, help="best wall time of N runs")


def parse_losses(text: str) -> list[float]:
    """``"0,0.05,0.2"`` -> ``[0.0, 0.05, 0.2]`` (argparse type)."""
    try:
        losses = [float(item) for item in text.split(",")]
    except ValueError:
        losses = []
    if not losses or not all(0.0 <= p <= 1.0 for p in losses):
        raise argparse.ArgumentTypeError(f"expected P[,P...] with 0 <= P <= 1, got {text!r}")
    return losses


# -- one run -----------------------------------------------------------------------
def simulate(fleet: Fleet, setup: LedgerSetup, loss: float) -> tuple[Simulator, SimResult]:
    """One ledger run on the full graph to the horizon; the simulator and its result."""
    sim = Simulator(
        fleet,
        build_graph("full", positions(fleet)),
        setup.bundle_limit,
        wire.encode,
        wire.decode,
        seed=setup.seed,
        link=LinkModel.from_config({"latency_ms": setup.latency_ms, "loss": loss}),
        config=SimConfig(until=setup.until, ledger=NodeConfig(), check=False),
    )
    return sim, sim.run()


def counted_replica(sim: Simulator) -> tuple[RobotNode, bool]:
    """The leader at the horizon (highest term), else the longest replica (False)."""
    nodes = [core for core in sim.robots if core is not None]
    leaders = [core for core in nodes if core.raft.role == "leader"]
    if leaders:
        return max(leaders, key=lambda core: core.raft.term), True
    return max(nodes, key=lambda core: len(core.applied)), False


def latencies_by_kind(sim: Simulator) -> dict[str, list[float]]:
    samples: dict[str, list[float]] = {kind: [] for kind in KINDS}
    for core in sim.robots:
        for kind, latency in core.latencies if core is not None else ():
            if kind in samples:
                samples[kind].append(latency)
    return samples


def run_row(case: str, fleet: Fleet, setup: LedgerSetup, loss: float) -> dict[str, Any]:
    wall, (sim, result) = best_of(setup.repeat, lambda: simulate(fleet, setup, loss))
    replica, is_leader = counted_replica(sim)
    voters = default_voters([r.id for r in fleet.robots])
    counts = replica.counts
    commits = len(replica.applied)
    return {
        "case": case,
        "loss": loss,
        "voters": len(voters),
        "learners": fleet.n_robots - len(voters),
        "horizon_s": setup.until,
        "wall_s": wall,
        "events": result.events,
        "sent": result.traffic.sent,
        "delivered": result.traffic.delivered,
        "replica": replica.id if is_leader else f"{replica.id}*",
        "commits": commits,
        "commands": sum(1 for e in replica.applied if e.kind == "command"),
        "commits_per_wall_s": commits / wall if wall > 0 else float("nan"),
        "claims_accepted": counts["claim_accepted"],
        "claims_rejected": counts["claim_rejected"],
        "completions": counts["complete_accepted"],
        "expiries": counts["expire_accepted"],
        "latencies": latencies_by_kind(sim),
    }


# -- latency table -------------------------------------------------------------------
def percentiles(samples: Sequence[float]) -> tuple[float | None, float | None]:
    """p50 and p95 in milliseconds (None, None without samples)."""
    if not samples:
        return None, None
    p50, p95 = np.percentile(np.asarray(samples, dtype=float), [50, 95])
    return float(p50) * 1e3, float(p95) * 1e3


def _ratio(value: float | None, base: float | None) -> float | None:
    return None if value is None or not base else value / base


def latency_rows(rows: Sequence[dict[str, Any]], baseline: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for row in rows:
        for kind in KINDS:
            p50, p95 = percentiles(row["latencies"][kind])
            base50, base95 = percentiles(baseline["latencies"][kind])
            out.append(
                {
                    "case": row["case"],
                    "loss": row["loss"],
                    "kind": kind,
                    "n": len(row["latencies"][kind]),
                    "p50_ms": p50,
                    "p95_ms": p95,
                    "p50_vs_base": _ratio(p50, base50),
                    "p95_vs_base": _ratio(p95, base95),
                }
            )
    return out


RUN_COLUMNS = "case loss voters learners horizon_s wall_s events sent delivered".split()
LEDGER_COLUMNS = (
    "case loss replica commits commands commits_per_wall_s claims_accepted "
    "claims_rejected completions expiries".split()
)


# -- the report ------------------------------------------------------------------------
def measure(setup: LedgerSetup) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The baseline row, then one row per loss level (all in this run)."""
    fleet = size_fleet(setup.robots, setup.tasks)
    small = Fleet(fleet.robots[:BASELINE_ROBOTS], fleet.tasks)
    baseline = run_row(f"baseline {BASELINE_ROBOTS}x{setup.tasks}", small, setup, 0.0)
    case = f"{setup.robots}x{setup.tasks}"
    return baseline, [run_row(case, fleet, setup, loss) for loss in setup.losses]


def report(setup: LedgerSetup) -> None:
    load_before = _load()
    baseline, rows = measure(setup)
    print(
        "ledger benchmark: check=False (per-event safety checkers off; they cost time); "
        f"load average 1/5/15 min before {load_before}, after {_load()} on {os.cpu_count()} CPUs"
    )
    everything = [baseline, *rows]
    print_rows(
        [{k: row[k] for k in RUN_COLUMNS} for row in everything],
        f"Quorum ledger in netsim: the runs ({setup.describe()})",
    )
    print_rows(
        [{k: row[k] for k in LEDGER_COLUMNS} for row in everything],
        "Ledger throughput and verdicts on the counted replica (* = no leader at the horizon)",
    )
    print_rows(
        latency_rows(everything, baseline),
        "Commit latency, virtual ms, all robots (ratios to the baseline: "
        f"{BASELINE_ROBOTS} robots, all voters, 0 loss, same run)",
    )


def _load() -> str:
    return "/".join(f"{x:.2f}" for x in os.getloadavg())
