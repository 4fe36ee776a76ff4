"""Generate small, real TFDS datasets in the exact raw schema of any OXE dataset.

``generate_dataset("fractal20220817_data", out_dir)`` writes ``out_dir/NAME/VERSION/`` with the
dataset's real keys, shapes, dtypes and image encodings (from the project catalog, or a feature
spec you pass), deterministic by seed. The content is the learnable scene of
``oxe_pipeline.scene`` laid out in *that dataset's* raw conventions: the generator runs the
dataset's standardizer backwards (``standardizers.expr`` inversion and each gripper rule's
inverse), so e.g. fractal gets relative +-1 gripper commands and taco_play -1/+1 with +1 = open.
Standardizing the sample must give back the canonical scene; tests check that.

Choices for partial specs (no shape for non-image observations): a float32 vector as wide as
the standardizer reads (the largest slice end), else 8 wide; RLDS step keys get their RLDS types
(``sample_specs``, whose names are importable from here too).

Episode-level features go where the real dataset keeps them: the catalog keys them by their full
path (``catalog.episode_layout`` decides it), so an RLDS-template dataset gets an
``episode_metadata`` dict and kuka a top-level ``success`` beside ``steps``. A boolean ``success``
is False for every third episode (index 1, 4, 7, ...), so a success filter has failures to count.
"""

from __future__ import annotations

import os
import zlib
from typing import Any

import numpy as np

from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.io import catalog, rlds_write
from oxe_pipeline.io.image_codec import encode_jpeg
from oxe_pipeline.synth import scene
from oxe_pipeline.synth.sample_specs import (
    feature_specs,
    features_from_spec,
    nest,
    resolve_spec,
)
from standardizers import expr as E
from standardizers import registry
from standardizers.gripper import get_rule
from standardizers.spec import Gripper, Standardizer

__all__ = [  # what callers import from here (the feature specs defined in sample_specs)
    "canonical_episodes",
    "feature_specs",
    "features_from_spec",
    "generate_dataset",
    "make_raw_episode",
    "raw_episode",
    "resolve_spec",
]


def _seed(name: str, seed: int, split: str, index: int) -> np.random.Generator:
    return np.random.default_rng(
        [seed, zlib.crc32(name.encode()), zlib.crc32(split.encode()), index]
    )


def _tint(name: str) -> tuple[int, int, int]:
    h = zlib.crc32(name.encode())
    return (90 + h % 80, 90 + (h >> 8) % 80, 90 + (h >> 16) % 80)


def make_raw_episode(
    name: str,
    spec: dict[str, dict[str, Any]],
    std: Standardizer | None,
    canonical: scene.CanonicalEpisode,
    rng: np.random.Generator,
    *,
    split: str,
    index: int,
    render: bool = True,
    flat: bool = False,
) -> dict[str, Any]:
    """One canonical episode -> a raw episode dict ready for ``FeaturesDict.serialize_example``.

    ``render=False`` leaves every image as empty bytes (for tests of non-image values);
    ``flat=True`` returns the parsed form ``{"steps": {path: array}, "episode_metadata": {...}}``
    that ``EpisodeParser`` produces, without serializing."""
    length = canonical.length
    step_specs = {p.removeprefix("steps/"): s for p, s in spec.items() if p.startswith("steps/")}
    numeric = {
        p: s
        for p, s in step_specs.items()
        if s["class"] != "Image" and s["dtype"] not in ("string",)
    }
    widths = {p: E.feature_width(s["shape"]) for p, s in numeric.items()}
    writer = E.RawWriter(length, widths)
    if std is not None:
        _write_standardized_parts(std, canonical, writer, rng)
    steps: dict[str, Any] = {}
    for path, s in numeric.items():
        shape = tuple(s["shape"])
        if path in writer.arrays:
            value = writer.arrays[path]
        else:
            value = _filler(path, s, length, rng)
        steps[path] = _cast(value.reshape((length, *shape)), s["dtype"])
    roles = {}
    if std is not None:
        roles = {key: role for role, key in std.cameras.items() if key}
    tint = _tint(name)
    for path, s in step_specs.items():
        if s["class"] == "Image" or (
            s["dtype"] == "uint8" and len(s["shape"] or []) == 3 and path.startswith("observation/")
        ):
            if not render:
                steps[path] = [b""] * length
                continue
            role = roles.get(path)
            view = {"primary": "top", "wrist": "wrist"}.get(role, "side")
            frames = scene.render(canonical, tuple(s["shape"]), view=view, tint=tint)
            if canonical.edit_frames is not None:
                frames = canonical.edit_frames(frames, role)
            if s["dtype"] == "float32":  # a depth map in metres, stored as TFDS does
                depth = (frames[..., :1].astype(np.float32) / 255.0) * 2.0
                steps[path] = [_encode_png(d.view(np.uint8)) for d in depth]
            elif s["class"] != "Image":
                steps[path] = frames
            elif (s.get("encoding") or "jpeg") == "png" or frames.shape[-1] != 3:
                steps[path] = [_encode_png(fr) for fr in frames]
            else:
                steps[path] = [encode_jpeg(fr, quality=90) for fr in frames]
    lang_key = std.language_key if std is not None else None
    for path, s in step_specs.items():
        if s["dtype"] != "string":
            if path == lang_key and s["dtype"] and s["dtype"].startswith("int"):
                steps[path] = np.stack([_codepoints(canonical.instruction, s["shape"])] * length)
            continue
        text = canonical.instruction if ("instruction" in path or path == lang_key) else ""
        steps[path] = [text.encode()] * length
    steps["is_first"] = np.arange(length) == 0
    steps["is_last"] = np.arange(length) == length - 1
    if "is_terminal" in step_specs:
        steps["is_terminal"] = np.arange(length) == length - 1
    if "reward" in step_specs:
        steps["reward"] = (np.arange(length) == length - 1).astype(np.float32)
    if "discount" in step_specs:
        steps["discount"] = np.ones(length, np.float32)
    steps = {k: v for k, v in steps.items() if k in step_specs}
    metadata = {}
    for path, s in spec.items():
        if path.startswith("steps/"):
            continue
        metadata[path] = _metadata_value(path, s, name, split, index)
    if flat:
        return {
            "steps": {
                k: np.asarray(v, dtype=object) if isinstance(v, list) else v
                for k, v in steps.items()
            },
            "episode_metadata": metadata,
        }
    return {"steps": nest(steps), **nest(metadata)}


def _write_standardized_parts(
    std: Standardizer, canonical: scene.CanonicalEpisode, writer: E.RawWriter, rng
) -> None:
    exprs = std.expressions()
    if "proprio" in exprs:
        e = exprs["proprio"]
        width = e.width(writer.widths) or 7
        value = np.zeros((canonical.length, width))
        src = canonical.proprio()
        if std.motion is not None and std.motion.columns():
            # the pose laid out as the datasheet says its proprio holds it (a quaternion, a
            # rotation vector, a closed-polarity gripper), so the sample reads like the real data
            src = std.motion.proprio_of(src, width)
        value[:, : min(width, src.shape[1])] = src[:, :width]
        e.invert(value, writer)
    sources = {
        "translation": canonical.action[:, 0:3],
        "rotation": canonical.action[:, 3:6],
        "joints": canonical.joints,
        "left_joints": canonical.joints[:, :6],
        "right_joints": canonical.joints[:, 1:7],
    }
    for name, part, width in std.action.parts:
        if isinstance(part, Gripper):
            if part.source is None:
                continue
            absolute = canonical.action[:, 6]
            raw = np.asarray(get_rule(part.rule).inverse(absolute, rng), dtype=np.float64)
            E.parse(part.source).invert(raw[:, None], writer)
        else:
            E.parse(part).invert(sources[name][:, :width], writer)


def _filler(path: str, s: dict, length: int, rng) -> np.ndarray:
    shape = tuple(s["shape"])
    n = int(np.prod(shape)) if shape else 1
    dtype = s["dtype"]
    if dtype == "bool":
        return np.zeros((length, n))
    if dtype.startswith("int") or dtype.startswith("uint"):
        return np.zeros((length, n))
    return rng.normal(0.0, 0.1, size=(length, n))


def _cast(value: np.ndarray, dtype: str) -> np.ndarray:
    if dtype == "bool":
        return value > 0.5
    return value.astype(np.dtype(dtype))


def _codepoints(text: str, shape) -> np.ndarray:
    n = int(np.prod(shape)) if shape else len(text)
    out = np.zeros(n, np.int32)
    codes = [ord(c) for c in text][:n]
    out[: len(codes)] = codes
    return out.reshape(shape)


def _encode_png(frame: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    img = frame[..., 0] if frame.shape[-1] == 1 else frame
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def _metadata_value(path: str, s: dict, name: str, split: str, index: int):
    key = path.rsplit("/", 1)[-1]
    dtype = s.get("dtype") or "string"
    if key == "file_path":
        return f"/synthetic/{name}/{split}/episode_{index:05d}.npy".encode()
    if key in ("episode_id", "episode_index"):
        return index if dtype != "string" else str(index).encode()
    if dtype == "string":
        return b""
    if dtype == "bool":
        return key.startswith("has_") or (key == "success" and index % 3 != 1)
    shape = tuple(s.get("shape") or ())
    return np.zeros(shape, np.dtype(dtype)) if shape else np.dtype(dtype).type(0)


def generate_dataset(
    name: str,
    out_dir: str,
    *,
    spec: dict[str, dict[str, Any]] | None = None,
    std: Standardizer | None | str = "registry",
    episodes: dict[str, int] | None = None,
    length: tuple[int, int] = (18, 26),
    seed: int = 0,
    version: str | None = None,
    mutate=None,
    plant=None,
) -> str:
    """Write a sample of dataset ``name`` to ``out_dir/NAME/VERSION`` and return that path.

    spec: flat raw feature spec (default: the project catalog's); std: the standardizer whose
    conventions the raw values follow (default: the registry's, when it has one; None: generic
    values); episodes: split -> count (default: the spec's split names, 4 train / 2 others);
    length: (min, max) steps per episode; mutate: ``f(raw_episode, split, index) -> raw_episode``
    applied before serialization (tests use it to build bad inputs); plant:
    ``f(canonical, split, index) -> canonical`` applied to each canonical episode before it is
    written (planted defects that survive conversion, ``oxe_pipeline.synth.defects``). Same
    arguments, same bytes.
    """
    if spec is None:
        spec = catalog.feature_spec(name)
        version = version or catalog.get(name).get("version")
    if isinstance(std, str):
        entry = registry.entries().get(name)
        std = entry if isinstance(entry, Standardizer) else None
    spec = resolve_spec(spec, std)
    if not any(p.startswith("steps/") for p in spec):
        raise OxeError(f"{name}: the feature spec has no step features")
    if std is not None:
        std.validate_source(*feature_specs(spec))
    version = version or "1.0.0"
    if episodes is None:
        known = list((catalog.load()["datasets"].get(name) or {}).get("splits") or {}) or [
            "train",
            "val",
        ]
        episodes = {split: 4 if split == "train" else 2 for split in known}
    features = features_from_spec(spec)
    writer = features_from_spec(spec, for_writing=True)
    target = os.path.join(out_dir, name, version)
    os.makedirs(target, exist_ok=True)
    split_shards = {}
    for split, count in episodes.items():
        records = []
        for i in range(count):
            rng = _seed(name, seed, split, i)
            n = int(rng.integers(length[0], length[1] + 1))
            canonical = scene.make_episode(rng, n)
            if plant is not None:
                canonical = plant(canonical, split, i)
            raw = make_raw_episode(name, spec, std, canonical, rng, split=split, index=i)
            if mutate is not None:
                raw = mutate(raw, split, i)
            records.append(rlds_write.serialize_episode(writer, raw))
        path = os.path.join(target, rlds_write.shard_filename(name, split, 0, 1))
        num_bytes = rlds_write.write_records_atomically(path, records)
        split_shards[split] = [(count, num_bytes)]
    rlds_write.write_dataset_metadata(
        target,
        name=name,
        version=version,
        features=features,
        split_shards=split_shards,
        description=f"Synthetic sample of {name} in its raw RLDS schema, generated by oxe-pipeline (seed {seed}).",
    )
    return target


def raw_episode(
    name: str, length: int = 12, *, seed: int = 0, render: bool = False
) -> tuple[dict, scene.CanonicalEpisode]:
    """One raw episode of catalog dataset ``name`` in parsed (flat) form, and its canonical scene,
    built in memory (nothing written). For tests that poke at raw values."""
    entry = registry.entries().get(name)
    std = entry if isinstance(entry, Standardizer) else None
    spec = resolve_spec(catalog.feature_spec(name), std)
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    canonical = scene.make_episode(rng, length)
    raw = make_raw_episode(
        name, spec, std, canonical, rng, split="train", index=0, render=render, flat=True
    )
    return raw, canonical


def canonical_episodes(
    name: str, *, split: str, count: int, length=(18, 26), seed: int = 0
) -> list[scene.CanonicalEpisode]:
    """The canonical episodes behind ``generate_dataset`` (same seeds), for tests and evaluation."""
    out = []
    for i in range(count):
        rng = _seed(name, seed, split, i)
        n = int(rng.integers(length[0], length[1] + 1))
        out.append(scene.make_episode(rng, n))
    return out
