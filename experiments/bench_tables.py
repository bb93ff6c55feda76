"""The ``tables`` benchmark: what one CBBA table costs the robot that receives it.

``python3 -m experiments.bench tables [--robots N] [--seed S] [--repeat K]``

Theory of operation
-------------------
In the live 20-robot batch every agent receives ~130 tables in the burst, and
their cost sets the time-to-claim: ``bench live --floor`` puts the protocol's
own floor at one holdoff, the rest is the machine's, and an agent made to
spend 150 us more per received table claimed ~240 ms later (p50).  This
benchmark prices each stage of a table's way through a receiving agent, so a
change to any one of them is measured where it lands, without the noise of
twenty processes on two cores.

The tables are real: the ``bench live`` batch of ``--robots`` (``batch_scenario``)
runs in the simulator with the ledger, and every CBBA table a robot
broadcasts is recorded as the frame the wire codec made.  The stages, each
timed over every recorded frame (best of ``--repeat`` passes, hot caches, so
live costs are higher -- about twice, measured in the agents):

* ``kind_of``: the header peek that sorts tables from Raft frames
  (``swarm.agent.split_frames``);
* ``decode``: ``wire.decode`` -- checksum, msgpack, building and validating the
  ``BidTable``;
* ``merge``: ``RobotNode.on_tables`` -- Table 1 (compiled: ``consensus.table1``),
  release, rebuild, claim duties
  -- timed in place during the simulated run, per table it was handed (its
  state must be the run's own, so it cannot be replayed out of order; the
  best of ``--repeat`` runs, which differ only in their clock readings).  The
  simulator hands a ledger robot one table at a time, where a busy live agent
  merges a socket batch of several with one rebuild, so this overstates the
  live per-table cost of the rebuild and the claim duties.

Baseline, measured in the same run: ``msgpack.unpackb`` of the same bodies,
the least any decode of these bytes costs; each stage is reported in us per
table and as a ratio to it.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgpack

from consensus.messages import BidTable
from consensus.robot import RobotNode
from experiments.bench import print_rows
from experiments.bench_live import LiveSetup
from experiments.flags import whole
from experiments.live_floor import batch_simulator
from swarm import wire

HORIZON_S = 2.0
"""Virtual seconds simulated after the batch: the burst and its repairs."""
COLUMNS = "stage tables us_per_table vs_msgpack".split()


@dataclass
class Recorded:
    """The tables broadcast in one simulated batch, and the merges timed in place."""

    frames: list[bytes] = field(default_factory=list)
    merged: int = 0
    merge_s: float = 0.0


def record(n_robots: int, seed: int) -> Recorded:
    """Run the ``bench live`` batch of N robots in the simulator; keep every table frame
    and time every ``RobotNode.on_tables`` in place."""
    seen = Recorded()

    def encode(msg: Any) -> bytes:
        frame = wire.encode(msg)
        if isinstance(msg, BidTable):
            seen.frames.append(frame)
        return frame

    sim = batch_simulator(n_robots, LiveSetup(seed=seed), HORIZON_S)
    sim.encode = encode
    on_tables = RobotNode.on_tables

    def timed(node: RobotNode, tables: Sequence[BidTable], now: float) -> Any:
        began = time.perf_counter()
        try:
            return on_tables(node, tables, now)
        finally:
            seen.merge_s += time.perf_counter() - began
            seen.merged += len(tables)

    RobotNode.on_tables = timed  # type: ignore[method-assign, assignment]
    try:
        sim.run()
    finally:
        RobotNode.on_tables = on_tables  # type: ignore[method-assign]
    return seen


def per_table(
    items: Callable[[], Sequence[Any]], stage: Callable[[Any], object], repeat: int
) -> float:
    """Best-of-``repeat`` seconds per item of one pass of ``stage`` over ``items()``
    (made afresh, untimed, before each pass)."""
    best, count = float("inf"), 1
    for _ in range(max(1, repeat)):
        batch = items()
        count = max(1, len(batch))
        began = time.perf_counter()
        for item in batch:
            stage(item)
        best = min(best, time.perf_counter() - began)
    return best / count


def rows(n_robots: int, seed: int, repeat: int) -> list[dict[str, Any]]:
    runs = [record(n_robots, seed) for _ in range(max(1, repeat))]  # deterministic runs:
    seen = min(runs, key=lambda run: run.merge_s)  # the same tables, so only the clock varies
    if not seen.frames:
        raise RuntimeError(f"the {n_robots}-robot batch broadcast no table")
    frames, n = seen.frames, len(seen.frames)
    bodies = [frame[:-4] for frame in frames]  # without the CRC trailer (swarm.wire)
    base = per_table(lambda: bodies, lambda b: msgpack.unpackb(b, use_list=False), repeat)
    stages = [
        ("msgpack (baseline)", n, base),
        ("kind_of", n, per_table(lambda: frames, wire.kind_of, repeat)),
        ("decode", n, per_table(lambda: frames, wire.decode, repeat)),
        ("merge (in place)", seen.merged, seen.merge_s / max(1, seen.merged)),
    ]
    return [
        {"stage": name, "tables": count, "us_per_table": s * 1e6, "vs_msgpack": s / base}
        for name, count, s in stages
    ]


def add_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", type=whole(1), default=20, help="the bench live batch of N")
    parser.add_argument("--seed", type=whole(0), default=1)
    parser.add_argument("--repeat", type=whole(1), default=5, help="best of K passes per stage")


def report(args: argparse.Namespace) -> list[dict[str, Any]]:
    table = rows(args.robots, args.seed, args.repeat)
    print_rows(
        table,
        f"one received CBBA table, by stage: the {args.robots}-robot bench live batch"
        f" (seed {args.seed}) in the simulator, best of {args.repeat}, hot caches",
    )
    return table
