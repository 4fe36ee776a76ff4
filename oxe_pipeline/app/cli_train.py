"""`oxe train` (the Octo policy on a manifest's stream) and `oxe demo` (the whole job)."""

from __future__ import annotations

import contextlib
import dataclasses
import sys

import click

from octo_train.config import SIZES
from oxe_pipeline.app.cli_options import ALLOCATOR_NOTE, echo_json
from oxe_pipeline.app.demo_state import (
    DEMO_CURATION_STEPS,
    DEMO_LEARN_MODEL,
    DEMO_LEARN_STEPS,
    DEMO_MODEL,
    DEMO_STEPS,
)


@click.command(epilog=ALLOCATOR_NOTE)
@click.argument("manifest_path", type=click.Path(exists=True, dir_okay=False))
@click.option(
    "--out", "run_dir", required=True, type=click.Path(file_okay=False), help="The run directory."
)
@click.option(
    "--config",
    "model",
    default=None,
    type=click.Choice(list(SIZES)),
    help="Model size  [default: octo-tiny; with --init, the pretrained run's size]",
)
@click.option("--steps", type=click.IntRange(min=1), default=1000, show_default=True)
@click.option("--batch-size", type=click.IntRange(min=1), default=8, show_default=True)
@click.option("--lr", "learning_rate", type=float, default=3e-4, show_default=True)
@click.option(
    "--warmup", "warmup_steps", type=click.IntRange(min=0), default=2000, show_default=True
)
@click.option(
    "--lr-schedule",
    type=click.Choice(["rsqrt", "cosine"]),
    default="rsqrt",
    show_default=True,
    help="Decay after warmup: the report's inverse square root, or a cosine to 0 at --steps.",
)
@click.option("--eval-every", type=click.IntRange(min=1), default=100, show_default=True)
@click.option("--checkpoint-every", type=click.IntRange(min=1), default=100, show_default=True)
@click.option("--log-every", type=click.IntRange(min=1), default=10, show_default=True)
@click.option(
    "--text-encoder",
    type=click.Choice(["use", "t5", "hash"]),
    default=None,
    help="Instruction encoder  [default: use; with --init, the pretrained run's]",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--resume",
    is_flag=True,
    help="Continue the run in --out from its last checkpoint, same data order.",
)
@click.option(
    "--init",
    "init_from",
    type=click.Path(exists=True, file_okay=False),
    help="Finetune: start from this run's parameters.",
)
@click.option(
    "--coordinator",
    help="Multi-process: the coordinator's HOST:PORT (or $OXE_COORDINATOR / $JAX_COORDINATOR_ADDRESS).",
)
@click.option("--num-processes", type=click.IntRange(min=1), help="Multi-process: how many.")
@click.option("--process-id", type=click.IntRange(min=0), help="Multi-process: this one's index.")
@click.option(
    "--shard-params", is_flag=True, help="Shard parameters and optimizer state (FSDP-style)."
)
@click.option(
    "--accumulate",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Gradient accumulation: micro-batches per step.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the final summary as JSON.")
def train(manifest_path, run_dir, model, resume, init_from, as_json, **opts):
    """Train (or finetune) the Octo policy on MANIFEST's stream, over every device (and, with
    --coordinator/--num-processes/--process-id, every process)."""
    from octo_train.config import TrainConfig  # lazily: octo_train loads JAX and Flax (~2.5 s)
    from octo_train.parallel import ParallelConfig  # lazily: JAX, as above
    from octo_train.train import train as run_training  # lazily: JAX and Flax, as above

    pcfg = ParallelConfig(**{k: opts.pop(k) for k in _PARALLEL_KEYS})
    cfg = TrainConfig(**opts)
    # with --json, stdout carries the JSON alone: the run's log lines go to stderr
    log = contextlib.redirect_stdout(sys.stderr) if as_json else contextlib.nullcontext()
    with log:
        result = run_training(
            manifest_path,
            run_dir,
            model=model,
            train_cfg=cfg,
            resume=resume,
            init_from=init_from,
            parallel_cfg=pcfg,
        )
    if as_json:
        echo_json({**dataclasses.asdict(result), "run_dir": run_dir})
        return
    val = f", validation loss {result.val_loss:.4f}" if result.val_loss is not None else ""
    click.echo(
        f"trained {result.model} for {result.steps} steps: loss {result.first_loss:.4f} -> {result.last_loss:.4f}{val}; {result.samples_per_s:.1f} samples/s"
    )
    click.echo(f"  run: {run_dir} (checkpoints, metrics.jsonl, tensorboard/)")


_PARALLEL_KEYS = ("coordinator", "num_processes", "process_id", "shard_params", "accumulate")


@click.command(epilog=ALLOCATOR_NOTE)
@click.option("--out", "out_dir", default="demo_out", show_default=True, type=click.Path())
@click.option(
    "--minutes",
    type=float,
    default=15.0,
    show_default=True,
    help="Time limit: before training, the demo times a few steps and warns when this machine "
    "would take longer. It never cuts steps: the numbers are the same on any machine.",
)
@click.option(
    "--model",
    default=DEMO_MODEL,
    show_default=True,
    type=click.Choice(list(SIZES)),
    help="Model size of every training run (`oxe mix learn`'s: --learn-model).",
)
@click.option(
    "--steps",
    type=click.IntRange(min=1),
    default=DEMO_STEPS,
    show_default=True,
    help="Training steps of the gripper-alignment ablation's runs (the good datasets).",
)
@click.option(
    "--curation-steps",
    type=click.IntRange(min=1),
    default=DEMO_CURATION_STEPS,
    show_default=True,
    help="Training steps of the runs on the mixture with the bad dataset.",
)
@click.option(
    "--learn-model",
    default=DEMO_LEARN_MODEL,
    show_default=True,
    type=click.Choice(list(SIZES)),
    help="Model size of `oxe mix learn`'s reference and proxy runs.",
)
@click.option(
    "--learn-steps",
    default=",".join(map(str, DEMO_LEARN_STEPS)),
    show_default=True,
    callback=lambda ctx, param, value: _step_pair(value),
    help="`oxe mix learn`'s reference and proxy steps, comma-separated.",
)
@click.option(
    "--episodes",
    type=click.IntRange(min=2),
    default=40,
    show_default=True,
    help="Generated training episodes per dataset.",
)
@click.option("--eval-episodes", type=click.IntRange(min=1), default=12, show_default=True)
@click.option(
    "--image-size",
    type=click.IntRange(min=16),
    default=64,
    show_default=True,
    help="Primary camera size (wrist: half).",
)
@click.option("--batch-size", type=click.IntRange(min=1), default=16, show_default=True)
@click.option(
    "--seeds",
    default="0,1",
    show_default=True,
    callback=lambda ctx, param, value: _seed_list(value),
    help="Comma-separated training seeds, each used by every kind of run (at least 2: the "
    "comparisons are judged against their spread).",
)
def demo(
    out_dir,
    minutes,
    model,
    steps,
    curation_steps,
    learn_model,
    learn_steps,
    episodes,
    eval_episodes,
    image_size,
    batch_size,
    seeds,
):
    """The main job end to end on a built-in default: generate, convert, inspect, mix, train, evaluate, report."""
    from oxe_pipeline.app.demo import run_demo  # lazily: the demo trains, so it loads JAX and Flax

    run_demo(
        out_dir,
        minutes=minutes,
        model=model,
        steps=steps,
        curation_steps=curation_steps,
        learn_model=learn_model,
        learn_steps=learn_steps,
        episodes=episodes,
        eval_episodes=eval_episodes,
        image_size=image_size,
        batch_size=batch_size,
        seeds=seeds,
    )


def _step_pair(value: str) -> tuple[int, int]:
    """ "800,800" -> (800, 800): two positive step counts."""
    try:
        pair = tuple(int(v) for v in value.split(","))
    except ValueError:
        pair = ()
    if len(pair) != 2 or min(pair) < 1:
        raise click.BadParameter(f"{value!r}: give two positive integers, e.g. 800,800")
    return pair


def _seed_list(value: str) -> tuple[int, ...]:
    """ "0,1" -> (0, 1); fewer than two, repeats or non-integers are a usage error."""
    try:
        seeds = tuple(int(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter(
            f"{value!r}: give integers separated by commas, e.g. 0,1"
        ) from None
    if len(seeds) < 2 or len(set(seeds)) != len(seeds):
        raise click.BadParameter(f"{value!r}: give at least two different seeds")
    return seeds
