"""`oxe train`: train (or finetune) the Octo policy on a manifest's stream.

AdamW (weight decay 0.1 on kernels only), gradient clipping 1.0, learning rate with linear warmup
then inverse square-root decay, as the report's table. Each step's randomness is
``fold_in(seed, step)`` and the stream is deterministic, so a run resumed from a checkpoint
(which holds parameters, optimizer state, step, the stream's position, the configs and the
normalization statistics) takes the same steps as an uninterrupted one. Orbax writes each
checkpoint to a temporary folder and renames it, so none is ever half-written.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Any

import numpy as np

from octo_train.checkpoints import (
    checkpoint_manager,
    merge_pretrained,
    restore_checkpoint,
    restore_params,
    save_checkpoint,
)
from octo_train.config import ModelConfig, TrainConfig, model_config
from octo_train.metrics import (
    log_metrics,
    tensorboard_writer,
    truncate_metrics,
)
from octo_train.model import ModelSpec, Octo, count_params, model_inputs

RUN_FILE = "run.json"
# what every checkpoint carries of run.json, so a checkpoint alone rebuilds the policy
CHECKPOINTED_RUN_INFO = ("model", "train", "spec", "statistics", "normalization", "manifest")


def spec_from_manifest(manifest: dict[str, Any], text_dim: int) -> ModelSpec:
    from oxe_pipeline.stream.manifest import settings_of

    s = settings_of(manifest)  # cameras the stream delivers ("off" ones left out)
    cameras = tuple((role, tuple(size)) for role, size in s.image_sizes.items())
    return ModelSpec(cameras, s.window, s.action_horizon, manifest["action_dim"], text_dim)


def learning_rate(step, peak: float, warmup: int):
    """Linear warmup to ``peak`` over ``warmup`` steps, then peak * sqrt(warmup / step)."""
    import jax.numpy as jnp

    s = jnp.asarray(step, jnp.float32) + 1.0
    w = max(warmup, 1)
    return peak * jnp.minimum(s / w, jnp.sqrt(w / s))


def _decay_mask(params):
    import jax

    # weight decay on kernels (Dense/Conv weights) only, not biases, norms or embeddings
    return jax.tree_util.tree_map_with_path(
        lambda path, _: getattr(path[-1], "key", "") == "kernel", params
    )


def make_optimizer(cfg: TrainConfig):
    import optax

    return optax.chain(
        optax.clip_by_global_norm(cfg.grad_clip),
        optax.adamw(
            lambda step: learning_rate(step, cfg.learning_rate, cfg.warmup_steps),
            weight_decay=cfg.weight_decay,
            mask=_decay_mask,
        ),
    )


def dummy_inputs(spec: ModelSpec, batch: int = 1) -> dict[str, np.ndarray]:
    """Zero inputs of the right shapes (for initialisation)."""
    out = {
        "observation/timestep_pad_mask": np.ones((batch, spec.window), bool),
        "task/language_embedding": np.zeros((batch, spec.text_dim), np.float32),
        "task/pad_mask_dict/language_instruction": np.ones(batch, bool),
    }
    for role, (h, w) in spec.cameras:
        out[f"observation/image_{role}"] = np.zeros((batch, spec.window, h, w, 3), np.uint8)
        out[f"task/image_{role}"] = np.zeros((batch, h, w, 3), np.uint8)
        out[f"observation/pad_mask_dict/image_{role}"] = np.ones((batch, spec.window), bool)
        out[f"task/pad_mask_dict/image_{role}"] = np.ones(batch, bool)
    return out


class Learner:
    """The model, its parameters and optimizer state, and jitted train / eval steps."""

    def __init__(self, model_cfg: ModelConfig, spec: ModelSpec, train_cfg: TrainConfig):
        import jax
        import jax.numpy as jnp

        from octo_train import configure_jax, diffusion

        configure_jax()
        self.model_cfg, self.spec, self.train_cfg = model_cfg, spec, train_cfg
        self.model = Octo(model_cfg, spec)
        self.schedule = diffusion.cosine_schedule(model_cfg.diffusion_steps)
        self.tx = make_optimizer(train_cfg)
        self.base_rng = jax.random.PRNGKey(train_cfg.seed)
        steps = model_cfg.diffusion_steps
        h_a = spec.horizon * spec.action_dim

        def init_params(rng):
            inputs = dummy_inputs(spec)
            return self.model.init(
                rng,
                inputs,
                jnp.zeros((1, spec.window, h_a)),
                jnp.zeros((1, spec.window), jnp.int32),
            )["params"]

        self._init_params = jax.jit(init_params)

        n_noise = max(1, model_cfg.diffusion_samples)

        def loss_fn(params, inputs, actions, mask, rng):
            drop_rng, diff_rng = jax.random.split(rng)
            # one transformer pass; the (small) head sees n noise draws per sample
            emb = self.model.apply(
                {"params": params}, inputs, True, method=Octo.embed, rngs={"dropout": drop_rng}
            )
            emb = jnp.tile(emb, (n_noise, 1, 1))

            def apply_noise(noisy, k):
                return self.model.apply(
                    {"params": params}, emb, noisy, k, method=Octo.predict_noise
                )

            reps = (n_noise, 1, 1, 1)
            return diffusion.diffusion_loss(
                apply_noise,
                jnp.tile(actions, reps),
                jnp.tile(mask, reps),
                diff_rng,
                self.schedule,
                steps,
            )

        def train_step(params, opt_state, step, inputs, actions, mask):
            rng = jax.random.fold_in(self.base_rng, step)
            loss, grads = jax.value_and_grad(loss_fn)(params, inputs, actions, mask, rng)
            updates, opt_state = self.tx.update(grads, opt_state, params)
            params = jax.tree_util.tree_map(lambda p, u: p + u, params, updates)
            metrics = {
                "loss": loss,
                "grad_norm": _global_norm(grads),
                "lr": learning_rate(step, train_cfg.learning_rate, train_cfg.warmup_steps),
            }
            return params, opt_state, metrics

        def eval_step(params, inputs, actions, mask, rng):
            def apply_noise(noisy, k):
                return self.model.apply({"params": params}, inputs, noisy, k, train=False)

            return diffusion.diffusion_loss(apply_noise, actions, mask, rng, self.schedule, steps)

        def forward(params, inputs, noisy, k):
            return self.model.apply({"params": params}, inputs, noisy, k, train=False)

        def sample(params, inputs, rng):
            emb = self.model.apply({"params": params}, inputs, method=Octo.embed)
            shape = (emb.shape[0], emb.shape[1], h_a)

            def predict(x, k):
                return self.model.apply({"params": params}, emb, x, k, method=Octo.predict_noise)

            return diffusion.sample(predict, shape, rng, self.schedule, steps)

        self.train_step = jax.jit(train_step, donate_argnums=(0, 1))
        self.eval_step = jax.jit(eval_step)
        self.forward = jax.jit(forward)
        self.sample = jax.jit(sample)

    def init(self, seed: int | None = None):
        import jax

        params = self._init_params(
            jax.random.PRNGKey(self.train_cfg.seed if seed is None else seed)
        )
        return params, self.tx.init(params)


def _global_norm(tree):
    import jax
    import jax.numpy as jnp

    return jnp.sqrt(
        sum(jnp.sum(x.astype(jnp.float32) ** 2) for x in jax.tree_util.tree_leaves(tree))
    )


def prepare(batch: dict[str, Any], spec: ModelSpec, encoder) -> tuple[dict, np.ndarray, np.ndarray]:
    """A stream batch -> (model inputs, actions [B, W, H, A], loss mask [B, W, H, A])."""
    inputs = model_inputs(batch, spec, encoder(batch["task/language_instruction"]))
    mask = batch["action_pad_mask"] & batch["observation/timestep_pad_mask"][:, :, None, None]
    return inputs, batch["action"], mask


# ------------------------------------------------------------------------------ the loop


@dataclasses.dataclass
class TrainResult:
    run_dir: str
    steps: int
    first_loss: float
    last_loss: float
    val_loss: float | None
    samples_per_s: float
    reinitialized: list[str]
    model: str = ""


def train(
    manifest_path: str,
    run_dir: str,
    *,
    model: str | None = None,
    model_overrides: dict[str, Any] | None = None,
    train_cfg: TrainConfig | None = None,
    resume: bool = False,
    init_from: str | None = None,
    progress: bool = True,
    stream_overrides: dict[str, Any] | None = None,
) -> TrainResult:
    """Train on ``manifest_path`` into ``run_dir`` (see module docstring).

    model: a size name (default octo-tiny; with ``init_from``, the pretrained run's own size, the
    only one whose transformer can be kept)."""
    import jax
    from tqdm import tqdm

    from octo_train.text import text_encoder
    from oxe_pipeline.core.errors import OxeError
    from oxe_pipeline.stream import Stream
    from oxe_pipeline.stream.manifest import load_manifest

    train_cfg = train_cfg or TrainConfig()
    if train_cfg.text_encoder is None:  # (a resumed run takes its own from run.json below)
        pre = pretrained_text_encoder(init_from) if init_from else None
        train_cfg = dataclasses.replace(train_cfg, text_encoder=pre or "use")
    manifest = load_manifest(manifest_path)
    os.makedirs(run_dir, exist_ok=True)
    run_file = os.path.join(run_dir, RUN_FILE)
    if os.path.exists(run_file) and not resume:
        raise OxeError(
            f"{run_dir} already holds a run; pass --resume to continue it or choose another --out"
        )
    if resume and os.path.exists(run_file):
        saved = read_run(run_dir)
        model, model_overrides = saved["model"]["name"], _tuple_fields(saved["model"])
        train_cfg = dataclasses.replace(TrainConfig(**saved["train"]), steps=train_cfg.steps)
        if (
            init_from
            and saved.get("init_from")
            and os.path.abspath(init_from) != os.path.abspath(saved["init_from"])
        ):
            raise OxeError(
                f"{run_dir} finetunes from {saved['init_from']}; --resume cannot switch it to {init_from}"
            )
        init_from = init_from or saved.get("init_from")  # killed before its first checkpoint
    elif init_from:
        model, model_overrides = _pretrained_model(init_from, model, model_overrides, train_cfg)
    cfg = model_config(model or "octo-tiny", **(model_overrides or {}))
    encoder = text_encoder(train_cfg.text_encoder)
    spec = spec_from_manifest(manifest, encoder.dim)
    learner = Learner(cfg, spec, train_cfg)
    params, opt_state = learner.init()
    mngr = checkpoint_manager(run_dir, train_cfg.keep_checkpoints)
    start_step, start_sample, reinit = 0, 0, []
    latest = mngr.latest_step() if resume else None
    if latest is not None:
        params, opt_state, meta = restore_checkpoint(mngr, latest, params, opt_state)
        start_step, start_sample = int(meta["step"]), int(meta["stream"]["samples"])
        truncate_metrics(run_dir, start_step)
    elif resume:  # killed before its first checkpoint: start over, logging each step once
        truncate_metrics(run_dir, 0)
    if latest is None and init_from:
        pre_params, _ = restore_params(init_from)
        params, kept, reinit = merge_pretrained(params, pre_params)
        opt_state = learner.tx.init(params)
        print(
            f"finetuning from {init_from}: kept {len(kept)} pretrained tensors, re-initialized {len(reinit)}:"
        )
        for path in reinit:
            print(f"  re-initialized {path}")
    run_info = {
        "model": dataclasses.asdict(cfg),
        "train": train_cfg.as_dict(),
        "spec": spec.as_dict(),
        "manifest": os.path.abspath(manifest_path),
        "mixture": manifest["mixture"]["name"],
        "parameters": count_params(params),
        "init_from": init_from,
        "reinitialized": reinit,
        "statistics": {
            d["name"]: {**d["statistics"], "action_dim": d["layout"]["action_dim"]}
            for d in manifest["datasets"]
        },
        "normalization": manifest["stream"]["normalization"],
    }
    if not (resume and os.path.exists(run_file)):
        from oxe_pipeline.core.files import write_json_atomically

        write_json_atomically(run_file, run_info)

    stream_kwargs = {"batch_size": train_cfg.batch_size, **(stream_overrides or {})}
    val_batches = _validation_batches(manifest, spec, encoder, train_cfg, stream_kwargs)
    writer = tensorboard_writer(run_dir)
    first_loss = last_loss = val_loss = None
    t_start = time.perf_counter()
    samples_done = 0
    with Stream(manifest, role="train", start_sample=start_sample, **stream_kwargs) as stream:
        bar = tqdm(
            total=train_cfg.steps,
            initial=start_step,
            desc=f"train {cfg.name}",
            unit="step",
            disable=not progress,
            dynamic_ncols=True,
        )
        t_log, since_log = time.perf_counter(), 0
        for step in range(start_step, train_cfg.steps):
            batch = next(stream)
            inputs, actions, mask = prepare(batch, spec, encoder)
            params, opt_state, metrics = learner.train_step(
                params, opt_state, step, inputs, actions, mask
            )
            samples_done += train_cfg.batch_size
            since_log += 1
            last = step + 1 == train_cfg.steps
            do_eval = bool(val_batches) and ((step + 1) % train_cfg.eval_every == 0 or last)
            if do_eval or step == start_step or (step + 1) % train_cfg.log_every == 0 or last:
                loss = float(metrics["loss"])
                first_loss = loss if first_loss is None else first_loss
                last_loss = loss
                now = time.perf_counter()
                rate = train_cfg.batch_size * since_log / max(now - t_log, 1e-9)
                t_log, since_log = now, 0
                record = {
                    "step": step + 1,
                    "loss": loss,
                    "lr": float(metrics["lr"]),
                    "grad_norm": float(metrics["grad_norm"]),
                    "samples_per_s": rate,
                }
                if do_eval:
                    val_loss = _evaluate(learner, params, val_batches, step)
                    record["val_loss"] = val_loss
                    t_log = time.perf_counter()  # evaluation time is not training throughput
                log_metrics(run_dir, writer, record)
                bar.set_postfix(loss=f"{loss:.4f}", lr=f"{record['lr']:.2e}", sps=f"{rate:.1f}")
            bar.update(1)
            if (step + 1) % train_cfg.checkpoint_every == 0 or step + 1 == train_cfg.steps:
                meta = {
                    "step": step + 1,
                    "stream": stream.state(),
                    **{k: run_info[k] for k in CHECKPOINTED_RUN_INFO},
                }
                save_checkpoint(
                    mngr,
                    step + 1,
                    params,
                    opt_state,
                    json.loads(json.dumps(meta, default=_jsonable)),
                )
        bar.close()
    if writer is not None:
        writer.close()
    elapsed = time.perf_counter() - t_start
    jax.effects_barrier()
    return TrainResult(
        run_dir,
        train_cfg.steps,
        first_loss or float("nan"),
        last_loss or float("nan"),
        val_loss,
        samples_done / max(elapsed, 1e-9),
        reinit,
        cfg.name,
    )


def read_run(run_dir: str) -> dict[str, Any] | None:
    """A run's run.json (model and training configs, spec, statistics), None if it has none."""
    from oxe_pipeline.core.files import read_json

    path = os.path.join(run_dir, RUN_FILE)
    return read_json(path) if os.path.exists(path) else None


def pretrained_text_encoder(run_dir: str) -> str | None:
    """The text encoder a finished run was trained with (None when it does not say)."""
    run = read_run(run_dir)
    return run["train"].get("text_encoder") if run else None


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, tuple):
        return list(x)
    raise TypeError(type(x))


def _pretrained_model(
    init_from: str, model: str | None, overrides: dict[str, Any] | None, train_cfg: TrainConfig
) -> tuple[str, dict[str, Any] | None]:
    """The model size to finetune with: the pretrained run's own (its transformer is what is
    kept). A different ``model`` is refused; a different text encoder is allowed and said."""
    from oxe_pipeline.core.errors import OxeError

    pre = read_run(init_from)
    if pre is None:
        raise OxeError(f"--init {init_from}: not a training run (no {RUN_FILE})")
    name = pre["model"]["name"]
    if model is not None and model != name:
        raise OxeError(
            f"--init {init_from} is a {name} run; finetuning keeps its transformer, so the model "
            f"must be {name} (leave --config out), not {model}"
        )
    encoder = pre["train"].get("text_encoder")
    if encoder and encoder != train_cfg.text_encoder:
        print(
            f"finetuning note: language is embedded with {train_cfg.text_encoder!r}, the "
            f"pretrained run used {encoder!r}; the language projection is re-learned"
        )
    return name, {**_tuple_fields(pre["model"]), **(overrides or {})}


def _tuple_fields(model_dict: dict[str, Any]) -> dict[str, Any]:
    """A saved model config -> the overrides that rebuild it from its size name."""
    cfg = dataclasses.asdict(ModelConfig.from_dict(model_dict))
    cfg.pop("name")
    return cfg


def _validation_batches(manifest, spec, encoder, cfg: TrainConfig, stream_kwargs):
    """A fixed set of held-out batches (no augmentation), so validation losses compare."""
    from oxe_pipeline.stream import Stream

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
    except Exception as exc:  # a mixture without held-out episodes: say so, train anyway
        print(f"no validation: {exc}")
        return []


def _evaluate(learner, params, batches, step) -> float:
    import jax

    rng = jax.random.PRNGKey(12345)  # the same noise every evaluation
    losses = [
        float(learner.eval_step(params, i, a, m, jax.random.fold_in(rng, j)))
        for j, (i, a, m) in enumerate(batches)
    ]
    return float(np.mean(losses))
