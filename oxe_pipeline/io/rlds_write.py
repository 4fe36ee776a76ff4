"""Writing RLDS datasets in TFDS layout: episodes serialized deterministically, shards written
all-or-nothing, the TFDS metadata files.

The writer puts examples in shards in the order given (no hashing), names them the TFDS way
(``{name}-{split}.tfrecord-{i:05d}-of-{n:05d}``) and writes ``dataset_info.json`` /
``features.json`` through TFDS itself, so plain ``tfds.builder_from_directory`` reads the result.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from typing import Any

from oxe_pipeline.core import files
from oxe_pipeline.io import example_plan, example_proto, tfrecord

TFRECORD = "tfrecord"


def flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    """A nested dict -> {"a/b": leaf}: its leaves keyed by their ``/``-joined paths."""
    out = {}
    for key, value in tree.items():
        path = f"{prefix}/{key}" if prefix else key
        if isinstance(value, dict):
            out.update(flatten(value, path))
        else:
            out[path] = value
    return out


def serialize_episode(features, example: dict[str, Any]) -> bytes:
    """A nested episode dict -> tf.train.Example bytes, deterministically, through TFDS (the
    reference ``EpisodeSerializer`` equals byte for byte).

    TFDS's ``serialize_example`` leaves the order of the Example's feature map to protobuf,
    which differs between processes; sorting the keys (``deterministic=True``) makes the same
    episode the same bytes in every run, so a resumed conversion equals an uninterrupted one."""
    encoded = features.encode_example(example)
    proto = features._example_serializer.get_tf_example(encoded)  # no public getter
    return proto.SerializeToString(deterministic=True)


class EpisodeSerializer:
    """``serialize_episode`` for one FeaturesDict, written straight to the wire: the same bytes
    without TFDS's per-step encoding. Picklable without the features when ``make_features``
    (a picklable callable) can rebuild them for an example the direct writer does not take."""

    def __init__(self, features, make_features=None):
        self._features = features
        self._make_features = make_features
        self._plan = example_plan.write_plan(features)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        if self._make_features is not None:
            state["_features"] = None
        return state

    def serialize(self, example: dict[str, Any]) -> bytes:
        if self._plan is not None:
            try:
                return example_plan.write_fields(self._plan, flatten(example))
            except example_proto.ProtoError:
                pass  # TFDS encodes it (an unencoded image), or says what does not fit
        if self._features is None:
            self._features = self._make_features()
        return serialize_episode(self._features, example)


def shard_filename(name: str, split: str, index: int, num_shards: int) -> str:
    """TFDS default shard name, e.g. ``bridge_dataset-train.tfrecord-00000-of-00002``."""
    return f"{name}-{split}.{TFRECORD}-{index:05d}-of-{num_shards:05d}"


def write_records_atomically(path: str, records) -> int:
    """Write serialized records to ``path`` via a temporary file and a rename.

    In: a path and an iterable of bytes. Out: the file size in bytes. A crash leaves at most a
    ``*.tmp-*`` file, never a partial file under the final name.
    """
    return tfrecord.write_records_atomically(path, records)


def write_shard(path: str, records) -> tfrecord.ShardFile:
    """Write one output shard all-or-nothing; out: its size, sha256 and record offsets."""
    return tfrecord.write_shard(path, records)


def write_dataset_metadata(directory: str, **metadata) -> None:
    """Write dataset_info.json and features.json for shards already in ``directory`` (a local
    folder, or a URL: written locally by TFDS, then uploaded as whole objects).

    metadata: name, version, features, split_shards (split -> [(num_examples, num_bytes) per
    shard, in shard order]), description, and optionally citation, homepage.
    """
    if not files.is_url(directory):
        _write_info(directory, **metadata)
        return
    local = tempfile.mkdtemp(prefix="oxe-metadata-")
    try:
        _write_info(local, **metadata)
        for name in sorted(os.listdir(local)):
            files.copy(os.path.join(local, name), files.join(directory, name))
    finally:
        shutil.rmtree(local, ignore_errors=True)


def _write_info(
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
    """TFDS writes the metadata files of a dataset into a local ``directory``."""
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
