"""Learned mixture weights, Re-Mix's recipe (Hejna et al. 2024, arXiv 2408.14037): a DoReMi-style
group distributionally robust optimization (Xie et al. 2023) over the datasets of a mixture.

1. A **reference** policy trains on the mixture's initial (size-balanced) weights.
2. A **proxy** policy of the same size trains from the same initialization while, every step,
   each dataset's weight moves by exponentiated gradient on its clipped excess loss, the mean
   over its samples in the batch of proxy loss - reference loss, clipped at 0::

       alpha <- normalize(alpha * exp(step_size * excess));  alpha <- (1 - c) alpha + c p0

   smoothed toward the initial weights p0 (c = 1e-3, DoReMi's; step size 0.2, see RemixConfig). The proxy's loss weighs each sample by
   alpha / p0 of its dataset (the batches are drawn with p0: importance weighting, as DoReMi).
3. The result is alpha averaged over the proxy's steps.

Comparable losses across datasets: actions are normalized per dataset to [-1, 1] by their
1st/99th percentiles (the stream's "bounds" normalization) and predicted by a **discretized
head** (``bins`` uniform bins per action dimension, Re-Mix's choice; RT-2 and OpenVLA use the
same kind of head): the loss is a cross-entropy in nats whose scale does not depend on a
dataset's action units or spread (at most log(bins) for a uniform guess). A dataset whose
actions nothing in the observation explains (noise) keeps the reference's loss as high as the
proxy's, its excess stays near zero, and its weight falls. The transformer is the Octo model of
``model.py`` (the smallest size by default); only the head differs from ``oxe train``'s.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from octo_train.config import LEARN_MODEL, LEARN_STEPS, ModelConfig, TrainConfig, model_config
from octo_train.data import prepare, spec_from_manifest
from octo_train.learner import dummy_inputs, make_optimizer
from octo_train.model import ModelSpec, Octo
from octo_train.text import text_encoder
from oxe_pipeline.stream import Stream


@dataclasses.dataclass(frozen=True)
class RemixConfig:
    """The learning run: model size, steps of the reference and proxy runs, batch, seed, the
    exponentiated-gradient step size and smoothing, action bins, optimizer settings and text
    encoder. DoReMi's step size is 1.0 over 200k steps; on runs of a few hundred steps it
    swings the weights from one dataset to another within a few steps (measured on the demo's
    mixture), so the default is 0.2. The reference runs twice as long as the proxy: excess loss
    is only informative where the reference has learned what can be learned."""

    model: str = LEARN_MODEL
    reference_steps: int = LEARN_STEPS[0]
    proxy_steps: int = LEARN_STEPS[1]
    batch_size: int = 16
    seed: int = 0
    step_size: float = 0.2
    smoothing: float = 1e-3
    bins: int = 100
    learning_rate: float = 1e-3
    warmup_steps: int = 20
    text_encoder: str = "use"

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class BinnedPolicy(nn.Module):
    """Octo's transformer with a discretized action head: model inputs -> logits
    [B, W, H, A, bins] over uniform bins of [-1, 1]."""

    cfg: ModelConfig
    spec: ModelSpec
    bins: int

    def setup(self):
        self.octo = Octo(self.cfg, self.spec)
        s = self.spec
        self.head = nn.Dense(s.horizon * s.action_dim * self.bins, name="binned_action_head")

    def __call__(self, batch, train: bool = False):
        emb = self.octo.embed(batch, train)  # [B, W, D]
        b, w, _ = emb.shape
        s = self.spec
        return self.head(emb).reshape(b, w, s.horizon, s.action_dim, self.bins)


def action_bins(actions: jnp.ndarray, bins: int) -> jnp.ndarray:
    """Actions in [-1, 1] (any shape) -> bin indices in [0, bins) of the same shape (clipped)."""
    scaled = (jnp.clip(actions, -1.0, 1.0) + 1.0) / 2.0 * bins
    return jnp.clip(scaled.astype(jnp.int32), 0, bins - 1)


def per_sample_loss(logits, actions, mask, bins: int) -> jnp.ndarray:
    """Cross-entropy in nats of logits [B, W, H, A, bins] against actions [B, W, H, A] (bounds-
    normalized), averaged over the valid entries of ``mask`` -> [B]."""
    target = action_bins(actions, bins)
    logp = jax.nn.log_softmax(logits.astype(jnp.float32), axis=-1)
    nll = -jnp.take_along_axis(logp, target[..., None], axis=-1)[..., 0]
    m = mask.astype(jnp.float32)
    return (nll * m).sum(axis=(1, 2, 3)) / jnp.maximum(m.sum(axis=(1, 2, 3)), 1.0)


def update_weights(alpha, excess, initial, step_size: float, smoothing: float) -> np.ndarray:
    """One exponentiated-gradient step of the domain weights [D] on excess losses [D] (>= 0),
    smoothed toward ``initial`` [D] -> new weights [D] (a distribution)."""
    logits = np.log(np.maximum(alpha, 1e-30)) + step_size * np.asarray(excess, np.float64)
    new = np.exp(logits - logits.max())
    new /= new.sum()
    return (1.0 - smoothing) * new + smoothing * np.asarray(initial, np.float64)


def domain_excess(proxy, reference, ids, domains: int, last: np.ndarray) -> np.ndarray:
    """Per-domain clipped excess loss [D] of per-sample losses [B] with dataset ids [B]: the
    mean of proxy - reference over the domain's samples, clipped at 0. Clipping the mean, not
    each sample (DoReMi clips per token), keeps a dataset whose per-sample losses are merely
    noisy from earning excess out of its noise. A domain with no sample in the batch keeps its
    ``last`` value."""
    diff = np.asarray(proxy, np.float64) - np.asarray(reference, np.float64)
    out = np.array(last, np.float64)
    for d in range(domains):
        sel = ids == d
        if sel.any():
            out[d] = max(float(diff[sel].mean()), 0.0)
    return out


@dataclasses.dataclass
class RemixResult:
    """What a learning run gives: the datasets, initial and learned weights [D], the weights
    after every proxy step [steps, D], the per-domain excess [steps, D], both runs' mean loss
    curves, the settings and timings."""

    names: list[str]
    initial: np.ndarray
    learned: np.ndarray
    history: np.ndarray
    excess: np.ndarray
    reference_loss: list[float]
    proxy_loss: list[float]
    config: dict[str, Any]
    seconds: dict[str, float]

    def as_json(self) -> dict[str, Any]:
        """The result as JSON values (the learned mixture's sidecar file)."""
        return {
            "datasets": self.names,
            "initial": self.initial.tolist(),
            "learned": self.learned.tolist(),
            "history": self.history.tolist(),
            "excess": self.excess.tolist(),
            "reference_loss": self.reference_loss,
            "proxy_loss": self.proxy_loss,
            "config": self.config,
            "seconds": self.seconds,
        }


class _Trainer:
    """The jitted steps shared by both runs: the binned policy, AdamW, per-sample losses."""

    def __init__(self, cfg: RemixConfig, spec: ModelSpec):
        self.cfg = cfg
        self.model = BinnedPolicy(model_config(cfg.model), spec, cfg.bins)
        tcfg = TrainConfig(
            learning_rate=cfg.learning_rate, warmup_steps=cfg.warmup_steps, seed=cfg.seed
        )
        self.tx = make_optimizer(tcfg)
        rng = jax.random.PRNGKey(cfg.seed)
        self.init_params = self.model.init(rng, dummy_inputs(spec, 1))["params"]
        self.step = jax.jit(self._step)
        self.losses = jax.jit(self._losses)

    def _losses(self, params, inputs, actions, mask):
        logits = self.model.apply({"params": params}, inputs, True)
        return per_sample_loss(logits, actions, mask, self.cfg.bins)

    def _step(self, params, opt_state, inputs, actions, mask, weights):
        def loss_fn(p):
            per = self._losses(p, inputs, actions, mask)
            return (per * weights).sum() / weights.sum(), per

        (loss, per), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, opt_state = self.tx.update(grads, opt_state, params)
        params = jax.tree_util.tree_map(lambda p, u: p + u, params, updates)
        return params, opt_state, loss, per


def learn_weights(manifest: dict[str, Any], cfg: RemixConfig, progress=None) -> RemixResult:
    """Run Re-Mix on a manifest (its weights are the initial ones) -> RemixResult.
    ``progress(run, step, total, loss)`` is called after every step when given."""
    names = [d["name"] for d in manifest["datasets"]]
    initial = np.array([d["weight"] for d in manifest["datasets"]], np.float64)
    initial /= initial.sum()
    encoder = text_encoder(cfg.text_encoder)
    spec = spec_from_manifest(manifest, encoder.dim)
    trainer = _Trainer(cfg, spec)
    stream_kwargs = {"batch_size": cfg.batch_size, "normalization": "bounds", "seed": cfg.seed}
    t0 = time.perf_counter()
    ref_params, ref_loss = _train_reference(
        trainer, manifest, spec, encoder, stream_kwargs, progress
    )
    t1 = time.perf_counter()
    alpha, history, excess, proxy_loss = _train_proxy(
        trainer, ref_params, manifest, spec, encoder, names, initial, stream_kwargs, progress
    )
    t2 = time.perf_counter()
    return RemixResult(
        names,
        initial,
        np.asarray(history).mean(axis=0),
        np.asarray(history),
        np.asarray(excess),
        ref_loss,
        proxy_loss,
        {**cfg.as_dict(), "algorithm": "DoReMi group DRO (Re-Mix)", "normalization": "bounds"},
        {"reference": t1 - t0, "proxy": t2 - t1},
    )


def _train_reference(trainer, manifest, spec, encoder, stream_kwargs, progress):
    """The reference run: plain cross-entropy on batches drawn with the initial weights."""
    cfg = trainer.cfg
    params, opt = trainer.init_params, trainer.tx.init(trainer.init_params)
    curve = []
    with Stream(manifest, role="train", **stream_kwargs) as stream:
        for step in range(cfg.reference_steps):
            inputs, actions, mask = prepare(next(stream), spec, encoder)
            ones = jnp.ones(actions.shape[0], jnp.float32)
            params, opt, loss, _ = trainer.step(params, opt, inputs, actions, mask, ones)
            curve.append(float(loss))
            if progress:
                progress("reference", step + 1, cfg.reference_steps, curve[-1])
    return params, curve


def _train_proxy(
    trainer, ref_params, manifest, spec, encoder, names, initial, stream_kwargs, progress
):
    """The proxy run with the weights updated every step; returns the last weights, the
    weights and excesses after every step, and the loss curve."""
    cfg = trainer.cfg
    ids_of = {n: i for i, n in enumerate(names)}
    params, opt = trainer.init_params, trainer.tx.init(trainer.init_params)
    alpha, last = initial.copy(), np.zeros(len(names))
    history, excesses, curve = [], [], []
    with Stream(manifest, role="train", **{**stream_kwargs, "seed": cfg.seed + 1}) as stream:
        for step in range(cfg.proxy_steps):
            batch = next(stream)
            ids = np.array([ids_of[str(n)] for n in batch["dataset_name"]])
            inputs, actions, mask = prepare(batch, spec, encoder)
            ref = np.asarray(trainer.losses(ref_params, inputs, actions, mask))
            weights = jnp.asarray(alpha[ids] / initial[ids], jnp.float32)
            params, opt, loss, per = trainer.step(params, opt, inputs, actions, mask, weights)
            last = domain_excess(np.asarray(per), ref, ids, len(names), last)
            alpha = update_weights(alpha, last, initial, cfg.step_size, cfg.smoothing)
            history.append(alpha.copy())
            excesses.append(last.copy())
            curve.append(float(loss))
            if progress:
                progress("proxy", step + 1, cfg.proxy_steps, curve[-1])
    return alpha, history, excesses, curve
