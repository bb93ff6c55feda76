"""The protocol's floor under ``bench live``: the same batch in the simulator.

Theory of operation
-------------------
A live run's time-to-claim is the protocol's own waiting (CBBA rounds, the
acknowledgement's holdoff, the ledger's round trips) plus what the machine
adds: N Python processes sharing two cores, each hop waiting for its
recipient to get a core, every decode and merge paid in wall time.  The
deterministic simulator (``netsim.sim``) runs the very same cores on the
very same scenario -- the ``batch_scenario`` text the agents parse, the
agents' CBBA configuration (``REPAIR_FANOUT``, narrowed relays on a full
mesh, the holdoff and failure detector sized for the graph) and the ledger
-- in virtual time, where computing costs nothing and the scenario's links
(loopback: no delay, no loss) deliver at once, and a held-off change leaves
when its holdoff passes, as the agents poll for it (``netsim.sim``, ``poll``).
What it measures is the floor a faster machine approaches; live minus floor
is the machine's share.

With ``--floor-hop-ms M`` (``LiveSetup.floor_hop_ms``) every link delays each
frame by a lognormal draw of median M ms and shape ``HOP_SIGMA``, the spread
of the live hops measured at 20 robots (p50 6-9 ms, p90 23-43 ms: a
process waiting for a core), still without loss or computing cost.  That
floor shows what the protocol does about slow hops -- how many it takes,
and how many wait on one another -- which the instant floor cannot: there,
Raft's round trips cost nothing.

``protocol_floor`` simulates ``FLOOR_HORIZON_S`` virtual seconds past the
batch and reads its trace with the live benchmark's own functions
(``first_claims``, ``claim_split``), so both sides count alike.  The run is
deterministic: seed, scenario and code fix every number.  It costs real
CPU -- about 1 s at 20 robots, 8 s at 50 and 75 s at 100 -- so ``bench live``
runs it only with ``--floor``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from consensus.async_cbba import AsyncConfig
from consensus.robot import NodeConfig
from experiments.bench_live import LiveSetup, batch_scenario, claim_split, first_claims
from netsim.links import Delay
from netsim.sim import SimConfig, Simulator
from netsim.topology import is_full_mesh
from swarm.agent import REPAIR_FANOUT
from swarm.simulate import simulator

HOP_SIGMA = 1.2
"""Shape of the lognormal hops of ``--floor-hop-ms``: ln(p90 / p50) / 1.28 of the
live hops measured at 20 robots (p90 / p50 ~ 4.5)."""

FLOOR_HORIZON_S = 5.0
"""Virtual seconds simulated after the batch (the 50-robot batch's p95 is ~1.1 s)."""
FLOOR_COLUMNS = (
    "robots committed p50_ms p95_ms win_p50_ms ack_p50_ms commit_p50_ms live_p50_ms"
    " live_minus_floor_ms"
).split()


def batch_simulator(n_robots: int, setup: LiveSetup, horizon_s: float) -> Simulator:
    """The N-robot batch of ``bench live`` in the simulator, as the agents run it (their
    CBBA configuration, the ledger), to ``horizon_s`` virtual seconds past the batch.
    The CBBA configuration is left unsized: ``simulator`` sizes it for the graph as
    ``swarm.agent.cbba_config`` does (sizing twice would scale the holdoff twice)."""
    scenario, _ = batch_scenario(n_robots, setup)
    if setup.floor_hop_ms > 0:
        lognormal = {"dist": "lognormal", "mu": math.log(setup.floor_hop_ms), "sigma": HOP_SIGMA}
        hop = Delay.from_config(lognormal, "--floor-hop-ms")
        link = replace(scenario.network.link, latency=hop)
        scenario = replace(scenario, network=replace(scenario.network, link=link))
    cbba = AsyncConfig(repair_fanout=REPAIR_FANOUT, narrow_relays=is_full_mesh(scenario.graph()))
    config = SimConfig(until=setup.batch_at + horizon_s, ledger=NodeConfig(), cbba=cbba)
    return simulator(scenario, seed=setup.seed, config=config, floor=False)  # as the bench


def protocol_floor(n_robots: int, setup: LiveSetup) -> dict[str, Any]:
    """The N-robot batch of ``bench live`` in the simulator: claims, p50 / p95 and the
    split's parts, in ms, as ``bench live`` reports them."""
    sim = batch_simulator(n_robots, setup, FLOOR_HORIZON_S)
    trace = sim.run().trace
    waits = [t - setup.batch_at for t in first_claims(trace).values()]
    split = claim_split(trace, setup.batch_at)
    return {
        "robots": n_robots,
        "committed": f"{len(waits)}/{sim.fleet.n_tasks}",
        "p50_ms": _ms(waits, 50),
        "p95_ms": _ms(waits, 95),
        **{f"{part}_p50_ms": _ms(values, 50) for part, values in split.items()},
    }


def links_of(setup: LiveSetup) -> str:
    """The floor's links, as its table's title says them."""
    if setup.floor_hop_ms > 0:
        return f"lognormal hops, median {setup.floor_hop_ms:g} ms, sigma {HOP_SIGMA:g}"
    return "loopback links"


def against_live(floor: dict[str, Any], live_p50_ms: float) -> dict[str, Any]:
    """A floor row with the live p50 (the median over the size's runs) beside it."""
    return floor | {
        "live_p50_ms": live_p50_ms,
        "live_minus_floor_ms": live_p50_ms - floor["p50_ms"],
    }


def _ms(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) * 1e3 if values else math.nan
