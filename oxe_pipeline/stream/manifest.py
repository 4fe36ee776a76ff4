"""The manifest: everything a training run needs to reproduce its data stream, in one JSON file.

``oxe mix build`` resolves a mixture against a data dir and writes: each dataset's path, content
fingerprint, statistics (for normalization), final sampling weight and layout; the datasets it
excluded and why; and the stream settings. Training reads only the manifest.
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any

from mixtures import load_mixture
from mixtures.resolve import resolve
from oxe_pipeline import stats
from oxe_pipeline.core import files, schema
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.core.settings_files import check_keys
from oxe_pipeline.io import rlds
from oxe_pipeline.stream import qa_masks

MANIFEST_VERSION = 1


CAMERA_OFF = "off"  # image_sizes = {wrist = "off"}: that camera is not streamed


def merge_stream(base: dict[str, Any], over: dict[str, Any] | None) -> dict[str, Any]:
    """Stream settings ``over`` laid on ``base``; image_sizes merge camera by camera."""
    out = {**base, **(over or {})}
    if "image_sizes" in (over or {}) and "image_sizes" in base:
        out["image_sizes"] = {**base["image_sizes"], **over["image_sizes"]}
    return out


@dataclasses.dataclass(frozen=True)
class StreamSettings:
    """How the stream samples. Defaults are Octo's pretraining settings.

    window: observation history length W; action_horizon: chunk length H; goal_relabeling:
    "uniform" (a uniformly chosen future step) or "none"; keep_both_tasks: probability a sample
    keeps both goal and language; max_frames_per_episode: subsample cap per pass (report: 100);
    shuffle_buffer: frames held, still encoded; normalization: "normal" or "bounds";
    image_sizes: role -> (h, w) of decoded frames, or "off" for a camera not streamed (a role
    not named keeps its default size); augment: crop + jitter; image_format: "uint8"
    (like Octo's loader: the model scales to [-1, 1] on the accelerator, and the host moves a
    quarter of the bytes) or "float" ([-1, 1] here); batch_size; seed; workers: decode threads;
    prefetch: batches ahead; reads_in_flight, read_ahead_mb: per dataset in an object store,
    the episodes read ahead of need and the MiB they may hold (``reads.py``; the defaults keep
    8 requests of a cloud bucket's tens of milliseconds in flight)."""

    window: int = 2
    action_horizon: int = 4
    goal_relabeling: str = "uniform"
    keep_both_tasks: float = 0.0
    max_frames_per_episode: int | None = 100
    shuffle_buffer: int = 100_000
    normalization: str = "normal"
    image_sizes: dict[str, tuple[int, int]] = dataclasses.field(
        default_factory=lambda: {
            r: schema.DEFAULT_IMAGE_SIZES[r] for r in schema.STREAMED_CAMERA_ROLES
        }
    )
    augment: bool = True
    image_format: str = "uint8"
    batch_size: int = 8
    seed: int = 0
    workers: int = 3
    prefetch: int = 4
    reads_in_flight: int = 8
    read_ahead_mb: float = 32.0
    train_split: str = "train"
    val_split: str = "val"
    holdout_fraction: float = 0.05

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StreamSettings:
        check_keys(data, {f.name for f in dataclasses.fields(cls)}, "stream settings")
        data = dict(data)
        if "image_sizes" in data:
            given = dict(data["image_sizes"])
            unknown = set(given) - set(schema.STREAMED_CAMERA_ROLES)
            if unknown:
                raise OxeError(
                    f"stream settings: image_sizes names cameras {sorted(unknown)}; "
                    f"it takes {', '.join(schema.STREAMED_CAMERA_ROLES)}"
                )
            sizes = {**cls().image_sizes, **given}  # a camera not named keeps its default size
            data["image_sizes"] = {
                k: tuple(v) if not isinstance(v, int) else (v, v)
                for k, v in sizes.items()
                if v not in (CAMERA_OFF, False, None)
            }
            if not data["image_sizes"]:
                raise OxeError("stream settings: image_sizes turns every camera off")
        return cls(**data)

    def replace(self, **changes) -> StreamSettings:
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["image_sizes"] = {
            k: list(self.image_sizes[k]) if k in self.image_sizes else CAMERA_OFF
            for k in schema.STREAMED_CAMERA_ROLES
        }
        return d


def build_manifest(
    mixture_name_or_file: str,
    data_dir: str,
    stream: dict[str, Any] | None = None,
    *,
    allow_missing: bool = False,
) -> dict[str, Any]:
    """Resolve a mixture against ``data_dir`` (datasets must be converted there) -> manifest dict.

    A dataset the mixture names that is not in ``data_dir`` is an error listing every missing
    one (a training run would silently lose it), unless ``allow_missing``: then it is left out
    and listed in ``excluded``."""
    mixture = load_mixture(mixture_name_or_file)
    given = merge_stream(mixture.stream, stream)
    settings = StreamSettings.from_dict(given)
    res = resolve(mixture, data_dir, require_data=True)
    if res.missing and not allow_missing:
        reasons = dict(res.excluded)
        copies = [f"{n}: {reasons[n]}" for n in res.missing if "commit marker" in reasons[n]]
        raise OxeError(
            f"mixture {mixture.name}: {len(res.missing)} of its datasets are not in {data_dir}: "
            f"{', '.join(res.missing)} (convert them there first: oxe convert NAME --src SRC "
            f"--out {data_dir}; or pass --allow-missing to build without them)"
            + "".join(f"; {c}" for c in copies)
        )
    if not res.datasets:
        reasons = "; ".join(f"{n}: {r}" for n, r in res.excluded) or "the mixture is empty"
        raise OxeError(f"mixture {mixture.name}: no dataset left to train on ({reasons})")
    datasets = []
    excluded = [{"name": n, "reason": r} for n, r in res.excluded]
    for d in res.datasets:
        not_streamed = _unstreamed_reason(d.statistics, settings)
        if not_streamed:
            excluded.append({"name": d.name, "reason": not_streamed})
        else:
            datasets.append(_with_qa_masks(_manifest_entry(d), mixture))
    if not datasets:
        reasons = "; ".join(f"{e['name']}: {e['reason']}" for e in excluded)
        raise OxeError(f"mixture {mixture.name}: no dataset left to train on ({reasons})")
    # a camera the settings do not size streams at its stored size where every dataset agrees
    named = set(given.get("image_sizes") or {})
    agreed = stored_image_sizes([d["layout"] for d in datasets])
    sizes = {**settings.image_sizes, **{r: v for r, v in agreed.items() if r not in named}}
    settings = settings.replace(
        image_sizes={r: v for r, v in sizes.items() if r in settings.image_sizes}
    )
    total = sum(d["weight"] for d in datasets)
    for d in datasets:  # renormalized over what is left
        d["weight"] = d["weight"] / total
    action_dim = max(d["layout"]["action_dim"] for d in datasets)
    proprio_dim = max(d["layout"]["proprio_dim"] for d in datasets)
    return {
        "manifest_version": MANIFEST_VERSION,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "mixture": {
            "name": mixture.name,
            "source": mixture.source,
            "balance": mixture.balance,
            "rules": list(mixture.rules),
            "filters": mixture.filters,
        },
        "datasets": datasets,
        "excluded": excluded,
        "action_dim": action_dim,
        "proprio_dim": proprio_dim,
        "action_encodings": sorted({d["action_encoding"] for d in datasets}),
        "stream": settings.as_dict(),
        "warnings": upsampling_warnings(datasets, settings),
        "schema_version": schema.SCHEMA_VERSION,
    }


def stored_image_sizes(layouts: list[dict[str, Any]]) -> dict[str, tuple[int, int]]:
    """Camera role -> (h, w) for the roles every dataset stores at the same size (their
    conversion layouts' ``image_sizes``)."""
    out = {}
    for role in schema.STREAMED_CAMERA_ROLES:
        sizes = {tuple(lay.get("image_sizes", {}).get(role) or ()) for lay in layouts}
        if len(sizes) == 1 and (size := sizes.pop()):
            out[role] = (int(size[0]), int(size[1]))
    return out


def upsampling_warnings(datasets: list[dict[str, Any]], settings: StreamSettings) -> list[str]:
    """One line per dataset and camera that the stream would decode larger than it is stored
    (upsampled: more pixels, no more detail)."""
    out = []
    for d in datasets:
        for role, (h, w) in settings.image_sizes.items():
            stored = d["layout"].get("image_sizes", {}).get(role)
            if stored and (h > stored[0] or w > stored[1]):
                out.append(
                    f"{d['name']}: its {role} camera is stored at {stored[0]}x{stored[1]} and "
                    f"would be streamed at {h}x{w} (upsampled); set the mixture's [stream] "
                    f"image_sizes = {{{role} = [{stored[0]}, {stored[1]}]}} to stream it as stored"
                )
    return out


STATISTICS_KEYS = ("mean", "std", "min", "max", "q01", "q99", "mask")


def _unstreamed_reason(st: dict[str, Any], settings: StreamSettings) -> str | None:
    """Why a dataset cannot be streamed (none of its cameras is), or None when it can."""
    cams = st.get("cameras", {})
    streamed = {
        "primary": cams.get("primary_share", 1.0) > 0,
        "wrist": cams.get("wrist_share", 0.0) > 0,
    }
    if any(has and role in settings.image_sizes for role, has in streamed.items()):
        return None
    real = [role for role, has in streamed.items() if has] or ["none"]
    return (
        f"none of its cameras ({', '.join(real)}) is streamed "
        f"(image_sizes: {', '.join(settings.image_sizes)})"
    )


def _manifest_entry(d) -> dict[str, Any]:
    """One resolved dataset (mixtures.resolve) -> its manifest entry: where it is, what it holds,
    its weight and the statistics the stream normalizes with."""
    conv = rlds.read_conversion(d.path)
    st = d.statistics
    return {
        "name": d.name,
        "path": files.absolute(d.path),
        "fingerprint": d.fingerprint,
        "weight": d.share,
        "multiplier": d.multiplier,
        "transitions": d.transitions,
        "episodes": d.episodes,
        "splits": {s: v["num_trajectories"] for s, v in st.get("splits", {}).items()},
        "action_encoding": conv.get("action_encoding", "eef_delta"),
        "layout": conv["layout"],
        "has_wrist": d.has_wrist,
        "has_language": d.has_language,
        "statistics": {
            "action": {k: st["action"][k] for k in STATISTICS_KEYS},
            "proprio": {k: st["proprio"][k] for k in STATISTICS_KEYS},
            "num_transitions": st["num_transitions"],
            "num_trajectories": st["num_trajectories"],
        },
    }


def _with_qa_masks(entry: dict[str, Any], mixture) -> dict[str, Any]:
    """The entry with the episode masks the mixture's QA filters ask for (qa_masks); a
    size-balanced weight shrinks with the frames they take out."""
    if not qa_masks.wants_qa(mixture.filters):
        return entry
    entry["qa"] = qa_masks.qa_entry(entry["name"], entry["path"], mixture.filters)
    if mixture.balance:
        entry["weight"] *= entry["qa"]["kept_fraction"]
    return entry


def write_manifest(manifest: dict[str, Any], path: str) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    files.write_json_atomically(path, manifest)


def load_manifest(path: str, *, verify: bool = True) -> dict[str, Any]:
    """Read a manifest; with ``verify``, every dataset must still be there with the same content
    fingerprint (a changed dataset would silently change the run)."""
    if not os.path.exists(path):
        raise OxeError(f"manifest {path} does not exist (build one with `oxe mix build`)")
    try:
        manifest = files.read_json(path)
    except ValueError as exc:
        raise OxeError(f"manifest {path} is not valid JSON: {exc}") from None
    if manifest.get("manifest_version") != MANIFEST_VERSION:
        raise OxeError(
            f"manifest {path}: version {manifest.get('manifest_version')} is not {MANIFEST_VERSION}"
        )
    if verify:
        for d in manifest["datasets"]:
            if not rlds.is_published(d["path"]):
                raise OxeError(f"manifest {path}: dataset {d['name']} is gone from {d['path']}")
            fp = stats.current_fingerprint(d["path"])
            if fp != d["fingerprint"]:
                raise OxeError(
                    f"manifest {path}: dataset {d['name']} at {d['path']} changed since the manifest was built "
                    f"(fingerprint {fp} != {d['fingerprint']}); rebuild it with `oxe mix build`"
                )
    return manifest


def settings_of(manifest: dict[str, Any], **overrides) -> StreamSettings:
    """The manifest's stream settings, with overrides."""
    return StreamSettings.from_dict(merge_stream(manifest["stream"], overrides))
