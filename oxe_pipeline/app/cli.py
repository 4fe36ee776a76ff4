"""`oxe`: the command line. One verb per job; heavy libraries load only when a verb needs them."""

from __future__ import annotations

import logging
import os
import sys

import click

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")


def _quiet_libraries() -> None:
    logging.getLogger().setLevel(logging.ERROR)
    for name in ("absl", "apache_beam", "tensorflow", "jax", "orbax"):
        logging.getLogger(name).setLevel(logging.ERROR)
    # Beam logs a failing DoFn's exception with its traceback before re-raising it; the
    # conversion's own errors are then reported once, as one line, by _OxeGroup
    logging.getLogger("apache_beam.runners.common").setLevel(logging.CRITICAL)
    try:
        import absl.logging

        absl.logging.set_verbosity(absl.logging.ERROR)
    except ImportError:
        pass


class _OxeGroup(click.Group):
    """Turns the project's errors into one clear line on stderr and exit code 2."""

    def invoke(self, ctx):
        from oxe_pipeline.core.errors import OxeError

        try:
            return super().invoke(ctx)
        except OxeError as exc:
            click.secho(f"error: {exc}", fg="red", err=True)
            sys.exit(exc.exit_code)


@click.group(cls=_OxeGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="oxe-pipeline")
def main() -> None:
    """Curate Open X-Embodiment robot datasets: convert, inspect, mix, train."""
    _quiet_libraries()


def _parse_size(value: str | None) -> tuple[int, int] | None:
    if value is None:
        return None
    text = value.lower().replace(" ", "")
    try:
        if "x" in text:
            h, w = (int(v) for v in text.split("x", 1))
        else:
            h = w = int(text)
    except ValueError:
        raise click.BadParameter(f"{value!r}: use N or HxW, e.g. 256 or 224x288") from None
    if h < 8 or w < 8:
        raise click.BadParameter(f"{value!r}: images must be at least 8x8")
    return h, w


@main.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
@click.argument("name")
@click.option(
    "--src",
    required=True,
    type=click.Path(),
    help="Raw TFDS dataset directory (holds dataset_info.json).",
)
@click.option(
    "--out",
    "data_dir",
    required=True,
    type=click.Path(),
    help="Data dir; writes DATA_DIR/NAME/VERSION.",
)
@click.option(
    "--spec",
    "spec_file",
    type=click.Path(exists=True, dir_okay=False),
    help="A TOML/YAML standardizer for a dataset no built-in one knows.",
)
@click.option("--image-size", help="Primary (and secondary) camera size, N or HxW. Default 256.")
@click.option("--wrist-size", help="Wrist camera size, N or HxW. Default 128.")
@click.option("--keep-image-size", is_flag=True, help="Keep each camera's source size.")
@click.option(
    "--with-secondary", is_flag=True, help="Also write the secondary camera where one is mapped."
)
@click.option(
    "--max-episodes",
    type=click.IntRange(min=1),
    help="Convert only the first N episodes of each split (dry runs).",
)
@click.option("--episodes-per-shard", type=click.IntRange(min=1), default=256, show_default=True)
@click.option("--overwrite", is_flag=True, help="Replace an existing output.")
@click.option(
    "--on-bad-episode",
    type=click.Choice(["fail", "skip"]),
    default="fail",
    show_default=True,
    help="skip: report bad episodes in bad_episodes.json and go on.",
)
@click.option(
    "--no-gripper-alignment",
    is_flag=True,
    help="DEBUG: keep the raw gripper value instead of the dataset's gripper rule.",
)
@click.option(
    "--no-episode-filter",
    is_flag=True,
    help="Keep the episodes the standardizer's filter leaves out (e.g. kuka's failed grasps).",
)
@click.option(
    "--runner",
    default="DirectRunner",
    show_default=True,
    help="Beam runner; other Beam pipeline options pass through.",
)
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.pass_context
def convert(
    ctx,
    name,
    src,
    data_dir,
    spec_file,
    image_size,
    wrist_size,
    keep_image_size,
    with_secondary,
    max_episodes,
    episodes_per_shard,
    overwrite,
    on_bad_episode,
    no_gripper_alignment,
    no_episode_filter,
    runner,
    no_progress,
):
    """Convert raw RLDS dataset NAME at SRC into the standard schema (an Apache Beam pipeline)."""
    from oxe_pipeline import convert as conv

    std = _load_standardizer(name, spec_file)
    options = conv.ConvertOptions(
        image_size=_parse_size(image_size),
        wrist_size=_parse_size(wrist_size),
        keep_image_size=keep_image_size,
        include_secondary=with_secondary,
        max_episodes=max_episodes,
        episodes_per_shard=episodes_per_shard,
        overwrite=overwrite,
        align_gripper=not no_gripper_alignment,
        on_bad_episode=on_bad_episode,
        episode_filter=not no_episode_filter,
        runner=runner,
        pipeline_args=tuple(ctx.args),
        progress=not no_progress,
    )
    if no_gripper_alignment:
        click.secho(
            "warning: --no-gripper-alignment keeps raw gripper values (debugging only)",
            fg="yellow",
            err=True,
        )
    result = conv.convert(std, src, data_dir, options)
    _print_conversion(result)


def _load_standardizer(name: str, spec_file: str | None):
    if spec_file:
        from standardizers.user_spec import load_spec_file

        std = load_spec_file(spec_file)
        if std.name != name:
            from oxe_pipeline.core.errors import SpecError

            raise SpecError(f"spec file {spec_file} describes {std.name!r}, not {name!r}")
        return std
    from standardizers import registry

    return registry.get(name)


def _print_conversion(result) -> None:
    from oxe_pipeline.core import schema

    click.echo(f"wrote {result.path}")
    for split in result.episodes:
        click.echo(
            f"  {split:>8}: {result.episodes[split]:6d} episodes {result.steps[split]:8d} steps"
        )
    sizes = ", ".join(f"{r} {h}x{w}" for r, (h, w) in result.layout.image_sizes.items())
    click.echo(
        f"  cameras: {sizes}; proprio {result.layout.proprio_dim}-D; action {result.layout.action_encoding} {result.layout.action_dim}-D"
    )
    if result.resumed_units:
        click.echo(f"  resumed: {result.resumed_units} shard(s) from an interrupted run were kept")
    for w in result.warnings[:5]:
        click.secho(
            f"  warning: split {w['split']}, episode {w['episode']}: {w['reason']}", fg="yellow"
        )
    if len(result.warnings) > 5:
        click.secho(
            f"  ... {len(result.warnings) - 5} more warnings in oxe_conversion.json", fg="yellow"
        )
    if result.num_filtered:
        click.echo(
            f"  left out {sum(result.num_filtered.values())} episode(s) whose {result.filter_field} "
            "is false (the standardizer's filter; listed in filtered_episodes.json, "
            "--no-episode-filter keeps them)"
        )
    if result.skipped:
        click.secho(
            f"  skipped {len(result.skipped)} bad episode(s): see {os.path.join(result.path, schema.BAD_EPISODES_FILE)}",
            fg="yellow",
        )
    click.echo(f"  took {result.seconds:.1f} s")


@main.command()
@click.argument("path", required=False, type=click.Path())
@click.option("--mixture", help="A named mixture or a mixture file (TOML/YAML) instead of PATH.")
@click.option(
    "--data-dir",
    type=click.Path(),
    help="With --mixture: take sizes from the standardized data here.",
)
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@click.option(
    "--plot", type=click.Path(dir_okay=False), help="Write a PNG (histograms, or the mixture pie)."
)
@click.option("--recompute", is_flag=True, help="Ignore cached statistics.")
def inspect(path, mixture, data_dir, as_json, plot, recompute):
    """Statistics of a standardized dataset (or a data dir of them), or of a mixture."""
    import json

    from oxe_pipeline import stats
    from oxe_pipeline.app import inspection, plots
    from oxe_pipeline.core.errors import OxeError

    if mixture:
        from mixtures import load_mixture
        from mixtures.resolve import resolve

        res = resolve(load_mixture(mixture), data_dir)
        doc = res.as_json()
        if plot:
            plots.plot_mixture_shares(
                doc["datasets"], plot, title=f"{res.mixture.name}: sampling shares"
            )
        click.echo(json.dumps(doc, indent=2) if as_json else inspection.mixture_report(res))
        if plot and not as_json:
            click.echo(f"plot: {plot}")
        return
    if not path:
        raise OxeError("give a PATH (a standardized dataset or a data dir) or --mixture NAME")
    found = stats.find_datasets(path)
    if not found:
        raise OxeError(f"{path}: no standardized dataset (no dataset_info.json) at or below it")
    docs = []
    for i, ds in enumerate(found):
        st, cached = stats.load_statistics(ds, recompute=recompute)
        docs.append({"path": ds, "cached": cached, "statistics": st})
        if plot:
            target = plot if len(found) == 1 else plot.replace(".png", f"_{i}.png")
            plots.plot_dataset_statistics(st, target)
        if not as_json:
            click.echo(inspection.dataset_report(ds, st, cached))
    if as_json:
        click.echo(json.dumps(docs if len(docs) > 1 else docs[0], indent=2))


@main.command()
@click.option("--json", "as_json", is_flag=True, help="Machine-readable: one object per dataset.")
@click.option("--markdown", is_flag=True, help="The docs/datasets.md page.")
def datasets(as_json, markdown):
    """Every known dataset: standardized or rejected (why), encoding, cameras, gripper, language."""
    import json

    from oxe_pipeline.app import datasets_doc

    rows = datasets_doc.dataset_rows()
    if as_json:
        click.echo(json.dumps(rows, indent=2))
    elif markdown:
        click.echo(datasets_doc.markdown(rows), nl=False)
    else:
        click.echo(datasets_doc.table(rows))


@main.group()
def mix():
    """Build a mixture's manifest and sample its training stream."""


@mix.command("build")
@click.argument("mixture")
@click.option(
    "--data-dir",
    required=True,
    type=click.Path(exists=True, file_okay=False),
    help="Where the standardized datasets are.",
)
@click.option(
    "--out",
    "out_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="The manifest JSON to write.",
)
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="Stream setting, e.g. --set shuffle_buffer=1000 (JSON values).",
)
def mix_build(mixture, data_dir, out_path, overrides):
    """Resolve MIXTURE (a name or a file) against DATA_DIR and write the training manifest."""
    from oxe_pipeline.stream import manifest as M

    m = M.build_manifest(mixture, data_dir, _parse_overrides(overrides))
    M.write_manifest(m, out_path)
    click.echo(
        f"wrote {out_path}: {len(m['datasets'])} datasets, action {m['action_dim']}-D ({', '.join(m['action_encodings'])})"
    )
    for d in sorted(m["datasets"], key=lambda d: -d["weight"]):
        click.echo(
            f"  {d['name'][:48]:48} weight {d['weight']:7.2%}  {d['transitions']:>9} transitions  [{d['fingerprint']}]"
        )
    for e in m["excluded"]:
        click.secho(f"  excluded {e['name']}: {e['reason']}", fg="yellow")


def _parse_overrides(items) -> dict:
    import json

    out = {}
    for item in items:
        if "=" not in item:
            raise click.BadParameter(f"{item!r}: use KEY=VALUE")
        key, value = item.split("=", 1)
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value
    return out


@mix.command("sample")
@click.argument("manifest_path", type=click.Path(exists=True, dir_okay=False))
@click.option("--batches", type=click.IntRange(min=1), default=50, show_default=True)
@click.option(
    "--split", "role", type=click.Choice(["train", "val"]), default="train", show_default=True
)
@click.option(
    "--save-grid",
    type=click.Path(dir_okay=False),
    help="PNG of a few samples: history frames, goal, instruction.",
)
@click.option(
    "--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override a stream setting."
)
def mix_sample(manifest_path, batches, role, save_grid, overrides):
    """Stream BATCHES batches: realized shares against the targets, samples/s, peak RSS."""
    from oxe_pipeline.stream import report as sampling

    report = sampling.sample_stream(
        manifest_path,
        batches=batches,
        role=role,
        grid=save_grid,
        overrides=_parse_overrides(overrides),
    )
    click.echo(sampling.format_report(report))


@main.command()
@click.argument("manifest_path", type=click.Path(exists=True, dir_okay=False))
@click.option(
    "--out", "run_dir", required=True, type=click.Path(file_okay=False), help="The run directory."
)
@click.option(
    "--config",
    "model",
    default=None,
    type=click.Choice(["dummy", "octo-mini", "octo-tiny", "octo-small", "octo-base"]),
    help="Model size  [default: octo-tiny; with --init, the pretrained run's size]",
)
@click.option("--steps", type=click.IntRange(min=1), default=1000, show_default=True)
@click.option("--batch-size", type=click.IntRange(min=1), default=8, show_default=True)
@click.option("--lr", "learning_rate", type=float, default=3e-4, show_default=True)
@click.option(
    "--warmup", "warmup_steps", type=click.IntRange(min=0), default=2000, show_default=True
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
def train(
    manifest_path,
    run_dir,
    model,
    steps,
    batch_size,
    learning_rate,
    warmup_steps,
    eval_every,
    checkpoint_every,
    log_every,
    text_encoder,
    seed,
    resume,
    init_from,
):
    """Train (or finetune) the Octo policy on MANIFEST's stream."""
    from octo_train.config import TrainConfig
    from octo_train.train import train as run_training

    cfg = TrainConfig(
        steps=steps,
        batch_size=batch_size,
        learning_rate=learning_rate,
        warmup_steps=warmup_steps,
        eval_every=eval_every,
        checkpoint_every=checkpoint_every,
        log_every=log_every,
        seed=seed,
        text_encoder=text_encoder,
    )
    result = run_training(
        manifest_path, run_dir, model=model, train_cfg=cfg, resume=resume, init_from=init_from
    )
    val = f", validation loss {result.val_loss:.4f}" if result.val_loss is not None else ""
    click.echo(
        f"trained {result.model} for {result.steps} steps: loss {result.first_loss:.4f} -> {result.last_loss:.4f}{val}; {result.samples_per_s:.1f} samples/s"
    )
    click.echo(f"  run: {run_dir} (checkpoints, metrics.jsonl, tensorboard/)")


@main.command()
@click.argument("name")
@click.option("--out", "out_dir", required=True, type=click.Path(), help="Writes OUT/NAME/VERSION.")
@click.option(
    "--train",
    "n_train",
    type=click.IntRange(min=0),
    default=4,
    show_default=True,
    help="Episodes in the train split.",
)
@click.option(
    "--val",
    "n_val",
    type=click.IntRange(min=0),
    default=2,
    show_default=True,
    help="Episodes in the val split.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--spec-json",
    type=click.Path(exists=True, dir_okay=False),
    help="Use this flat feature spec (JSON) instead of the catalog's.",
)
def generate(name, out_dir, n_train, n_val, seed, spec_json):
    """Write a small sample of dataset NAME in its exact raw RLDS schema (no download)."""
    import json

    from oxe_pipeline.synth import samples

    spec = None
    if spec_json:
        with open(spec_json) as f:
            spec = json.load(f)
    episodes = {k: v for k, v in {"train": n_train, "val": n_val}.items() if v}
    path = samples.generate_dataset(name, out_dir, spec=spec, episodes=episodes, seed=seed)
    click.echo(f"wrote {path} ({', '.join(f'{k} {v}' for k, v in episodes.items())} episodes)")


@main.command()
@click.option("--out", "out_dir", default="demo_out", show_default=True, type=click.Path())
@click.option(
    "--minutes",
    type=float,
    default=15.0,
    show_default=True,
    help="Time budget; training steps are chosen to fit it.",
)
@click.option(
    "--model",
    default="auto",
    show_default=True,
    type=click.Choice(["auto", "dummy", "octo-mini", "octo-tiny", "octo-small"]),
    help="auto: octo-tiny when it can learn within the budget, else octo-mini.",
)
@click.option(
    "--steps", type=click.IntRange(min=1), help="Training steps per run (default: fit the budget)."
)
@click.option(
    "--episodes",
    type=click.IntRange(min=2),
    default=40,
    show_default=True,
    help="Generated training episodes per dataset.",
)
@click.option("--eval-episodes", type=click.IntRange(min=1), default=6, show_default=True)
@click.option(
    "--image-size",
    type=click.IntRange(min=16),
    default=64,
    show_default=True,
    help="Primary camera size (wrist: half).",
)
@click.option("--batch-size", type=click.IntRange(min=1), default=16, show_default=True)
def demo(out_dir, minutes, model, steps, episodes, eval_episodes, image_size, batch_size):
    """The main job end to end on a built-in default: generate, convert, inspect, mix, train, evaluate, report."""
    from oxe_pipeline.app.demo import run_demo

    run_demo(
        out_dir,
        minutes=minutes,
        model=model,
        steps=steps,
        episodes=episodes,
        eval_episodes=eval_episodes,
        image_size=image_size,
        batch_size=batch_size,
    )


if __name__ == "__main__":
    main()
