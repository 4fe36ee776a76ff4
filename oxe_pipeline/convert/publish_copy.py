"""`oxe publish PATH`: make a dataset copied into a bucket with ordinary tools (gsutil, `aws s3
cp`, fsspec) readable. A conversion into a bucket writes the commit marker
(``schema.COMMIT_FILE``) last, and readers treat a prefix without it as absent; a copy made
outside the project has none. ``publish_copied`` checks the copy against the dataset's own
records (every shard's SHA-256 in ``oxe_conversion.json``, each shard's size in the record
index, the metadata present) and only then writes the marker."""

from __future__ import annotations

import time
from typing import Any

from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import OutputError

CONVERSION_FILE, RECORD_INDEX = schema.CONVERSION_FILE, schema.RECORD_INDEX_FILE
REQUIRED = ("dataset_info.json", "features.json", "dataset_statistics.json", CONVERSION_FILE)


def check_copy(path: str) -> list[str]:
    """Every object of the standardized dataset at ``path`` checked against its conversion
    record -> the published objects' names. Raises OutputError naming the first object that
    is missing or differs."""
    names = set(files.listdir(path))
    for name in REQUIRED:
        if name not in names:
            raise OutputError(f"{path}: {name} is missing; not a complete standardized dataset")
    conversion = files.read_json(files.join(path, CONVERSION_FILE))
    shards: dict[str, str] = conversion.get("shards") or {}
    if not shards:
        raise OutputError(f"{path}: {CONVERSION_FILE} lists no shards to check the copy against")
    index = files.read_json(files.join(path, RECORD_INDEX)) if RECORD_INDEX in names else {}
    for shard, digest in sorted(shards.items()):
        where = files.join(path, shard)
        if shard not in names:
            raise OutputError(f"{where}: missing (its conversion wrote it; the copy has not)")
        entry = index.get(shard)
        if entry and int(entry["num_bytes"]) != files.size(where):
            raise OutputError(
                f"{where}: {files.size(where)} bytes, not the {entry['num_bytes']} its record "
                "index says (a partial copy); copy it again"
            )
        if files.file_sha256(where) != digest:
            raise OutputError(
                f"{where}: SHA-256 differs from the one in {CONVERSION_FILE} (a broken or "
                "partial copy); copy it again"
            )
    return sorted(names - {schema.COMMIT_FILE})


def publish_copied(path: str) -> dict[str, Any]:
    """Check the copied dataset at ``path`` (``check_copy``) and write its commit marker ->
    {"path", "objects", "already"}. A local dataset needs no marker (it is published by a
    rename): it is checked and left as it is."""
    path = files.absolute(path)
    marker = files.join(path, schema.COMMIT_FILE)
    objects = check_copy(path)
    if not files.is_url(path):
        return {"path": path, "objects": objects, "already": True}
    already = files.exists(marker)
    if not already:
        files.write_json_atomically(
            marker,
            {
                "published": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "objects": objects,
                "by": "oxe publish (a copy checked against oxe_conversion.json)",
            },
        )
    return {"path": path, "objects": objects, "already": already}
