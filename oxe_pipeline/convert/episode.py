"""One raw RLDS episode -> one standard episode (serialized), for a (standardizer, source).

``EpisodeConverter`` is what each Beam worker holds; ``source_episode_id`` names an episode the
way its source does, so reports and outputs point back to it.
"""

from __future__ import annotations

import functools
from typing import Any

from oxe_pipeline.convert.options import ConvertOptions
from oxe_pipeline.core import schema
from oxe_pipeline.core.errors import EpisodeError
from oxe_pipeline.io import image_codec, rlds
from standardizers.expr import episode_field
from standardizers.spec import Standardizer


def source_episode_id(metadata: dict[str, Any], split: str, index: int) -> str:
    """The source's own id of an episode: ``file_path#episode_id`` where the source has them
    (either episode layout: ``episode_metadata/file_path`` of an RLDS-template dataset,
    language_table's top-level ``episode_id``), else its ``episode_index``, else ``split/index``."""

    def text(v):
        return schema.as_text(v, "replace")

    found = [episode_field(k, metadata) for k in ("file_path", "episode_id")]
    parts = [text(metadata[path]) for path in found if path is not None]
    if not parts and episode_field("episode_index", metadata) is not None:
        parts = [text(metadata[episode_field("episode_index", metadata)])]
    return "#".join(parts) if parts else f"{split}/{index}"


class EpisodeFiltered(Exception):
    """An episode the standardizer's ``keep_episode_if`` leaves out: counted, listed, not an
    error. Carries {dataset, split, episode, field}."""

    def __init__(self, where: dict[str, str]):
        super().__init__(where)
        self.where = where


class EpisodeConverter:
    """Raw serialized episode -> standard serialized episode, for one (standardizer, source).

    Picklable: it holds the configuration, the source's parse plan and the standard schema's
    write plan (``rlds.EpisodeParser`` / ``rlds.EpisodeSerializer``), so a Beam worker reads
    and writes records without building TFDS features (TFDS is imported there only for a record
    the direct reader or writer does not take). ``source_features``: the source's FeaturesDict
    (from ``rlds.open_source``); without it ``setup`` opens the source.
    """

    def __init__(
        self,
        std: Standardizer,
        source_path: str,
        source_name: str,
        layout: schema.StandardLayout,
        options: ConvertOptions,
        source_features=None,
    ):
        self.std = std
        self.source_path = source_path
        self.source_name = source_name
        self.layout = layout
        self.options = options
        self._parser = None
        self._serializer = None
        if source_features is not None:
            self._plan(source_features)

    def _plan(self, source_features) -> None:
        self._parser = rlds.EpisodeParser(source_features, self.source_path)
        self._serializer = rlds.EpisodeSerializer(
            schema.standard_features(self.layout),
            functools.partial(schema.standard_features, self.layout),
        )

    def setup(self) -> None:
        """Plan the source parser and the standard writer, unless done (once per worker)."""
        if self._parser is None:
            self._plan(rlds.open_source(self.source_path).features)

    def convert(self, record: bytes, split: str, index: int) -> tuple[bytes, dict[str, Any]]:
        """One serialized raw episode -> (serialized standard episode, its standardized arrays
        as ``Standardizer.standardize`` returns them).

        Raises EpisodeError naming the dataset, split, episode and field."""
        self.setup()
        raw = self._parser.parse(record)
        episode_id = source_episode_id(raw["episode_metadata"], split, index)
        label = f"{index} ({episode_id})"
        keep = self.std.keep_episode_if
        if keep and not self._kept(raw["episode_metadata"], split, label):
            raise EpisodeFiltered(
                {"dataset": self.std.name, "split": split, "episode": label, "field": keep}
            )
        std = self.std.standardize(
            raw,
            split=split,
            episode_id=label,
            align_gripper=self.options.align_gripper,
            include_secondary=self.options.include_secondary,
        )
        steps: dict[str, Any] = {
            schema.ACTION_KEY: std["action"],
            schema.LANGUAGE_KEY: std["language"],
            "is_first": std["is_first"],
            "is_last": std["is_last"],
            "is_terminal": std["is_terminal"],
            "reward": std["reward"],
            "discount": std["discount"],
        }
        observation: dict[str, Any] = {"proprio": std["proprio"]}
        metadata: dict[str, Any] = {}
        for role in self.layout.cameras:
            frames = std["images"].get(role)
            metadata[schema.image_flag_key(role)] = frames is not None
            observation[schema.image_key(role)] = self._camera_frames(
                role, frames, len(std["action"]), split, label
            )
        steps["observation"] = observation
        metadata.update(
            {
                "has_language": std["has_language"],
                "source_dataset": self.source_name,
                "source_split": split,
                "source_episode": episode_id,
                "source_index": index,
                "standardizer": self.std.name,
                "standardizer_version": self.std.version,
                "action_encoding": self.std.action.encoding,
            }
        )
        example = {"steps": steps, "episode_metadata": metadata}
        return self._serializer.serialize(example), std

    def _kept(self, metadata: dict[str, Any], split: str, label: str) -> bool:
        """The value of the standardizer's ``keep_episode_if`` field, found in either episode
        layout (top-level ``success`` or ``episode_metadata/success``)."""
        path = episode_field(self.std.keep_episode_if, metadata)
        if path is None:  # validate_source checks the features; this is a record without it
            raise EpisodeError(
                "the episode has no value for the standardizer's episode filter",
                dataset=self.std.name,
                split=split,
                episode=label,
                field=self.std.keep_episode_if,
            )
        return bool(metadata[path])

    def _camera_frames(self, role: str, frames: Any, n: int, split: str, label: str) -> list[bytes]:
        """A camera's frames as JPEGs of the layout's size for that role (``n`` black frames
        when the episode has none); a frame that does not decode raises EpisodeError."""
        size = self.layout.image_sizes[role]
        if frames is None:
            return [image_codec.blank_jpeg(size)] * n
        out = []
        for t, frame in enumerate(frames):
            try:
                out.append(image_codec.standardize_frame(frame, size))
            except image_codec.ImageDecodeError as exc:
                raise EpisodeError(
                    f"image at step {t} does not decode: {exc}",
                    dataset=self.std.name,
                    split=split,
                    episode=label,
                    field=getattr(self.std.cameras, role),
                ) from None
        return out
