"""Reading RLDS datasets in TFDS layout, episode by episode, as numpy; the writing side is
``rlds_write`` (its names are importable from here too).

A *raw episode* here is ``{"steps": {path: array[T, ...]}, "episode_metadata": {path: value}}``
with flat ``/``-joined paths (``"observation/image_0"``). Encoded images stay encoded (``bytes``
objects in an object array) so nothing is decoded unless a transform asks for it.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator
from typing import Any

import numpy as np

from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import SourceError
from oxe_pipeline.io import example_plan, example_proto, tfrecord
from oxe_pipeline.io.rlds_write import (
    TFRECORD,
    EpisodeSerializer,
    flatten,
    serialize_episode,
    shard_filename,
    write_dataset_metadata,
    write_records_atomically,
    write_shard,
)

__all__ = [  # what callers import from here (the writing side defined in rlds_write)
    "METADATA_FILES",
    "TFRECORD",
    "EpisodeParser",
    "EpisodeSerializer",
    "FeatureSpec",
    "ShardRef",
    "SourceDataset",
    "is_published",
    "iter_episodes",
    "open_source",
    "read_conversion",
    "read_record_index",
    "read_records",
    "serialize_episode",
    "shard_filename",
    "shard_records",
    "write_dataset_metadata",
    "write_records_atomically",
    "write_shard",
]


@dataclasses.dataclass(frozen=True)
class FeatureSpec:
    """One leaf feature: TFDS class name, dtype, per-step shape, image encoding (or None)."""

    path: str
    cls: str
    dtype: str
    shape: tuple[int | None, ...]
    encoding: str | None = None

    @property
    def is_image(self) -> bool:
        return self.cls == "Image"

    @property
    def is_text(self) -> bool:
        return self.dtype == "string"


@dataclasses.dataclass(frozen=True)
class ShardRef:
    """One shard file of a split and how many episodes it holds."""

    split: str
    index: int
    path: str
    num_episodes: int


@dataclasses.dataclass
class SourceDataset:
    """A TFDS dataset directory opened for reading (no data read yet)."""

    path: str
    name: str
    version: str
    features: Any  # tfds.features.FeaturesDict
    shards: dict[str, list[ShardRef]]
    file_format: str

    @property
    def splits(self) -> list[str]:
        return list(self.shards)

    def num_episodes(self, split: str) -> int:
        return sum(s.num_episodes for s in self.shards[split])

    def step_specs(self) -> dict[str, FeatureSpec]:
        """Flat per-step feature specs, keyed relative to ``steps/``."""
        return _leaf_specs(self.features["steps"].feature, prefix="")

    def episode_specs(self) -> dict[str, FeatureSpec]:
        """Flat per-episode specs (everything outside ``steps``), keyed by full path."""
        out = {}
        for key, feat in self.features.items():
            if key == "steps":
                continue
            out.update(_leaf_specs(feat, prefix=key))
        return out


def _leaf_specs(feature, prefix: str) -> dict[str, FeatureSpec]:
    import tensorflow_datasets as tfds

    if isinstance(feature, tfds.features.FeaturesDict):
        out = {}
        for key, sub in feature.items():
            out.update(_leaf_specs(sub, f"{prefix}/{key}" if prefix else key))
        return out
    encoding = None
    if isinstance(feature, tfds.features.Image):
        encoding = feature._encoding_format or "png"  # TFDS keeps it private
    np_dtype = np.dtype(feature.np_dtype)  # never `.dtype`: that imports TensorFlow
    dtype = "string" if np_dtype == np.dtype(object) else np_dtype.name
    shape = tuple(feature.shape)
    return {prefix: FeatureSpec(prefix, type(feature).__name__, dtype, shape, encoding)}


METADATA_FILES = ("dataset_info.json", "features.json")


def open_source(path: str) -> SourceDataset:
    """Open a TFDS dataset directory (the folder with dataset_info.json): a local path or a
    gs:// / s3:// URL (its metadata is read through a local copy; shards stay where they are).

    Raises SourceError naming what is missing when ``path`` is not such a directory.
    """
    path = os.fspath(path)
    if not files.isdir(path):
        files.check_bucket(path)
        raise SourceError(f"source {path!r} is not a directory")
    missing = [f for f in METADATA_FILES if not files.exists(files.join(path, f))]
    if missing:
        hint = ""
        subdirs = [d for d in files.listdir(path) if files.isdir(files.join(path, d))]
        if subdirs:
            hint = f" (it holds {', '.join(subdirs[:5])}: pass the version folder, e.g. {files.join(path, subdirs[-1])})"
        raise SourceError(
            f"source {path!r} is not a TFDS dataset directory: no {' or '.join(missing)}{hint}"
        )
    with files.local_copies([files.join(path, f) for f in METADATA_FILES]) as local:
        info = _read_info(path, os.path.dirname(local[0]))
    file_format = info.file_format.value if info.file_format else TFRECORD
    if file_format != TFRECORD:
        raise SourceError(
            f"source {path!r} is stored as {file_format}; only tfrecord sources are supported"
        )
    shards = {name: _split_shards(path, name, split) for name, split in info.splits.items()}
    if not shards:
        raise SourceError(f"source {path!r} declares no splits in dataset_info.json")
    return SourceDataset(path, info.name, str(info.version), info.features, shards, file_format)


def _read_info(path: str, local_dir: str):
    """TFDS's DatasetInfo of the dataset at ``path``, read from the metadata in ``local_dir``."""
    import tensorflow_datasets as tfds

    try:
        return tfds.builder_from_directory(local_dir).info
    except Exception as exc:  # TFDS raises many kinds here
        raise SourceError(f"source {path!r}: TFDS cannot read its metadata: {exc}") from exc


def _split_shards(path: str, split_name: str, split) -> list[ShardRef]:
    """The shards of one split, located under ``path`` (checked to exist)."""
    names = [os.path.basename(os.fspath(p)) for p in split.filepaths]
    present = set(files.listdir(path))
    refs = []
    for i, (name, n) in enumerate(zip(names, split.shard_lengths, strict=True)):
        if name not in present:
            raise SourceError(
                f"source {path!r}, split {split_name!r}: shard {files.join(path, name)} is missing"
            )
        refs.append(ShardRef(split_name, i, files.join(path, name), int(n)))
    return refs


def iter_episodes(
    source: SourceDataset | str, split: str | None = None, limit: int | None = None
) -> Iterator[dict[str, dict[str, Any]]]:
    """Parsed episodes (``EpisodeParser.parse`` form, images still encoded) of one split of a
    TFDS dataset (a path or an opened source), in shard order; ``split`` defaults to the first,
    ``limit`` stops after that many episodes."""
    if isinstance(source, str):
        source = open_source(source)
    parser = EpisodeParser(source.features)
    n = 0
    for shard in source.shards[split or source.splits[0]]:
        for record in read_records(shard.path):
            if limit is not None and n >= limit:
                return
            yield parser.parse(record)
            n += 1


def read_records(
    path: str, start: int = 0, stop: int | None = None, *, skip_corrupt: bool = False
) -> Iterator[bytes]:
    """Yield the serialized records ``start:stop`` of one TFRecord file, checking CRCs.

    Raises ``tfrecord.CorruptRecordError`` (with the record index) on a corrupt or truncated
    record; callers turn that into an error naming the dataset, split and episode. With
    ``skip_corrupt``, a record with corrupt data comes as ``tfrecord.CorruptRecord``."""
    return tfrecord.read_records(path, start, stop, skip_corrupt=skip_corrupt)


class EpisodeParser:
    """Turns serialized RLDS episodes into flat numpy dicts without decoding images.

    ``parse(record) -> {"steps": {path: array[T, ...]}, "episode_metadata": {path: value}}``;
    step arrays always have a leading time axis, images are ``bytes`` in an object array.

    Records are read straight from the wire (``example_plan``) when the features allow it,
    giving exactly what TFDS's numpy parser gives; features it does not cover (encoded or ragged
    tensors), and records it does not take, go through TFDS's parser. Picklable: a worker
    unpickles the plan and needs TFDS only for that fallback (``source_path`` says where to
    read the features from then)."""

    def __init__(self, features, source_path: str | None = None):
        self._features = features
        self._source_path = source_path
        self._plan = example_plan.read_plan(features)
        self._tfds = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        if self._source_path is not None:  # rebuilt from the source on the worker if needed
            state["_features"], state["_tfds"] = None, None
        return state

    def parse(self, record: bytes) -> dict[str, dict[str, Any]]:
        if self._plan is not None:
            try:
                flat = example_plan.read_fields(self._plan, record)
            except example_proto.ProtoError:
                pass  # TFDS's parser reads it, or raises its own error
            else:
                steps = {k[6:]: v for k, v in flat.items() if k.startswith("steps/")}
                metadata = {k: v for k, v in flat.items() if not k.startswith("steps/")}
                return {"steps": steps, "episode_metadata": metadata}
        return self._parse_tfds(record)

    def _parse_tfds(self, record: bytes) -> dict[str, dict[str, Any]]:
        parser, decoders = self._tfds_parser()
        parsed = parser.parse_example(record)
        steps = flatten(parsed.pop("steps", {}))
        for path, feat in decoders.items():
            steps[path] = np.stack([feat.decode_example_np(v) for v in steps[path]])
        metadata = flatten(parsed)
        return {"steps": steps, "episode_metadata": metadata}

    def _tfds_parser(self):
        if self._tfds is None:
            import tensorflow_datasets as tfds

            if self._features is None:
                self._features = open_source(self._source_path).features
            features = self._features
            decoders: dict[str, Any] = {}
            for path, feat in _flatten_features(features["steps"].feature).items():
                if isinstance(feat, tfds.features.Tensor) and feat._encoding.value != "none":
                    decoders[path] = feat
            # the public numpy parser has no getter
            self._tfds = (features._example_parser_np, decoders)
        return self._tfds


def _flatten_features(feature, prefix: str = "") -> dict[str, Any]:
    import tensorflow_datasets as tfds

    if isinstance(feature, tfds.features.FeaturesDict):
        out = {}
        for key, sub in feature.items():
            out.update(_flatten_features(sub, f"{prefix}/{key}" if prefix else key))
        return out
    return {prefix: feature}


def is_published(path: str) -> bool:
    """Whether ``path`` holds a finished standardized dataset: its TFDS metadata, and on an
    object store also the commit marker publishing writes last (schema.COMMIT_FILE)."""
    if files.is_url(path):
        return files.exists(files.join(path, schema.COMMIT_FILE))
    return os.path.exists(os.path.join(path, "dataset_info.json"))


def read_record_index(path: str) -> dict[str, list[tuple[int, int]]]:
    """Shard name -> [(record data offset, length)] from a dataset's record index
    (schema.RECORD_INDEX_FILE, written at conversion). A shard the index does not cover, or
    covers for another size (a rewritten shard), is left out: ``shard_records`` scans those."""
    index = files.join(path, schema.RECORD_INDEX_FILE)
    if not files.exists(index):
        return {}
    sizes = {name: size for name, (size, _) in files.entries(path).items()}
    out = {}
    for shard, entry in files.read_json(index).items():
        records = [(int(o), int(n)) for o, n in entry["records"]]
        if sizes.get(shard) == entry["num_bytes"] == sum(16 + n for _, n in records):
            out[shard] = records
    return out


def shard_records(
    shard_path: str, index: dict[str, list[tuple[int, int]]]
) -> list[tuple[int, int]]:
    """(data offset, length) of every record of one shard: from the record index when it covers
    the shard, else by reading the shard's record headers."""
    known = index.get(files.basename(shard_path))
    return known if known is not None else tfrecord.record_offsets(shard_path)


def read_conversion(dataset_dir: str) -> dict[str, Any]:
    """The ``oxe_conversion.json`` record of a standardized dataset ({} when it has none)."""
    path = files.join(dataset_dir, schema.CONVERSION_FILE)
    return files.read_json(path) if files.exists(path) else {}
