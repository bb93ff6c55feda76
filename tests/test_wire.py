"""The wire codec contract (``swarm.wire``), in the h11 style: garbage in, one error out.

* Every registered message round-trips: ``decode(encode(m)) == m`` with the
  same types, and re-encoding is byte-identical.
* ``decode`` of anything -- random bytes, random msgpack documents, frames of
  the right version and kind with wrong fields, wrong versions, unknown kinds,
  oversized frames, extension-type garbage, bit flips and truncations of valid
  frames -- returns a valid registered message or raises ``MalformedMessage``,
  and never anything else (``assert_decodes_or_malformed``).  Frames end in a
  CRC-32 of the body; forged documents are sealed with ``wire.seal`` so that
  the fuzzing reaches the parser, and flips of sealed frames must fail the
  checksum.
* ``encode`` refuses unregistered objects and frames over ``MAX_FRAME`` with
  ``UsageError``; validation refuses NaN and infinities.

Message values are drawn from the field annotations (``messages_of``), so a
kind registered later is covered without a new strategy; kinds whose own rules
make random fields hopeless (BidTable, AppendEntries) get a dedicated one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import math
import subprocess
import sys
import textwrap
import types
import typing
import zlib
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from consensus.errors import MalformedMessage, PeerError, UsageError
from consensus.messages import KIND_OF, REGISTRY, BidTable
from swarm import wire

with contextlib.suppress(ImportError):  # registers the raft kinds, when that module exists
    importlib.import_module("consensus.raft_messages")

for _registers in ("consensus.ledger_commands", "consensus.robot", "swarm.drive"):
    importlib.import_module(_registers)  # the modules that register messages of their own
KINDS = sorted(REGISTRY)
FUZZ = settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
ROUND_TRIP = settings(FUZZ, max_examples=60)

# -- strategies ---------------------------------------------------------------

WIRE_INTS = st.integers(0, 1000) | st.integers(-(2**63), 2**64 - 1)
"""Integers msgpack can carry; mostly small and non-negative, as counters are."""

FINITE = st.floats(allow_nan=False, allow_infinity=False) | st.integers(-(2**63), 2**64 - 1)


def values_of(hint: Any) -> st.SearchStrategy[Any]:
    """Values of one annotated field type (the annotations ``consensus.messages`` supports)."""
    origin = typing.get_origin(hint)
    if hint is float:
        return FINITE
    simple = {
        int: WIRE_INTS,
        str: st.text(max_size=8),
        bool: st.booleans(),
        bytes: st.binary(max_size=24),
        type(None): st.none(),
    }
    if hint in simple:
        return simple[hint]
    if origin in (typing.Union, types.UnionType):
        return st.one_of([values_of(a) for a in typing.get_args(hint)])
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            items = st.lists(values_of(args[0]), max_size=4)
            if args[0] is str:  # sorted, distinct, non-empty names are valid tuples too
                names = st.lists(st.text(min_size=1, max_size=4), unique=True, max_size=3)
                items = items | names.map(sorted)
            return items.map(tuple)
        return st.tuples(*(values_of(a) for a in args))
    if hint in KIND_OF:
        return messages_of(hint)
    raise AssertionError(f"no strategy for field type {hint!r}")


def _construct(cls: type, fields: dict[str, Any]) -> Any:
    try:
        return cls(**fields)
    except UsageError:
        return None


def messages_of(cls: type) -> st.SearchStrategy[Any]:
    """Valid instances of a message class, drawn from its annotations (defaults included)."""
    if cls in DEDICATED:
        return DEDICATED[cls]()
    hints = typing.get_type_hints(cls)
    fields = {}
    for f in dataclasses.fields(cls):
        values = values_of(hints[f.name])
        if f.default is not dataclasses.MISSING:
            values = st.just(f.default) | values
        fields[f.name] = values
    return (
        st.fixed_dictionaries(fields)
        .map(lambda kw: _construct(cls, kw))
        .filter(lambda m: m is not None)
    )


@st.composite
def bid_tables(draw: st.DrawFn, max_robots: int = 6, max_tasks: int = 8) -> BidTable:
    robots = draw(st.integers(1, max_robots))
    tasks = draw(st.integers(0, max_tasks))
    return BidTable(
        sender=draw(st.integers(0, robots - 1)),
        winning_bids=tuple(draw(st.lists(FINITE, min_size=tasks, max_size=tasks))),
        winners=tuple(draw(st.lists(st.integers(-1, robots - 1), min_size=tasks, max_size=tasks))),
        timestamps=tuple(draw(st.lists(FINITE, min_size=robots, max_size=robots))),
    )


@st.composite
def append_entries(draw: st.DrawFn) -> Any:
    """Raft AppendEntries with a consecutive run of entries after prev (its own rule)."""
    entry_cls, rpc_cls = REGISTRY["raft.entry"], REGISTRY["raft.append_entries"]
    prev_index, prev_term = draw(st.integers(0, 2**40)), draw(st.integers(0, 50))
    terms = sorted(draw(st.lists(st.integers(max(prev_term, 1), 60), max_size=4)))
    term = draw(st.integers(max([prev_term, *terms]), 2**40))
    entries = tuple(
        entry_cls(term=t, index=prev_index + 1 + n, command=draw(st.binary(max_size=16)))
        for n, t in enumerate(terms)
    )
    return rpc_cls(
        term=term,
        prev_log_index=prev_index,
        prev_log_term=prev_term,
        entries=entries,
        leader_commit=draw(st.integers(0, 2**40)),
    )


DEDICATED: dict[type, Any] = {BidTable: bid_tables}
if "raft.append_entries" in REGISTRY:
    DEDICATED[REGISTRY["raft.append_entries"]] = append_entries

any_message = st.sampled_from(KINDS).flatmap(lambda kind: messages_of(REGISTRY[kind]))

SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=10)
    | st.binary(max_size=10)
)
EXT = st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=12))


def _nest(document: Any) -> msgpack.ExtType:
    return msgpack.ExtType(wire.NESTED, msgpack.packb(document, use_bin_type=True))


documents = st.recursive(
    SCALARS | EXT,
    lambda inner: (
        st.lists(inner, max_size=5)
        | st.dictionaries(st.text(max_size=4) | st.integers(-5, 5), inner, max_size=4)
        | inner.map(_nest)
    ),
    max_leaves=20,  # also bounds ext nesting depth; deep nesting is a separate (xfail) test
)
"""Random msgpack documents: scalars, arrays, maps, foreign and nested extension types."""


def pack(document: Any) -> bytes:
    return msgpack.packb(document, use_bin_type=True)


def sealed(document: Any) -> bytes:
    """A frame of any msgpack document, with a correct CRC-32 trailer: past the checksum."""
    return wire.seal(pack(document))


def fields_of(msg: Any) -> list[Any]:
    return [getattr(msg, f.name) for f in dataclasses.fields(msg)]


def msgpack_nested(obj: Any) -> msgpack.ExtType:
    """A nested message as msgpack itself packs it (``wire`` packs with ormsgpack)."""
    return msgpack.ExtType(
        wire.NESTED, msgpack.packb(wire._body(obj), default=msgpack_nested, use_bin_type=True)
    )


def frame_of(kind: Any, fields: Any, version: Any = wire.VERSION) -> bytes:
    """A frame built by hand, nested messages packed as the codec packs them."""
    return wire.seal(
        msgpack.packb([version, kind, fields], default=msgpack_nested, use_bin_type=True)
    )


def assert_decodes_or_malformed(frame: Any) -> Any:
    """The codec's one promise. Returns the message, or None for MalformedMessage."""
    try:
        msg = wire.decode(frame)
    except MalformedMessage as exc:
        assert not isinstance(exc, UsageError)  # whose fault: the peer's
        return None
    assert type(msg) in KIND_OF, f"decode returned a non-message {msg!r}"
    assert wire.decode(wire.encode(msg)) == msg  # and it is well formed
    return msg


# -- round trip ---------------------------------------------------------------


def test_bid_table_and_whatever_else_is_registered_is_covered() -> None:
    assert "cbba.bids" in REGISTRY and REGISTRY["cbba.bids"] is BidTable
    assert all(KIND_OF[REGISTRY[kind]] == kind for kind in KINDS)


@pytest.mark.parametrize("kind", KINDS)
@ROUND_TRIP
@given(data=st.data())
def test_every_registered_message_round_trips(kind: str, data: st.DataObject) -> None:
    msg = data.draw(messages_of(REGISTRY[kind]))
    frame = wire.encode(msg)
    back = wire.decode(frame)
    assert type(back) is type(msg) and back == msg
    for name, sent, got in zip(
        [f.name for f in dataclasses.fields(msg)], fields_of(msg), fields_of(back)
    ):
        assert type(got) is type(sent), name  # tuples stay tuples, ints stay ints
    assert wire.encode(back) == frame
    assert frame == frame_of(kind, fields_of(msg)), "ormsgpack packs what msgpack would"
    version, sent_kind, _ = msgpack.unpackb(frame[:-4], ext_hook=lambda c, d: (c, d))
    assert (version, sent_kind) == (wire.VERSION, kind)
    assert wire.kind_of(frame) == kind


@FUZZ
@given(st.binary(max_size=512) | documents.map(sealed))
def test_kind_of_any_bytes_is_the_decoded_kind_or_a_guess_never_an_error(frame: bytes) -> None:
    """``kind_of`` reads only the header: it may name a kind for a frame that ``decode``
    refuses (the agent then decodes it and counts it), never raises, and names the
    right kind for every frame that decodes."""
    kind = wire.kind_of(frame)
    assert kind is None or type(kind) is str
    try:
        msg = wire.decode(frame)
    except MalformedMessage:
        return
    assert kind == KIND_OF[type(msg)]


def test_kind_of_a_wrong_version_or_shape_is_none() -> None:
    assert wire.kind_of(sealed([2, "cbba.bids", []])) is None
    assert wire.kind_of(sealed([1, "cbba.bids"])) is None
    assert wire.kind_of(sealed([1, 7, []])) is None
    assert wire.kind_of(b"") is None


@FUZZ
@given(bid_tables(max_robots=40, max_tasks=60))
def test_bid_table_round_trips_and_decodes_from_any_buffer_type(msg: BidTable) -> None:
    frame = wire.encode(msg)
    assert wire.decode(frame) == msg
    assert wire.decode(bytearray(frame)) == msg
    assert wire.decode(memoryview(frame)) == msg


def test_known_frame_of_a_bid_table() -> None:
    msg = BidTable(sender=0, winning_bids=(1.0,), winners=(0,), timestamps=(0.0,))
    body = pack([1, "cbba.bids", [0, [1.0], [0], [0.0]]])
    assert wire.encode(msg) == body + zlib.crc32(body).to_bytes(4, "big")
    assert wire.decode(sealed([1, "cbba.bids", [0, [1.0], [0], [0.0]]])) == msg


# -- decode(garbage) ----------------------------------------------------------


@FUZZ
@given(st.binary(max_size=512))
def test_arbitrary_bytes_decode_or_are_malformed(frame: bytes) -> None:
    assert_decodes_or_malformed(frame)


@FUZZ
@given(st.binary(max_size=512))
def test_arbitrary_sealed_bytes_decode_or_are_malformed(body: bytes) -> None:
    assert_decodes_or_malformed(wire.seal(body))  # a correct checksum over garbage


@FUZZ
@given(documents)
def test_random_msgpack_documents_decode_or_are_malformed(document: Any) -> None:
    assert_decodes_or_malformed(sealed(document))


@FUZZ
@given(st.sampled_from(KINDS), st.lists(documents, max_size=6))
def test_right_version_and_kind_with_random_fields(kind: str, fields: list[Any]) -> None:
    assert_decodes_or_malformed(sealed([wire.VERSION, kind, fields]))


@FUZZ
@given(any_message, st.data())
def test_one_field_replaced_by_junk(msg: Any, data: st.DataObject) -> None:
    fields = fields_of(msg)
    fields[data.draw(st.integers(0, len(fields) - 1))] = data.draw(documents)
    assert_decodes_or_malformed(frame_of(KIND_OF[type(msg)], fields))


@FUZZ
@given(any_message, st.data())
def test_wrong_field_count_is_malformed(msg: Any, data: st.DataObject) -> None:
    fields = fields_of(msg)
    if data.draw(st.booleans()) or not fields:
        fields.append(data.draw(SCALARS))
    else:
        fields.pop(data.draw(st.integers(0, len(fields) - 1)))
    kind = KIND_OF[type(msg)]
    with pytest.raises(MalformedMessage, match=f"{kind}: expected {len(fields_of(msg))} fields"):
        wire.decode(frame_of(kind, fields))


@pytest.mark.parametrize(
    "fields",
    [
        pytest.param(None, id="none"),
        pytest.param({"sender": 0}, id="map"),
        pytest.param("0,1,2,3", id="str"),
        pytest.param(4, id="int"),
        pytest.param([], id="empty"),
    ],
)
def test_fields_that_are_not_an_array_are_malformed(fields: Any) -> None:
    with pytest.raises(MalformedMessage):
        wire.decode(sealed([1, "cbba.bids", fields]))


@pytest.mark.parametrize(
    "fields",
    [
        pytest.param([0, [1.0], [0, 0], [0.0]], id="bids-winners-length-differ"),
        pytest.param([1, [], [], [0.0]], id="sender-outside-roster"),
        pytest.param([-1, [], [], [0.0]], id="sender-negative"),
        pytest.param([0, [1.0], [-2], [0.0]], id="winner-below-none"),
        pytest.param([0, [1.0], [1], [0.0]], id="winner-outside-roster"),
        pytest.param([True, [], [], [0.0]], id="sender-bool"),
        pytest.param([0.0, [], [], [0.0]], id="sender-float"),
        pytest.param([0, [True], [0], [0.0]], id="bid-bool"),
        pytest.param([0, ["1.0"], [0], [0.0]], id="bid-str"),
        pytest.param([0, [1.0], [0.0], [0.0]], id="winner-float"),
        pytest.param([0, [float("nan")], [0], [0.0]], id="bid-nan"),
        pytest.param([0, [float("inf")], [0], [0.0]], id="bid-inf"),
        pytest.param([0, [], [], [float("-inf")]], id="timestamp-minus-inf"),
        pytest.param([0, [], [], [None]], id="timestamp-none"),
        pytest.param([0, {}, [], [0.0]], id="bids-map"),
        pytest.param([0, [], [], [[0.0]]], id="timestamp-array"),
    ],
)
def test_invalid_bid_table_fields_are_malformed(fields: list[Any]) -> None:
    with pytest.raises(MalformedMessage):
        wire.decode(sealed([1, "cbba.bids", fields]))


VALID_FIELDS = [0, [1.0], [0], [0.0]]


@FUZZ
@given(st.one_of(SCALARS, st.lists(SCALARS, max_size=2)))
def test_wrong_version_is_malformed(version: Any) -> None:
    assume(not (version == wire.VERSION))  # True and 1.0 compare equal to 1 (see report)
    with pytest.raises(MalformedMessage, match="version"):
        wire.decode(sealed([version, "cbba.bids", VALID_FIELDS]))


@FUZZ
@given(st.text(max_size=20) | st.integers(-(2**63), 2**64 - 1) | st.none() | st.binary(max_size=8))
def test_unknown_kind_is_malformed(kind: Any) -> None:
    assume(kind not in REGISTRY)
    with pytest.raises(MalformedMessage, match="unknown message kind"):
        wire.decode(sealed([1, kind, VALID_FIELDS]))


@pytest.mark.parametrize(
    "top",
    [
        pytest.param([1, "cbba.bids"], id="two-items"),
        pytest.param([1, "cbba.bids", VALID_FIELDS, None], id="four-items"),
        pytest.param({"v": 1}, id="map"),
        pytest.param(1, id="int"),
        pytest.param(None, id="nil"),
        pytest.param(_nest(["cbba.bids", VALID_FIELDS]), id="bare-nested-message"),
    ],
)
def test_a_frame_is_a_three_item_array(top: Any) -> None:
    with pytest.raises(MalformedMessage):
        wire.decode(sealed(top))


@pytest.mark.parametrize("frame", ["text", None, 5, [1, "cbba.bids"], 1.5])
def test_non_bytes_input_is_malformed(frame: Any) -> None:
    with pytest.raises(MalformedMessage, match="bytes"):
        wire.decode(frame)


def test_empty_frame_is_malformed() -> None:
    with pytest.raises(MalformedMessage):
        wire.decode(b"")


# -- extension types ----------------------------------------------------------


@pytest.mark.parametrize(
    "junk",
    [
        pytest.param(msgpack.ExtType(2, b""), id="foreign-code"),
        pytest.param(msgpack.ExtType(wire.NESTED, b""), id="nested-empty"),
        pytest.param(msgpack.ExtType(wire.NESTED, b"\xc1"), id="nested-reserved-byte"),
        pytest.param(msgpack.ExtType(wire.NESTED, b"\x92\xa9cbba"), id="nested-truncated"),
        pytest.param(_nest([1, 2, 3]), id="nested-three-items"),
        pytest.param(_nest(["cbba.bids"]), id="nested-one-item"),
        pytest.param(_nest(["nope", []]), id="nested-unknown-kind"),
        pytest.param(_nest([7, []]), id="nested-int-kind"),
        pytest.param(_nest(["cbba.bids", [0, [], [], []]]), id="nested-invalid-message"),
        pytest.param(_nest(["cbba.bids", VALID_FIELDS]), id="nested-valid-but-unexpected"),
        pytest.param(_nest(["cbba.bids", [0, [], [], [_nest([1])]]]), id="nested-in-nested"),
        pytest.param(_nest({"kind": "cbba.bids"}), id="nested-map"),
    ],
)
@pytest.mark.parametrize("where", ["sender", "bid", "fields", "kind", "version"])
def test_extension_type_garbage_is_malformed(junk: msgpack.ExtType, where: str) -> None:
    fields: Any = [0, [1.0], [0], [0.0]]
    kind: Any = "cbba.bids"
    version: Any = 1
    if where == "sender":
        fields[0] = junk
    elif where == "bid":
        fields[1] = [junk]
    elif where == "fields":
        fields = junk
    elif where == "kind":
        kind = junk
    else:
        version = junk
    with pytest.raises(MalformedMessage):
        wire.decode(sealed([version, kind, fields]))


FIXEXT = {1: b"\xd4", 2: b"\xd5", 4: b"\xd6", 8: b"\xd7", 16: b"\xd8"}
"""msgpack fixext headers by data length; negative (reserved) codes cannot be built by ExtType."""


def bid_frame_with_sender(sender: bytes) -> bytes:
    """The frame of [1, "cbba.bids", [SENDER, [1.0], [0], [0.0]]], SENDER as raw msgpack."""
    return wire.seal(b"\x93\x01\xa9cbba.bids\x94" + sender + pack([1.0]) + pack([0]) + pack([0.0]))


def test_raw_frame_builder_is_sound() -> None:
    expected = BidTable(sender=0, winning_bids=(1.0,), winners=(0,), timestamps=(0.0,))
    assert wire.decode(bid_frame_with_sender(pack(0))) == expected


@FUZZ
@given(st.integers(-128, -1), st.sampled_from(sorted(FIXEXT)), st.data())
def test_reserved_negative_extension_codes_are_malformed(
    code: int, length: int, data: st.DataObject
) -> None:
    body = data.draw(st.binary(min_size=length, max_size=length))
    ext = FIXEXT[length] + code.to_bytes(1, "big", signed=True) + body
    with pytest.raises(MalformedMessage):  # -1 is msgpack's timestamp: valid or not, no field
        wire.decode(bid_frame_with_sender(ext))


@pytest.mark.parametrize("depth", [1, 5, 30])
def test_moderately_nested_extensions_are_malformed(depth: int) -> None:
    inner: Any = ["cbba.bids", VALID_FIELDS]
    for _ in range(depth):
        inner = [_nest(inner)]
    with pytest.raises(MalformedMessage):
        wire.decode(sealed([1, "cbba.bids", [0, inner, [0], [0.0]]]))


def test_deeply_nested_arrays_are_malformed() -> None:
    with pytest.raises(MalformedMessage):
        wire.decode(wire.seal(b"\x93\x01\xa9cbba.bids" + b"\x91" * 100_000 + b"\xc0"))


DEEP_EXT = textwrap.dedent(
    """
    import msgpack
    from consensus.errors import MalformedMessage
    from swarm import wire
    frame = msgpack.packb(["cbba.bids", [0, [], [], [0.0]]])
    for _ in range(1000):
        frame = msgpack.packb(msgpack.ExtType(wire.NESTED, frame))
    assert len(frame) < 5000
    try:
        wire.decode(wire.seal(frame))
    except MalformedMessage:
        print("MalformedMessage")
    """
)


def test_deeply_nested_extensions_are_malformed_not_a_crash() -> None:
    done = subprocess.run(
        [sys.executable, "-c", DEEP_EXT], capture_output=True, text=True, timeout=60, check=False
    )
    assert (done.returncode, done.stdout.strip()) == (0, "MalformedMessage"), done.stderr[-500:]


@pytest.mark.skipif("raft.entry" not in REGISTRY, reason="raft messages not registered")
def test_config_entry_with_deeply_nested_json_is_malformed() -> None:
    frame = sealed([1, "raft.entry", [1, 1, b"[" * 100_000, "config"]])
    assert len(frame) < wire.MAX_FRAME
    with pytest.raises(MalformedMessage):
        wire.decode(frame)


# -- checksum and corruption of valid frames ----------------------------------


def test_a_wrong_checksum_is_malformed() -> None:
    body = pack([1, "cbba.bids", VALID_FIELDS])
    crc = zlib.crc32(body)
    assert wire.decode(body + crc.to_bytes(4, "big")).sender == 0
    for trailer in (crc.to_bytes(4, "little"), (crc ^ 1).to_bytes(4, "big"), b"", bytes(4)):
        with pytest.raises(MalformedMessage, match="checksum"):
            wire.decode(body + trailer)


@pytest.mark.parametrize(
    "frame", [b"\x00", b"\x00" * 4, wire.seal(b"")], ids=["1", "4", "sealed-empty"]
)
def test_frames_too_short_to_hold_a_body_are_malformed(frame: bytes) -> None:
    with pytest.raises(MalformedMessage):
        wire.decode(frame)


@FUZZ
@given(any_message, st.data())
def test_up_to_three_bit_flips_are_always_caught(msg: Any, data: st.DataObject) -> None:
    """CRC-32 has Hamming distance >= 4 below 91607 bits (Koopman): every such flip is caught."""
    frame = bytearray(wire.encode(msg))
    assert len(frame) * 8 < 91607
    bits = data.draw(
        st.lists(st.integers(0, 8 * len(frame) - 1), min_size=1, max_size=3, unique=True)
    )
    for bit in bits:
        frame[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(MalformedMessage, match="checksum"):
        wire.decode(bytes(frame))


@FUZZ
@given(any_message, st.data())
def test_bit_flips_in_a_resealed_body(msg: Any, data: st.DataObject) -> None:
    """A sender that corrupts before sealing: the parser itself must hold the contract."""
    body = bytearray(wire.encode(msg)[:-4])
    for _ in range(data.draw(st.integers(1, 3))):
        bit = data.draw(st.integers(0, 8 * len(body) - 1))
        body[bit // 8] ^= 1 << (bit % 8)
    assert_decodes_or_malformed(wire.seal(bytes(body)))


@FUZZ
@given(any_message, st.data())
def test_truncated_or_extended_frames_are_malformed(msg: Any, data: st.DataObject) -> None:
    frame = wire.encode(msg)
    cut = data.draw(st.integers(0, len(frame) - 1))
    with pytest.raises(MalformedMessage):
        wire.decode(frame[:cut])
    with pytest.raises(MalformedMessage):
        wire.decode(frame + data.draw(st.binary(min_size=1, max_size=8)))
    body = frame[:-4]  # a truncated or extended body, resealed, is refused by the parser
    with pytest.raises(MalformedMessage):
        wire.decode(wire.seal(body[: data.draw(st.integers(0, len(body) - 1))]))
    with pytest.raises(MalformedMessage):
        wire.decode(wire.seal(body + data.draw(st.binary(min_size=1, max_size=8))))


# -- frame size ---------------------------------------------------------------


def sized_bid_table(size: int) -> BidTable:
    """A BidTable whose frame is exactly ``size`` bytes (one byte per zero timestamp)."""
    probe = 1 << 17  # past msgpack's 16-bit array header, so the header length is fixed
    overhead = len(
        wire.encode(BidTable(sender=0, winning_bids=(), winners=(), timestamps=(0,) * probe))
    )
    return BidTable(
        sender=0, winning_bids=(), winners=(), timestamps=(0,) * (size - overhead + probe)
    )


def test_a_frame_of_exactly_max_frame_bytes_round_trips() -> None:
    msg = sized_bid_table(wire.MAX_FRAME)
    frame = wire.encode(msg)
    assert len(frame) == wire.MAX_FRAME
    assert wire.decode(frame) == msg


def test_encode_refuses_a_frame_over_max_frame() -> None:
    msg = sized_bid_table(wire.MAX_FRAME + 1)
    with pytest.raises(UsageError, match="exceeds MAX_FRAME"):
        wire.encode(msg)
    frame = frame_of("cbba.bids", fields_of(msg))
    assert len(frame) == wire.MAX_FRAME + 1
    with pytest.raises(MalformedMessage, match="exceeds MAX_FRAME"):
        wire.decode(frame)


@pytest.mark.parametrize("size", [wire.MAX_FRAME + 1, 4 * wire.MAX_FRAME])
def test_oversized_garbage_is_refused_before_parsing(size: int) -> None:
    with pytest.raises(MalformedMessage, match="exceeds MAX_FRAME"):
        wire.decode(b"\x00" * size)


# -- encode and validation ----------------------------------------------------


@dataclasses.dataclass(frozen=True)
class LookAlike:
    """BidTable's fields, but never registered."""

    sender: int = 0
    winning_bids: tuple[float, ...] = ()
    winners: tuple[int, ...] = ()
    timestamps: tuple[float, ...] = (0.0,)


@pytest.mark.parametrize(
    "obj",
    [
        pytest.param(LookAlike(), id="look-alike-dataclass"),
        pytest.param(object(), id="object"),
        pytest.param(None, id="none"),
        pytest.param(5, id="int"),
        pytest.param({"sender": 0}, id="dict"),
        pytest.param([1, "cbba.bids", VALID_FIELDS], id="frame-as-list"),
        pytest.param(BidTable, id="the-class-itself"),
    ],
)
def test_encode_refuses_an_unregistered_object(obj: Any) -> None:
    with pytest.raises(UsageError, match="not a registered message"):
        wire.encode(obj)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("field", ["winning_bids", "timestamps"])
def test_validation_refuses_non_finite_floats(field: str, bad: float) -> None:
    good = {"sender": 0, "winning_bids": (1.0,), "winners": (0,), "timestamps": (0.0,)}
    with pytest.raises(UsageError, match=f"cbba.bids.{field}: expected"):
        BidTable(**{**good, field: (bad,)})
    with pytest.raises(MalformedMessage):  # and a peer's NaN is the peer's fault
        wire.decode(sealed([1, "cbba.bids", list({**good, field: [bad]}.values())]))


@FUZZ
@given(bid_tables(), st.sampled_from([math.nan, math.inf, -math.inf]), st.data())
def test_a_non_finite_float_anywhere_is_refused(
    msg: BidTable, bad: float, data: st.DataObject
) -> None:
    field = data.draw(st.sampled_from(["winning_bids", "timestamps"]))
    values = list(getattr(msg, field))
    assume(values)
    values[data.draw(st.integers(0, len(values) - 1))] = bad
    with pytest.raises(UsageError):
        dataclasses.replace(msg, **{field: tuple(values)})
    fields = fields_of(msg)
    fields[[f.name for f in dataclasses.fields(msg)].index(field)] = values
    with pytest.raises(MalformedMessage):
        wire.decode(frame_of("cbba.bids", fields))


def test_validation_refuses_an_int_too_large_for_a_float_field() -> None:
    with pytest.raises(UsageError):
        BidTable(sender=0, winning_bids=(), winners=(), timestamps=(10**400,))


def test_malformed_message_is_a_peer_error_not_a_usage_error() -> None:
    assert issubclass(MalformedMessage, PeerError)
    assert not issubclass(MalformedMessage, UsageError)


# -- BidTable.of_arrays: the broadcast table, validated on its arrays --------------------
def _arrays(msg: BidTable) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (
        np.array(msg.winning_bids, dtype=np.float64),
        np.array(msg.winners, dtype=np.int64),
        np.array(msg.timestamps, dtype=np.float64),
    )


@FUZZ
@given(bid_tables())
def test_of_arrays_is_the_table_of_the_arrays_lists(msg: BidTable) -> None:
    bids, winners, stamps = _arrays(msg)
    made = BidTable.of_arrays(msg.sender, bids, winners, stamps)
    assert made == BidTable(
        sender=msg.sender,
        winning_bids=tuple(bids.tolist()),
        winners=tuple(winners.tolist()),
        timestamps=tuple(stamps.tolist()),
    )
    assert {type(v) for v in made.winning_bids + made.timestamps} <= {float}
    assert {type(v) for v in made.winners} <= {int}
    assert wire.decode(wire.encode(made)) == made


def _bad_arrays() -> list[Any]:
    good = (0, np.array([1.0, 2.0]), np.array([0, -1]), np.array([0.0, 1.0]))

    def spoil(at: int, value: Any) -> tuple[Any, ...]:
        return tuple(value if n == at else v for n, v in enumerate(good))

    return [
        pytest.param(spoil(1, np.array([1.0, math.nan])), id="bid-nan"),
        pytest.param(spoil(3, np.array([0.0, -math.inf])), id="stamp-inf"),
        pytest.param(spoil(2, np.array([0, -2])), id="winner-below-none"),
        pytest.param(spoil(2, np.array([0, 2])), id="winner-outside-roster"),
        pytest.param(spoil(2, np.array([0])), id="bids-winners-length-differ"),
        pytest.param(spoil(0, 2), id="sender-outside-roster"),
        pytest.param(spoil(0, -1), id="sender-negative"),
        pytest.param(spoil(0, True), id="sender-bool"),
        pytest.param(spoil(0, np.int64(0)), id="sender-numpy-int"),
        pytest.param(spoil(1, np.array([1.0, 2.0], dtype=np.float32)), id="bids-float32"),
        pytest.param(spoil(2, np.array([0, -1], dtype=np.int32)), id="winners-int32"),
        pytest.param(spoil(1, np.array([1.0, 2.0], dtype=object)), id="bids-object"),
        pytest.param(spoil(3, np.zeros((1, 2))), id="stamps-2d"),
    ]


@pytest.mark.parametrize("fields", _bad_arrays())
def test_of_arrays_refuses_what_the_field_checks_refuse(fields: tuple[Any, ...]) -> None:
    with pytest.raises(UsageError, match="cbba.bids"):
        BidTable.of_arrays(*fields)


def test_finite_floats_whose_sum_overflows_are_finite() -> None:
    """The float check sums first (an inf or nan makes the sum non-finite); a sum that
    overflows from finite floats must fall back to the item-by-item check."""
    huge = (1e308, 1e308, -1e308)
    assert BidTable(sender=0, winning_bids=huge, winners=(0, 0, 0), timestamps=(0.0,))
    for bad in (math.inf, -math.inf, math.nan):
        with pytest.raises(UsageError):
            BidTable(sender=0, winning_bids=(*huge, bad), winners=(0,) * 4, timestamps=(0.0,))


def test_an_agent_reads_only_each_peers_last_table_of_a_batch() -> None:
    """``swarm.agent.split_frames``: older tables of a sender are skipped unread; every
    other frame -- Raft, forwards, junk (decoded later, counted) -- is kept in order."""
    from consensus.robot import EStop
    from swarm.agent import split_frames

    def table(sender: int, t: float) -> bytes:
        return wire.encode(
            BidTable(sender=sender, winning_bids=(1.0,), winners=(sender,), timestamps=(t, t))
        )

    stop = wire.encode(EStop(origin="r0"))
    frames = [
        ("r0", table(0, 1.0)),
        ("r1", table(1, 1.0)),
        ("r0", stop),
        ("r0", b"junk"),
        ("r0", table(0, 2.0)),
        ("r1", table(1, 3.0)),
    ]
    assert split_frames(frames) == ([frames[2], frames[3]], [frames[4], frames[5]])
    assert split_frames([]) == ([], [])


# -- BidTable.of_fields: the codec's constructor of a received table ---------------------
def _field_values() -> st.SearchStrategy[Any]:
    """Fields near the rules' edges: floats (non-finite too), ints around the roster
    and the wire's range, bools, strings; as tuples mostly, lists sometimes."""
    number = st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-3, 4),
        st.sampled_from([2**63 - 1, 2**64 - 1, 2**64, -(2**63) - 1]),
        st.booleans(),
        st.just("1.0"),
    )
    row = st.lists(number, max_size=5)
    return st.one_of(number, row.map(tuple), row.map(tuple), row)


def _made(make: Any) -> Any:
    try:
        return make()
    except UsageError:
        return UsageError


@FUZZ
@given(bid_tables(), st.lists(st.tuples(st.integers(0, 3), _field_values()), max_size=3))
def test_of_fields_accepts_and_refuses_exactly_what_the_field_checks_do(
    msg: BidTable, spoils: list[tuple[int, Any]]
) -> None:
    """The compiled check (``consensus.table_check``) is a fast path, never a different
    rule: whatever the fields, ``of_fields`` builds the table the dataclass would, or
    refuses it as the dataclass does."""
    fields = [msg.sender, msg.winning_bids, msg.winners, msg.timestamps]
    for at, value in spoils:
        fields[at] = value
    names = ("sender", "winning_bids", "winners", "timestamps")
    made = _made(lambda: BidTable.of_fields(*fields))
    expected = _made(lambda: BidTable(**dict(zip(names, fields))))
    assert made == expected
    if made is not UsageError:
        assert [type(getattr(made, n)) for n in names] == [type(f) for f in fields]


def test_an_identity_memo_answers_for_the_object_itself_and_drops_the_oldest() -> None:
    """``consensus.memo.IdentityMemo`` (the codec's nested-message memo, and the one of
    tables' C arrays): a hit only for the very object kept, the oldest entry first out."""
    from consensus.memo import IdentityMemo

    memo: IdentityMemo[str] = IdentityMemo(2)
    a, b, c = [1.5], [2.5], [3.5]  # lists: equal literals are never one object
    assert memo.put(a, "a") == "a" and memo.get(a) == "a"
    assert memo.get([1.5]) is None  # equal, but another object
    memo.put(b, "b")
    memo.put(c, "c")
    assert (memo.get(a), memo.get(b), memo.get(c), len(memo)) == (None, "b", "c", 2)
    with pytest.raises(ValueError):
        IdentityMemo(0)
