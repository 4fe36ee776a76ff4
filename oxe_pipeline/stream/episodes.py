"""Per-dataset stages, images still encoded: random access to a standardized dataset's episodes
(``EpisodeIndex``) and the trajectory transforms that turn each episode into frames
(``DatasetFrames``)."""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np

from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.io import rlds, tfrecord
from oxe_pipeline.stream import trajectory
from oxe_pipeline.stream.manifest import StreamSettings


class EpisodeIndex:
    """Random access to the episodes of one standardized dataset's train or validation part.

    role "train" / "val": the dataset's val split when it has one; otherwise a fixed
    ``holdout_fraction`` of its train episodes (chosen by a hash of the episode index) is the
    validation part and is left out of training."""

    def __init__(self, path: str, role: str, settings: StreamSettings):
        source = rlds.open_source(path)
        self.path = path
        self.parser = rlds.EpisodeParser(source.features)
        split = settings.train_split if settings.train_split in source.shards else source.splits[0]
        has_val = settings.val_split in source.shards and settings.val_split != split
        if role == "val" and has_val:
            split = settings.val_split
        record_index = rlds.read_record_index(path)
        entries = []
        for shard in source.shards[split]:
            for off, length in rlds.shard_records(shard.path, record_index):
                entries.append((shard.path, off, length))
        if not has_val:
            held = [i for i in range(len(entries)) if _held_out(i, settings.holdout_fraction)]
            if not held and len(entries) >= 2:
                held = [len(entries) - 1]
            keep = set(held) if role == "val" else set(range(len(entries))) - set(held)
            entries = [e for i, e in enumerate(entries) if i in keep]
        self.split = split
        self.entries = entries
        self._files: dict[str, Any] = {}
        if not entries:
            raise OxeError(f"{path}: no {role} episodes (split {split})")

    def __len__(self) -> int:
        return len(self.entries)

    def read(self, i: int) -> dict[str, dict[str, Any]]:
        """Episode ``i`` of this part, parsed (images still encoded): one ranged read of its
        record on an object store, a seek in a file kept open locally."""
        path, off, length = self.entries[i]
        if files.is_url(path):
            return self.parser.parse(tfrecord.read_record_range(path, off, length, index=i))
        f = self._files.get(path)
        if f is None:
            f = self._files[path] = open(path, "rb")  # noqa: SIM115 (kept open for random access)
        return self.parser.parse(tfrecord.read_record_at(f, off, length, path=path, index=i))

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()


def _held_out(index: int, fraction: float) -> bool:
    return (zlib.crc32(str(index).encode()) % 10_000) < fraction * 10_000


# ------------------------------------------------------------------------- trajectory stage


class DatasetFrames:
    """The endless frames of one dataset: each epoch visits its episodes in a new seeded order
    and turns each into frames with the trajectory transforms."""

    def __init__(
        self,
        index: EpisodeIndex,
        meta: dict[str, Any],
        dataset_id: int,
        settings: StreamSettings,
        action_dim: int,
        proprio_dim: int,
        seed: int,
    ):
        self.index = index
        self.meta = meta
        self.id = dataset_id
        self.s = settings
        self.action_dim = action_dim
        self.proprio_dim = proprio_dim
        self.rng = np.random.default_rng([seed, dataset_id, 7])
        self.epoch = 0
        self._order: list[int] = []
        self._pending: list[dict] = []
        st = meta["statistics"]
        self.action_stats, self.proprio_stats = st["action"], st["proprio"]

    def next(self) -> dict[str, Any]:
        while not self._pending:
            if not self._order:
                self._order = list(self.rng.permutation(len(self.index)))
                self.epoch += 1
            episode = self.index.read(int(self._order.pop()))
            self._pending = self.frames_of(episode)
            self._pending.reverse()
        return self._pending.pop()

    def frames_of(self, episode: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
        """One standardized episode -> its frames (see module docstring)."""
        s, rng = self.s, self.rng
        steps, meta = episode["steps"], episode["episode_metadata"]
        length = len(steps["action"])
        action = trajectory.normalize(
            steps["action"], self.action_stats, s.normalization, self.action_stats.get("mask")
        )
        proprio = trajectory.normalize(
            steps[schema.PROPRIO_KEY],
            self.proprio_stats,
            s.normalization,
            self.proprio_stats.get("mask"),
        )
        action = _pad_last(action, self.action_dim)
        proprio = _pad_last(proprio, self.proprio_dim)
        action_valid = np.zeros(self.action_dim, bool)
        action_valid[: steps["action"].shape[1]] = True
        language = steps[schema.LANGUAGE_KEY]
        has_language = bool(meta.get(schema.HAS_LANGUAGE_PATH, any(language)))
        has = {  # a camera the manifest's image_sizes leave out is not streamed
            r: bool(meta.get(schema.image_flag_path(r), False)) and r in s.image_sizes
            for r in schema.STREAMED_CAMERA_ROLES
        }
        images = {
            r: steps.get(schema.observation_image_key(r)) for r in schema.STREAMED_CAMERA_ROLES
        }

        goals = (
            trajectory.uniform_goal_indices(length, rng)
            if s.goal_relabeling == "uniform"
            else np.full(length, length - 1)
        )
        texts = [schema.as_text(x) for x in language]
        step_has_language = np.array([has_language and bool(x) for x in texts], bool)
        use_goal, use_lang = trajectory.task_choice(
            length, step_has_language, rng, s.keep_both_tasks
        )
        hist, pad = trajectory.history_indices(length, s.window)
        chunks, chunk_mask = trajectory.action_chunks(action, hist, s.action_horizon)
        chunk_mask &= action_valid
        out = []
        for t in trajectory.subsample_steps(length, s.max_frames_per_episode, rng):
            text = texts[t]
            out.append(
                {
                    "dataset": self.id,
                    "t": int(t),
                    "goal_index": int(goals[t]),
                    "obs": {
                        r: [
                            images[r][i] if p else None
                            for i, p in zip(hist[t], pad[t], strict=True)
                        ]
                        if has[r]
                        else None
                        for r in schema.STREAMED_CAMERA_ROLES
                    },
                    "goal": {
                        r: images[r][goals[t]] if has[r] and use_goal[t] else None
                        for r in schema.STREAMED_CAMERA_ROLES
                    },
                    "timestep_pad_mask": pad[t],
                    "proprio": np.where(pad[t][:, None], proprio[hist[t]], 0.0).astype(np.float32),
                    "action": chunks[t],
                    "action_pad_mask": chunk_mask[t],
                    "language": text if use_lang[t] else "",
                    "use_goal": bool(use_goal[t]),
                    "use_lang": bool(use_lang[t]),
                }
            )
        return out


def _pad_last(x: np.ndarray, dim: int) -> np.ndarray:
    if x.shape[-1] == dim:
        return x
    out = np.zeros((*x.shape[:-1], dim), np.float32)
    out[..., : x.shape[-1]] = x
    return out
