"""The data verbs: `oxe convert`, `oxe generate`, `oxe datasets`, `oxe inspect`."""

from __future__ import annotations

import dataclasses
import json
import os

import click

from mixtures import load_mixture
from mixtures.resolve import resolve
from oxe_pipeline import convert as conv
from oxe_pipeline import stats
from oxe_pipeline.app import datasets_doc, inspection, plots
from oxe_pipeline.app.cli_options import echo_json, parse_size, workers_option
from oxe_pipeline.convert.publish_copy import publish_copied
from oxe_pipeline.core import schema
from oxe_pipeline.core.errors import OxeError, SpecError
from oxe_pipeline.synth import samples
from standardizers import registry
from standardizers.user_spec import load_spec_file


@click.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
@click.argument("name")
@click.option(
    "--src",
    required=True,
    type=click.Path(),
    help="Raw TFDS dataset directory (holds dataset_info.json), local or gs:// / s3://; or a "
    "LeRobot v3.0 / v2.1 dataset directory, or a LeRobot hub repo id (ORG/NAME) already in the "
    "local Hugging Face cache, read through a spec file (docs/lerobot.md).",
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
@workers_option(
    "Worker processes on this machine (forked for the run); for a cluster of machines use --runner."
)
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable summary.")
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
    workers,
    no_progress,
    as_json,
):
    """Convert raw RLDS dataset NAME at SRC into the standard schema (an Apache Beam pipeline)."""
    std = _load_standardizer(name, spec_file)
    options = conv.ConvertOptions(
        image_size=parse_size(image_size),
        wrist_size=parse_size(wrist_size, "--wrist-size"),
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
        workers=workers,
    )
    if no_gripper_alignment:
        click.secho(
            "warning: --no-gripper-alignment keeps raw gripper values (debugging only)",
            fg="yellow",
            err=True,
        )
    result = conv.convert(std, src, data_dir, options)
    if as_json:
        echo_json(dataclasses.asdict(result))
    else:
        _print_conversion(result)


def _load_standardizer(name: str, spec_file: str | None):
    """The built-in standardizer NAME, or the one a spec file declares (which must be NAME)."""
    if spec_file:
        std = load_spec_file(spec_file)
        if std.name != name:
            raise SpecError(f"spec file {spec_file} describes {std.name!r}, not {name!r}")
        return std
    return registry.get(name)


def _print_conversion(result) -> None:
    """A finished conversion as a few lines: splits, layout, resumed shards, warnings."""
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


@click.command()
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
    spec = None
    if spec_json:
        with open(spec_json) as f:
            spec = json.load(f)
    episodes = {k: v for k, v in {"train": n_train, "val": n_val}.items() if v}
    path = samples.generate_dataset(name, out_dir, spec=spec, episodes=episodes, seed=seed)
    click.echo(f"wrote {path} ({', '.join(f'{k} {v}' for k, v in episodes.items())} episodes)")


@click.command()
@click.option("--json", "as_json", is_flag=True, help="Machine-readable: one object per dataset.")
@click.option("--markdown", is_flag=True, help="The docs/datasets.md page.")
def datasets(as_json, markdown):
    """Every known dataset: standardized or rejected (why), encoding, cameras, gripper, language."""
    rows = datasets_doc.dataset_rows()
    if as_json:
        echo_json(rows)
    elif markdown:
        click.echo(datasets_doc.markdown(rows), nl=False)
    else:
        click.echo(datasets_doc.table(rows))


@click.command()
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
    if mixture:
        res = resolve(load_mixture(mixture), data_dir)
        doc = res.as_json()
        if plot:
            plots.plot_mixture_shares(
                doc["datasets"], plot, title=f"{res.mixture.name}: sampling shares"
            )
        if as_json:
            echo_json(doc)
        else:
            click.echo(inspection.mixture_report(res))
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
        echo_json(docs if len(docs) > 1 else docs[0])


@click.command()
@click.argument("path")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable summary.")
def publish(path, as_json):
    """Publish a standardized dataset copied into a bucket with ordinary tools (gsutil, aws s3
    cp): check every shard against its oxe_conversion.json and record index, then write the
    commit marker that readers wait for. PATH is DATA_DIR/NAME/VERSION."""
    result = publish_copied(path)
    if as_json:
        echo_json(result)
    elif result["already"]:
        click.echo(
            f"{result['path']}: checked ({len(result['objects'])} objects); already published"
        )
    else:
        click.echo(f"{result['path']}: checked {len(result['objects'])} objects; published")
