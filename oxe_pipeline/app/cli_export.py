"""`oxe export`: a standardized dataset or a mixture manifest as a LeRobotDataset v3.0 dir."""

from __future__ import annotations

import dataclasses

import click

from oxe_pipeline.app.cli_options import echo_json
from oxe_pipeline.lerobot import export as lerobot_export


@click.command(name="export")
@click.argument("target", type=click.Path())
@click.option(
    "--out", required=True, type=click.Path(), help="The LeRobot dataset directory to write."
)
@click.option("--images", is_flag=True, help="Store frames as images (exact), not as video.")
@click.option(
    "--codec",
    type=click.Choice(["av1", "h264"]),
    default="av1",
    show_default=True,
    help="Video codec (LeRobot's choices; both through PyAV).",
)
@click.option(
    "--crf", type=click.IntRange(0, 63), default=30, show_default=True, help="Video quality."
)
@click.option(
    "--pix-fmt",
    type=click.Choice(["yuv420p", "yuv444p"]),
    default="yuv420p",
    show_default=True,
    help="Video pixel format: yuv444p keeps full colour resolution (h264 only).",
)
@click.option(
    "--fps", type=click.IntRange(min=1), help="Frames per second (default: the catalog's rate)."
)
@click.option("--episodes-per-file", type=click.IntRange(min=1), default=64, show_default=True)
@click.option(
    "--max-episodes", type=click.IntRange(min=1), help="Only the first N episodes of each split."
)
@click.option("--robot-type", help="info.json's robot_type (default: the dataset or mixture).")
@click.option("--overwrite", is_flag=True, help="Replace an existing output.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable summary.")
def export(
    target,
    out,
    images,
    codec,
    crf,
    pix_fmt,
    fps,
    episodes_per_file,
    max_episodes,
    robot_type,
    overwrite,
    no_progress,
    as_json,
):
    """Export TARGET (a standardized dataset dir, or a manifest JSON from `oxe mix build`) to
    OUT as a LeRobotDataset v3.0: cameras as observation.images.ROLE, observation.state,
    action, the instruction as the task; each episode's source dataset and weight in
    meta/episodes, the statistics in meta/stats.json. Resumable: rerun the same command."""
    options = lerobot_export.ExportOptions(
        images=images,
        codec=codec,
        crf=crf,
        pix_fmt=pix_fmt,
        fps=fps,
        episodes_per_file=episodes_per_file,
        max_episodes=max_episodes,
        overwrite=overwrite,
        progress=not no_progress,
        robot_type=robot_type,
    )
    result = lerobot_export.export(target, out, options)
    if as_json:
        echo_json(dataclasses.asdict(result))
        return
    stored = "images" if result.video is None else f"{result.video} video"
    click.echo(
        f"exported {', '.join(result.sources)} -> {result.path}: {result.episodes} episodes, "
        f"{result.frames} frames at {result.fps} fps, {stored} "
        f"({result.files} files, {result.resumed_files} resumed) in {result.seconds:.1f} s"
    )
