"""The learner: the Octo model, its AdamW optimizer and the jitted train / eval / sampling steps.

AdamW (weight decay 0.1 on kernels only), gradient clipping 1.0, learning rate with linear warmup
then inverse square-root decay, as the report's table (or a cosine decay to 0). Each step's
randomness is ``fold_in(seed, step)``, so a resumed run takes the same steps as an
uninterrupted one.

The steps run over a device mesh (``parallel.py``): batches sharded on their leading axis,
parameters and optimizer state replicated or FSDP-sharded, their buffers donated to the step;
``accumulate`` splits a batch into that many micro-batches whose gradients are averaged, for
global batches larger than memory allows.
"""

from __future__ import annotations

import numpy as np

from octo_train import configure_jax, diffusion, parallel
from octo_train.config import ModelConfig, TrainConfig
from octo_train.model import ModelSpec, Octo
from oxe_pipeline.core import schema


def learning_rate(step, peak: float, warmup: int, schedule: str = "rsqrt", total: int = 0):
    """Linear warmup to ``peak`` over ``warmup`` steps, then the decay of ``schedule``:
    "rsqrt" (the report's) peak * sqrt(warmup / step); "cosine" a half cosine from ``peak`` to 0
    at step ``total`` (for short runs whose last steps should settle, not keep moving).

    step: an int (or int array); returns a float32 scalar (array)."""
    import jax.numpy as jnp

    s = jnp.asarray(step, jnp.float32) + 1.0
    w = max(warmup, 1)
    if schedule == "cosine":
        done = jnp.clip((s - w) / max(total - w, 1), 0.0, 1.0)
        return peak * jnp.minimum(s / w, 0.5 * (1.0 + jnp.cos(jnp.pi * done)))
    return peak * jnp.minimum(s / w, jnp.sqrt(w / s))


def schedule_of(cfg: TrainConfig):
    """``step -> learning rate`` of a run's settings (its peak, warmup, schedule and steps)."""
    return lambda step: learning_rate(
        step, cfg.learning_rate, cfg.warmup_steps, cfg.lr_schedule, cfg.steps
    )


def _decay_mask(params):
    import jax

    # weight decay on kernels (Dense/Conv weights) only, not biases, norms or embeddings
    return jax.tree_util.tree_map_with_path(
        lambda path, _: getattr(path[-1], "key", "") == "kernel", params
    )


def make_optimizer(cfg: TrainConfig):
    """The optax transformation of ``cfg``: global-norm clipping, then AdamW on the schedule."""
    import optax

    return optax.chain(
        optax.clip_by_global_norm(cfg.grad_clip),
        optax.adamw(
            schedule_of(cfg),
            weight_decay=cfg.weight_decay,
            mask=_decay_mask,
        ),
    )


def dummy_inputs(spec: ModelSpec, batch: int = 1) -> dict[str, np.ndarray]:
    """Zero inputs of the right shapes (for initialisation): per camera images
    [batch, W, h, w, 3] and goals [batch, h, w, 3] (uint8), all-True pad masks, a zero language
    embedding [batch, text_dim]."""
    out = {
        "observation/timestep_pad_mask": np.ones((batch, spec.window), bool),
        "task/language_embedding": np.zeros((batch, spec.text_dim), np.float32),
        "task/pad_mask_dict/language_instruction": np.ones(batch, bool),
    }
    for role, (h, w) in spec.cameras:
        out[schema.observation_image_key(role)] = np.zeros((batch, spec.window, h, w, 3), np.uint8)
        out[schema.task_image_key(role)] = np.zeros((batch, h, w, 3), np.uint8)
        out[schema.observation_mask_key(role)] = np.ones((batch, spec.window), bool)
        out[schema.task_mask_key(role)] = np.ones(batch, bool)
    return out


def global_norm(tree):
    """The L2 norm of all leaves of a pytree together (float32 scalar)."""
    import jax
    import jax.numpy as jnp

    return jnp.sqrt(
        sum(jnp.sum(x.astype(jnp.float32) ** 2) for x in jax.tree_util.tree_leaves(tree))
    )


class Learner:
    """The model, its parameters and optimizer state, and jitted train / eval steps.

    ``train_step(params, opt_state, step, inputs, actions, mask)`` -> (params, opt_state,
    {"loss", "grad_norm", "lr"}) (params and opt_state donated); ``eval_step(params, inputs,
    actions, mask, rng)`` -> the diffusion loss; ``forward(params, inputs, noisy, k)`` -> noise
    [B, W, H*A]; ``sample(params, inputs, rng)`` -> normalized action chunks [B, W, H*A].
    Actions and masks are [B, W, H, A]. platform: whose code paths the model takes (None: JAX's
    backend; "gpu" runs the accelerator's on the CPU, as tests do), see ``Octo``."""

    def __init__(
        self,
        model_cfg: ModelConfig,
        spec: ModelSpec,
        train_cfg: TrainConfig,
        *,
        mesh=None,
        shard_params: bool = False,
        accumulate: int = 1,
        platform: str | None = None,
    ):
        import jax

        configure_jax()
        self.model_cfg, self.spec, self.train_cfg = model_cfg, spec, train_cfg
        self.model = Octo(model_cfg, spec, platform)
        self.schedule = diffusion.cosine_schedule(model_cfg.diffusion_steps)
        self.tx = make_optimizer(train_cfg)
        self.base_rng = jax.random.PRNGKey(train_cfg.seed)
        self._seed_key = np.asarray(self.base_rng)  # host data: every process passes the same
        self.mesh = mesh if mesh is not None else parallel.make_mesh()
        self.accumulate = max(1, int(accumulate))
        init_fn = _init_params_fn(self)
        shapes = jax.eval_shape(init_fn, self.base_rng)
        self.param_shardings = parallel.state_shardings(
            shapes, self.mesh, shard_params=shard_params
        )
        self.opt_shardings = parallel.state_shardings(
            jax.eval_shape(self.tx.init, shapes), self.mesh, shard_params=shard_params
        )
        self._init_params = jax.jit(init_fn, out_shardings=self.param_shardings)
        self._init_opt = jax.jit(self.tx.init, out_shardings=self.opt_shardings)
        # the seed's key is an argument, not a constant of the program: runs that differ only
        # in their seed compile one program (and hit the persistent compilation cache)
        self._train_step = jax.jit(
            _train_step_fn(self),
            donate_argnums=(0, 1),
            out_shardings=(
                self.param_shardings,
                self.opt_shardings,
                parallel.replicated(self.mesh),
            ),
        )
        self.eval_step = jax.jit(_eval_step_fn(self))
        self.forward = jax.jit(_forward_fn(self))
        self.sample = jax.jit(_sample_fn(self))

    def train_step(self, params, opt_state, step, inputs, actions, mask):
        """One optimizer step (see the class docstring), its randomness ``fold_in(seed, step)``."""
        return self._train_step(params, opt_state, step, inputs, actions, mask, self._seed_key)

    def init(self, seed: int | None = None):
        """Fresh (params, opt_state) on the mesh, from ``seed`` (default: the training seed)."""
        import jax

        params = self._init_params(
            jax.random.PRNGKey(self.train_cfg.seed if seed is None else seed)
        )
        return params, self._init_opt(params)

    def place_state(self, params, opt_state):
        """Host (numpy) params and optimizer state, e.g. restored from a checkpoint written with
        any device count -> arrays on this learner's mesh."""
        return (
            parallel.place(params, self.param_shardings),
            parallel.place(opt_state, self.opt_shardings),
        )

    def shard_batch(self, *arrays):
        """This process's rows of a batch (numpy trees) -> global arrays sharded on the batch
        axis over the mesh (the local batch must divide evenly over the local devices)."""
        return tuple(parallel.place_batch(a, self.mesh) for a in arrays)


# The step functions, built around a learner's model (each keeps its former name, so the
# compiled programs, and the persistent compilation cache's keys, stay what they were).


def _init_params_fn(learner: Learner):
    import jax.numpy as jnp

    spec = learner.spec
    h_a = spec.horizon * spec.action_dim

    def init_params(rng):
        inputs = dummy_inputs(spec)
        return learner.model.init(
            rng,
            inputs,
            jnp.zeros((1, spec.window, h_a)),
            jnp.zeros((1, spec.window), jnp.int32),
        )["params"]

    return init_params


def _loss_fn(learner: Learner):
    import jax
    import jax.numpy as jnp

    model, steps = learner.model, learner.model_cfg.diffusion_steps
    n_noise = max(1, learner.model_cfg.diffusion_samples)

    def loss_fn(params, inputs, actions, mask, rng):
        drop_rng, diff_rng = jax.random.split(rng)
        # one transformer pass; the (small) head sees n noise draws per sample
        emb = model.apply(
            {"params": params}, inputs, True, method=Octo.embed, rngs={"dropout": drop_rng}
        )
        emb = jnp.tile(emb, (n_noise, 1, 1))

        def apply_noise(noisy, k):
            return model.apply({"params": params}, emb, noisy, k, method=Octo.predict_noise)

        reps = (n_noise, 1, 1, 1)
        return diffusion.diffusion_loss(
            apply_noise,
            jnp.tile(actions, reps),
            jnp.tile(mask, reps),
            diff_rng,
            learner.schedule,
            steps,
        )

    return loss_fn


def _train_step_fn(learner: Learner):
    import jax

    loss_fn, cfg, k = _loss_fn(learner), learner.train_cfg, learner.accumulate

    def gradients(params, inputs, actions, mask, rng):
        if k == 1:
            return jax.value_and_grad(loss_fn)(params, inputs, actions, mask, rng)
        return _accumulated_gradients(loss_fn, k, params, (inputs, actions, mask), rng)

    def train_step(params, opt_state, step, inputs, actions, mask, seed_key):
        rng = jax.random.fold_in(seed_key, step)
        loss, grads = gradients(params, inputs, actions, mask, rng)
        updates, opt_state = learner.tx.update(grads, opt_state, params)
        params = jax.tree_util.tree_map(lambda p, u: p + u, params, updates)
        metrics = {
            "loss": loss,
            "grad_norm": global_norm(grads),
            "lr": schedule_of(cfg)(step),
        }
        return params, opt_state, metrics

    return train_step


def _accumulated_gradients(loss_fn, k: int, params, batch, rng):
    """Mean loss and gradients over ``k`` micro-batches of ``batch`` (inputs, actions, mask),
    one after another (``lax.scan``): micro-batch j takes rows j, j + k, ... so each device
    keeps its own rows."""
    import jax
    import jax.numpy as jnp

    def split(x):
        return x.reshape(x.shape[0] // k, k, *x.shape[1:]).swapaxes(0, 1)

    micro = jax.tree_util.tree_map(split, batch)

    def body(carry, xs):
        j, (inputs, actions, mask) = xs
        loss, grads = jax.value_and_grad(loss_fn)(
            params, inputs, actions, mask, jax.random.fold_in(rng, j)
        )
        return jax.tree_util.tree_map(jnp.add, carry, (loss, grads)), None

    zero = (jnp.zeros((), jnp.float32), jax.tree_util.tree_map(jnp.zeros_like, params))
    (loss, grads), _ = jax.lax.scan(body, zero, (jnp.arange(k), micro))
    return loss / k, jax.tree_util.tree_map(lambda g: g / k, grads)


def _eval_step_fn(learner: Learner):
    model, steps = learner.model, learner.model_cfg.diffusion_steps

    def eval_step(params, inputs, actions, mask, rng):
        def apply_noise(noisy, k):
            return model.apply({"params": params}, inputs, noisy, k, train=False)

        return diffusion.diffusion_loss(apply_noise, actions, mask, rng, learner.schedule, steps)

    return eval_step


def _forward_fn(learner: Learner):
    model = learner.model

    def forward(params, inputs, noisy, k):
        return model.apply({"params": params}, inputs, noisy, k, train=False)

    return forward


def _sample_fn(learner: Learner):
    model, steps = learner.model, learner.model_cfg.diffusion_steps
    h_a = learner.spec.horizon * learner.spec.action_dim

    def sample(params, inputs, rng):
        emb = model.apply({"params": params}, inputs, method=Octo.embed)
        shape = (emb.shape[0], emb.shape[1], h_a)

        def predict(x, k):
            return model.apply({"params": params}, emb, x, k, method=Octo.predict_noise)

        return diffusion.sample(predict, shape, rng, learner.schedule, steps)

    return sample
