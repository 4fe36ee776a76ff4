"""What a conversion is asked for and what it decides up front: the options, the output layout
they give for a source, and the run fingerprint (the hash of everything that decides the bytes)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import SourceError
from oxe_pipeline.io import image_codec, rlds
from standardizers.spec import Standardizer


@dataclasses.dataclass(frozen=True)
class ConvertOptions:
    """How to convert. image_size / wrist_size: (h, w) targets (defaults: 256x256 / 128x128);
    keep_image_size: keep each mapped camera's source size; align_gripper=False keeps the raw
    gripper value (a debugging option); include_secondary: also write a mapped secondary camera;
    on_bad_episode: "fail" or "skip" (skipped episodes are
    reported in bad_episodes.json and counted); episode_filter=False keeps the episodes a
    standardizer's ``keep_episode_if`` would leave out (e.g. kuka's failed grasps); workers > 1:
    convert on that many processes of this machine (``local_workers``; the same bytes)."""

    image_size: tuple[int, int] | None = None
    wrist_size: tuple[int, int] | None = None
    keep_image_size: bool = False
    include_secondary: bool = False
    max_episodes: int | None = None
    episodes_per_shard: int = 256
    overwrite: bool = False
    align_gripper: bool = True
    on_bad_episode: str = "fail"
    episode_filter: bool = True
    runner: str = "DirectRunner"
    pipeline_args: tuple[str, ...] = ()
    progress: bool = True
    workers: int = 1

    def output_affecting(self) -> dict[str, Any]:
        """The options that change the bytes written (part of the run's fingerprint)."""
        return {
            "image_size": self.image_size,
            "wrist_size": self.wrist_size,
            "keep_image_size": self.keep_image_size,
            "include_secondary": self.include_secondary,
            "max_episodes": self.max_episodes,
            "episodes_per_shard": self.episodes_per_shard,
            "align_gripper": self.align_gripper,
            "on_bad_episode": self.on_bad_episode,
            "episode_filter": self.episode_filter,
        }


def output_layout(
    std: Standardizer, source: rlds.SourceDataset, options: ConvertOptions
) -> schema.StandardLayout:
    """Image sizes per role and proprio dim of the output, from the options and the source."""
    step_specs = source.step_specs()
    sizes = {}
    for role in std.camera_roles(options.include_secondary):
        key = getattr(std.cameras, role)
        size = schema.DEFAULT_IMAGE_SIZES[role]
        if role in ("primary", "secondary") and options.image_size:
            size = tuple(options.image_size)
        if role == "wrist" and options.wrist_size:
            size = tuple(options.wrist_size)
        if options.keep_image_size and key is not None:
            shape = step_specs[key].shape
            size = (int(shape[0]), int(shape[1]))
        sizes[role] = size
    proprio_dim = std.proprio_dim(step_specs, source.episode_specs())
    if proprio_dim is None:  # partial spec (unknown shape): read it off the first episode
        proprio_dim = _peek_proprio_dim(std, source)
    return schema.StandardLayout(sizes, int(proprio_dim), std.action.encoding)


def _peek_proprio_dim(std: Standardizer, source: rlds.SourceDataset) -> int:
    for split in source.splits:
        for episode in rlds.iter_episodes(source, split, limit=1):
            return std.standardize(episode)["proprio"].shape[1]
    raise SourceError(f"source {source.path} holds no episode to read the proprio size from")


def run_fingerprint(
    std: Standardizer,
    source: rlds.SourceDataset,
    layout: schema.StandardLayout,
    options: ConvertOptions,
) -> str:
    """A hash of everything that decides the output bytes: the standardizer's declaration, the
    layout, the output-affecting options, the source's metadata and shard sizes, and the image
    codec's recipe (a staging folder of another recipe is not resumed into)."""
    source_meta = {}
    for name in ("dataset_info.json", "features.json"):
        source_meta[name] = files.file_sha256(files.join(source.path, name))
    shards = {
        split: [(files.basename(s.path), files.size(s.path)) for s in refs]
        for split, refs in source.shards.items()
    }
    payload = {
        "standardizer": repr(std),
        "layout": dataclasses.asdict(layout),
        "options": options.output_affecting(),
        "source": source_meta,
        "shards": shards,
        "schema": schema.SCHEMA_VERSION,
        "codec": image_codec.CODEC_VERSION,  # how re-encoded frames are made (their bytes)
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[
        :16
    ]
