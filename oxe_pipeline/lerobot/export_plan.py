"""What an export writes, decided before any episode is read: the sources (one standardized
dataset, or every dataset of a mixture manifest with its weight), the target layout (cameras
and their sizes, action and proprio widths, fps) and the files, each a run of episodes of one
source split.

Episodes are numbered split by split (every source's ``train`` episodes, then every source's
``val``...), so each split is one contiguous range in info.json's ``splits``. A mixture's QA
masks (``exclude_qa``) leave their episodes out, as the training stream does.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
from typing import Any

from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.io import rlds
from oxe_pipeline.lerobot import v3_layout
from oxe_pipeline.stream import manifest as manifest_mod
from oxe_pipeline.stream import qa_masks

FPS_TABLE = os.path.join(os.path.dirname(__file__), "control_fps.json")
LEROBOT_SOURCE_FILE = "lerobot_source.json"  # beside a LeRobot dataset read for conversion


@dataclasses.dataclass(frozen=True)
class Source:
    """One standardized dataset of the export: name, path, sampling weight (None outside a
    mixture), control fps, conversion layout and its episodes per split (QA exclusions out)."""

    name: str
    path: str
    weight: float | None
    fps: float
    layout: dict[str, Any]
    action_encoding: str
    episodes: dict[str, list[int]]


@dataclasses.dataclass(frozen=True)
class ExportFile:
    """One data file (and one video file per camera): episodes ``indices`` of a source's split,
    numbered from ``first_episode`` in the export."""

    number: int
    source: int
    split: str
    indices: tuple[int, ...]
    first_episode: int

    @property
    def name(self) -> str:
        """The file's stem in the staging folder: ``file-000042``."""
        return f"file-{self.number:06d}"


@dataclasses.dataclass(frozen=True)
class ExportPlan:
    """The whole export: sources, target layout, fps, files, splits (LeRobot's "a:b" ranges)."""

    sources: tuple[Source, ...]
    cameras: dict[str, tuple[int, int]]
    action_dim: int
    proprio_dim: int
    fps: int
    files: tuple[ExportFile, ...]
    splits: dict[str, str]
    mixture: str | None

    @property
    def encodings(self) -> list[str]:
        """The action encodings of the sources, in source order."""
        return [s.action_encoding for s in self.sources]

    def fingerprint(self, options: dict[str, Any]) -> str:
        """A hash of everything that decides the bytes: sources (with content fingerprints),
        layout, files and the output options."""
        payload = {
            "plan": dataclasses.asdict(self),
            "options": options,
            "content": [_content(s.path) for s in self.sources],
        }
        blob = json.dumps(payload, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def _content(path: str) -> str:
    """The content fingerprint of a standardized dataset (its statistics cache key)."""
    from oxe_pipeline import stats  # the package's statistics entry point

    return stats.current_fingerprint(path)


@functools.cache
def _fps_table() -> dict[str, float]:
    with open(FPS_TABLE) as f:
        return json.load(f)["fps"]


def control_fps(name: str, path: str) -> float | None:
    """A dataset's control frequency: from a LeRobot source's own fps (recorded beside the
    source conversion read), else the OXE table (control_fps.json), else None."""
    conv = rlds.read_conversion(path)
    side = files.join(conv.get("source_path", ""), LEROBOT_SOURCE_FILE)
    if conv.get("source_path") and files.exists(side):
        return float(files.read_json(side)["fps"])
    for key in (conv.get("standardizer"), conv.get("source_name"), name):
        if key and key in _fps_table():
            return float(_fps_table()[key])
    return None


def _source(name: str, path: str, weight: float | None, entry: dict | None) -> Source:
    if not rlds.is_published(path):
        raise OxeError(f"{name}: {path} is not a standardized dataset (no dataset_info.json)")
    conv = rlds.read_conversion(path)
    if "layout" not in conv:
        raise OxeError(
            f"{name}: {path} has no {schema.CONVERSION_FILE}; convert it with oxe convert"
        )
    src = rlds.open_source(path)
    episodes = {}
    for split in src.splits:
        dropped = qa_masks.excluded_indices(entry, split) if entry else set()
        episodes[split] = [i for i in range(src.num_episodes(split)) if i not in dropped]
    fps = control_fps(name, path)
    return Source(
        name=name,
        path=path,
        weight=weight,
        fps=fps or 0.0,
        layout=conv["layout"],
        action_encoding=conv.get("action_encoding", "eef_delta"),
        episodes=episodes,
    )


def sources_of(target: str) -> tuple[list[Source], str | None, dict[str, Any] | None]:
    """(sources, mixture name, stream settings) of what ``oxe export`` was given: a
    standardized dataset directory, or a mixture manifest JSON (``oxe mix build``)."""
    if target.endswith(".json") and files.exists(target) and not files.isdir(target):
        man = manifest_mod.load_manifest(target)
        srcs = [_source(d["name"], d["path"], d["weight"], d) for d in man["datasets"]]
        return srcs, man["mixture"]["name"], man["stream"]
    name = rlds.read_conversion(target).get("standardizer") or files.basename(files.dirname(target))
    return [_source(name, target, None, None)], None, None


def plan(
    target: str, *, fps: int | None = None, episodes_per_file: int = 64, max_episodes=None
) -> ExportPlan:
    """The export plan of a dataset directory or a manifest; OxeError when the fps is unknown
    or the sources disagree on it (pass ``fps``), naming the datasets."""
    sources, mixture, stream = sources_of(target)
    if max_episodes is not None:
        sources = [
            dataclasses.replace(s, episodes={k: v[:max_episodes] for k, v in s.episodes.items()})
            for s in sources
        ]
    rate = fps or _common_fps(sources)
    cameras = _cameras(sources, stream)
    splits_order = _split_order(sources)
    out_files, ranges, n = [], {}, 0
    for split in splits_order:
        start = n
        for si, src in enumerate(sources):
            eps = src.episodes.get(split, [])
            for k in range(0, len(eps), episodes_per_file):
                chunk = tuple(eps[k : k + episodes_per_file])
                out_files.append(ExportFile(len(out_files), si, split, chunk, n))
                n += len(chunk)
        if n > start:
            ranges[split] = f"{start}:{n}"
    return ExportPlan(
        sources=tuple(sources),
        cameras=cameras,
        action_dim=max(s.layout["action_dim"] for s in sources),
        proprio_dim=max(s.layout["proprio_dim"] for s in sources),
        fps=rate,
        files=tuple(out_files),
        splits=ranges,
        mixture=mixture,
    )


def _common_fps(sources: list[Source]) -> int:
    rates = {s.name: s.fps for s in sources}
    unknown = [n for n, r in rates.items() if not r]
    if unknown:
        raise OxeError(
            f"no control frequency known for {', '.join(unknown)} (not in "
            f"{os.path.basename(FPS_TABLE)}); pass --fps N"
        )
    if len(set(rates.values())) > 1:
        listed = ", ".join(f"{n} {r:g} Hz" for n, r in rates.items())
        raise OxeError(
            f"the datasets run at different rates ({listed}); a LeRobot dataset has one fps: "
            "pass --fps N (each episode's own rate is kept in meta/oxe_export.json)"
        )
    rate = next(iter(rates.values()))
    if rate != int(rate):
        raise OxeError(
            f"{sources[0].name} runs at {rate:g} Hz; LeRobot needs a whole fps: pass --fps"
        )
    return int(rate)


def _cameras(sources: list[Source], stream: dict | None) -> dict[str, tuple[int, int]]:
    """Camera role -> (h, w) of the export: every role some source stores, at the size the
    mixture streams it (a manifest) or the size the sources store it (they must agree)."""
    roles = [r for r in schema.CAMERA_ROLES if any(r in s.layout["image_sizes"] for s in sources)]
    out = {}
    for role in roles:
        sized = (stream or {}).get("image_sizes", {}).get(role)
        if isinstance(sized, list | tuple):
            out[role] = (int(sized[0]), int(sized[1]))
            continue
        sizes = {
            tuple(s.layout["image_sizes"][role]) for s in sources if role in s.layout["image_sizes"]
        }
        out[role] = max(sizes)  # sources of other sizes are resized to the largest
    return out


def _split_order(sources: list[Source]) -> list[str]:
    order: list[str] = []
    for s in sources:
        order += [k for k in s.episodes if k not in order]
    return sorted(order, key=lambda k: (k != "train", order.index(k)))


def camera_keys(plan_: ExportPlan) -> list[str]:
    """The LeRobot camera features of a plan, in role order."""
    return [v3_layout.camera_key(r) for r in plan_.cameras]
