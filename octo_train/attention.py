"""Attention for the Octo model (report section "Architecture"): the block-wise rules as a mask,
the query blocks that may skip keys, the attention kernel per platform (``fused``: the
accelerator's, forced on the CPU by tests) and the transformer block.

Token kinds: TASK (language, late-fusion goals), OBS (observation patches), READOUT."""

from __future__ import annotations

import functools
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from octo_train import precision

TASK, OBS, READOUT = 0, 1, 2


def structural_mask(layout: list[tuple[str, int, int, int]]) -> np.ndarray:
    """The block-wise attention rules as a bool [N, N] matrix (query, key), before padding."""
    kinds = np.concatenate([[k] * c for _, k, _, c in layout])
    steps = np.concatenate([[t] * c for _, _, t, c in layout])
    q_kind, k_kind = kinds[:, None], kinds[None, :]
    q_t, k_t = steps[:, None], steps[None, :]
    to_task = k_kind == TASK
    to_past_obs = (k_kind == OBS) & (k_t <= q_t)
    mask = np.where(q_kind == TASK, to_task, to_task | to_past_obs)
    mask &= k_kind != READOUT  # nothing attends to readouts ...
    n = len(kinds)
    mask[np.arange(n), np.arange(n)] = True  # ... except each token (readouts too) to itself
    return mask


def attention_mask(structural: np.ndarray, key_valid: jnp.ndarray) -> jnp.ndarray:
    """Combine the rules with per-sample key validity [B, N] -> [B, 1, N, N] (diagonal kept, so
    no row is empty)."""
    n = structural.shape[0]
    eye = jnp.eye(n, dtype=bool)
    return ((jnp.asarray(structural)[None] & key_valid[:, None, :]) | eye[None])[:, None]


def attention_chunks(layout: list[tuple[str, int, int, int]]) -> tuple[tuple[int, int, int], ...]:
    """Query blocks that can skip keys: (query start, query end, key end) per timestep. Task
    tokens attend to task tokens only and a timestep's tokens to nothing after it, so each block
    needs only the keys before its end (3/4 of the full matrix at window 2, about half at long
    windows). Checked against the rules, so a layout change cannot drop a key silently."""
    chunks, start, end, current = [], 0, 0, None
    for _, _, t, count in layout:
        if t != current and end > start:
            chunks.append((start, end, end))
            start = end
        current, end = t, end + count
    chunks.append((start, end, end))
    rules = structural_mask(layout)
    assert all(not rules[a:b, e:].any() for a, b, e in chunks), "attention chunks drop keys"
    return tuple(chunks)


def _attention_core(q, k, v, mask, fused: bool):
    """Softmax attention q [B, T, h, d], k/v [B, S, h, d], mask [B, 1, T, S] -> [B, T, h, d].
    fused: the accelerator path, ``jax.nn.dot_product_attention`` (its default implementation:
    XLA's, which XLA compiles for the device; cuDNN's flash kernel would be
    ``implementation="cudnn"``, GPU only); else (the CPU path) explicit einsums, which XLA's CPU
    backend runs 1.5x faster than its generic path (benchmarks/bench_train)."""
    if fused:
        return jax.nn.dot_product_attention(q, k, v, mask=mask)
    scores = jnp.einsum("bqhd,bkhd->bhqk", q, k) / np.sqrt(q.shape[-1]).astype(q.dtype)
    scores = jnp.where(mask, scores, jnp.finfo(scores.dtype).min)
    return jnp.einsum("bhqk,bkhd->bqhd", jax.nn.softmax(scores, axis=-1), v)


def blockwise_attention(
    query, key, value, bias=None, mask=None, chunks=None, fused: bool | None = None, **kwargs
):
    """Flax's attention function contract (q, k, v [B, N, heads, head_dim]; mask [B, 1, N, N])
    computed per query chunk over only the keys it may see (``attention_chunks``); attention
    dropout, when asked for, goes through Flax's own implementation over the full matrix.
    fused: take the accelerator's kernel (``_attention_core``); None: by the backend."""
    if kwargs.get("dropout_rate", 0.0) > 0.0 and not kwargs.get("deterministic", True):
        return nn.dot_product_attention(query, key, value, bias, mask, **kwargs)
    fused = precision.on_accelerator(None) if fused is None else fused
    chunks = chunks or ((0, query.shape[1], key.shape[1]),)
    outs = [
        _attention_core(query[:, a:b], key[:, :e], value[:, :e], mask[..., a:b, :e], fused)
        for a, b, e in chunks
    ]
    return outs[0] if len(outs) == 1 else jnp.concatenate(outs, axis=1)


class Block(nn.Module):
    """A pre-norm transformer block: tokens [B, N, width] with a bool mask [B, 1, N, N] ->
    tokens [B, N, width]."""

    width: int
    heads: int
    mlp_ratio: int
    dropout: float
    dtype: Any = jnp.float32
    chunks: tuple[tuple[int, int, int], ...] | None = None  # attention_chunks of the layout
    dot_general: Any = None  # the projections' matmul (``precision``), None: Flax's own
    fused: bool | None = None  # the accelerator's attention kernel; None: by the backend

    @nn.compact
    def __call__(self, x, mask, train: bool):
        y = nn.LayerNorm()(x).astype(self.dtype)
        y = nn.MultiHeadDotProductAttention(
            num_heads=self.heads,
            dropout_rate=self.dropout,
            deterministic=not train,
            dtype=self.dtype,
            attention_fn=functools.partial(
                blockwise_attention, chunks=self.chunks, fused=self.fused
            ),
            qkv_dot_general=self.dot_general,
            out_dot_general=self.dot_general,
        )(y, y, mask=mask)
        x = x + y.astype(jnp.float32)
        y = nn.LayerNorm()(x).astype(self.dtype)
        y = nn.Dense(self.width * self.mlp_ratio, dtype=self.dtype, dot_general=self.dot_general)(y)
        y = nn.gelu(y)
        y = nn.Dropout(self.dropout, deterministic=not train)(y)
        y = nn.Dense(self.width, dtype=self.dtype, dot_general=self.dot_general)(y)
        return x + y.astype(jnp.float32)
