"""`oxe demo`: the whole job on a built-in default, no downloads, with a report.

1. generate raw samples in the real schemas of three OXE datasets whose conventions differ
   (bridge_dataset: continuous gripper, actions relabelled from state; fractal20220817_data:
   relative +-1 gripper commands, actions in a dict; taco_play: -1/+1 gripper with +1 open,
   wrist camera), plus held-out episodes for evaluation, and a bad dataset (jaco_play: random
   actions, planted duplicates and idle stretches; app/demo_curation.py);
2. convert them (Beam) with gripper alignment, the good ones once more without it (the
   debugging option), and the real Bridge sample when ../shared has it;
3. inspect: statistics, the mixture's shares;
4. `oxe qa`: episode-level quality flags, checked against what was planted;
5. build the manifests; picture some samples; learn the QA-filtered mixture's weights
   (`oxe mix learn`);
6. train Octo policies on the CPU (octo-micro, steps fixed by the configuration, every kind
   with every seed): the gripper-alignment ablation on the good datasets alone (curated:
   aligned, and unaligned), and Octo's size-balanced recipe against the learned + QA-filtered
   weights on the mixture with the bad dataset;
7. evaluate on held-out episodes of the good datasets against a mean-action baseline; write
   DIR/report.md.

Each step is one function taking the run's state (app/demo_state.py); training and evaluation
live in app/demo_train.py, which loads JAX, so importing this module stays light.
"""

from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import os
from types import ModuleType
from typing import Any

import click

from mixtures import load_mixture
from mixtures.resolve import resolve
from oxe_pipeline import convert, stats
from oxe_pipeline.app import demo_curation, demo_report, inspection, plots
from oxe_pipeline.app.demo_curation import BAD_DATASET
from oxe_pipeline.app.demo_state import (
    DEMO_CURATION_STEPS,
    DEMO_DATASETS,
    DEMO_LEARN_MODEL,
    DEMO_LEARN_STEPS,
    DEMO_MODEL,
    DEMO_STEPS,
    DIRS,
    DemoRun,
    say,
)
from oxe_pipeline.core import paths
from oxe_pipeline.stream import manifest
from oxe_pipeline.stream.report import sample_stream
from oxe_pipeline.synth import samples
from standardizers import registry

__all__ = ["DEMO_DATASETS", "GOOD_MIXTURE", "MIXTURE", "run_demo"]


def _mixture_toml(name: str, description: str, datasets: list[str]) -> str:
    """A size-balanced mixture file of the demo's datasets; an entry is a dataset's name, then
    its settings on lines of their own (``"taco_play\ndiverse = true"``)."""
    lines = [f'name = "{name}"', f'description = "{description}"', "balance = true"]
    lines.append('rules = ["require_images", "require_eef_delta"]')
    for entry in datasets:
        dataset, *settings = entry.split("\n")
        lines += ["", "[[datasets]]", f'name = "{dataset}"', *settings]
    return "\n".join(lines) + "\n"


# the gripper-alignment ablation's mixture: the good datasets alone
GOOD_MIXTURE = _mixture_toml(
    "demo_good",
    "The demo's three good OXE datasets with different conventions, size-balanced.",
    ["bridge_dataset", "fractal20220817_data", "taco_play"],
)
MIXTURE = _mixture_toml(
    "demo",
    "Three OXE datasets with different conventions and a bad one (jaco_play: random actions, "
    "duplicates, idle stretches), size-balanced (Octo's recipe).",
    ["bridge_dataset", "fractal20220817_data", "taco_play\ndiverse = true", "jaco_play"],
)


def run_demo(
    out_dir: str,
    *,
    minutes: float = 15.0,
    model: str = DEMO_MODEL,
    steps: int = DEMO_STEPS,
    curation_steps: int = DEMO_CURATION_STEPS,
    episodes: int = 40,
    eval_episodes: int = 12,
    seeds: tuple[int, ...] = (0, 1),
    image_size: int = 64,
    batch_size: int = 16,
    learn_model: str = DEMO_LEARN_MODEL,
    learn_steps: tuple[int, int] = DEMO_LEARN_STEPS,
) -> dict[str, Any]:
    """Run the demo into ``out_dir``; returns the report's numbers. Everything it computes is
    fixed by these arguments; ``minutes`` is the time limit it warns about before training."""
    run = DemoRun(
        out_dir,
        minutes,
        model,
        steps,
        curation_steps,
        episodes,
        eval_episodes,
        seeds,
        image_size,
        batch_size,
        learn_model,
        learn_steps,
    )
    for key in DIRS:
        os.makedirs(run.dir(key), exist_ok=True)
    generate(run)
    convert_datasets(run)
    inspect(run)
    demo_curation.quality(run)
    mix(run)
    _octo().train_policies(run)
    _octo().evaluate(run)
    return report(run)


def _octo() -> ModuleType:
    """The training half of the demo (app/demo_train.py), imported when it is reached."""
    from oxe_pipeline.app import demo_train  # lazily: it loads JAX (octo_train.model)

    return demo_train


def generate(run: DemoRun) -> None:
    """1/7: raw training and held-out episodes in each dataset's own schema, the datasets in
    parallel processes (each is seeded, so the bytes do not depend on which runs where)."""
    say(
        f"1/7 generate raw samples in the real schemas of {', '.join(DEMO_DATASETS)} and a bad {BAD_DATASET}"
    )
    workers = max(1, min(2, os.cpu_count() or 1))
    spawn = multiprocessing.get_context("spawn")  # no state of this process in the workers
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=spawn) as pool:
        bad = pool.submit(demo_curation.generate_bad, run.dir("raw"), run.episodes)
        parts = (("raw", run.episodes, 0), ("raw_eval", run.eval_episodes, 1000))
        jobs = {
            name: [
                pool.submit(
                    samples.generate_dataset,
                    name,
                    run.dir(folder),
                    episodes={"train": n},
                    seed=seed,
                    length=(18, 26),
                )
                for folder, n, seed in parts
            ]
            for name in DEMO_DATASETS
        }
        for name, (train, held_out) in jobs.items():
            run.raw[name] = train.result()
            held_out.result()
            click.echo(f"  {run.raw[name]}")
        path, run.bad_truth, counts = bad.result()
    run.raw[BAD_DATASET] = path
    click.echo(f"  {path} (bad: {', '.join(f'{v} {k}' for k, v in counts.items())})")
    run.lap("generate")


def convert_datasets(run: DemoRun) -> None:
    """2/7: the standard schema, aligned and unaligned, the held-out episodes, the real sample."""
    say("2/7 convert to the standard schema (Beam), aligned and (for comparison) unaligned")
    size, wrist = run.size, run.wrist
    opts = convert.ConvertOptions(image_size=size, wrist_size=wrist, overwrite=True)
    unaligned = convert.ConvertOptions(
        image_size=size, wrist_size=wrist, overwrite=True, align_gripper=False, progress=False
    )
    quiet = convert.ConvertOptions(
        image_size=size, wrist_size=wrist, overwrite=True, progress=False
    )
    for name in (*DEMO_DATASETS, BAD_DATASET):
        std = registry.get(name)
        convert.convert(std, run.raw[name], run.dir("std"), opts)
        if name != BAD_DATASET:  # the ablation and evaluation are on the good datasets
            convert.convert(std, run.raw[name], run.dir("std_unaligned"), unaligned)
            convert.convert(std, run.dataset("raw_eval", name), run.dir("std_eval"), quiet)
    run.real = paths.real_bridge_sample()
    if run.real:
        r = convert.convert(
            registry.get("bridge_dataset"), run.real, run.dir("std_real_bridge"), opts
        )
        run.results["real_bridge"] = r.path
        click.echo(f"  real Bridge sample: {r.path}")
    run.lap("convert")


def inspect(run: DemoRun) -> None:
    """3/7: statistics of each dataset, the mixture's shares, actions before and after."""
    say("3/7 inspect: statistics and the mixture's sampling shares")
    run.mix_file = os.path.join(run.out_dir, "demo_mixture.toml")
    with open(run.mix_file, "w") as f:
        f.write(MIXTURE)
    with open(run.good_mix_file, "w") as f:
        f.write(GOOD_MIXTURE)
    for name in (*DEMO_DATASETS, BAD_DATASET):
        path = run.dataset("std", name)
        st, _ = stats.load_statistics(path)
        run.dataset_stats[name] = st
        click.echo(f"  {name}:{inspection.dataset_report(path, st, True).splitlines()[1]}")
    res = resolve(load_mixture(run.mix_file), run.dir("std"))
    click.echo(inspection.mixture_report(res))
    plots.plot_mixture_shares(
        res.as_json()["datasets"],
        run.plot("mixture_shares.png"),
        title="demo mixture: sampling shares",
    )
    demo_report.plot_before_after(
        {
            n: (
                demo_report.raw_action_columns(run.raw[n], registry.get(n)),
                demo_report.standardized_actions(run.dataset("std", n)),
            )
            for n in DEMO_DATASETS
        },
        run.plot("actions_before_after.png"),
    )
    if run.real:
        run.real_stats, _ = stats.load_statistics(run.results["real_bridge"])
        plots.plot_dataset_statistics(
            run.real_stats,
            run.plot("real_bridge_statistics.png"),
            title="real BridgeData V2 sample, standardized",
        )


def mix(run: DemoRun) -> None:
    """5/7: the manifests (curated and unaligned: the good datasets; balanced: the mixture with
    the bad dataset), a sample of the balanced stream, and the QA-filtered mixture's learned
    weights (`oxe mix learn`) with their manifest."""
    say("5/7 build the mixtures' manifests (curated, unaligned, balanced) and learn the weights")
    stream = {
        "image_sizes": {"primary": list(run.size), "wrist": list(run.wrist)},
        "shuffle_buffer": 2000,
        "batch_size": run.batch_size,
    }
    for kind, mix_file, data_dir in (
        ("curated", run.good_mix_file, run.dir("std")),
        ("unaligned", run.good_mix_file, run.dir("std_unaligned")),
        ("balanced", run.mix_file, run.dir("std")),
    ):
        m = manifest.build_manifest(mix_file, data_dir, stream)
        run.manifests[kind] = os.path.join(run.out_dir, f"manifest_{kind}.json")
        manifest.write_manifest(m, run.manifests[kind])
        click.echo(
            f"  {run.manifests[kind]}: "
            + ", ".join(f"{x['name']} {x['weight']:.0%}" for x in m["datasets"])
        )
    sampled = sample_stream(run.manifests["balanced"], batches=30, grid=run.plot("samples.png"))
    run.results["stream"] = {
        "samples_per_s": sampled["samples_per_s"],
        "peak_rss_mb": sampled["peak_rss_mb"],
        "shares": sampled["shares"],
    }
    run.lap("inspect_mix")
    demo_curation.learn(run, stream)
    run.lap("learn")


def report(run: DemoRun) -> dict[str, Any]:
    """DIR/results.json and DIR/report.md, the summary table; returns the results."""
    results = run.results
    run.lap("total")
    results["statistics"] = {n: _small_stats(s) for n, s in run.dataset_stats.items()}
    if run.real_stats:
        results["statistics"]["real bridge_dataset"] = _small_stats(run.real_stats)
    with open(os.path.join(run.out_dir, "results.json"), "w") as f:
        json.dump(results, f, indent=2, default=float)
    path = demo_report.write_report(run.out_dir, results)
    _print_summary(results["summary"])
    click.secho(f"\ndone in {results['timings']['total'] / 60:.1f} min: {path}", fg="green")
    return results


def _small_stats(st: dict) -> dict:
    return {k: st[k] for k in ("num_trajectories", "num_transitions")} | {
        "episode_length": {k: st["episode_length"][k] for k in ("min", "median", "max")},
        "language_frame_share": st["language"]["frame_share"],
        "wrist_share": st["cameras"]["wrist_share"],
        "gripper": {k: v for k, v in st["gripper"].get("6", {}).items() if k != "histogram"},
    }


def _print_summary(s: dict) -> None:
    click.echo(f"  {'policy':28} {'action error (norm. MSE)':>26} {'gripper accuracy':>18}")
    for key in (*demo_report.POLICIES, "mean_action"):
        label, m, a = demo_report.SHORT[key], s[key]["action_mse"], s[key]["gripper_accuracy"]
        click.echo(
            f"  {label:28} {m['mean']:>18.3f} +- {m['spread'] / 2:.3f} {a['mean']:>12.1%} +- {a['spread'] / 2:.1%}"
        )
