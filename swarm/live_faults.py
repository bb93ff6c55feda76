"""The scenario's ``[[faults]]`` schedule, played live by the launcher.

Theory of operation
-------------------
The simulator and the live swarm read one schedule with one applier:
``netsim.faults.FaultState``.  The launcher's ``LiveFaults`` feeds it each
fault when its ``at`` comes (wall seconds since the shared epoch) and, on every
``step``, turns the ``Cuts`` in force into what real processes can feel:

* robots newly down are SIGKILLed, robots back up (``restart``) are started
  again -- the agent rebinds its published endpoint and replays its WAL --
  robots newly paused get SIGSTOP and resumed ones SIGCONT (``transitions``);
* the network part -- directed pairs cut by partitions and by flaps in their
  down phase, extra loss per link from loss bursts, clock rates from
  ``clock_skew`` -- becomes ``net()``, which the launcher merges into
  ``RUN/net.json`` for the agents: the transport drops frames to a cut peer
  and adds the burst's loss to its link model; the agent's clock runs at the
  given rate (``swarm.agent.Clock``); a robot told to ``lie`` rewrites its CBBA
  tables as it sends them (``netsim.lies``).

The scenario's topology is not a fault: every agent sends its CBBA tables to
its topology's neighbours -- with ``range`` on a floor, those within radio range
by the latest poses, as the robots drive (``swarm.agent``) -- and Raft to any
robot; the schedule's faults cut links on top of that.  Resolution is the
launcher's loop (``serve`` every 0.2 s), so a fault lands within about that much
of its ``at``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from netsim.faults import Cuts, FaultSchedule, FaultState

Transition = tuple[str, str]
"""(``crash`` | ``restart`` | ``pause`` | ``resume``, robot id)."""


class LiveFaults:
    """Apply a schedule as wall time passes; report process transitions and net state."""

    def __init__(self, schedule: FaultSchedule, robots: Sequence[str]) -> None:
        self.waiting = list(schedule.faults)
        self.robots = tuple(robots)
        self.state = FaultState()
        self.cuts = Cuts()
        self.applied: list[Any] = []
        """Faults put in force so far, in order (for the trace)."""

    def step(self, elapsed_s: float) -> list[Transition]:
        """Apply every fault due by ``elapsed_s``; the process transitions they imply."""
        before = self.cuts
        while self.waiting and self.waiting[0].at <= elapsed_s:
            fault = self.waiting.pop(0)
            self.state.apply(fault)
            self.applied.append(fault)
        self.cuts = self.state.at(max(elapsed_s, self.cuts.at))
        out: list[Transition] = []
        out += [("crash", r) for r in sorted(self.cuts.down - before.down)]
        out += [("restart", r) for r in sorted(before.down - self.cuts.down)]
        paused, was = self.cuts.paused - self.cuts.down, before.paused - before.down
        out += [("pause", r) for r in sorted(paused - was)]
        out += [("resume", r) for r in sorted(was - paused) if r not in self.cuts.down]
        return out

    def net(self) -> dict[str, Any]:
        """The network state in force, as ``net.json`` carries it."""
        cuts, robots = self.cuts, self.robots
        pairs = [(a, b) for a in robots for b in robots if a != b]
        loss = [[a, b, round(p, 6)] for a, b in pairs if (p := cuts.extra_loss(a, b)) > 0]
        rates = {r: rate for r, rate in cuts.clock_rates if rate != 0.0}
        lies = {r: lie for r in robots if (lie := cuts.lie_of(r)) is not None}
        return {
            "blocked": sorted([a, b] for a, b in pairs if cuts.blocked(a, b)),
            "extra_loss": loss,
            "clock_rate": rates,
            "lies": lies,
        }
