"""`oxe qa`: the episode-level data-quality report of standardized datasets."""

from __future__ import annotations

import click

from oxe_pipeline.app.cli_options import echo_json, workers_option
from oxe_pipeline.stats import qa, qa_episode, qa_report


@click.command(
    name="qa", context_settings={"ignore_unknown_options": True, "allow_extra_args": True}
)
@click.argument("path", type=click.Path())
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    help="Write the summary here and each dataset's QA files under OUT/NAME/VERSION/ "
    "(default: beside the data, the summary into PATH).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the run summary as JSON.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.option(
    "--runner",
    help="Run as an Apache Beam pipeline on this runner (DirectRunner, DaskRunner, "
    "DataflowRunner, ...), as oxe convert does; other Beam pipeline options pass through "
    "(e.g. --dask_client_address=HOST:PORT). Default: this process (see --workers).",
)
@workers_option(
    "Processes on this machine checking shards in parallel (the same output); for a cluster "
    "of machines use --runner."
)
@click.option(
    "--fail-on",
    type=click.Choice(qa_episode.SEVERITIES),
    help="Exit with code 1 when any episode carries a flag of this severity or higher "
    "(CI gating; each flag's code and severity are in oxe_qa.json).",
)
@click.pass_context
def qa_command(ctx, path, out, as_json, no_progress, runner, workers, fail_on):
    """Flag episodes of a standardized dataset (or of every dataset in a data dir): idle
    stretches, duplicates (within and across datasets), outlier actions, a gripper that never
    changes, blank or frozen camera frames, placeholder instructions, episodes of 1-2 steps.

    Writes oxe_qa.json and oxe_qa.parquet per dataset and qa_summary.txt / qa_summary.png.
    A dataset checked before with the same data, checks and thresholds is not read again."""
    if ctx.args and runner is None:
        runner = "DirectRunner"  # Beam options given: a Beam run
    summary = qa.run_qa(
        path,
        out=out,
        progress=not no_progress,
        workers=workers,
        runner=runner,
        pipeline_args=tuple(ctx.args),
    )
    failing = qa_episode.flags_at_least(summary, fail_on) if fail_on else {}
    if as_json:
        echo_json({**summary, "failed_on": failing} if fail_on else summary)
    else:
        click.echo(qa_report.summary_text(summary, qa.FLAGS), nl=False)
        reused = [d["dataset"] for d in summary["datasets"] if d["reused"]]
        if reused:
            click.echo(f"reused (unchanged since their last check): {', '.join(reused)}")
        click.echo(f"summary: {summary['summary_text']}, {summary['summary_plot']}")
        click.echo(f"took {summary['seconds']:.1f} s on {summary['runner']}")
    if failing:
        found = ", ".join(f"{f} ({qa.FLAG_CODES[f][0]}): {n} episodes" for f, n in failing.items())
        click.echo(f"qa failed on {fail_on} or worse: {found}", err=True)
        raise SystemExit(1)
