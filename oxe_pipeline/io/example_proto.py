"""``tf.train.Example`` wire format, read and written directly (no protobuf objects, no TFDS).

An episode record is one Example: a map from feature key to a list of bytes, float32 or int64
values. ``parse_example`` reads a record into ``{key: (kind, values)}``; ``encode_example``
writes such a map back, exactly as protobuf's deterministic serialization does (its map order,
packed numeric lists), so its bytes equal TFDS's ``serialize_example`` followed by
``SerializeToString(deterministic=True)`` (tests compare the two).

The plans that map a TFDS FeaturesDict onto these keys, and records onto numpy, are
``example_plan``.

The reader takes what protobuf writers emit: packed or unpacked numeric lists, repeated or
merged messages, unknown fields (skipped). It raises ``ProtoError`` on anything else (a
truncated or malformed record); callers then fall back to TFDS's own parser, whose error is the
one reported.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

BYTES, FLOAT, INT64 = 1, 2, 3  # the Feature oneof field numbers: bytes_list, float_list, int64_list
_TAG = {BYTES: b"\x0a", FLOAT: b"\x12", INT64: b"\x1a"}


class ProtoError(ValueError):
    """A record this reader does not take (malformed, truncated, or an unexpected layout)."""


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result, shift = 0, 0
    while True:
        try:
            b = buf[pos]
        except IndexError:
            raise ProtoError("record ends inside a varint") from None
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise ProtoError("varint longer than 10 bytes")


def _skip(buf: bytes, pos: int, wire: int) -> int:
    if wire == 0:
        return _varint(buf, pos)[1]
    if wire == 1:
        return pos + 8
    if wire == 2:
        n, pos = _varint(buf, pos)
        return pos + n
    if wire == 5:
        return pos + 4
    raise ProtoError(f"unsupported wire type {wire}")


def _fields(buf: bytes, pos: int, end: int):
    """(field number, wire type, start, stop) of each field of the message in buf[pos:end];
    for a length-delimited field start:stop is its payload, else the field's value bytes."""
    while pos < end:
        tag, pos = _varint(buf, pos)
        wire = tag & 7
        if wire == 2:
            n, start = _varint(buf, pos)
            pos = start + n
        else:
            start, pos = pos, _skip(buf, pos, wire)
        if pos > end:
            raise ProtoError("field runs past the end of its message")
        yield tag >> 3, wire, start, pos
    if pos != end:
        raise ProtoError("message ends inside a field")


def parse_example(record: bytes) -> dict[str, tuple[int, Any]]:
    """A serialized Example -> {key: (kind, values)}: BYTES -> list[bytes], FLOAT -> float32
    array, INT64 -> int64 array. A key given twice keeps its last value (protobuf's map rule)."""
    buf = bytes(record)
    out: dict[str, tuple[int, Any]] = {}
    for field, wire, start, stop in _fields(buf, 0, len(buf)):
        if field == 1 and wire == 2:  # Example.features
            for f2, w2, s2, e2 in _fields(buf, start, stop):
                if f2 == 1 and w2 == 2:  # Features.feature map entry
                    key, value = _map_entry(buf, s2, e2)
                    out[key] = value
    return out


def _map_entry(buf: bytes, start: int, stop: int) -> tuple[str, tuple[int, Any]]:
    key, feature = "", None
    for field, wire, s, e in _fields(buf, start, stop):
        if field == 1 and wire == 2:
            try:
                key = buf[s:e].decode("utf-8")
            except UnicodeDecodeError:
                raise ProtoError("feature key is not UTF-8") from None
        elif field == 2 and wire == 2:
            if feature is not None:
                raise ProtoError("map value given twice")  # protobuf would merge: leave it to TFDS
            feature = _feature(buf, s, e)
    if feature is None:
        raise ProtoError(f"feature {key!r} has no value")
    return key, feature


def _feature(buf: bytes, start: int, stop: int) -> tuple[int, Any]:
    found = None
    for field, wire, s, e in _fields(buf, start, stop):
        if field in (BYTES, FLOAT, INT64) and wire == 2:
            if found is not None:
                raise ProtoError("feature holds more than one list")
            found = (field, s, e)
    if found is None:
        raise ProtoError("feature holds no list")
    kind, s, e = found
    if kind == BYTES:
        values = []
        for field, wire, vs, ve in _fields(buf, s, e):
            if field == 1 and wire == 2:
                values.append(buf[vs:ve])
        return kind, values
    if kind == FLOAT:
        return kind, _floats(buf, s, e)
    return kind, _ints(buf, s, e)


def _floats(buf: bytes, start: int, stop: int) -> np.ndarray:
    chunks = []
    for field, wire, s, e in _fields(buf, start, stop):
        if field != 1:
            continue
        if wire == 2:  # packed
            if (e - s) % 4:
                raise ProtoError("packed float list of a length not a multiple of 4")
            chunks.append(np.frombuffer(buf, "<f4", (e - s) // 4, s))
        elif wire == 5:
            chunks.append(np.frombuffer(buf, "<f4", 1, s))
        else:
            raise ProtoError("float list entry of a wrong wire type")
    if len(chunks) == 1:
        return chunks[0].astype(np.float32)  # a copy: writable, native order
    return np.concatenate(chunks).astype(np.float32) if chunks else np.zeros(0, np.float32)


def _ints(buf: bytes, start: int, stop: int) -> np.ndarray:
    values = []
    for field, wire, s, e in _fields(buf, start, stop):
        if field != 1:
            continue
        if wire == 2:  # packed
            chunk = buf[s:e]
            if not chunk or max(chunk) < 0x80:  # every value one byte (booleans, small ints)
                values.extend(chunk)
                continue
            pos = s
            while pos < e:
                v, pos = _varint(buf, pos)
                values.append(v)
            if pos != e:
                raise ProtoError("packed int list ends inside a varint")
        elif wire == 0:
            values.append(_varint(buf, s)[0])
        else:
            raise ProtoError("int list entry of a wrong wire type")
    return np.array(values, np.uint64).view(np.int64)  # two's complement, as int64 is stored


# ----------------------------------------------------------------------------------- writing


def _len_varint(n: int) -> bytes:
    if n < 0x80:
        return bytes((n,))
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _delimited(tag: bytes, payload: bytes) -> bytes:
    return tag + _len_varint(len(payload)) + payload


def _packed_ints(values: np.ndarray) -> bytes:
    v = np.asarray(values, np.int64).ravel()
    if v.size and v.min() >= 0 and v.max() < 0x80:
        return v.astype(np.uint8).tobytes()
    return b"".join(_len_varint(int(x)) for x in v.view(np.uint64))


def encode_feature(kind: int, values: Any) -> bytes:
    """One Feature message: BYTES takes a sequence of bytes, FLOAT and INT64 array-likes
    (flattened; float32 and int64 values)."""
    if kind == BYTES:
        inner = b"".join(_delimited(b"\x0a", v) for v in values)
    elif kind == FLOAT:
        data = np.asarray(values, "<f4").tobytes()
        inner = _delimited(b"\x0a", data) if data else b""
    elif kind == INT64:
        data = _packed_ints(values)
        inner = _delimited(b"\x0a", data) if data else b""
    else:
        raise ValueError(f"unknown feature kind {kind}")
    return _delimited(_TAG[kind], inner)


def encode_example(features: Iterable[tuple[str, bytes]]) -> bytes:
    """(key, encoded Feature) pairs -> a serialized Example, its entries in the order protobuf's
    deterministic serialization (upb) writes a string-keyed map: by the keys' bytes, except that
    a key comes after the longer keys it is a prefix of ("standardizer_version" before
    "standardizer": upb sorts descending, shorter first on a tie, and encodes back to front)."""
    entries = []
    for key, feature in sorted(features, key=lambda kv: (*kv[0].encode("utf-8"), 256)):
        entry = _delimited(b"\x0a", key.encode("utf-8")) + _delimited(b"\x12", feature)
        entries.append(_delimited(b"\x0a", entry))
    return _delimited(b"\x0a", b"".join(entries))
