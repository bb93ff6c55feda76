"""Communication graphs between robots, as networkx graphs over robot indices.

Kinds (the scenario's ``[network] topology``):

* ``full``  -- everyone hears everyone.
* ``line``  -- robots in file order, each linked to the next.
* ``ring``  -- a line closed into a cycle.
* ``grid``  -- robots laid row by row, in file order, on the most nearly square
  grid with ``ceil(sqrt(N))`` columns; 4-neighbour links.
* ``range`` -- a random geometric graph: a link wherever two robots stand
  within ``range_m`` metres (the radio range).  Built from the scenario's
  positions; where robots move, the links follow them (``in_range``, which the
  live agents apply to the poses they read; the simulator's robots stand still,
  so its graph is the whole answer there).
* ``edges`` -- exactly the given pairs of robot ids.

Nodes are robot indices ``0..N-1`` so that the cores' arrays index directly.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import TypeVar

import networkx as nx
import numpy as np

from consensus.errors import UsageError

TOPOLOGIES = ("full", "line", "ring", "grid", "range", "edges")

T = TypeVar("T")


def build_graph(
    kind: str,
    positions: Sequence[tuple[float, float]],
    *,
    range_m: float | None = None,
    edges: Sequence[tuple[int, int]] = (),
) -> nx.Graph:
    """The communication graph of ``kind`` over robots ``0..len(positions)-1``."""
    n = len(positions)
    graph = nx.Graph()
    graph.add_nodes_from(range(n))
    if kind == "full":
        graph.add_edges_from((a, b) for a in range(n) for b in range(a + 1, n))
    elif kind in ("line", "ring"):
        graph.add_edges_from((a, a + 1) for a in range(n - 1))
        if kind == "ring" and n > 2:
            graph.add_edge(n - 1, 0)
    elif kind == "grid":
        graph.add_edges_from(_grid_edges(n))
    elif kind == "range":
        graph.add_edges_from(_range_edges(positions, range_m))
    elif kind == "edges":
        graph.add_edges_from((a, b) for a, b in edges if a != b)
    else:
        raise UsageError(f"topology: expected one of {' | '.join(TOPOLOGIES)}, got {kind!r}")
    return graph


def _grid_edges(n: int) -> list[tuple[int, int]]:
    cols = max(1, math.ceil(math.sqrt(n)))
    out = []
    for a in range(n):
        if (a + 1) % cols and a + 1 < n:
            out.append((a, a + 1))
        if a + cols < n:
            out.append((a, a + cols))
    return out


def _range_edges(
    positions: Sequence[tuple[float, float]], range_m: float | None
) -> list[tuple[int, int]]:
    if range_m is None or not range_m > 0:
        raise UsageError("network.range_m: expected a positive number for topology 'range'")
    return [(a, b) for a in range(len(positions)) for b in in_range(positions, a, range_m) if a < b]


def in_range(positions: Sequence[tuple[float, float]], robot: int, range_m: float) -> list[int]:
    """The robots within ``range_m`` metres of ``robot`` (itself excluded), in roster
    order: its neighbours in the ``range`` graph of robots standing at ``positions``."""
    here = positions[robot]
    return [
        other
        for other, there in enumerate(positions)
        if other != robot and math.dist(here, there) <= range_m
    ]


def diameter(graph: nx.Graph) -> int | None:
    """Hop diameter of a connected graph, None if disconnected."""
    if graph.number_of_nodes() <= 1:
        return 0
    if not nx.is_connected(graph):
        return None
    return int(nx.diameter(graph))


def max_degree(graph: nx.Graph) -> int:
    """The largest number of neighbours any robot has (0 for no robots or no links)."""
    return max((d for _, d in graph.degree), default=0)


def failure_timeout_for(graph: nx.Graph, fanout: int | None, one_hop_s: float) -> float:
    """CBBA's ``failure_timeout_s`` sized for ``graph`` from the timeout for one hop.

    The one-hop default (8 s: sixteen periods) keeps the odds that a link at 50 %
    loss goes a whole timeout without news at 0.5**16.  News of a robot ``h`` hops
    away is relayed ``h`` times, and with a repair fan-out a link carries a table
    every ``ceil(degree / fanout)`` periods (``RepairRotation``): the timeout is
    scaled by the hop diameter (the widest component's, if the graph is cut) and by
    that many turns, which keeps those odds per hop.  Unscaled, a line of five at
    50 % loss falsely suspected its far end, and re-auctioned its task, often enough
    for a property test to find it."""
    parts = nx.connected_components(graph)
    widest = max((diameter(graph.subgraph(part)) or 0 for part in parts), default=0)
    degree = max_degree(graph)
    turns = 1 if fanout is None or degree == 0 else math.ceil(degree / fanout)
    return one_hop_s * max(widest, 1) * turns


HOLDOFF_DEGREE = 19
"""The degree the 0.1 s holdoff was tuned on: a full mesh of 20 robots."""
HOLDOFF_CAP_S = 0.3
"""Longest scaled holdoff: a held-off change still goes well before the next
periodic rebroadcast (0.5 s)."""


def is_full_mesh(graph: nx.Graph) -> bool:
    """Every robot a neighbour of every other (``AsyncConfig.narrow_relays`` needs it)."""
    n: int = graph.number_of_nodes()
    edges: int = graph.number_of_edges()
    return n > 1 and edges == n * (n - 1) // 2


def holdoff_for(graph: nx.Graph, base_s: float) -> float:
    """CBBA's ``holdoff_s`` sized for ``graph``: ``base_s`` up to ``HOLDOFF_DEGREE``
    neighbours, then growing with the degree, at most ``HOLDOFF_CAP_S`` (and never
    below ``base_s``).

    A robot with ``d`` neighbours that all keep changing receives up to
    ``d / holdoff_s`` tables a second, and every one costs it a decode and a merge.
    A full mesh of 100 live agents on two cores (``bench live``) spent its CPU on
    that -- 1.7 million frames in a run, a million of them superseded before they
    were read -- and 199 of its 200 claims committed within 120 s.  Scaled (0.3 s at
    100 agents, 0.26 s at 50), ``bench live --robots 5,20,50,100`` committed all 200
    in 80 s (p50 29 s, from 54 s) and 50 agents' 100 in 5.1 s (from 8.5 s), in two
    runs of that command before and after.  Scaling with the degree keeps what each
    robot receives near what 20 robots send each other, whatever the fleet's size."""
    degree = max_degree(graph)
    scaled = base_s * degree / HOLDOFF_DEGREE
    return max(base_s, min(scaled, HOLDOFF_CAP_S))


class RepairRotation:
    """Who gets one robot's periodic rebroadcasts (``AsyncConfig.repair_fanout``): every
    neighbour, or ``fanout`` of them per rebroadcast taken in turn around the neighbour
    list, from a random starting place (so robots' turns do not line up).

    In turn rather than at random, because the failure detector counts on it: each of
    ``d`` neighbours gets a table every ``ceil(d / fanout)`` periods, never less often.
    Drawn at random, a lone link on a line at 50 % loss went without news for the
    whole ``failure_timeout_s`` often enough that a property test found it.  The
    per-link heartbeat period is so ``ceil(d / fanout)`` times ``rebroadcast_s``; where
    news of a robot has no other path (sparse graphs), scale ``failure_timeout_s`` by
    it to keep the false-suspicion odds of full fan-out."""

    def __init__(self, fanout: int | None, rng: np.random.Generator) -> None:
        self.fanout = fanout
        self.turn = int(rng.integers(0, 2**31))

    def targets(self, neighbours: Sequence[T]) -> list[T]:
        """The next rebroadcast's targets, in neighbour order (cyclically)."""
        d, fanout = len(neighbours), self.fanout
        if fanout is None or d <= fanout:
            return list(neighbours)
        start, self.turn = self.turn % d, self.turn + fanout
        return [neighbours[(start + i) % d] for i in range(fanout)]

    def narrowed(self, neighbours: Sequence[T], named: Iterable[T]) -> list[T]:
        """A narrowed change's targets (``AsyncConfig.narrow_relays``): the next
        rebroadcast's pick and the neighbours ``named``, in neighbour order."""
        picked = set(self.targets(neighbours)) | set(named)
        return [n for n in neighbours if n in picked]
