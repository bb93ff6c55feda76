"""Random fleets and graphs for property tests, built from one seed.

Everything derives from ``numpy.random.default_rng(seed)`` so a failing case is
reproduced by its seed alone; tests print it.
"""

from __future__ import annotations

import networkx as nx
import numpy as np

from consensus.fleet import Fleet
from experiments.fleets import SKILLS, generated_fleet
from netsim.topology import build_graph

KINDS = ("full", "line", "ring", "grid", "range", "edges")
__all__ = ["KINDS", "SKILLS", "TWO_ROBOTS", "random_fleet", "random_graph"]

TWO_ROBOTS = """
[[robots]]
id = "r0"
position = [5.0, 5.0]
speed = 1.0
skills = ["pick"]
[[robots]]
id = "r1"
position = [8.0, 5.0]
speed = 1.0
skills = ["pick"]
[[tasks]]
id = "t0"
position = [10.0, 10.0]
skill = "pick"
"""
"""The smallest scenario the loader takes: two pickers and one task (TOML)."""


def random_fleet(seed: int, n_robots: int, n_tasks: int, *, tight: bool = True) -> Fleet:
    """The experiments' generated fleet (see ``experiments.fleets``)."""
    return generated_fleet(seed, n_robots, n_tasks, "tight" if tight else "loose")


def random_graph(seed: int, kind: str, fleet: Fleet) -> nx.Graph:
    """A graph of ``kind``; ``edges`` is a random spanning tree plus a few chords."""
    positions = [r.position for r in fleet.robots]
    if kind != "edges":
        return build_graph(kind, positions, range_m=45.0)
    rng = np.random.default_rng(seed + 1)
    n = fleet.n_robots
    pairs = [(int(rng.integers(k)), k) for k in range(1, n)]
    pairs += [tuple(int(x) for x in rng.integers(n, size=2)) for _ in range(n // 3)]
    return build_graph("edges", positions, edges=pairs)
