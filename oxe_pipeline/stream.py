"""The training stream: trajectories -> frames -> weighted interleave -> shuffle -> decode -> batch.

Composed in one place (``Stream``), in Octo's order:

    per dataset (cheap, images still encoded; trajectory.py):
        episode -> normalize action/proprio -> goal indices -> task choice -> history window
                -> action chunks -> subsample <= 100 steps -> frames
    across datasets (cheap):
        interleave by the manifest's weights -> shuffle buffer of N encoded frames
    per sample (costly, parallel threads; frames.py):
        decode each distinct image once -> crop/resize -> colour jitter -> [-1, 1] -> batch

Determinism: everything random up to the shuffle is drawn in one producer thread from seeded
generators, in order, including one augmentation seed per sample; the worker threads only
compute. So a seed gives the same batches every run, whatever the thread timing. Resuming:
``Stream(..., start_sample=n)`` replays the cheap stages for n samples without decoding a pixel
and continues exactly where a run that emitted n samples stopped.

Memory: the shuffle buffer holds frames whose images are references to the encoded bytes of
their episode (no copies, no decoded pixels); decoded images exist only for the batches in
flight. No TensorFlow in the process (its import alone is ~700 MB of RSS).
"""

from __future__ import annotations

import concurrent.futures
import os
import queue
import threading
import zlib
from typing import Any

import numpy as np

from oxe_pipeline import frames, rlds, schema, tfrecord, trajectory
from oxe_pipeline.errors import OxeError
from oxe_pipeline.manifest import CAMERA_ROLES, StreamSettings, settings_of

# --------------------------------------------------------------------------- episode access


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
        entries = []
        for shard in source.shards[split]:
            for off, length in tfrecord.record_offsets(shard.path):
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
        path, off, length = self.entries[i]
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
            steps["observation/proprio"],
            self.proprio_stats,
            s.normalization,
            self.proprio_stats.get("mask"),
        )
        action = _pad_last(action, self.action_dim)
        proprio = _pad_last(proprio, self.proprio_dim)
        action_valid = np.zeros(self.action_dim, bool)
        action_valid[: steps["action"].shape[1]] = True
        language = steps["language_instruction"]
        has_language = bool(meta.get("episode_metadata/has_language", any(language)))
        has = {  # a camera the manifest's image_sizes leave out is not streamed
            r: bool(meta.get(f"episode_metadata/has_image_{r}", False)) and r in s.image_sizes
            for r in CAMERA_ROLES
        }
        images = {r: steps.get(f"observation/image_{r}") for r in CAMERA_ROLES}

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
                        for r in CAMERA_ROLES
                    },
                    "goal": {
                        r: images[r][goals[t]] if has[r] and use_goal[t] else None
                        for r in CAMERA_ROLES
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


# ------------------------------------------------------------------------ interleave + shuffle


class ShuffleBuffer:
    """A buffer of ``size`` frames (images still encoded): fill, then for each new frame emit a
    random held one and keep the new one in its place."""

    def __init__(self, size: int, rng: np.random.Generator):
        self.size = max(int(size), 1)
        self.rng = rng
        self.items: list[dict] = []

    def push_pop(self, item: dict) -> dict | None:
        """Add ``item``; once full, return a uniformly chosen held frame (else None)."""
        if len(self.items) < self.size:
            self.items.append(item)
            return None
        i = int(self.rng.integers(self.size))
        out, self.items[i] = self.items[i], item
        return out


class SampleSource:
    """Stages before decoding: weighted interleave of the datasets' frames, then the shuffle
    buffer. ``next()`` returns (frame, the uniforms that fix its augmentation); entirely
    deterministic by seed."""

    def __init__(self, manifest: dict[str, Any], settings: StreamSettings, role: str, seed: int):
        self.settings = settings
        self.datasets = manifest["datasets"]
        weights = np.array([d["weight"] for d in self.datasets], np.float64)
        self.weights = weights / weights.sum()
        self.indexes = [EpisodeIndex(d["path"], role, settings) for d in self.datasets]
        self.sources = [
            DatasetFrames(ix, d, i, settings, manifest["action_dim"], manifest["proprio_dim"], seed)
            for i, (ix, d) in enumerate(zip(self.indexes, self.datasets, strict=True))
        ]
        self.rng = np.random.default_rng([seed, 1])
        self.buffer = ShuffleBuffer(settings.shuffle_buffer, np.random.default_rng([seed, 2]))
        self.aug_rng = np.random.default_rng([seed, 3])
        self._choices: list[int] = []
        self.emitted = 0

    def _pick(self) -> int:
        if not self._choices:
            self._choices = list(
                self.rng.choice(len(self.sources), size=4096, p=self.weights)[::-1]
            )
        return int(self._choices.pop())

    def next(self) -> tuple[dict[str, Any], np.ndarray]:
        while True:
            out = self.buffer.push_pop(self.sources[self._pick()].next())
            if out is not None:
                self.emitted += 1
                return out, self.aug_rng.random(SAMPLE_DRAWS)

    def close(self) -> None:
        for ix in self.indexes:
            ix.close()


# ----------------------------------------------------------------------------- frame stage


def _allocate(
    settings: StreamSettings, batch: int, action_dim: int, proprio_dim: int, horizon: int
) -> dict[str, np.ndarray]:
    w = settings.window
    dtype = np.float32 if settings.image_format == "float" else np.uint8
    out: dict[str, Any] = {}
    for role in CAMERA_ROLES:
        if role not in settings.image_sizes:
            continue
        h, wd = settings.image_sizes[role]
        out[f"observation/image_{role}"] = np.zeros((batch, w, h, wd, 3), dtype)
        out[f"task/image_{role}"] = np.zeros((batch, h, wd, 3), dtype)
        out[f"observation/pad_mask_dict/image_{role}"] = np.zeros((batch, w), bool)
        out[f"task/pad_mask_dict/image_{role}"] = np.zeros(batch, bool)
    out["observation/proprio"] = np.zeros((batch, w, proprio_dim), np.float32)
    out["observation/pad_mask_dict/proprio"] = np.zeros((batch, w), bool)
    out["observation/timestep_pad_mask"] = np.zeros((batch, w), bool)
    out["task/language_instruction"] = np.empty(batch, object)
    out["task/pad_mask_dict/language_instruction"] = np.zeros(batch, bool)
    out["action"] = np.zeros((batch, w, horizon, action_dim), np.float32)
    out["action_pad_mask"] = np.zeros((batch, w, horizon, action_dim), bool)
    out["dataset_name"] = np.empty(batch, object)
    return out


def _store(dst: np.ndarray, img: np.ndarray, size, aug, as_float: bool) -> None:
    if as_float:
        done = frames.process_image(img, size, aug)
        np.multiply(done, np.float32(2.0 / 255.0), out=dst, casting="unsafe")
        dst -= 1.0
    else:
        frames.process_image(img, size, aug, out=dst)


# uniforms one sample's augmentation consumes: (obs, goal) x cameras
SAMPLE_DRAWS = 2 * len(CAMERA_ROLES) * frames.AUGMENT_DRAWS


def materialize(
    frame: dict[str, Any],
    draws: np.ndarray,
    b: int,
    out: dict[str, np.ndarray],
    settings: StreamSettings,
    names: list[str],
) -> None:
    """Decode, augment and write one sample into row ``b`` of a batch (runs in worker threads).

    draws: ``SAMPLE_DRAWS`` uniforms from the producer, which fix the sample's augmentation."""
    as_float = settings.image_format == "float"
    cache: dict[int, np.ndarray] = {}

    def decoded(data: bytes) -> np.ndarray:
        key = id(data)
        if key not in cache:
            cache[key] = frames.decode(data)
        return cache[key]

    k = frames.AUGMENT_DRAWS
    for c, role in enumerate(CAMERA_ROLES):
        if role not in settings.image_sizes:
            continue
        size = settings.image_sizes[role]
        crop = role == "primary"
        window, goal = frame["obs"][role], frame["goal"][role]
        # every camera owns fixed slices of the draws, so skipping an absent one changes nothing
        obs_aug = (
            frames.augment_params(draws[2 * c * k : (2 * c + 1) * k], crop=crop)
            if settings.augment and window is not None
            else None
        )
        goal_aug = (
            frames.augment_params(draws[(2 * c + 1) * k : (2 * c + 2) * k], crop=crop)
            if settings.augment and goal is not None
            else None
        )
        if window is not None:
            for j, data in enumerate(window):
                if data is not None:
                    _store(
                        out[f"observation/image_{role}"][b, j],
                        decoded(data),
                        size,
                        obs_aug,
                        as_float,
                    )
                    out[f"observation/pad_mask_dict/image_{role}"][b, j] = True
        if goal is not None:
            _store(out[f"task/image_{role}"][b], decoded(goal), size, goal_aug, as_float)
            out[f"task/pad_mask_dict/image_{role}"][b] = True
    out["observation/proprio"][b] = frame["proprio"]
    out["observation/pad_mask_dict/proprio"][b] = frame["timestep_pad_mask"]
    out["observation/timestep_pad_mask"][b] = frame["timestep_pad_mask"]
    out["task/language_instruction"][b] = frame["language"]
    out["task/pad_mask_dict/language_instruction"][b] = frame["use_lang"]
    out["action"][b] = frame["action"]
    out["action_pad_mask"][b] = frame["action_pad_mask"]
    out["dataset_name"][b] = names[frame["dataset"]]


class Stream:
    """An endless iterator of numpy batches in Octo's layout (see ``_allocate``).

    role: "train" or "val"; start_sample: resume after that many samples; settings overrides
    the manifest's stream settings (e.g. batch_size)."""

    def __init__(
        self, manifest: dict[str, Any], *, role: str = "train", start_sample: int = 0, **overrides
    ):
        self.manifest = manifest
        self.settings = settings_of(manifest, **overrides)
        self.role = role
        seed = self.settings.seed + (0 if role == "train" else 1_000_003)
        self.source = SampleSource(manifest, self.settings, role, seed)
        self.names = [d["name"] for d in manifest["datasets"]]
        for _ in range(start_sample):  # replay the cheap stages: no image is decoded
            self.source.next()
        self.samples = start_sample
        self._pool = concurrent.futures.ThreadPoolExecutor(
            max(1, self.settings.workers), thread_name_prefix="oxe-decode"
        )
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, self.settings.prefetch))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._produce, daemon=True, name="oxe-stream")
        self._thread.start()

    def _produce(self) -> None:
        s = self.settings
        try:
            while not self._stop.is_set():
                out = _allocate(
                    s,
                    s.batch_size,
                    self.manifest["action_dim"],
                    self.manifest["proprio_dim"],
                    s.action_horizon,
                )
                futures = []
                for b in range(s.batch_size):
                    frame, seed = self.source.next()
                    futures.append(
                        self._pool.submit(materialize, frame, seed, b, out, s, self.names)
                    )
                while not self._stop.is_set():
                    try:
                        self._queue.put((out, futures), timeout=0.2)
                        break
                    except queue.Full:
                        continue
        except BaseException as exc:  # hand the error to the consumer
            self._queue.put((exc, None))

    def __iter__(self):
        return self

    def __next__(self) -> dict[str, np.ndarray]:
        out, futures = self._queue.get()
        if futures is None:
            raise out
        for f in futures:
            f.result()
        self.samples += len(futures)
        return out

    def state(self) -> dict[str, Any]:
        """What a checkpoint needs to resume this stream exactly."""
        return {
            "role": self.role,
            "samples": self.samples,
            "seed": self.settings.seed,
            "batch_size": self.settings.batch_size,
        }

    def close(self) -> None:
        self._stop.set()
        try:
            while True:
                self._queue.get_nowait()
        except queue.Empty:
            pass
        self._thread.join(timeout=5)
        self._pool.shutdown(wait=True, cancel_futures=True)
        self.source.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_stream(manifest_path: str, **kwargs) -> Stream:
    """A Stream from a manifest file (checked against the data's fingerprints)."""
    from oxe_pipeline.manifest import load_manifest

    return Stream(load_manifest(manifest_path), **kwargs)


def process_rss_mb(field: str = "VmRSS") -> float:
    """Resident memory of this process in MB (Linux /proc): ``VmRSS`` now, ``VmHWM`` the peak.

    (The peak is read from VmHWM, not getrusage's ru_maxrss, which survives exec and so reports
    a forking parent's memory for a fresh child.)"""
    with open(f"/proc/{os.getpid()}/status") as f:
        for line in f:
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def peak_rss_mb() -> float:
    """Peak resident memory of this process in MB."""
    return process_rss_mb("VmHWM")
