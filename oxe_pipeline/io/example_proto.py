"""``tf.train.Example`` wire format, read and written directly (no protobuf objects, no TFDS).

An episode record is one Example: a map from feature key to a list of bytes, float32 or int64
values. ``parse_example`` reads a record into ``{key: (kind, values)}``; ``encode_example``
writes such a map back, exactly as protobuf's deterministic serialization does (its map order,
packed numeric lists), so its bytes equal TFDS's ``serialize_example`` followed by
``SerializeToString(deterministic=True)`` (tests compare the two).

The reader takes what protobuf writers emit: packed or unpacked numeric lists, repeated or
merged messages, unknown fields (skipped). It raises ``ProtoError`` on anything else (a
truncated or malformed record); callers then fall back to TFDS's own parser, whose error is the
one reported.
"""

from __future__ import annotations

import dataclasses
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


# ------------------------------------------------------------------ plans from TFDS features


@dataclasses.dataclass(frozen=True)
class Field:
    """One Example key of a TFDS FeaturesDict: its list kind, numpy dtype and shape. For reading,
    ``shape`` is the serialized shape (a step feature's leading None is the time axis); for
    writing, the shape of one item, ``sequence`` marking a step feature and ``image`` an image
    (its encoded bytes are written as given)."""

    key: str
    kind: int
    dtype: str
    shape: tuple[int | None, ...]
    sequence: bool = False
    image: bool = False


def _kind(dtype: np.dtype) -> int:
    if dtype == np.dtype(object) or dtype.kind in "SU":
        return BYTES
    if dtype.kind == "f":
        return FLOAT
    if dtype.kind in "biu":
        return INT64
    raise ProtoError(f"unsupported dtype {dtype}")


def _leaves(feature, prefix: str = "", sequence: bool = False):
    """(key, leaf feature, inside a Dataset) for every leaf of a TFDS feature tree; ProtoError
    for what the plans do not cover (nested sequences, sequences of static length)."""
    import tensorflow_datasets as tfds

    f = tfds.features
    if isinstance(feature, f.FeaturesDict):
        for key, sub in feature.items():
            yield from _leaves(sub, f"{prefix}/{key}" if prefix else key, sequence)
    elif isinstance(feature, f.Sequence):  # a Dataset is one
        if sequence or getattr(feature, "_length", None) is not None:
            raise ProtoError(f"{prefix}: nested or fixed-length sequence")
        yield from _leaves(feature.feature, prefix, True)
    else:
        yield prefix, feature, sequence


def _leaf_field(key: str, leaf, sequence: bool) -> Field:
    import tensorflow_datasets as tfds

    f = tfds.features
    if isinstance(leaf, f.Image):
        if np.dtype(leaf.np_dtype) != np.uint8:
            raise ProtoError(f"{key}: non-uint8 image")
        return Field(key, BYTES, "object", (), sequence, image=True)
    if isinstance(leaf, f.Text):
        if leaf.encoder is not None:
            raise ProtoError(f"{key}: text with an encoder")
        return Field(key, BYTES, "object", (), sequence)
    if type(leaf) not in (f.Tensor, f.Scalar) or leaf._encoding.value != "none":
        raise ProtoError(f"{key}: {type(leaf).__name__} is not a plain tensor")
    shape = tuple(leaf.shape)
    if None in shape:
        raise ProtoError(f"{key}: dynamic shape")
    dtype = np.dtype(leaf.np_dtype)
    return Field(key, _kind(dtype), dtype.name, shape, sequence)


def write_plan(features) -> tuple[Field, ...] | None:
    """The fields to serialize an example of ``features`` directly; None when the features hold
    something this writer does not cover (then TFDS serializes)."""
    try:
        return tuple(_leaf_field(k, leaf, seq) for k, leaf, seq in _leaves(features))
    except ProtoError:
        return None


def read_plan(features) -> tuple[Field, ...] | None:
    """The fields to parse a record of ``features`` directly; None when a feature needs TFDS
    (an encoded tensor, which TFDS decodes after parsing; a ragged shape). Images of any kind
    are their encoded bytes here."""
    import tensorflow_datasets as tfds
    from tensorflow_datasets.core import utils

    try:
        for _key, leaf, _ in _leaves(features):
            encoding = getattr(leaf, "_encoding", None)
            if isinstance(leaf, tfds.features.Tensor) and encoding and encoding.value != "none":
                return None  # decoded after parsing, by TFDS
        out = []
        for key, info in utils.flatten_nest_dict(features.get_serialized_info()).items():
            shape = tuple(info.shape)
            if shape.count(None) > 1:
                return None
            dtype = np.dtype(info.np_dtype)
            out.append(Field(key, _kind(dtype), dtype.name, shape))
        return tuple(out)
    except (ProtoError, AttributeError, TypeError):
        return None


def read_fields(plan: tuple[Field, ...], record: bytes) -> dict[str, Any]:
    """A record -> {key: value} as TFDS's numpy parser gives it (arrays of the declared dtype
    and shape; a scalar feature as a Python value). ProtoError when the record does not match
    the plan exactly."""
    raw = parse_example(record)
    if any("/ragged_" in key for key in raw):
        raise ProtoError("ragged feature")
    out = {}
    for f in plan:
        if f.key not in raw:
            raise ProtoError(f"{f.key}: missing")
        kind, values = raw[f.key]
        if kind != f.kind:
            raise ProtoError(f"{f.key}: stored as another kind")
        arr = _as_dtype(values, f)
        if not f.shape:
            if len(arr) != 1:
                raise ProtoError(f"{f.key}: a scalar with {len(arr)} values")
            out[f.key] = arr[0] if kind == BYTES else arr[0].item()
            continue
        try:
            out[f.key] = arr.reshape([-1 if d is None else d for d in f.shape])
        except ValueError:
            raise ProtoError(f"{f.key}: {arr.size} values do not fit {f.shape}") from None
    return out


def _as_dtype(values: Any, f: Field) -> np.ndarray:
    if f.kind == BYTES:
        arr = np.empty(len(values), object)
        arr[:] = values
        return arr
    dtype = np.dtype(f.dtype)
    if dtype == values.dtype:
        return values
    if dtype.kind == "b":
        return values != 0
    if dtype.kind in "iu" and values.size:
        info = np.iinfo(dtype)
        if values.min() < info.min or values.max() > info.max:
            raise ProtoError(f"{f.key}: values out of {dtype} range")
    return values.astype(dtype)


def write_fields(plan: tuple[Field, ...], flat: dict[str, Any]) -> bytes:
    """{key: value} (a step feature's value has a leading time axis) -> the serialized Example.
    ProtoError when the values do not fit the plan (TFDS then serializes, or says why not)."""
    if len(flat) != len(plan):
        raise ProtoError("the example's keys are not the features'")
    length = None
    features = []
    for f in plan:
        if f.key not in flat:
            raise ProtoError(f"{f.key}: missing")
        value = flat[f.key]
        if f.sequence:
            if length is None:
                length = len(value)
            elif len(value) != length:
                raise ProtoError(f"{f.key}: {len(value)} steps, not {length}")
        features.append((f.key, encode_feature(f.kind, _values(f, value))))
    return encode_example(features)


def _values(f: Field, value: Any) -> Any:
    if f.kind == BYTES:
        items = value if f.sequence else [value]
        out = []
        for v in items:
            if f.image:
                if not isinstance(v, bytes):  # an array is TFDS's to encode
                    raise ProtoError(f"{f.key}: an image that is not encoded bytes")
            elif isinstance(v, str):
                v = v.encode("utf-8")
            elif not isinstance(v, (bytes, bytearray)):
                raise ProtoError(f"{f.key}: not text")
            out.append(bytes(v))
        return out
    rows = value if f.sequence else [value]
    if isinstance(value, np.ndarray) and (not f.sequence or value.ndim > 1):
        rows = [value]  # (the rows of such an array are arrays of its dtype)
    if any(isinstance(r, np.ndarray) and r.dtype != np.dtype(f.dtype) for r in rows):
        raise ProtoError(f"{f.key}: an array of another dtype")  # TFDS refuses it, not casts
    arr = np.asarray(value, dtype=f.dtype)
    expected = (len(value), *f.shape) if f.sequence else f.shape
    if arr.shape != expected:
        raise ProtoError(f"{f.key}: shape {arr.shape}, not {expected}")
    if arr.dtype == np.uint64:
        return arr.view(np.int64)
    return arr
