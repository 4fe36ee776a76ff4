"""`oxe mix build` (a mixture -> a training manifest), `oxe mix sample` (look at its stream) and
`oxe mix learn` (Re-Mix's learned weights, app/mix_learn.py)."""

from __future__ import annotations

import sys
from typing import Any

import click

from octo_train import parallel
from octo_train.config import LEARN_IMAGE_SIZE, LEARN_MODEL, LEARN_STEPS
from oxe_pipeline.app import mix_learn
from oxe_pipeline.app.cli_options import ALLOCATOR_NOTE, echo_json, parse_overrides, parse_size
from oxe_pipeline.app.cli_train import train as train_cmd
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
@click.option(
    "--allow-missing",
    is_flag=True,
    help="Leave out (and list) the datasets the mixture names that DATA_DIR lacks, instead of "
    "failing.",
)
@click.option("--json", "as_json", is_flag=True, help="Machine-readable summary.")
def mix_build(mixture, data_dir, out_path, overrides, allow_missing, as_json):
    """Resolve MIXTURE (a name or a file) against DATA_DIR and write the training manifest."""
    m = M.build_manifest(mixture, data_dir, parse_overrides(overrides), allow_missing=allow_missing)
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
    for line in m.get("warnings", []):
        click.secho(f"  warning: {line}", fg="yellow", err=True)
    for line in qa_removal_lines(m):
        click.echo(line)


BATCH_HELP = "The global batch, split over every device."


@mix.command("learn", epilog=ALLOCATOR_NOTE)
@click.argument("mixture")
@click.option("--data-dir", required=True, help="Where the mixture's standardized datasets are.")
@click.option(
    "--out",
    "out_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="The learned mixture file (LEARNED.toml; .json and .png written beside it).",
)
@click.option(
    "--model",
    default=LEARN_MODEL,
    show_default=True,
    help="Size of both policies (the default gives good weights; dummy is the quick setting).",
)
@click.option(
    "--reference-steps", type=click.IntRange(min=1), default=LEARN_STEPS[0], show_default=True
)
@click.option(
    "--proxy-steps", type=click.IntRange(min=1), default=LEARN_STEPS[1], show_default=True
)
@click.option(
    "--batch-size", type=click.IntRange(min=1), default=16, show_default=True, help=BATCH_HELP
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--step-size", type=float, default=0.2, show_default=True, help="The weights' learning rate."
)
@click.option(
    "--smoothing", type=float, default=1e-3, show_default=True, help="Toward the initial weights."
)
@click.option("--text-encoder", default="use", show_default=True, help="use, t5 or hash.")
@click.option(
    "--image-size",
    default="x".join(map(str, LEARN_IMAGE_SIZE)),
    show_default=True,
    help="Learn with every camera decoded at most N or HxW (a smaller one as it is); full: at "
    "the mixture's stream sizes, as `oxe train` would.",
)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Stream setting.")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable summary.")
def mix_learn_cmd(mixture, data_dir, out_path, overrides, as_json, image_size, **options):
    """Learn MIXTURE's weights (Re-Mix: DoReMi group DRO over its datasets) on DATA_DIR, over
    every device (and, with --coordinator/--num-processes/--process-id, every process); progress
    on stderr, per phase: step, loss and the current weights."""
    from octo_train.remix import RemixConfig  # lazily: octo_train loads JAX

    pcfg = parallel.ParallelConfig(**{k: options.pop(k) for k in _PARALLEL_KEYS})
    size = None if image_size.strip().lower() == "full" else parse_size(image_size)
    cfg = RemixConfig(**options, image_size=size)
    topo = parallel.initialize(pcfg.coordinator, pcfg.num_processes, pcfg.process_id)
    steps = {"reference": cfg.reference_steps, "proxy": cfg.proxy_steps}
    with _LearnBar(steps, enabled=topo.process_index == 0) as bar:
        s = mix_learn.run_learn(
            mixture, data_dir, out_path, cfg, parse_overrides(overrides), bar, pcfg
        )
    if as_json:
        echo_json(s)
    else:
        click.echo(mix_learn.format_summary(s))


_PARALLEL_KEYS = ("coordinator", "num_processes", "process_id", "shard_params")
# oxe train's own options for these (before --set and --json), so both verbs take and explain
# them alike
_at = [p.name for p in mix_learn_cmd.params].index("overrides")
mix_learn_cmd.params[_at:_at] = [p for p in train_cmd.params if p.name in _PARALLEL_KEYS]


class _LearnBar:
    """Progress on stderr, a tqdm bar per phase (the reference run, then the proxy run) with
    its step, the loss and the current weights (the initial ones through the reference run)."""

    def __init__(self, steps: dict[str, int], enabled: bool):
        self.steps, self.enabled, self.bar, self.phase = steps, enabled, None, None

    def __enter__(self):
        self._open("reference")
        return self

    def __exit__(self, *exc):
        self._close()

    def _open(self, phase: str) -> None:
        self._close()
        self.phase = phase
        if self.enabled:
            from tqdm import tqdm

            self.bar = tqdm(
                total=self.steps[phase],
                unit="step",
                desc=f"mix learn: {phase}",
                file=sys.stderr,
                dynamic_ncols=True,
            )

    def _close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __call__(self, phase: str, step: int, total: int, loss: float, weights) -> None:
        if phase != self.phase:
            self._open(phase)
        if self.bar is not None:
            shares = " ".join(f"{n[:20]} {w:.1%}" for n, w in weights.items())
            self.bar.set_postfix_str(f"loss {loss:.3f} | {shares}", refresh=False)
            self.bar.update(1)


def qa_removal_lines(m: dict[str, Any]) -> list[str]:
    """What the mixture's QA filters took out of each dataset, one line per dataset and filter."""
    lines = []
    for d in m["datasets"]:
        qa = d.get("qa")
        if not qa:
            continue
        r = qa["removed"]
        lines.append(
            f"  QA filters on {d['name']}: {r['episodes']} episodes ({r['frames']} frames) left out, "
            f"{r['trimmed_frames']} idle frames trimmed; {qa['kept_fraction']:.1%} of frames kept"
        )
        lines += [
            f"    {flag:24} {c['episodes']:>6} episodes {c['frames']:>8} frames"
            for flag, c in r["by_filter"].items()
        ]
    return lines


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
        "datasets": [
            {k: d[k] for k in keep}
            | (
                {"qa_removed": d["qa"]["removed"], "qa_kept_fraction": d["qa"]["kept_fraction"]}
                if d.get("qa")
                else {}
            )
            for d in m["datasets"]
        ],
        "excluded": m["excluded"],
        "action_dim": m["action_dim"],
        "proprio_dim": m["proprio_dim"],
        "action_encodings": m["action_encodings"],
        "stream": m["stream"],
        "warnings": m.get("warnings", []),
    }
