"""The only module that imports zmq: one ROUTER socket per robot, netsim applied live.

Theory of operation
-------------------
Every robot binds one ROUTER socket (loopback by default) whose routing id is
its robot id, and connects to every peer's endpoint.  ``ROUTER_MANDATORY`` is
on, so a send to a peer whose connection is not up raises instead of
vanishing: every such failure is counted (``unroutable``) and the protocol's
own retries cover it.  High-water marks bound the queues (``hwm`` frames).

Outgoing frames pass through the same link models the simulator uses
(``netsim.links.Link``, one per destination, seeded from the run seed and the
robot id): a frame may be dropped (counted by reason), duplicated, delayed or
reordered; delayed frames wait in a heap and leave when due -- except a copy
delayed by more than ``MAX_DELAY_S`` (a heavy-tailed delay model can draw
infinity), counted ``dropped:never``: no run waits that long for it, and the
heap would otherwise keep a frame of every such send until the robot stops.  Partitions are
live state (``block``/``unblock``) set from the launcher's control commands.
Time is ``time.monotonic()``; nothing here decodes frames -- ``swarm.wire``
does, in the agent.
"""

from __future__ import annotations

import heapq
import time
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import replace

import numpy as np
import zmq

from consensus.errors import UsageError
from netsim.links import Link, LinkModel

MAX_DELAY_S = 86_400.0
"""A copy delayed longer than a day is dropped (``dropped:never``), not kept."""
POLL_LIMIT = 4096
"""Most frames read in one ``receive`` call, so one busy peer cannot starve the loop.
Large, because a robot behind on its reading must reach the Raft messages queued
behind peers' CBBA tables, most of which the agent then skips unread
(``swarm.agent.split_frames``); reading a frame costs a few microseconds."""


_NOBLOCK, _MORE_NOBLOCK = int(zmq.NOBLOCK), int(zmq.SNDMORE | zmq.NOBLOCK)
"""zmq's flags as plain ints.  pyzmq's are enum members: every ``|`` or ``&`` on one
builds a new enum object, and ``send_multipart``/``recv_multipart`` do that per part
(so does every ``getsockopt``, to look up the option's type).  Measured on loopback:
sending ``[id, frame]`` 4.2 -> 2.2 us; reading one 5.2 -> 1.9 us, parts read as
frames until ``Frame.more`` is false and the queue until ``Again``."""


class BindError(UsageError):
    """The robot's own endpoint cannot be bound: the message names it and the OS's reason."""


class Transport:
    """A robot's socket, its peers, the live link models and the drop counters."""

    def __init__(
        self,
        robot: str,
        endpoint: str,
        peers: dict[str, str],
        link: LinkModel,
        seed: int,
        hwm: int = 1000,
    ) -> None:
        self.robot, self.peers = robot, dict[str, str]()
        self.routing_ids: dict[str, bytes] = {}
        self.context = zmq.Context.instance()
        self.socket = self.context.socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.ROUTING_ID, robot.encode())
        self.socket.setsockopt(zmq.ROUTER_MANDATORY, 1)
        self.socket.setsockopt(zmq.SNDHWM, hwm)
        self.socket.setsockopt(zmq.RCVHWM, hwm)
        self.socket.setsockopt(zmq.LINGER, 0)
        try:
            self.endpoint = _bind(self.socket, endpoint)
        except zmq.ZMQError as exc:  # not this host's address, a port in use, no such host
            self.socket.close(linger=0)
            reason = zmq.strerror(exc.errno) if exc.errno else str(exc)  # without "(addr=...)"
            raise BindError(f"cannot bind {endpoint}: {reason}") from None
        self.poller = zmq.Poller()
        self.poller.register(self.socket, zmq.POLLIN)
        self.model, self.seed = link, seed
        self.links: dict[str, Link] = {}
        for peer, address in sorted(peers.items()):
            self.add_peer(peer, address)
        self.blocked: set[str] = set()
        self.delayed: list[tuple[float, int, str, bytes]] = []
        self.seq = 0
        self.counts: Counter[str] = Counter()

    def add_peer(self, peer: str, address: str) -> None:
        """Connect to ``peer`` at ``address``; its link model gets its own seeded stream."""
        if peer == self.robot:
            return
        self.peers[peer] = address
        self.routing_ids[peer] = peer.encode()
        self.socket.connect(address)
        self.links[peer] = Link(self.model, _rng(self.seed, self.robot, peer))

    def set_model(self, model: LinkModel, extra_loss: Mapping[str, float] | None = None) -> None:
        """Change every outgoing link's model live (e.g. ``swarm net loss 0.2``);
        ``extra_loss`` adds a loss burst to some peers' links (independent losses)."""
        self.model, extra = model, extra_loss or {}
        for peer, link in self.links.items():
            p = extra.get(peer, 0.0)
            link.model = replace(model, loss=1 - (1 - model.loss) * (1 - p)) if p else model

    def broadcast(self, peers: Iterable[str], frame: bytes) -> None:
        """Send ``frame`` to each peer but this robot."""
        self.send_all((peer, frame) for peer in peers if peer != self.robot)

    def send_all(self, frames: Iterable[tuple[str, bytes]]) -> None:
        """Offer each ``(to, frame)`` to its link model, in order, then hand zmq every
        frame due; the clock is read once for the lot."""
        now = time.monotonic()
        for to, frame in frames:
            self._offer(to, frame, now)
        self.flush()

    def _offer(self, to: str, frame: bytes, now: float) -> None:
        self.counts["sent"] += 1
        if to in self.blocked or to not in self.links:
            self.counts["dropped:partition" if to in self.blocked else "dropped:unknown"] += 1
            return
        copies, reason = self.links[to].send(frame, now)
        if reason is not None:
            self.counts[f"dropped:{reason}"] += 1
        for at, payload, duplicate, _ in copies:
            self.counts["duplicated"] += duplicate
            if not at - now <= MAX_DELAY_S:  # also inf and nan
                self.counts["dropped:never"] += 1
                continue
            heapq.heappush(self.delayed, (at, self.seq, to, payload))
            self.seq += 1

    def flush(self) -> None:
        """Hand every due frame to zmq."""
        now = time.monotonic()
        while self.delayed and self.delayed[0][0] <= now:
            _, _, to, frame = heapq.heappop(self.delayed)
            self._put(to, frame)

    def next_due(self) -> float | None:
        return self.delayed[0][0] if self.delayed else None

    def receive(self, timeout_s: float) -> list[tuple[str, bytes]]:
        """Frames that arrived within ``timeout_s`` (at most POLL_LIMIT)."""
        frames: list[tuple[str, bytes]] = []
        if not self.poller.poll(max(0, int(timeout_s * 1000))):
            return frames
        socket = self.socket
        while len(frames) < POLL_LIMIT:
            try:  # read until nothing is queued; a message is read whole (Frame.more)
                part = socket.recv(_NOBLOCK, copy=False)
                parts = [part.bytes]
                while part.more:
                    part = socket.recv(_NOBLOCK, copy=False)
                    parts.append(part.bytes)
            except zmq.Again:
                break
            if len(parts) != 2:
                self.counts["dropped:framing"] += 1
                continue
            frames.append((parts[0].decode(errors="replace"), parts[1]))
        self.counts["received"] += len(frames)
        return frames

    def _put(self, to: str, frame: bytes) -> None:
        try:
            socket = self.socket  # [routing id, frame]; once the first part is taken, all are
            socket.send(self.routing_ids[to], _MORE_NOBLOCK)
            socket.send(frame, _NOBLOCK)
        except zmq.ZMQError as exc:  # EHOSTUNREACH (not connected yet) or EAGAIN (HWM)
            self.counts[
                "dropped:unroutable" if exc.errno == zmq.EHOSTUNREACH else "dropped:hwm"
            ] += 1
        else:
            self.counts["delivered_to_socket"] += 1

    def close(self) -> None:
        self.socket.close(linger=0)


def _bind(socket: zmq.Socket, endpoint: str) -> str:  # type: ignore[type-arg]
    """Bind ``tcp://host:port``; port 0 picks a free one. Returns the real endpoint."""
    if endpoint.endswith(":0"):
        host = endpoint.rsplit(":", 1)[0]
        port = socket.bind_to_random_port(host)
        return f"{host}:{port}"
    socket.bind(endpoint)
    return endpoint


def _rng(seed: int, robot: str, peer: str) -> np.random.Generator:
    words = [seed, *robot.encode(), 0, *peer.encode()]
    return np.random.default_rng(words)
