"""Link models: what the network does to each frame on one directed link.

Theory of operation
-------------------
A ``LinkModel`` is the configuration of one directed link (immutable data parsed
from the scenario's ``[network]`` table, overridden per link by
``[[network.links]]``).  A ``Link`` is a model plus that link's mutable state
(the Gilbert-Elliott chain state, the time the link is busy until) and its own
random generator.  A ``Network`` holds the ``Link`` of every directed pair of
robots.  ``Link.transmit(frame, now)`` (``Link.send`` for the simulator: the
same fates as plain tuples) decides a frame's fate in this order, taking its
random draws in this order too:

1. Serialisation.  With ``bandwidth_kbps`` the frame waits until the link is
   free (FIFO), then takes ``len(frame) * 8 / (bandwidth_kbps * 1000)`` s; it
   has *departed* when that ends.  A frame lost afterwards still used the link.
2. Loss.  With ``burst`` the two-state Gilbert-Elliott chain first advances one
   step (good -> bad with ``p_good_bad``, bad -> good with ``p_bad_good``), then
   the frame is lost with the current state's loss probability: reason
   ``"burst"`` in the bad state, ``"loss"`` in the good state.  Without
   ``burst``, loss is Bernoulli(``loss``), reason ``"loss"``.  Then any extra
   loss the caller passes (a fault schedule's loss burst), reason
   ``"loss_burst"``.  The chain starts in the good state.  Stationary
   probability of the bad state: ``p_good_bad / (p_good_bad + p_bad_good)``;
   a bad run lasts ``1 / p_bad_good`` frames on average.
3. Copies.  One copy, plus a second (``duplicate=True``) with probability
   ``duplicate``; the duplicate does not use the link a second time.  Each copy
   independently samples its propagation delay (the latency distribution plus
   uniform jitter, total clipped at 0), is held back ``reorder_delay_ms`` more
   with probability ``reorder`` (so later frames overtake it), and has 1..3
   distinct bits flipped with probability ``corrupt`` (an empty frame cannot
   be corrupted).

Random draws, and what they cost: every yes/no decision (chain step, loss,
extra loss, duplicate, reorder, corrupt) compares one ``rng.random()`` with
its probability, drawn even when the probability is 0.  One numpy call per
decision costs more than the decision, so a link whose delays need nothing
but uniforms (constant or uniform latency, uniform jitter) takes its
``rng.random()`` values ``UNIFORM_BLOCK`` at a time -- ``rng.random(n)`` is
exactly the next ``n`` scalar draws -- and computes ``rng.uniform(a, b)`` as
numpy does, ``a + (b - a) * u``.  Before any other draw (a normal delay, the
bit positions of a corruption) it puts the generator back where the scalar
calls would have left it (the state saved before the block, then as many
draws as were used).  The stream is draw for draw the one of plain scalar
calls: same seed, same fates as without the blocks.

Units: configuration in milliseconds and kbit/s; ``now`` and ``Delivery.at``
in virtual seconds.  Keys (all optional; see ``LINK_KEYS``)::

    latency_ms = 20                                          # constant
    latency_ms = {dist = "uniform", low = 5, high = 30}
    latency_ms = {dist = "normal", mean = 20, std = 5}       # truncated at 0 by resampling
    latency_ms = {dist = "lognormal", mu = 3.0, sigma = 0.5} # ln(delay in ms) ~ N(mu, sigma)
    latency_ms = {dist = "pareto", scale = 10, shape = 2.5}  # P(delay > x) = (scale/x)**shape
    jitter_ms = 2                 # + uniform(-2, +2) ms
    loss = 0.05                   # with burst: the good-state loss, unless burst.loss_good
    burst = {p_good_bad = 0.01, p_bad_good = 0.3, loss_bad = 1.0, loss_good = 0.0}
    duplicate = 0.01
    reorder = 0.05
    reorder_delay_ms = 60         # default: 3 x the mean latency, at least 1 ms
    corrupt = 0.001
    bandwidth_kbps = 1000         # default: unlimited (no serialisation delay)

Invariants: the same generator state and the same calls give the same
deliveries; every directed link draws from its own generator, derived from the
network's generator and the link's name only, so adding robots or overrides
never changes another link's stream; no copy arrives before its frame
departed; with a constant delay, no jitter and no reorder, copies arrive in
FIFO order.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy

from consensus.errors import UsageError

DISTRIBUTIONS: dict[str, tuple[str, ...]] = {
    "constant": ("value",),
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "lognormal": ("mu", "sigma"),
    "pareto": ("scale", "shape"),
}
"""Latency distribution name -> its parameter names, in ``Delay.parameters`` order."""

LINK_KEYS: frozenset[str] = frozenset(
    "latency_ms jitter_ms loss burst duplicate reorder reorder_delay_ms corrupt "
    "bandwidth_kbps".split()
)
"""The ``[network]`` keys ``LinkModel.from_config`` consumes; callers reject the rest."""

BURST_KEYS: tuple[str, ...] = ("p_good_bad", "p_bad_good", "loss_bad", "loss_good")

DROP_REASONS: tuple[str, ...] = ("loss", "burst", "loss_burst")

UNIFORM_BLOCK = 256
"""Uniform draws a link takes from its generator at once (see "Random draws")."""

Fate = tuple[float, bytes, bool, bool]
"""One copy as ``Link.send`` returns it: (arrival time, frame, duplicate, corrupted)."""


def expect_number(value: Any, where: str, low: float = -math.inf, *, above: bool = False) -> float:
    """``value`` as a float if it is a finite real number >= ``low`` (> ``low`` if ``above``)."""
    bound = f" {'>' if above else '>='} {low:g}" if low > -math.inf else ""
    ok = type(value) in (int, float) and math.isfinite(value)
    if not ok or value < low or (above and value == low):
        raise UsageError(f"{where}: expected a finite number{bound}, got {value!r}")
    return float(value)


def expect_probability(value: Any, where: str) -> float:
    """``value`` as a float if it is a number in [0, 1]."""
    if type(value) not in (int, float) or not 0.0 <= value <= 1.0:
        raise UsageError(f"{where}: expected a probability in [0, 1], got {value!r}")
    return float(value)


def _truncated_normal(rng: numpy.random.Generator, mean: float, std: float) -> float:
    # Resample rather than clip, so there is no point mass at 0; mean >= 0 keeps
    # the acceptance rate at or above 1/2.
    while True:
        value = float(rng.normal(mean, std))
        if value >= 0.0:
            return value


_SAMPLERS: dict[str, Callable[[numpy.random.Generator, tuple[float, ...]], float]] = {
    "constant": lambda rng, p: p[0],
    "uniform": lambda rng, p: float(rng.uniform(p[0], p[1])),
    "normal": lambda rng, p: _truncated_normal(rng, p[0], p[1]),
    "lognormal": lambda rng, p: float(rng.lognormal(p[0], p[1])),
    # numpy's pareto is Lomax (Pareto II); shift by one and scale for the classical Pareto.
    "pareto": lambda rng, p: p[0] * (1.0 + float(rng.pareto(p[1]))),
}


@dataclass(frozen=True, slots=True)
class Delay:
    """A propagation-delay distribution in milliseconds (see ``DISTRIBUTIONS``)."""

    dist: str = "constant"
    parameters: tuple[float, ...] = (0.0,)

    def sample_ms(self, rng: numpy.random.Generator) -> float:
        """One delay in milliseconds, never negative."""
        return _SAMPLERS[self.dist](rng, self.parameters)

    @property
    def mean_ms(self) -> float:
        """The configured mean (a normal's untruncated mean; a heavy Pareto's median);
        inf when it exceeds any float, as a legitimate heavy tail's may (a lognormal's
        ``mu = 1000``, a Pareto's ``shape = 0.0005``): a reordered copy held back that
        long is simply never delivered within a run."""
        try:
            return self._mean_ms()
        except OverflowError:  # math.exp or ** beyond the largest float
            return math.inf

    def _mean_ms(self) -> float:
        p = self.parameters
        if self.dist == "uniform":
            return (p[0] + p[1]) / 2.0
        if self.dist == "lognormal":
            return math.exp(p[0] + p[1] ** 2 / 2.0)
        if self.dist == "pareto":
            return p[0] * p[1] / (p[1] - 1.0) if p[1] > 1.0 else p[0] * 2.0 ** (1.0 / p[1])
        return p[0]

    @classmethod
    def from_config(cls, value: Any, where: str) -> Delay:
        """A bare number (constant) or a ``{dist = ..., <parameters>}`` table."""
        if not isinstance(value, Mapping):
            return cls("constant", (expect_number(value, where, 0.0),))
        dist = value.get("dist")
        if dist not in DISTRIBUTIONS:
            expected = "|".join(DISTRIBUTIONS)
            raise UsageError(f"{where}.dist: expected one of {expected}, got {dist!r}")
        names = DISTRIBUTIONS[dist]
        for key in sorted(set(value) - set(names) - {"dist"}):
            raise UsageError(
                f"{where}.{key}: unknown key for dist {dist!r} (expected {', '.join(names)})"
            )
        for name in names:
            if name not in value:
                raise UsageError(f"{where}.{name}: missing (required for dist {dist!r})")
        return cls(dist, _delay_parameters(dist, value, where))

    def to_config(self) -> float | dict[str, Any]:
        """The inverse of ``from_config``."""
        if self.dist == "constant":
            return self.parameters[0]
        return {
            "dist": self.dist,
            **dict(zip(DISTRIBUTIONS[self.dist], self.parameters, strict=True)),
        }


def _delay_parameters(dist: str, table: Mapping[str, Any], where: str) -> tuple[float, ...]:
    """Validated parameters of ``dist``, in ``DISTRIBUTIONS`` order."""
    names = DISTRIBUTIONS[dist]
    lows = {"low": 0.0, "mean": 0.0, "std": 0.0, "sigma": 0.0, "value": 0.0}
    values = tuple(expect_number(table[n], f"{where}.{n}", lows.get(n, -math.inf)) for n in names)
    if dist == "uniform" and values[1] < values[0]:
        raise UsageError(f"{where}.high: expected a number >= low ({values[0]:g}), got {values[1]}")
    if dist == "pareto":
        for name, number in zip(names, values, strict=True):
            expect_number(number, f"{where}.{name}", 0.0, above=True)
    return values


@dataclass(frozen=True, slots=True)
class Burst:
    """Gilbert-Elliott loss: a two-state Markov chain advanced once per frame.

    ``loss_good`` None means "use the link's ``loss``" in the good state.
    """

    p_good_bad: float
    p_bad_good: float
    loss_bad: float = 1.0
    loss_good: float | None = None

    @property
    def stationary_bad(self) -> float:
        """Long-run fraction of frames that find the chain in the bad state."""
        return self.p_good_bad / (self.p_good_bad + self.p_bad_good)

    @classmethod
    def from_config(cls, value: Any, where: str) -> Burst:
        if not isinstance(value, Mapping):
            raise UsageError(f"{where}: expected a table with {', '.join(BURST_KEYS)}")
        for key in sorted(set(value) - set(BURST_KEYS)):
            raise UsageError(f"{where}.{key}: unknown key (expected {', '.join(BURST_KEYS)})")
        for key in ("p_good_bad", "p_bad_good"):
            if key not in value:
                raise UsageError(f"{where}.{key}: missing")
        p_bad_good = expect_probability(value["p_bad_good"], f"{where}.p_bad_good")
        if p_bad_good == 0.0:
            raise UsageError(f"{where}.p_bad_good: expected > 0, or the bad state never ends")
        good = value.get("loss_good")
        return cls(
            p_good_bad=expect_probability(value["p_good_bad"], f"{where}.p_good_bad"),
            p_bad_good=p_bad_good,
            loss_bad=expect_probability(value.get("loss_bad", 1.0), f"{where}.loss_bad"),
            loss_good=None if good is None else expect_probability(good, f"{where}.loss_good"),
        )


_PROBABILITY_KEYS = ("loss", "duplicate", "reorder", "corrupt")


@dataclass(frozen=True, slots=True)
class LinkModel:
    """The configuration of one directed link; the default is a perfect, instant link."""

    latency: Delay = Delay()
    jitter_ms: float = 0.0
    loss: float = 0.0
    burst: Burst | None = None
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay_ms: float | None = None
    corrupt: float = 0.0
    bandwidth_kbps: float | None = None

    @property
    def reorder_extra_ms(self) -> float:
        """Hold-back of a reordered copy: ``reorder_delay_ms`` or 3 x mean latency (>= 1 ms)."""
        if self.reorder_delay_ms is not None:
            return self.reorder_delay_ms
        return max(3.0 * self.latency.mean_ms, 1.0)

    @classmethod
    def from_config(
        cls, table: Mapping[str, Any], where: str = "network", base: LinkModel | None = None
    ) -> LinkModel:
        """``base`` (default: a perfect link) with the ``LINK_KEYS`` found in ``table``."""
        changes: dict[str, Any] = {}
        if "latency_ms" in table:
            changes["latency"] = Delay.from_config(table["latency_ms"], f"{where}.latency_ms")
        if "burst" in table:
            changes["burst"] = Burst.from_config(table["burst"], f"{where}.burst")
        for key in _PROBABILITY_KEYS:
            if key in table:
                changes[key] = expect_probability(table[key], f"{where}.{key}")
        for key in ("jitter_ms", "reorder_delay_ms"):
            if key in table:
                changes[key] = expect_number(table[key], f"{where}.{key}", 0.0)
        if "bandwidth_kbps" in table:
            bandwidth = table["bandwidth_kbps"]
            changes["bandwidth_kbps"] = expect_number(
                bandwidth, f"{where}.bandwidth_kbps", 0, above=True
            )
        return replace(base or cls(), **changes)

    def to_config(self) -> dict[str, Any]:
        """A table that ``from_config`` turns back into this model."""
        table: dict[str, Any] = {
            "latency_ms": self.latency.to_config(),
            "jitter_ms": self.jitter_ms,
        }
        table.update({key: getattr(self, key) for key in _PROBABILITY_KEYS})
        if self.burst is not None:
            burst = {key: getattr(self.burst, key) for key in BURST_KEYS}
            table["burst"] = {key: value for key, value in burst.items() if value is not None}
        for key in ("reorder_delay_ms", "bandwidth_kbps"):
            if getattr(self, key) is not None:
                table[key] = getattr(self, key)
        return table


@dataclass(frozen=True, slots=True)
class Delivery:
    """One copy of a frame arriving at ``at`` (virtual seconds)."""

    at: float
    frame: bytes
    duplicate: bool
    corrupted: bool


def flip_bits(frame: bytes, rng: numpy.random.Generator) -> bytes:
    """``frame`` with 1..3 distinct bits flipped (fewer if the frame is shorter)."""
    bits = len(frame) * 8
    count = min(int(rng.integers(1, 4)), bits)
    flipped = bytearray(frame)
    for position in sorted(int(p) for p in rng.choice(bits, size=count, replace=False)):
        flipped[position // 8] ^= 1 << (position % 8)
    return bytes(flipped)


class Link:
    """One directed link: a model, its random generator, its chain and queue state."""

    def __init__(self, model: LinkModel, rng: numpy.random.Generator) -> None:
        self._model = model
        self._rng = rng
        self._bad = False
        self._busy_until = -math.inf
        self._uniforms: list[float] = []
        self._next_uniform = 0
        self._block_start: Mapping[str, Any] | None = None
        """The generator's state before the current block of uniforms (None: no block)."""
        self._blocks = _uniform_only(model)
        self._inline = _inline(model)

    @property
    def model(self) -> LinkModel:
        return self._model

    @model.setter
    def model(self, model: LinkModel) -> None:
        """Swap the model live; the queue is kept, the chain restarts good if burst is gone."""
        self._model = model
        self._bad = self._bad and model.burst is not None
        self._blocks = _uniform_only(model)
        self._inline = _inline(model)
        if not self._blocks:
            self._generator()

    @property
    def in_bad_state(self) -> bool:
        """Whether the Gilbert-Elliott chain is in its bad state."""
        return self._bad

    @property
    def busy_until(self) -> float:
        """When the last frame accepted finishes serialising (-inf: never used)."""
        return self._busy_until

    def transmit(
        self, frame: bytes, now: float, *, extra_loss: float = 0.0
    ) -> tuple[tuple[Delivery, ...], str | None]:
        """The copies of ``frame`` sent at ``now`` (0, 1 or 2), and the drop reason if lost."""
        copies, reason = self.send(frame, now, extra_loss)
        return tuple(Delivery(*copy) for copy in copies), reason

    def send(
        self, frame: bytes, now: float, extra_loss: float = 0.0
    ) -> tuple[list[Fate], str | None]:
        """``transmit`` without the ``Delivery`` objects (the simulator's hot path)."""
        if self._inline is not None and self._next_uniform + _MOST_DRAWS <= len(self._uniforms):
            fates = self._send_inline(frame, now, extra_loss, self._inline)
            if fates is not None:
                return fates
        departed = now if self._model.bandwidth_kbps is None else self._serialise(len(frame), now)
        reason = self._loss_reason(extra_loss)
        if reason is not None:
            return [], reason
        duplicated = self._uniform() < self._model.duplicate
        copies = [self._copy(frame, departed, duplicate=False)]
        if duplicated:
            copies.append(self._copy(frame, departed, duplicate=True))
        return copies, None

    def _send_inline(
        self, frame: bytes, now: float, extra_loss: float, hold_ms: tuple[float, float]
    ) -> tuple[list[Fate], str | None] | None:
        """``send`` on a link with a constant delay and nothing but Bernoulli draws, while
        the block holds all a frame may take (``_MOST_DRAWS``): the same draws in the
        same order, read from the block in place.  None (nothing consumed): a copy is
        corrupted, which needs the generator; ``send`` then takes the general path."""
        model, draws, index = self._model, self._uniforms, self._next_uniform
        if draws[index] < model.loss:
            self._next_uniform = index + 1
            return [], "loss"
        index += 1
        if extra_loss > 0.0:
            if draws[index] < extra_loss:
                self._next_uniform = index + 1
                return [], "loss_burst"
            index += 1
        copies = [False, True] if draws[index] < model.duplicate else [False]
        index += 1
        fates = []
        for duplicate in copies:
            delay_ms = hold_ms[0] + hold_ms[1] if draws[index] < model.reorder else hold_ms[0]
            if draws[index + 1] < model.corrupt and frame:
                return None
            index += 2
            fates.append((now + delay_ms / 1000.0, frame, duplicate, False))
        self._next_uniform = index
        return fates, None

    def _uniform(self) -> float:
        """The stream's next ``rng.random()``, from the current block if blocks are on."""
        if not self._blocks:
            return float(self._rng.random())
        index = self._next_uniform
        if index >= len(self._uniforms):
            self._block_start = self._rng.bit_generator.state
            self._uniforms, index = self._rng.random(UNIFORM_BLOCK).tolist(), 0
        self._next_uniform = index + 1
        return self._uniforms[index]

    def _generator(self) -> numpy.random.Generator:
        """The generator, placed just after the last uniform used (block discarded)."""
        if self._block_start is not None:
            self._rng.bit_generator.state = self._block_start
            self._rng.random(self._next_uniform)  # the draws the block served
            self._block_start, self._uniforms, self._next_uniform = None, [], 0
        return self._rng

    def _serialise(self, size: int, now: float) -> float:
        """Departure time of a ``size``-byte frame offered at ``now`` (FIFO queue)."""
        if self._model.bandwidth_kbps is None:
            return now
        start = max(now, self._busy_until)
        self._busy_until = start + size * 8 / (self._model.bandwidth_kbps * 1000.0)
        return self._busy_until

    def _loss_reason(self, extra_loss: float) -> str | None:
        model, uniform = self._model, self._uniform
        probability, reason = model.loss, "loss"
        if model.burst is not None:
            leave = model.burst.p_bad_good if self._bad else model.burst.p_good_bad
            self._bad = self._bad != (uniform() < leave)
            if self._bad:
                probability, reason = model.burst.loss_bad, "burst"
            elif model.burst.loss_good is not None:
                probability = model.burst.loss_good
        if uniform() < probability:
            return reason
        if extra_loss > 0.0 and uniform() < extra_loss:
            return "loss_burst"
        return None

    def _copy(self, frame: bytes, departed: float, *, duplicate: bool) -> Fate:
        model, uniform = self._model, self._uniform
        delay_ms = self._delay_ms(model.latency)
        if model.jitter_ms > 0.0:
            low, high = -model.jitter_ms, model.jitter_ms
            delay_ms = max(0.0, delay_ms + (low + (high - low) * uniform()))  # rng.uniform
        if uniform() < model.reorder:
            delay_ms += model.reorder_extra_ms
        corrupted = uniform() < model.corrupt and len(frame) > 0
        payload = flip_bits(frame, self._generator()) if corrupted else frame
        return (departed + delay_ms / 1000.0, payload, duplicate, corrupted)

    def _delay_ms(self, latency: Delay) -> float:
        if latency.dist == "constant":
            return latency.parameters[0]
        if latency.dist == "uniform":
            low, high = latency.parameters
            return low + (high - low) * self._uniform()  # exactly rng.uniform(low, high)
        return latency.sample_ms(self._generator())


_MOST_DRAWS = 7
"""Draws one frame takes at most on an inline link: loss, extra loss, duplicate, and
reorder and corrupt for each of two copies."""


def _inline(model: LinkModel) -> tuple[float, float] | None:
    """(delay, reorder hold-back) in ms if ``Link._send_inline`` serves this model: a
    constant delay, no jitter, burst or bandwidth; else None."""
    simple = model.burst is None and model.bandwidth_kbps is None and model.jitter_ms == 0.0
    if not (simple and model.latency.dist == "constant"):
        return None
    return (model.latency.parameters[0], model.reorder_extra_ms)


def _uniform_only(model: LinkModel) -> bool:
    """Does a frame on this link need only uniform draws (blocks pay off)?"""
    return model.latency.dist in ("constant", "uniform")


def _link_key(src: str, dst: str) -> tuple[int, ...]:
    """Four 32-bit words naming the directed link, stable across runs and platforms."""
    digest = hashlib.blake2b(f"{src}\x00{dst}".encode(), digest_size=16).digest()
    return tuple(int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4))


class Network:
    """All directed links of a fleet, created on first use, each with its own generator."""

    def __init__(
        self,
        robots: Sequence[str],
        default: LinkModel,
        overrides: Mapping[tuple[str, str], LinkModel],
        rng: numpy.random.Generator,
    ) -> None:
        self._robots = tuple(robots)
        if len(set(self._robots)) != len(self._robots):
            raise UsageError(f"robots: ids must be unique, got {list(self._robots)}")
        self._default = default
        self._links: dict[tuple[str, str], Link] = {}
        self._overrides: dict[tuple[str, str], LinkModel] = {}
        for (src, dst), model in sorted(overrides.items()):
            self.set_override(src, dst, model)
        # One draw from the caller's generator; every link's stream is a function of
        # it and the link's name alone (SeedSequence spawn_key), never of other links.
        self._entropy = [int(word) for word in rng.integers(0, 2**32, size=4, dtype=numpy.uint64)]

    @property
    def robots(self) -> tuple[str, ...]:
        return self._robots

    @property
    def default(self) -> LinkModel:
        return self._default

    def model(self, src: str, dst: str) -> LinkModel:
        """The model configured for ``src -> dst``."""
        self._check_pair(src, dst)
        return self._overrides.get((src, dst), self._default)

    def link(self, src: str, dst: str) -> Link:
        """The live link ``src -> dst``."""
        self._check_pair(src, dst)
        link = self._links.get((src, dst))
        if link is None:
            seeds = numpy.random.SeedSequence(self._entropy, spawn_key=_link_key(src, dst))
            link = Link(self.model(src, dst), numpy.random.Generator(numpy.random.PCG64(seeds)))
            self._links[(src, dst)] = link
        return link

    def set_default(self, model: LinkModel) -> None:
        """Replace the model of every link without an override."""
        self._default = model
        self._refresh()

    def set_override(self, src: str, dst: str, model: LinkModel) -> None:
        """Give ``src -> dst`` its own model."""
        self._check_pair(src, dst)
        self._overrides[(src, dst)] = model
        self._refresh()

    def set_loss(self, probability: float) -> None:
        """Set the Bernoulli (good-state) loss of every link, overrides included."""
        loss = expect_probability(probability, "loss")
        self._default = replace(self._default, loss=loss)
        for pair in sorted(self._overrides):
            self._overrides[pair] = replace(self._overrides[pair], loss=loss)
        self._refresh()

    def _refresh(self) -> None:
        for (src, dst), link in sorted(self._links.items()):
            link.model = self.model(src, dst)

    def _check_pair(self, src: str, dst: str) -> None:
        for name, robot in (("src", src), ("dst", dst)):
            if robot not in self._robots:
                raise UsageError(f"{name}: unknown robot {robot!r}")
        if src == dst:
            raise UsageError(f"dst: a link needs two robots, got {src!r} -> {dst!r}")


_OVERRIDE_KEYS = LINK_KEYS | {"src", "dst", "bidirectional"}


def parse_overrides(
    entries: Sequence[Mapping[str, Any]],
    robots: Collection[str],
    base: LinkModel,
    where: str = "network.links",
) -> dict[tuple[str, str], LinkModel]:
    """``[[network.links]]`` entries -> per-directed-link models (``base`` plus the entry's keys).

    ``bidirectional = true`` (default false) configures both directions; a
    directed pair configured twice is an error.
    """
    models: dict[tuple[str, str], LinkModel] = {}
    origin: dict[tuple[str, str], str] = {}
    for index, entry in enumerate(entries):
        here = f"{where}[{index}]"
        for pair in _override_pairs(entry, robots, here):
            if pair in origin:
                raise UsageError(f"{here}: link {pair[0]}->{pair[1]} already set by {origin[pair]}")
            origin[pair] = here
            models[pair] = LinkModel.from_config(entry, here, base)
    return models


def _override_pairs(entry: Any, robots: Collection[str], here: str) -> list[tuple[str, str]]:
    if not isinstance(entry, Mapping):
        raise UsageError(f"{here}: expected a table with src, dst and link keys")
    for key in sorted(set(entry) - _OVERRIDE_KEYS):
        raise UsageError(f"{here}.{key}: unknown key (expected src, dst, bidirectional, link keys)")
    ends = []
    for name in ("src", "dst"):
        robot = entry.get(name)
        if type(robot) is not str or robot not in robots:
            raise UsageError(f"{here}.{name}: unknown robot {robot!r}")
        ends.append(robot)
    if ends[0] == ends[1]:
        raise UsageError(f"{here}.dst: a link needs two robots, got {ends[0]!r} twice")
    bidirectional = entry.get("bidirectional", False)
    if type(bidirectional) is not bool:
        raise UsageError(f"{here}.bidirectional: expected true or false, got {bidirectional!r}")
    pairs = [(ends[0], ends[1])]
    return pairs + [(ends[1], ends[0])] if bidirectional else pairs
