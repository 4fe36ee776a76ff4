"""Episode masks from ``oxe qa``: the mixture's ``[filters] exclude_qa`` and ``trim_idle`` turned
into what the manifest carries and the stream honours, without rewriting any data.

In a manifest entry, ``"qa"`` is::

    {"exclude": ["duplicate", "idle"],           # the flags asked for
     "excluded": {"train": [3, 17]},              # episode indices per split (shard order)
     "trim": {"train": {"5": [[4, 9]]}},          # idle step ranges [start, end) to drop
     "removed": {"episodes": 2, "frames": 41,     # what the filters took out, in total ...
                 "by_filter": {"duplicate": {"episodes": 1, "frames": 20}, ...},
                 "trimmed_frames": 5},            # ... and by filter (an episode counts once
     "kept_fraction": 0.93}                       #     per flag it has)

Only the training part is masked: the held-out part stays whole, so evaluations of runs with
and without the filters compare on the same episodes. An episode the trim would empty is
excluded instead (and counted under ``idle``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.stats import qa


def wants_qa(filters: dict[str, Any]) -> bool:
    """Whether a mixture's filters ask for QA masks."""
    return bool(filters.get("exclude_qa")) or bool(filters.get("trim_idle"))


def qa_entry(name: str, path: str, filters: dict[str, Any]) -> dict[str, Any]:
    """The manifest's ``"qa"`` entry of dataset ``name`` at ``path`` for the mixture's filters
    (see the module docstring); OxeError when the dataset has no QA table yet."""
    doc = qa.load_qa(path)
    if doc is None:
        raise OxeError(
            f"dataset {name} at {path}: the mixture filters on QA flags but the dataset has no "
            f"QA table; run `oxe qa {path}` first"
        )
    flags = list(filters.get("exclude_qa") or [])
    excluded = {s: set(v) for s, v in qa.excluded_episodes(doc, flags).items()} if flags else {}
    trim = qa.idle_ranges(doc) if filters.get("trim_idle") else {}
    lengths = {(e["split"], int(e["index"])): int(e["num_steps"]) for e in doc["episodes"]}
    by_filter = {f: {"episodes": 0, "frames": 0} for f in flags}
    for e in doc["episodes"]:
        if int(e["index"]) in excluded.get(e["split"], ()):
            for f in set(e["flags"]) & set(flags):
                by_filter[f]["episodes"] += 1
                by_filter[f]["frames"] += int(e["num_steps"])
    trim_out: dict[str, dict[str, list[list[int]]]] = {}
    trimmed = 0
    for split, episodes in trim.items():
        for index, ranges in episodes.items():
            if index in excluded.get(split, ()) or not ranges:
                continue
            dropped = sum(e - s for s, e in ranges)
            if dropped >= lengths.get((split, index), dropped + 1):  # nothing would be left
                excluded.setdefault(split, set()).add(index)
                by_filter.setdefault("idle", {"episodes": 0, "frames": 0})
                by_filter["idle"]["episodes"] += 1
                by_filter["idle"]["frames"] += dropped
                continue
            trim_out.setdefault(split, {})[str(index)] = [[int(s), int(e)] for s, e in ranges]
            trimmed += dropped
    removed_frames = sum(lengths[(s, i)] for s, ix in excluded.items() for i in ix)
    total = sum(lengths.values()) or 1
    return {
        "exclude": flags,
        "excluded": {s: sorted(ix) for s, ix in excluded.items() if ix},
        "trim": trim_out,
        "removed": {
            "episodes": sum(len(ix) for ix in excluded.values()),
            "frames": removed_frames,
            "by_filter": by_filter,
            "trimmed_frames": trimmed,
        },
        "kept_fraction": max(0.0, 1.0 - (removed_frames + trimmed) / total),
    }


def excluded_indices(entry: dict[str, Any], split: str) -> set[int]:
    """The episode indices of ``split`` a manifest entry's QA masks leave out of training."""
    return set((entry.get("qa") or {}).get("excluded", {}).get(split, ()))


def trim_ranges(entry: dict[str, Any], split: str) -> dict[int, list[tuple[int, int]]]:
    """Episode index -> idle step ranges [start, end) to drop, for ``split`` (training only)."""
    raw = (entry.get("qa") or {}).get("trim", {}).get(split, {})
    return {int(i): [(int(s), int(e)) for s, e in r] for i, r in raw.items()}


def keep_steps(length: int, ranges: list[tuple[int, int]]) -> np.ndarray:
    """Bool [length]: the steps left after dropping ``ranges`` (each [start, end))."""
    keep = np.ones(length, bool)
    for s, e in ranges:
        keep[max(0, s) : min(length, e)] = False
    return keep


def trim_steps(steps: dict[str, Any], ranges: list[tuple[int, int]]) -> dict[str, Any]:
    """An episode's step arrays (all [T, ...]) with the idle ``ranges`` dropped."""
    length = len(steps["action"])
    keep = keep_steps(length, ranges)
    if keep.all():
        return steps
    return {k: np.asarray(v)[keep] if len(v) == length else v for k, v in steps.items()}
