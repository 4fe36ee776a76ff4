"""Per-dataset stages, images still encoded: random access to a standardized dataset's episodes
(``EpisodeIndex``, reading through a bounded LRU of open shard files, ``OpenFiles``) and the
trajectory transforms that turn each episode into frames (``DatasetFrames``).

Every frame carries its *reference* ``ref = (dataset id, episode index, t, goal index, task)``
(task: bit 0 keeps the goal image, bit 1 the language): everything random that made it. The
stream's saved state holds references, never image bytes; ``DatasetFrames.rebuild`` turns them
back into the same frames from one read of their episode.
"""

from __future__ import annotations

import collections
import threading
import zlib
from typing import Any

import numpy as np

from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.io import rlds, tfrecord
from oxe_pipeline.stream import qa_masks, trajectory
from oxe_pipeline.stream.manifest import StreamSettings
from oxe_pipeline.stream.reads import EpisodeReads


class NoEpisodesError(OxeError):
    """A dataset has no episodes in the part asked for (e.g. no held-out episodes)."""


OPEN_FILES = 32  # shard files a stream keeps open at most (all its datasets together)


class OpenFiles:
    """An LRU of open local shard files: reading a record opens its shard when it is not open,
    closing the least recently used one beyond ``limit``, so a mixture of thousands of shards
    holds at most ``limit`` descriptors. Shared by a stream's indexes; thread-safe."""

    def __init__(self, limit: int = OPEN_FILES):
        self.limit = max(1, int(limit))
        self.opened = 0  # files opened so far (a shard evicted and read again counts twice)
        self._files: collections.OrderedDict[str, Any] = collections.OrderedDict()
        self._lock = threading.Lock()

    def read_record(self, path: str, offset: int, length: int, index: int = -1) -> bytes:
        with self._lock:
            f = self._files.get(path)
            if f is None:
                while len(self._files) >= self.limit:  # close first: never over the limit
                    self._files.popitem(last=False)[1].close()
                f = self._files[path] = open(path, "rb")  # kept open, LRU-closed
                self.opened += 1
            else:
                self._files.move_to_end(path)
            return tfrecord.read_record_at(f, offset, length, path=path, index=index)

    def __len__(self) -> int:
        return len(self._files)

    def close(self) -> None:
        with self._lock:
            for f in self._files.values():
                f.close()
            self._files.clear()


class EpisodeIndex:
    """Random access to the episodes of one standardized dataset's train or validation part.

    role "train" / "val": the dataset's val split when it has one; otherwise a fixed
    ``holdout_fraction`` of its train episodes (chosen by a hash of the episode index) is the
    validation part and is left out of training. qa: the manifest entry's QA masks (episodes
    left out of training, idle steps trimmed; ``qa_masks``). Record offsets come from the dataset's record
    index when it has one (no shard is opened at start-up). open_files: the LRU of open shards
    to read through (a stream shares one across its datasets); without it, one of its own."""

    def __init__(
        self,
        path: str,
        role: str,
        settings: StreamSettings,
        open_files: OpenFiles | None = None,
        qa: dict[str, Any] | None = None,
    ):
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
        else:
            keep = set(range(len(entries)))
        if role == "train":  # QA masks leave the held-out part whole
            keep -= qa_masks.excluded_indices({"qa": qa}, split)
        self.role, self.split = role, split
        self.trim = qa_masks.trim_ranges({"qa": qa}, split) if role == "train" else {}
        self.positions = [i for i in range(len(entries)) if i in keep]  # index in the split
        self.entries = [entries[i] for i in self.positions]
        self._own_files = open_files is None
        self.files = OpenFiles(16) if open_files is None else open_files
        if not entries:
            raise NoEpisodesError(f"{path}: no {role} episodes (split {split})")

    def __len__(self) -> int:
        return len(self.entries)

    def record_bytes(self, i: int) -> int:
        """The bytes of episode ``i``'s record."""
        return self.entries[i][2]

    @property
    def remote(self) -> bool:
        """Whether this dataset is in an object store."""
        return files.is_url(self.path)

    def read(self, i: int) -> dict[str, dict[str, Any]]:
        """Episode ``i`` of this part, parsed (images still encoded): one ranged read of its
        record on an object store, a seek in an LRU-kept open file locally."""
        path, off, length = self.entries[i]
        if files.is_url(path):
            return self.parser.parse(tfrecord.read_record_range(path, off, length, index=i))
        return self.parser.parse(self.files.read_record(path, off, length, index=i))

    def close(self) -> None:
        if self._own_files:
            self.files.close()


def _held_out(index: int, fraction: float) -> bool:
    return (zlib.crc32(str(index).encode()) % 10_000) < fraction * 10_000


# ------------------------------------------------------------------------- trajectory stage

GOAL, LANG = 1, 2  # the task bits of a frame reference


class DatasetFrames:
    """The endless frames of one dataset: each epoch visits its episodes in a new seeded order
    and turns each into frames with the trajectory transforms.

    Its position is small: the generator's state, the state it drew this epoch's order from and
    how far into the order it is, and the references of the current episode's frames with how
    many are handed out (``snapshot``); ``restore`` puts a saved one back."""

    def __init__(
        self,
        index: EpisodeIndex,
        meta: dict[str, Any],
        dataset_id: int,
        settings: StreamSettings,
        action_dim: int,
        proprio_dim: int,
        seed: int,
        reads: EpisodeReads | None = None,
    ):
        self.index = index
        # reads ahead of the epoch's order (object stores); without, each episode when needed
        self.reads = reads or EpisodeReads(index.read, index.record_bytes, False, None, 0, 0)
        self.meta = meta
        self.id = dataset_id
        self.s = settings
        self.action_dim = action_dim
        self.proprio_dim = proprio_dim
        self.rng = np.random.default_rng([seed, dataset_id, 7])
        self.epoch = 0
        self._order: np.ndarray | None = None  # this epoch's episode order, used from the end
        self._order_state: dict | None = None  # the generator's state it was drawn from
        self._order_used = 0
        self._episode: int | None = None  # the episode being handed out
        self._refs: tuple = ()  # (t, goal index, task) of its frames, in order
        self._frames: list | None = []  # those frames (None: restored, rebuilt when needed)
        self._pos = 0  # frames of it handed out
        st = meta["statistics"]
        self.action_stats, self.proprio_stats = st["action"], st["proprio"]

    def next(self) -> dict[str, Any]:
        while self._pos >= len(self._refs):
            if self._order is None or self._order_used == len(self._order):
                self._order_state = self.rng.bit_generator.state
                self._order = self.rng.permutation(len(self.index))
                self._order_used = 0
                self.epoch += 1
            left = len(self._order) - self._order_used  # the order is used from its end
            episode = int(self._order[left - 1])
            self._order_used += 1
            upcoming = self._order[max(0, left - 1 - self.reads.limit) : left - 1][::-1]
            self._frames = self.frames_of(self.reads.get(episode, upcoming.tolist()), episode)
            self._episode, self._pos = episode, 0
            self._refs = tuple(f["ref"][2:] for f in self._frames)
        if self._frames is None:
            self._frames = self.rebuild(self._episode, self._refs)
        frame, self._frames[self._pos] = self._frames[self._pos], None
        self._pos += 1
        return frame

    def snapshot(self) -> tuple:
        """This dataset's position, cheaply (nothing copied but the generator's state)."""
        return (
            self.rng.bit_generator.state,
            self._order_state,
            self.epoch,
            self._order_used,
            self._episode,
            self._refs,
            self._pos,
        )

    def restore(self, rng_state: dict, order_state, epoch: int, order_used: int, episode, pending):
        """Put a saved position back: the epoch's order is drawn again from its saved state;
        the ``pending`` references (t, goal, task) of ``episode`` are rebuilt when first needed
        (or set with ``set_pending_frames``)."""
        self.reads.drop()
        if order_state is not None:
            self.rng.bit_generator.state = order_state
            self._order = self.rng.permutation(len(self.index))
        self._order_state = order_state
        self.rng.bit_generator.state = rng_state
        self.epoch, self._order_used = int(epoch), int(order_used)
        self._episode = None if episode is None else int(episode)
        self._refs = tuple(tuple(int(v) for v in r) for r in pending)
        self._frames, self._pos = (None if self._refs else []), 0

    def set_pending_frames(self, frames: list[dict[str, Any]]) -> None:
        self._frames = list(frames)

    def rebuild(self, episode: int, refs) -> list[dict[str, Any]]:
        """The frames of ``episode`` with references ``refs`` [(t, goal index, task)], exactly
        as they were made, from one read of the episode (no generator is touched)."""
        prep = self._prepare(self.index.read(episode), episode)
        return [
            self._frame(prep, episode, t, g, bool(k & GOAL), bool(k & LANG)) for t, g, k in refs
        ]

    def frames_of(
        self, episode: dict[str, dict[str, Any]], index: int = -1
    ) -> list[dict[str, Any]]:
        """One standardized episode (number ``index`` of its EpisodeIndex) -> its frames, with
        the random goal, task and step choices drawn from this dataset's generator."""
        s, rng = self.s, self.rng
        prep = self._prepare(episode, index)
        length = prep["length"]
        goals = (
            trajectory.uniform_goal_indices(length, rng)
            if s.goal_relabeling == "uniform"
            else np.full(length, length - 1)
        )
        use_goal, use_lang = trajectory.task_choice(
            length, prep["step_has_language"], rng, s.keep_both_tasks
        )
        return [
            self._frame(prep, index, int(t), int(goals[t]), bool(use_goal[t]), bool(use_lang[t]))
            for t in trajectory.subsample_steps(length, s.max_frames_per_episode, rng)
        ]

    def _prepare(self, episode: dict[str, dict[str, Any]], index: int = -1) -> dict[str, Any]:
        """What every frame of episode ``index`` is cut from (deterministic, no generator); its
        idle steps are dropped first when the QA masks say so."""
        s = self.s
        steps, meta = episode["steps"], episode["episode_metadata"]
        ranges = self.index.trim.get(self.index.positions[index]) if index >= 0 else None
        if ranges:
            steps = qa_masks.trim_steps(steps, ranges)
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
        texts = [schema.as_text(x) for x in language]
        hist, pad = trajectory.history_indices(length, s.window)
        chunks, chunk_mask = trajectory.action_chunks(action, hist, s.action_horizon)
        chunk_mask &= action_valid
        return {
            "length": length,
            "texts": texts,
            "step_has_language": np.array([has_language and bool(x) for x in texts], bool),
            "has": {  # a camera the manifest's image_sizes leave out is not streamed
                r: bool(meta.get(schema.image_flag_path(r), False)) and r in s.image_sizes
                for r in schema.STREAMED_CAMERA_ROLES
            },
            "images": {
                r: steps.get(schema.observation_image_key(r)) for r in schema.STREAMED_CAMERA_ROLES
            },
            "hist": hist,
            "pad": pad,
            "proprio": proprio,
            "chunks": chunks,
            "chunk_mask": chunk_mask,
        }

    def _frame(
        self, p: dict[str, Any], episode: int, t: int, goal: int, use_goal: bool, use_lang: bool
    ) -> dict[str, Any]:
        has, images, hist, pad = p["has"], p["images"], p["hist"], p["pad"]
        return {
            "dataset": self.id,
            "ref": (self.id, episode, t, goal, GOAL * use_goal + LANG * use_lang),
            "t": t,
            "goal_index": goal,
            "obs": {
                r: [images[r][i] if m else None for i, m in zip(hist[t], pad[t], strict=True)]
                if has[r]
                else None
                for r in schema.STREAMED_CAMERA_ROLES
            },
            "goal": {
                r: images[r][goal] if has[r] and use_goal else None
                for r in schema.STREAMED_CAMERA_ROLES
            },
            "timestep_pad_mask": pad[t],
            "proprio": np.where(pad[t][:, None], p["proprio"][hist[t]], 0.0).astype(np.float32),
            "action": p["chunks"][t],
            "action_pad_mask": p["chunk_mask"][t],
            "language": p["texts"][t] if use_lang else "",
            "use_goal": use_goal,
            "use_lang": use_lang,
        }


def _pad_last(x: np.ndarray, dim: int) -> np.ndarray:
    if x.shape[-1] == dim:
        return x
    out = np.zeros((*x.shape[:-1], dim), np.float32)
    out[..., : x.shape[-1]] = x
    return out
