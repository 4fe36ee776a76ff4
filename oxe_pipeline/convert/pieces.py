"""Pieces: a unit's episodes split into runs of at most ``piece_episodes``, so that the workers of
a parallel runner share even a handful of units evenly (a run of 800 episodes is 4 units of
256, 256, 256 and 32; on 2 workers one would get 512 of them). The output is the same, shard
for shard, byte for byte: a unit of several pieces is assembled from its parts in order.

Files per piece in the staging folder, next to its unit's: ``SHARD.part-START-STOP`` (its
records, framed as in the shard), with a done marker and statistics named after it (see
``convert.units``), and its progress counter while it runs. A unit's assembly writes the shard,
its statistics and its done marker, then removes its parts; a killed run resumes from the
finished parts (a part is valid, like a shard, only for the same run fingerprint).

A unit of a single piece is converted straight into its shard, as without pieces.

Whichever piece of a unit finishes last assembles it, on its worker, while the other workers go
on converting: a piece that finds every part of its unit done takes the unit's claim
(``SHARD.part-claim``, created exclusively) and assembles. So the pipeline needs no GroupByKey,
whose shuffle cost a runner such as Dask more tasks than the conversion itself. The launching
process assembles whatever no worker did (``assemble_remaining``: a claim left by a killed run,
a worker killed while assembling).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from typing import Any

from oxe_pipeline import stats
from oxe_pipeline.convert.episode import EpisodeConverter
from oxe_pipeline.convert.staging import PART_INFIX
from oxe_pipeline.convert.units import (
    WorkUnit,
    convert_unit,
    load_accumulator,
    load_marker,
    marker_path,
    save_accumulator,
    stats_path,
)
from oxe_pipeline.core import files
from oxe_pipeline.core.errors import OutputError, StorageError
from oxe_pipeline.io import tfrecord

PIECE_EPISODES = 32  # episodes per piece where a runner has several workers to share units
SPLIT_BELOW_UNITS = 64  # a plan of this many units or more spreads well enough as it is


@dataclasses.dataclass(frozen=True)
class WorkPiece:
    """Episodes ``start:stop`` of ``unit``'s source shard, piece ``index`` of ``count``."""

    unit: WorkUnit
    start: int
    stop: int
    index: int
    count: int

    @property
    def part(self) -> WorkUnit:
        """The piece as a unit of its own (same split, source and output shard numbering)."""
        return dataclasses.replace(self.unit, start=self.start, stop=self.stop)

    def part_name(self, dataset: str) -> str:
        """The file name of the piece's part (its unit's shard name when it is the only piece)."""
        shard = self.unit.shard_name(dataset)
        return shard if self.count == 1 else f"{shard}{PART_INFIX}{self.start:06d}-{self.stop:06d}"


def plan_pieces(units: Sequence[WorkUnit], piece_episodes: int | None) -> list[WorkPiece]:
    """Every unit as pieces of at most ``piece_episodes`` episodes (None: one piece a unit), as
    even as can be (a unit of 144 is 5 pieces of 28 or 29, not 4 of 32 and one of 16: even
    tasks share out evenly)."""
    pieces = []
    for unit in units:
        n = unit.num_episodes
        pieces.extend(unit_pieces(unit, max(1, -(-n // piece_episodes)) if piece_episodes else 1))
    return pieces


def unit_pieces(unit: WorkUnit, count: int) -> list[WorkPiece]:
    """``unit`` as ``count`` pieces of as even a size as can be, in order."""
    n = unit.num_episodes
    bounds = [unit.start + n * i // count for i in range(count + 1)]
    return [WorkPiece(unit, bounds[i], bounds[i + 1], i, count) for i in range(count)]


def convert_piece(
    converter: EpisodeConverter, piece: WorkPiece, staging_dir: str, fingerprint: str
) -> None:
    """Convert one piece into its part (a single piece: straight into its unit's shard), then, if
    every part of its unit is done and no other piece claimed it, assemble the unit's shard.
    Nothing to convert when the part, or its whole unit, is already finished."""
    dataset = converter.std.name
    if piece.count == 1:
        convert_unit(converter, piece.unit, staging_dir, fingerprint)
        return
    if load_marker(staging_dir, piece.unit.shard_name(dataset), fingerprint) is not None:
        return
    convert_unit(converter, piece.part, staging_dir, fingerprint, name=piece.part_name(dataset))
    siblings = unit_pieces(piece.unit, piece.count)
    names = [p.part_name(dataset) for p in siblings]
    if all(load_marker(staging_dir, n, fingerprint) for n in names) and _claim(
        dataset, piece.unit, staging_dir
    ):
        assemble_unit(dataset, siblings, staging_dir, fingerprint)


def _claim_path(dataset: str, unit: WorkUnit, staging_dir: str) -> str:
    return files.join(staging_dir, f"{unit.shard_name(dataset)}{PART_INFIX}claim")


def _claim(dataset: str, unit: WorkUnit, staging_dir: str) -> bool:
    """Whether this process takes the right to assemble ``unit`` (the first to ask does; pieces
    run only with a local or mounted staging folder, where an exclusive create is atomic)."""
    if files.is_url(staging_dir):
        return False  # the launching process assembles (``assemble_remaining``)
    try:
        os.close(os.open(_claim_path(dataset, unit, staging_dir), os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        return False
    return True


def release_claims(dataset: str, pieces: Sequence[WorkPiece], staging_dir: str) -> None:
    """Remove the assembly claims a killed run left, before a run starts (the output lock makes
    this run the only writer)."""
    for unit, _ in _split_units(pieces):
        path = _claim_path(dataset, unit, staging_dir)
        if files.exists(path):
            files.remove(path)


def assemble_remaining(
    dataset: str, pieces: Sequence[WorkPiece], staging_dir: str, fingerprint: str
) -> None:
    """Assemble every unit of several pieces whose shard no worker assembled (after the pipeline,
    in the launching process)."""
    for unit, count in _split_units(pieces):
        assemble_unit(dataset, unit_pieces(unit, count), staging_dir, fingerprint)


def _split_units(pieces: Sequence[WorkPiece]) -> list[tuple[WorkUnit, int]]:
    """(unit, its number of pieces) of every unit the plan split into several."""
    return [(p.unit, p.count) for p in pieces if p.index == 0 and p.count > 1]


def assemble_unit(
    dataset: str, pieces: Sequence[WorkPiece], staging_dir: str, fingerprint: str
) -> dict[str, Any]:
    """The done marker of the unit whose ``pieces`` (all of them, any order) are converted:
    with several, its shard is first assembled from their parts, in order, then the parts are
    removed. A failed write is raised as OutputError naming the shard."""
    pieces = sorted(pieces, key=lambda p: p.index)
    unit = pieces[0].unit
    shard_name = unit.shard_name(dataset)
    done = load_marker(staging_dir, shard_name, fingerprint)
    if done is not None or len(pieces) == 1:
        if done is None:
            raise OutputError(f"{dataset}: shard {shard_name} was not written")
        return done
    names = [p.part_name(dataset) for p in pieces]
    parts = [load_marker(staging_dir, name, fingerprint) for name in names]
    missing = [n for n, m in zip(names, parts, strict=True) if m is None]
    if missing or len(pieces) != pieces[0].count:
        raise OutputError(f"{dataset}: parts of shard {shard_name} are missing: {missing}")
    try:
        shard = tfrecord.concatenate(
            files.join(staging_dir, shard_name),
            [
                (files.join(staging_dir, n), m["record_offsets"])
                for n, m in zip(names, parts, strict=True)
            ],
        )
        acc = stats.StatsAccumulator()
        for name in names:
            acc.merge(load_accumulator(stats_path(staging_dir, name)))
        save_accumulator(stats_path(staging_dir, shard_name), acc.compact())
    except (OSError, StorageError) as exc:
        raise OutputError(
            f"{dataset}: cannot assemble shard {shard_name} in {staging_dir} from its parts: "
            f"{exc}; free space and rerun the same command (finished shards are kept)"
        ) from None
    marker = _unit_marker(unit, shard_name, fingerprint, parts, shard)
    files.write_json_atomically(marker_path(staging_dir, shard_name), marker)
    for name in names:  # after the unit's marker: a kill in between leaves only leftovers
        for path in (files.join(staging_dir, name), stats_path(staging_dir, name)):
            files.remove(path)
        files.remove(marker_path(staging_dir, name))
    return marker


def _unit_marker(
    unit: WorkUnit,
    shard_name: str,
    fingerprint: str,
    parts: Sequence[dict[str, Any]],
    shard: tfrecord.ShardFile,
) -> dict[str, Any]:
    """A unit's done marker from its parts' (in order), as ``convert_unit`` would have written."""

    def joined(key: str) -> list:
        return [item for part in parts for item in part[key]]

    return {
        "fingerprint": fingerprint,
        "shard": shard_name,
        "split": unit.split,
        "out_index": unit.out_index,
        "num_examples": sum(p["num_examples"] for p in parts),
        "num_steps": sum(p["num_steps"] for p in parts),
        "num_bytes": shard.num_bytes,
        "sha256": shard.sha256,
        "record_offsets": [list(o) for o in shard.offsets],
        "episodes_read": unit.num_episodes,
        "skipped": joined("skipped"),
        "filtered": joined("filtered"),
        "warnings": joined("warnings"),
    }
