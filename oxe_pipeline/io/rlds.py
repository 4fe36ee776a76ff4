"""Reading and writing RLDS datasets in TFDS layout, episode by episode, as numpy.

A *raw episode* here is ``{"steps": {path: array[T, ...]}, "episode_metadata": {path: value}}``
with flat ``/``-joined paths (``"observation/image_0"``). Encoded images stay encoded (``bytes``
objects in an object array) so nothing is decoded unless a transform asks for it.

The writer puts examples in shards in the order given (no hashing), names them the TFDS way
(``{name}-{split}.tfrecord-{i:05d}-of-{n:05d}``) and writes ``dataset_info.json`` /
``features.json`` through TFDS itself, so plain ``tfds.builder_from_directory`` reads the result.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator
from typing import Any

import numpy as np

from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import SourceError
from oxe_pipeline.io import tfrecord

TFRECORD = "tfrecord"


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
        encoding = feature._encoding_format or "png"  # noqa: SLF001 (TFDS keeps it private)
    np_dtype = np.dtype(feature.np_dtype)  # never `.dtype`: that imports TensorFlow
    dtype = "string" if np_dtype == np.dtype(object) else np_dtype.name
    shape = tuple(feature.shape)
    return {prefix: FeatureSpec(prefix, type(feature).__name__, dtype, shape, encoding)}


def open_source(path: str) -> SourceDataset:
    """Open a TFDS dataset directory (the folder with dataset_info.json).

    Raises SourceError naming what is missing when ``path`` is not such a directory.
    """
    import tensorflow_datasets as tfds

    path = os.fspath(path)
    if not os.path.isdir(path):
        raise SourceError(f"source {path!r} is not a directory")
    missing = [
        f
        for f in ("dataset_info.json", "features.json")
        if not os.path.exists(os.path.join(path, f))
    ]
    if missing:
        hint = ""
        subdirs = sorted(d for d in os.listdir(path) if os.path.isdir(os.path.join(path, d)))
        if subdirs:
            hint = f" (it holds {', '.join(subdirs[:5])}: pass the version folder, e.g. {os.path.join(path, subdirs[-1])})"
        raise SourceError(
            f"source {path!r} is not a TFDS dataset directory: no {' or '.join(missing)}{hint}"
        )
    try:
        builder = tfds.builder_from_directory(path)
        info = builder.info
    except Exception as exc:  # TFDS raises many kinds here
        raise SourceError(f"source {path!r}: TFDS cannot read its metadata: {exc}") from exc
    file_format = info.file_format.value if info.file_format else TFRECORD
    if file_format != TFRECORD:
        raise SourceError(
            f"source {path!r} is stored as {file_format}; only tfrecord sources are supported"
        )
    shards: dict[str, list[ShardRef]] = {}
    for split_name, split in info.splits.items():
        paths = [os.fspath(p) for p in split.filepaths]
        refs = []
        for i, (p, n) in enumerate(zip(paths, split.shard_lengths, strict=True)):
            if not os.path.exists(p):
                raise SourceError(f"source {path!r}, split {split_name!r}: shard {p} is missing")
            refs.append(ShardRef(split_name, i, p, int(n)))
        shards[split_name] = refs
    if not shards:
        raise SourceError(f"source {path!r} declares no splits in dataset_info.json")
    return SourceDataset(path, info.name, str(info.version), info.features, shards, file_format)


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


def _flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for key, value in tree.items():
        path = f"{prefix}/{key}" if prefix else key
        if isinstance(value, dict):
            out.update(_flatten(value, path))
        else:
            out[path] = value
    return out


class EpisodeParser:
    """Turns serialized RLDS episodes into flat numpy dicts without decoding images.

    ``parse(record) -> {"steps": {path: array[T, ...]}, "episode_metadata": {path: value}}``;
    step arrays always have a leading time axis, images are ``bytes`` in an object array.
    """

    def __init__(self, features):
        import tensorflow_datasets as tfds

        self._features = features
        self._parser = features._example_parser_np  # noqa: SLF001 (public np parser has no getter)
        self._step_feature = features["steps"].feature
        self._tensor_decoders: dict[str, Any] = {}
        for path, feat in _flatten_features(self._step_feature).items():
            if isinstance(feat, tfds.features.Tensor) and feat._encoding.value != "none":  # noqa: SLF001
                self._tensor_decoders[path] = feat

    def parse(self, record: bytes) -> dict[str, dict[str, Any]]:
        parsed = self._parser.parse_example(record)
        steps = _flatten(parsed.pop("steps", {}))
        for path, feat in self._tensor_decoders.items():
            steps[path] = np.stack([feat.decode_example_np(v) for v in steps[path]])
        metadata = _flatten(parsed)
        return {"steps": steps, "episode_metadata": metadata}


def _flatten_features(feature, prefix: str = "") -> dict[str, Any]:
    import tensorflow_datasets as tfds

    if isinstance(feature, tfds.features.FeaturesDict):
        out = {}
        for key, sub in feature.items():
            out.update(_flatten_features(sub, f"{prefix}/{key}" if prefix else key))
        return out
    return {prefix: feature}


# ----------------------------------------------------------------------------------- writing


def serialize_episode(features, example: dict[str, Any]) -> bytes:
    """A nested episode dict -> tf.train.Example bytes, deterministically.

    TFDS's ``serialize_example`` leaves the order of the Example's feature map to protobuf,
    which differs between processes; sorting the keys (``deterministic=True``) makes the same
    episode the same bytes in every run, so a resumed conversion equals an uninterrupted one."""
    encoded = features.encode_example(example)
    proto = features._example_serializer.get_tf_example(encoded)  # noqa: SLF001 (no public getter)
    return proto.SerializeToString(deterministic=True)


def shard_filename(name: str, split: str, index: int, num_shards: int) -> str:
    """TFDS default shard name, e.g. ``bridge_dataset-train.tfrecord-00000-of-00002``."""
    return f"{name}-{split}.{TFRECORD}-{index:05d}-of-{num_shards:05d}"


def write_records_atomically(path: str, records) -> int:
    """Write serialized records to ``path`` via a temporary file and a rename.

    In: a path and an iterable of bytes. Out: the file size in bytes. A crash leaves at most a
    ``*.tmp-*`` file, never a partial file under the final name.
    """
    return tfrecord.write_records_atomically(path, records)


def write_dataset_metadata(
    directory: str,
    *,
    name: str,
    version: str,
    features,
    split_shards: dict[str, list[tuple[int, int]]],
    description: str,
    citation: str = "",
    homepage: str | None = None,
) -> None:
    """Write dataset_info.json and features.json for shards already in ``directory``.

    split_shards: split -> [(num_examples, num_bytes) per shard, in shard order].
    """
    import tensorflow_datasets as tfds
    from tensorflow_datasets.core import naming

    identity = tfds.core.DatasetIdentity(
        name=name,
        version=tfds.core.Version(version),
        data_dir=directory,
        module_name="oxe_pipeline",
        release_notes={version: "Standardized by oxe-pipeline."},
    )
    info = tfds.core.DatasetInfo(
        builder=identity,
        description=description,
        features=features,
        citation=citation,
        homepage=homepage,
    )
    split_infos = []
    for split, shards in split_shards.items():
        template = naming.ShardedFileTemplate(
            data_dir=directory, dataset_name=name, split=split, filetype_suffix=TFRECORD
        )
        split_infos.append(
            tfds.core.SplitInfo(
                name=split,
                shard_lengths=[int(n) for n, _ in shards],
                num_bytes=int(sum(b for _, b in shards)),
                filename_template=template,
            )
        )
    info.set_splits(tfds.core.SplitDict(split_infos))
    info.set_file_format(TFRECORD)
    info.write_to_directory(directory)


def read_conversion(dataset_dir: str) -> dict[str, Any]:
    """The ``oxe_conversion.json`` record of a standardized dataset ({} when it has none)."""
    path = os.path.join(dataset_dir, schema.CONVERSION_FILE)
    return files.read_json(path) if os.path.exists(path) else {}
