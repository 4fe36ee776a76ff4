"""`oxe mix learn`: Re-Mix's learned weights for a user's mixture, written as a mixture file.

The mixture is resolved against the data dir into a manifest (its size-balanced weights are the
initial ones), ``octo_train.remix`` learns the weights, and three files are written:

    LEARNED.toml        the mixture with the learned sampling shares as its multipliers
                        (balance off, so the shares are exactly the learned weights), its
                        rules, filters (QA masks included) and stream settings kept
    LEARNED.json        where they came from: the algorithm, steps, seeds, model, the initial
                        manifest's datasets and fingerprints, the weights after every step
    LEARNED.png         the weights over the proxy run, each dataset against its initial share

(and LEARNED.manifest.json, the initial manifest). It runs over every device of every process,
as ``oxe train``, and decodes the images at most 64x64 unless told otherwise (``octo_train.remix``
says why; docs/mix_learn.md measures it).
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import numpy as np

from mixtures import Mixture, MixtureEntry, load_mixture
from mixtures.mixture import mixture_to_toml
from octo_train import parallel
from oxe_pipeline.core import figures, files
from oxe_pipeline.stream import manifest as M


def learned_mixture(base: Mixture, names: list[str], weights: np.ndarray, note: str) -> Mixture:
    """``base`` with its datasets replaced by ``names`` at the learned ``weights`` [D] (balance
    off: the multipliers are the sampling shares), described by ``note``."""
    entries = tuple(
        MixtureEntry(n, round(float(w), 6)) for n, w in zip(names, weights, strict=True)
    )
    return dataclasses.replace(
        base,
        name=f"{base.name}_learned",
        datasets=entries,
        balance=False,
        description=note,
        source=f"oxe mix learn from {base.name}",
    )


def run_learn(
    mixture: str,
    data_dir: str,
    out_path: str,
    cfg,
    stream: dict[str, Any] | None = None,
    progress=None,
    parallel_cfg=None,
) -> dict[str, Any]:
    """Learn the weights of ``mixture`` on ``data_dir`` with ``cfg`` (an octo_train.remix
    RemixConfig) over every device, and every process of a multi-process run (``parallel_cfg``,
    an octo_train.parallel ParallelConfig), and write LEARNED.toml/.json/.png next to
    ``out_path`` (process 0 writes) -> the summary, the same on every process."""
    from octo_train import remix  # lazily: it loads JAX and Flax

    pcfg = parallel_cfg or parallel.ParallelConfig()
    topo = parallel.initialize(pcfg.coordinator, pcfg.num_processes, pcfg.process_id)
    base = load_mixture(mixture)
    man = M.build_manifest(mixture, data_dir, stream)
    stem = os.path.splitext(out_path)[0]
    manifest_path = f"{stem}.manifest.json"
    result = remix.learn_weights(man, cfg, progress, pcfg)
    s = summary(result, out_path, stem)
    if topo.process_index == 0:
        _write_outputs(base, man, result, s, data_dir, manifest_path)
    parallel.barrier("mix learn written")  # every process returns once the files are there
    return s


def _write_outputs(base: Mixture, man, result, s: dict[str, Any], data_dir, manifest_path):
    """The initial manifest, the learned mixture file, its sidecar JSON and the plot."""
    cfg, stem = result.config, os.path.splitext(s["mixture_file"])[0]
    M.write_manifest(man, manifest_path)
    note = (
        f"Re-Mix (DoReMi group DRO) weights learned by oxe mix learn: {cfg['model']}, "
        f"reference {cfg['reference_steps']} + proxy {cfg['proxy_steps']} steps, batch "
        f"{cfg['batch_size']}, seed {cfg['seed']}, images {sizes_text(s['image_sizes'])}; "
        f"details in {os.path.basename(stem)}.json"
    )
    learned = learned_mixture(base, result.names, result.learned, note)
    files.write_bytes_atomically(s["mixture_file"], mixture_to_toml(learned).encode())
    sidecar = {
        **result.as_json(),
        "mixture": base.name,
        "data_dir": data_dir,
        "manifest": manifest_path,
        "fingerprints": {d["name"]: d["fingerprint"] for d in man["datasets"]},
    }
    files.write_json_atomically(s["details"], sidecar)
    plot_weights(result.names, result.initial, result.history, s["plot"])


def sizes_text(sizes: dict[str, Any]) -> str:
    """Camera role -> [h, w] or "off" -> e.g. "primary 64x64, wrist 32x32"."""
    return ", ".join(f"{role} {v[0]}x{v[1]}" for role, v in sizes.items() if not isinstance(v, str))


def summary(result, out_path: str, stem: str) -> dict[str, Any]:
    """The run's summary: per dataset its initial and learned share and their ratio, the image
    sizes it learned at and the devices it ran on."""
    return {
        "mixture_file": out_path,
        "details": f"{stem}.json",
        "plot": f"{stem}.png",
        "datasets": [
            {"name": n, "initial": float(i), "learned": float(w), "ratio": float(w / i)}
            for n, i, w in zip(result.names, result.initial, result.learned, strict=True)
        ],
        "seconds": result.seconds,
        "image_sizes": result.config["image_sizes"],
        "devices": result.layout.get("devices"),
        "processes": result.layout.get("processes"),
    }


def format_summary(s: dict[str, Any]) -> str:
    """The summary as the table `oxe mix learn` prints."""
    lines = [f"  {'dataset':40} {'initial':>8} {'learned':>8} {'ratio':>6}"]
    for d in s["datasets"]:
        lines.append(
            f"  {d['name'][:40]:40} {d['initial']:8.1%} {d['learned']:8.1%} {d['ratio']:6.2f}"
        )
    sec = s["seconds"]
    lines.append(
        f"wrote {s['mixture_file']} ({s['details']}, {s['plot']}); reference "
        f"{sec['reference']:.0f} s, proxy {sec['proxy']:.0f} s; images "
        f"{sizes_text(s['image_sizes'])}; {s['devices']} device(s), {s['processes']} process(es)"
    )
    return "\n".join(lines)


def plot_weights(names: list[str], initial, history, path: str) -> str:
    """The weights over the proxy run (history [steps, D]), initial shares dashed -> PNG path."""
    plt = figures.pyplot()
    history = np.asarray(history)
    fig, ax = plt.subplots(figsize=(7.5, 4))
    steps = np.arange(1, len(history) + 1)
    for d, name in enumerate(names):
        (line,) = ax.plot(steps, history[:, d], label=name)
        ax.axhline(initial[d], color=line.get_color(), ls="--", lw=0.8)
    ax.set_xlabel("proxy step")
    ax.set_ylabel("sampling weight")
    ax.set_title("learned mixture weights (dashed: initial, size-balanced)")
    ax.legend(fontsize=7)
    return figures.save_figure(fig, path)
