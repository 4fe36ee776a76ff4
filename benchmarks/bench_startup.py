"""CLI start-up: `oxe --help` against a bare Python start, both in fresh processes."""

from __future__ import annotations

import subprocess
import sys

from benchmarks.common import timed

TARGET_S = 1.5  # the bound for `oxe --help` on this machine class


def _run(args: list[str]) -> None:
    subprocess.run([sys.executable, *args], check=True, capture_output=True)


def run():
    bare, _ = timed(lambda: _run(["-c", "pass"]), repeats=5)
    help_s, _ = timed(lambda: _run(["-m", "oxe_pipeline.app.cli", "--help"]), repeats=5)
    yield (
        f"  `oxe --help`: {help_s:.2f} s median of 5 (a bare `python -c pass`: {bare:.2f} s, "
        f"{help_s / bare:.1f}x); the bound is {TARGET_S} s: "
        f"{'within' if help_s <= TARGET_S else 'OVER'}"
    )
