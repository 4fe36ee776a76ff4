"""The stream side of training: a manifest's model spec, stream batches as step arguments, and the
fixed held-out batches validation reads."""

from __future__ import annotations

from typing import Any

import numpy as np

from octo_train.config import TrainConfig
from octo_train.model import ModelSpec, model_inputs
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.stream import Stream
from oxe_pipeline.stream.episodes import NoEpisodesError
from oxe_pipeline.stream.manifest import settings_of

Prepared = tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]


def spec_from_manifest(manifest: dict[str, Any], text_dim: int) -> ModelSpec:
    """The model spec a manifest's stream feeds: its cameras ("off" ones left out) with their
    (h, w), history window, action chunk, action dimension; ``text_dim`` the embedding size."""
    s = settings_of(manifest)
    cameras = tuple((role, tuple(size)) for role, size in s.image_sizes.items())
    return ModelSpec(cameras, s.window, s.action_horizon, manifest["action_dim"], text_dim)


SPEC_SETTINGS = ("window", "action_horizon", "image_sizes")  # the stream settings the spec reads


def check_stream_overrides(overrides: dict[str, Any]) -> None:
    """Refuse stream overrides that would change the model's inputs (the spec is the
    manifest's): those belong in the mixture's [stream] table, so the manifest says them."""
    bad = sorted(set(overrides) & set(SPEC_SETTINGS))
    if bad:
        raise OxeError(
            f"stream overrides {', '.join(bad)} change what the model is built for; set them in "
            "the mixture's [stream] table and rebuild the manifest"
        )


def prepare(batch: dict[str, Any], spec: ModelSpec, encoder) -> Prepared:
    """A stream batch -> (model inputs, actions [B, W, H, A], loss mask [B, W, H, A]); the
    instructions are embedded with ``encoder`` (str list -> float32 [B, text_dim])."""
    inputs = model_inputs(batch, spec, encoder(batch["task/language_instruction"]))
    mask = batch["action_pad_mask"] & batch["observation/timestep_pad_mask"][:, :, None, None]
    return inputs, batch["action"], mask


def validation_batches(
    manifest: dict[str, Any],
    spec: ModelSpec,
    encoder,
    cfg: TrainConfig,
    stream_kwargs: dict[str, Any],
) -> list[Prepared]:
    """A fixed set of ``cfg.eval_batches`` held-out prepared batches (no augmentation), so
    validation losses compare; [] when there are none to read (said on stdout)."""
    if cfg.eval_batches <= 0:
        return []
    kwargs = {
        **stream_kwargs,
        "augment": False,
        "shuffle_buffer": min(int(manifest["stream"]["shuffle_buffer"]), 500),
    }
    try:
        with Stream(manifest, role="val", **kwargs) as s:
            return [prepare(next(s), spec, encoder) for _ in range(cfg.eval_batches)]
    except NoEpisodesError as exc:  # a mixture without held-out episodes: say so, train anyway
        print(f"no validation: {exc}")
        return []
