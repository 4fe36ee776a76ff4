"""The Octo model in Flax (report section "Architecture"), compact.

    task tokens      language (a frozen sentence embedding -> L tokens); with late goal fusion
                     also the goal images' patches
    observation      per camera and timestep: shallow conv stem -> 16x16 patches -> tokens;
                     with early goal fusion (the default, as Octo's released models) the
                     camera's goal image is stacked channel-wise onto each observation image
                     before the stem (6 input channels, no extra token; a missing goal is
                     zeros, and the task mask says so)
    readouts         one learned token per timestep
    transformer      block-wise masked (``attention_mask``): task -> task; observation at t ->
                     task + observations <= t; readout at t -> task + observations <= t + itself;
                     nothing attends to readouts; padding (missing cameras, language, history)
                     is masked out as keys
    action head      diffusion on the readout embedding (``diffusion.py``)

Every token group has its own learned position embedding. Images come in as uint8 (scaled to
[-1, 1] here, on the accelerator) or as floats already in [-1, 1]. Attention (``attention.py``)
runs per query block over only the keys the rules let it see, through
``jax.nn.dot_product_attention`` on GPU/TPU and explicit einsums on the CPU. The conv stem is
``stem.py``; what the matmuls multiply in (float32, or bfloat16 with float32 accumulation) is
``precision.py``. Both choices follow the ``platform`` field (default: JAX's backend), which
tests set to "gpu" to run the accelerator paths on the CPU (tests/test_accelerator_paths.py).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from octo_train import precision
from octo_train.attention import (
    OBS,
    READOUT,
    TASK,
    Block,
    attention_chunks,
    attention_mask,
    structural_mask,
)
from octo_train.config import ModelConfig
from octo_train.diffusion import DiffusionHead
from octo_train.stem import ConvStem, scale_image
from oxe_pipeline.core import schema


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """What the model is built for: cameras (role -> (h, w)), history window, action chunk,
    action dimension, text embedding size. Changing any of these at finetuning time adds new
    tokenizers or a new head; the transformer is kept."""

    cameras: tuple[tuple[str, tuple[int, int]], ...]
    window: int
    horizon: int
    action_dim: int
    text_dim: int

    def as_dict(self) -> dict[str, Any]:
        """The spec as JSON values (run.json's ``spec``)."""
        return {
            "cameras": [[r, list(s)] for r, s in self.cameras],
            "window": self.window,
            "horizon": self.horizon,
            "action_dim": self.action_dim,
            "text_dim": self.text_dim,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelSpec:
        """The inverse of ``as_dict``."""
        return cls(
            tuple((r, tuple(s)) for r, s in d["cameras"]),
            d["window"],
            d["horizon"],
            d["action_dim"],
            d["text_dim"],
        )


def token_layout(spec: ModelSpec, cfg: ModelConfig) -> list[tuple[str, int, int, int]]:
    """The token sequence as (group name, kind, timestep, count), in order. Task groups come
    first (timestep -1), then per timestep each camera's observation tokens and a readout."""
    n = {
        role: (h // cfg.patch_downsample) * (w // cfg.patch_downsample)
        for role, (h, w) in spec.cameras
    }
    groups = [("language", TASK, -1, cfg.language_tokens)]
    if cfg.goal_fusion == "late":
        groups += [(f"goal_{role}", TASK, -1, n[role]) for role, _ in spec.cameras]
    for t in range(spec.window):
        groups += [(f"obs_{role}_{t}", OBS, t, n[role]) for role, _ in spec.cameras]
        groups.append((f"readout_{t}", READOUT, t, 1))
    return groups


def sincos_2d(grid: tuple[int, int], dim: int) -> np.ndarray:
    """Fixed 2-D sine-cosine position codes [rows * cols, dim] (as in ViT/MAE), scaled to 0.1."""
    rows, cols = grid
    y, x = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    quarter = max(dim // 4, 1)
    freq = 1.0 / (10000 ** (np.arange(quarter) / quarter))
    parts = []
    for coord in (y.reshape(-1), x.reshape(-1)):
        angles = coord[:, None] * freq[None, :]
        parts += [np.sin(angles), np.cos(angles)]
    out = np.concatenate(parts, axis=1)[:, :dim]
    if out.shape[1] < dim:
        out = np.pad(out, ((0, 0), (0, dim - out.shape[1])))
    return (0.1 * out).astype(np.float32)


def _sincos_init(grid: tuple[int, int], window: int | None = None):
    """Initializer for learned patch position embeddings: 2-D sine-cosine codes plus small
    noise, so where a patch sits is known from the first step (the embeddings stay learned)."""

    def init(rng, shape, dtype=jnp.float32):
        codes = jnp.asarray(sincos_2d(grid, shape[-1]))
        if window is not None:
            codes = jnp.broadcast_to(codes, shape)
        return codes + 0.02 * jax.random.normal(rng, shape, dtype)

    return init


class Octo(nn.Module):
    """The whole policy. ``__call__(batch, noisy_actions, steps)`` predicts the diffusion noise;
    ``embed(batch)`` gives the readout embeddings [B, W, D]. platform: whose code paths to take
    ("cpu", "gpu", "tpu"; None: JAX's default backend), see ``precision.on_accelerator``."""

    cfg: ModelConfig
    spec: ModelSpec
    platform: str | None = None

    def setup(self):
        cfg, spec = self.cfg, self.spec
        d = cfg.width
        dtype, dot = precision.resolve(cfg.compute_dtype, self.platform)
        fused = precision.on_accelerator(self.platform)  # the accelerator's attention kernel
        self.early = cfg.goal_fusion == "early"
        self.layout = token_layout(spec, cfg)
        self.mask_rules = structural_mask(self.layout)  # the block rules, built once per trace
        self.language_proj = nn.Dense(d * cfg.language_tokens, name="language_tokenizer")
        stem = lambda name: ConvStem(  # noqa: E731
            cfg.stem_channels, d, dtype, dot, self.platform, name=name
        )
        self.obs_stems = {role: stem(f"obs_{role}_tokenizer") for role, _ in spec.cameras}
        if not self.early:
            self.goal_stems = {role: stem(f"goal_{role}_tokenizer") for role, _ in spec.cameras}
        self.pos = self._position_embeddings()
        self.readout = self.param(
            "readout_tokens", nn.initializers.normal(0.02), (spec.window, 1, d)
        )
        chunks = attention_chunks(self.layout)  # queries skip the keys the rules hide
        block = nn.remat(Block, static_argnums=(3,)) if cfg.remat else Block
        self.blocks = [
            block(
                d,
                cfg.heads,
                cfg.mlp_ratio,
                cfg.dropout,
                dtype,
                chunks,
                dot,
                fused,
                name=f"transformer_block_{i}",
            )
            for i in range(cfg.layers)
        ]
        self.final_norm = nn.LayerNorm(name="transformer_norm")
        self.head = DiffusionHead(
            horizon=spec.horizon,
            action_dim=spec.action_dim,
            hidden=cfg.head_hidden,
            blocks=cfg.head_blocks,
            steps=cfg.diffusion_steps,
            name="action_head",
        )

    def _position_embeddings(self) -> dict[str, jnp.ndarray]:
        """One learned embedding per token group: language, each camera's observation patches
        (per timestep) and, with late fusion, its goal patches."""
        cfg, spec, d = self.cfg, self.spec, self.cfg.width
        n = {g: c for g, _, _, c in self.layout}
        grids = {
            r: (h // cfg.patch_downsample, w // cfg.patch_downsample) for r, (h, w) in spec.cameras
        }
        pos = {
            "language": self.param(
                "pos_language", nn.initializers.normal(0.02), (cfg.language_tokens, d)
            )
        }
        for r, _ in spec.cameras:
            if not self.early:
                pos[f"goal_{r}"] = self.param(
                    f"pos_goal_{r}", _sincos_init(grids[r]), (n[f"goal_{r}"], d)
                )
            pos[f"obs_{r}"] = self.param(
                f"pos_obs_{r}",
                _sincos_init(grids[r], spec.window),
                (spec.window, n[f"obs_{r}_0"], d),
            )
        return pos

    def _observation_tokens(self, batch, role: str) -> jnp.ndarray:
        """One camera's observation tokens [B, W, n, D]; with early fusion its goal image
        (zeros where the task mask says there is none) is stacked onto every frame first."""
        b, w = batch["observation/timestep_pad_mask"].shape
        img = batch[schema.observation_image_key(role)]
        if self.early:
            goal = scale_image(batch[schema.task_image_key(role)])
            goal = goal * batch[schema.task_mask_key(role)][:, None, None, None]
            goal = jnp.broadcast_to(goal[:, None], (b, w, *goal.shape[1:]))
            img = jnp.concatenate([scale_image(img), goal], axis=-1)
        t = self.obs_stems[role](img.reshape(b * w, *img.shape[2:]))
        return t.reshape(b, w, t.shape[1], self.cfg.width) + self.pos[f"obs_{role}"]

    def _task_tokens(self, batch) -> tuple[list, list]:
        """Language tokens (and, with late fusion, goal-image tokens) with their validity."""
        cfg = self.cfg
        b = batch["observation/timestep_pad_mask"].shape[0]
        lang = self.language_proj(batch["task/language_embedding"]).reshape(
            b, cfg.language_tokens, cfg.width
        )
        tokens = [lang + self.pos["language"]]
        valid = [
            jnp.repeat(
                batch["task/pad_mask_dict/language_instruction"][:, None],
                cfg.language_tokens,
                axis=1,
            )
        ]
        if not self.early:
            for role, _ in self.spec.cameras:
                goal = self.goal_stems[role](batch[schema.task_image_key(role)])
                tokens.append(goal + self.pos[f"goal_{role}"])
                valid.append(
                    jnp.repeat(batch[schema.task_mask_key(role)][:, None], goal.shape[1], axis=1)
                )
        return tokens, valid

    def embed(self, batch: dict[str, jnp.ndarray], train: bool = False) -> jnp.ndarray:
        """Model inputs (keys as ``model_inputs``) -> readout embeddings [B, W, width]."""
        cfg, spec = self.cfg, self.spec
        b, w = batch["observation/timestep_pad_mask"].shape
        tokens, valid = self._task_tokens(batch)
        obs = {role: self._observation_tokens(batch, role) for role, _ in spec.cameras}
        step_ok = batch["observation/timestep_pad_mask"]
        for t in range(w):
            for role, _ in spec.cameras:
                tokens.append(obs[role][:, t])
                ok = batch[schema.observation_mask_key(role)][:, t] & step_ok[:, t]
                valid.append(jnp.repeat(ok[:, None], obs[role].shape[2], axis=1))
            tokens.append(jnp.broadcast_to(self.readout[t], (b, 1, cfg.width)))
            valid.append(jnp.ones((b, 1), bool))
        x = jnp.concatenate(tokens, axis=1)
        mask = attention_mask(self.mask_rules, jnp.concatenate(valid, axis=1))
        for block in self.blocks:
            x = block(x, mask, train)
        x = self.final_norm(x)
        offsets = np.cumsum([0] + [c for _, _, _, c in self.layout])
        readout_pos = [offsets[i] for i, (g, k, _, _) in enumerate(self.layout) if k == READOUT]
        return x[:, jnp.asarray(readout_pos)]  # [B, W, D]

    def __call__(self, batch, noisy_actions, diffusion_steps, train: bool = False):
        """Noise prediction [B, W, H*A] for noisy action chunks at the given diffusion steps."""
        return self.head(self.embed(batch, train), noisy_actions, diffusion_steps, train)

    def predict_noise(self, embeddings, noisy_actions, diffusion_steps):
        """The head alone: embeddings [B, W, D], noisy chunks [B, W, H*A], steps [B, W] ->
        predicted noise [B, W, H*A]."""
        return self.head(embeddings, noisy_actions, diffusion_steps, False)


def model_inputs(
    batch: dict[str, Any], spec: ModelSpec, text_embedding: np.ndarray
) -> dict[str, np.ndarray]:
    """A stream batch -> the arrays the model reads (strings replaced by embeddings)."""
    out = {
        "observation/timestep_pad_mask": batch["observation/timestep_pad_mask"],
        "task/language_embedding": text_embedding.astype(np.float32),
        "task/pad_mask_dict/language_instruction": batch["task/pad_mask_dict/language_instruction"],
    }
    for role, _ in spec.cameras:
        for key in (
            schema.observation_image_key(role),
            schema.task_image_key(role),
            schema.observation_mask_key(role),
            schema.task_mask_key(role),
        ):
            out[key] = batch[key]
    return out


def count_params(params) -> int:
    """Number of parameters in a pytree."""
    return int(sum(np.prod(x.shape) for x in jax.tree_util.tree_leaves(params)))
