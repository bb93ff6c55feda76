"""Robots that lie in CBBA: what a lying robot's tables say in place of the truth.

Theory of operation
-------------------
A ``lie`` fault (``netsim.faults``) makes one robot's every CBBA table false on
the wire: its own core stays honest -- it bids, builds its bundle and claims as
before -- but each table it sends is rewritten by ``tell`` just before the wire
codec encodes it, in the simulator (``netsim.sim``) and live (``swarm.agent``)
alike, so every peer decodes the lie with the real codec.  The lies:

* ``grab`` -- the liar names itself the winner of every task, at ``HUGE_BID``:
  honest robots drop those tasks from their bundles, and only the liar's own
  (honest) bundle is ever claimed;
* ``frame`` -- it names another robot (two on in the roster, cyclically: in a
  fleet of two, itself) the winner of everything, at ``HUGE_BID``;
* ``from_the_future`` -- it stamps its news of every robot ``FUTURE_S`` ahead,
  so whatever it relays outranks what honest robots heard first-hand.

CBBA is not Byzantine-tolerant and does not try to be: believed lies cost
score and liveness.  What they must not cost is safety: a task runs only under a
committed claim, and the ledger accepts a ``Claim`` only for an open task, so
no lie in the auction can put two robots on one task (``tests/test_liars.py``
and ``swarm faults --sim --lies``).  Lies within Raft itself (a forged term or
vote) are out of scope: the ledger trusts its voters.
"""

from __future__ import annotations

from dataclasses import replace

from consensus.messages import BidTable

LIES = ("frame", "from_the_future", "grab")
HUGE_BID = 1e6
"""Far above any bid the shipped scenarios and generated fleets give (task values
are in the hundreds at most); a scenario with larger values would see the lie win
less."""
FUTURE_S = 1e6
"""How far ahead ``from_the_future`` stamps its news."""


def tell(lie: str, table: BidTable, n_robots: int) -> BidTable:
    """``table`` as a robot telling ``lie`` sends it (``LIES``)."""
    n = len(table.winners)
    if lie == "grab":
        return replace(table, winners=(table.sender,) * n, winning_bids=(HUGE_BID,) * n)
    if lie == "frame":
        framed = (table.sender + 2) % n_robots
        return replace(table, winners=(framed,) * n, winning_bids=(HUGE_BID,) * n)
    if lie == "from_the_future":
        return replace(table, timestamps=tuple(s + FUTURE_S for s in table.timestamps))
    raise ValueError(f"lie: expected one of {' | '.join(LIES)}, got {lie!r}")
