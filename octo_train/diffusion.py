"""The diffusion action head (report: "Training objective" and the appendix): a residual MLP on
the readout embedding, a cosine noise schedule (Nichol & Dhariwal), K = 20 steps, the DDPM loss,
ancestral sampling."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

MAX_ACTION = 5.0  # normalized actions are clipped here when sampling, as Octo


def cosine_schedule(steps: int, s: float = 0.008) -> dict[str, np.ndarray]:
    """betas, alphas, alpha_bars [K] of the cosine schedule."""
    t = np.linspace(0, steps, steps + 1) / steps
    f = np.cos((t + s) / (1 + s) * np.pi / 2) ** 2
    alpha_bar = f / f[0]
    betas = np.clip(1 - alpha_bar[1:] / alpha_bar[:-1], 0, 0.999)
    alphas = 1 - betas
    return {
        "betas": betas.astype(np.float32),
        "alphas": alphas.astype(np.float32),
        "alpha_bars": np.cumprod(alphas).astype(np.float32),
    }


class FourierFeatures(nn.Module):
    """Learned Fourier features of the diffusion step: t [...] -> [..., dim]."""

    dim: int = 32

    @nn.compact
    def __call__(self, t):
        w = self.param("kernel", nn.initializers.normal(0.2), (self.dim // 2, 1))
        f = 2 * jnp.pi * t[..., None] @ w.T
        return jnp.concatenate([jnp.cos(f), jnp.sin(f)], axis=-1)


class ResBlock(nn.Module):
    """A residual MLP block of the head: [..., hidden] -> [..., hidden]."""

    hidden: int

    @nn.compact
    def __call__(self, x):
        y = nn.LayerNorm()(x)
        y = nn.Dense(self.hidden * 4)(y)
        y = nn.swish(y)
        y = nn.Dense(self.hidden)(y)
        return x + y


class DiffusionHead(nn.Module):
    """eps_theta(x_k, e, k): embedding e [B, W, D], noisy chunk x_k [B, W, H*A], step k [B, W]
    -> predicted noise [B, W, H*A]."""

    horizon: int
    action_dim: int
    hidden: int = 256
    blocks: int = 3
    steps: int = 20

    @nn.compact
    def __call__(self, embedding, noisy, k, train: bool = False):
        t = FourierFeatures(32, name="step_features")(k.astype(jnp.float32) / self.steps)
        t = nn.Dense(64, name="step_mlp_1")(nn.swish(nn.Dense(64, name="step_mlp_0")(t)))
        x = jnp.concatenate([embedding, t, noisy], axis=-1)
        x = nn.Dense(self.hidden, name="input")(x)
        for i in range(self.blocks):
            x = ResBlock(self.hidden, name=f"block_{i}")(x)
        x = nn.swish(x)
        return nn.Dense(self.horizon * self.action_dim, name="output")(x)


def diffusion_loss(apply_noise, actions, mask, rng, schedule, steps: int):
    """DDPM loss: noise the (normalized) action chunks [B, W, H, A] at random steps, predict the
    noise with ``apply_noise(noisy [B, W, H*A], k [B, W])``, mean squared error over ``mask``."""
    b, w, h, a = actions.shape
    k_rng, n_rng = jax.random.split(rng)
    k = jax.random.randint(k_rng, (b, w), 0, steps)
    noise = jax.random.normal(n_rng, (b, w, h * a))
    ab = jnp.asarray(schedule["alpha_bars"])[k][..., None]
    x0 = actions.reshape(b, w, h * a)
    noisy = jnp.sqrt(ab) * x0 + jnp.sqrt(1 - ab) * noise
    pred = apply_noise(noisy, k)
    m = mask.reshape(b, w, h * a).astype(jnp.float32)
    return jnp.sum(((pred - noise) ** 2) * m) / jnp.maximum(jnp.sum(m), 1.0)


def sample(predict_noise, shape, rng, schedule, steps: int):
    """Ancestral sampling: x_K ~ N(0, I), then K steps of the DDPM posterior
    q(x_{k-1} | x_k, x0_hat) with x0_hat = (x_k - sqrt(1 - a_k) eps) / sqrt(a_k) clipped to
    +-MAX_ACTION. Without the clip this is exactly the usual
    x_{k-1} = (x_k - beta_k / sqrt(1 - a_k) eps) / sqrt(alpha_k) + sigma_k z; with it, an
    imprecise eps at the noisiest steps (where 1 / sqrt(alpha_k) amplifies it 30x) cannot throw
    the sample away. ``predict_noise(x, k)`` with k an int array [B, W]. Returns [B, W, H*A]."""
    alphas = jnp.asarray(schedule["alphas"])
    alpha_bars = jnp.asarray(schedule["alpha_bars"])
    betas = jnp.asarray(schedule["betas"])
    prev_bars = jnp.concatenate([jnp.ones(1), alpha_bars[:-1]])
    rng, init = jax.random.split(rng)
    x = jax.random.normal(init, shape)

    def step(carry, k):
        x, rng = carry
        rng, noise_rng = jax.random.split(rng)
        kk = jnp.full(shape[:2], k, jnp.int32)
        eps = predict_noise(x, kk)
        x0 = jnp.clip(
            (x - jnp.sqrt(1 - alpha_bars[k]) * eps) / jnp.sqrt(alpha_bars[k]),
            -MAX_ACTION,
            MAX_ACTION,
        )
        c0 = jnp.sqrt(prev_bars[k]) * betas[k] / (1 - alpha_bars[k])
        ck = jnp.sqrt(alphas[k]) * (1 - prev_bars[k]) / (1 - alpha_bars[k])
        var = betas[k] * (1 - prev_bars[k]) / (1 - alpha_bars[k])
        noise = jax.random.normal(noise_rng, shape)
        x = c0 * x0 + ck * x + jnp.where(k > 0, jnp.sqrt(var), 0.0) * noise
        return (x, rng), None

    (x, _), _ = jax.lax.scan(step, (x, rng), jnp.arange(steps - 1, -1, -1))
    return x
