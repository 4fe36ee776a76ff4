"""The demo's curation stages: a bad dataset planted in the mixture, `oxe qa` finding what was
planted, and `oxe mix learn` giving the bad dataset less than its balanced share; the verdict
of the learned (QA-filtered) mixture against the size-balanced one is made in demo_train.

The bad dataset is jaco_play in its real raw schema (it stores its actions, so what is planted
survives conversion), 10x the size of each good dataset so size balancing gives it most of
the mixture (72%), as a large low-quality dataset gets under Octo's size-balanced recipe: most
episodes' actions are noise over the world's whole action range that nothing in the episode
explains, some are exact duplicates of its clean episodes and some hold still for a stretch
(the defects of ``synth.defects``).
"""

from __future__ import annotations

import os
import shutil
from typing import Any

import click

from oxe_pipeline.app import mix_learn
from oxe_pipeline.app.demo_state import DemoRun, say
from oxe_pipeline.stats import qa
from oxe_pipeline.stream import manifest
from oxe_pipeline.synth import defects

BAD_DATASET = "jaco_play"
BAD_SIZE = 10.0  # episodes, against each good dataset's
PLANTED = {"duplicate": 0.15, "idle": 0.15}  # shares of its episodes; the rest random actions
QA_FILTERS = ["duplicate", "idle"]
# `oxe mix learn` runs with DEMO_LEARN_MODEL and DEMO_LEARN_STEPS (demo_state); the settings
# tried before and what they gave are in docs/demo_runs.md.


def generate_bad(raw_dir: str, good_episodes: int) -> tuple[str, dict, dict[str, int]]:
    """The bad dataset's raw episodes with their planted defects, under ``raw_dir`` -> (its
    path, the ground truth {(split, index): defect kinds}, the planted counts per kind)."""
    n = int(round(good_episodes * BAD_SIZE))
    counts = {kind: max(1, int(share * n)) for kind, share in PLANTED.items()}
    counts["random_actions"] = n - 2 - sum(counts.values())  # 2 stay clean: duplicates copy them
    plan = defects.plan_defects({"train": n}, counts, seed=0, keep_clean=2)
    path, truth = defects.generate_with_defects(
        BAD_DATASET,
        raw_dir,
        plan,
        episodes={"train": n},
        length=(18, 26),
        seed=0,
        roles=("primary",),
    )
    return path, truth, counts


def quality(run: DemoRun) -> None:
    """4/7: `oxe qa` over the converted data dir; precision and recall on what was planted."""
    say("4/7 oxe qa: episode-level data quality of every dataset")
    summary = qa.run_qa(run.dir("std"), progress=True)
    shutil.copyfile(summary["summary_plot"], run.plot("qa_summary.png"))
    doc = qa.load_qa(run.dataset("std", BAD_DATASET))
    found = {(e["split"], e["index"]): set(e["flags"]) for e in doc["episodes"]}
    scores = {}
    for flag in QA_FILTERS:
        want = {k for k, v in run.bad_truth.items() if flag in v}
        have = {k for k, v in found.items() if flag in v}
        hits = len(want & have)
        scores[flag] = {
            "planted": len(want),
            "flagged": len(have),
            "precision": hits / max(len(have), 1),
            "recall": hits / max(len(want), 1),
        }
    run.results["qa"] = {
        "datasets": {
            r["dataset"]: {"episodes": r["num_episodes"], "flagged": r["flagged"]}
            for r in summary["datasets"]
        },
        "bad_dataset": BAD_DATASET,
        "planted": scores,
        "seconds": summary["seconds"],
    }
    for flag, s in scores.items():
        click.echo(
            f"  {BAD_DATASET} {flag}: {s['planted']} planted, {s['flagged']} flagged, "
            f"precision {s['precision']:.2f}, recall {s['recall']:.2f}"
        )
    run.lap("qa")


def learn(run: DemoRun, stream: dict[str, Any]) -> None:
    """The QA-filtered mixture's learned weights (`oxe mix learn`), and its manifest."""
    from octo_train.remix import RemixConfig  # lazily: octo_train loads JAX

    filtered = os.path.join(run.out_dir, "demo_mixture_qa.toml")
    with open(run.mix_file) as f:
        text = f.read()
    with open(filtered, "w") as f:  # the same mixture, QA-flagged episodes left out
        f.write(
            text + "\n[filters]\nexclude_qa = [" + ", ".join(f'"{x}"' for x in QA_FILTERS) + "]\n"
        )
    ref_steps, proxy_steps = run.learn_steps
    cfg = RemixConfig(
        model=run.learn_model,
        reference_steps=ref_steps,
        proxy_steps=proxy_steps,
        batch_size=run.batch_size,
        seed=0,
        image_size=None,  # at the demo's stream sizes (run.size), whatever mix learn's default
    )
    out = os.path.join(run.out_dir, "learned_mixture.toml")
    s = mix_learn.run_learn(filtered, run.dir("std"), out, cfg, stream)
    shutil.copyfile(s["plot"], run.plot("learned_weights.png"))
    click.echo(mix_learn.format_summary(s))
    m = manifest.build_manifest(out, run.dir("std"), stream)
    run.manifests["learned"] = os.path.join(run.out_dir, "manifest_learned.json")
    manifest.write_manifest(m, run.manifests["learned"])
    bad = next(d for d in m["datasets"] if d["name"] == BAD_DATASET)
    balanced = manifest.load_manifest(run.manifests["balanced"], verify=False)
    run.results["qa"]["balanced_share"] = next(
        d["weight"] for d in balanced["datasets"] if d["name"] == BAD_DATASET
    )
    run.results["learned"] = {
        "datasets": s["datasets"],
        "seconds": s["seconds"],
        "config": cfg.as_dict(),
        "qa_removed": bad["qa"]["removed"],
        "weights": {d["name"]: d["weight"] for d in m["datasets"]},
    }
