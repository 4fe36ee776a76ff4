"""`oxe mix build` (a mixture -> a training manifest) and `oxe mix sample` (look at its stream)."""

from __future__ import annotations

from typing import Any

import click

from oxe_pipeline.app.cli_options import echo_json, parse_overrides
from oxe_pipeline.stream import manifest as M
from oxe_pipeline.stream import report as stream_report


@click.group()
def mix():
    """Build a mixture's manifest and sample its training stream."""


@mix.command("build")
@click.argument("mixture")
@click.option(
    "--data-dir",
    required=True,
    help="Where the standardized datasets are: a folder, gs://BUCKET/PREFIX or s3://BUCKET/PREFIX.",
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
@click.option("--json", "as_json", is_flag=True, help="Machine-readable summary.")
def mix_build(mixture, data_dir, out_path, overrides, as_json):
    """Resolve MIXTURE (a name or a file) against DATA_DIR and write the training manifest."""
    m = M.build_manifest(mixture, data_dir, parse_overrides(overrides))
    M.write_manifest(m, out_path)
    if as_json:
        echo_json(manifest_summary(m, out_path))
        return
    click.echo(
        f"wrote {out_path}: {len(m['datasets'])} datasets, action {m['action_dim']}-D ({', '.join(m['action_encodings'])})"
    )
    for d in sorted(m["datasets"], key=lambda d: -d["weight"]):
        click.echo(
            f"  {d['name'][:48]:48} weight {d['weight']:7.2%}  {d['transitions']:>9} transitions  [{d['fingerprint']}]"
        )
    for e in m["excluded"]:
        click.secho(f"  excluded {e['name']}: {e['reason']}", fg="yellow")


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
@click.option("--json", "as_json", is_flag=True, help="Machine-readable report.")
def mix_sample(manifest_path, batches, role, save_grid, overrides, as_json):
    """Stream BATCHES batches: realized shares against the targets, samples/s, peak RSS."""
    report = stream_report.sample_stream(
        manifest_path,
        batches=batches,
        role=role,
        grid=save_grid,
        overrides=parse_overrides(overrides),
    )
    if as_json:
        echo_json(report)
    else:
        click.echo(stream_report.format_report(report))


def manifest_summary(m: dict[str, Any], path: str) -> dict[str, Any]:
    """What `oxe mix build --json` prints: the manifest's datasets and weights without their
    statistics, what was excluded and why, and the stream settings."""
    keep = ("name", "path", "weight", "multiplier", "transitions", "episodes", "fingerprint")
    return {
        "manifest": path,
        "mixture": m["mixture"],
        "datasets": [{k: d[k] for k in keep} for d in m["datasets"]],
        "excluded": m["excluded"],
        "action_dim": m["action_dim"],
        "proprio_dim": m["proprio_dim"],
        "action_encodings": m["action_encodings"],
        "stream": m["stream"],
    }
