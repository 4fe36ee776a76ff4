"""`oxe train`: train (or finetune) the Octo policy on a manifest's stream.

``train()`` runs the stages in order: set-up (configs from the arguments, a resumed run's
run.json or the pretrained run; the learner), the initial state (fresh, resumed from the latest
checkpoint, or merged from the pretrained run), run.json (those three: ``train_setup.py``), the
loop (log, validate, checkpoint).
Each step's randomness is ``fold_in(seed, step)`` and the stream is deterministic, so a run
resumed from a checkpoint (which holds parameters, optimizer state, step, the stream's state,
the configs and the normalization statistics) takes the same steps as an uninterrupted one. The
stream continues from its saved state (no replay); a checkpoint from before stream states holds
only the stream's position, and that stream is replayed to it.
Orbax writes each checkpoint to a temporary folder and renames it, so none is ever half-written.

The learner (model, optimizer, jitted steps) is in ``learner.py``, the stream side in
``data.py``, run.json in ``run_dir.py``; their public names are importable from here too.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
from tqdm import tqdm

from octo_train import parallel
from octo_train.checkpoints import save_checkpoint
from octo_train.config import TrainConfig
from octo_train.data import (
    Prepared,
    check_stream_overrides,
    prepare,
    spec_from_manifest,
    validation_batches,
)
from octo_train.learner import Learner, dummy_inputs, learning_rate, make_optimizer
from octo_train.metrics import log_metrics, tensorboard_writer
from octo_train.run_dir import (
    CHECKPOINTED_RUN_INFO,
    RUN_FILE,
    checkpoint_meta,
    pretrained_text_encoder,
    read_run,
)
from octo_train.train_setup import Run, State, initial_state, record_run, resumed_note, set_up
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.stream import Stream

__all__ = [  # what callers import from here (some of it defined next door)
    "CHECKPOINTED_RUN_INFO",
    "RUN_FILE",
    "Learner",
    "OxeError",
    "TrainResult",
    "dummy_inputs",
    "learning_rate",
    "make_optimizer",
    "prepare",
    "pretrained_text_encoder",
    "read_run",
    "spec_from_manifest",
    "train",
]


@dataclasses.dataclass
class TrainResult:
    """What a training run did; plain values only, so ``dataclasses.asdict`` is JSON.

    run_dir: as given; steps: the step count trained to; first_loss / last_loss: the first and
    last logged training losses of this call (NaN when it took no step); val_loss: the last
    validation loss (None without validation); samples_per_s: training throughput of this call;
    reinitialized: parameter paths freshly initialized when finetuning; model: the size name."""

    run_dir: str
    steps: int
    first_loss: float
    last_loss: float
    val_loss: float | None
    samples_per_s: float
    reinitialized: list[str]
    model: str = ""


@dataclasses.dataclass
class _Progress:
    """The loop's running figures."""

    t_log: float
    since_log: int = 0
    samples_done: int = 0
    first_loss: float | None = None
    last_loss: float | None = None
    val_loss: float | None = None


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
    parallel_cfg: parallel.ParallelConfig | None = None,
) -> TrainResult:
    """Train on ``manifest_path`` into ``run_dir`` (see module docstring) -> its TrainResult.

    model: a size name (default octo-tiny; with ``init_from``, the pretrained run's own size, the
    only one whose transformer can be kept); parallel_cfg: processes, parameter sharding and
    gradient accumulation (default: this process alone, over all its devices)."""
    import jax

    check_stream_overrides(stream_overrides or {})
    pcfg = parallel_cfg or parallel.ParallelConfig()
    run = set_up(manifest_path, run_dir, model, model_overrides, train_cfg, resume, init_from, pcfg)
    print(parallel.describe(run.layout), flush=True)
    state, mngr = initial_state(run, resume)
    info = record_run(run, state)
    stream_kwargs = {
        "batch_size": run.train_cfg.batch_size,
        "rows": run.rows,
        **(stream_overrides or {}),
    }
    val_batches = validation_batches(
        run.manifest, run.spec, run.encoder, run.train_cfg, stream_kwargs
    )
    writer = tensorboard_writer(run_dir) if run.primary else None
    t_start = time.perf_counter()
    with Stream(run.manifest, role="train", resume=state.stream_state, **stream_kwargs) as stream:
        if state.stream_state is not None:
            print(resumed_note(stream), flush=True)
        done = _loop(run, state, info, mngr, stream, val_batches, writer, progress)
    if writer is not None:
        writer.close()
    elapsed = time.perf_counter() - t_start
    jax.effects_barrier()
    return TrainResult(
        run_dir,
        run.train_cfg.steps,
        done.first_loss or float("nan"),
        done.last_loss or float("nan"),
        done.val_loss,
        done.samples_done / max(elapsed, 1e-9),
        state.reinitialized,
        run.cfg.name,
    )


# ------------------------------------------------------------------------------ the loop


def _loop(
    run: Run,
    state: State,
    info: dict[str, Any],
    mngr,
    stream: Stream,
    val_batches: list[Prepared],
    writer,
    show_progress: bool,
) -> _Progress:
    """Steps ``state.start_step`` to ``train_cfg.steps``: a train step per stream batch, logging
    (with validation every ``eval_every`` steps and at the end) and checkpointing."""
    cfg = run.train_cfg
    bar = tqdm(
        total=cfg.steps,
        initial=state.start_step,
        desc=f"train {run.cfg.name}",
        unit="step",
        disable=not show_progress or not run.primary,
        dynamic_ncols=True,
    )
    done = _Progress(t_log=time.perf_counter())
    params, opt_state = state.params, state.opt_state
    for step in range(state.start_step, cfg.steps):
        # this process's rows, placed on the mesh while the previous step still runs (steps
        # are dispatched asynchronously; the host waits for metrics only at log steps)
        inputs, actions, mask = run.learner.shard_batch(
            *prepare(next(stream), run.spec, run.encoder)
        )
        params, opt_state, metrics = run.learner.train_step(
            params, opt_state, step, inputs, actions, mask
        )
        done.samples_done += cfg.batch_size
        done.since_log += 1
        last = step + 1 == cfg.steps
        do_eval = bool(val_batches) and ((step + 1) % cfg.eval_every == 0 or last)
        if do_eval or step == state.start_step or (step + 1) % cfg.log_every == 0 or last:
            evaluate_on = val_batches if do_eval else []
            _log_step(run, done, step + 1, metrics, writer, bar, params, evaluate_on)
        bar.update(1)
        if (step + 1) % cfg.checkpoint_every == 0 or last:
            meta = checkpoint_meta(info, step + 1, stream.state())
            save_checkpoint(mngr, step + 1, params, opt_state, meta)
    bar.close()
    return done


def _log_step(
    run: Run,
    done: _Progress,
    step: int,
    metrics,
    writer,
    bar,
    params,
    val_batches: list[Prepared],
) -> None:
    """Log the metrics after ``step`` steps (and the validation loss of ``params`` on
    ``val_batches`` when there are any) to metrics.jsonl, TensorBoard and the progress bar;
    throughput counts since the last log, validation time left out."""
    loss = float(metrics["loss"])
    done.first_loss = loss if done.first_loss is None else done.first_loss
    done.last_loss = loss
    now = time.perf_counter()
    rate = run.train_cfg.batch_size * done.since_log / max(now - done.t_log, 1e-9)
    done.t_log, done.since_log = now, 0
    record = {
        "step": step,
        "loss": loss,
        "lr": float(metrics["lr"]),
        "grad_norm": float(metrics["grad_norm"]),
        "samples_per_s": rate,
    }
    if val_batches:
        done.val_loss = _validation_loss(run.learner, params, val_batches)
        record["val_loss"] = done.val_loss
        done.t_log = time.perf_counter()  # evaluation time is not training throughput
    if run.primary:
        log_metrics(run.run_dir, writer, record)
    bar.set_postfix(loss=f"{loss:.4f}", lr=f"{record['lr']:.2e}", sps=f"{rate:.1f}")


def _validation_loss(learner: Learner, params, batches: list[Prepared]) -> float:
    """Mean diffusion loss over the held-out batches, with the same noise every evaluation."""
    import jax

    rng = jax.random.PRNGKey(12345)  # the same noise every evaluation
    losses = [
        float(learner.eval_step(params, *learner.shard_batch(i, a, m), jax.random.fold_in(rng, j)))
        for j, (i, a, m) in enumerate(batches)
    ]
    return float(np.mean(losses))
