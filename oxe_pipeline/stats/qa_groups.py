"""Duplicates of an `oxe qa` run, found by grouping: exact duplicates share ``EpisodeQA.key``;
near duplicates share a bucket key (``EpisodeQA.near_keys``) and pass
``qa_episode.near_duplicates(signature_a, signature_b)``.

Each group decides alone which of its episodes are later copies of an earlier one (a *mark*),
in (NAME, dataset path, split, index) order, so any worker may hold any group; a dataset's
marks are then applied to its records: an exact duplicate gets ``duplicate`` and
``duplicate_of`` its group's first episode, any other episode with a verified near match gets
``near_duplicate`` and ``duplicate_of`` the earliest one. The in-process run groups with a dict
(``group_marks``), the Beam pipeline with GroupByKey (``qa_pipeline``): the same functions
decide. Near duplicates are a no-op until qa_episode has the flag, the function and the fields.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Sequence

from oxe_pipeline.stats import qa_episode
from oxe_pipeline.stats.qa_episode import EpisodeQA

NEAR_FLAG = "near_duplicate"
# (NAME, dataset path, split, index): the order that decides which occurrence is the first
Ref = tuple[str, str, str, int]
Verify = Callable[[bytes, bytes], bool]


@dataclasses.dataclass(frozen=True, order=True)
class Mark:
    """One episode (split, index of its dataset) found a later copy of episode ``of``: flag
    "duplicate" (same content key) or "near_duplicate" (a verified near match)."""

    split: str
    index: int
    flag: str
    of: Ref


def label(ref: Ref) -> str:
    """``duplicate_of`` text of an episode: "NAME/split/index"."""
    return f"{ref[0]}/{ref[2]}/{ref[3]}"


def near_verifier() -> Verify | None:
    """``qa_episode.near_duplicates`` once qa_episode flags near duplicates, else None."""
    if NEAR_FLAG in qa_episode.FLAGS and hasattr(qa_episode, "near_duplicates"):
        return qa_episode.near_duplicates
    return None


def exact_entries(name: str, path: str, ds_id: int, records: Iterable[EpisodeQA]):
    """(content key, (ref, ds_id)) of each record of dataset ``ds_id``: what is grouped."""
    for r in records:
        yield r.key, ((name, path, r.split, r.index), ds_id)


def near_entries(name: str, path: str, ds_id: int, records: Iterable[EpisodeQA]):
    """(bucket key, (ref, ds_id, signature, content key)) of each record's distinct near keys
    (none for records without ``near_keys``)."""
    for r in records:
        for key in sorted(set(getattr(r, "near_keys", ()) or ())):
            yield key, ((name, path, r.split, r.index), ds_id, r.signature, r.key)


def exact_marks(members: Iterable[tuple[Ref, int]]) -> list[tuple[int, Mark]]:
    """One content key's episodes -> (ds_id, mark) of each but the first in ref order."""
    ordered = sorted(members)
    first = ordered[0][0]
    return [(ds_id, Mark(ref[2], ref[3], "duplicate", first)) for ref, ds_id in ordered[1:]]


def near_marks(
    members: Iterable[tuple[Ref, int, bytes, bytes]], verify: Verify
) -> list[tuple[int, Mark]]:
    """One bucket's episodes -> (ds_id, mark) of each that verifies against an earlier one of
    the bucket (the earliest such: later buckets may offer an earlier one still). An episode
    whose content key an earlier one of the bucket has is an exact duplicate (its copy shares
    all its buckets): it is not verified, exact wins."""
    ordered = sorted(members)
    out = []
    for j, (ref, ds_id, signature, key) in enumerate(ordered):
        if any(other_key == key for _, _, _, other_key in ordered[:j]):
            continue
        for earlier, _, other, _ in ordered[:j]:
            if verify(other, signature):
                out.append((ds_id, Mark(ref[2], ref[3], NEAR_FLAG, earlier)))
                break
    return out


def apply_marks(records: Sequence[EpisodeQA], marks: Iterable[Mark]) -> list[EpisodeQA]:
    """Copies of a dataset's records with their marks applied: an exact duplicate's flag and
    first occurrence; else the earliest near match (an exact duplicate is not also near)."""
    by_episode: dict[tuple[str, int], list[Mark]] = {}
    for m in marks:
        by_episode.setdefault((m.split, m.index), []).append(m)
    out = []
    for r in records:
        found = by_episode.get((r.split, r.index))
        if not found:
            out.append(r)
            continue
        exact = [m.of for m in found if m.flag == "duplicate"]
        flag, of = ("duplicate", min(exact)) if exact else (NEAR_FLAG, min(m.of for m in found))
        out.append(dataclasses.replace(r, flags=r.flags | {flag}, duplicate_of=label(of)))
    return out


def group_marks(
    datasets: Iterable[tuple[int, str, str, Sequence[EpisodeQA]]], verify: Verify | None
) -> dict[int, list[Mark]]:
    """In-process grouping: (ds_id, NAME, path, records) of every dataset of a run -> ds_id ->
    its marks, as the Beam pipeline's GroupByKey finds them."""
    exact: dict[bytes, list] = {}
    near: dict[bytes, list] = {}
    for ds_id, name, path, records in datasets:
        for key, member in exact_entries(name, path, ds_id, records):
            exact.setdefault(key, []).append(member)
        if verify is not None:
            for key, member in near_entries(name, path, ds_id, records):
                near.setdefault(key, []).append(member)
    out: dict[int, list[Mark]] = {}
    found = [m for g in exact.values() for m in exact_marks(g)]
    found += [m for g in near.values() for m in near_marks(g, verify)] if verify else []
    for ds_id, mark in found:
        out.setdefault(ds_id, []).append(mark)
    return out
