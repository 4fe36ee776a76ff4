"""The feature specs of generated samples: a partial catalog spec completed with the documented
choices (``samples``' module docstring), as ``rlds.FeatureSpec`` maps for validation and as the
TFDS FeaturesDict the sample is written with."""

from __future__ import annotations

from typing import Any

import numpy as np

from oxe_pipeline.io import rlds
from standardizers.spec import Standardizer

DEFAULT_WIDTH = 8


def resolve_spec(
    flat: dict[str, dict[str, Any]], std: Standardizer | None
) -> dict[str, dict[str, Any]]:
    """Fill the gaps of a partial spec (unknown shapes/dtypes) with the documented choices."""
    needed: dict[str, int] = {}
    if std is not None:
        for e in std.expressions().values():
            for ref in e.refs():
                if ref.index is not None:
                    w = ref.index + 1 if ref.index >= 0 else -ref.index
                elif ref.stop is not None:
                    w = ref.stop if ref.stop > 0 else DEFAULT_WIDTH
                else:
                    w = 0
                needed[ref.path] = max(needed.get(ref.path, 0), w)
    out = {}
    # a datasheet may name sub-features of a leaf the partial spec leaves undescribed
    # (droid's action_dict/cartesian_velocity): that leaf becomes those sub-features
    unknown = {
        p for p, s in flat.items() if s.get("shape") is None and s.get("class") in (None, "Tensor")
    }
    for key, width in needed.items():
        parent = next((p for p in unknown if f"steps/{key}".startswith(p + "/")), None)
        if parent is not None and f"steps/{key}" not in flat:
            flat = {k: v for k, v in flat.items() if k != parent}
            flat[f"steps/{key}"] = {
                "class": "Tensor",
                "dtype": "float32",
                "shape": [max(width, 1)],
                "chosen": f"sub-feature of {parent} named by the standardizer",
            }
    for path, spec in flat.items():
        spec = dict(spec)
        if spec.get("class") in (None, "Tensor") and spec.get("dtype") is None:
            spec["dtype"] = "float32"
            spec["class"] = "Tensor"
        if spec.get("shape") is None:
            key = path.removeprefix("steps/")
            spec["shape"] = [max(needed.get(key, 0), DEFAULT_WIDTH)]
            spec["chosen"] = "partial spec: width chosen by the generator"
        out[path] = spec
    return out


def feature_specs(flat: dict[str, dict[str, Any]]) -> tuple[dict, dict]:
    """Flat catalog-style spec -> (step specs, episode specs) as ``rlds.FeatureSpec`` maps, the
    form ``Standardizer.validate_source`` takes (unknown shapes stay None)."""
    steps, episode = {}, {}
    for path, s in flat.items():
        shape = None if s.get("shape") is None else tuple(s["shape"])
        cls = s.get("class") or "Tensor"
        dtype = s.get("dtype") or "float32"
        spec = rlds.FeatureSpec(path.removeprefix("steps/"), cls, dtype, shape, s.get("encoding"))
        if path.startswith("steps/"):
            steps[spec.path] = spec
        else:
            episode[path] = spec
    return steps, episode


def features_from_spec(flat: dict[str, dict[str, Any]], *, for_writing: bool = False):
    """Flat resolved spec -> tfds.features.FeaturesDict with the same nesting, dtypes, shapes.

    ``for_writing``: float32 images become uint8 PNG images of their bytes, which serialize to
    the same records without TFDS's TensorFlow-based float encoder."""
    import tensorflow_datasets as tfds

    f = tfds.features
    tree = nest({path: _feature(spec, f, for_writing) for path, spec in flat.items()})

    def build(node):
        return f.FeaturesDict({k: build(v) if isinstance(v, dict) else v for k, v in node.items()})

    steps = tree.pop("steps")
    top = {k: build(v) if isinstance(v, dict) else v for k, v in tree.items()}
    top["steps"] = f.Dataset(build(steps))
    return f.FeaturesDict(top)


def _feature(spec, f, for_writing=False):
    cls, dtype, shape = spec.get("class"), spec.get("dtype"), tuple(spec.get("shape") or ())
    if cls == "Image" and for_writing and dtype == "float32":
        return f.Image(shape=(*shape[:2], 4), dtype=np.uint8, encoding_format="png")
    if cls == "Image":
        # TFDS stores float32 (depth) images as PNG of their bytes: JPEG cannot hold them
        default = "png" if (dtype or "uint8") != "uint8" else "jpeg"
        return f.Image(
            shape=shape,
            dtype=np.dtype(dtype or "uint8"),
            encoding_format=spec.get("encoding") or default,
        )
    if cls == "Text" or (dtype == "string" and cls != "Tensor"):
        return f.Text()
    if dtype == "string":
        return f.Tensor(shape=shape, dtype=np.object_)
    if cls == "Scalar" or not shape:
        return f.Scalar(dtype=np.dtype(dtype))
    return f.Tensor(shape=shape, dtype=np.dtype(dtype))


def nest(flat: dict[str, Any]) -> dict[str, Any]:
    """{"a/b": value} -> {"a": {"b": value}}: flat ``/``-joined paths as nested dicts."""
    out: dict[str, Any] = {}
    for path, value in flat.items():
        node = out
        parts = path.split("/")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out
