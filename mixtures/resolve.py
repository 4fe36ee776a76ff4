"""Resolve a mixture against a data dir (or the catalog): sizes, coverage, sampling shares.

For each dataset: its transitions (from the standardized data's statistics when DATA_DIR holds
it, else the project catalog, saying which), the multiplier after the "diverse" doubling, the
sampling share (Octo's balanced weights: multiplier x transitions, normalized; or the
multipliers themselves normalized when balance is off), and its wrist-camera and language
coverage. Datasets the curation rules or filters exclude are listed with the reason.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from mixtures.mixture import Mixture
from oxe_pipeline import stats
from oxe_pipeline.core import files, schema
from oxe_pipeline.io import catalog, rlds
from standardizers import registry
from standardizers.spec import Rejection, Standardizer


@dataclasses.dataclass
class ResolvedDataset:
    """One dataset of a resolved mixture. Coverage values are shares of frames in [0, 1]."""

    name: str
    multiplier: float
    transitions: int | None
    episodes: int | None
    source: str  # "data: PATH" or "catalog: ..."
    has_wrist: float
    has_language: float
    action_encoding: str
    share: float = 0.0
    path: str | None = None
    fingerprint: str | None = None
    statistics: dict[str, Any] | None = None
    estimated: bool = False  # the transition count is an estimate (the catalog says which)


@dataclasses.dataclass
class Resolution:
    mixture: Mixture
    datasets: list[ResolvedDataset]
    excluded: list[tuple[str, str]]
    missing: list[str] = dataclasses.field(default_factory=list)  # named, not in the data dir

    @property
    def wrist_share(self) -> float:
        """Share of sampled frames that have a real wrist camera."""
        return sum(d.share * d.has_wrist for d in self.datasets)

    @property
    def language_share(self) -> float:
        """Share of sampled frames that have a language instruction."""
        return sum(d.share * d.has_language for d in self.datasets)

    def as_json(self) -> dict[str, Any]:
        return {
            "mixture": self.mixture.name,
            "balance": self.mixture.balance,
            "datasets": [
                {
                    "name": d.name,
                    "multiplier": d.multiplier,
                    "transitions": d.transitions,
                    "episodes": d.episodes,
                    "share": d.share,
                    "has_wrist": d.has_wrist,
                    "has_language": d.has_language,
                    "action_encoding": d.action_encoding,
                    "source": d.source,
                }
                for d in self.datasets
            ],
            "excluded": [{"name": n, "reason": r} for n, r in self.excluded],
            "wrist_share": self.wrist_share,
            "language_share": self.language_share,
        }


def find_in_data_dir(data_dir: str, name: str) -> str | None:
    """DATA_DIR/NAME/VERSION of the newest finished version, or None."""
    base = files.join(data_dir, name)
    if not files.isdir(base):
        return None
    versions = [
        v
        for v in files.listdir(base)
        if not v.startswith(".") and rlds.is_published(files.join(base, v))
    ]
    if not versions:
        return None
    return files.join(base, max(versions, key=_version_key))


def _not_found(data_dir: str, name: str) -> str:
    """Why NAME is not in DATA_DIR, and what to do: convert it, or publish a copy that lacks
    only its commit marker (a dataset copied into a bucket with ordinary tools)."""
    base = files.join(data_dir, name)
    copies = []
    if files.isdir(base):
        for v in files.listdir(base):
            if not v.startswith(".") and files.exists(files.join(base, v, "dataset_info.json")):
                copies.append(files.join(base, v))
    if copies:
        return (
            f"found {copies[-1]} without its commit marker ({schema.COMMIT_FILE}), as a copy "
            f"made with gsutil or aws s3 cp is; check and publish it: oxe publish {copies[-1]}"
        )
    return f"not found in {data_dir} (convert it first: oxe convert {name} ...)"


def _version_key(v: str):
    try:
        return tuple(int(p) for p in v.split("."))
    except ValueError:
        return (0,)


def resolve(
    mixture: Mixture, data_dir: str | None = None, *, require_data: bool = False
) -> Resolution:
    """Resolve ``mixture``; with ``require_data``, a dataset missing from DATA_DIR is excluded
    (for building a manifest) instead of falling back to the catalog (for inspecting)."""
    kept: list[ResolvedDataset] = []
    excluded: list[tuple[str, str]] = []
    missing: list[str] = []
    entries = registry.entries()
    for item in mixture.datasets:
        entry = entries.get(item.name)
        if isinstance(entry, Rejection):
            excluded.append((item.name, f"rejected ({entry.category}): {entry.reason}"))
            continue
        if entry is None and (data_dir is None or find_in_data_dir(data_dir, item.name) is None):
            excluded.append((item.name, "unknown: no standardizer and not in the data dir"))
            missing.append(item.name)
            continue
        if item.weight == 0:
            excluded.append((item.name, "multiplier 0"))
            continue
        path = find_in_data_dir(data_dir, item.name) if data_dir else None
        if path is None and require_data:
            excluded.append((item.name, _not_found(data_dir, item.name)))
            missing.append(item.name)
            continue
        resolved = _from_data(item, path) if path else _from_catalog(item, entry)
        reason = _excluded_by_rules(mixture, resolved, entry)
        if reason:
            excluded.append((item.name, reason))
            continue
        if resolved.transitions is None:
            excluded.append(
                (item.name, "no transition count in the catalog; convert it to count it")
            )
            continue
        kept.append(resolved)
    if not kept:
        return Resolution(mixture, kept, excluded, missing)
    if mixture.balance:
        weights = [d.multiplier * d.transitions for d in kept]
    else:
        weights = [d.multiplier for d in kept]
    total = sum(weights)
    for d, w in zip(kept, weights, strict=True):
        d.share = w / total if total > 0 else 0.0
    return Resolution(mixture, kept, excluded, missing)


def _from_data(item, path: str) -> ResolvedDataset:
    st, _ = stats.load_statistics(path)
    encoding = rlds.read_conversion(path).get(
        "action_encoding", st.get("action_encoding") or "eef_delta"
    )
    return ResolvedDataset(
        name=item.name,
        multiplier=item.weight,
        transitions=int(st["num_transitions"]),
        episodes=int(st["num_trajectories"]),
        source=f"data: {path} (split {st.get('split_basis', 'train')})",
        has_wrist=float(st.get("cameras", {}).get("wrist_share", 0.0)),
        has_language=float(st.get("language", {}).get("frame_share", 0.0)),
        action_encoding=encoding,
        path=path,
        fingerprint=st.get("fingerprint"),
        statistics=st,
    )


def _from_catalog(item, entry: Standardizer | None) -> ResolvedDataset:
    info = catalog.load()["datasets"].get(item.name) or {}
    counted = info.get("transitions")
    has_wrist = 1.0 if entry is not None and entry.cameras.wrist else 0.0
    has_language = 1.0 if entry is not None and entry.language else 0.0
    return ResolvedDataset(
        name=item.name,
        multiplier=item.weight,
        transitions=int(counted["value"]) if counted else None,
        # the episodes the transition count covers (kuka's successes), else the raw count
        episodes=(info.get("trained_episodes") or info.get("episodes") or {}).get("value"),
        source=f"catalog: {counted['source']}" if counted else "catalog: no count",
        estimated=bool(counted and counted.get("estimated")),
        has_wrist=has_wrist,
        has_language=has_language,
        action_encoding=entry.action.encoding if entry is not None else "unknown",
    )


def _excluded_by_rules(mixture: Mixture, d: ResolvedDataset, entry) -> str | None:
    if "require_eef_delta" in mixture.rules and d.action_encoding != "eef_delta":
        return f"rule require_eef_delta: actions are {d.action_encoding}"
    if "require_images" in mixture.rules and entry is not None and isinstance(entry, Standardizer):
        if not (entry.cameras.primary or entry.cameras.wrist):
            return "rule require_images: no image stream"
    f = mixture.filters
    if "action_encoding" in f and d.action_encoding != f["action_encoding"]:
        return f"filter action_encoding = {f['action_encoding']}: is {d.action_encoding}"
    if f.get("has_language") is True and d.has_language == 0:
        return "filter has_language: no language instructions"
    if f.get("has_language") is False and d.has_language > 0:
        return "filter has_language = false: has language"
    if f.get("has_wrist") is True and d.has_wrist == 0:
        return "filter has_wrist: no wrist camera"
    if f.get("has_wrist") is False and d.has_wrist > 0:
        return "filter has_wrist = false: has a wrist camera"
    return None
