"""The project's catalog of the real Open X-Embodiment collection: facts with their sources.

``oxe_catalog.json`` (built by scripts/build_catalog.py from shared/data/oxe_catalog) holds per
dataset: its raw feature spec as flat paths (``steps/observation/image`` -> class, dtype, shape,
encoding; partial specs have null shapes), episode / transition counts and size, each as
``{"value", "source"}``, the camera keys, the language fields and Octo's config for it.

Episode-level features are keyed by the full path the real dataset has them at, which depends on
its ``episode_layout`` (decided by ``episode_layout`` below, the one place that rule lives):
``episode_metadata/file_path`` for a dataset built with the RLDS builder template, top-level
``success`` for kuka, ``aspects/success`` for fractal.
"""

from __future__ import annotations

import csv
import functools
import json
import os
from typing import Any

CATALOG_PATH = os.path.join(os.path.dirname(__file__), "oxe_catalog.json")

# RLDS step keys every dataset has; partial specs leave their types out (RLDS defaults).
RLDS_STEP_DEFAULTS = {
    "steps/is_first": {"class": "Scalar", "dtype": "bool", "shape": []},
    "steps/is_last": {"class": "Scalar", "dtype": "bool", "shape": []},
    "steps/is_terminal": {"class": "Scalar", "dtype": "bool", "shape": []},
    "steps/reward": {"class": "Scalar", "dtype": "float32", "shape": []},
    "steps/discount": {"class": "Scalar", "dtype": "float32", "shape": []},
    "steps/language_instruction": {"class": "Text", "dtype": "string", "shape": []},
}


@functools.lru_cache(maxsize=1)
def load() -> dict[str, Any]:
    """The whole catalog: {"datasets": {name: entry}, "sources": {...}}."""
    with open(CATALOG_PATH) as f:
        return json.load(f)


def names() -> list[str]:
    """Every dataset name in the catalog, sorted."""
    return sorted(load()["datasets"])


def get(name: str) -> dict[str, Any]:
    """One dataset's catalog entry; KeyError with close matches for an unknown name."""
    datasets = load()["datasets"]
    if name not in datasets:
        import difflib

        close = difflib.get_close_matches(name, list(datasets), n=3)
        raise KeyError(
            f"{name!r} is not in the OXE catalog"
            + (f"; did you mean {', '.join(close)}?" if close else "")
        )
    return datasets[name]


def feature_spec(name: str) -> dict[str, dict[str, Any]]:
    """Flat raw feature spec of a catalog dataset: path -> {class, dtype, shape, encoding}."""
    return get(name)["features"]


# ------------------------------------------------------------------------------ building

# Where a dataset keeps its episode-level features. Datasets built with the RLDS builder template
# (their episode features include ``file_path``) group them in a top-level ``episode_metadata``
# dict; the others keep them at the top level of the episode, beside ``steps`` (kuka's
# ``success``, language_table's ``episode_id``, fractal's ``aspects/...``, ``attributes/...``).
TEMPLATE_LAYOUT = "episode_metadata"
TOP_LEVEL_LAYOUT = "top_level"
TEMPLATE_MARKER = "file_path"


def episode_layout(episode_keys) -> str | None:
    """The layout of a dataset whose episode-level features are ``episode_keys`` (flat names, as
    oxe_feature_specs.json lists them): ``"episode_metadata"`` (RLDS builder template: they
    include ``file_path``), ``"top_level"`` (the others), or None when it lists none (nothing to
    place)."""
    keys = list(episode_keys)
    if not keys:
        return None
    return TEMPLATE_LAYOUT if TEMPLATE_MARKER in keys else TOP_LEVEL_LAYOUT


def episode_feature_path(layout: str | None, key: str) -> str:
    """Full flat path of episode-level feature ``key`` in a dataset of ``layout``."""
    return f"{TEMPLATE_LAYOUT}/{key}" if layout == TEMPLATE_LAYOUT else key


def _leaf(spec: dict[str, Any] | None) -> dict[str, Any]:
    spec = spec or {}
    out = {"class": spec.get("class"), "dtype": spec.get("dtype"), "shape": spec.get("shape")}
    if spec.get("encoding"):
        out["encoding"] = spec["encoding"]
    return out


def _flat_features(raw: dict[str, Any]) -> dict[str, dict[str, Any]]:
    features: dict[str, dict[str, Any]] = {}
    for key, spec in (raw.get("observation") or {}).items():
        features[f"steps/observation/{key}"] = _leaf(spec)
    action = raw.get("action") or {}
    if action.get("type") == "dict":
        for key, spec in action["keys"].items():
            features[f"steps/action/{key}"] = _leaf(spec)
    elif action:
        features["steps/action"] = _leaf(action)
    for key, spec in (raw.get("step_keys") or {}).items():
        leaf = _leaf(spec)
        default = RLDS_STEP_DEFAULTS.get(f"steps/{key}")
        if default and leaf["dtype"] is None:
            leaf = {**default, "assumed": "RLDS default type (partial spec)"}
        features[f"steps/{key}"] = leaf
    episode = raw.get("episode_metadata") or {}
    layout = episode_layout(episode)
    for key, spec in episode.items():
        features[episode_feature_path(layout, key)] = _leaf(spec)
    return features


def _number(value: str) -> float | None:
    value = (value or "").strip()
    return float(value) if value else None


def build_catalog(reference_dir: str) -> dict[str, Any]:
    """Build the catalog dict from shared/data/oxe_catalog (feature specs, sizes, stats, mixes)."""
    with open(os.path.join(reference_dir, "oxe_feature_specs.json")) as f:
        specs = json.load(f)["datasets"]
    with open(os.path.join(reference_dir, "oxe_sizes.csv")) as f:
        sizes = {row["name"]: row for row in csv.DictReader(f)}
    with open(os.path.join(reference_dir, "mixtures_reference.json")) as f:
        mixes = json.load(f)
    remix_counts = mixes.get("remix_train_frame_counts", {})
    datasets = {}
    for name, raw in sorted(specs.items()):
        row = sizes.get(name, {})
        size_source = row.get("source", "")
        entry: dict[str, Any] = {
            "name": name,
            "version": raw.get("version"),
            "completeness": "full"
            if str(raw.get("completeness", "")).startswith("full")
            else "partial",
            "spec_source": raw.get("source"),
            "features": _flat_features(raw),
            "episode_layout": episode_layout(raw.get("episode_metadata") or {}),
            "splits": raw.get("splits") or {},
            "language_fields": raw.get("language_fields"),
            "in_octo_mix": bool(raw.get("in_octo_25_mix")),
            "octo_config": {k: v for k, v in (raw.get("octo_config") or {}).items()},
            "notes": raw.get("notes") or [],
        }
        episodes = _number(row.get("episodes"))
        entry["episodes"] = (
            {"value": int(episodes), "source": f"oxe_sizes.csv: {size_source}"}
            if episodes
            else None
        )
        size_gib = _number(row.get("size_gb"))
        entry["size_gib"] = (
            {"value": size_gib, "source": f"oxe_sizes.csv: {size_source}"} if size_gib else None
        )
        steps = _number(row.get("steps"))
        transitions = None
        if steps:
            transitions = {"value": int(steps), "source": f"oxe_sizes.csv: {size_source}"}
        elif raw.get("published_stats"):
            stat = raw["published_stats"][0]
            transitions = {
                "value": int(stat["num_transitions"]),
                "source": f"published dataset statistics ({stat['source']}); "
                f"{stat['num_trajectories']} trajectories",
            }
            if episodes and int(stat["num_trajectories"]) != int(episodes):
                # the count covers a subset (kuka: its successful episodes, the ones trained on)
                entry["trained_episodes"] = {
                    "value": int(stat["num_trajectories"]),
                    "source": f"published dataset statistics ({stat['source']}): the episodes "
                    f"its {int(stat['num_transitions'])} transitions come from (the raw dataset "
                    f"has {int(episodes)})",
                }
        elif name in remix_counts:
            transitions = {
                "value": int(remix_counts[name]),
                "source": "Re-Mix train frame counts (jhejna/remix, via mixtures_reference.json; train split, often the first 95%)",
            }
        entry["transitions"] = transitions
        entry["cameras"] = sorted(
            k.split("/", 2)[2]
            for k, v in entry["features"].items()
            if k.startswith("steps/observation/") and v.get("class") == "Image"
        )
        datasets[name] = entry
    _estimate_missing_octo_counts(datasets, mixes)
    return {
        "sources": {
            "feature_specs": "shared/data/oxe_catalog/oxe_feature_specs.json (per-dataset 'spec_source')",
            "sizes": "shared/data/oxe_catalog/oxe_sizes.csv (per-row source)",
            "frame_counts": "shared/data/oxe_catalog/mixtures_reference.json remix_train_frame_counts",
        },
        "datasets": datasets,
    }


# Octo report (shared/reference/octo-paper.tex), Table "Octo Pretraining Dataset Mixture": the
# share of each dataset in a training batch. Used only to estimate counts no public source gives.
OCTO_TABLE_SHARES = {"nyu_door_opening_surprising_effectiveness": 0.001}


def _estimate_missing_octo_counts(datasets: dict[str, Any], mixes: dict[str, Any]) -> None:
    """Back-solve a missing transition count from the report's share and Octo's weights:
    w n / (S + w n) = share, with S the weighted count of the other 24 datasets."""
    soup = dict(reversed(mixes["octo"]["oxe_magic_soup"]))  # first weight wins, as in Octo
    for name, share in OCTO_TABLE_SHARES.items():
        entry = datasets.get(name)
        if entry is None or entry["transitions"] is not None:
            continue
        others = sum(
            w * datasets[n]["transitions"]["value"]
            for n, w in soup.items()
            if n != name and datasets.get(n, {}).get("transitions")
        )
        w = soup[name]
        value = int(round(share * others / (w * (1 - share))))
        entry["transitions"] = {
            "value": value,
            "source": (
                f"ESTIMATE: back-solved from the Octo report's mixture table ({share:.1%} of batches at "
                f"multiplier {w}); the table's one significant digit makes it uncertain by about +-50%"
            ),
            "estimated": True,
        }
