"""Dataset statistics: exact, mergeable, computed without decoding a single image.

``StatsAccumulator`` collects per-episode values (action and proprio columns, lengths, language,
camera flags) and merges with others, so conversion computes statistics as a Beam combiner in
the same pipeline, shard by shard, and a standalone pass over any standardized dataset gives the
same numbers. ``finalize`` returns Octo's ``dataset_statistics.json`` keys (``action.mean`` ...
``proprio.q99``, ``num_transitions``, ``num_trajectories``) plus ours.

Quantiles are exact: every action/proprio value is kept (4 bytes x (A + P) per transition, about
0.1% of a dataset's size) and ``numpy.quantile`` with linear interpolation, Octo's own method,
runs over all of them. Mean/std are float64 over the same values (population std, ddof 0).
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import io
import json
import os
import re
import time
from typing import Any

import numpy as np

from oxe_pipeline.core import files, schema
from oxe_pipeline.io import rlds

STATS_FILE = "dataset_statistics.json"
STATS_TABLE = "dataset_statistics.parquet"
STATS_SCHEMA = 1
HIST_BINS = 30
QUANTILE_METHOD = "exact: numpy.quantile(method='linear') over every transition"


@dataclasses.dataclass
class StatsAccumulator:
    """Mergeable raw material for statistics. Picklable (a Beam accumulator)."""

    actions: list[np.ndarray] = dataclasses.field(default_factory=list)
    proprios: list[np.ndarray] = dataclasses.field(default_factory=list)
    lengths: list[int] = dataclasses.field(default_factory=list)
    language_frames: int = 0
    language_episodes: int = 0
    instructions: collections.Counter = dataclasses.field(default_factory=collections.Counter)
    primary_episodes: int = 0
    wrist_episodes: int = 0
    num_skipped: int = 0
    num_filtered: int = 0
    action_encoding: str | None = None

    def add_episode(
        self, action: np.ndarray, proprio: np.ndarray, language, has_primary: bool, has_wrist: bool
    ) -> None:
        """One episode: action [T, A], proprio [T, P], language (T strings), camera flags."""
        self.actions.append(np.asarray(action, np.float32))
        self.proprios.append(np.asarray(proprio, np.float32))
        self.lengths.append(int(len(action)))
        texts = [schema.as_text(t) for t in language]
        nonempty = [t for t in texts if t]
        self.language_frames += len(nonempty)
        self.language_episodes += bool(nonempty)
        self.instructions.update(set(nonempty))
        self.primary_episodes += bool(has_primary)
        self.wrist_episodes += bool(has_wrist)

    def merge(self, other: StatsAccumulator) -> StatsAccumulator:
        self.actions += other.actions
        self.proprios += other.proprios
        self.lengths += other.lengths
        self.language_frames += other.language_frames
        self.language_episodes += other.language_episodes
        self.instructions.update(other.instructions)
        self.primary_episodes += other.primary_episodes
        self.wrist_episodes += other.wrist_episodes
        self.num_skipped += other.num_skipped
        self.num_filtered += other.num_filtered
        self.action_encoding = self.action_encoding or other.action_encoding
        return self

    def compact(self) -> StatsAccumulator:
        """Concatenate the per-episode arrays into one chunk each (smaller to pickle)."""
        if len(self.actions) > 1:
            self.actions = [np.concatenate(self.actions)]
            self.proprios = [np.concatenate(self.proprios)]
        return self

    def finalize(self) -> dict[str, Any]:
        """The statistics dict (see module docstring)."""
        n_traj = len(self.lengths)
        out: dict[str, Any] = {
            "num_trajectories": n_traj,
            "num_skipped": self.num_skipped,
            "num_filtered": self.num_filtered,
        }
        if n_traj == 0:
            out.update({"num_transitions": 0})
            return out
        action = np.concatenate(self.actions)
        proprio = np.concatenate(self.proprios)
        out["num_transitions"] = int(len(action))
        out["action"] = _moments(action)
        out["proprio"] = _moments(proprio)
        encoding = self.action_encoding or "eef_delta"
        mask = schema.ACTION_ENCODINGS.get(encoding, {}).get("normalize_mask")
        if mask and len(mask) == action.shape[1]:
            out["action"]["mask"] = list(mask)
        out["proprio"]["mask"] = [True] * proprio.shape[1]
        lengths = np.asarray(self.lengths)
        out["episode_length"] = {
            "min": int(lengths.min()),
            "median": float(np.median(lengths)),
            "max": int(lengths.max()),
            "histogram": _histogram(lengths.astype(np.float64)),
        }
        out["language"] = {
            "episode_share": self.language_episodes / n_traj,
            "frame_share": self.language_frames / len(action),
            "distinct_instructions": len(self.instructions),
            "top_instructions": [[t, c] for t, c in self.instructions.most_common(10)],
        }
        out["cameras"] = {
            "primary_share": self.primary_episodes / n_traj,
            "wrist_share": self.wrist_episodes / n_traj,
        }
        out["zero_variance"] = {
            "action": [i for i, s in enumerate(out["action"]["std"]) if s < 1e-8],
            "proprio": [i for i, s in enumerate(out["proprio"]["std"]) if s < 1e-8],
        }
        gripper_dims = [i for i, m in enumerate(out["action"].get("mask", [])) if not m]
        out["gripper"] = {str(d): _gripper_distribution(action[:, d]) for d in gripper_dims}
        out["histograms"] = {
            "action": [_histogram(action[:, d]) for d in range(action.shape[1])],
            "proprio": [_histogram(proprio[:, d]) for d in range(proprio.shape[1])],
        }
        out["action_encoding"] = encoding
        out["quantiles"] = QUANTILE_METHOD
        return out


def _moments(x: np.ndarray) -> dict[str, list[float]]:
    """Per-dimension moments of x [N, D]. Quantiles are written twice: Octo's report and configs
    say q01/q99, its code (get_dataset_statistics, BOUNDS normalization) reads p01/p99."""
    x64 = x.astype(np.float64)
    q01 = np.quantile(x64, 0.01, axis=0, method="linear").tolist()
    q99 = np.quantile(x64, 0.99, axis=0, method="linear").tolist()
    return {
        "mean": x64.mean(0).tolist(),
        "std": x64.std(0).tolist(),
        "min": x64.min(0).tolist(),
        "max": x64.max(0).tolist(),
        "q01": q01,
        "q99": q99,
        "p01": q01,
        "p99": q99,
    }


def _histogram(x: np.ndarray) -> dict[str, list[float]]:
    lo, hi = float(np.min(x)), float(np.max(x))
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    counts, edges = np.histogram(x, bins=HIST_BINS, range=(lo, hi))
    return {"edges": edges.tolist(), "counts": counts.tolist()}


def _gripper_distribution(g: np.ndarray) -> dict[str, Any]:
    counts, edges = np.histogram(g, bins=10, range=(0.0, 1.0))
    return {
        "closed_share": float(np.mean(g == 0.0)),
        "open_share": float(np.mean(g == 1.0)),
        "binary": bool(np.all((g == 0.0) | (g == 1.0))),
        "histogram": {"edges": edges.tolist(), "counts": counts.tolist()},
    }


# ------------------------------------------------------------------ reading standardized data


def accumulate_split(path: str, split: str) -> StatsAccumulator:
    """Read one split of a standardized dataset (images are never decoded) into an accumulator."""
    conversion = rlds.read_conversion(path)
    acc = StatsAccumulator(action_encoding=conversion.get("action_encoding"))
    for ep in rlds.iter_episodes(path, split):
        steps, meta = ep["steps"], ep["episode_metadata"]
        acc.add_episode(
            steps["action"],
            steps[schema.PROPRIO_KEY],
            steps["language_instruction"],
            bool(meta.get(schema.image_flag_path("primary"), True)),
            bool(meta.get(schema.image_flag_path("wrist"), False)),
        )
        enc = meta.get("episode_metadata/action_encoding")
        if enc and not acc.action_encoding:
            acc.action_encoding = schema.as_text(enc)
    bad = os.path.join(path, schema.BAD_EPISODES_FILE)
    if os.path.exists(bad):
        acc.num_skipped = sum(
            1 for e in files.read_json(bad)["episodes"] if e.get("split") == split
        )
    acc.num_filtered = int((conversion.get("num_filtered_by_split") or {}).get(split, 0))
    return acc


# ------------------------------------------------------------------------ content fingerprint


_SHARD = re.compile(r".+\.tfrecord-\d{5}-of-\d{5}$")


def shard_files(path: str) -> list[str]:
    """The shard file names of a TFDS dataset directory (``*.tfrecord-00000-of-00004``), sorted."""
    return sorted(f for f in os.listdir(path) if _SHARD.match(f))


def current_standardizer_version(name: str | None) -> str | None:
    """The registry's version of a standardizer now (None for unknown / user specs)."""
    if not name:
        return None
    from standardizers import registry
    from standardizers.spec import Standardizer

    entry = registry.entries().get(name)
    return entry.version if isinstance(entry, Standardizer) else None


def dataset_fingerprint(
    path: str, known: dict[str, dict] | None = None
) -> tuple[str, dict[str, dict]]:
    """Content fingerprint of a standardized dataset, independent of where it lives.

    Hashes features.json, the split layout of dataset_info.json, every shard's sha256, the
    standardizer and version the data was written with, and the registry's current version of
    that standardizer. ``known`` (name -> {size, mtime, sha256}) lets unchanged shards (same size
    and mtime, as after a move) skip re-hashing. Returns (fingerprint, shard table)."""
    info = files.read_json(os.path.join(path, "dataset_info.json"))
    features = files.file_sha256(os.path.join(path, "features.json"))
    splits = [(s["name"], s.get("shardLengths")) for s in info.get("splits", [])]
    table = {}
    for name in shard_files(path):
        full = os.path.join(path, name)
        st = os.stat(full)
        prev = (known or {}).get(name)
        if prev and prev.get("size") == st.st_size and prev.get("mtime") == st.st_mtime_ns:
            sha = prev["sha256"]
        else:
            sha = files.file_sha256(full)
        table[name] = {"size": st.st_size, "mtime": st.st_mtime_ns, "sha256": sha}
    conv = rlds.read_conversion(path)
    payload = {
        "features": features,
        "splits": splits,
        "shards": {n: t["sha256"] for n, t in table.items()},
        "standardizer": conv.get("standardizer"),
        "standardizer_version": conv.get("standardizer_version"),
        "registry_version": current_standardizer_version(conv.get("standardizer")),
        "stats_schema": STATS_SCHEMA,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:20], table


# ----------------------------------------------------------------------- the cached statistics


def statistics_document(per_split: dict[str, StatsAccumulator], path: str) -> dict[str, Any]:
    """The dataset_statistics.json content: the train split's statistics at the top level (the
    ones training normalizes with; all splits if there is no train split), every split's under
    ``splits``, plus provenance."""
    splits = {s: acc.finalize() for s, acc in per_split.items()}
    if "train" in per_split:
        top = splits["train"]
        basis = "train"
    else:
        merged = StatsAccumulator()
        for acc in per_split.values():
            merged.merge(acc)
        top = merged.finalize()
        basis = "+".join(per_split)
    conv = rlds.read_conversion(path)
    doc = dict(top)
    doc["split_basis"] = basis
    doc["splits"] = {
        s: {k: v for k, v in st.items() if k != "histograms"} for s, st in splits.items()
    }
    doc["dataset"] = conv.get("standardizer") or os.path.basename(os.path.dirname(path))
    doc["standardizer"] = conv.get("standardizer")
    doc["standardizer_version"] = conv.get("standardizer_version")
    doc["computed"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    return doc


def write_statistics(path: str, doc: dict[str, Any], fingerprint: str, shard_table: dict) -> None:
    """Write dataset_statistics.json (atomically) and the per-dimension parquet table."""
    doc = dict(doc, fingerprint=fingerprint, shard_table=shard_table)
    files.write_json_atomically(os.path.join(path, STATS_FILE), doc)
    write_table(os.path.join(path, STATS_TABLE), doc)


def write_table(path: str, doc: dict[str, Any]) -> None:
    """One row per (field, dim): mean, std, min, max, q01, q99, zero_variance, normalized."""
    import polars as pl

    rows = []
    for field in ("action", "proprio"):
        st = doc.get(field)
        if not st:
            continue
        for d in range(len(st["mean"])):
            rows.append(
                {
                    "field": field,
                    "dim": d,
                    **{k: float(st[k][d]) for k in ("mean", "std", "min", "max", "q01", "q99")},
                    "zero_variance": d in doc["zero_variance"][field],
                    "normalized": bool(st.get("mask", [True] * (d + 1))[d]),
                }
            )
    buf = io.BytesIO()
    pl.DataFrame(rows).write_parquet(buf)
    files.write_bytes_atomically(path, buf.getvalue())


def compute_statistics(path: str) -> dict[str, Any]:
    """Statistics of a standardized dataset from its data (no cache)."""
    source = rlds.open_source(path)
    return statistics_document(
        {split: accumulate_split(path, split) for split in source.splits}, path
    )


def load_statistics(path: str, *, recompute: bool = False) -> tuple[dict[str, Any], bool]:
    """The statistics of a standardized dataset, cached by content.

    Returns (statistics, from_cache). The cache (dataset_statistics.json next to the data) is used
    when its fingerprint matches the data's; otherwise the statistics are recomputed and written."""
    cached_path = os.path.join(path, STATS_FILE)
    cached = None
    if os.path.exists(cached_path) and not recompute:
        try:
            cached = files.read_json(cached_path)
        except ValueError:
            cached = None
    fingerprint, table = dataset_fingerprint(path, (cached or {}).get("shard_table"))
    if cached is not None and cached.get("fingerprint") == fingerprint:
        if cached.get("shard_table") != table:  # moved or copied: same content, refresh mtimes
            _try_write(path, cached, fingerprint, table)
        return cached, True
    doc = compute_statistics(path)
    _try_write(path, doc, fingerprint, table)
    return dict(doc, fingerprint=fingerprint, shard_table=table), False


def _try_write(path, doc, fingerprint, table) -> None:
    try:
        write_statistics(path, doc, fingerprint, table)
    except OSError:
        pass  # a read-only dataset still gets its statistics, just not cached


def find_datasets(path: str) -> list[str]:
    """Standardized dataset directories at or below ``path`` (a dataset dir or a data dir)."""
    if os.path.exists(os.path.join(path, "dataset_info.json")):
        return [path]
    found = []
    for root, dirs, names in os.walk(path):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        if "dataset_info.json" in names and "features.json" in names:
            found.append(root)
            dirs[:] = []
    return found
