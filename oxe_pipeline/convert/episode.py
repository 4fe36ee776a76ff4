"""One raw RLDS episode -> one standard episode (serialized), for a (standardizer, source).

``EpisodeConverter`` is what each Beam worker holds; ``source_episode_id`` names an episode the
way its source does, so reports and outputs point back to it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from oxe_pipeline.core import schema
from oxe_pipeline.core.errors import EpisodeError
from oxe_pipeline.io import image_codec, rlds
from standardizers.spec import Standardizer

if TYPE_CHECKING:
    from oxe_pipeline.convert import ConvertOptions


def source_episode_id(metadata: dict[str, Any], split: str, index: int) -> str:
    """The source's own id of an episode: ``file_path#episode_id`` where the source has them,
    else ``split/index``."""

    def text(v):
        return schema.as_text(v, "replace")

    parts = [
        text(metadata[k])
        for k in ("episode_metadata/file_path", "episode_metadata/episode_id")
        if k in metadata
    ]
    if not parts:
        for key in ("episode_metadata/episode_id", "episode_metadata/episode_index"):
            if key in metadata:
                parts = [text(metadata[key])]
    return "#".join(parts) if parts else f"{split}/{index}"


class EpisodeFiltered(Exception):
    """An episode the standardizer's ``keep_episode_if`` leaves out: counted, listed, not an
    error. Carries {dataset, split, episode, field}."""

    def __init__(self, where: dict[str, str]):
        super().__init__(where)
        self.where = where


class EpisodeConverter:
    """Raw serialized episode -> standard serialized episode, for one (standardizer, source).

    Holds only plain, picklable configuration; the TFDS feature objects are built in ``setup``
    on each Beam worker.
    """

    def __init__(
        self,
        std: Standardizer,
        source_path: str,
        source_name: str,
        layout: schema.StandardLayout,
        options: ConvertOptions,
    ):
        self.std = std
        self.source_path = source_path
        self.source_name = source_name
        self.layout = layout
        self.options = options
        self._parser = None
        self._features = None

    def setup(self) -> None:
        if self._parser is None:
            source = rlds.open_source(self.source_path)
            self._parser = rlds.EpisodeParser(source.features)
            self._features = schema.standard_features(self.layout)

    def convert(self, record: bytes, split: str, index: int) -> tuple[bytes, dict[str, Any]]:
        """One serialized raw episode -> (serialized standard episode, its standardized arrays
        as ``Standardizer.standardize`` returns them).

        Raises EpisodeError naming the dataset, split, episode and field."""
        self.setup()
        raw = self._parser.parse(record)
        episode_id = source_episode_id(raw["episode_metadata"], split, index)
        label = f"{index} ({episode_id})"
        keep = self.std.keep_episode_if
        if keep and not bool(raw["episode_metadata"].get(keep, True)):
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
            "action": std["action"],
            "language_instruction": std["language"],
            "is_first": std["is_first"],
            "is_last": std["is_last"],
            "is_terminal": std["is_terminal"],
            "reward": std["reward"],
            "discount": std["discount"],
        }
        n = len(std["action"])
        observation = {"proprio": std["proprio"]}
        metadata = {}
        for role in self.layout.cameras:
            size = self.layout.image_sizes[role]
            frames = std["images"].get(role)
            key = schema.image_key(role)
            metadata[schema.image_flag_key(role)] = frames is not None
            if frames is None:
                observation[key] = [image_codec.blank_jpeg(size)] * n
                continue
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
            observation[key] = out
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
        return rlds.serialize_episode(self._features, example), std
