"""Conversion work units: planned up front, each one source-shard range -> one output shard,
written with its statistics and a done marker into the staging folder, so any runner can run
them in any order and a rerun skips the finished ones.

Files per unit in the staging folder: the shard, ``SHARD.done.json`` (the marker, valid only
for the same run fingerprint), ``SHARD.stats.pkl`` (its statistics accumulator) and, while it
runs, ``SHARD.progress`` (episodes done, read by the progress bar).
"""

from __future__ import annotations

import dataclasses
import errno
import pickle
import time
from collections.abc import Iterator
from typing import Any

from oxe_pipeline import stats
from oxe_pipeline.convert.episode import EpisodeConverter, EpisodeFiltered
from oxe_pipeline.convert.staging import (
    FAILURE_FILE,
    MARKER_SUFFIX,
    PROGRESS_SUFFIX,
    STATS_SUFFIX,
)
from oxe_pipeline.core import files
from oxe_pipeline.core.errors import EpisodeError, OutputError, StorageError
from oxe_pipeline.io import rlds, tfrecord


@dataclasses.dataclass(frozen=True)
class WorkUnit:
    """Episodes ``start:stop`` of one source shard -> output shard ``out_index`` of ``out_count``."""

    split: str
    source_shard: str
    start: int
    stop: int
    split_offset: int  # index of this shard's first episode within its split
    out_index: int
    out_count: int

    def shard_name(self, dataset: str) -> str:
        """The file name of this unit's output shard for ``dataset``."""
        return rlds.shard_filename(dataset, self.split, self.out_index, self.out_count)

    @property
    def num_episodes(self) -> int:
        """How many source episodes the unit reads."""
        return self.stop - self.start


def plan_units(
    source: rlds.SourceDataset, *, max_episodes: int | None, episodes_per_shard: int
) -> list[WorkUnit]:
    """Split every source split into units of at most ``episodes_per_shard`` episodes, keeping
    episode order; ``max_episodes`` keeps the first N episodes of each split."""
    if episodes_per_shard < 1:
        raise ValueError("episodes_per_shard must be >= 1")
    units: list[WorkUnit] = []
    for split, shards in source.shards.items():
        ranges = []
        budget = max_episodes if max_episodes is not None else float("inf")
        offset = 0
        for shard in shards:
            take = int(min(shard.num_episodes, budget))
            for start in range(0, take, episodes_per_shard):
                ranges.append((shard.path, start, min(start + episodes_per_shard, take), offset))
            budget -= take
            offset += shard.num_episodes
            if budget <= 0:
                break
        for i, (path, start, stop, off) in enumerate(ranges):
            units.append(WorkUnit(split, path, start, stop, off, i, len(ranges)))
    return units


def stats_path(staging_dir: str, shard_name: str) -> str:
    """Where the statistics accumulator of the shard (or part) ``shard_name`` is kept."""
    return files.join(staging_dir, f"{shard_name}{STATS_SUFFIX}")


def split_stats_path(staging_dir: str, split: str) -> str:
    """Where a split's merged statistics accumulator is kept in the staging folder."""
    return files.join(staging_dir, f"split-{split}{STATS_SUFFIX}")


def save_accumulator(path: str, acc: stats.StatsAccumulator) -> None:
    """Pickle a statistics accumulator to ``path`` atomically."""
    files.write_bytes_atomically(path, pickle.dumps(acc, protocol=pickle.HIGHEST_PROTOCOL))


def load_accumulator(path: str) -> stats.StatsAccumulator:
    """The statistics accumulator pickled at ``path``."""
    return pickle.loads(files.read_bytes(path))


def unit_statistics(
    staging_dir: str, shard_name: str, split: str
) -> tuple[str, stats.StatsAccumulator]:
    """(split, statistics accumulator) of a finished unit, read from the staging folder."""
    return split, load_accumulator(stats_path(staging_dir, shard_name))


def marker_path(staging_dir: str, shard_name: str) -> str:
    """Where the done marker of the shard (or part) ``shard_name`` is kept."""
    return files.join(staging_dir, f"{shard_name}{MARKER_SUFFIX}")


def _progress_path(staging_dir: str, shard_name: str) -> str:
    return files.join(staging_dir, f"{shard_name}{PROGRESS_SUFFIX}")


def convert_unit(
    converter: EpisodeConverter,
    unit: WorkUnit,
    staging_dir: str,
    fingerprint: str,
    name: str | None = None,
) -> dict[str, Any]:
    """Convert one unit: write its output shard and done marker atomically into ``staging_dir``
    (``name``: the file to write instead of the unit's shard, for a part of one, see
    ``convert.pieces``; its marker and statistics are named after it).

    Out: the marker dict {shard, split, num_examples, num_bytes, sha256, skipped, ...}. An
    already-finished unit (valid marker of the same run fingerprint) is not redone."""
    shard_name = name or unit.shard_name(converter.std.name)
    done = load_marker(staging_dir, shard_name, fingerprint)
    if done is not None:
        return done
    # progress counters are local files only: on an object store each would be a request per episode
    progress = None if files.is_url(staging_dir) else _progress_path(staging_dir, shard_name)
    tally = _UnitTally(stats.StatsAccumulator(action_encoding=converter.std.action.encoding))
    records = _convert_episodes(converter, unit, progress, tally)
    try:
        shard = _write_shard(converter.std.name, unit, staging_dir, shard_name, records, tally)
    except EpisodeError as exc:
        files.write_json_atomically(files.join(staging_dir, FAILURE_FILE), exc.as_record())
        raise
    marker = {
        "fingerprint": fingerprint,
        "shard": shard_name,
        "split": unit.split,
        "out_index": unit.out_index,
        "num_examples": tally.examples,
        "num_steps": tally.steps,
        "num_bytes": shard.num_bytes,
        "sha256": shard.sha256,
        "record_offsets": [list(o) for o in shard.offsets],
        "episodes_read": unit.num_episodes,
        "skipped": tally.skipped,
        "filtered": tally.filtered,
        "warnings": tally.warnings,
    }
    files.write_json_atomically(marker_path(staging_dir, shard_name), marker)
    if progress is not None:
        files.remove(progress)
    return marker


@dataclasses.dataclass
class _UnitTally:
    """What a unit's episodes turned into (their records go straight into the shard): how many
    records and steps, their statistics, and the skipped, filtered and warned-about episodes."""

    acc: stats.StatsAccumulator
    examples: int = 0
    steps: int = 0
    skipped: list[dict] = dataclasses.field(default_factory=list)
    filtered: list[str] = dataclasses.field(default_factory=list)
    warnings: list[dict] = dataclasses.field(default_factory=list)

    def add(self, std: dict[str, Any], where: dict[str, str]) -> None:
        """Count one converted episode (``where``: its dataset, split and episode)."""
        self.examples += 1
        self.steps += len(std["action"])
        if len(std["action"]) == 1:
            reason = "single-step episode (kept: no history, no future goal)"
            self.warnings.append({**where, "reason": reason})
        self.acc.add_episode(
            std["action"],
            std["proprio"],
            std["language"],
            std["images"].get("primary") is not None,
            std["images"].get("wrist") is not None,
        )


PROGRESS_EVERY_S = 0.5  # how often a unit rewrites its progress counter (the bar's refresh rate)


def _convert_episodes(
    converter: EpisodeConverter, unit: WorkUnit, progress: str | None, tally: _UnitTally
) -> Iterator[bytes]:
    """The serialized records of ``unit``'s episodes, in order, each counted in ``tally`` as it
    is made (so a shard is written as its records come, never held whole); episodes done are
    counted in ``progress`` every PROGRESS_EVERY_S.

    A filtered episode is listed; a bad one is listed with ``on_bad_episode="skip"``, else its
    EpisodeError is raised. Any error is raised wrapped in ``_ProducerError``, so the writer
    tells it from its own."""
    skip = converter.options.on_bad_episode == "skip"
    last = time.monotonic()
    try:
        for offset, record in enumerate(_records_with_location(converter, unit, skip)):
            index = unit.split_offset + unit.start + offset
            try:
                if isinstance(record, EpisodeError):
                    raise record
                serialized, std = converter.convert(record, unit.split, index)
                where = {"dataset": converter.std.name, "split": unit.split, "episode": str(index)}
                tally.add(std, where)
                yield serialized
            except EpisodeFiltered as exc:
                tally.filtered.append(exc.where["episode"])
                tally.acc.num_filtered += 1
            except EpisodeError as exc:
                if not skip:
                    raise
                tally.skipped.append(exc.as_record())
                tally.acc.num_skipped += 1
            if progress is not None and time.monotonic() - last >= PROGRESS_EVERY_S:
                _write_text(progress, str(offset + 1))
                last = time.monotonic()
    except Exception as exc:
        raise _ProducerError(exc) from exc


class _ProducerError(Exception):
    """An error raised while making a shard's records (reading, converting), carried through
    the shard writer so that it is not taken for a failure to write."""

    def __init__(self, exc: Exception):
        super().__init__(exc)
        self.exc = exc


def _write_shard(
    dataset: str,
    unit: WorkUnit,
    staging_dir: str,
    shard_name: str,
    records: Iterator[bytes],
    tally: _UnitTally,
) -> tfrecord.ShardFile:
    """Write the unit's shard from ``records`` as they come, then its statistics (from
    ``tally``, complete once the records are) into ``staging_dir``; out: the shard's size, hash
    and record offsets. An error making the records is raised as it was raised.

    A failed write (a full disk) is reported in the failure file and raised as OutputError."""
    try:
        shard = rlds.write_shard(files.join(staging_dir, shard_name), records)
        save_accumulator(stats_path(staging_dir, shard_name), tally.acc.compact())
    except _ProducerError as wrapped:
        raise wrapped.exc from None
    except (OSError, StorageError) as exc:
        failure = _output_failure(exc, dataset, unit, staging_dir, shard_name)
        _try_write_failure(staging_dir, failure)
        raise OutputError(failure["reason"]) from None
    return shard


def _output_failure(
    exc: OSError | StorageError, dataset: str, unit: WorkUnit, staging_dir: str, shard_name: str
) -> dict[str, Any]:
    """The failure record of a shard that could not be written (a full disk, a denied bucket)."""
    if isinstance(exc, StorageError):
        reason = str(exc)
    elif exc.errno in (errno.ENOSPC, errno.EDQUOT):
        reason = "no space left on device"
    else:
        reason = f"cannot write: {exc.strerror or exc}"
    episodes = f"{unit.split_offset + unit.start}-{unit.split_offset + unit.stop - 1}"
    return {
        "dataset": dataset,
        "split": unit.split,
        "episode": episodes,
        "field": None,
        "reason": f"{reason} while writing shard {shard_name} (split '{unit.split}', episodes {episodes}, field 'record') in {staging_dir}; free space and rerun the same command (finished shards are kept)",
        "kind": "output",
    }


def _records_with_location(converter: EpisodeConverter, unit: WorkUnit, skip: bool):
    """Records of a unit. A corrupt or truncated record becomes an EpisodeError naming the
    dataset, split and episode: raised, or with ``skip`` yielded in the record's place (a record
    whose data fails its CRC is skipped alone; after a truncation or a broken length header
    nothing more can be found, so every remaining episode of the unit is reported lost)."""
    where = dict(dataset=converter.std.name, split=unit.split, field="record")
    shard = files.basename(unit.source_shard)
    seen = 0
    try:
        for record in rlds.read_records(
            unit.source_shard, unit.start, unit.stop, skip_corrupt=skip
        ):
            if isinstance(record, tfrecord.CorruptRecord):
                yield EpisodeError(
                    f"source shard {shard}: record {record.index} {record.reason}",
                    episode=str(unit.split_offset + record.index),
                    **where,
                )
            else:
                yield record
            seen += 1
    except tfrecord.CorruptRecordError as exc:
        error = EpisodeError(
            f"source shard {shard} is corrupt or truncated at its record {exc.index}: {exc.reason}",
            episode=str(unit.split_offset + exc.index),
            **where,
        )
        if not skip:
            raise error from None
        for i in range(unit.start + seen, unit.stop):
            lost = "this record" if i == exc.index else f"lost after record {exc.index}"
            yield EpisodeError(
                f"source shard {shard}: {exc.reason} ({lost})",
                episode=str(unit.split_offset + i),
                **where,
            )


def _try_write_failure(staging_dir: str, failure: dict) -> None:
    try:
        files.write_json_atomically(files.join(staging_dir, FAILURE_FILE), failure)
    except (OSError, StorageError):
        pass  # the disk is full: the error still reaches the user through the exception


def load_marker(staging_dir: str, shard_name: str, fingerprint: str) -> dict | None:
    """The done marker of a unit if it is valid for this run (same fingerprint, shard present
    with the recorded size), else None."""
    path = marker_path(staging_dir, shard_name)
    if not files.exists(path):
        return None
    try:
        marker = files.read_json(path)
    except ValueError:
        return None
    shard = files.join(staging_dir, shard_name)
    if marker.get("fingerprint") != fingerprint or not files.exists(shard):
        return None
    if not files.exists(stats_path(staging_dir, shard_name)):
        return None
    if files.size(shard) != marker.get("num_bytes"):
        return None
    return marker


def _write_text(path: str, text: str) -> None:
    files.write_bytes_atomically(path, text.encode(), durable=False)
