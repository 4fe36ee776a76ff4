"""A planted wrong dataset_statistics.json: the statistics file of a converted dataset edited
so that it no longer describes the data, at three levels (nothing here reads a detector):

- easy: every action and proprio mean moved by one standard deviation (the file of other data);
- middle: stale: the train split's statistics as they were before its last 10% of episodes
  (at least one) were added, counts included;
- hard: the standard deviation of action dim 0 rounded to two significant digits (a file edited
  by hand, or written at low precision).

The edit keeps the file's fingerprint and shard table (the data did not change)."""

from __future__ import annotations

from typing import Any

import numpy as np

from oxe_pipeline.core import files, schema
from oxe_pipeline.io import rlds

STATS_FILE = "dataset_statistics.json"  # the name oxe_pipeline.stats writes it under


def _moments(values: np.ndarray) -> dict[str, list[float]]:
    """Per-dim statistics of values [N, D] in the file's keys (float64, population std)."""
    v = np.asarray(values, np.float64)
    q01, q99 = np.quantile(v, [0.01, 0.99], axis=0)
    out = {"mean": v.mean(0), "std": v.std(0), "min": v.min(0), "max": v.max(0)}
    out.update({"q01": q01, "q99": q99, "p01": q01, "p99": q99})
    return {k: x.tolist() for k, x in out.items()}


def _stale(path: str, stats: dict[str, Any]) -> dict[str, Any]:
    """The train split's statistics without its last 10% of episodes (at least one)."""
    eps = list(rlds.iter_episodes(path, "train"))
    keep = eps[: max(len(eps) - max(len(eps) // 10, 1), 1)]
    actions = np.concatenate([e["steps"][schema.ACTION_KEY] for e in keep])
    proprios = np.concatenate([e["steps"][schema.PROPRIO_KEY] for e in keep])
    out = dict(stats)
    out["action"] = dict(stats["action"], **_moments(actions))
    out["proprio"] = dict(stats["proprio"], **_moments(proprios))
    out["num_transitions"] = int(len(actions))
    out["num_trajectories"] = len(keep)
    return out


def _edited(path: str, stats: dict[str, Any], level: str) -> dict[str, Any]:
    """One split's (or the top level's) statistics as the level's wrong file states them."""
    if level == "middle":
        return _stale(path, stats)
    out = dict(stats)
    for field in ("action", "proprio"):
        st = dict(stats[field])
        if level == "easy":
            st["mean"] = (np.asarray(st["mean"]) + np.asarray(st["std"])).tolist()
        elif field == "action":
            st["std"] = [float(f"{st['std'][0]:.2g}"), *st["std"][1:]]
        out[field] = st
    return out


def plant_statistics_defect(path: str, level: str) -> dict[str, Any]:
    """Rewrite the dataset_statistics.json of the converted dataset at ``path`` (with a train
    split) to the wrong file of ``level``. Out: the ground truth {flag, field, dims, level}."""
    target = files.join(path, STATS_FILE)
    doc = files.read_json(target)
    if doc.get("split_basis") == "train":
        doc.update(_edited(path, doc, level))
    doc["splits"] = dict(doc["splits"], train=_edited(path, doc["splits"]["train"], level))
    files.write_json_atomically(target, doc)
    return {"flag": "statistics_mismatch", "field": "statistics", "dims": [], "level": level}
