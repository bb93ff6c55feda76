"""The wire codec: the only module that imports msgpack (and ormsgpack).

Frame layout: a msgpack body ``[VERSION, kind, [field values in declaration
order]]`` followed by a 4-byte big-endian CRC-32 of the body, so a frame
damaged in flight (netsim's bit flips, a bad radio) is refused rather than
read as different numbers.
Tuples travel as msgpack arrays and come back as tuples; a nested message
travels as msgpack extension type ``NESTED`` holding its own frame without the
version.  The message classes live in ``consensus.messages`` (and any module
that registers more with ``@message``); the codec finds them by kind.

Two libraries, one format: ``ormsgpack`` packs (the same bytes as
``msgpack.packb(..., use_bin_type=True)``, which ``tests/test_wire.py`` checks for
every registered kind, in a third of the time: 3.4 instead of 11.3 us for a
400-task bid table) and ``msgpack`` unpacks (tuples, an extension hook, and the
depth limit below).

Contract: ``decode(frame)`` returns a valid message or raises
``MalformedMessage`` -- never anything else -- whatever bytes it is given.
``encode`` refuses (``UsageError``) to produce a frame over ``MAX_FRAME``.
"""

from __future__ import annotations

import dataclasses
import zlib
from typing import Any

import msgpack
import ormsgpack

from consensus.errors import MalformedMessage, UsageError
from consensus.memo import IdentityMemo
from consensus.messages import KIND_OF, MAKERS, REGISTRY

VERSION = 1
MAX_FRAME = 1 << 20
"""Largest frame accepted or produced, in bytes (1 MiB)."""

NESTED = 1
"""msgpack extension type code of a nested message."""

MAX_DEPTH = 8
"""Deepest nesting of messages accepted; deeper frames are refused before they
are unpacked, so a small hostile frame cannot exhaust the C stack."""


def encode(msg: Any) -> bytes:
    """Encode a registered message as one frame."""
    head = [VERSION, *_body(msg)]
    try:
        body = ormsgpack.packb(head, default=_nested, option=_PACKING)
    except TypeError as exc:  # a value no frame can hold (fields are checked, so: none)
        raise UsageError(f"cannot encode {type(msg).__name__}: {exc}") from None
    frame = seal(body)
    if len(frame) > MAX_FRAME:
        raise UsageError(f"frame of {len(frame)} bytes exceeds MAX_FRAME ({MAX_FRAME})")
    return frame


def decode(frame: bytes) -> Any:
    """Decode one frame into a message, or raise MalformedMessage."""
    if not isinstance(frame, (bytes, bytearray, memoryview)):
        raise MalformedMessage(f"frame must be bytes, got {type(frame).__name__}")
    if len(frame) > MAX_FRAME:
        raise MalformedMessage(f"frame of {len(frame)} bytes exceeds MAX_FRAME")
    body = bytes(frame[:-4])
    if len(frame) < 5 or zlib.crc32(body).to_bytes(4, "big") != bytes(frame[-4:]):
        raise MalformedMessage("frame checksum mismatch")
    top = _unpack(body, 0)
    if type(top) is not tuple or len(top) != 3 or type(top[0]) is not int or top[0] != VERSION:
        raise MalformedMessage("frame is not [version, kind, fields] of this version")
    return _build(top[1], top[2])


def kind_of(frame: bytes) -> str | None:
    """The kind a frame's header names, read without checking or decoding the rest
    (None: no kind there).  For scheduling only -- a driver may skip a frame it knows
    is superseded -- since ``decode`` alone judges whether a frame is valid."""
    unpacker = msgpack.Unpacker(raw=False, max_buffer_size=MAX_FRAME)
    try:
        unpacker.feed(frame[:HEADER_PEEK])
        if unpacker.read_array_header() != 3 or unpacker.unpack() != VERSION:
            return None
        kind = unpacker.unpack()
    except Exception:  # a short, foreign or garbage header: no kind
        return None
    return kind if type(kind) is str else None


HEADER_PEEK = 64
"""Bytes ``kind_of`` reads: the array header, the version and a kind name."""


def seal(body: bytes) -> bytes:
    """Append the CRC-32 trailer to a msgpack body (tests use it to forge frames)."""
    return body + zlib.crc32(body).to_bytes(4, "big")


_FIELDS: dict[type[Any], tuple[str, ...]] = {}
"""message class -> its field names in declaration order (``dataclasses.fields``, once)."""


def _names(cls: type[Any]) -> tuple[str, ...]:
    names = _FIELDS.get(cls)
    if names is None:
        names = _FIELDS[cls] = tuple(f.name for f in dataclasses.fields(cls))
    return names


def _body(msg: Any) -> tuple[str, list[Any]]:
    kind = KIND_OF.get(type(msg))
    if kind is None:
        raise UsageError(f"{type(msg).__name__} is not a registered message")
    return kind, [getattr(msg, name) for name in _names(type(msg))]


_PACKING = ormsgpack.OPT_PASSTHROUGH_DATACLASS
"""Messages (dataclasses) go to ``_nested``, as msgpack's ``default``; all else packs
as msgpack packs it (``use_bin_type``): tuples as arrays, bytes as bin."""

_PACKED: IdentityMemo[ormsgpack.Ext] = IdentityMemo(4096)
"""Nested messages' extensions (``consensus.memo``)."""


def _nested(obj: Any) -> ormsgpack.Ext:
    """A nested message as its extension, packed once per object: messages are frozen,
    and a leader sends the same log entries to every follower (and again on retries)."""
    ext = _PACKED.get(obj)
    if ext is None:
        body = ormsgpack.packb(_body(obj), default=_nested, option=_PACKING)
        ext = _PACKED.put(obj, ormsgpack.Ext(NESTED, body))
    return ext


def _unpack(data: bytes, depth: int) -> Any:
    """msgpack.unpackb with nested messages built on the way, at most MAX_DEPTH deep."""

    def ext_hook(code: int, inner: bytes) -> Any:
        if code != NESTED:
            raise MalformedMessage(f"unknown extension type {code}")
        if depth >= MAX_DEPTH:
            raise MalformedMessage(f"messages nested deeper than {MAX_DEPTH}")
        nested = _unpack(inner, depth + 1)
        if type(nested) is not tuple or len(nested) != 2:
            raise MalformedMessage("nested message is not [kind, fields]")
        return _build(nested[0], nested[1])

    try:
        return msgpack.unpackb(
            data, use_list=False, raw=False, ext_hook=ext_hook, strict_map_key=True
        )
    except MalformedMessage:
        raise
    except Exception as exc:  # msgpack raises a zoo of types on garbage; all mean "malformed"
        raise MalformedMessage(f"undecodable frame: {type(exc).__name__}") from None


def _build(kind: Any, values: Any) -> Any:
    cls = REGISTRY.get(kind) if type(kind) is str else None
    if cls is None:
        raise MalformedMessage(f"unknown message kind {kind!r}")
    names = _names(cls)
    if type(values) is not tuple or len(values) != len(names):
        raise MalformedMessage(f"{kind}: expected {len(names)} fields")
    make = MAKERS.get(cls)  # a class's own constructor of decoded fields, if it has one
    try:
        return make(*values) if make is not None else cls(**dict(zip(names, values)))
    except MalformedMessage:
        raise
    except (UsageError, TypeError, ValueError, OverflowError, RecursionError) as exc:
        # A message's own validation may parse embedded data (a Raft config entry's
        # JSON); whatever it raises on junk is the peer's fault.
        raise MalformedMessage(f"{kind}: {type(exc).__name__}: {exc}"[:200]) from None
