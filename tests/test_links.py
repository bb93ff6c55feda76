"""Link models: fidelity to the configured distributions, exact queueing, determinism, config.

Fidelity tests push thousands of frames through one link in virtual time and
compare what comes out with scipy's reference distributions (Kolmogorov-
Smirnov, exact binomial tests); every seed is fixed, so a failure reproduces.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from consensus.errors import UsageError
from netsim.links import (
    LINK_KEYS,
    Burst,
    Delay,
    Link,
    LinkModel,
    Network,
    parse_overrides,
)

ALPHA = 0.001
FRAME = b"\x00\x01swarm-frame\xfe\xff"


def make_link(seed: int = 7, **config: Any) -> Link:
    return Link(LinkModel.from_config(config), numpy.random.default_rng(seed))


def send_many(link: Link, count: int, frame: bytes = FRAME) -> list[Any]:
    """(now, deliveries, reason) for ``count`` frames sent 1 ms apart."""
    results = []
    for index in range(count):
        now = index * 0.001
        deliveries, reason = link.transmit(frame, now)
        results.append((now, deliveries, reason))
    return results


def delays_ms(link: Link, count: int = 5000) -> numpy.ndarray:
    return numpy.array([(d[0].at - now) * 1000.0 for now, d, _ in send_many(link, count)])


# --- delay distributions -------------------------------------------------------------


FIDELITY = [
    ({"dist": "uniform", "low": 5, "high": 30}, stats.uniform(loc=5, scale=25)),
    ({"dist": "normal", "mean": 5, "std": 5}, stats.truncnorm(a=-1.0, b=math.inf, loc=5, scale=5)),
    ({"dist": "lognormal", "mu": 3.0, "sigma": 0.5}, stats.lognorm(s=0.5, scale=math.exp(3.0))),
    ({"dist": "pareto", "scale": 10, "shape": 2.5}, stats.pareto(b=2.5, scale=10)),
]


@pytest.mark.parametrize(("latency", "reference"), FIDELITY, ids=lambda v: str(v)[:30])
def test_sampled_delays_match_the_configured_distribution(latency: Any, reference: Any) -> None:
    delays = delays_ms(make_link(latency_ms=latency))
    assert stats.kstest(delays, reference.cdf).pvalue > ALPHA


def test_normal_is_truncated_by_resampling_not_clipped() -> None:
    delays = delays_ms(make_link(latency_ms={"dist": "normal", "mean": 5, "std": 5}))
    assert delays.min() > 0.0  # clipping would pile ~16% of the mass on exactly 0
    assert stats.kstest(delays, stats.norm(loc=5, scale=5).cdf).pvalue < ALPHA


def test_lognormal_mu_and_sigma_are_of_the_log() -> None:
    delays = delays_ms(make_link(latency_ms={"dist": "lognormal", "mu": 3.0, "sigma": 0.5}))
    logs = numpy.log(delays)
    assert abs(logs.mean() - 3.0) < 0.05 and abs(logs.std() - 0.5) < 0.05


def test_constant_delay_is_exact() -> None:
    assert set(numpy.round(delays_ms(make_link(latency_ms=20), 200), 9)) == {20.0}


def test_jitter_is_uniform_around_the_delay() -> None:
    delays = delays_ms(make_link(latency_ms=20, jitter_ms=2))
    assert stats.kstest(delays, stats.uniform(loc=18, scale=4).cdf).pvalue > ALPHA


def test_jitter_never_makes_a_delay_negative() -> None:
    delays = delays_ms(make_link(latency_ms=1, jitter_ms=5), 2000)
    assert delays.min() >= 0.0 and (delays == 0.0).mean() > 0.3  # P(1 + U(-5,5) < 0) = 0.4


# --- loss ----------------------------------------------------------------------------


def test_bernoulli_loss_rate_is_within_a_binomial_interval() -> None:
    results = send_many(make_link(loss=0.05), 20_000)
    drops = [reason for _, _, reason in results if reason is not None]
    assert set(drops) == {"loss"}
    assert stats.binomtest(len(drops), len(results), 0.05).pvalue > ALPHA


def test_gilbert_elliott_stationary_loss_and_burst_length() -> None:
    p_good_bad, p_bad_good, count = 0.01, 0.3, 60_000
    burst = {"p_good_bad": p_good_bad, "p_bad_good": p_bad_good, "loss_bad": 1.0, "loss_good": 0.0}
    lost = numpy.array([r is not None for _, _, r in send_many(make_link(burst=burst), count)])
    bad = p_good_bad / (p_good_bad + p_bad_good)
    # Markov-chain CLT: variance of the bad-state fraction is inflated by (1+l)/(1-l),
    # l = 1 - p_good_bad - p_bad_good the chain's second eigenvalue.
    eigen = 1.0 - p_good_bad - p_bad_good
    standard_error = math.sqrt(bad * (1 - bad) * (1 + eigen) / (1 - eigen) / count)
    assert abs(lost.mean() - bad) < 4.5 * standard_error
    runs = _run_lengths(lost)
    run_error = math.sqrt((1 - p_bad_good) / p_bad_good**2 / len(runs))
    assert abs(runs.mean() - 1 / p_bad_good) < 4.5 * run_error
    assert runs.mean() > 2.5  # Bernoulli loss at the same rate would give ~1.03


def _run_lengths(flags: numpy.ndarray) -> numpy.ndarray:
    edges = numpy.diff(numpy.concatenate([[0], flags.astype(int), [0]]))
    return numpy.flatnonzero(edges == -1) - numpy.flatnonzero(edges == 1)


def test_burst_reasons_name_the_state() -> None:
    burst = {"p_good_bad": 0.05, "p_bad_good": 0.5, "loss_bad": 1.0}
    reasons = {r for _, _, r in send_many(make_link(loss=0.1, burst=burst), 5000)}
    assert reasons == {None, "loss", "burst"}


def test_with_burst_loss_is_the_good_state_loss_unless_loss_good_is_given() -> None:
    never_bad = {"p_good_bad": 0.0, "p_bad_good": 1.0}
    inherit = send_many(make_link(loss=0.2, burst=never_bad), 5000)
    explicit = send_many(make_link(loss=0.2, burst={**never_bad, "loss_good": 0.0}), 5000)
    assert stats.binomtest(sum(r == "loss" for *_, r in inherit), 5000, 0.2).pvalue > ALPHA
    assert all(r is None for *_, r in explicit)


def test_extra_loss_from_a_fault_is_applied_after_the_link_loss() -> None:
    link = make_link()
    reasons = [link.transmit(FRAME, i * 0.001, extra_loss=0.3)[1] for i in range(5000)]
    assert stats.binomtest(reasons.count("loss_burst"), 5000, 0.3).pvalue > ALPHA
    assert set(reasons) == {None, "loss_burst"}


# --- duplication, corruption, reordering ---------------------------------------------


def test_duplication_rate_and_independent_delays() -> None:
    uniform = {"dist": "uniform", "low": 0, "high": 50}
    results = send_many(make_link(duplicate=0.1, latency_ms=uniform), 10_000)
    doubled = [(now, d) for now, d, _ in results if len(d) == 2]
    assert stats.binomtest(len(doubled), 10_000, 0.1).pvalue > ALPHA
    assert all(not first.duplicate and second.duplicate for _, (first, second) in doubled)
    delays = numpy.array([[(c.at - now) * 1000 for c in copies] for now, copies in doubled])
    reference = stats.uniform(loc=0, scale=50).cdf
    assert stats.kstest(delays[:, 1], reference).pvalue > ALPHA  # the copy's own delay
    assert abs(stats.pearsonr(delays[:, 0], delays[:, 1]).statistic) < 0.1


def test_corruption_rate_and_flipped_bits() -> None:
    results = send_many(make_link(corrupt=0.05), 10_000)
    copies = [d[0] for _, d, _ in results]
    corrupted = [c for c in copies if c.corrupted]
    assert stats.binomtest(len(corrupted), 10_000, 0.05).pvalue > ALPHA
    flipped = [_hamming(c.frame, FRAME) for c in corrupted]
    assert set(flipped) == {1, 2, 3}
    assert all(len(c.frame) == len(FRAME) for c in corrupted)
    assert all(c.frame == FRAME for c in copies if not c.corrupted)


def _hamming(first: bytes, second: bytes) -> int:
    return sum(bin(a ^ b).count("1") for a, b in zip(first, second, strict=True))


def test_an_empty_frame_cannot_be_corrupted() -> None:
    deliveries, _ = make_link(corrupt=1.0).transmit(b"", 0.0)
    assert deliveries[0].frame == b"" and not deliveries[0].corrupted


def test_reordered_frames_are_held_back_and_overtaken() -> None:
    results = send_many(make_link(latency_ms=10, reorder=0.1), 5000)
    delays = numpy.array([(d[0].at - now) * 1000 for now, d, _ in results])
    late = numpy.isclose(delays, 40.0)  # default hold-back: 3 x mean latency = 30 ms
    assert numpy.isclose(delays[~late], 10.0).all()
    assert stats.binomtest(int(late.sum()), 5000, 0.1).pvalue > ALPHA
    arrivals = [d[0].at for _, d, _ in results]
    assert any(later < earlier for earlier, later in zip(arrivals, arrivals[1:]))


def test_reorder_delay_can_be_configured() -> None:
    model = LinkModel.from_config({"latency_ms": 10, "reorder": 1.0, "reorder_delay_ms": 5})
    assert model.reorder_extra_ms == 5.0
    deliveries, _ = Link(model, numpy.random.default_rng(0)).transmit(FRAME, 1.0)
    assert deliveries[0].at == pytest.approx(1.015)


HEAVY_TAILS = [
    {"dist": "lognormal", "mu": 1000.0, "sigma": 0.5},  # exp(mu) overflows a float
    {"dist": "pareto", "scale": 10, "shape": 0.0005},  # its median 10 * 2**2000 too
]


@pytest.mark.parametrize("latency", HEAVY_TAILS, ids=lambda v: v["dist"])
def test_a_mean_beyond_any_float_is_inf_and_a_reordered_copy_arrives_never(
    latency: dict[str, Any],
) -> None:
    """A heavy tail is a legitimate model: its mean (and the default reorder hold-back,
    3 x the mean) is inf, not an OverflowError, and a held-back copy's arrival is inf."""
    model = LinkModel.from_config({"latency_ms": latency, "reorder": 1.0})
    assert model.latency.mean_ms == math.inf and model.reorder_extra_ms == math.inf
    deliveries, reason = Link(model, numpy.random.default_rng(0)).transmit(FRAME, 1.0)
    assert reason is None and deliveries[0].at == math.inf


# --- bandwidth -----------------------------------------------------------------------


def test_serialisation_and_fifo_queueing_are_exact() -> None:
    link = make_link(latency_ms=10, bandwidth_kbps=8)  # 8 kbit/s = 1000 bytes/s
    arrivals = [
        link.transmit(bytes(size), now)[0][0].at
        for now, size in [(0.0, 100), (0.05, 50), (1.0, 100), (1.0, 0)]
    ]
    # 0.1 s on the wire; queued behind it until 0.1 then 0.05 s; idle link; empty frame queues.
    assert arrivals == pytest.approx([0.11, 0.16, 1.11, 1.11])
    assert link.busy_until == pytest.approx(1.1)


def test_a_lost_frame_still_occupies_the_link() -> None:
    link = make_link(bandwidth_kbps=8, loss=1.0)
    assert link.transmit(bytes(100), 0.0) == ((), "loss")
    assert link.busy_until == pytest.approx(0.1)


# --- determinism and independence ----------------------------------------------------


def trace(network: Network, pairs: list[tuple[str, str]], count: int = 300) -> list[Any]:
    return [network.link(*pairs[i % len(pairs)]).transmit(FRAME, i * 0.01) for i in range(count)]


NOISY = LinkModel.from_config(
    {
        "latency_ms": {"dist": "lognormal", "mu": 2, "sigma": 1},
        "jitter_ms": 1,
        "loss": 0.1,
        "duplicate": 0.1,
        "reorder": 0.1,
        "corrupt": 0.1,
    }
)
ROBOTS = ["r0", "r1", "r2"]
PAIRS = [("r0", "r1"), ("r1", "r0"), ("r2", "r0")]


def test_same_seed_same_outputs_different_seed_different() -> None:
    def run(seed: int) -> list[Any]:
        return trace(Network(ROBOTS, NOISY, {}, numpy.random.default_rng(seed)), PAIRS)

    assert run(11) == run(11)
    assert run(11) != run(12)


def test_links_streams_do_not_depend_on_other_links_or_creation_order() -> None:
    small = Network(["r0", "r1"], NOISY, {}, numpy.random.default_rng(5))
    large = Network(
        ["r0", "r1", "r2", "r3"], NOISY, {("r2", "r3"): LinkModel()}, numpy.random.default_rng(5)
    )
    for pair in [("r3", "r2"), ("r1", "r0"), ("r2", "r1")]:
        trace(large, [pair], 50)  # touch other links first
    assert trace(small, [("r0", "r1")]) == trace(large, [("r0", "r1")])
    assert trace(small, [("r1", "r0")], 50) != trace(small, [("r0", "r1")], 50)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    loss=st.floats(0, 1),
    duplicate=st.floats(0, 1),
    reorder=st.floats(0, 1),
    corrupt=st.floats(0, 1),
    bandwidth=st.one_of(st.none(), st.floats(1, 10_000)),
    frames=st.lists(st.binary(max_size=64), min_size=1, max_size=20),
)
def test_every_delivery_arrives_after_departure_and_keeps_its_length(
    seed: int,
    loss: float,
    duplicate: float,
    reorder: float,
    corrupt: float,
    bandwidth: float | None,
    frames: list[bytes],
) -> None:
    config: dict[str, Any] = {
        "latency_ms": {"dist": "pareto", "scale": 1, "shape": 1.5},
        "loss": loss,
        "duplicate": duplicate,
        "reorder": reorder,
        "corrupt": corrupt,
        "jitter_ms": 3,
    }
    if bandwidth is not None:
        config["bandwidth_kbps"] = bandwidth
    link = make_link(seed, **config)
    for index, frame in enumerate(frames):
        now = index * 0.002
        deliveries, reason = link.transmit(frame, now)
        assert (reason is None) == (len(deliveries) in (1, 2))
        assert reason in (None, "loss")
        assert all(d.at >= now and len(d.frame) == len(frame) for d in deliveries)
        assert [d.duplicate for d in deliveries] == [False, True][: len(deliveries)]


# --- live changes --------------------------------------------------------------------


def test_set_loss_reaches_existing_links_and_overrides() -> None:
    network = Network(
        ROBOTS, LinkModel(), {("r0", "r1"): LinkModel(duplicate=1.0)}, numpy.random.default_rng(1)
    )
    link = network.link("r0", "r1")
    network.set_loss(1.0)
    assert link.transmit(FRAME, 0.0) == ((), "loss")
    assert network.link("r2", "r1").transmit(FRAME, 0.0) == ((), "loss")
    assert network.model("r0", "r1").duplicate == 1.0


def test_set_default_leaves_overrides_alone() -> None:
    override = LinkModel(latency=Delay("constant", (50.0,)))
    network = Network(ROBOTS, LinkModel(), {("r0", "r1"): override}, numpy.random.default_rng(1))
    network.set_default(LinkModel(loss=1.0))
    assert network.link("r1", "r0").transmit(FRAME, 0.0) == ((), "loss")
    assert network.link("r0", "r1").transmit(FRAME, 0.0)[0][0].at == pytest.approx(0.05)


def test_network_rejects_unknown_robots_and_self_links() -> None:
    network = Network(ROBOTS, LinkModel(), {}, numpy.random.default_rng(1))
    with pytest.raises(UsageError, match="dst: unknown robot 'r9'"):
        network.link("r0", "r9")
    with pytest.raises(UsageError, match="a link needs two robots"):
        network.link("r0", "r0")
    with pytest.raises(UsageError, match="src: unknown robot 'x'"):
        Network(ROBOTS, LinkModel(), {("x", "r0"): LinkModel()}, numpy.random.default_rng(1))
    with pytest.raises(UsageError, match="robots: ids must be unique"):
        Network(["r0", "r0"], LinkModel(), {}, numpy.random.default_rng(1))


# --- configuration -------------------------------------------------------------------


CONFIG_ERRORS = [
    (
        {"latency_ms": {"dist": "gauss"}},
        "network.latency_ms.dist: expected one of constant|uniform|normal|lognormal|pareto, "
        "got 'gauss'",
    ),
    ({"latency_ms": -1}, "network.latency_ms: expected a finite number >= 0, got -1"),
    ({"latency_ms": "20"}, "network.latency_ms: expected a finite number >= 0, got '20'"),
    (
        {"latency_ms": {"dist": "normal", "mean": 20}},
        "network.latency_ms.std: missing (required for dist 'normal')",
    ),
    (
        {"latency_ms": {"dist": "lognormal", "mean": 20, "sigma": 1}},
        "network.latency_ms.mean: unknown key for dist 'lognormal' (expected mu, sigma)",
    ),
    (
        {"latency_ms": {"dist": "uniform", "low": 30, "high": 5}},
        "network.latency_ms.high: expected a number >= low (30), got 5.0",
    ),
    (
        {"latency_ms": {"dist": "pareto", "scale": 10, "shape": 0}},
        "network.latency_ms.shape: expected a finite number > 0, got 0.0",
    ),
    (
        {"latency_ms": {"dist": "normal", "mean": 20, "std": math.nan}},
        "network.latency_ms.std: expected a finite number >= 0, got nan",
    ),
    ({"loss": 1.5}, "network.loss: expected a probability in [0, 1], got 1.5"),
    ({"duplicate": True}, "network.duplicate: expected a probability in [0, 1], got True"),
    ({"burst": {"p_good_bad": 0.1}}, "network.burst.p_bad_good: missing"),
    (
        {"burst": {"p_good_bad": 0.1, "p_bad_good": 0.5, "loss": 1}},
        "network.burst.loss: unknown key (expected p_good_bad, p_bad_good, loss_bad, loss_good)",
    ),
    (
        {"burst": {"p_good_bad": 0.1, "p_bad_good": 0}},
        "network.burst.p_bad_good: expected > 0, or the bad state never ends",
    ),
    (
        {"burst": 0.3},
        "network.burst: expected a table with p_good_bad, p_bad_good, loss_bad, loss_good",
    ),
    ({"bandwidth_kbps": 0}, "network.bandwidth_kbps: expected a finite number > 0, got 0"),
    ({"jitter_ms": "2"}, "network.jitter_ms: expected a finite number >= 0, got '2'"),
]


@pytest.mark.parametrize(("table", "message"), CONFIG_ERRORS, ids=lambda v: str(v)[:40])
def test_config_errors_name_the_field(table: dict[str, Any], message: str) -> None:
    with pytest.raises(UsageError, match=f"^{re.escape(message)}$"):
        LinkModel.from_config(table)


FULL = {
    "latency_ms": {"dist": "normal", "mean": 20.0, "std": 5.0},
    "jitter_ms": 2.0,
    "loss": 0.05,
    "burst": {"p_good_bad": 0.01, "p_bad_good": 0.3, "loss_bad": 1.0, "loss_good": 0.0},
    "duplicate": 0.01,
    "reorder": 0.02,
    "reorder_delay_ms": 60.0,
    "corrupt": 0.001,
    "bandwidth_kbps": 1000.0,
}


def test_every_link_key_is_consumed_and_round_trips() -> None:
    assert set(FULL) == LINK_KEYS
    model = LinkModel.from_config({**FULL, "topology": "ring"})  # foreign keys are the caller's
    assert model.to_config() == FULL
    assert LinkModel.from_config(model.to_config()) == model
    assert model.burst == Burst(0.01, 0.3, 1.0, 0.0)
    assert Delay.from_config(25, "x").to_config() == 25.0


def test_from_config_overrides_only_the_given_keys_of_the_base() -> None:
    base = LinkModel.from_config(FULL)
    changed = LinkModel.from_config({"loss": 0.5}, base=base)
    assert changed.loss == 0.5 and changed.to_config() == {**FULL, "loss": 0.5}


def test_parse_overrides_directed_and_bidirectional() -> None:
    base = LinkModel.from_config({"latency_ms": 20})
    entries = [
        {"src": "r0", "dst": "r1", "bidirectional": True, "loss": 0.3},
        {"src": "r2", "dst": "r0", "latency_ms": 100},
    ]
    models = parse_overrides(entries, ROBOTS, base)
    assert sorted(models) == [("r0", "r1"), ("r1", "r0"), ("r2", "r0")]
    assert models[("r1", "r0")] == LinkModel(latency=Delay("constant", (20.0,)), loss=0.3)
    assert models[("r2", "r0")].latency.mean_ms == 100.0 and models[("r2", "r0")].loss == 0.0


OVERRIDE_ERRORS = [
    (
        [{"src": "r0", "dst": "r1", "lossy": 1}],
        "network.links[0].lossy: unknown key (expected src, dst, bidirectional, link keys)",
    ),
    ([{"src": "r0", "dst": "r9"}], "network.links[0].dst: unknown robot 'r9'"),
    ([{"dst": "r1"}], "network.links[0].src: unknown robot None"),
    ([{"src": "r0", "dst": "r0"}], "network.links[0].dst: a link needs two robots, got 'r0' twice"),
    (
        [{"src": "r0", "dst": "r1", "bidirectional": "yes"}],
        "network.links[0].bidirectional: expected true or false, got 'yes'",
    ),
    (
        [{"src": "r0", "dst": "r1", "bidirectional": True}, {"src": "r1", "dst": "r0"}],
        "network.links[1]: link r1->r0 already set by network.links[0]",
    ),
    (
        [{"src": "r0", "dst": "r1", "loss": 2}],
        "network.links[0].loss: expected a probability in [0, 1], got 2",
    ),
    (["r0"], "network.links[0]: expected a table with src, dst and link keys"),
]


@pytest.mark.parametrize(("entries", "message"), OVERRIDE_ERRORS, ids=lambda v: str(v)[:40])
def test_override_errors_name_the_entry_and_field(entries: list[Any], message: str) -> None:
    with pytest.raises(UsageError, match=f"^{re.escape(message)}$"):
        parse_overrides(entries, ROBOTS, LinkModel())
