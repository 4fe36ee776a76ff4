"""What the demo's stages hand each other: the run's settings, its directories and what each
stage produced (app/demo.py runs the stages in order)."""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any

import click

from mixtures.resolve import find_in_data_dir
from octo_train.config import LEARN_MODEL, LEARN_STEPS

DEMO_DATASETS = ("bridge_dataset", "fractal20220817_data", "taco_play")
# what the demo's training runs compute (app/demo_train.py says why): fixed, never by a clock
DEMO_MODEL = "octo-micro"
# the gripper-alignment ablation's, on the good datasets: at 1000 steps one seed in four had
# not learned x yet (seeds 6-9: x within the seeds' spread of the mean action's; at 1500 all
# four far below it, docs/demo_runs.md)
DEMO_STEPS = 1500
DEMO_CURATION_STEPS = 1500  # on the mixture with the bad dataset (demo_train says why)
# `oxe mix learn`'s model and reference + proxy steps in the demo (its defaults): octo-micro at
# 800 + 800 left the bad dataset 36-39% (step size 0.2 or 1.0), octo-mini 17.8% (154 s against
# 75 s)
DEMO_LEARN_MODEL = LEARN_MODEL
DEMO_LEARN_STEPS = LEARN_STEPS
DIRS = ("raw", "raw_eval", "std", "std_unaligned", "std_eval", "runs", "plots")


@dataclasses.dataclass
class DemoRun:
    """One demo run: its settings, then what the stages fill in as they go."""

    out_dir: str
    minutes: float
    model: str
    steps: int
    curation_steps: int
    episodes: int
    eval_episodes: int
    seeds: tuple[int, ...]
    image_size: int
    batch_size: int
    learn_model: str
    learn_steps: tuple[int, int]
    t_start: float = dataclasses.field(default_factory=time.time)
    # the numbers results.json and report.md are written from
    results: dict[str, Any] = dataclasses.field(
        default_factory=lambda: {"datasets": list(DEMO_DATASETS), "timings": {}}
    )
    raw: dict[str, str] = dataclasses.field(default_factory=dict)  # generate: dataset -> path
    real: str | None = None  # convert: the real Bridge sample's source, when ../shared has it
    mix_file: str = ""  # inspect
    dataset_stats: dict[str, dict] = dataclasses.field(default_factory=dict)
    real_stats: dict | None = None
    manifests: dict[str, str] = dataclasses.field(default_factory=dict)  # mix: kind -> path
    runs: list[tuple[str, int]] = dataclasses.field(default_factory=list)  # train: (kind, seed)
    run_dirs: dict[tuple[str, int], str] = dataclasses.field(default_factory=dict)
    bad_truth: dict = dataclasses.field(default_factory=dict)  # generate: planted defects

    @property
    def size(self) -> tuple[int, int]:
        """The primary camera's size."""
        return (self.image_size, self.image_size)

    @property
    def wrist(self) -> tuple[int, int]:
        """The wrist camera's size: half the primary's."""
        return (self.image_size // 2, self.image_size // 2)

    @property
    def good_mix_file(self) -> str:
        """The good datasets' mixture (the gripper-alignment ablation's)."""
        return os.path.join(self.out_dir, "demo_good_mixture.toml")

    def dir(self, key: str) -> str:
        """OUT_DIR/KEY, one of DIRS."""
        return os.path.join(self.out_dir, key)

    def dataset(self, key: str, name: str) -> str:
        """OUT_DIR/KEY/NAME/VERSION of a dataset the demo wrote (its newest version)."""
        return find_in_data_dir(self.dir(key), name)

    def plot(self, name: str) -> str:
        """OUT_DIR/plots/NAME."""
        return os.path.join(self.dir("plots"), name)

    def lap(self, stage: str) -> None:
        """Record the seconds since the start as the end of ``stage``."""
        self.results["timings"][stage] = time.time() - self.t_start


def say(step: str) -> None:
    """Print a stage's heading (``== i/7 ...``)."""
    click.secho(f"\n== {step}", bold=True)
