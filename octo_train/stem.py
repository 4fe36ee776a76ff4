"""The shallow conv stem that turns an image into patch tokens (Octo's small stem, compact)."""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax.numpy as jnp
from jax import lax

from octo_train.precision import on_accelerator


def scale_image(img: jnp.ndarray) -> jnp.ndarray:
    """uint8 pixels -> float32 in [-1, 1]; floats (already in [-1, 1]) pass as float32."""
    x = img.astype(jnp.float32)
    return x / 127.5 - 1.0 if img.dtype == jnp.uint8 else x


def strided_patches(x: jnp.ndarray) -> jnp.ndarray:
    """x [N, H, W, C] -> the 3x3 neighbourhoods of a stride-2 "SAME" convolution,
    [N, ceil(H/2), ceil(W/2), 9C], ordered (dy, dx, c) as a flattened HWIO kernel's rows."""
    n, h, w, c = x.shape
    oh, ow = -(-h // 2), -(-w // 2)
    pad_h, pad_w = max(2 * oh + 1 - h, 0), max(2 * ow + 1 - w, 0)  # SAME: (out-1)*2 + 3 - in
    xp = jnp.pad(
        x, ((0, 0), (pad_h // 2, pad_h - pad_h // 2), (pad_w // 2, pad_w - pad_w // 2), (0, 0))
    )
    cols = [
        xp[:, dy : dy + 2 * oh : 2, dx : dx + 2 * ow : 2, :] for dy in range(3) for dx in range(3)
    ]
    return jnp.concatenate(cols, axis=-1)


class StridedConv(nn.Module):
    """A 3x3 stride-2 "SAME" convolution, x [N, H, W, Cin] -> [N, ceil(H/2), ceil(W/2), features],
    with nn.Conv's parameters (kernel [3, 3, Cin, features], bias). On the CPU it runs as one
    matmul over ``strided_patches`` (XLA's CPU convolutions, the backward ones above all, run
    2-3x slower than the matmul of the same arithmetic), through ``dot_general`` when given (the
    mixed-precision one of ``precision``); elsewhere as ``lax.conv_general_dilated``. platform:
    whose path to take ("gpu" forces the accelerator's on the CPU, as tests do; None: JAX's
    backend, ``precision.on_accelerator``)."""

    features: int
    dtype: Any = jnp.float32
    dot_general: Any = None
    platform: str | None = None

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        c = x.shape[-1]
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (3, 3, c, self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        x, kernel, bias = (t.astype(self.dtype) for t in (x, kernel, bias))
        if on_accelerator(self.platform):
            y = lax.conv_general_dilated(
                x, kernel, (2, 2), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC")
            )
            return y + bias
        dot = self.dot_general or lax.dot_general
        patches = strided_patches(x)
        y = dot(patches, kernel.reshape(9 * c, self.features), (((3,), (0,)), ((), ())))
        return y + bias


class ConvStem(nn.Module):
    """Image [B, H, W, C] -> patch tokens [B, (H/s)(W/s), width]: stride-2 3x3 convs with group
    norm and ReLU (s = 2^len(channels)), then a linear projection to the model width.
    platform: as ``StridedConv``'s."""

    channels: tuple[int, ...]
    width: int
    dtype: Any = jnp.float32
    dot_general: Any = None
    platform: str | None = None

    @nn.compact
    def __call__(self, img: jnp.ndarray) -> jnp.ndarray:
        x = scale_image(img)
        for i, c in enumerate(self.channels):
            x = StridedConv(c, self.dtype, self.dot_general, self.platform, name=f"Conv_{i}")(x)
            x = nn.GroupNorm(num_groups=min(8, c))(x)
            x = nn.relu(x)
        x = nn.Dense(self.width, dtype=self.dtype, dot_general=self.dot_general)(x)
        return x.reshape(x.shape[0], -1, self.width).astype(jnp.float32)
