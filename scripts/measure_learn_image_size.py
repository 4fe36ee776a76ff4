"""How far `oxe mix learn`'s weights at its default 64x64 are from those at the full size.

Four generated datasets in their raw schemas (bridge_dataset, fractal20220817_data, taco_play
clean; jaco_play with random actions planted in all but two episodes, the bad one), converted
at 256x256 (wrists 128x128); their size-balanced mixture's weights learned with the same
settings once per --image-size; the weight vectors compared (L1 and max-abs difference, the
ranking of the datasets, the bad dataset's share). Writes OUT/measure.json and prints it.

    .venv/bin/python scripts/measure_learn_image_size.py --out /tmp/learn_size \\
        --model octo-micro --steps 300,300 --episodes 16

The data in OUT is kept: a second run with the same --episodes learns again without
converting. docs/mix_learn.md has the figures of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from octo_train.remix import RemixConfig
from oxe_pipeline import convert
from oxe_pipeline.app import mix_learn
from oxe_pipeline.core import files
from oxe_pipeline.synth import defects, samples
from standardizers import registry

GOOD = ("bridge_dataset", "fractal20220817_data", "taco_play")
BAD = "jaco_play"


def prepare(out: str, episodes: int) -> tuple[str, str]:
    """Generate and convert the four datasets at 256x256 under ``out`` (once) -> (data dir,
    mixture file)."""
    data_dir, raw = os.path.join(out, "std"), os.path.join(out, "raw")
    marker = os.path.join(out, f"converted_{episodes}")
    if not os.path.exists(marker):
        opts = convert.ConvertOptions(
            image_size=(256, 256), wrist_size=(128, 128), overwrite=True, progress=False
        )
        split = {"train": episodes}
        for name in GOOD:
            src = samples.generate_dataset(name, raw, episodes=split, length=(18, 26))
            convert.convert(registry.get(name), src, data_dir, opts)
        plan = defects.plan_defects(split, {"random_actions": episodes - 2}, seed=0)
        src, _ = defects.generate_with_defects(BAD, raw, plan, episodes=split, length=(18, 26))
        convert.convert(registry.get(BAD), src, data_dir, opts)
        files.write_json_atomically(marker, {"episodes": episodes})
    mix = os.path.join(out, "four.toml")
    with open(mix, "w") as f:
        f.write('name = "four"\n' + "".join(f'[[datasets]]\nname = "{n}"\n' for n in (*GOOD, BAD)))
        f.write("[stream]\nshuffle_buffer = 2000\n")
    return data_dir, mix


def stored_run(out: str, tag: str, cfg: RemixConfig) -> dict | None:
    """A run of an earlier invocation with the same settings, read from its details JSON, in
    the shape `learn` returns -> None when there is none."""
    path = os.path.join(out, f"learned_{tag}.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        d = json.load(f)
    c, want = d["config"], vars(cfg)
    keys = ("model", "reference_steps", "proxy_steps", "batch_size", "text_encoder", "seed")
    if any(c.get(k) != want.get(k) for k in keys):
        return None
    rows = zip(d["datasets"], d["initial"], d["learned"], strict=True)
    datasets = [{"name": n, "initial": i, "learned": w} for n, i, w in rows]
    s = {"datasets": datasets, "image_sizes": c["image_sizes"], "seconds": d["seconds"]}
    return {"tag": tag, "summary": s, "wall_s": sum(d["seconds"].values()), "reused": True}


def learn(data_dir: str, mix: str, out: str, cfg: RemixConfig) -> dict:
    """One `oxe mix learn` run (or the stored one with the same settings) -> its summary and
    its wall time."""
    tag = "full" if cfg.image_size is None else f"{cfg.image_size[0]}x{cfg.image_size[1]}"
    stored = stored_run(out, tag, cfg)
    if stored is not None:
        return stored
    t0 = time.perf_counter()
    s = mix_learn.run_learn(mix, data_dir, os.path.join(out, f"learned_{tag}.toml"), cfg)
    return {"tag": tag, "summary": s, "wall_s": time.perf_counter() - t0}


def compare(a: dict, b: dict) -> dict:
    """Two runs' weight vectors compared: L1 and max-abs difference, whether the datasets rank
    the same, each one's weights and the bad dataset's share."""
    names = [d["name"] for d in a["summary"]["datasets"]]
    wa = np.array([d["learned"] for d in a["summary"]["datasets"]])
    wb = np.array([d["learned"] for d in b["summary"]["datasets"]])
    return {
        "datasets": names,
        a["tag"]: wa.round(4).tolist(),
        b["tag"]: wb.round(4).tolist(),
        "initial": [round(d["initial"], 4) for d in a["summary"]["datasets"]],
        "l1": float(np.abs(wa - wb).sum()),
        "max_abs": float(np.abs(wa - wb).max()),
        "same_ranking": [names[i] for i in np.argsort(-wa)] == [names[i] for i in np.argsort(-wb)],
        "ranking": {r["tag"]: [names[i] for i in np.argsort(-w)] for r, w in ((a, wa), (b, wb))},
        "bad_share": {r["tag"]: float(w[names.index(BAD)]) for r, w in ((a, wa), (b, wb))},
    }


def main() -> None:
    """Parse the arguments, prepare the data, learn at 64x64 and at full size, compare."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--model", default="octo-micro")
    p.add_argument("--steps", default="300,300", help="reference,proxy")
    p.add_argument("--episodes", type=int, default=16, help="train episodes per dataset")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--text-encoder", default="use")
    args = p.parse_args()
    ref, proxy = (int(v) for v in args.steps.split(","))
    data_dir, mix = prepare(args.out, args.episodes)
    runs = []
    for size in ((64, 64), None):
        cfg = RemixConfig(
            model=args.model,
            reference_steps=ref,
            proxy_steps=proxy,
            batch_size=args.batch_size,
            text_encoder=args.text_encoder,
            image_size=size,
        )
        runs.append(learn(data_dir, mix, args.out, cfg))
    result = {
        "settings": {**vars(args), "converted": "256x256, wrists 128x128"},
        "comparison": compare(*runs),
        "image_sizes": {r["tag"]: r["summary"]["image_sizes"] for r in runs},
        "seconds": {r["tag"]: r["summary"]["seconds"] for r in runs},
        "wall_s": {r["tag"]: round(r["wall_s"], 1) for r in runs},
    }
    files.write_json_atomically(os.path.join(args.out, "measure.json"), result)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
