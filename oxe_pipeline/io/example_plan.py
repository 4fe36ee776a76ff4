"""Plans from TFDS features: which ``tf.train.Example`` keys a FeaturesDict's episodes have, of
which kind, dtype and shape; records read into, and examples written from, flat numpy dicts
through the wire format of ``example_proto``, exactly as TFDS's numpy parser and serializer
would. A feature tree the plans do not cover gives no plan (None): TFDS does that work then.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from oxe_pipeline.io.example_proto import (
    BYTES,
    FLOAT,
    INT64,
    ProtoError,
    encode_example,
    encode_feature,
    parse_example,
)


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
