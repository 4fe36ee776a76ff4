"""Learned mixture weights, Re-Mix's recipe (Hejna et al. 2024, arXiv 2408.14037): a DoReMi-style
group distributionally robust optimization (Xie et al. 2023) over the datasets of a mixture.

1. A **reference** policy trains on the mixture's initial (size-balanced) weights.
2. A **proxy** policy of the same size trains from the same initialization while, every step,
   each dataset's weight moves by exponentiated gradient on its clipped excess loss, the mean
   over its samples in the batch of proxy loss - reference loss, clipped at 0::

       alpha <- normalize(alpha * exp(step_size * excess));  alpha <- (1 - c) alpha + c p0

   smoothed toward the initial weights p0 (c = 1e-3, DoReMi's; step size 0.2, see
   RemixConfig). The proxy's loss weighs each sample by alpha / p0 of its dataset (the
   batches are drawn with p0: importance weighting, as DoReMi).
3. The result is alpha averaged over the proxy's steps.

Comparable losses across datasets: actions are normalized per dataset to [-1, 1] by their
1st/99th percentiles (the stream's "bounds" normalization) and predicted by a **discretized
head** (``bins`` uniform bins per action dimension, Re-Mix's choice; RT-2 and OpenVLA use the
same kind of head): the loss is a cross-entropy in nats whose scale does not depend on a
dataset's action units or spread (at most log(bins) for a uniform guess). A dataset whose
actions nothing in the observation explains (noise) keeps the reference's loss as high as the
proxy's, its excess stays near zero, and its weight falls. The transformer is the Octo model of
``model.py`` (octo-mini by default); only the head differs from ``oxe train``'s.

Devices: both runs take the mesh of ``oxe train`` (``parallel.py``): every device of every
process, each batch split over the data axis; the weight update is computed on the host from
the whole batch's losses, so it is the same on every process. Images: the stream decodes every
camera at most ``image_size`` (64x64 by default, ``LEARN_IMAGE_SIZE``): the excess losses that
move the weights compare datasets, which a coarse view of the scene already tells apart, and
the steps are several times cheaper than at 256x256 (docs/mix_learn.md measures the difference).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from octo_train import configure_jax, parallel
from octo_train.config import (
    LEARN_IMAGE_SIZE,
    LEARN_MODEL,
    LEARN_STEPS,
    ModelConfig,
    TrainConfig,
    model_config,
)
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
    is only informative where the reference has learned what can be learned. image_size:
    (h, w) every camera is decoded at most (None: the manifest's own sizes)."""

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
    image_size: tuple[int, int] | None = LEARN_IMAGE_SIZE

    def as_dict(self) -> dict[str, Any]:
        """The settings as a plain dict (the sidecar's ``config``)."""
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
    curves, the settings (with the image sizes learned at), the timings and the devices
    (parallel.batch_layout: devices, processes, how the batch divided)."""

    names: list[str]
    initial: np.ndarray
    learned: np.ndarray
    history: np.ndarray
    excess: np.ndarray
    reference_loss: list[float]
    proxy_loss: list[float]
    config: dict[str, Any]
    seconds: dict[str, float]
    layout: dict[str, Any] = dataclasses.field(default_factory=dict)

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
            "parallel": self.layout,
        }


class _Trainer:
    """The jitted steps both runs share, over the device mesh of ``oxe train`` (parallel.py):
    the binned policy, AdamW, per-sample losses. Batches are split over the mesh's data axis
    (each process feeds its own rows), parameters and optimizer state replicated (or FSDP-split
    with ``shard_params``); the per-sample losses come back whole on every device, so every
    process computes the same weight update from the same numbers."""

    def __init__(self, cfg: RemixConfig, spec: ModelSpec, mesh, shard_params: bool = False):
        configure_jax()
        self.cfg, self.mesh = cfg, mesh
        self.model = BinnedPolicy(model_config(cfg.model), spec, cfg.bins)
        tcfg = TrainConfig(
            learning_rate=cfg.learning_rate, warmup_steps=cfg.warmup_steps, seed=cfg.seed
        )
        self.tx = make_optimizer(tcfg)
        # the same values on every process (same seed), placed on the mesh for each run
        init = self.model.init(jax.random.PRNGKey(cfg.seed), dummy_inputs(spec, 1))["params"]
        self.init_params = jax.device_get(init)
        self.param_shardings = parallel.state_shardings(init, mesh, shard_params=shard_params)
        opt_shapes = jax.eval_shape(self.tx.init, init)
        opt_shardings = parallel.state_shardings(opt_shapes, mesh, shard_params=shard_params)
        whole = parallel.replicated(mesh)
        self._init_opt = _Program(jax.jit(self.tx.init, out_shardings=opt_shardings), "init")
        self.step = _Program(
            jax.jit(
                self._step,
                donate_argnums=(0, 1),
                out_shardings=(self.param_shardings, opt_shardings, whole, whole),
            ),
            "step",
        )
        self.losses = _Program(jax.jit(self._losses, out_shardings=whole), "losses")
        # a sharded array, whole on every device
        self.gather = _Program(jax.jit(lambda x: x, out_shardings=whole), "gather")

    def fresh(self):
        """The initial parameters and a fresh optimizer state on the mesh."""
        params = parallel.place(self.init_params, self.param_shardings)
        return params, self._init_opt(params)

    def place(self, *arrays):
        """This process's rows of a batch (numpy trees) -> global arrays split over the mesh."""
        return parallel.place_batch(arrays, self.mesh)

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


MEET_TIMEOUT_MS = 30 * 60 * 1000  # how long a process waits for the others to compile


class _Program:
    """A jitted function over the mesh, compiled at its first call; then, in a multi-process
    run, every process waits for the others there before running it. The wait goes through the
    coordination service, not a collective as ``parallel.barrier``: XLA's CPU collectives give
    up on a partner more than 30 s late, which one still initializing its model (op by op) or
    compiling can be on a busy CPU."""

    def __init__(self, jitted, name: str):
        self.jitted, self.name, self.compiled = jitted, name, None

    def __call__(self, *args):
        if self.compiled is None:
            self.compiled = self.jitted.lower(*args).compile()
            if jax.process_count() > 1:
                from jax._src import distributed  # the coordination service: no public API

                barrier = f"mix learn: {self.name} compiled"
                distributed.global_state.client.wait_at_barrier(barrier, MEET_TIMEOUT_MS)
        return self.compiled(*args)


def at_image_size(manifest: dict[str, Any], size: tuple[int, int] | None) -> dict[str, Any]:
    """A copy of ``manifest`` whose stream decodes every camera at most ``size`` (h, w): a
    camera streamed larger is streamed at ``size``, a smaller one as it is, one "off" stays
    off; None: the manifest itself (its stream's sizes)."""
    if size is None:
        return manifest
    sizes = {
        role: v if isinstance(v, str) else [min(int(v[0]), size[0]), min(int(v[1]), size[1])]
        for role, v in manifest["stream"]["image_sizes"].items()
    }
    return {**manifest, "stream": {**manifest["stream"], "image_sizes": sizes}}


def learn_weights(
    manifest: dict[str, Any],
    cfg: RemixConfig,
    progress=None,
    parallel_cfg: parallel.ParallelConfig | None = None,
) -> RemixResult:
    """Run Re-Mix on a manifest (its weights are the initial ones) over every device (and, with
    ``parallel_cfg``'s coordinator, every process) -> RemixResult, the same on every process.
    ``progress(phase, step, total, loss, weights)`` is called after every step when given:
    phase "reference" or "proxy", weights {dataset: current weight}."""
    pcfg = parallel_cfg or parallel.ParallelConfig()
    topo = parallel.initialize(pcfg.coordinator, pcfg.num_processes, pcfg.process_id)
    layout = parallel.batch_layout(cfg.batch_size, topo)
    n = layout["per_process_batch"]
    manifest = at_image_size(manifest, cfg.image_size)
    names = [d["name"] for d in manifest["datasets"]]
    initial = np.array([d["weight"] for d in manifest["datasets"]], np.float64)
    initial /= initial.sum()
    encoder = text_encoder(cfg.text_encoder)
    spec = spec_from_manifest(manifest, encoder.dim)
    trainer = _Trainer(cfg, spec, parallel.make_mesh(), pcfg.shard_params)
    run = _Run(trainer, manifest, spec, encoder, names, initial, progress)
    stream_kwargs = {
        "batch_size": cfg.batch_size,
        "normalization": "bounds",
        "rows": (topo.process_index * n, (topo.process_index + 1) * n),
    }
    t0 = time.perf_counter()
    with Stream(manifest, role="train", seed=cfg.seed, **stream_kwargs) as stream:
        ref_params, ref_loss = _train_reference(run, stream)
    t1 = time.perf_counter()
    with Stream(manifest, role="train", seed=cfg.seed + 1, **stream_kwargs) as stream:
        history, excess, proxy_loss = _train_proxy(run, ref_params, stream)
    t2 = time.perf_counter()
    config = {
        **cfg.as_dict(),
        "algorithm": "DoReMi group DRO (Re-Mix)",
        "normalization": "bounds",
        "image_sizes": dict(manifest["stream"]["image_sizes"]),
    }
    return RemixResult(
        names,
        initial,
        np.asarray(history).mean(axis=0),
        np.asarray(history),
        np.asarray(excess),
        ref_loss,
        proxy_loss,
        config,
        {"reference": t1 - t0, "proxy": t2 - t1},
        layout,
    )


@dataclasses.dataclass
class _Run:
    """What both runs read: the trainer, the (resized) manifest, the model spec, the text
    encoder, the datasets with their initial weights, the progress callback."""

    trainer: _Trainer
    manifest: dict[str, Any]
    spec: ModelSpec
    encoder: Any
    names: list[str]
    initial: np.ndarray
    progress: Any

    def report(self, phase: str, step: int, total: int, loss: float, weights) -> None:
        """Tell the progress callback (if any) where ``phase`` is."""
        if self.progress:
            shares = {n: float(w) for n, w in zip(self.names, weights, strict=True)}
            self.progress(phase, step, total, loss, shares)


def _train_reference(run: _Run, stream: Stream):
    """The reference run: plain cross-entropy on batches drawn with the initial weights."""
    trainer, total = run.trainer, run.trainer.cfg.reference_steps
    params, opt = trainer.fresh()
    curve = []
    for step in range(total):
        inputs, actions, mask = prepare(next(stream), run.spec, run.encoder)
        ones = np.ones(actions.shape[0], np.float32)
        params, opt, loss, _ = trainer.step(
            params, opt, *trainer.place(inputs, actions, mask, ones)
        )
        curve.append(float(loss))
        run.report("reference", step + 1, total, curve[-1], run.initial)
    return params, curve


def _train_proxy(run: _Run, ref_params, stream: Stream):
    """The proxy run with the weights updated every step (on the host, in float64, from the
    whole batch's losses: the same update on every process); returns the weights and excesses
    after every step, and the loss curve."""
    trainer, cfg, initial = run.trainer, run.trainer.cfg, run.initial
    ids_of = {n: i for i, n in enumerate(run.names)}
    params, opt = trainer.fresh()
    alpha, last = initial.copy(), np.zeros(len(run.names))
    history, excesses, curve = [], [], []
    for step in range(cfg.proxy_steps):
        batch = next(stream)
        ids = np.array([ids_of[str(n)] for n in batch["dataset_name"]], np.int32)
        weights = (alpha[ids] / initial[ids]).astype(np.float32)
        inputs, actions, mask, weights, ids = trainer.place(
            *prepare(batch, run.spec, run.encoder), weights, ids
        )
        ref = np.asarray(trainer.losses(ref_params, inputs, actions, mask))
        params, opt, loss, per = trainer.step(params, opt, inputs, actions, mask, weights)
        every_id = np.asarray(trainer.gather(ids))
        last = domain_excess(np.asarray(per), ref, every_id, len(run.names), last)
        alpha = update_weights(alpha, last, initial, cfg.step_size, cfg.smoothing)
        history.append(alpha.copy())
        excesses.append(last.copy())
        curve.append(float(loss))
        run.report("proxy", step + 1, cfg.proxy_steps, curve[-1], alpha)
    return history, excesses, curve
