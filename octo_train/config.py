"""Model sizes and training settings (Octo report, appendix "Training Hyperparameters")."""

from __future__ import annotations

import dataclasses
from typing import Any

GOAL_FUSIONS = ("early", "late")
COMPUTE_DTYPES = ("auto", "float32", "bfloat16")
LR_SCHEDULES = ("rsqrt", "cosine")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """One model size.

    layers / width / heads / mlp_ratio: the transformer (ViT-style); stem_channels: the shallow
    conv stem's stride-2 convolutions before the patch projection (16x downsampling = 16x16
    patches with four of them); language_tokens: tokens made from the sentence embedding;
    head_hidden / head_blocks: the diffusion head's residual MLP; diffusion_steps: K;
    diffusion_samples: noise draws per sample in the loss (the transformer runs once, the small
    head n times: a lower-variance gradient for the same transformer cost); goal_fusion:
    "early" (Octo's released models: each camera's goal image stacked channel-wise onto its
    observation images before the stem, no goal tokens) or "late" (the goal images get their own
    task tokens); remat: recompute each transformer block in the backward pass (less memory);
    compute_dtype: "float32", "bfloat16" (matmuls from bfloat16 operands with float32
    parameters and accumulation; on the CPU only the matmuls, see ``precision``) or "auto"
    (bfloat16 on GPU/TPU, float32 on the CPU)."""

    name: str
    layers: int
    width: int
    heads: int
    mlp_ratio: int = 4
    stem_channels: tuple[int, ...] = (32, 96, 192, 384)
    language_tokens: int = 1
    head_hidden: int = 256
    head_blocks: int = 3
    diffusion_steps: int = 20
    diffusion_samples: int = 1
    dropout: float = 0.0
    goal_fusion: str = "early"
    remat: bool = False
    compute_dtype: str = "auto"

    def __post_init__(self):
        if self.goal_fusion not in GOAL_FUSIONS:
            raise ValueError(f"goal_fusion {self.goal_fusion!r}: use one of {GOAL_FUSIONS}")
        if self.compute_dtype not in COMPUTE_DTYPES:
            raise ValueError(f"compute_dtype {self.compute_dtype!r}: use one of {COMPUTE_DTYPES}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """The inverse of ``dataclasses.asdict`` after a JSON round trip (lists -> tuples). A
        config saved before goal fusion was a choice describes a late-fusion model."""
        return cls(**{"goal_fusion": "late", **d, "stem_channels": tuple(d["stem_channels"])})

    @property
    def patch_downsample(self) -> int:
        """Pixels per patch side: 2 per stride-2 convolution of the stem."""
        return 2 ** len(self.stem_channels)


SIZES: dict[str, ModelConfig] = {
    "dummy": ModelConfig(
        "dummy",
        layers=1,
        width=32,
        heads=2,
        stem_channels=(8, 8, 16, 16),
        head_hidden=128,
        head_blocks=2,
    ),
    # not in the report: the same architecture, small enough to learn on a 2-core CPU in minutes
    "octo-mini": ModelConfig(
        "octo-mini", layers=2, width=128, heads=4, stem_channels=(16, 32, 64, 128)
    ),
    # not in the report either: octo-mini at half the width, a smaller stem and head; the demo's
    # model (2.6x octo-mini's steps per second on a 2-core CPU at 64x64, batch 16)
    "octo-micro": ModelConfig(
        "octo-micro",
        layers=2,
        width=64,
        heads=2,
        stem_channels=(8, 16, 32, 64),
        head_hidden=128,
        head_blocks=2,
    ),
    "octo-tiny": ModelConfig("octo-tiny", layers=12, width=192, heads=3),
    "octo-small": ModelConfig("octo-small", layers=12, width=384, heads=6),  # the report's 27M
    "octo-base": ModelConfig("octo-base", layers=12, width=768, heads=12),  # the report's 93M
}


def model_config(name: str, **overrides: Any) -> ModelConfig:
    """A named size, optionally with fields changed (``stem_channels=(16, 32)``)."""
    if name not in SIZES:
        raise ValueError(f"unknown model size {name!r}; known: {', '.join(SIZES)}")
    return dataclasses.replace(SIZES[name], **overrides)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation (the report's table: AdamW, lr 3e-4, 2000 warmup steps, inverse square-root
    decay, weight decay 0.1, gradient clip 1.0) and bookkeeping. lr_schedule: "rsqrt" (the
    report's) or "cosine" (to 0 at the last step)."""

    steps: int = 1000
    batch_size: int = 8
    learning_rate: float = 3e-4
    warmup_steps: int = 2000
    lr_schedule: str = "rsqrt"
    weight_decay: float = 0.1
    grad_clip: float = 1.0
    eval_every: int = 100
    eval_batches: int = 4
    checkpoint_every: int = 100
    keep_checkpoints: int = 3
    log_every: int = 10
    seed: int = 0
    text_encoder: str | None = None  # None: "use", or the pretrained run's when finetuning

    def __post_init__(self):
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule {self.lr_schedule!r}: use one of {LR_SCHEDULES}")

    def as_dict(self) -> dict[str, Any]:
        """The settings as a plain dict (run.json's ``train``)."""
        return dataclasses.asdict(self)


# `oxe mix learn`'s default model and reference + proxy steps: the settings the demo found to
# give good weights (docs/demo_runs.md: the dummy model at 300 + 150 steps starved a good
# dataset; octo-micro at 800 + 800 left the bad one 36-39%, octo-mini 17.8%). `--model dummy
# --reference-steps 300 --proxy-steps 150` is the quick setting.
LEARN_MODEL = "octo-mini"
LEARN_STEPS = (800, 800)
# and the (h, w) every camera is decoded at most while it learns (`--image-size full`: the
# manifest's sizes); docs/mix_learn.md measures the weights against those learned at 256x256
LEARN_IMAGE_SIZE = (64, 64)
